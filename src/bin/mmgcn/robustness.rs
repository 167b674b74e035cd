//! `mmgcn robustness`: the paper's experiment of removing a fraction of the nodes of every
//! frame at random, reporting accuracy and F1@50 per noise level.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use mmgcn::Error;
use mmgcn::backend::Backend;
use mmgcn::io::sequences::Sequence;
use mmgcn::io::write_atomic;
use mmgcn::metrics::{Report, Variant};
use mmgcn::model::Model;
use mmgcn::robustness::drop_nodes;

use crate::segment::{Cut, Source, WindowArgs, segment_all};
use crate::{DeviceArgs, with_backend};

#[derive(clap::Args)]
pub struct RobustnessArgs {
    #[command(flatten)]
    device: DeviceArgs,
    // The checkpoint and the labelled sequences, as `segment` takes them.
    #[command(flatten)]
    source: Source,
    /// Fractions of the nodes removed per frame.
    #[arg(long, value_delimiter = ',', default_values_t = [0.0, 0.05, 0.1, 0.15, 0.2, 0.25])]
    levels: Vec<f64>,
    /// Seed of the node choice (the same seed removes the same nodes).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Draw accuracy and F1@50 against the fraction removed, as SVG.
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
    #[command(flatten)]
    windows: WindowArgs,
}

/// (fraction, accuracy, F1@50), standard variant, in percent.
type Row = (f64, f64, f64);

fn measure<B: Backend>(
    b: &B,
    model: &Model<B>,
    seqs: &[Sequence],
    levels: &[f64],
    seed: u64,
    cut: Cut,
) -> mmgcn::Result<Vec<Row>> {
    let mut rows = Vec::with_capacity(levels.len());
    for &eta in levels {
        println!("removing {:.0}% of the nodes per frame ...", eta * 100.0);
        let noisy: Vec<Sequence> = seqs
            .iter()
            .enumerate()
            .map(|(i, s)| Sequence {
                motion: drop_nodes(&s.motion, eta, seed.wrapping_add(i as u64)),
                ..s.clone()
            })
            .collect();
        let results = segment_all(b, model, &noisy, None, cut)?;
        let pairs: Vec<(&[i64], &[i64])> = results
            .iter()
            .filter_map(|r| r.truth.as_deref().map(|t| (t, r.labels.as_slice())))
            .collect();
        let rep = Report::new(Variant::Standard, model.classes(), &pairs)?;
        rows.push((eta, rep.accuracy, rep.f1_at[2]));
    }
    Ok(rows)
}

pub fn run(args: &RobustnessArgs) -> mmgcn::Result<ExitCode> {
    if let Some(bad) = args.levels.iter().find(|l| !(0.0..=1.0).contains(*l)) {
        return Err(Error::Invalid {
            what: "--levels".into(),
            message: format!("{bad} is not a fraction in [0, 1]"),
        });
    }
    if let Some(p) = &args.plot {
        mmgcn::io::check_writable(p)?;
    }
    let cut = args.windows.cut()?;
    let (file, weights_said, layout, seqs) = args.source.open(None, None)?;
    if let Some(s) = seqs.iter().find(|s| s.labels.is_none()) {
        return Err(Error::Invalid {
            what: s.name.clone(),
            message: "has no ground-truth labels: the experiment scores against them".into(),
        });
    }
    println!("weights: {weights_said}");
    let (opened, said) = args.device.open_for(&file, &layout)?;
    println!("device: {said}");
    let rows = with_backend!(&opened, b => {
        let model = Model::load(&file, b, Some(&layout), None)?;
        measure(b, &model, &seqs, &args.levels, args.seed, cut)?
    });
    println!(
        "\n{} sequences, nodes removed at random per frame (seed {}), standard metrics:",
        seqs.len(),
        args.seed
    );
    println!("  {:>8} {:>9} {:>7}", "removed", "accuracy", "F1@50");
    for (eta, acc, f1) in &rows {
        println!("  {:>7.0}% {:>9.2} {:>7.2}", eta * 100.0, acc, f1);
    }
    if let Some(p) = &args.plot {
        write_atomic(p, plot(&rows).as_bytes())?;
        println!("wrote {}", p.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// Accuracy and F1@50 (0..100) against the fraction removed.
fn plot(rows: &[Row]) -> String {
    let (w, h, l, b) = (560.0f64, 340.0f64, 60.0f64, 40.0f64);
    let (pw, ph) = (w - l - 20.0, h - b - 30.0);
    let max_eta = rows.iter().map(|r| r.0).fold(0.0f64, f64::max).max(1e-9);
    let x = |eta: f64| l + pw * eta / max_eta;
    let y = |v: f64| 20.0 + ph * (1.0 - v / 100.0);
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
    for v in [0.0, 25.0, 50.0, 75.0, 100.0] {
        let _ = writeln!(
            s,
            r#"<line x1="{l}" y1="{0:.1}" x2="{1:.1}" y2="{0:.1}" stroke="lightgrey"/><text x="{2}" y="{3:.1}">{v:.0}</text>"#,
            y(v),
            l + pw,
            l - 30.0,
            y(v) + 4.0
        );
    }
    for r in rows {
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{:.0}%</text>"#,
            x(r.0),
            h - b + 18.0,
            r.0 * 100.0
        );
    }
    for (series, colour, pick) in [
        ("accuracy", "steelblue", 1usize),
        ("F1@50", "darkorange", 2usize),
    ] {
        let pts: Vec<String> = rows
            .iter()
            .map(|r| {
                let v = if pick == 1 { r.1 } else { r.2 };
                format!("{:.1},{:.1}", x(r.0), y(v))
            })
            .collect();
        let _ = writeln!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{colour}" stroke-width="2"/>"#,
            pts.join(" ")
        );
        let ly = if pick == 1 { 14.0 } else { 30.0 };
        let _ = writeln!(
            s,
            r#"<rect x="{:.0}" y="{:.0}" width="12" height="3" fill="{colour}"/><text x="{:.0}" y="{:.0}">{series}</text>"#,
            l + pw - 90.0,
            ly,
            l + pw - 72.0,
            ly + 5.0
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="{:.0}" y="{:.0}" text-anchor="middle">nodes removed per frame</text></svg>"#,
        l + pw / 2.0,
        h - 4.0
    );
    s
}
