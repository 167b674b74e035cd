//! Threads and repeatability, on every executor: the handles a long-lived process shares are
//! `Send + Sync`; one model on one shared executor (one wgpu context, one CPU pool) run from 4
//! threads at once gives each thread the logits of a forward run alone, to the last bit;
//! repeated forwards of one input are bit-identical; and dropping and reloading a model 14
//! times makes no new buffers after the first cycle (device memory is bounded by one model).

mod common;

use common::fixtures;
use mmgcn::HostTensor;
use mmgcn::backend::{Backend, Cpu, Gpu, Reference};
use mmgcn::device::Context;
use mmgcn::model::Model;
use rand::Rng;

/// The executors are shared by the tests of this file, and one test counts their buffers:
/// the tests run one at a time (the threads are inside each test).
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

const CASES: [&str; 3] = ["pgcn_tiny_T26", "tfgcn_tiny_T23", "mmgcn_tiny_T27"];

fn load<B: Backend>(b: &B, case: &str) -> Model<B> {
    Model::load(&fixtures::tiny(case).weights, b, None, None).unwrap()
}

/// Seeded motion (2, 3, T, 26, 1) and, for MMGCN, images (2, 3, I, 96, 128).
fn input<B: Backend>(model: &Model<B>, seed: u64, t: usize) -> (HostTensor, Option<HostTensor>) {
    let mut r = common::rng(seed);
    let motion = HostTensor::from_fn([2, 3, t, 26, 1], |_| r.random_range(-1.0f32..1.0));
    let image = model.takes_images().then(|| {
        let count = mmgcn::io::frames::sampled_frames(t).len();
        HostTensor::from_fn([2, 3, count, 96, 128], |_| r.random::<f32>())
    });
    (motion, image)
}

fn assert_bits_equal(what: &str, got: &HostTensor, want: &HostTensor) {
    assert_eq!(got.shape(), want.shape(), "{what}: shape");
    let differ = got
        .data()
        .iter()
        .zip(want.data())
        .filter(|(a, b)| a.to_bits() != b.to_bits())
        .count();
    assert_eq!(
        differ,
        0,
        "{what}: {differ} of {} logits differ",
        got.numel()
    );
}

#[test]
fn shared_handles_are_send_and_sync() {
    fn send_sync<T: Send + Sync>() {}
    send_sync::<Context>();
    send_sync::<Gpu>();
    send_sync::<Cpu>();
    send_sync::<Reference>();
    send_sync::<Model<Gpu>>();
    send_sync::<Model<Cpu>>();
    send_sync::<Model<Reference>>();
    fn send<T: Send>() {}
    send::<mmgcn::segmenter::Segmenter<Gpu>>();
    send::<mmgcn::segmenter::Segmenter<Cpu>>();
}

/// 4 threads, 3 forwards each, each thread its own input (so a buffer that one thread's
/// forward took from another's would show), against the same forwards run one by one.
fn forwards_from_four_threads_match_serial<B: Backend + Sync>(b: &B)
where
    B::Tensor: Send + Sync,
{
    let _turn = serial();
    for case in CASES {
        let model = load(b, case);
        let t = 23 + CASES.iter().position(|c| *c == case).unwrap() * 7;
        let inputs: Vec<_> = (0..4).map(|i| input(&model, 100 + i, t)).collect();
        let alone: Vec<HostTensor> = inputs
            .iter()
            .map(|(m, i)| model.run(b, m, i.as_ref()).unwrap())
            .collect();
        let together: Vec<Vec<HostTensor>> = std::thread::scope(|s| {
            let handles: Vec<_> = inputs
                .iter()
                .map(|(m, i)| {
                    let model = &model;
                    s.spawn(move || {
                        (0..3)
                            .map(|_| model.run(b, m, i.as_ref()).unwrap())
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        for (thread, (runs, want)) in together.iter().zip(&alone).enumerate() {
            for (k, got) in runs.iter().enumerate() {
                assert_bits_equal(&format!("{case}: thread {thread}, forward {k}"), got, want);
            }
        }
    }
}

fn repeated_forwards_are_bit_identical<B: Backend>(b: &B) {
    let _turn = serial();
    for case in CASES {
        let model = load(b, case);
        let (motion, image) = input(&model, 7, 31);
        let first = model.run(b, &motion, image.as_ref()).unwrap();
        for k in 1..5 {
            let again = model.run(b, &motion, image.as_ref()).unwrap();
            assert_bits_equal(&format!("{case}: forward {k}"), &again, &first);
        }
    }
}

/// Load, run and drop each model 15 times (45 in all): after the first three cycles of each,
/// no buffer is made (the executors recycle buffers, so memory stays what those needed).
fn reloading_models_makes_no_new_buffers<B: Backend>(b: &B) {
    let _turn = serial();
    for case in CASES {
        let cycle = || {
            let model = load(b, case);
            let (motion, image) = input(&model, 3, 29);
            model.run(b, &motion, image.as_ref()).unwrap();
        };
        // Three cycles to settle: a pool that hands a request the smallest free buffer that
        // fits (the CPU executor's) reaches its fixed point a cycle after one that recycles
        // by exact size (TFGCN: one more buffer in cycle 3, then none over 40 more).
        for _ in 0..3 {
            cycle();
        }
        let Some(before) = b.buffer_stats() else {
            return;
        };
        // A pool that grew per cycle would show within a dozen; more cycles cost lavapipe
        // seconds each and show no more.
        for _ in 0..12 {
            cycle();
        }
        let after = b.buffer_stats().unwrap();
        assert_eq!(
            (after.allocations, after.allocated_bytes),
            (before.allocations, before.allocated_bytes),
            "{case}: 12 more load / forward / drop cycles made buffers"
        );
    }
}

/// On the wgpu executor, the bytes handed out return to where they were once a model is gone.
#[test]
fn dropping_a_model_returns_its_device_memory() {
    let Some(g) = common::gpu() else { return };
    let _turn = serial();
    let ctx = g.context();
    let start = ctx.stats().pool.in_use_bytes;
    for case in CASES {
        let model = load(&g, case);
        let (motion, image) = input(&model, 5, 25);
        model.run(&g, &motion, image.as_ref()).unwrap();
        assert!(
            ctx.stats().pool.in_use_bytes > start,
            "{case}: the weights hold memory"
        );
        drop(model);
        ctx.submit().unwrap();
        assert_eq!(
            ctx.stats().pool.in_use_bytes,
            start,
            "{case}: memory still held"
        );
    }
}

per_executor!(
    kernel_independent;
    forwards_from_four_threads_match_serial,
    repeated_forwards_are_bit_identical,
    reloading_models_makes_no_new_buffers,
);
