//! Segment a generated scene with the built-in demo model on the native CPU executor, from
//! Rust: what a robotics developer linking the crate does.
//!
//! ```text
//! cargo run --release --example segment_scene [-- SEED]
//! ```
//! With no seed it segments the built-in demo scene (pour, then cut).

use mmgcn::backend::Cpu;
use mmgcn::io::safetensors::WeightFile;
use mmgcn::metrics::{accuracy, segments};
use mmgcn::model::Model;

fn main() -> mmgcn::Result<()> {
    let scene = match std::env::args().nth(1) {
        Some(seed) => mmgcn::scenes::scene(seed.parse().unwrap_or(1)),
        None => mmgcn::scenes::demo_scene(),
    };
    let weights = concat!(env!("CARGO_MANIFEST_DIR"), "/models/demo_tfgcn.safetensors");
    let file = WeightFile::open(weights)?;
    let cpu = Cpu::new();
    let model = Model::load(&file, &cpu, None, None)?;
    // motion (1, 3, T, 26, 1) -> logits (1, 14, T); one label per frame by argmax.
    let logits = model.run(&cpu, &scene.motion, None)?;
    let (classes, t) = (logits.shape()[1], logits.shape()[2]);
    let labels: Vec<i64> = (0..t)
        .map(|f| {
            let score = |c: usize| logits.data()[c * t + f];
            (0..classes)
                .max_by(|&a, &b| score(a).total_cmp(&score(b)))
                .unwrap_or(0) as i64
        })
        .collect();
    println!("{} ({t} frames) on {} threads:", scene.name, cpu.threads());
    for s in segments(&labels, &[]) {
        println!("  frames {:>4} .. {:>4}  class {}", s.start, s.end, s.label);
    }
    if let Some(truth) = &scene.labels {
        println!("accuracy {:.2}%", 100.0 * accuracy(&labels, truth));
    }
    Ok(())
}
