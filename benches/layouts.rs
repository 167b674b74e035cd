//! What a layout costs: the full-width TFGCN (and PGCN) forward of one 120-frame window on the
//! authors' bimacs layout (26 nodes, 3-D), the IKEA ASM layout (20 nodes, 2-D) and a 40-node
//! 3-D chain, side by side on the native CPU executor and on the test adapter (lavapipe here),
//! with the buffers each executor made during the timed forwards (none: the pools hold every
//! forward's tensors after the first).
//!
//! ```text
//! cargo bench --bench layouts -- [--reps 5]
//! ```
//!
//! The weights are seeded (`mmgcn::synthetic::layout_checkpoint`, the full-width names and
//! widths remapped to each layout). Before any timing, each layout's logits on each executor
//! are checked against the f64 reference (1e-3 relative), or the bench exits 1.

use std::sync::Arc;
use std::time::Instant;

use mmgcn::HostTensor;
use mmgcn::backend::{Backend, BackendImpl, Cpu, Gpu, Reference};
use mmgcn::device::{AdapterChoice, Context, DeviceOptions, KernelChoice};
use mmgcn::io::safetensors::WeightFile;
use mmgcn::layout::Layout;
use mmgcn::model::{Model, ModelKind};
use mmgcn::synthetic;
use mmgcn_reference::ErrorStats;

const T: usize = 120;

fn layouts() -> Vec<Layout> {
    vec![
        Layout::bimacs(),
        Layout::ikea(),
        synthetic::chain_layout(40, 3, 14).expect("a valid chain"),
    ]
}

struct Row {
    kind: ModelKind,
    layout: String,
    device: String,
    ms: f64,
    new_buffers: u64,
    rel: f64,
}

/// Median milliseconds of `reps` forwards after one warm-up, the buffers made during them,
/// and the logits' relative error against `want`.
fn time<B: Backend>(
    b: &B,
    model: &Model<B>,
    motion: &HostTensor,
    want: &HostTensor,
    reps: usize,
) -> (f64, u64, f64) {
    let got = model.run(b, motion, None).expect("forward");
    let rel = ErrorStats::between(got.data(), want.data()).rel;
    if !(rel <= 1e-3) {
        eprintln!(
            "{} is off the reference (rel {rel:.1e}): nothing timed",
            b.describe()
        );
        std::process::exit(1);
    }
    let before = b.buffer_stats().map_or(0, |s| s.allocations);
    let mut ms: Vec<f64> = (0..reps)
        .map(|_| {
            let t0 = Instant::now();
            model.run(b, motion, None).expect("forward");
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    let after = b.buffer_stats().map_or(0, |s| s.allocations);
    ms.sort_by(f64::total_cmp);
    (ms[ms.len() / 2], after - before, rel)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let reps = args
        .iter()
        .position(|a| a == "--reps")
        .and_then(|i| args.get(i + 1))
        .and_then(|r| r.parse().ok())
        .unwrap_or(5usize);
    let cpu = Cpu::new();
    let gpu = Context::with_options(
        &AdapterChoice::from_env().unwrap_or(AdapterChoice::Fallback),
        DeviceOptions {
            kernels: KernelChoice::Auto,
            ..Default::default()
        },
    )
    .map(|c| Gpu::new(Arc::new(c)))
    .map_err(|e| eprintln!("no adapter ({e}): the CPU executor only"))
    .ok();
    let mut rows = Vec::new();
    for kind in [ModelKind::Tfgcn, ModelKind::Pgcn] {
        let base = synthetic::checkpoint(kind, 1).expect("the seeded checkpoint");
        for layout in layouts() {
            rows.extend(measure(kind, &base, &layout, (&cpu, gpu.as_ref()), reps));
        }
    }
    print_table(&rows);
}

fn measure(
    kind: ModelKind,
    base: &WeightFile,
    layout: &Layout,
    (cpu, gpu): (&Cpu, Option<&Gpu>),
    reps: usize,
) -> Vec<Row> {
    let file = synthetic::layout_checkpoint(kind, base, layout, 1, synthetic::gain(kind))
        .expect("remapped");
    let motion = synthetic::layout_motion(1, 1, T, layout);
    let want = Model::load(&file, &Reference, None, Some(kind))
        .and_then(|m| m.run(&Reference, &motion, None))
        .expect("the reference forward");
    let mut rows = Vec::new();
    let mut row = |device: String, (ms, new_buffers, rel): (f64, u64, f64)| {
        rows.push(Row {
            kind,
            layout: layout.summary(),
            device,
            ms,
            new_buffers,
            rel,
        })
    };
    let m = Model::load(&file, cpu, None, Some(kind)).expect("load");
    row(cpu.describe(), time(cpu, &m, &motion, &want, reps));
    if let Some(g) = gpu {
        let m = Model::load(&file, g, None, Some(kind)).expect("load");
        row(g.describe(), time(g, &m, &motion, &want, reps));
    }
    rows
}

fn print_table(rows: &[Row]) {
    println!("| model | layout | executor | ms / window | vs bimacs | buffers made | rel. error |");
    println!("|---|---|---|---|---|---|---|");
    for r in rows {
        let base = rows
            .iter()
            .find(|b| b.kind == r.kind && b.device == r.device && b.layout.starts_with("bimacs"))
            .map_or(f64::NAN, |b| b.ms);
        println!(
            "| {} | {} | {} | {:.1} | {:.2}x | {} | {:.1e} |",
            r.kind,
            r.layout,
            r.device,
            r.ms,
            r.ms / base,
            r.new_buffers,
            r.rel
        );
    }
}
