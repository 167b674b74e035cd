//! `mmgcn scenes`: the generated training windows (the authors' npz layout) and whole
//! sequences (the authors' JSON) read back through the same readers `segment` uses, equal to
//! the generator's own output.

mod common;

use common::cli::{dir, mmgcn, mmgcn_ok};

use mmgcn::inputs::read_sequences;
use mmgcn::scenes::{scene, window_starts};

#[test]
fn windows_and_sequences_read_back_as_generated() {
    let d = dir("io");
    let stdout = mmgcn_ok(
        &[
            "scenes",
            "--seed",
            "40",
            "--count",
            "3",
            "--windows",
            "new/w.npz",
            "--window",
            "97",
            "--stride",
            "23",
            "--sequences",
            "seqs",
        ],
        &d,
    );
    let windows = read_sequences(&d.join("new/w.npz"), 26).unwrap();
    let mut expected = Vec::new();
    for seed in 40..43 {
        let s = scene(seed);
        let t = s.motion.shape()[2];
        for start in window_starts(t, 97, 23) {
            expected.push((s.clone(), start));
        }
        // The JSON keeps coordinates to 0.01 mm and every label.
        let back = read_sequences(&d.join(format!("seqs/scene_{seed}.json")), 26).unwrap();
        assert_eq!(back.len(), 1);
        assert_eq!(back[0].motion.shape(), s.motion.shape());
        assert_eq!(back[0].labels, s.labels);
        let worst = back[0]
            .motion
            .data()
            .iter()
            .zip(s.motion.data())
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(
            worst <= 0.0051,
            "seed {seed}: JSON coordinates off by {worst}"
        );
    }
    assert_eq!(windows.len(), expected.len());
    assert!(stdout.contains(&format!("wrote {} windows of 97 frames", expected.len())));
    for (w, (s, start)) in windows.iter().zip(&expected) {
        let t = s.motion.shape()[2];
        assert_eq!(w.motion.shape(), &[1, 3, 97, 26, 1]);
        assert_eq!(
            w.labels.as_deref().unwrap(),
            &s.labels.as_deref().unwrap()[*start..start + 97]
        );
        for (c, f, n) in [(0, 0, 4), (1, 50, 18), (2, 96, 25), (1, 13, 0)] {
            assert_eq!(
                w.motion.data()[(c * 97 + f) * 26 + n],
                s.motion.data()[(c * t + start + f) * 26 + n]
            );
        }
    }
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn scenes_without_an_output_or_with_zero_counts_are_refused() {
    let d = dir("bad");
    for (args, says) in [
        (&["scenes"][..], "nothing to write"),
        (
            &["scenes", "--count", "0", "--windows", "w.npz"][..],
            "must be at least 1",
        ),
        (
            &["scenes", "--window", "100000", "--windows", "w.npz"][..],
            "shorter than the 100000-frame window",
        ),
    ] {
        let out = mmgcn(args, &d);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{args:?}: {err}");
    }
    assert!(!d.join("w.npz").exists());
    std::fs::remove_dir_all(&d).ok();
}
