//! The windowed and streaming paths on random shapes, layouts and checkpoints (the property
//! test on stable of what the `segment` fuzz target drives): a model in a random chain layout
//! (1-40 nodes, 2-D or 3-D), given motion of any rank and sizes, windows of any length and
//! hop, frames pushed in blocks of any size, answers with labels of the right shape or an
//! error, and never panics.

#[path = "common/fuzz_exercise.rs"]
mod exercise;

use exercise::{SegmentCase, segment_case};
use proptest::prelude::*;

fn cases() -> impl Strategy<Value = SegmentCase> {
    (
        0u8..2,
        1usize..=40,
        2usize..=3,
        // Most shapes are rank 5 with the model's own layout now and then (see below).
        proptest::collection::vec(0usize..48, 3..=6),
        0usize..70,
        0usize..70,
        0usize..9,
        any::<bool>(),
    )
        .prop_map(
            |(kind, nodes, coords, mut shape, window, hop, push, fits)| {
                if fits && shape.len() >= 4 {
                    // A shape that fits the model, so that the labels' shape is checked too.
                    shape.truncate(5);
                    shape.resize(5, 1);
                    shape[0] = 1;
                    shape[1] = coords;
                    shape[3] = nodes;
                    shape[4] = 1;
                }
                SegmentCase {
                    kind,
                    model_nodes: nodes,
                    model_coords: coords,
                    shape,
                    window,
                    hop,
                    push,
                }
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]
    #[test]
    fn any_shape_is_answered_or_refused(case in cases()) {
        segment_case(&case);
    }
}
