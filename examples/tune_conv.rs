//! Tune one conv's tiles on a wgpu adapter from Rust: every candidate of a pointwise conv at
//! a PGCN unit's shape, each checked against the f64 reference, then timed; the fastest
//! becomes the context's choice (and is kept in the tuning cache unless `--no-write`).
//!
//! ```text
//! cargo run --release --example tune_conv [-- fallback|gpu|NAME [--no-write]]
//! ```

use std::sync::Arc;

use mmgcn::backend::Gpu;
use mmgcn::backend::tune::{self, OpParams, Outcome, TuneOptions, TunedCall};
use mmgcn::device::{AdapterChoice, Context};
use mmgcn::ops::conv::Pointwise;

fn main() -> mmgcn::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let adapter = args
        .iter()
        .find(|a| !a.starts_with("--"))
        .map_or("fallback", |a| a);
    let ctx = Arc::new(Context::new(&AdapterChoice::parse(adapter))?);
    if args.iter().any(|a| a == "--no-write") {
        ctx.tuned().set_cache_path(None);
    }
    let gpu = Gpu::new(Arc::clone(&ctx));
    // A PGCN unit's 1x1 conv: 128 -> 256 channels over 30 frames of 26 nodes.
    let call = TunedCall::new(
        &[1, 128, 30, 26],
        &[256, 128],
        &[1, 256, 30, 26],
        OpParams::Pointwise(Pointwise::default()),
        false,
    );
    println!(
        "{} on {}, {} kernels",
        call.class(),
        ctx.adapter(),
        ctx.kernel_family()
    );
    let m = tune::tune_and_keep(&gpu, &call, TuneOptions::default())?;
    for t in &m.trials {
        let what = match &t.outcome {
            Outcome::Timed { seconds, rel } => {
                format!("{:.3} ms (rel error {rel:.1e})", seconds * 1e3)
            }
            Outcome::Wrong { rel, .. } => format!("REFUSED: rel error {rel:.1e}"),
            Outcome::Failed(why) => format!("REFUSED: {why}"),
        };
        println!("  {:<20} {what}", t.candidate.label());
    }
    match (m.winner, m.speedup()) {
        (Some(w), Some(s)) => println!(
            "chosen: {} ({s:.2}x the rule's {}; timed by {})",
            w.label(),
            m.default.label(),
            m.timer.name()
        ),
        _ => println!("no candidate was right: the rule's tile stays"),
    }
    match tune::cache_path(&ctx) {
        Some(p) => println!("cache: {}", p.display()),
        None => println!("cache: none written"),
    }
    Ok(())
}
