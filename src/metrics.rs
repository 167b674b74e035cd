//! Segmentation metrics, in the two definitions in use, each reproducing its source exactly
//! (checked against `metrics_public.json`, computed with the sources themselves):
//!
//! - **standard** (MS-TCN's `eval.py`): segments are runs of equal labels with exclusive ends;
//!   a predicted segment is a true positive when its best same-label IoU with a ground-truth
//!   segment not yet matched is at least k; tp / fp / fn are summed over sequences, then one
//!   F1. The project's standard treats frames labelled -1 as unlabelled: they form no segment
//!   and leave accuracy's and F1's denominators.
//! - **authors'** (`test_bimacs.py` of GCN-HAU, which the published tables use): segments have
//!   inclusive ends and a trailing one-frame segment is dropped; a predicted segment that
//!   overlaps no same-label ground truth is not a false positive; F1@k is a fraction.
//!
//! Labels are `i64`: class indices 0.. and -1 for an unlabelled frame.

use std::collections::BTreeMap;

use mmgcn_reference::HostTensor;

use crate::error::{Error, Result};

/// A run of one label over frames `start .. end` (exclusive), MS-TCN's segment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Segment {
    pub label: i64,
    pub start: usize,
    pub end: usize,
}

/// MS-TCN's `get_labels_start_end_time`: the runs of `labels`, skipping those whose label is
/// in `background`.
pub fn segments(labels: &[i64], background: &[i64]) -> Vec<Segment> {
    let mut out: Vec<Segment> = Vec::new();
    let mut start = 0;
    for i in 1..=labels.len() {
        if i == labels.len() || labels[i] != labels[start] {
            if !background.contains(&labels[start]) {
                out.push(Segment {
                    label: labels[start],
                    start,
                    end: i,
                });
            }
            start = i;
        }
    }
    out
}

/// True positives, false positives and false negatives of one sequence.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    pub tp: u64,
    pub fp: u64,
    pub fn_: u64,
}

impl std::ops::AddAssign for Counts {
    fn add_assign(&mut self, o: Self) {
        self.tp += o.tp;
        self.fp += o.fp;
        self.fn_ += o.fn_;
    }
}

impl Counts {
    /// F1 in percent (MS-TCN: precision and recall of the counts, 0 where undefined).
    pub fn f1(&self) -> f64 {
        let (tp, fp, fn_) = (self.tp as f64, self.fp as f64, self.fn_ as f64);
        let p = if tp + fp > 0.0 { tp / (tp + fp) } else { 0.0 };
        let r = if tp + fn_ > 0.0 { tp / (tp + fn_) } else { 0.0 };
        if p + r > 0.0 {
            200.0 * p * r / (p + r)
        } else {
            0.0
        }
    }
}

/// MS-TCN's `f_score(pred, gt, overlap, bg_class)` for one sequence.
pub fn segment_counts(pred: &[i64], gt: &[i64], overlap: f64, background: &[i64]) -> Counts {
    let (p, y) = (segments(pred, background), segments(gt, background));
    let mut hits = vec![false; y.len()];
    let mut c = Counts::default();
    for s in &p {
        // The best IoU among same-label truth segments (first on ties), as argmax does.
        let mut best: Option<(usize, f64)> = None;
        for (j, g) in y.iter().enumerate() {
            let iou = if g.label == s.label {
                let inter = s.end.min(g.end) as f64 - s.start.max(g.start) as f64;
                let union = s.end.max(g.end) as f64 - s.start.min(g.start) as f64;
                inter / union
            } else {
                0.0
            };
            if best.is_none_or(|(_, b)| iou > b) {
                best = Some((j, iou));
            }
        }
        match best {
            Some((j, iou)) if iou >= overlap && !hits[j] => {
                c.tp += 1;
                hits[j] = true;
            }
            _ => c.fp += 1,
        }
    }
    c.fn_ = hits.iter().filter(|h| !**h).count() as u64;
    c
}

/// MS-TCN's `edit_score(pred, gt, norm=True, bg_class)`: 100 * (1 - Levenshtein distance of
/// the segment label sequences / the longer one's length).
pub fn edit_score(pred: &[i64], gt: &[i64], background: &[i64]) -> f64 {
    let p: Vec<i64> = segments(pred, background).iter().map(|s| s.label).collect();
    let y: Vec<i64> = segments(gt, background).iter().map(|s| s.label).collect();
    let longest = p.len().max(y.len());
    if longest == 0 {
        return 100.0;
    }
    let mut prev: Vec<usize> = (0..=y.len()).collect();
    for i in 1..=p.len() {
        let mut row = vec![i; y.len() + 1];
        for j in 1..=y.len() {
            row[j] = if p[i - 1] == y[j - 1] {
                prev[j - 1]
            } else {
                1 + prev[j].min(row[j - 1]).min(prev[j - 1])
            };
        }
        prev = row;
    }
    (1.0 - prev[y.len()] as f64 / longest as f64) * 100.0
}

