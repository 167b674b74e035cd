//! Windowed and streaming segmentation (`mmgcn::segmenter`), on every executor, with the tiny
//! golden checkpoints of all three models on generated scenes: the blend is the mean of the
//! covering windows' logits (checked against windows run one by one here), the Segmenter's
//! labels and scores equal the offline windowed run's exactly whatever the push sizes, each
//! frame's label arrives within the stated latency, bad frames are refused by index without
//! harming the stream, and windows after the first allocate nothing.

mod common;

use common::fixtures;
use mmgcn::HostTensor;
use mmgcn::backend::Backend;
use mmgcn::model::Model;
use mmgcn::scenes::scene;
use mmgcn::segmenter::{
    Finalized, Provisional, Pushed, Segmenter, Windows, segment_windowed, segment_windowed_observed,
};
use rand::Rng;

/// The executors are shared by the tests of this file, and one of them counts buffers: they
/// run one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

const CASES: [&str; 3] = ["pgcn_tiny_T26", "tfgcn_tiny_T23", "mmgcn_tiny_T27"];

fn load<B: Backend>(b: &B, case: &str) -> Model<B> {
    let f = fixtures::tiny(case);
    Model::load(&f.weights, b, None, None).unwrap()
}

/// A generated scene's motion (1, 3, T, 26, 1), cut to `t` frames, and for MMGCN seeded 1 fps
/// images (1, 3, I, 96, 128) covering them.
fn input(model_takes_images: bool, seed: u64, t: usize) -> (HostTensor, Option<HostTensor>) {
    let s = scene(seed);
    let full = s.motion.shape()[2];
    assert!(full >= t, "scene {seed} has {full} frames, fewer than {t}");
    let v = s.motion.shape()[3];
    let motion = HostTensor::from_fn([1, 3, t, v, 1], |i| {
        let (c, rest) = (i / (t * v), i % (t * v));
        s.motion.data()[c * full * v + rest]
    });
    let image = model_takes_images.then(|| {
        let mut rng = common::rng(seed);
        let count = mmgcn::io::frames::sampled_frames(t).len();
        HostTensor::from_fn([1, 3, count, 96, 128], |_| rng.random::<f32>())
    });
    (motion, image)
}

/// Frames `a..b` of a (1, 3, T, V, 1) sequence as the Segmenter takes them, (F, 3, V).
fn frames(motion: &HostTensor, a: usize, b: usize) -> HostTensor {
    let (t, v) = (motion.shape()[2], motion.shape()[3]);
    HostTensor::from_fn([b - a, 3, v], |i| {
        let (f, rest) = (i / (3 * v), i % (3 * v));
        let (c, node) = (rest / v, rest % v);
        motion.data()[(c * t + a + f) * v + node]
    })
}

/// 1 fps images `a..b` of (1, 3, I, H, W) as the Segmenter takes them, (I, 3, H, W).
fn images(image: &HostTensor, a: usize, b: usize) -> HostTensor {
    let s = image.shape();
    let (count, plane) = (s[2], s[3] * s[4]);
    HostTensor::from_fn([b - a, 3, s[3], s[4]], |i| {
        let (k, rest) = (i / (3 * plane), i % (3 * plane));
        let (c, p) = (rest / plane, rest % plane);
        image.data()[(c * count + a + k) * plane + p]
    })
}

/// Streams the sequence in chunks of the given sizes (images pushed as soon as their motion
/// frame has arrived) and collects everything returned.
fn stream<B: Backend + Clone>(
    seg: &mut Segmenter<B>,
    motion: &HostTensor,
    image: Option<&HostTensor>,
    sizes: &mut impl FnMut() -> usize,
) -> (Vec<i64>, Vec<f32>) {
    let t = motion.shape()[2];
    let (mut at, mut img_at) = (0, 0);
    let (mut labels, mut scores) = (Vec::new(), Vec::new());
    let mut take = |done: Finalized, labels: &mut Vec<i64>| {
        assert_eq!(
            done.start,
            labels.len(),
            "labels come in order, none skipped"
        );
        labels.extend(done.labels);
        scores.extend(done.scores);
    };
    while at < t {
        let end = (at + sizes()).min(t);
        let imgs = image.map(|img| {
            // Image i is motion frame 15 + 30 i.
            let upto = (end + 14) / 30;
            let upto = upto.min(img.shape()[2]);
            let out = images(img, img_at, upto.max(img_at));
            img_at = upto.max(img_at);
            out
        });
        let imgs = imgs.filter(|i| i.shape()[0] > 0);
        let done = seg.push(&frames(motion, at, end), imgs.as_ref()).unwrap();
        take(done.finalized, &mut labels);
        at = end;
    }
    if let Some(img) = image.filter(|img| img_at < img.shape()[2]) {
        // Images not yet pushed (none when they came as their frames did).
        let rest = images(img, img_at, img.shape()[2]);
        let done = seg.push(&frames(motion, t, t), Some(&rest)).unwrap();
        take(done.finalized, &mut labels);
    }
    take(seg.finish().unwrap(), &mut labels);
    (labels, scores)
}

