//! `mmgcn scenes`: writes generated scenes (`mmgcn::scenes`) for training and evaluation:
//! fixed-length windows as the authors' npz (`data` (N, T, 26, 3), `label` (N, T)), and whole
//! sequences as the authors' per-sequence JSON (`nodes` T x 26 x 4, `label`). With `--frames`
//! the scene camera's pictures go beside them as PNG files, named where the authors' feeder
//! looks: the npz's `path` (N, T) and the JSON's `color_path` (T entries).

use crate::progress::Progress;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use mmgcn::HostTensor;
use mmgcn::io::frames::sampled_frames;
use mmgcn::io::npz::{NpyArray, write_npz};
use mmgcn::io::write_atomic;
use mmgcn::layout::Layout;
use mmgcn::scenes::camera::Camera;
use mmgcn::scenes::{DEMO_SEED, demo_scene, scene, window_starts};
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
    /// Also render camera frames of HxW (120x160 to train on, 480x640 the paper's) as PNG:
    /// the frames 1 fps sampling reads (15, 45, ... of each window or sequence), in
    /// DIR/frames/scene_SEED/ for sequences and in FILE's folder under STEM.frames/ for
    /// windows. The JSON's `color_path` and the npz's `path` name them relative to their own
    /// folder; the other frames' entries are null (JSON) or "" (npz).
    #[arg(long, value_name = "HxW", value_parser = crate::forward::parse_size)]
    frames: Option<(usize, usize)>,
    /// The layout to write: bimacs (the scenes' own 26 nodes in 3-D millimetres) or ikea (the
    /// IKEA ASM graph's 13 joints and 7 part nodes in 2-D pixels of the paper's 480x640 scene
    /// camera, the layout `ikea_scenes`: layouts/ikea_scenes.json).
    #[arg(long, value_enum, default_value_t = SceneLayout::Bimacs)]
    layout: SceneLayout,
    /// Write the built-in demo scene (the one `mmgcn` with no arguments segments) instead of
    /// generated ones: DIR/demo.json with --sequences (--seed and --count are then unused).
    #[arg(long, conflicts_with_all = ["seed", "count"])]
    demo: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SceneLayout {
    Bimacs,
    Ikea,
}

impl SceneLayout {
    fn layout(self) -> Layout {
        match self {
            Self::Bimacs => Layout::bimacs(),
            Self::Ikea => mmgcn::scenes::ikea::layout(),
        }
    }

    /// A scene's motion in this layout.
    fn motion(self, motion: &HostTensor) -> HostTensor {
        match self {
            Self::Bimacs => motion.clone(),
            Self::Ikea => mmgcn::scenes::ikea::ikea_style(motion),
        }
    }
}

/// One scene's rendered frames, by frame index, as PNG bytes.
struct Pictures<'a> {
    camera: Camera,
    seed: u64,
    motion: &'a mmgcn_reference::HostTensor,
    png: BTreeMap<usize, Vec<u8>>,
    /// Files written so far (overlapping windows share frames): each is written once.
    written: BTreeSet<PathBuf>,
}

impl Pictures<'_> {
    /// Writes frame `f` as `root/rel` (rendering it once per scene) and returns `rel`.
    fn write(&mut self, root: &Path, f: usize) -> Result<String> {
        let camera = self.camera;
        let rel = format!("scene_{}/frame_{f:06}.png", self.seed);
        if !self.png.contains_key(&f) {
            let rgb = camera.render(self.seed, self.motion, f);
            let img = image::RgbImage::from_raw(camera.width as u32, camera.height as u32, rgb)
                .expect("a picture of H x W x 3 bytes");
            let mut bytes = std::io::Cursor::new(Vec::new());
            img.write_to(&mut bytes, image::ImageFormat::Png)
                .map_err(|e| Error::Invalid {
                    what: rel.clone(),
                    message: format!("could not encode the PNG: {e}"),
                })?;
            self.png.insert(f, bytes.into_inner());
        }
        let path = root.join(&rel);
        if self.written.contains(&path) {
            return Ok(rel);
        }
        let dir = path.parent().expect("a file in a folder");
        std::fs::create_dir_all(dir).map_err(|source| Error::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        write_atomic(&path, &self.png[&f])?;
        self.written.insert(path);
        Ok(rel)
    }
}