/// The authors' `framewiselabel2seglabel`: `[label, start, end]` with `end` the first frame of
/// the next segment, except the last segment, whose end is T-1; a final one-frame segment is
/// dropped.
pub fn authors_segments(labels: &[i64]) -> Vec<[i64; 3]> {
    let mut out = Vec::new();
    let Some(&first) = labels.first() else {
        return out;
    };
    let (mut label, mut start) = (first, 0usize);
    for (i, &l) in labels.iter().enumerate() {
        if l != label {
            out.push([label, start as i64, i as i64]);
            label = l;
            start = i;
        } else if i == labels.len() - 1 {
            out.push([label, start as i64, i as i64]);
        }
    }
    out
}

/// The authors' `f1_overlap(ratio, n_class, gts, preds)` over several sequences: a fraction.
pub fn authors_f1(ratio: f64, classes: usize, gts: &[&[i64]], preds: &[&[i64]]) -> f64 {
    let gsegs: Vec<Vec<[i64; 3]>> = gts.iter().map(|g| authors_segments(g)).collect();
    let psegs: Vec<Vec<[i64; 3]>> = preds.iter().map(|p| authors_segments(p)).collect();
    let (mut tp, mut fp, mut fn_) = (0f64, 0f64, 0f64);
    for a in 0..classes as i64 {
        let (mut n_true, mut tp_a) = (0f64, 0f64);
        for (gt, pr) in gsegs.iter().zip(&psegs) {
            for g in gt.iter().filter(|g| g[0] == a) {
                n_true += 1.0;
                let mut matched = false;
                for p in pr {
                    if p[2] < g[1] {
                        continue;
                    }
                    if p[1] > g[2] {
                        break;
                    }
                    if p[0] == a {
                        let mut s = [g[1], g[2], p[1], p[2]];
                        s.sort_unstable();
                        let iou = (s[2] - s[1] + 1) as f64 / (s[3] - s[0] + 1) as f64;
                        if iou >= ratio && !matched {
                            tp_a += 1.0;
                            matched = true;
                        } else {
                            fp += 1.0;
                        }
                    }
                }
            }
        }
        tp += tp_a;
        fn_ += n_true - tp_a;
    }
    let p = if tp + fp == 0.0 { 0.0 } else { tp / (tp + fp) };
    let r = if tp + fn_ == 0.0 {
        0.0
    } else {
        tp / (tp + fn_)
    };
    if p + r == 0.0 {
        0.0
    } else {
        2.0 * p * r / (p + r)
    }
}

/// The class of every frame of `logits` (N, classes, T): the argmax over classes (the last of
/// equal maxima, by `f32::total_cmp`), sample by sample, N * T labels.
pub fn argmax_frames(logits: &HostTensor) -> Result<Vec<i64>> {
    let &[n, c, t] = logits.shape() else {
        return Err(Error::Invalid {
            what: "logits".into(),
            message: format!("expected shape (N, classes, T), found {:?}", logits.shape()),
        });
    };
    let d = logits.data();
    Ok((0..n * t)
        .map(|f| {
            let (s, frame) = (f / t, f % t);
            let at = |k: usize| d[(s * c + k) * t + frame];
            (0..c).max_by(|&x, &y| at(x).total_cmp(&at(y))).unwrap_or(0) as i64
        })
        .collect())
}

/// Frames of `a` and `b` (both (N, classes, T), one shape) whose argmax class is the same,
/// and the frames in all: how often two executors or precisions segment alike.
pub fn same_argmax(a: &HostTensor, b: &HostTensor) -> Result<(usize, usize)> {
    if a.shape() != b.shape() {
        return Err(Error::Invalid {
            what: "logits".into(),
            message: format!(
                "expected two of one shape, found {:?} and {:?}",
                a.shape(),
                b.shape()
            ),
        });
    }
    let (la, lb) = (argmax_frames(a)?, argmax_frames(b)?);
    Ok((la.iter().zip(&lb).filter(|(x, y)| x == y).count(), la.len()))
}

/// Fraction of frames where `pred` equals `gt` (every frame counted).
pub fn accuracy(pred: &[i64], gt: &[i64]) -> f64 {
    let hits = pred.iter().zip(gt).filter(|(p, g)| p == g).count();
    hits as f64 / gt.len().max(1) as f64
}

