//! Every public case and aggregate of `metrics_public.json` (values computed with MS-TCN's
//! `eval.py`, the authors' `test_bimacs.py` and scikit-learn; its `conventions` block defines
//! each field), to 1e-9.

mod common;

use std::path::PathBuf;

use mmgcn::metrics::{
    Average, Counts, OVERLAPS, accuracy, accuracy_acc_seg, authors_f1, edit_score, f1_frames,
    labelled_frames, segment_counts,
};
use serde_json::Value;

fn fixture() -> Option<Value> {
    let dir = std::env::var_os("MMGCN_FIXTURES")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/fixtures"));
    let path = dir.join("metrics_public.json");
    match std::fs::read_to_string(&path) {
        Ok(s) => Some(serde_json::from_str(&s).expect("metrics_public.json parses")),
        Err(e) if common::in_ci() => panic!("CI=true but {} is missing: {e}", path.display()),
        Err(_) => {
            eprintln!(
                "skipping: {} not found (set MMGCN_FIXTURES)",
                path.display()
            );
            None
        }
    }
}

fn labels(v: &Value) -> Vec<i64> {
    v.as_array()
        .expect("a label array")
        .iter()
        .map(|x| x.as_i64().expect("an integer label"))
        .collect()
}

fn close(what: &str, got: f64, want: &Value) {
    let want = want
        .as_f64()
        .unwrap_or_else(|| panic!("{what}: not a number: {want}"));
    assert!((got - want).abs() <= 1e-9, "{what}: got {got}, want {want}");
}

fn key(o: f64) -> &'static str {
    match o {
        0.1 => "0.1",
        0.25 => "0.25",
        _ => "0.5",
    }
}

fn counts_match(what: &str, c: Counts, want: &Value) {
    let w: Vec<f64> = want
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert_eq!(
        [c.tp as f64, c.fp as f64, c.fn_ as f64],
        [w[0], w[1], w[2]],
        "{what}"
    );
}

#[test]
fn every_public_case_matches() {
    let Some(d) = fixture() else { return };
    let cases = d["cases"].as_array().unwrap();
    assert!(cases.len() >= 31);
    for c in cases {
        let name = c["name"].as_str().unwrap();
        let (gt, pred) = (labels(&c["gt"]), labels(&c["pred"]));
        let classes = c["num_class"].as_u64().unwrap() as usize;
        for o in OVERLAPS {
            let k = key(o);
            let all = segment_counts(&pred, &gt, o, &[]);
            counts_match(
                &format!("{name} tp/fp/fn@{k}"),
                all,
                &c["mstcn_tp_fp_fn"][k],
            );
            close(&format!("{name} mstcn_f1@{k}"), all.f1(), &c["mstcn_f1"][k]);
            let std = segment_counts(&pred, &gt, o, &[-1]);
            counts_match(
                &format!("{name} ignore -1 @{k}"),
                std,
                &c["mstcn_tp_fp_fn_ignore_minus1"][k],
            );
            close(
                &format!("{name} f1 ignore -1 @{k}"),
                std.f1(),
                &c["mstcn_f1_ignore_minus1"][k],
            );
            close(
                &format!("{name} xing_f1@{k}"),
                authors_f1(o, classes, &[&gt], &[&pred]),
                &c["xing_f1"][k],
            );
        }
        close(
            &format!("{name} edit"),
            edit_score(&pred, &gt, &[]),
            &c["mstcn_edit"],
        );
        close(
            &format!("{name} accuracy"),
            accuracy(&pred, &gt),
            &c["accuracy"],
        );
        let a = accuracy_acc_seg(&pred, &gt);
        if c["accuracy_acc_seg"].is_null() {
            // null in the fixture only where T = 1 (their acc_seg squeezes the frame axis away).
            assert_eq!(c["T"].as_u64(), Some(1), "{name} acc_seg {a} vs null");
        } else {
            close(&format!("{name} acc_seg"), a, &c["accuracy_acc_seg"]);
        }
        close(
            &format!("{name} f1 macro"),
            f1_frames(&pred, &gt, Average::Macro),
            &c["f1_macro_sklearn"],
        );
        close(
            &format!("{name} f1 weighted"),
            f1_frames(&pred, &gt, Average::Weighted),
            &c["f1_weighted_sklearn"],
        );
        let (p, g) = labelled_frames(&pred, &gt);
        if g.is_empty() {
            assert!(c["accuracy_labelled"].is_null(), "{name}");
            assert!(c["f1_macro_labelled"].is_null(), "{name}");
        } else {
            close(
                &format!("{name} acc labelled"),
                accuracy(&p, &g),
                &c["accuracy_labelled"],
            );
            close(
                &format!("{name} macro labelled"),
                f1_frames(&p, &g, Average::Macro),
                &c["f1_macro_labelled"],
            );
            close(
                &format!("{name} weighted labelled"),
                f1_frames(&p, &g, Average::Weighted),
                &c["f1_weighted_labelled"],
            );
        }
    }
}

