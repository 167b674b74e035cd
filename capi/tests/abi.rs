//! The C ABI called as C calls it (through the exported functions), for what the header
//! promises about threads: one model serving forwards from several threads at once gives
//! each thread the logits it gives alone, to the bit; a segmenter moved to another thread
//! goes on; each thread has its own last error. And every handle argument refuses NULL.

use std::ffi::{CStr, c_char};
use std::ptr::{null, null_mut};

use mmgcn_capi::*;

/// A raw handle that may cross threads as the header says it may.
struct Shared<T>(*mut T);
impl<T> Clone for Shared<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for Shared<T> {}
unsafe impl<T> Send for Shared<T> {}
unsafe impl<T> Sync for Shared<T> {}

fn last_error() -> String {
    unsafe { CStr::from_ptr(mmgcn_last_error()) }
        .to_string_lossy()
        .into_owned()
}

fn ok(status: MmgcnStatus) {
    assert_eq!(status, MmgcnStatus::Ok, "{}", last_error());
}

/// The demo model on `device` (None when that device is not here).
fn demo_model(device: &str) -> Option<*mut MmgcnModel> {
    let (mut bytes, mut len) = (null(), 0);
    let mut options = null_mut();
    let mut model = null_mut();
    unsafe {
        ok(mmgcn_demo_weights(&mut bytes, &mut len));
        ok(mmgcn_options_new(&mut options));
        let device = std::ffi::CString::new(device).unwrap();
        ok(mmgcn_options_set_device(options, device.as_ptr()));
        let status = mmgcn_model_open_bytes(bytes, len, options, &mut model);
        mmgcn_options_free(options);
        if status == MmgcnStatus::DeviceError && std::env::var("CI").as_deref() != Ok("true") {
            eprintln!("skipped: {}", last_error());
            return None;
        }
        ok(status);
    }
    Some(model)
}

fn counts(model: *const MmgcnModel) -> (usize, usize, usize) {
    let (mut c, mut v, mut k) = (0, 0, 0);
    unsafe {
        ok(mmgcn_model_channels(model, &mut c));
        ok(mmgcn_model_nodes(model, &mut v));
        ok(mmgcn_model_classes(model, &mut k));
    }
    (c, v, k)
}

/// Seeded motion (1, C, T, V, 1), T off every window and tile size.
fn motion(seed: u64, c: usize, t: usize, v: usize) -> Vec<f32> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..c * t * v)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            ((x >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 400.0
        })
        .collect()
}

fn forward(model: *const MmgcnModel, x: &[f32], shape: &[usize; 5]) -> Vec<f32> {
    let tensor = MmgcnTensor {
        data: x.as_ptr(),
        len: x.len(),
        shape: shape.as_ptr(),
        rank: 5,
    };
    let mut len = 0;
    unsafe {
        ok(mmgcn_model_logits_len(model, shape.as_ptr(), 5, &mut len));
        let mut out = vec![f32::NAN; len];
        ok(mmgcn_model_forward(
            model,
            &tensor,
            null(),
            out.as_mut_ptr(),
            len,
        ));
        out
    }
}

fn forwards_from_threads(device: &str) {
    let Some(model) = demo_model(device) else {
        return;
    };
    let (c, v, _) = counts(model);
    let t = 53;
    let inputs: Vec<Vec<f32>> = (0..4).map(|s| motion(s, c, t, v)).collect();
    let shape = [1, c, t, v, 1];
    let alone: Vec<Vec<f32>> = inputs.iter().map(|x| forward(model, x, &shape)).collect();
    let shared = Shared(model);
    std::thread::scope(|s| {
        for (x, want) in inputs.iter().zip(&alone) {
            s.spawn(move || {
                let m = shared;
                for _ in 0..3 {
                    let got = forward(m.0, x, &shape);
                    assert!(
                        got.iter()
                            .zip(want)
                            .all(|(a, b)| a.to_bits() == b.to_bits()),
                        "a forward beside others differs from the one alone"
                    );
                }
            });
        }
    });
    unsafe { mmgcn_model_free(model) };
}

