//! Motion capture: a BVH recording segmented by the humanoid demo model (PGCN at widths / 8,
//! trained on DeepMimic clips stitched by `training/mocap.py`). The file's joints become the
//! layout's 15 nodes by name, resampled to the model's 30 fps, scaled and recentred as its
//! layout says; the labels are what the model thinks of a recording it never saw.
//!
//! ```text
//! cargo run --release --example motion_capture -- recording.bvh
//! ```
//!
//! Without an argument it reads CMU's subject 1, trial 1, where Debian's `assimp-testmodels`
//! package puts it.

use std::process::ExitCode;

use mmgcn::backend::Cpu;
use mmgcn::io::safetensors::WeightFile;
use mmgcn::io::sequences::read_sequences;
use mmgcn::metrics::{argmax_frames, segments};
use mmgcn::model::Model;
use mmgcn::segmenter::{Windows, segment_windowed};

const CMU_01_01: &str = "/usr/share/assimp/models/BVH/01_01.bvh";

fn main() -> ExitCode {
    let path = std::env::args()
        .nth(1)
        .unwrap_or_else(|| CMU_01_01.to_string());
    if !std::path::Path::new(&path).exists() {
        eprintln!("usage: motion_capture RECORDING.bvh (no {path} here)");
        return ExitCode::from(2);
    }
    match run(&path) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(path: &str) -> mmgcn::Result<()> {
    let cpu = Cpu::new();
    let root = env!("CARGO_MANIFEST_DIR");
    let file = WeightFile::open(format!("{root}/models/demo_pgcn_humanoid.safetensors"))?;
    let model = Model::load(&file, &cpu, None, None)?;
    let layout = model.layout().clone();
    // None: the layout's own rate (30 fps).
    let recording = read_sequences(path.as_ref(), &layout, None, None)?.remove(0);
    let frames = recording.motion.shape()[2];
    println!("{path}: {frames} frames at 30 fps in {}", layout.summary());
    let logits = segment_windowed(&cpu, &model, &recording.motion, None, Windows::DEFAULT, 4)?;
    for s in segments(&argmax_frames(&logits)?, &[]) {
        println!(
            "  {:>6.2} s .. {:<6.2} s  {}",
            s.start as f64 / 30.0,
            s.end as f64 / 30.0,
            layout.class_name(s.label)
        );
    }
    Ok(())
}