#[test]
fn every_public_aggregate_matches() {
    let Some(d) = fixture() else { return };
    for a in d["aggregates"].as_array().unwrap() {
        let name = a["name"].as_str().unwrap();
        let classes = a["num_class"].as_u64().unwrap() as usize;
        let seqs: Vec<(Vec<i64>, Vec<i64>)> = a["sequences"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| (labels(&s["gt"]), labels(&s["pred"])))
            .collect();
        let gts: Vec<&[i64]> = seqs.iter().map(|s| s.0.as_slice()).collect();
        let preds: Vec<&[i64]> = seqs.iter().map(|s| s.1.as_slice()).collect();
        for o in OVERLAPS {
            let k = key(o);
            let (mut all, mut std) = (Counts::default(), Counts::default());
            let mut per_seq_f1 = 0.0;
            for (g, p) in &seqs {
                let c = segment_counts(p, g, o, &[]);
                per_seq_f1 += c.f1();
                all += c;
                std += segment_counts(p, g, o, &[-1]);
            }
            counts_match(&format!("{name} sum@{k}"), all, &a["mstcn_tp_fp_fn_sum"][k]);
            close(&format!("{name} f1@{k}"), all.f1(), &a["mstcn_f1"][k]);
            close(
                &format!("{name} mean f1@{k}"),
                per_seq_f1 / seqs.len() as f64,
                &a["mstcn_f1_mean_of_per_sequence"][k],
            );
            counts_match(
                &format!("{name} ignore -1 @{k}"),
                std,
                &a["mstcn_tp_fp_fn_ignore_minus1"][k],
            );
            close(
                &format!("{name} f1 ignore -1 @{k}"),
                std.f1(),
                &a["mstcn_f1_ignore_minus1"][k],
            );
            close(
                &format!("{name} xing@{k}"),
                authors_f1(o, classes, &gts, &preds),
                &a["xing_f1"][k],
            );
        }
        let edit: f64 =
            seqs.iter().map(|(g, p)| edit_score(p, g, &[])).sum::<f64>() / seqs.len() as f64;
        close(&format!("{name} edit mean"), edit, &a["mstcn_edit_mean"]);
        let g: Vec<i64> = seqs.iter().flat_map(|s| s.0.clone()).collect();
        let p: Vec<i64> = seqs.iter().flat_map(|s| s.1.clone()).collect();
        close(
            &format!("{name} accuracy"),
            accuracy(&p, &g),
            &a["accuracy"],
        );
        close(
            &format!("{name} acc_seg"),
            accuracy_acc_seg(&p, &g),
            &a["accuracy_acc_seg"],
        );
        close(
            &format!("{name} macro"),
            f1_frames(&p, &g, Average::Macro),
            &a["f1_macro_sklearn"],
        );
        close(
            &format!("{name} weighted"),
            f1_frames(&p, &g, Average::Weighted),
            &a["f1_weighted_sklearn"],
        );
        close(
            &format!("{name} xing weighted"),
            f1_frames(&p, &g, Average::Weighted),
            &a["f1_macro_weighted_xing"],
        );
    }
}
