//! `mmgcn segment` and `mmgcn eval` from the outside: the built-in demo, real input files, the
//! JSON they write, and one-line errors with exit code 2 for bad input.

mod common;

use common::cli::{mmgcn, mmgcn_ok};

use mmgcn::io::npz::{NpyArray, write_npz};
use mmgcn::io::sequences::read_json;
use mmgcn::layout::Layout;
use mmgcn::scenes::demo_scene;

/// Floors for the built-in model on the demo scene, some ten points under what it scored.
const DEMO_MIN_ACCURACY: f64 = 75.0;
const DEMO_MIN_F1_50: f64 = 60.0;

/// The authors' per-sequence JSON with `t` frames; `tweak` edits it before it is written.
fn sequence_json(t: usize, tweak: impl FnOnce(&mut serde_json::Value)) -> serde_json::Value {
    let nodes: Vec<Vec<[f64; 4]>> = (0..t)
        .map(|f| {
            (0..26)
                .map(|n| {
                    [
                        f as f64 * 2.0 + n as f64,
                        -(n as f64) * 10.0,
                        900.0 + f as f64,
                        0.9,
                    ]
                })
                .collect()
        })
        .collect();
    let label: Vec<i64> = (0..t).map(|f| if f < t / 2 { 1 } else { 3 }).collect();
    let mut v = serde_json::json!({"nodes": nodes, "label": label});
    tweak(&mut v);
    v
}