/// The offline run's mean logits, frame by frame, against windows run one at a time here.
fn blend_is_the_mean_of_windows<B: Backend + Clone>(b: &B) {
    let _one_at_a_time = serial();
    for case in CASES {
        let model = load(b, case);
        let (motion, image) = input(model.takes_images(), 7, 113);
        let w = Windows::new(46, 20).unwrap();
        let got = segment_windowed(b, &model, &motion, image.as_ref(), w, 2).unwrap();
        let starts = w.starts(113);
        assert_eq!(starts, vec![0, 20, 40, 60, 67]);
        // Observed: the same logits, and after each forward of two windows the frames reached.
        let mut reached = Vec::new();
        let observed = segment_windowed_observed(b, &model, &motion, image.as_ref(), (w, 2), |f| {
            reached.push(f)
        })
        .unwrap();
        assert_eq!(observed.data(), got.data(), "{case}");
        assert_eq!(reached, [66, 106, 113], "{case}");
        let classes = model.classes();
        let mut sum = vec![0f64; classes * 113];
        let mut count = [0u32; 113];
        for &s in &starts {
            let m = HostTensor::from_fn([1, 3, 46, 26, 1], |i| {
                let (c, rest) = (i / (46 * 26), i % (46 * 26));
                motion.data()[c * 113 * 26 + s * 26 + rest]
            });
            let img = image.as_ref().map(|img| {
                let i0 = (s + 15) / 30;
                let p = 96 * 128;
                let count = img.shape()[2];
                HostTensor::from_fn([1, 3, 2, 96, 128], |i| {
                    let (c, rest) = (i / (2 * p), i % (2 * p));
                    img.data()[(c * count + i0) * p + rest]
                })
            });
            let logits = model.run(b, &m, img.as_ref()).unwrap();
            for f in 0..46 {
                count[s + f] += 1;
                for c in 0..classes {
                    sum[c * 113 + s + f] += logits.data()[c * 46 + f] as f64;
                }
            }
        }
        for (i, &g) in got.data().iter().enumerate() {
            let want = sum[i] / count[i % 113] as f64;
            assert!(
                (g as f64 - want).abs() <= 1e-5 * (1.0 + want.abs()),
                "{case}: class {} frame {}: {g} vs the mean of its windows {want}",
                i / 113,
                i % 113
            );
        }
    }
}

/// Streamed in random chunks (1 to 17 frames), one frame at a time, and all at once, the
/// Segmenter returns exactly the offline run's labels and scores.
fn streaming_equals_offline<B: Backend + Clone>(b: &B) {
    let _one_at_a_time = serial();
    for case in CASES {
        let model = load(b, case);
        let mmgcn = model.takes_images();
        // 110 frames: five regular windows and a tail window; 40: shorter than one window.
        for (t, w) in [
            (110, Windows::new(46, 13).unwrap()),
            (40, Windows::new(46, 30).unwrap()),
        ] {
            let w = if mmgcn {
                Windows::new(w.window, 30).unwrap()
            } else {
                w
            };
            let (motion, image) = input(mmgcn, 11, t);
            let offline = segment_windowed(b, &model, &motion, image.as_ref(), w, 3).unwrap();
            let classes = model.classes();
            let mut rng = common::rng(t as u64);
            let mut chunkings: Vec<Box<dyn FnMut() -> usize>> = vec![
                Box::new(move || rng.random_range(1..=17)),
                Box::new(|| 1),
                Box::new(|| 10_000),
            ];
            // Provisional labels on or off, the final ones are the same.
            let provisional = Provisional {
                lag: 7,
                every_push: true,
            };
            let mut with = Some(
                Segmenter::new(b, &model, w)
                    .unwrap()
                    .with_provisional(provisional)
                    .unwrap(),
            );
            let mut seg = Segmenter::new(b, &model, w).unwrap();
            for (k, sizes) in chunkings.iter_mut().enumerate() {
                // Random chunks with provisional labels, then the others without.
                if k == 0 {
                    std::mem::swap(&mut seg, with.as_mut().unwrap());
                } else if k == 1 {
                    seg = with.take().unwrap();
                }
                let (labels, scores) = stream(&mut seg, &motion, image.as_ref(), sizes);
                assert_eq!(labels.len(), t, "{case} T {t}: every frame labelled once");
                for f in 0..t {
                    for c in 0..classes {
                        let (s, o) = (scores[f * classes + c], offline.data()[c * t + f]);
                        assert!(
                            s.to_bits() == o.to_bits(),
                            "{case} T {t} {w:?}: frame {f} class {c}: streamed {s}, offline {o}"
                        );
                    }
                }
                let want: Vec<i64> = (0..t)
                    .map(|f| {
                        (0..classes)
                            .max_by(|&a, &c| {
                                offline.data()[a * t + f].total_cmp(&offline.data()[c * t + f])
                            })
                            .unwrap() as i64
                    })
                    .collect();
                assert_eq!(labels, want, "{case} T {t}: labels");
            }
        }
    }
}

