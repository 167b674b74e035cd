//! What `segment` gives per sequence, for its printers and the timeline.

use mmgcn::HostTensor;

/// One segmented sequence.
pub struct Segmented {
    pub name: String,
    pub labels: Vec<i64>,
    pub truth: Option<Vec<i64>>,
    pub logits: HostTensor,
    pub seconds: f64,
}