#[test]
fn the_built_in_demo_model_segments_the_demo_scene() {
    let d = common::scratch_dir("demo");
    let stdout = mmgcn_ok(&["segment", "--device", "cpu", "--output", "demo.json"], &d);
    assert!(
        stdout.contains("built-in demo model") && stdout.contains("trained with SmoothLabelMix"),
        "{stdout}"
    );
    assert!(
        stdout.contains("standard (MS-TCN") && stdout.contains("authors'"),
        "{stdout}"
    );
    let svg = std::fs::read_to_string(d.join("mmgcn_demo_timeline.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("pour") && svg.contains("prediction"));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("demo.json")).unwrap()).unwrap();
    let seq = &json["sequences"][0];
    let frames = demo_scene().motion.shape()[2];
    assert_eq!(seq["labels"].as_array().unwrap().len(), frames);
    assert_eq!(seq["truth"].as_array().unwrap().len(), frames);
    // The shipped model has learned the scenes (85.1% of the frames, F1@50 78.6 in the default
    // windows; 84.7% and 73.3 whole); the random golden checkpoint scores 0.0% there.
    let standard = &json["metrics"]["standard"];
    let acc = standard["accuracy"].as_f64().unwrap();
    assert!(acc >= DEMO_MIN_ACCURACY, "demo accuracy {acc}%: {standard}");
    assert!(
        standard["f1@50"].as_f64().unwrap() >= DEMO_MIN_F1_50,
        "{standard}"
    );
    std::fs::remove_dir_all(&d).ok();
}

/// `segment --weights models/NAME` on the built-in scene: the model's kind as the output
/// names it, and its standard accuracy and F1@50.
fn demo_scene_scores(name: &str, dir_name: &str) -> (String, f64, f64) {
    let d = common::scratch_dir(dir_name);
    let weights = format!("{}/models/{name}", env!("CARGO_MANIFEST_DIR"));
    let stdout = mmgcn_ok(
        &[
            "segment",
            "--device",
            "cpu",
            "--weights",
            &weights,
            "--output",
            "p.json",
        ],
        &d,
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("p.json")).unwrap()).unwrap();
    let standard = &json["metrics"]["standard"];
    let scores = (
        stdout,
        standard["accuracy"].as_f64().unwrap(),
        standard["f1@50"].as_f64().unwrap(),
    );
    std::fs::remove_dir_all(&d).ok();
    scores
}

/// The PGCN demo model (`models/demo_pgcn.safetensors`, trained by `training/train.py --model
/// pgcn` with the built-in model's recipe and windows) segments the demo scene: floors some ten
/// points under what it scored there (93.6% of the frames, F1@50 89.7, in the default windows).
#[test]
fn the_pgcn_demo_model_segments_the_demo_scene() {
    let (stdout, acc, f1) = demo_scene_scores("demo_pgcn.safetensors", "pgcn-demo");
    assert!(stdout.contains("PGCN"), "{stdout}");
    assert!(
        acc >= 83.0 && f1 >= 79.0,
        "PGCN demo: accuracy {acc}%, F1@50 {f1}"
    );
}

/// The IKEA-graph PGCN demo model (`models/demo_pgcn_ikea.safetensors`: 20 nodes in 2-D
/// pixels, trained on `mmgcn scenes --layout ikea`) segments the built-in scene in its layout
/// (the checkpoint carries `ikea_scenes`, and `segment` turns the demo scene into it): floors
/// some nine points under what it scored there (88.95% of the frames, F1@50 75.0, in the
/// default windows).
#[test]
fn the_ikea_layout_demo_model_segments_the_demo_scene_in_its_layout() {
    let (stdout, acc, f1) = demo_scene_scores("demo_pgcn_ikea.safetensors", "pgcn-ikea-demo");
    assert!(
        stdout.contains("layout: ikea_scenes: 20 nodes, 28 links, 2-D input"),
        "{stdout}"
    );
    assert!(
        acc >= 80.0 && f1 >= 65.0,
        "IKEA-layout PGCN demo: accuracy {acc}%, F1@50 {f1}"
    );
}

/// The MMGCN demo model (`models/demo_mmgcn.safetensors`, trained on the scene camera's
/// 120x160 frames) segments the demo scene from the frames `segment` renders of it: floors
/// some six points under what it scored there (79.9% of the frames, F1@50 80.0, in the
/// default windows).
#[test]
fn the_mmgcn_demo_model_segments_the_demo_scene_from_its_camera() {
    let (stdout, acc, f1) = demo_scene_scores("demo_mmgcn.safetensors", "mmgcn-demo");
    assert!(stdout.contains("MMGCN"), "{stdout}");
    assert!(
        acc >= 74.0 && f1 >= 74.0,
        "MMGCN demo: accuracy {acc}%, F1@50 {f1}"
    );
}

/// `--stream` prints each frame's label as it becomes final and ends with the same labels as
/// the offline windowed run; `--window 0` is one whole-sequence forward; bad window options
/// are one-line errors.
#[test]
fn windows_and_streaming_from_the_cli() {
    let d = common::scratch_dir("stream");
    let offline = mmgcn_ok(&["segment", "--device", "cpu", "--output", "off.json"], &d);
    assert!(
        offline.contains("windows of 120 frames every 30 frames"),
        "{offline}"
    );
    let streamed = mmgcn_ok(
        &[
            "segment", "--device", "cpu", "--stream", "--output", "on.json",
        ],
        &d,
    );
    let frames = demo_scene().motion.shape()[2];
    let printed = streamed
        .lines()
        .filter(|l| l.trim_start().starts_with("frame "))
        .count();
    assert_eq!(printed, frames, "one line per final label: {streamed}");
    assert!(
        streamed.contains("frames/s") && streamed.contains("latency 120 frames"),
        "{streamed}"
    );
    let labels = |f: &str| {
        let j: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join(f)).unwrap()).unwrap();
        j["sequences"][0]["labels"].clone()
    };
    assert_eq!(labels("off.json"), labels("on.json"));
    // Provisional labels: a line per change of the provisional action, the final labels as
    // before.
    let provisional = mmgcn_ok(
        &[
            "segment",
            "--device",
            "cpu",
            "--stream",
            "--provisional",
            "10",
            "--output",
            "prov.json",
        ],
        &d,
    );
    let changes = provisional
        .lines()
        .filter(|l| l.contains("provisional:"))
        .count();
    let finals = provisional
        .lines()
        .filter(|l| l.trim_start().starts_with("frame ") && !l.contains("provisional:"))
        .count();
    assert!(changes >= 5, "{changes} provisional changes: {provisional}");
    assert_eq!(finals, frames, "one line per final label: {provisional}");
    assert_eq!(labels("off.json"), labels("prov.json"));
    let whole = mmgcn_ok(
        &[
            "segment",
            "--device",
            "cpu",
            "--window",
            "0",
            "--output",
            "whole.json",
        ],
        &d,
    );
    assert!(whole.contains("each sequence whole"), "{whole}");
    assert_eq!(labels("whole.json").as_array().unwrap().len(), frames);
    for (args, said) in [
        (
            &["--window", "30", "--hop", "31"][..],
            "hop of 1 ..= window",
        ),
        (&["--window", "0", "--hop", "5"][..], "--hop: needs windows"),
        (
            &["--window", "0", "--stream"][..],
            "--stream: needs windows",
        ),
        (
            &["--stream", "--provisional", "120"][..],
            "below the window (120 frames)",
        ),
    ] {
        let out = mmgcn(&[&["segment", "--device", "cpu"][..], args].concat(), &d);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(said),
            "{args:?}: {err}"
        );
    }
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn the_authors_json_is_read_and_segmented() {
    let d = common::scratch_dir("json");
    let path = d.join("seq.json");
    std::fs::write(&path, sequence_json(40, |_| {}).to_string()).unwrap();
    let seq = read_json(&path, &Layout::bimacs()).unwrap();
    assert_eq!(seq.motion.shape(), &[1, 3, 40, 26, 1]);
    // y of frame 3, node 7 (channel 1): -(7) * 10; the confidence is dropped.
    assert_eq!(seq.motion.data()[(40 + 3) * 26 + 7], -70.0);
    assert_eq!(seq.labels.as_ref().unwrap()[39], 3);
    mmgcn_ok(
        &[
            "segment", "--device", "cpu", "--input", "seq.json", "--output", "o.json", "--plot",
            "p.svg", "--scores",
        ],
        &d,
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("o.json")).unwrap()).unwrap();
    assert_eq!(json["sequences"][0]["scores"].as_array().unwrap().len(), 40);
    assert_eq!(
        json["sequences"][0]["scores"][0].as_array().unwrap().len(),
        14
    );
    assert!(d.join("p.svg").exists());
    // Its output scores against its own truth through `eval`.
    let e = mmgcn(
        &["eval", "--truth", "seq.json", "--pred", "o.json", "--json"],
        &d,
    );
    let text = String::from_utf8_lossy(&e.stdout);
    assert!(
        e.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&e.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    assert_eq!(v["frames"], 40);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn bad_sequence_files_are_one_line_errors() {
    let d = common::scratch_dir("bad");
    let cases: Vec<(&str, serde_json::Value, &str)> = vec![
        (
            "ragged.json",
            sequence_json(10, |v| {
                v["nodes"][4].as_array_mut().unwrap().pop();
            }),
            "frame 4 has 25 nodes, but the layout `bimacs` has 26",
        ),
        (
            "label.json",
            sequence_json(10, |v| v["label"][6] = serde_json::json!(14)),
            "label of frame 6 is 14",
        ),
        (
            "count.json",
            sequence_json(10, |v| {
                v["label"].as_array_mut().unwrap().pop();
            }),
            "9 labels for 10 frames",
        ),
        (
            "empty.json",
            serde_json::json!({"nodes": [], "label": []}),
            "at least one frame",
        ),
    ];
    for (name, json, want) in cases {
        std::fs::write(d.join(name), json.to_string()).unwrap();
        let out = mmgcn(
            &[
                "segment", "--device", "cpu", "--input", name, "--output", "x.json",
            ],
            &d,
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: {err}");
        assert!(err.contains(name) && err.contains(want), "{name}: {err}");
        assert!(!d.join("x.json").exists(), "{name}: nothing written");
    }
    let out = mmgcn(
        &["segment", "--device", "cpu", "--input", "missing.json"],
        &d,
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.json"));
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn eval_prints_one_json_object_in_either_variant() {
    let d = common::scratch_dir("eval");
    std::fs::write(d.join("gt.json"), "[[0,0,1,1,1,-1,2,2],[3,3,3,4]]").unwrap();
    std::fs::write(d.join("pred.json"), "[[0,1,1,1,1,2,2,2],[3,3,4,4]]").unwrap();
    for variant in ["standard", "authors"] {
        let text = mmgcn_ok(
            &[
                "eval",
                "--truth",
                "gt.json",
                "--pred",
                "pred.json",
                "--variant",
                variant,
                "--json",
            ],
            &d,
        );
        let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
        let keys = [
            "variant",
            "sequences",
            "frames",
            "accuracy",
            "f1_macro",
            "f1_weighted",
            "f1@10",
            "f1@25",
            "f1@50",
            "edit",
        ];
        assert_eq!(v.as_object().unwrap().len(), keys.len(), "{v}");
        for k in keys {
            assert!(!v[k].is_null(), "{variant}: {k} in {v}");
        }
        assert_eq!(v["variant"], variant);
        assert_eq!(v["sequences"], 2);
    }
    // Standard: 11 labelled frames of 12, 9 right (6 of 7, 3 of 4).
    let out = mmgcn(
        &[
            "eval",
            "--truth",
            "gt.json",
            "--pred",
            "pred.json",
            "--json",
        ],
        &d,
    );
    let v: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
    assert_eq!(v["frames"], 11);
    assert!(
        (v["accuracy"].as_f64().unwrap() - 100.0 * 9.0 / 11.0).abs() < 1e-9,
        "{v}"
    );
    // Bad truths: all -1, lengths that differ, a label out of range.
    std::fs::write(d.join("none.json"), "[-1,-1,-1]").unwrap();
    std::fs::write(d.join("three.json"), "[1,1,1]").unwrap();
    std::fs::write(d.join("two.json"), "[1,1]").unwrap();
    std::fs::write(d.join("big.json"), "[1,99,1]").unwrap();
    for (t, p, want) in [
        ("none.json", "three.json", "no labelled frame"),
        ("three.json", "two.json", "2 frames"),
        ("big.json", "three.json", "label 99"),
    ] {
        let out = mmgcn(&["eval", "--truth", t, "--pred", p], &d);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{t}: {err}");
        assert!(err.contains(want), "{t}: {err}");
        assert_eq!(err.lines().count(), 1, "one line: {err}");
    }
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn robustness_reports_each_level_and_refuses_bad_ones() {
    let d = common::scratch_dir("robust");
    let stdout = mmgcn_ok(
        &[
            "robustness",
            "--device",
            "cpu",
            "--levels",
            "0,0.25",
            "--plot",
            "r.svg",
        ],
        &d,
    );
    assert!(
        stdout.contains("       0%") && stdout.contains("      25%"),
        "{stdout}"
    );
    assert!(stdout.contains("built-in demo model"), "{stdout}");
    let svg = std::fs::read_to_string(d.join("r.svg")).unwrap();
    assert!(svg.contains("polyline") && svg.contains("F1@50"));
    let out = mmgcn(&["robustness", "--device", "cpu", "--levels", "1.5"], &d);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("1.5 is not a fraction"));
    std::fs::remove_dir_all(&d).ok();
}

/// (accuracy, F1@50) per removal level of `mmgcn robustness` run with `weights` on the built-in
/// demo scene.
fn robustness_rows(weights: &str, levels: &str, d: &std::path::Path) -> Vec<(f64, f64)> {
    let stdout = mmgcn_ok(
        &[
            "robustness",
            "--device",
            "cpu",
            "--weights",
            weights,
            "--levels",
            levels,
        ],
        d,
    );
    stdout
        .lines()
        .filter_map(|l| {
            let cells: Vec<&str> = l.split_whitespace().collect();
            match cells[..] {
                [level, acc, f1] if level.ends_with('%') => {
                    Some((acc.parse().ok()?, f1.parse().ok()?))
                }
                _ => None,
            }
        })
        .collect()
}

/// The demo model trained with node-drop augmentation (`models/demo_tfgcn_nodedrop.
/// safetensors`) keeps its segments with a fifth of the nodes removed, where the built-in model
/// trained on clean scenes loses them. Floors some ten points under what each scored on the
/// demo scene (node drop: 91.3% / F1@50 85.7 clean, 86.6% / 70.6 at 20%; built-in: 50.5% at
/// 20%).
#[test]
fn the_node_drop_demo_model_is_robust_to_removed_nodes() {
    let d = common::scratch_dir("nodedrop");
    let root = env!("CARGO_MANIFEST_DIR");
    let robust = robustness_rows(
        &format!("{root}/models/demo_tfgcn_nodedrop.safetensors"),
        "0,0.2",
        &d,
    );
    let clean = robustness_rows(
        &format!("{root}/models/demo_tfgcn.safetensors"),
        "0,0.2",
        &d,
    );
    assert_eq!((robust.len(), clean.len()), (2, 2), "{robust:?} {clean:?}");
    assert!(
        robust[0].0 >= 80.0 && robust[0].1 >= 75.0,
        "clean: {robust:?}"
    );
    assert!(
        robust[1].0 >= 76.0 && robust[1].1 >= 60.0,
        "20% removed: {robust:?}"
    );
    assert!(
        robust[1].0 >= clean[1].0 + 20.0,
        "20% removed: node drop {robust:?}, built-in {clean:?}"
    );
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn npz_windows_are_read_and_checked() {
    let d = common::scratch_dir("npz");
    let (n, t, v, c) = (2usize, 12usize, 26usize, 4usize);
    let data: Vec<f32> = (0..n * t * v * c)
        .map(|i| (i % 101) as f32 - 50.0)
        .collect();
    let labels: Vec<i64> = (0..n * t).map(|i| (i % 3) as i64).collect();
    let good = d.join("win.npz");
    write_npz(
        &good,
        &[
            NpyArray::f32("data", vec![n, t, v, c], &data),
            NpyArray::i64("label", vec![n, t], &labels),
        ],
    )
    .unwrap();
    let seqs = mmgcn::io::sequences::read_sequences(&good, &Layout::bimacs(), None, None).unwrap();
    assert_eq!(seqs.len(), 2);
    assert_eq!(seqs[1].motion.shape(), &[1, 3, t, v, 1]);
    // Window 1, frame 5, node 9, channel 2 (z): data[((1*t + 5)*v + 9)*c + 2].
    let want = data[((t + 5) * v + 9) * c + 2];
    assert_eq!(seqs[1].motion.data()[(2 * t + 5) * v + 9], want);
    assert_eq!(seqs[1].labels.as_ref().unwrap(), &labels[t..]);
    mmgcn_ok(&["segment", "--device", "cpu", "--input", "win.npz"], &d);
    // Bad ones: 25 nodes, a label 20, no `data`.
    write_npz(
        d.join("nodes.npz"),
        &[NpyArray::f32(
            "data",
            vec![n, t, 25, c],
            &data[..n * t * 25 * c],
        )],
    )
    .unwrap();
    let bad_labels: Vec<i64> = (0..n * t).map(|i| if i == 7 { 20 } else { 1 }).collect();
    write_npz(
        d.join("label.npz"),
        &[
            NpyArray::f32("data", vec![n, t, v, c], &data),
            NpyArray::i64("label", vec![n, t], &bad_labels),
        ],
    )
    .unwrap();
    write_npz(
        d.join("empty.npz"),
        &[NpyArray::i64("other", vec![1], &[7])],
    )
    .unwrap();
    for (file, want) in [
        ("nodes.npz", "expected (N >= 1, T >= 1, 26"),
        ("label.npz", "label of frame 7 is 20"),
        ("empty.npz", "no `data` array"),
    ] {
        let out = mmgcn(&["segment", "--device", "cpu", "--input", file], &d);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{file}: {err}");
        assert!(err.contains(file) && err.contains(want), "{file}: {err}");
    }
    std::fs::remove_dir_all(&d).ok();
}

/// A sequence of another layout (2-D coordinates, another node count) is refused by name
/// before any window is cut (it used to index past the input and panic); one shorter than a
/// window is segmented.
#[test]
fn segment_refuses_other_layouts_and_takes_short_sequences() {
    let d = common::scratch_dir("segment-layouts");
    let cases = [
        ([1, 2, 150, 20, 1], 2, "expected (N, 3, T, 26, 1)"),
        ([1, 3, 150, 20, 1], 2, "expected (N, 3, T, 26, 1)"),
        ([1, 3, 5, 26, 1], 0, ""),
    ];
    for (shape, code, said) in cases {
        let path = d.join(format!(
            "motion_{}x{}x{}.safetensors",
            shape[1], shape[2], shape[3]
        ));
        let motion = mmgcn::HostTensor::from_fn(shape.to_vec(), |i| (i % 97) as f32);
        mmgcn::io::safetensors::save_f32(&path, &[("motion", &motion)], &Default::default())
            .unwrap();
        let p = path.to_string_lossy().into_owned();
        let out = mmgcn(&["segment", "--device", "cpu", "--input", &p], &d);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(code), "{shape:?}: {stderr}");
        assert!(stderr.contains(said), "{shape:?}: {stderr}");
    }
    let _ = std::fs::remove_dir_all(d);
}

/// A .npy array as NumPy writes it (format 1.0, little-endian, C order).
fn npy(path: &std::path::Path, descr: &str, shape: &[usize], bytes: &[u8]) {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((header.len() as u16).to_le_bytes());
    out.extend(header.as_bytes());
    out.extend(bytes);
    std::fs::write(path, out).unwrap();
}

/// The authors' IKEA ASM setting end to end: their feeder's .npy (N, C, T, V, M) with labels
/// from a .npy, a checkpoint that carries the ikea layout, the output and the plot in its 32
/// class names; `info` prints the layout; another layout is refused.
#[test]
fn segment_reads_the_authors_ikea_npy_in_its_layout() {
    let d = common::scratch_dir("ikea-npy");
    let root = env!("CARGO_MANIFEST_DIR");
    let weights = format!("{root}/tests/fixtures/layouts/tfgcn_ikea_tiny_T29.weights.safetensors");
    let io = mmgcn::io::safetensors::WeightFile::open(format!(
        "{root}/tests/fixtures/layouts/tfgcn_ikea_tiny_T29.io.safetensors"
    ))
    .unwrap();
    let motion = &io.tensor("motion").unwrap(); // (2, 2, 29, 20, 1)
    let bytes: Vec<u8> = motion.data().iter().flat_map(|x| x.to_le_bytes()).collect();
    npy(&d.join("x.npy"), "<f4", motion.shape(), &bytes);
    let labels: Vec<u8> = (0..2 * 29i64)
        .flat_map(|i| ((i / 7) % 32).to_le_bytes())
        .collect();
    npy(&d.join("y.npy"), "<i8", &[2, 29], &labels);
    let args = [
        "segment",
        "--device",
        "cpu",
        "--weights",
        &weights,
        "--input",
        "x.npy",
        "--labels",
        "y.npy",
        "--output",
        "o.json",
        "--plot",
        "p.svg",
        "--fps",
        "25",
    ];
    let stdout = mmgcn_ok(&args, &d);
    assert!(stdout.contains("layout: ikea: 20 nodes"), "{stdout}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("o.json")).unwrap()).unwrap();
    assert_eq!(json["layout"], "ikea");
    assert_eq!(json["classes"].as_array().unwrap().len(), 32);
    assert_eq!(json["sequences"].as_array().unwrap().len(), 2);
    let ikea = Layout::ikea();
    for s in json["sequences"][0]["segments"].as_array().unwrap() {
        let label = s["label"].as_i64().unwrap();
        assert_eq!(s["name"], ikea.class_name(label), "{s}");
    }
    assert!(
        json["metrics"]["standard"]["accuracy"].is_number(),
        "{json}"
    );
    let svg = std::fs::read_to_string(d.join("p.svg")).unwrap();
    assert!(
        svg.contains("31 other") && svg.contains("s at 25 fps"),
        "the legend and the axis"
    );
    // `info` says the layout; a checkpoint that carries one refuses another.
    let info = mmgcn_ok(&["info", "--weights", &weights], &d);
    assert!(
        info.contains("layout: ikea") && info.contains("carried by the checkpoint"),
        "{info}"
    );
    // Refused, exit 2, naming why: another layout than the one carried, and labels that do
    // not fit (3 frames are not 29).
    npy(&d.join("short.npy"), "<i8", &[3], &labels[..24]);
    let refused = |extra: &[&str], want: &str| {
        let mut args = vec!["segment", "--device", "cpu", "--weights", &weights];
        args.extend(["--input", "x.npy"]);
        args.extend(extra);
        let out = mmgcn(&args, &d);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains(want), "{err}");
    };
    refused(&["--graph", "bimacs"], "carries the layout `ikea`");
    refused(&["--labels", "short.npy"], "expected [2, 29]");
    std::fs::remove_dir_all(&d).ok();
}

/// The humanoid demo model (`models/demo_pgcn_humanoid.safetensors`, trained on DeepMimic
/// clips by `training/mocap.py`) segments a BVH recording end to end: CMU's joint names
/// taken by its layout, 120 Hz resampled to its 30 fps (or to `--fps`), every label one of
/// its 13 actions. What it calls each frame is its opinion of a made-up motion, not scored.
#[test]
fn the_humanoid_demo_model_segments_a_bvh_recording() {
    let d = common::scratch_dir("bvh");
    std::fs::write(
        d.join("walk.bvh"),
        common::bvh::cmu_like(1201, 1.0 / 120.0, 3),
    )
    .unwrap();
    let weights = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/demo_pgcn_humanoid.safetensors"
    );
    for (fps, frames) in [(None, 301), (Some("60"), 601)] {
        let mut args = vec![
            "segment",
            "--device",
            "cpu",
            "--weights",
            weights,
            "--input",
            "walk.bvh",
            "--output",
            "o.json",
        ];
        args.extend(fps.iter().flat_map(|f| ["--fps", *f]));
        let stdout = mmgcn_ok(&args, &d);
        assert!(stdout.contains("layout: humanoid: 15 nodes"), "{stdout}");
        if fps.is_none() {
            let info = mmgcn_ok(&["info", "--weights", weights], &d);
            assert!(
                info.contains("motion capture (.bvh): resampled to 30 fps, scaled to a rest height of 1, recentred, joint names given for 15 nodes"),
                "{info}"
            );
        }
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join("o.json")).unwrap()).unwrap();
        let labels = json["sequences"][0]["labels"].as_array().unwrap();
        assert_eq!(labels.len(), frames, "{fps:?}");
        assert!(
            labels
                .iter()
                .all(|l| (0..13).contains(&l.as_i64().unwrap()))
        );
    }
    // A recording missing the layout's joints is refused, naming them: exit code 2.
    let text = common::bvh::cmu_like(10, 0.01, 3).replace("LeftForeArm", "LeftElbowless");
    std::fs::write(d.join("arm.bvh"), text).unwrap();
    let out = mmgcn(&["segment", "--weights", weights, "--input", "arm.bvh"], &d);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("`left_elbow` (tried LeftForeArm"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&d).ok();
}
