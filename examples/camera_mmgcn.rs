//! Render a generated scene's camera frames and segment it with the MMGCN demo model, which
//! reads them beside the motion: the multi-modal path from Rust, on the native CPU executor.
//!
//! ```text
//! cargo run --release --example camera_mmgcn [-- SEED [OUT.png]]
//! ```
//! With no seed it uses the built-in demo scene; with OUT.png it also writes the scene's first
//! sampled frame (frame 15) there.

use mmgcn::backend::Cpu;
use mmgcn::io::safetensors::WeightFile;
use mmgcn::metrics::{accuracy, argmax_frames};
use mmgcn::model::Model;
use mmgcn::scenes::camera::Camera;
use mmgcn::scenes::{DEMO_SEED, demo_scene, scene};

fn main() -> mmgcn::Result<()> {
    let mut args = std::env::args().skip(1);
    let seed: u64 = match args.next() {
        Some(s) => s.parse().map_err(|_| mmgcn::Error::Invalid {
            what: "SEED".into(),
            message: format!("expected a whole number, found `{s}`"),
        })?,
        None => DEMO_SEED,
    };
    let scene = if seed == DEMO_SEED {
        demo_scene()
    } else {
        scene(seed)
    };
    // The demo model was trained on 120x160 frames; Camera::PAPER is the paper's 480x640.
    let camera = Camera::TRAINING;
    let frames = camera.sampled(seed, &scene.motion); // (1, 3, Ti, 120, 160), 1 fps
    if let Some(out) = args.next() {
        let rgb = camera.render(seed, &scene.motion, 15);
        image::RgbImage::from_raw(camera.width as u32, camera.height as u32, rgb)
            .expect("H x W x 3 bytes")
            .save(&out)
            .map_err(|e| mmgcn::Error::Invalid {
                what: out.clone(),
                message: format!("could not write the PNG: {e}"),
            })?;
        println!("wrote frame 15 to {out}");
    }
    let weights = concat!(env!("CARGO_MANIFEST_DIR"), "/models/demo_mmgcn.safetensors");
    let cpu = Cpu::new();
    let model = Model::load(&WeightFile::open(weights)?, &cpu, None, None)?;
    // motion (1, 3, T, 26, 1) and frames (1, 3, Ti, H, W) -> logits (1, 14, T).
    let logits = model.run(&cpu, &scene.motion, Some(&frames))?;
    let labels = argmax_frames(&logits)?;
    let truth = scene.labels.as_deref().unwrap_or_default();
    println!(
        "{}: {} frames, {} camera frames of {}x{}; MMGCN demo model, whole sequence: {:.1}% of \
         the frames right",
        scene.name,
        labels.len(),
        frames.shape()[2],
        camera.height,
        camera.width,
        100.0 * accuracy(&labels, truth)
    );
    Ok(())
}
