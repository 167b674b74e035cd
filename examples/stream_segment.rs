//! Online segmentation, as a robot does it: frames arrive one at a time; each label is
//! printed as soon as it is final, and each change of the provisional action (10 frames after
//! the frame, a third of a second at 30 fps) as soon as it is seen, with the built-in demo
//! model on the native CPU executor.
//!
//! ```text
//! cargo run --release --example stream_segment [-- SEED]
//! ```
//! With no seed it streams the built-in demo scene (pour, then cut).

use mmgcn::HostTensor;
use mmgcn::backend::Cpu;
use mmgcn::io::safetensors::WeightFile;
use mmgcn::model::Model;
use mmgcn::segmenter::{Provisional, Segmenter, Windows};

fn main() -> mmgcn::Result<()> {
    let scene = match std::env::args().nth(1) {
        Some(seed) => mmgcn::scenes::scene(seed.parse().unwrap_or(1)),
        None => mmgcn::scenes::demo_scene(),
    };
    let weights = concat!(env!("CARGO_MANIFEST_DIR"), "/models/demo_tfgcn.safetensors");
    let file = WeightFile::open(weights)?;
    let cpu = Cpu::new();
    let model = Model::load(&file, &cpu, None, None)?;
    let layout = model.layout().clone();
    let lag = 10;
    let mut seg =
        Segmenter::new(&cpu, &model, Windows::DEFAULT)?.with_provisional(Provisional {
            lag,
            every_push: true,
        })?;
    println!(
        "a label is final {} frames after its frame arrives, provisional {lag} frames after",
        seg.latency_frames()
    );
    let mut shown = None;
    let (t, v) = (scene.motion.shape()[2], scene.motion.shape()[3]);
    let started = std::time::Instant::now();
    for f in 0..t {
        // What a tracker hands over each frame: the layout's channels (bimacs: xyz) of its
        // nodes (bimacs: 12 body joints and 14 objects).
        let c = layout.channels();
        let frame = HostTensor::from_fn([1, c, v], |i| {
            scene.motion.data()[(i / v) * t * v + f * v + i % v]
        });
        let pushed = seg.push(&frame, None)?;
        let (done, provisional) = (&pushed.finalized, &pushed.provisional);
        for (i, &label) in done.labels.iter().enumerate() {
            println!(
                "frame {:>4} (seen at {f:>4}): {}",
                done.start + i,
                layout.class_name(label)
            );
        }
        // The newest provisional label: a line when the action seems to change.
        if let Some(&label) = provisional.labels.last().filter(|&&l| shown != Some(l)) {
            let at = provisional.start + provisional.labels.len() - 1;
            println!(
                "frame {at:>4} (seen at {f:>4}): provisional {}",
                layout.class_name(label)
            );
            shown = Some(label);
        }
    }
    let rest = seg.finish()?;
    for (i, &label) in rest.labels.iter().enumerate() {
        println!(
            "frame {:>4} (at the end): {}",
            rest.start + i,
            layout.class_name(label)
        );
    }
    let seconds = started.elapsed().as_secs_f64();
    println!(
        "{t} frames in {seconds:.2} s ({:.0} frames/s)",
        t as f64 / seconds
    );
    Ok(())
}
