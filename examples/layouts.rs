//! Layouts: a checkpoint that carries its own (the IKEA-graph demo model: 20 nodes in 2-D,
//! the scenes' 14 classes), a built-in one given to a checkpoint that carries none, and one
//! read from a JSON file (MediaPipe Pose's 33 landmarks and three objects).
//!
//! ```text
//! cargo run --release --example layouts
//! ```

use mmgcn::backend::Cpu;
use mmgcn::io::safetensors::WeightFile;
use mmgcn::layout::Layout;
use mmgcn::metrics::segments;
use mmgcn::model::Model;
use mmgcn::segmenter::{Windows, segment_windowed};

fn main() -> mmgcn::Result<()> {
    let cpu = Cpu::new();
    let root = env!("CARGO_MANIFEST_DIR");

    // 1. A checkpoint that carries its layout (training/export.py --graph wrote it).
    let file = WeightFile::open(format!("{root}/models/demo_pgcn_ikea.safetensors"))?;
    let model = Model::load(&file, &cpu, None, None)?;
    let layout = model.layout().clone();
    println!("{} in {}", model.kind(), layout.summary());
    // The built-in scene, as the IKEA graph's 20 nodes in 2-D pixels: (1, 2, T, 20, 1).
    let scene = mmgcn::scenes::demo_scene();
    let motion = mmgcn::scenes::ikea::ikea_style(&scene.motion);
    let logits = segment_windowed(&cpu, &model, &motion, None, Windows::DEFAULT, 4)?;
    let labels = mmgcn::metrics::argmax_frames(&logits)?;
    for s in segments(&labels, &[]) {
        println!(
            "  frames {:>4}..{:<4} {}",
            s.start,
            s.end,
            layout.class_name(s.label)
        );
    }

    // 2. A checkpoint without one: the built-in demo TFGCN, given bimacs by name. A layout
    //    that contradicts its tensors is refused, each contradiction named.
    let bare = WeightFile::from_bytes(mmgcn::model::DEMO_WEIGHTS, "demo weights")?;
    let bimacs = Model::load(&bare, &cpu, Some(&Layout::parse("bimacs")?), None)?;
    println!("\nthe demo TFGCN: {}", bimacs.layout().summary());
    if let Err(e) = Model::load(&bare, &cpu, Some(&Layout::ikea()), None) {
        println!("given the ikea layout instead:\n{e}");
    }

    // 3. A layout from a JSON file (docs/layouts.md): its graph is what a model of it uses.
    let mediapipe = Layout::parse(&format!("{root}/layouts/mediapipe_pose_objects.json"))?;
    println!("\n{}", mediapipe.summary());
    println!(
        "  input channels: {}; adjacency {:?}",
        mediapipe.channel_names().join(", "),
        mediapipe.graph().adjacency().shape()
    );
    Ok(())
}