/// GCN-HAU's `Feeder.acc_seg`: matches over all frames / frames with gt >= 0; 0 when no frame
/// is labelled, as theirs gives.
pub fn accuracy_acc_seg(pred: &[i64], gt: &[i64]) -> f64 {
    let labelled = gt.iter().filter(|g| **g >= 0).count();
    let hits = pred.iter().zip(gt).filter(|(p, g)| p == g).count();
    if labelled == 0 {
        0.0
    } else {
        hits as f64 / labelled as f64
    }
}

/// How scikit-learn's `f1_score` averages over labels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Average {
    /// The unweighted mean over the labels present in gt or pred.
    Macro,
    /// Weighted by each label's count in gt.
    Weighted,
}

/// scikit-learn's `f1_score(gt, pred, average)` with `zero_division=0`, labels = those present
/// in either.
pub fn f1_frames(pred: &[i64], gt: &[i64], average: Average) -> f64 {
    // label -> (tp, predicted, true)
    let mut per: BTreeMap<i64, (u64, u64, u64)> = BTreeMap::new();
    for (&p, &g) in pred.iter().zip(gt) {
        per.entry(p).or_default().1 += 1;
        per.entry(g).or_default().2 += 1;
        if p == g {
            per.entry(p).or_default().0 += 1;
        }
    }
    let f1 = |(tp, np, nt): (u64, u64, u64)| {
        let denom = (np + nt) as f64;
        if denom == 0.0 {
            0.0
        } else {
            2.0 * tp as f64 / denom
        }
    };
    match average {
        Average::Macro => per.values().map(|&c| f1(c)).sum::<f64>() / per.len().max(1) as f64,
        Average::Weighted => {
            let total: u64 = per.values().map(|c| c.2).sum();
            if total == 0 {
                return 0.0;
            }
            per.values().map(|&c| f1(c) * c.2 as f64).sum::<f64>() / total as f64
        }
    }
}

/// `pred` and `gt` restricted to the frames with gt >= 0.
pub fn labelled_frames(pred: &[i64], gt: &[i64]) -> (Vec<i64>, Vec<i64>) {
    pred.iter()
        .zip(gt)
        .filter(|(_, g)| **g >= 0)
        .map(|(p, g)| (*p, *g))
        .unzip()
}

/// The overlaps F1 is reported at.
pub const OVERLAPS: [f64; 3] = [0.1, 0.25, 0.5];

/// Which definition a report uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    Standard,
    Authors,
}

impl std::fmt::Display for Variant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Standard => "standard",
            Self::Authors => "authors",
        })
    }
}

/// Every score of a set of sequences, in percent.
#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    pub variant: Variant,
    pub sequences: usize,
    /// Frames counted (the labelled ones in the standard variant).
    pub frames: usize,
    pub accuracy: f64,
    pub f1_macro: f64,
    pub f1_weighted: f64,
    /// F1 at overlaps 0.1, 0.25, 0.5.
    pub f1_at: [f64; 3],
    /// Mean over sequences of the edit score.
    pub edit: f64,
}

impl Report {
    /// The ten keys `mmgcn eval --json` prints (scores in percent).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "variant": self.variant.to_string(),
            "sequences": self.sequences,
            "frames": self.frames,
            "accuracy": self.accuracy,
            "f1_macro": self.f1_macro,
            "f1_weighted": self.f1_weighted,
            "f1@10": self.f1_at[0],
            "f1@25": self.f1_at[1],
            "f1@50": self.f1_at[2],
            "edit": self.edit,
        })
    }

    /// Scores `(truth, prediction)` pairs. Standard: -1 truth frames are unlabelled (no
    /// segment, outside accuracy and F1); authors': their `test_bimacs.py` (F1@k from
    /// `f1_overlap`, accuracy `acc_seg`, F1 over all frames) for `classes` classes. A truth
    /// without a labelled frame, lengths that differ, or a label outside `0..classes` (and
    /// not -1) is an error naming the sequence and frame; so are no classes.
    pub fn new(variant: Variant, classes: usize, pairs: &[(&[i64], &[i64])]) -> Result<Self> {
        check_pairs(classes, pairs)?;
        Ok(match variant {
            Variant::Standard => Self::standard(pairs),
            Variant::Authors => Self::authors(classes, pairs),
        })
    }

    fn standard(pairs: &[(&[i64], &[i64])]) -> Self {
        let (all_truth, all_pred) = concatenated(pairs);
        let n = pairs.len() as f64;
        let (p, g) = labelled_frames(&all_pred, &all_truth);
        let mut f1_at = [0.0; 3];
        for (k, &o) in OVERLAPS.iter().enumerate() {
            let mut c = Counts::default();
            for (t, pr) in pairs {
                c += segment_counts(pr, t, o, &[-1]);
            }
            f1_at[k] = c.f1();
        }
        Self {
            variant: Variant::Standard,
            sequences: pairs.len(),
            frames: g.len(),
            accuracy: 100.0 * accuracy(&p, &g),
            f1_macro: 100.0 * f1_frames(&p, &g, Average::Macro),
            f1_weighted: 100.0 * f1_frames(&p, &g, Average::Weighted),
            f1_at,
            edit: pairs
                .iter()
                .map(|(t, pr)| edit_score(pr, t, &[-1]))
                .sum::<f64>()
                / n,
        }
    }

    fn authors(classes: usize, pairs: &[(&[i64], &[i64])]) -> Self {
        let (all_truth, all_pred) = concatenated(pairs);
        let n = pairs.len() as f64;
        let truths: Vec<&[i64]> = pairs.iter().map(|(t, _)| *t).collect();
        let preds: Vec<&[i64]> = pairs.iter().map(|(_, p)| *p).collect();
        let f1_at = OVERLAPS.map(|o| 100.0 * authors_f1(o, classes, &truths, &preds));
        Self {
            variant: Variant::Authors,
            sequences: pairs.len(),
            frames: all_truth.len(),
            accuracy: 100.0 * accuracy_acc_seg(&all_pred, &all_truth),
            f1_macro: 100.0 * f1_frames(&all_pred, &all_truth, Average::Macro),
            f1_weighted: 100.0 * f1_frames(&all_pred, &all_truth, Average::Weighted),
            f1_at,
            edit: pairs
                .iter()
                .map(|(t, pr)| edit_score(pr, t, &[]))
                .sum::<f64>()
                / n,
        }
    }
}

