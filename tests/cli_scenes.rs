//! `mmgcn scenes`: the generated training windows (the authors' npz layout) and whole
//! sequences (the authors' JSON) read back through the same readers `segment` uses, equal to
//! the generator's own output.

mod common;

use common::cli::{mmgcn, mmgcn_ok};

use mmgcn::io::sequences::read_sequences;
use mmgcn::layout::Layout;
use mmgcn::scenes::{scene, window_starts};

#[test]
fn windows_and_sequences_read_back_as_generated() {
    let d = common::scratch_dir("io");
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
    let windows = read_sequences(&d.join("new/w.npz"), &Layout::bimacs(), None, None).unwrap();
    let mut expected = Vec::new();
    for seed in 40..43 {
        let s = scene(seed);
        let t = s.motion.shape()[2];
        for start in window_starts(t, 97, 23) {
            expected.push((s.clone(), start));
        }
        // The JSON keeps coordinates to 0.01 mm and every label.
        let back = read_sequences(
            &d.join(format!("seqs/scene_{seed}.json")),
            &Layout::bimacs(),
            None,
            None,
        )
        .unwrap();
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
    let d = common::scratch_dir("bad");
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
        (
            &["scenes", "--windows", "w.npz", "--frames", "100000x640"][..],
            "each side 1 to 4096 pixels",
        ),
        (
            &["scenes", "--windows", "w.npz", "--frames", "480-640"][..],
            "expected HxW",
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

/// The `path` (N, T) array of an npz written by `scenes --frames`: fixed-width UTF-32.
fn npz_strings(path: &std::path::Path, name: &str) -> (Vec<usize>, Vec<String>) {
    use std::io::Read;
    let mut zip = zip::ZipArchive::new(std::fs::File::open(path).unwrap()).unwrap();
    let mut bytes = Vec::new();
    zip.by_name(&format!("{name}.npy"))
        .unwrap()
        .read_to_end(&mut bytes)
        .unwrap();
    let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(&bytes[10..10 + len]).unwrap();
    let width: usize = header
        .split("'<U")
        .nth(1)
        .and_then(|s| s.split('\'').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("not a <U array: {header}"));
    let dims = header
        .split("'shape': (")
        .nth(1)
        .unwrap()
        .split(')')
        .next()
        .unwrap();
    let shape: Vec<usize> = dims
        .split(',')
        .filter_map(|d| d.trim().parse().ok())
        .collect();
    let values = bytes[10 + len..]
        .chunks_exact(4 * width)
        .map(|item| {
            item.chunks_exact(4)
                .map(|c| u32::from_le_bytes(c.try_into().unwrap()))
                .take_while(|&c| c != 0)
                .map(|c| char::from_u32(c).unwrap())
                .collect()
        })
        .collect();
    (shape, values)
}

#[test]
fn camera_frames_are_written_where_the_authors_feeder_reads_them() {
    use mmgcn::io::frames::sampled_frames;
    use mmgcn::scenes::camera::Camera;
    let d = common::scratch_dir("frames");
    let stdout = mmgcn_ok(
        &[
            "scenes",
            "--seed",
            "7",
            "--count",
            "2",
            "--windows",
            "w.npz",
            "--window",
            "60",
            "--stride",
            "20",
            "--sequences",
            "seqs",
            "--frames",
            "24x32",
        ],
        &d,
    );
    assert!(stdout.contains("camera frames of 24x32"), "{stdout}");
    let cam = Camera {
        height: 24,
        width: 32,
    };
    let pixels = |p: &std::path::Path| image::open(p).unwrap().to_rgb8().into_raw();
    // Sequences: `color_path` has T entries, files at 15, 45, ... and null between.
    for seed in 7..9u64 {
        let s = scene(seed);
        let t = s.motion.shape()[2];
        let json = d.join(format!("seqs/scene_{seed}.json"));
        let doc: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let entries = doc["color_path"].as_array().unwrap();
        assert_eq!(entries.len(), t);
        let picks = sampled_frames(t);
        for (f, e) in entries.iter().enumerate() {
            if picks.contains(&f) {
                let file = d.join("seqs").join(e.as_str().unwrap());
                assert_eq!(pixels(&file), cam.render(seed, &s.motion, f), "frame {f}");
            } else {
                assert!(e.is_null(), "frame {f}: {e}");
            }
        }
        // Read back as `segment` reads it: the frames MMGCN sees, in [0, 1].
        let back = &read_sequences(&json, &Layout::bimacs(), None, None).unwrap()[0];
        let chosen = mmgcn::io::frames::select_frames(&back.frame_files, 0, t).unwrap();
        let loaded = mmgcn::io::frames::load_frames(&chosen, None).unwrap();
        assert_eq!(loaded.data(), cam.sampled(seed, &s.motion).data());
    }
    // Windows: `path` (N, T) names each window's frames 15 and 45, "" elsewhere.
    let (shape, paths) = npz_strings(&d.join("w.npz"), "path");
    let mut row = 0;
    for seed in 7..9u64 {
        let s = scene(seed);
        for start in window_starts(s.motion.shape()[2], 60, 20) {
            for f in 0..60 {
                let p = &paths[row * 60 + f];
                if f == 15 || f == 45 {
                    assert_eq!(
                        p,
                        &format!("w.frames/scene_{seed}/frame_{:06}.png", start + f)
                    );
                    assert_eq!(pixels(&d.join(p)), cam.render(seed, &s.motion, start + f));
                } else {
                    assert!(p.is_empty(), "window {row}, frame {f}: {p}");
                }
            }
            row += 1;
        }
    }
    assert_eq!(shape, vec![row, 60]);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn segment_runs_mmgcn_on_the_written_frames_and_names_a_missing_one() {
    let d = common::scratch_dir("mm");
    mmgcn_ok(
        &[
            "scenes",
            "--seed",
            "3",
            "--count",
            "1",
            "--sequences",
            "s",
            "--frames",
            "48x64",
        ],
        &d,
    );
    let weights = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/tiny/mmgcn_tiny_T27.weights.safetensors"
    );
    let run = |extra: &[&str]| {
        let mut args = vec![
            "segment",
            "--weights",
            weights,
            "--input",
            "s/scene_3.json",
            "--device",
            "cpu",
            "--output",
            "out.json",
        ];
        args.extend_from_slice(extra);
        mmgcn(&args, &d)
    };
    let ok = run(&[]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let out: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("out.json")).unwrap()).unwrap();
    let t = scene(3).motion.shape()[2];
    assert_eq!(out["sequences"][0]["labels"].as_array().unwrap().len(), t);
    std::fs::remove_file(d.join("out.json")).unwrap();
    // A sampled frame's file gone: the error names it and nothing is written.
    std::fs::remove_file(d.join("s/frames/scene_3/frame_000045.png")).unwrap();
    let gone = run(&[]);
    assert_eq!(gone.status.code(), Some(2));
    let err = String::from_utf8_lossy(&gone.stderr);
    assert!(err.contains("frame_000045.png"), "{err}");
    assert!(!d.join("out.json").exists());
    // The built-in scene's frames are rendered at --resize, within the camera's limit.
    let huge = mmgcn(
        &[
            "segment",
            "--weights",
            weights,
            "--device",
            "cpu",
            "--resize",
            "5000x64",
        ],
        &d,
    );
    assert_eq!(huge.status.code(), Some(2));
    let err = String::from_utf8_lossy(&huge.stderr);
    assert!(err.contains("5000x64") && err.contains("4096"), "{err}");
    std::fs::remove_dir_all(&d).ok();
}

/// `--layout ikea`: the scenes in the IKEA graph's form (20 nodes, 2-D pixels through the
/// scene camera, the scenes' 14 classes), read back in the `ikea_scenes` layout equal to
/// `scenes::ikea::ikea_style` of the generator's motion; camera frames are refused with it.
#[test]
fn scenes_in_the_ikea_layout_read_back_as_generated() {
    let d = common::scratch_dir("ikea");
    let args = [
        "scenes",
        "--layout",
        "ikea",
        "--seed",
        "7",
        "--count",
        "2",
        "--windows",
        "w.npz",
        "--sequences",
        "seqs",
    ];
    let stdout = mmgcn_ok(&args, &d);
    assert!(stdout.contains("layout: ikea_scenes: 20 nodes"), "{stdout}");
    let layout = mmgcn::scenes::ikea::layout();
    let windows = read_sequences(&d.join("w.npz"), &layout, None, None).unwrap();
    assert!(!windows.is_empty());
    assert_eq!(windows[0].motion.shape(), &[1, 2, 120, 20, 1]);
    let want = mmgcn::scenes::ikea::ikea_style(&scene(7).motion);
    let back = &read_sequences(&d.join("seqs/scene_7.json"), &layout, None, None).unwrap()[0];
    assert_eq!(back.motion.shape(), want.shape());
    let worst = back
        .motion
        .data()
        .iter()
        .zip(want.data())
        .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
    assert!(worst <= 0.005 + 1e-3, "pixels kept to 0.01: {worst}");
    assert_eq!(back.labels, scene(7).labels);
    // The bimacs reader refuses them (20 nodes, not 26).
    assert!(read_sequences(&d.join("w.npz"), &Layout::bimacs(), None, None).is_err());
    let out = mmgcn(
        &[
            "scenes",
            "--layout",
            "ikea",
            "--frames",
            "120x160",
            "--sequences",
            "f",
        ],
        &d,
    );
    assert_eq!(out.status.code(), Some(2));
    std::fs::remove_dir_all(&d).ok();
}

/// `mmgcn ARGS` on a pseudo-terminal (util-linux `script`), everything it wrote to it.
fn on_a_terminal(args: &[&str], cwd: &std::path::Path) -> String {
    let line = std::iter::once(env!("CARGO_BIN_EXE_mmgcn"))
        .chain(args.iter().copied())
        .collect::<Vec<_>>()
        .join(" ");
    let out = std::process::Command::new("script")
        .args(["-qec", &line, "/dev/null"])
        .current_dir(cwd)
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .output()
        .expect("util-linux `script` (Debian's bsdutils) gives the run a terminal");
    assert!(
        out.status.success(),
        "{line}: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn a_progress_bar_is_drawn_on_a_terminal_only_and_not_with_quiet() {
    let d = common::scratch_dir("progress");
    let args = ["scenes", "--count", "12", "--sequences", "seqs"];
    let shown = on_a_terminal(&args, &d);
    assert!(
        shown.contains("scenes [") && shown.contains("12/12 scenes"),
        "{shown}"
    );
    let quiet = on_a_terminal(&[&args[..], &["--quiet"]].concat(), &d);
    assert!(!quiet.contains("scenes ["), "{quiet}");
    assert!(quiet.contains("wrote 12 sequences"), "{quiet}");
    // Not a terminal (a pipe, as under CI or `2> log`): no bar, stderr empty.
    let piped = mmgcn(&args, &d);
    assert!(piped.status.success());
    assert!(
        piped.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&piped.stderr)
    );
}
