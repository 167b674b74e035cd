//! BVH motion capture through the sequence reader: positions by forward kinematics against
//! closed forms, resampling (whole and fractional steps), the layout's joint names, height
//! and recentring, and every refusal naming what is wrong.

mod common;

use std::path::PathBuf;

use common::bvh::{CMU_SKELETON, cmu_like};
use mmgcn::io::bvh::Bvh;
use mmgcn::io::sequences::read_sequences;
use mmgcn::layout::{Layout, MotionCapture};

fn write(name: &str, text: &str) -> PathBuf {
    let path = common::scratch_dir("bvh").join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// A root sliding along X by `step` per frame, and a child `length` out along X turning
/// about Y by `degrees_per_frame`: closed-form positions at every frame.
fn slide_and_turn(frames: usize, frame_time: f64, step: f64, degrees_per_frame: f64) -> String {
    let mut text = String::from(
        "HIERARCHY\nROOT base\n{\n OFFSET 0 1 0\n CHANNELS 3 Xposition Yposition Zposition\n \
         JOINT arm\n {\n  OFFSET 2 0 0\n  CHANNELS 1 Yrotation\n  End Site\n  {\n   OFFSET 3 0 0\n  }\n }\n}\n",
    );
    text.push_str(&format!(
        "MOTION\nFrames: {frames}\nFrame Time: {frame_time}\n"
    ));
    for f in 0..frames {
        text.push_str(&format!(
            "{} 0 0 {}\n",
            step * f as f64,
            degrees_per_frame * f as f64
        ));
    }
    text
}

fn layout(nodes: &[&str], mc: MotionCapture) -> Layout {
    Layout::new(
        "test",
        nodes.iter().map(|s| s.to_string()).collect(),
        Vec::new(),
        3,
        false,
        vec!["a".into()],
    )
    .unwrap()
    .with_motion_capture(mc)
    .unwrap()
}

/// (C, T, V) value of a (1, C, T, V, 1) motion.
fn at(motion: &mmgcn::HostTensor, c: usize, t: usize, v: usize) -> f32 {
    let s = motion.shape();
    motion.data()[(c * s[2] + t) * s[3] + v]
}

#[test]
fn positions_are_forward_kinematics_at_the_files_own_rate() {
    let path = write("turn.bvh", &slide_and_turn(9, 0.1, 0.5, 30.0));
    let l = layout(&["base", "arm", "arm_end"], MotionCapture::default());
    let seqs = read_sequences(&path, &l, None, None).unwrap();
    assert_eq!(seqs.len(), 1);
    let m = &seqs[0].motion;
    assert_eq!(m.shape(), [1, 3, 9, 3, 1]);
    assert!(seqs[0].labels.is_none());
    for f in 0..9 {
        let x = 0.5 * f as f64;
        let a = (30.0 * f as f64).to_radians();
        // The end is 3 along the arm's X, turned about Y: (3 cos a, 0, -3 sin a) from the arm.
        let want = [
            [x, 1.0, 0.0],
            [x + 2.0, 1.0, 0.0],
            [x + 2.0 + 3.0 * a.cos(), 1.0, -3.0 * a.sin()],
        ];
        for (v, p) in want.iter().enumerate() {
            for c in 0..3 {
                assert!(
                    (at(m, c, f, v) as f64 - p[c]).abs() < 1e-5,
                    "frame {f} node {v} axis {c}"
                );
            }
        }
    }
}

#[test]
fn resampling_takes_whole_and_fractional_steps() {
    // 101 frames at 100 Hz: 1 s. At 25 fps every 4th frame (26 frames), exactly.
    let text = slide_and_turn(101, 0.01, 0.25, 3.0);
    let path = write("resample.bvh", &text);
    let l = layout(&["base", "arm_end"], MotionCapture::default());
    let m = &read_sequences(&path, &l, None, Some(25.0)).unwrap()[0].motion;
    assert_eq!(m.shape()[2], 26);
    for k in 0..26 {
        let a = (3.0 * 4.0 * k as f64).to_radians();
        assert!(
            (at(m, 2, k, 1) as f64 + 3.0 * a.sin()).abs() < 1e-5,
            "frame {k}"
        );
    }
    // At 30 fps, source frames 0, 3.33, 6.67, ...: the root's X is linear in the frame, so
    // linear interpolation gives it exactly; floor(1 s * 30) + 1 = 31 frames.
    let m = &read_sequences(&path, &l, None, Some(30.0)).unwrap()[0].motion;
    assert_eq!(m.shape()[2], 31);
    for k in 0..31 {
        let s = (k as f64 * 100.0 / 30.0).min(100.0);
        assert!((at(m, 0, k, 0) as f64 - 0.25 * s).abs() < 1e-4, "frame {k}");
    }
    // The layout's rate when none is given; `fps` over it.
    let at_layout = layout(
        &["base"],
        MotionCapture {
            fps: Some(10.0),
            ..Default::default()
        },
    );
    assert_eq!(
        read_sequences(&path, &at_layout, None, None).unwrap()[0]
            .motion
            .shape()[2],
        11
    );
    assert_eq!(
        read_sequences(&path, &at_layout, None, Some(50.0)).unwrap()[0]
            .motion
            .shape()[2],
        51
    );
}

#[test]
fn the_humanoid_layout_takes_cmus_joints_scaled_and_recentred() {
    let text = cmu_like(241, 1.0 / 120.0, 7);
    let path = write("cmu.bvh", &text);
    let humanoid = Layout::humanoid();
    let seq = &read_sequences(&path, &humanoid, None, None).unwrap()[0];
    // 2 s at 120 Hz to the layout's 30 fps: 61 frames of 15 nodes.
    assert_eq!(seq.motion.shape(), [1, 3, 61, 15, 1]);
    let bvh = Bvh::parse(&text, "cmu").unwrap();
    // Each node's joint, by CMU's name: the shoulder is `RightArm`, not the clavicle.
    let cmu = [
        "Hips",
        "Spine1",
        "Neck",
        "RightUpLeg",
        "RightLeg",
        "RightFoot",
        "RightArm",
        "RightForeArm",
        "RightHand",
        "LeftUpLeg",
        "LeftLeg",
        "LeftFoot",
        "LeftArm",
        "LeftForeArm",
        "LeftHand",
    ];
    let joints: Vec<usize> = cmu.iter().map(|n| bvh.joint(n).unwrap()).collect();
    // Rest height of those joints: the neck (10 + 15 + 25 = 50 above the hips; the
    // shoulders at 45) to the feet (5 + 42 + 40 = 87 below): 137 cm, scaled to 1.
    let scale = 1.0 / (50.0 + 87.0);
    let root0 = bvh.positions(Some(0), &[0])[0];
    for k in [0, 17, 60] {
        let want = bvh.positions(Some(4 * k), &joints);
        for (v, p) in want.iter().enumerate() {
            let expect = [
                (p[0] - root0[0]) * scale,
                p[1] * scale,
                (p[2] - root0[2]) * scale,
            ];
            for c in 0..3 {
                let got = at(&seq.motion, c, k, v) as f64;
                assert!(
                    (got - expect[c]).abs() < 1e-5,
                    "frame {k} node {v} axis {c}: {got} vs {}",
                    expect[c]
                );
            }
        }
    }
    // Recentred: the first frame's root is at X = Z = 0, its height kept (scaled).
    assert_eq!(
        (at(&seq.motion, 0, 0, 0), at(&seq.motion, 2, 0, 0)),
        (0.0, 0.0)
    );
    assert!((at(&seq.motion, 1, 0, 0) as f64 - root0[1] * scale).abs() < 1e-6);
    assert_eq!(CMU_SKELETON.len(), bvh.joint_names().count());
}

#[test]
fn a_confidence_channel_is_full_confidence() {
    let path = write("conf.bvh", &slide_and_turn(3, 0.1, 1.0, 0.0));
    let l = Layout::new(
        "c",
        vec!["base".into()],
        Vec::new(),
        3,
        true,
        vec!["a".into()],
    )
    .unwrap();
    let m = &read_sequences(&path, &l, None, None).unwrap()[0].motion;
    assert_eq!(m.shape(), [1, 4, 3, 1, 1]);
    assert!((0..3).all(|t| at(m, 3, t, 0) == 1.0));
}

#[test]
fn joints_match_exactly_then_ignoring_case_in_the_order_named() {
    let path = write("case.bvh", &slide_and_turn(2, 0.1, 1.0, 0.0));
    let mc = MotionCapture {
        joints: vec![(
            "a".into(),
            vec!["missing".into(), "ARM".into(), "base".into()],
        )],
        ..Default::default()
    };
    let m = &read_sequences(&path, &layout(&["a"], mc), None, None).unwrap()[0].motion;
    // `ARM` is the arm (by case), tried before `base`: X = 2.
    assert_eq!(at(m, 0, 0, 0), 2.0);
}

fn error(path: &std::path::Path, l: &Layout, fps: Option<f64>) -> String {
    read_sequences(path, l, None, fps).unwrap_err().to_string()
}

#[test]
fn uncovered_layouts_and_bad_rates_are_refused_naming_what_is_wrong() {
    let path = write("refuse.bvh", &slide_and_turn(3, 0.1, 1.0, 0.0));
    let mc = MotionCapture {
        joints: vec![("hand".into(), vec!["Hand".into(), "wrist".into()])],
        ..Default::default()
    };
    let e = error(&path, &layout(&["base", "hand", "foot"], mc), None);
    for want in [
        "refuse.bvh",
        "2 of its nodes",
        "`hand` (tried Hand, wrist)",
        "`foot`",
        "base, arm, arm_end",
    ] {
        assert!(e.contains(want), "{want}: {e}");
    }
    let flat = Layout::new(
        "flat",
        vec!["base".into()],
        Vec::new(),
        2,
        false,
        vec!["a".into()],
    )
    .unwrap();
    assert!(error(&path, &flat, None).contains("takes 2-D input"));
    let l = layout(&["base"], MotionCapture::default());
    assert!(error(&path, &l, Some(5000.0)).contains("(0, 1000]"));
    // Any file: a rate outside (0, 1000] is refused before the file is read.
    let json = write("not-read.json", "{}");
    for fps in [0.0, -1.0, f64::NAN, 1e9] {
        assert!(
            error(&json, &l, Some(fps)).contains("a frame rate of"),
            "{fps}"
        );
    }
    // A day-long frame time at 1000 fps asks for far more frames than a recording needs.
    let long = write("long.bvh", &slide_and_turn(3, 86_400.0, 1.0, 0.0));
    let e = error(&long, &l, Some(1000.0));
    assert!(e.contains("values"), "{e}");
    // A height asks for a vertical extent, which a flat rest pose lacks.
    let mc = MotionCapture {
        height: Some(1.0),
        ..Default::default()
    };
    assert!(error(&path, &layout(&["base", "arm"], mc), None).contains("no vertical extent"));
    // Labels come with .npy files only.
    let e = read_sequences(&path, &l, Some(&path), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("separate labels"), "{e}");
}

#[test]
fn layouts_say_how_motion_capture_maps_and_keep_it_in_their_json() {
    let humanoid = Layout::humanoid();
    let mc = humanoid.motion_capture();
    assert_eq!(
        (mc.fps, mc.height, mc.recentre),
        (Some(30.0), Some(1.0), true)
    );
    assert_eq!(humanoid.joint_names(6)[..2], ["RightArm", "RightShoulder"]);
    assert_eq!(
        Layout::from_json(&humanoid.to_json(), "again").unwrap(),
        humanoid
    );
    // A layout without it writes none, so older readers read it as before.
    assert!(!Layout::bimacs().to_json().contains("motion_capture"));
    let bad = |mc: &str, want: &str| {
        let text = format!(
            r#"{{"name": "t", "nodes": ["a"], "coordinates": 3, "classes": ["x"], "motion_capture": {mc}}}"#
        );
        let e = Layout::from_json(&text, "t.json").unwrap_err().to_string();
        assert!(e.contains(want) && e.contains("t.json"), "{mc}: {e}");
    };
    bad(r#"{"fps": 0}"#, "(0, 1000]");
    bad(r#"{"fps": "30"}"#, "must be a number");
    bad(r#"{"height": -1}"#, "above 0");
    bad(r#"{"recentre": 1}"#, "true or false");
    bad(r#"{"joints": {"b": "B"}}"#, "`b`, which is not in `nodes`");
    bad(r#"{"joints": {"a": []}}"#, "non-empty joint names");
    bad(r#"{"joints": {"a": 3}}"#, "a joint name or a list");
    bad(r#"{"speed": 2}"#, "`motion_capture.speed`");
    bad("[]", "must be an object");
}