/// Every truth's and every prediction's labels, one sequence after another.
fn concatenated(pairs: &[(&[i64], &[i64])]) -> (Vec<i64>, Vec<i64>) {
    let all_truth = pairs.iter().flat_map(|(t, _)| t.iter().copied()).collect();
    let all_pred = pairs.iter().flat_map(|(_, p)| p.iter().copied()).collect();
    (all_truth, all_pred)
}

/// [`Report::new`]'s checks: some sequences, some classes, labels in range, equal lengths,
/// a labelled frame in every truth.
fn check_pairs(classes: usize, pairs: &[(&[i64], &[i64])]) -> Result<()> {
    if pairs.is_empty() {
        return Err(Error::Invalid {
            what: "evaluation".into(),
            message: "no sequences".into(),
        });
    }
    if classes == 0 {
        return Err(Error::Invalid {
            what: "classes".into(),
            message: "expected at least 1 class, found 0".into(),
        });
    }
    for (i, (truth, pred)) in pairs.iter().enumerate() {
        for (which, labels) in [("truth", truth), ("prediction", pred)] {
            if let Some(f) = labels
                .iter()
                .position(|&l| l != -1 && !(0..classes as i64).contains(&l))
            {
                return Err(Error::Invalid {
                    what: format!("sequence {i}"),
                    message: format!(
                        "the {which}'s label of frame {f} is {}: labels are 0..{} or -1 \
                         (unlabelled)",
                        labels[f],
                        classes - 1
                    ),
                });
            }
        }
        if truth.len() != pred.len() {
            return Err(Error::Invalid {
                what: format!("sequence {i}"),
                message: format!(
                    "{} truth frames but {} predicted frames",
                    truth.len(),
                    pred.len()
                ),
            });
        }
        if !truth.iter().any(|&g| g >= 0) {
            return Err(Error::Invalid {
                what: format!("sequence {i}"),
                message: format!(
                    "the truth has no labelled frame ({} frames, all -1): nothing to score",
                    truth.len()
                ),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segments_by_hand() {
        let l = [3, 3, -1, 5, 5, 5, 3];
        let s = segments(&l, &[-1]);
        assert_eq!(
            s,
            vec![
                Segment {
                    label: 3,
                    start: 0,
                    end: 2
                },
                Segment {
                    label: 5,
                    start: 3,
                    end: 6
                },
                Segment {
                    label: 3,
                    start: 6,
                    end: 7
                },
            ]
        );
        assert_eq!(segments(&l, &[]).len(), 4);
        // The authors drop a final one-frame segment and close the last one at T-1.
        assert_eq!(authors_segments(&l), vec![[3, 0, 2], [-1, 2, 3], [5, 3, 6]]);
        assert_eq!(authors_segments(&[4]), vec![[4, 0, 0]]);
    }

    #[test]
    fn a_truth_without_labels_is_an_error() {
        let e = Report::new(Variant::Standard, 14, &[(&[-1, -1][..], &[1, 1][..])])
            .unwrap_err()
            .to_string();
        assert!(e.contains("no labelled frame"), "{e}");
        let e = Report::new(Variant::Standard, 14, &[(&[1, 1][..], &[1][..])])
            .unwrap_err()
            .to_string();
        assert!(e.contains("2 truth frames but 1"), "{e}");
    }
}