#[test]
fn one_model_serves_forwards_from_several_threads_on_the_cpu_executor() {
    forwards_from_threads("cpu");
}

#[test]
fn one_model_serves_forwards_from_several_threads_on_the_fallback_adapter() {
    forwards_from_threads("fallback");
}

#[test]
fn a_segmenter_moved_to_another_thread_goes_on() {
    let model = demo_model("cpu").unwrap();
    let (c, v, k) = counts(model);
    let mut seg = null_mut();
    unsafe { ok(mmgcn_segmenter_new(model, 20, 5, null(), &mut seg)) };
    let push = move |seg: *mut MmgcnSegmenter, seed: u64| -> (usize, usize) {
        // Nine random frames (F, C, V): the same count of values as (C, 9, V).
        let x = motion(seed, c, 9, v);
        let shape = [9, c, v];
        let frames = MmgcnTensor {
            data: x.as_ptr(),
            len: x.len(),
            shape: shape.as_ptr(),
            rank: 3,
        };
        let mut done = MmgcnLabels {
            start: 0,
            len: 0,
            classes: 0,
            labels: null(),
            scores: null(),
        };
        unsafe {
            ok(mmgcn_segmenter_push(
                seg,
                &frames,
                null(),
                &mut done,
                null_mut(),
            ))
        };
        (done.start, done.len)
    };
    push(seg, 1);
    let moved = Shared(seg);
    let returned = std::thread::spawn(move || {
        let s = moved;
        (0..4).map(|i| push(s.0, i + 2)).collect::<Vec<_>>()
    })
    .join()
    .unwrap();
    // 45 frames in; windows of 20 every 5: frames are final as windows pass them, in order.
    let mut next = 0;
    for (start, len) in returned {
        if len > 0 {
            assert_eq!(start, next);
            next += len;
        }
    }
    let mut rest = MmgcnLabels {
        start: 0,
        len: 0,
        classes: 0,
        labels: null(),
        scores: null(),
    };
    unsafe { ok(mmgcn_segmenter_finish(seg, &mut rest)) };
    assert_eq!(
        (rest.start, rest.start + rest.len, rest.classes),
        (next, 45, k)
    );
    unsafe {
        mmgcn_segmenter_free(seg);
        mmgcn_model_free(model);
    }
}

#[test]
fn each_thread_has_its_own_last_error() {
    let bad = c"no-such-precision";
    let mut options = null_mut();
    unsafe { ok(mmgcn_options_new(&mut options)) };
    let shared = Shared(options);
    std::thread::spawn(move || {
        let o = shared;
        let status = unsafe { mmgcn_options_set_precision(o.0, bad.as_ptr()) };
        assert_eq!(status, MmgcnStatus::InvalidArgument);
        assert!(
            last_error().contains("no-such-precision"),
            "{}",
            last_error()
        );
    })
    .join()
    .unwrap();
    assert_eq!(
        last_error(),
        "",
        "another thread's failure leaked into this one"
    );
    unsafe { mmgcn_options_free(options) };
}

