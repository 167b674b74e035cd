//! `mmgcn scenes`: writes generated scenes (`mmgcn::scenes`) for training and evaluation:
//! fixed-length windows as the authors' npz (`data` (N, T, 26, 3), `label` (N, T)), and whole
//! sequences as the authors' per-sequence JSON (`nodes` T x 26 x 4, `label`).

use std::path::PathBuf;
use std::process::ExitCode;

use mmgcn::inputs::CLASS_NAMES;
use mmgcn::npz::{NpyArray, write_npz};
use mmgcn::scenes::{NODES, scene, window_starts};
use mmgcn::weights::write_atomic;
use mmgcn::{Error, Result};
use serde_json::json;

#[derive(clap::Args)]
pub struct ScenesArgs {
    /// The first scene's seed; scene i has seed SEED + i.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// How many scenes.
    #[arg(long, default_value_t = 8)]
    count: u64,
    /// Write fixed-length windows of every scene to this .npz.
    #[arg(long, value_name = "FILE")]
    windows: Option<PathBuf>,
    /// Window length in frames.
    #[arg(long, default_value_t = 120)]
    window: usize,
    /// Frames between window starts.
    #[arg(long, default_value_t = 10)]
    stride: usize,
    /// Write each whole scene to DIR/scene_SEED.json (created if missing).
    #[arg(long, value_name = "DIR")]
    sequences: Option<PathBuf>,
}

pub fn run(args: &ScenesArgs) -> Result<ExitCode> {
    if args.windows.is_none() && args.sequences.is_none() {
        return Err(Error::Invalid {
            what: "mmgcn scenes".into(),
            message: "nothing to write: give --windows FILE.npz and/or --sequences DIR".into(),
        });
    }
    if args.count == 0 || args.window == 0 || args.stride == 0 {
        return Err(Error::Invalid {
            what: "mmgcn scenes".into(),
            message: format!(
                "--count, --window and --stride must be at least 1 (got {}, {}, {})",
                args.count, args.window, args.stride
            ),
        });
    }
    let windows_dir = args
        .windows
        .as_ref()
        .and_then(|p| p.parent())
        .map(|p| p.to_path_buf());
    for dir in args.sequences.iter().chain(&windows_dir) {
        if dir.as_os_str().is_empty() {
            continue;
        }
        std::fs::create_dir_all(dir).map_err(|source| Error::Io {
            path: dir.clone(),
            source,
        })?;
    }
    let (w, v) = (args.window, NODES);
    let mut data: Vec<f32> = Vec::new();
    let mut labels: Vec<i64> = Vec::new();
    let mut windows = 0usize;
    let mut frames = 0usize;
    let mut per_class = [0usize; 14];
    for i in 0..args.count {
        let seed = args.seed + i;
        let s = scene(seed);
        let t = s.motion.shape()[2];
        let truth = s.labels.as_deref().unwrap_or_default();
        frames += t;
        for &l in truth {
            per_class[l as usize] += 1;
        }
        let x = s.motion.data();
        if args.windows.is_some() {
            for start in window_starts(t, w, args.stride) {
                // (3, T, V) -> (w, V, 3), the authors' window layout.
                for f in start..start + w {
                    for n in 0..v {
                        for c in 0..3 {
                            data.push(x[(c * t + f) * v + n]);
                        }
                    }
                }
                labels.extend_from_slice(&truth[start..start + w]);
                windows += 1;
            }
        }
        if let Some(dir) = &args.sequences {
            let nodes: Vec<Vec<[f64; 4]>> = (0..t)
                .map(|f| {
                    (0..v)
                        .map(|n| {
                            let p: [f64; 3] = std::array::from_fn(|c| {
                                (x[(c * t + f) * v + n] as f64 * 100.0).round() / 100.0
                            });
                            let seen = if p == [0.0; 3] { 0.0 } else { 1.0 };
                            [p[0], p[1], p[2], seen]
                        })
                        .collect()
                })
                .collect();
            let doc =
                json!({"name": s.name, "seed": seed, "fps": 30, "nodes": nodes, "label": truth});
            let path = dir.join(format!("scene_{seed}.json"));
            write_atomic(&path, doc.to_string().as_bytes())?;
        }
    }
    println!(
        "{} scenes (seeds {}..={}), {frames} frames",
        args.count,
        args.seed,
        args.seed + args.count - 1
    );
    let share: Vec<String> = per_class
        .iter()
        .enumerate()
        .map(|(c, &n)| {
            format!(
                "{} {:.1}%",
                CLASS_NAMES[c],
                100.0 * n as f64 / frames as f64
            )
        })
        .collect();
    println!("frames per class: {}", share.join(", "));
    if let Some(path) = &args.windows {
        if windows == 0 {
            return Err(Error::Invalid {
                what: path.display().to_string(),
                message: format!("every scene is shorter than the {w}-frame window"),
            });
        }
        write_npz(
            path,
            &[
                NpyArray::f32("data", vec![windows, w, v, 3], &data),
                NpyArray::i64("label", vec![windows, w], &labels),
            ],
        )?;
        println!(
            "wrote {windows} windows of {w} frames (stride {}) to {}",
            args.stride,
            path.display()
        );
    }
    if let Some(dir) = &args.sequences {
        println!("wrote {} sequences to {}", args.count, dir.display());
    }
    Ok(ExitCode::SUCCESS)
}