/// Where the windows' frames go: FILE's folder / STEM.frames, and that name relative to it.
fn window_frames_dir(windows: &Path) -> (PathBuf, String) {
    let stem = windows
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "windows".into());
    let rel = format!("{stem}.frames");
    (windows.with_file_name(&rel), rel)
}

pub fn run(args: &ScenesArgs) -> Result<ExitCode> {
    check_args(args)?;
    let camera = args
        .frames
        .map(|(height, width)| Camera::new(height, width))
        .transpose()?;
    let mut acc = Windows::default();
    let (mut pictures_written, mut frames) = (0usize, 0usize);
    let layout = args.layout.layout();
    let mut per_class = vec![0usize; layout.num_classes()];
    let chosen: Vec<(u64, String)> = if args.demo {
        vec![(DEMO_SEED, "demo.json".into())]
    } else {
        (0..args.count)
            .map(|i| (args.seed + i, format!("scene_{}.json", args.seed + i)))
            .collect()
    };
    let progress = Progress::new("scenes", chosen.len(), "scenes");
    for (seed, file_name) in &chosen {
        progress.inc(1);
        let seed = *seed;
        let s = if args.demo { demo_scene() } else { scene(seed) };
        let motion = args.layout.motion(&s.motion);
        let t = s.motion.shape()[2];
        let truth = s.labels.as_deref().unwrap_or_default();
        frames += t;
        for &l in truth {
            per_class[l as usize] += 1;
        }
        let mut pictures = camera.map(|camera| Pictures {
            camera,
            seed,
            motion: &s.motion,
            png: BTreeMap::new(),
            written: BTreeSet::new(),
        });
        if let Some(file) = &args.windows {
            acc.add(
                file,
                &motion,
                truth,
                (args.window, args.stride),
                pictures.as_mut(),
            )?;
        }
        if let Some(dir) = &args.sequences {
            let doc = sequence_json(&s.name, seed, &motion, truth, dir, pictures.as_mut())?;
            let path = dir.join(file_name);
            write_atomic(&path, doc.to_string().as_bytes())?;
        }
        pictures_written += pictures.map_or(0, |p| p.png.len());
    }
    print_summary(
        args,
        camera,
        pictures_written,
        frames,
        (&layout, &per_class),
    );
    if let Some(path) = &args.windows {
        acc.write(path, args, camera.is_some(), layout.channels())?;
    }
    if let Some(dir) = &args.sequences {
        println!("wrote {} sequences to {}", chosen.len(), dir.display());
    }
    if args.layout != SceneLayout::Bimacs {
        println!(
            "layout: {} (layouts/{}.json: train and export with --graph that file)",
            layout.summary(),
            layout.name()
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Refuses arguments that would write nothing, and makes the output folders.
fn check_args(args: &ScenesArgs) -> Result<()> {
    if args.frames.is_some() && args.layout != SceneLayout::Bimacs {
        return Err(Error::Invalid {
            what: "--frames".into(),
            message: "camera frames go with the bimacs layout (MMGCN's); --layout ikea writes \
                      motion only"
                .into(),
        });
    }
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
    Ok(())
}

/// The training windows of every scene, in the authors' npz layout.
#[derive(Default)]
struct Windows {
    data: Vec<f32>,
    labels: Vec<i64>,
    paths: Vec<String>,
    count: usize,
}

impl Windows {
    /// One scene's windows of `w` frames every `stride`, with their sampled camera frames.
    fn add(
        &mut self,
        file: &Path,
        motion: &HostTensor,
        truth: &[i64],
        (w, stride): (usize, usize),
        mut pictures: Option<&mut Pictures<'_>>,
    ) -> Result<()> {
        let (c, t, v) = (motion.shape()[1], motion.shape()[2], motion.shape()[3]);
        let x = motion.data();
        let (root, rel_root) = window_frames_dir(file);
        for start in window_starts(t, w, stride) {
            if let Some(pictures) = pictures.as_deref_mut() {
                let mut row = vec![String::new(); w];
                for k in sampled_frames(w) {
                    row[k] = format!("{rel_root}/{}", pictures.write(&root, start + k)?);
                }
                self.paths.extend(row);
            }
            // (C, T, V) -> (w, V, C), the authors' window layout.
            for f in start..start + w {
                for n in 0..v {
                    for ch in 0..c {
                        self.data.push(x[(ch * t + f) * v + n]);
                    }
                }
            }
            self.labels.extend_from_slice(&truth[start..start + w]);
            self.count += 1;
        }
        Ok(())
    }

    fn write(&self, path: &Path, args: &ScenesArgs, with_paths: bool, c: usize) -> Result<()> {
        let (windows, w) = (self.count, args.window);
        let v = self.data.len() / (windows * w * c).max(1);
        if windows == 0 {
            return Err(Error::Invalid {
                what: path.display().to_string(),
                message: format!("every scene is shorter than the {w}-frame window"),
            });
        }
        let mut arrays = vec![
            NpyArray::f32("data", vec![windows, w, v, c], &self.data),
            NpyArray::i64("label", vec![windows, w], &self.labels),
        ];
        if with_paths {
            arrays.push(NpyArray::strings("path", vec![windows, w], &self.paths));
        }
        write_npz(path, &arrays)?;
        println!(
            "wrote {windows} windows of {w} frames (stride {}) to {}",
            args.stride,
            path.display()
        );
        Ok(())
    }
}

/// One scene as the authors' per-sequence JSON, its sampled camera frames written beside it.
fn sequence_json(
    name: &str,
    seed: u64,
    motion: &HostTensor,
    truth: &[i64],
    dir: &Path,
    pictures: Option<&mut Pictures<'_>>,
) -> Result<serde_json::Value> {
    let (c, t, v) = (motion.shape()[1], motion.shape()[2], motion.shape()[3]);
    let x = motion.data();
    // Each node's coordinates, then a confidence (0 for an absent object), as the authors'.
    let nodes: Vec<Vec<Vec<f64>>> = (0..t)
        .map(|f| {
            (0..v)
                .map(|n| {
                    let mut p: Vec<f64> = (0..c)
                        .map(|ch| (x[(ch * t + f) * v + n] as f64 * 100.0).round() / 100.0)
                        .collect();
                    let seen = if p.iter().all(|&q| q == 0.0) {
                        0.0
                    } else {
                        1.0
                    };
                    p.push(seen);
                    p
                })
                .collect()
        })
        .collect();
    let mut doc = json!({"name": name, "seed": seed, "fps": 30, "nodes": nodes, "label": truth});
    if let Some(pictures) = pictures {
        let mut color_path = vec![serde_json::Value::Null; t];
        for f in sampled_frames(t) {
            color_path[f] = format!("frames/{}", pictures.write(&dir.join("frames"), f)?).into();
        }
        doc["color_path"] = color_path.into();
    }
    Ok(doc)
}

fn print_summary(
    args: &ScenesArgs,
    camera: Option<Camera>,
    pictures_written: usize,
    frames: usize,
    (layout, per_class): (&Layout, &[usize]),
) {
    let which = if args.demo {
        "the built-in demo scene".to_string()
    } else {
        format!(
            "{} scenes (seeds {}..={})",
            args.count,
            args.seed,
            args.seed + args.count - 1
        )
    };
    println!(
        "{which}, {frames} frames{}",
        match camera {
            Some(c) => format!(
                ", {pictures_written} camera frames of {}x{}",
                c.height, c.width
            ),
            None => String::new(),
        }
    );
    let share: Vec<String> = per_class
        .iter()
        .enumerate()
        .map(|(c, &n)| {
            format!(
                "{} {:.1}%",
                layout.classes()[c],
                100.0 * n as f64 / frames as f64
            )
        })
        .collect();
    println!("frames per class: {}", share.join(", "));
}