#[test]
fn every_handle_and_out_pointer_refuses_null() {
    let model = demo_model("cpu").unwrap();
    let mut s: *const c_char = null();
    let mut n = 0usize;
    let mut b = false;
    let cases: Vec<(&str, MmgcnStatus)> = unsafe {
        vec![
            ("options_new", mmgcn_options_new(null_mut())),
            (
                "options_set_threads",
                mmgcn_options_set_threads(null_mut(), 2),
            ),
            (
                "options_set_kernels",
                mmgcn_options_set_kernels(null_mut(), c"auto".as_ptr()),
            ),
            (
                "options_set_layout",
                mmgcn_options_set_layout(null_mut(), c"bimacs".as_ptr()),
            ),
            (
                "model_open out",
                mmgcn_model_open(c"x.safetensors".as_ptr(), null(), null_mut()),
            ),
            ("demo_weights", mmgcn_demo_weights(null_mut(), &mut n)),
            ("model_kind", mmgcn_model_kind(null(), &mut s)),
            ("model_kind out", mmgcn_model_kind(model, null_mut())),
            ("model_device", mmgcn_model_device(null(), &mut s)),
            ("model_precision", mmgcn_model_precision(null(), &mut s)),
            ("model_layout", mmgcn_model_layout(null(), &mut s)),
            ("model_node_name", mmgcn_model_node_name(model, 999, &mut s)),
            ("model_nodes", mmgcn_model_nodes(null(), &mut n)),
            (
                "model_channels out",
                mmgcn_model_channels(model, null_mut()),
            ),
            (
                "model_takes_images",
                mmgcn_model_takes_images(null(), &mut b),
            ),
            (
                "model_logits_len",
                mmgcn_model_logits_len(model, null(), 5, &mut n),
            ),
            (
                "model_forward",
                mmgcn_model_forward(model, null(), null(), null_mut(), 0),
            ),
            (
                "model_segment",
                mmgcn_model_segment(
                    model,
                    null(),
                    null(),
                    120,
                    30,
                    4,
                    null_mut(),
                    0,
                    null_mut(),
                    0,
                ),
            ),
            (
                "label_segments",
                mmgcn_label_segments(null(), 3, null_mut(), 0, &mut n),
            ),
            (
                "sequences_read",
                mmgcn_sequences_read(c"x.json".as_ptr(), null(), null_mut()),
            ),
            ("sequences_count", mmgcn_sequences_count(null(), &mut n)),
            (
                "segmenter_new",
                mmgcn_segmenter_new(null(), 120, 30, null(), null_mut()),
            ),
            (
                "segmenter_push",
                mmgcn_segmenter_push(null_mut(), null(), null(), null_mut(), null_mut()),
            ),
            (
                "segmenter_finish",
                mmgcn_segmenter_finish(null_mut(), null_mut()),
            ),
            (
                "segmenter_latency_frames",
                mmgcn_segmenter_latency_frames(null(), &mut n),
            ),
        ]
    };
    for (what, status) in cases {
        assert_eq!(
            status,
            MmgcnStatus::InvalidArgument,
            "{what}: {}",
            last_error()
        );
        assert!(!last_error().is_empty(), "{what}: no message");
    }
    unsafe {
        ok(mmgcn_model_takes_images(model, &mut b));
        ok(mmgcn_model_layout(model, &mut s));
        let layout = CStr::from_ptr(s).to_str().unwrap();
        assert!(layout.contains("\"nodes\""), "{layout}");
        mmgcn_model_free(model);
    }
}

/// MMGCN through the C ABI: motion and camera frames in, the Rust API's logits out, to the
/// bit; without its frames, a bad-input error saying what it needs.
#[test]
fn mmgcn_forward_takes_images_and_equals_the_rust_api() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/fixtures/tiny/mmgcn_tiny_T27.weights.safetensors"
    );
    let c_path = std::ffi::CString::new(path).unwrap();
    let mut options = null_mut();
    let mut model = null_mut();
    let mut takes = false;
    unsafe {
        ok(mmgcn_options_new(&mut options));
        ok(mmgcn_options_set_device(options, c"cpu".as_ptr()));
        ok(mmgcn_model_open(c_path.as_ptr(), options, &mut model));
        mmgcn_options_free(options);
        ok(mmgcn_model_takes_images(model, &mut takes));
    }
    assert!(takes, "an MMGCN checkpoint takes images");
    let (c, v, _) = counts(model);
    let t = 37;
    let x = motion(5, c, t, v);
    let shape = [1, c, t, v, 1];
    let frames = mmgcn::io::frames::sampled_frames(t).len();
    let image_shape = [1, 3, frames, 48, 64];
    let pixels = motion(6, 1, 3 * frames * 48 * 64, 1)
        .iter()
        .map(|p| p / 400.0 + 0.5)
        .collect::<Vec<f32>>();
    let (m, i) = (
        MmgcnTensor {
            data: x.as_ptr(),
            len: x.len(),
            shape: shape.as_ptr(),
            rank: 5,
        },
        MmgcnTensor {
            data: pixels.as_ptr(),
            len: pixels.len(),
            shape: image_shape.as_ptr(),
            rank: 5,
        },
    );
    let mut len = 0;
    unsafe { ok(mmgcn_model_logits_len(model, shape.as_ptr(), 5, &mut len)) };
    let mut got = vec![f32::NAN; len];
    unsafe {
        let status = mmgcn_model_forward(model, &m, null(), got.as_mut_ptr(), len);
        assert_eq!(status, MmgcnStatus::BadInput);
        assert!(last_error().contains("camera frames"), "{}", last_error());
        ok(mmgcn_model_forward(model, &m, &i, got.as_mut_ptr(), len));
        mmgcn_model_free(model);
    }
    let file = mmgcn::weights::WeightFile::open(std::path::Path::new(path)).unwrap();
    let options = mmgcn::session::SessionOptions {
        device: "cpu".into(),
        ..Default::default()
    };
    let session = mmgcn::session::Session::open(&file, &options).unwrap();
    let want = session
        .forward(
            &mmgcn::HostTensor::new(shape.to_vec(), x.clone()),
            Some(&mmgcn::HostTensor::new(
                image_shape.to_vec(),
                pixels.clone(),
            )),
        )
        .unwrap();
    assert!(
        got.iter()
            .zip(want.data())
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "the C ABI's MMGCN logits differ from the Rust API's"
    );
}