/// The logits (classes, len) of the window of `len` frames at `start`, run on its own.
fn window_logits<B: Backend>(
    b: &B,
    model: &Model<B>,
    motion: &HostTensor,
    start: usize,
    len: usize,
) -> Vec<f32> {
    let v = motion.shape()[3];
    let t = motion.shape()[2];
    let m = HostTensor::from_fn([1, 3, len, v, 1], |i| {
        let (c, rest) = (i / (len * v), i % (len * v));
        motion.data()[(c * t + start) * v + rest]
    });
    model.run(b, &m, None).unwrap().data().to_vec()
}

/// Pushed four frames at a time, each push's provisional labels start at the first frame not
/// final, end `lag` frames before the newest window's end (the newest frame, every push; the
/// last regular window's end, without extra windows), and score each frame by the mean of the
/// windows run so far that cover it (the regular ones and the newest, run here one by one).
fn provisional_labels_are_the_mean_of_the_windows_run<B: Backend + Clone>(b: &B) {
    let _one_at_a_time = serial();
    let model = load(b, "tfgcn_tiny_T23");
    let classes = model.classes();
    // 100 frames: five regular windows and a tail, every lag's provisional path.
    let (t, w) = (100, Windows::new(46, 13).unwrap());
    let (motion, _) = input(false, 17, t);
    for (lag, every_push) in [(0, true), (9, true), (5, false)] {
        let p = Provisional { lag, every_push };
        let mut seg = Segmenter::new(b, &model, w)
            .unwrap()
            .with_provisional(p)
            .unwrap();
        let mut finals = 0;
        let mut regular: Vec<usize> = Vec::new();
        // Four frames a push (a window a push on lavapipe is slow); any size works the same.
        for (k, f) in (0..t).step_by(4).enumerate() {
            let pushed = (f + 4).min(t);
            let Pushed {
                finalized,
                provisional,
            } = seg.push(&frames(&motion, f, pushed), None).unwrap();
            finals += finalized.labels.len();
            // The regular windows run so far: every one that fits.
            loop {
                let next = regular.last().map_or(0, |s| s + w.hop);
                if next + w.window > pushed {
                    break;
                }
                regular.push(next);
            }
            let covered = match (every_push, regular.last()) {
                (true, _) => pushed,
                (false, Some(s)) => s + w.window,
                (false, None) => 0,
            };
            let end = covered.saturating_sub(lag).max(finals);
            assert_eq!(
                provisional.start, finals,
                "{p:?} frame {f}: starts at the first not final"
            );
            assert_eq!(
                provisional.start + provisional.labels.len(),
                end,
                "{p:?} after frame {f}: provisional labels end {lag} before frame {covered}"
            );
            // Check the scores at a few pushes (each check runs every covering window).
            if k % 9 != 8 || provisional.labels.is_empty() {
                continue;
            }
            let newest = (every_push && regular.last().is_none_or(|s| s + w.window < pushed))
                .then(|| (pushed - w.window.min(pushed), w.window.min(pushed)));
            let mut runs: Vec<(usize, usize)> = regular.iter().map(|&s| (s, w.window)).collect();
            runs.extend(newest);
            let logits: Vec<_> = runs
                .iter()
                .map(|&(s, l)| window_logits(b, &model, &motion, s, l))
                .collect();
            for (k, fr) in (provisional.start..end).enumerate() {
                for c in 0..classes {
                    let covering: Vec<f64> = runs
                        .iter()
                        .zip(&logits)
                        .filter(|((s, l), _)| (*s..s + l).contains(&fr))
                        .map(|((s, l), lg)| lg[c * l + fr - s] as f64)
                        .collect();
                    let want = covering.iter().sum::<f64>() / covering.len() as f64;
                    let got = provisional.scores[k * classes + c] as f64;
                    assert!(
                        (got - want).abs() <= 1e-5 * want.abs().max(1.0),
                        "{p:?} after frame {f}: frame {fr} class {c}: {got} against {want}"
                    );
                }
            }
        }
    }
}