/// Odd shapes through the ABI are statuses, never a panic (`INTERNAL`) nor a crash: another
/// rank, a zero-sized dimension, the wrong channel count, T shorter than the window, an empty
/// label list.
/// A NULL checkpoint is an argument error whatever its length, as every other NULL; a thread
/// count past the maximum is refused when it is set, before any thread starts.
#[test]
fn null_bytes_and_absurd_thread_counts_are_invalid_arguments() {
    let mut options = null_mut();
    let mut model = null_mut();
    unsafe {
        ok(mmgcn_options_new(&mut options));
        let status = mmgcn_model_open_bytes(null(), 0, options, &mut model);
        assert_eq!(status, MmgcnStatus::InvalidArgument, "{}", last_error());
        assert!(last_error().contains("NULL"), "{}", last_error());
        assert!(model.is_null());
        for absurd in [usize::MAX, 100_000, 1025] {
            let status = mmgcn_options_set_threads(options, absurd);
            assert_eq!(status, MmgcnStatus::InvalidArgument, "{absurd}");
            assert!(
                last_error().contains("1 to 1024 threads"),
                "{}",
                last_error()
            );
        }
        ok(mmgcn_options_set_threads(options, 2));
        ok(mmgcn_options_set_threads(options, 0));
        mmgcn_options_free(options);
    }
}

#[test]
fn odd_shapes_are_statuses_not_panics() {
    let model = demo_model("cpu").unwrap();
    let (c, v, _) = counts(model);
    let x = motion(9, c, 7, v);
    let cases: [(&str, Vec<usize>, MmgcnStatus); 4] = [
        ("rank 4", vec![1, c, 7, v], MmgcnStatus::InvalidArgument),
        ("zero frames", vec![1, c, 0, v, 1], MmgcnStatus::BadInput),
        (
            "2 channels",
            vec![1, 2, 7 * c / 2, v, 1],
            MmgcnStatus::BadInput,
        ),
        ("M = 2", vec![1, c, 7, v / 2, 2], MmgcnStatus::BadInput),
    ];
    for (what, shape, want) in cases {
        let len: usize = shape.iter().product();
        let t = MmgcnTensor {
            data: x.as_ptr(),
            len,
            shape: shape.as_ptr(),
            rank: shape.len(),
        };
        // No length for a shape the forward refuses: the same status, before any buffer.
        let mut need = 1;
        let sized =
            unsafe { mmgcn_model_logits_len(model, shape.as_ptr(), shape.len(), &mut need) };
        assert_eq!(sized, want, "{what}: logits_len: {}", last_error());
        assert_eq!(need, 1, "{what}: nothing written on a refusal");
        let mut out = vec![0f32; need];
        let status = unsafe { mmgcn_model_forward(model, &t, null(), out.as_mut_ptr(), need) };
        assert_eq!(status, want, "{what}: {}", last_error());
        // The kind is one of the status's, and says which error it was.
        let kind = mmgcn_last_error_kind();
        assert_eq!(mmgcn_error_kind_status(kind), want, "{what}: {kind:?}");
        assert_ne!(kind, MmgcnErrorKind::None, "{what}");
    }
    // T = 7 below a 120-frame window: one window of the whole sequence.
    let shape = [1, c, 7, v, 1];
    let t = MmgcnTensor {
        data: x.as_ptr(),
        len: x.len(),
        shape: shape.as_ptr(),
        rank: 5,
    };
    let mut labels = [-9i64; 7];
    unsafe {
        ok(mmgcn_model_segment(
            model,
            &t,
            null(),
            120,
            30,
            4,
            labels.as_mut_ptr(),
            7,
            null_mut(),
            0,
        ));
    }
    assert!(labels.iter().all(|&l| l >= 0), "{labels:?}");
    let mut n = 9;
    unsafe { ok(mmgcn_label_segments(null(), 0, null_mut(), 0, &mut n)) };
    assert_eq!(n, 0);
    unsafe { mmgcn_model_free(model) };
}