/// A lag of the window or more (where labels are final) is refused.
fn provisional_lag_below_the_window<B: Backend + Clone>(b: &B) {
    let model = load(b, "pgcn_tiny_T26");
    let seg = Segmenter::new(b, &model, Windows::new(40, 10).unwrap()).unwrap();
    let e = seg
        .with_provisional(Provisional {
            lag: 40,
            every_push: false,
        })
        .err()
        .expect("lag 40 of a 40-frame window refused")
        .to_string();
    assert!(
        e.contains("below the window (40 frames)") && e.contains("40"),
        "{e}"
    );
}

/// Four streams at once, one model shared by four Segmenters on four threads: each stream's
/// labels and scores are what it gets alone.
fn streams_run_concurrently<B: Backend + Clone + Send + Sync>(b: &B)
where
    B::Tensor: Send + Sync,
{
    let _one_at_a_time = serial();
    let model = load(b, "tfgcn_tiny_T23");
    let w = Windows::new(46, 13).unwrap();
    let inputs: Vec<HostTensor> = (0..4).map(|k| input(false, 30 + k, 120).0).collect();
    let alone: Vec<_> = inputs
        .iter()
        .map(|m| {
            stream(
                &mut Segmenter::new(b, &model, w).unwrap(),
                m,
                None,
                &mut || 1,
            )
        })
        .collect();
    let together: Vec<_> = std::thread::scope(|scope| {
        let handles: Vec<_> = inputs
            .iter()
            .map(|m| {
                let model = &model;
                scope.spawn(move || {
                    stream(
                        &mut Segmenter::new(b, model, w).unwrap(),
                        m,
                        None,
                        &mut || 1,
                    )
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (k, (a, t)) in alone.iter().zip(&together).enumerate() {
        assert_eq!(a.0, t.0, "stream {k}: labels");
        assert!(
            a.1.iter()
                .zip(&t.1)
                .all(|(x, y)| x.to_bits() == y.to_bits()),
            "stream {k}: scores differ from the stream run alone"
        );
    }
}

/// A sequence no longer than the window is one window: the whole-sequence forward.
fn one_window_is_the_whole_sequence<B: Backend + Clone>(b: &B) {
    let _one_at_a_time = serial();
    for case in CASES {
        let model = load(b, case);
        let (motion, image) = input(model.takes_images(), 3, 60);
        let whole = model
            .run(
                b,
                &motion,
                image
                    .as_ref()
                    .map(|i| {
                        // The whole-sequence forward takes exactly the sampled frames.
                        let s = i.shape();
                        let p = s[3] * s[4];
                        HostTensor::from_fn([1, 3, 2, 96, 128], |k| {
                            let (c, rest) = (k / (2 * p), k % (2 * p));
                            i.data()[c * s[2] * p + rest]
                        })
                    })
                    .as_ref(),
            )
            .unwrap();
        let w = Windows::new(120, 30).unwrap();
        let got = segment_windowed(b, &model, &motion, image.as_ref(), w, 1).unwrap();
        assert_eq!(got.shape(), whole.shape());
        for (g, want) in got.data().iter().zip(whole.data()) {
            assert!(
                (g - want).abs() <= 1e-6 * (1.0 + want.abs()),
                "{case}: {g} vs {want}"
            );
        }
    }
}

/// Pushing one frame at a time, frame f's label comes with frame f + W at the latest.
fn labels_arrive_within_the_latency<B: Backend + Clone>(b: &B) {
    let _one_at_a_time = serial();
    let model = load(b, "tfgcn_tiny_T23");
    let (motion, _) = input(false, 5, 130);
    let mut seg = Segmenter::new(b, &model, Windows::new(40, 15).unwrap()).unwrap();
    let latency = seg.latency_frames();
    assert_eq!(latency, 40);
    let mut have = 0;
    for f in 0..130 {
        let done = seg.push(&frames(&motion, f, f + 1), None).unwrap();
        have += done.finalized.labels.len();
        // After frame f arrived, every frame up to f - latency is labelled.
        assert!(
            have + latency > f,
            "after frame {f}: {have} labels, latency {latency}"
        );
    }
    have += seg.finish().unwrap().labels.len();
    assert_eq!(have, 130);
}

/// A frame with the wrong node count, a NaN coordinate, or an image of another size is an
/// error naming its index, and the stream goes on as if it had not been pushed.
fn bad_frames_are_refused_by_index<B: Backend + Clone>(b: &B) {
    let _one_at_a_time = serial();
    let model = load(b, "pgcn_tiny_T26");
    let (motion, _) = input(false, 9, 90);
    let w = Windows::new(30, 10).unwrap();
    let offline = segment_windowed(b, &model, &motion, None, w, 1).unwrap();
    let mut seg = Segmenter::new(b, &model, w).unwrap();
    let mut labels = Vec::new();
    for f in 0..90 {
        if f == 33 {
            let wrong = HostTensor::from_fn([1, 3, 25], |_| 0.0);
            let e = seg.push(&wrong, None).unwrap_err().to_string();
            assert!(
                e.contains("frame 33") && e.contains("(F, 3, 26)") && e.contains("[1, 3, 25]"),
                "{e}"
            );
            let mut nan = frames(&motion, f, f + 2);
            let mut data = nan.data().to_vec();
            data[3 * 26 + 26 + 4] = f32::NAN;
            nan = HostTensor::new(nan.shape().to_vec(), data);
            let e = seg.push(&nan, None).unwrap_err().to_string();
            assert!(
                e.contains("frame 34") && e.contains("node 4") && e.contains("NaN"),
                "{e}"
            );
            let img = HostTensor::from_fn([1, 3, 8, 8], |_| 0.5);
            let e = seg
                .push(&frames(&motion, f, f + 1), Some(&img))
                .unwrap_err()
                .to_string();
            assert!(e.contains("takes motion only"), "{e}");
        }
        labels.extend(
            seg.push(&frames(&motion, f, f + 1), None)
                .unwrap()
                .finalized
                .labels,
        );
    }
    labels.extend(seg.finish().unwrap().labels);
    let want: Vec<i64> = (0..90)
        .map(|f| {
            (0..14)
                .max_by(|&a, &c| offline.data()[a * 90 + f].total_cmp(&offline.data()[c * 90 + f]))
                .unwrap() as i64
        })
        .collect();
    assert_eq!(labels, want);

    let mm = load(b, "mmgcn_tiny_T27");
    let mut seg = Segmenter::new(b, &mm, Windows::new(46, 30).unwrap()).unwrap();
    let ok = HostTensor::from_fn([1, 3, 96, 128], |_| 0.5);
    seg.push(&frames(&motion, 0, 1), Some(&ok)).unwrap();
    let other = HostTensor::from_fn([1, 3, 48, 64], |_| 0.5);
    let e = seg
        .push(&frames(&motion, 1, 2), Some(&other))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("image 1") && e.contains("48x64") && e.contains("96x128"),
        "{e}"
    );
    assert_eq!(seg.frames(), 1, "nothing of a refused push is kept");
}

/// After the first window, windows allocate no buffer on the executor: neither the regular
/// ones nor, with provisional labels on every push, the window ending at the newest frame.
fn windows_after_the_first_allocate_nothing<B: Backend + Clone>(b: &B) {
    let _one_at_a_time = serial();
    // Every case without provisional labels; PGCN (the cheapest on lavapipe, where each push
    // is a forward) with them, on shorter windows.
    let provisional = Some(Provisional {
        lag: 0,
        every_push: true,
    });
    let runs = CASES
        .iter()
        .map(|c| (*c, None, 150, Windows::new(46, 30).unwrap()))
        .chain([(CASES[0], provisional, 40, Windows::new(16, 8).unwrap())]);
    for (case, p, t, w) in runs {
        let model = load(b, case);
        let (motion, image) = input(model.takes_images(), 13, t);
        let mut seg = Segmenter::new(b, &model, w).unwrap();
        if let Some(p) = p {
            seg = seg.with_provisional(p).unwrap();
        }
        let mut sizes = || 1;
        // Warm up: one whole stream, then count over a second.
        stream(&mut seg, &motion, image.as_ref(), &mut sizes);
        let Some(before) = b.buffer_stats() else {
            return;
        };
        stream(&mut seg, &motion, image.as_ref(), &mut sizes);
        let after = b.buffer_stats().unwrap();
        assert_eq!(
            after.allocations,
            before.allocations,
            "{case} (provisional {p:?}): a second stream made {} buffers",
            after.allocations - before.allocations
        );
    }
}

per_executor!(
    kernel_independent;
    blend_is_the_mean_of_windows,
    streaming_equals_offline,
    one_window_is_the_whole_sequence,
    labels_arrive_within_the_latency,
    bad_frames_are_refused_by_index,
    windows_after_the_first_allocate_nothing,
    provisional_labels_are_the_mean_of_the_windows_run,
    provisional_lag_below_the_window,
    streams_run_concurrently,
);