/// DeepMimic's humanoid joints as a BVH: a chain per limb, 3 frames at 60 Hz.
fn humanoid_bvh() -> String {
    let limbs: [(&str, &[&str]); 5] = [
        ("chest", &["neck"]),
        ("right_hip", &["right_knee", "right_ankle"]),
        ("left_hip", &["left_knee", "left_ankle"]),
        ("right_shoulder", &["right_elbow", "right_wrist"]),
        ("left_shoulder", &["left_elbow", "left_wrist"]),
    ];
    let mut text = String::from(
        "HIERARCHY\nROOT root\n{\nOFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n",
    );
    let mut channels = 6;
    for (first, rest) in limbs {
        for name in std::iter::once(first).chain(rest.iter().copied()) {
            text.push_str(&format!(
                "JOINT {name}\n{{\nOFFSET 0 -0.4 0.1\nCHANNELS 1 Zrotation\n"
            ));
            channels += 1;
        }
        text.push_str(&"}\n".repeat(rest.len() + 1));
    }
    text.push_str("}\nMOTION\nFrames: 3\nFrame Time: 0.0166667\n");
    for f in 0..3 {
        let row: Vec<String> = (0..channels)
            .map(|c| format!("{}", (f * c) as f64 * 0.5))
            .collect();
        text.push_str(&row.join(" "));
        text.push('\n');
    }
    text
}

#[test]
fn the_sequence_reader_takes_bvh_at_the_models_frame_rate() {
    let dir = std::env::temp_dir().join(format!("mmgcn-capi-bvh-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("r.bvh");
    std::fs::write(&path, humanoid_bvh()).unwrap();
    let weights = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../models/demo_pgcn_humanoid.safetensors"
    );
    let (mut options, mut model, mut seqs) = (null_mut(), null_mut(), null_mut());
    let mut motion = MmgcnTensor {
        data: null(),
        len: 0,
        shape: null(),
        rank: 0,
    };
    unsafe {
        ok(mmgcn_options_new(&mut options));
        ok(mmgcn_options_set_device(options, c"cpu".as_ptr()));
        let weights = std::ffi::CString::new(weights).unwrap();
        ok(mmgcn_model_open(weights.as_ptr(), options, &mut model));
        mmgcn_options_free(options);
        let path = std::ffi::CString::new(path.to_str().unwrap()).unwrap();
        ok(mmgcn_sequences_read(path.as_ptr(), model, &mut seqs));
        ok(mmgcn_sequences_motion(seqs, 0, &mut motion, null_mut()));
        // 3 frames at 60 Hz span 1/30 s: 2 frames at the layout's 30 fps, 15 nodes in 3-D.
        let shape = std::slice::from_raw_parts(motion.shape, motion.rank);
        assert_eq!(shape, [1, 3, 2, 15, 1]);
        mmgcn_sequences_free(seqs);
        mmgcn_model_free(model);
    }
    std::fs::remove_dir_all(&dir).ok();
}
