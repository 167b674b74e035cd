//! The timeline plot of `mmgcn segment --plot`: ground truth above prediction for each
//! sequence, one colour per class of the model's layout, a time axis in frames and seconds,
//! and a legend laid out in as many columns as the class names allow.

use std::fmt::Write as _;

use mmgcn::layout::Layout;
use mmgcn::metrics::segments;

use crate::segmented::Segmented;

/// The first 14 colours (the bimacs classes keep the colours they always had); classes
/// beyond them get hues a golden angle apart.
const PALETTE: [&str; 14] = [
    "#d9d9d9", "#1f77b4", "#aec7e8", "#ff7f0e", "#ffbb78", "#2ca02c", "#98df8a", "#d62728",
    "#ff9896", "#9467bd", "#c5b0d5", "#8c564b", "#e377c2", "#17becf",
];

fn colour(label: i64) -> String {
    match usize::try_from(label) {
        Ok(i) if i < PALETTE.len() => PALETTE[i].to_string(),
        Ok(i) => {
            let hue = (i as f64 * 137.508) % 360.0;
            let light = [42, 58, 72][i % 3];
            format!("hsl({hue:.0}, 65%, {light}%)")
        }
        Err(_) => "#ffffff".to_string(),
    }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

const WIDTH: f64 = 960.0;
const LEFT: f64 = 110.0;
const BAR: f64 = 26.0;
const GAP: f64 = 10.0;
/// Height of one sequence's block: title, two rows, the time axis.
const BLOCK: f64 = 30.0 + 2.0 * (BAR + GAP) + 30.0;

/// Ground truth above prediction for each sequence, frames along x (and seconds at `fps`),
/// with a legend of `layout`'s classes.
pub fn timeline_svg(results: &[Segmented], layout: &Layout, fps: f64) -> String {
    let legend_y = 20.0 + BLOCK * results.len() as f64;
    let legend = Legend::new(layout);
    let height = legend_y + 24.0 + legend.rows as f64 * 20.0 + 10.0;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{height}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
    for (i, r) in results.iter().enumerate() {
        sequence_block(&mut s, r, layout, fps, 20.0 + BLOCK * i as f64);
    }
    legend.draw(&mut s, layout, legend_y);
    let _ = writeln!(s, "</svg>");
    s
}

fn sequence_block(s: &mut String, r: &Segmented, layout: &Layout, fps: f64, y0: f64) {
    let plot_w = WIDTH - LEFT - 20.0;
    let t = r.labels.len().max(1) as f64;
    let _ = writeln!(
        s,
        r#"<text x="10" y="{:.1}" font-weight="bold">{}</text>"#,
        y0 + 12.0,
        escape(&r.name)
    );
    let rows: [(&str, Option<&[i64]>); 2] = [
        ("truth", r.truth.as_deref()),
        ("prediction", Some(&r.labels)),
    ];
    for (k, (label, seq)) in rows.iter().enumerate() {
        let y = y0 + 22.0 + k as f64 * (BAR + GAP);
        let _ = writeln!(
            s,
            r#"<text x="10" y="{:.1}">{label}</text>"#,
            y + BAR * 0.65
        );
        let Some(seq) = seq else {
            let _ = writeln!(
                s,
                r#"<text x="{LEFT}" y="{:.1}" fill="grey">(no ground truth)</text>"#,
                y + BAR * 0.65
            );
            continue;
        };
        for seg in segments(seq, &[]) {
            let x = LEFT + plot_w * seg.start as f64 / t;
            let w = plot_w * (seg.end - seg.start) as f64 / t;
            let name = if seg.label < 0 {
                "unlabelled"
            } else {
                layout.class_name(seg.label)
            };
            let _ = writeln!(
                s,
                r#"<rect x="{x:.2}" y="{y:.1}" width="{w:.2}" height="{BAR}" fill="{}"><title>{} frames {}..{}</title></rect>"#,
                colour(seg.label),
                escape(name),
                seg.start,
                seg.end
            );
        }
    }
    time_axis(
        s,
        r.labels.len(),
        fps,
        y0 + 22.0 + 2.0 * (BAR + GAP) - GAP + 4.0,
    );
}

/// Ticks along the plot at a round number of frames, each labelled in frames and seconds.
fn time_axis(s: &mut String, frames: usize, fps: f64, y: f64) {
    let plot_w = WIDTH - LEFT - 20.0;
    let t = frames.max(1) as f64;
    // About eight ticks, at 1, 2 or 5 times a power of ten frames.
    let raw = t / 8.0;
    let pow = 10f64.powf(raw.max(1.0).log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * pow)
        .find(|&st| st >= raw)
        .unwrap_or(10.0 * pow)
        .max(1.0);
    let _ = writeln!(
        s,
        r#"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="grey"/>"#,
        LEFT + plot_w
    );
    let mut f = 0.0;
    while f <= t {
        let x = LEFT + plot_w * f / t;
        let _ = writeln!(
            s,
            r##"<line x1="{x:.1}" y1="{y:.1}" x2="{x:.1}" y2="{:.1}" stroke="grey"/><text x="{x:.1}" y="{:.1}" font-size="10" text-anchor="middle" fill="#444">{f:.0} ({:.1} s)</text>"##,
            y + 4.0,
            y + 15.0,
            f / fps
        );
        f += step;
    }
    let _ = writeln!(
        s,
        r##"<text x="10" y="{:.1}" font-size="10" fill="#444">frame (s at {fps} fps)</text>"##,
        y + 15.0
    );
}

/// The legend's grid: columns as wide as the longest class name, as many as fit.
struct Legend {
    columns: usize,
    rows: usize,
    column_w: f64,
}

impl Legend {
    fn new(layout: &Layout) -> Self {
        let n = layout.num_classes().max(1);
        let longest = layout
            .classes()
            .iter()
            .map(|c| c.chars().count())
            .max()
            .unwrap_or(1);
        // About 6.5 px a character at 12 px, the index and the swatch.
        let column_w = 6.5 * (longest + 4) as f64 + 24.0;
        let columns = (((WIDTH - LEFT - 20.0) / column_w).floor() as usize).clamp(1, n);
        let rows = n.div_ceil(columns);
        Self {
            columns,
            rows,
            column_w,
        }
    }

    fn draw(&self, s: &mut String, layout: &Layout, y0: f64) {
        let _ = writeln!(
            s,
            r#"<text x="10" y="{:.1}" font-weight="bold">classes</text>"#,
            y0 + 12.0
        );
        for (i, name) in layout.classes().iter().enumerate() {
            // Down the columns, so the indices read in order.
            let (col, row) = (i / self.rows, i % self.rows);
            debug_assert!(col < self.columns);
            let x = LEFT + col as f64 * self.column_w;
            let y = y0 + row as f64 * 20.0;
            let _ = writeln!(
                s,
                r#"<rect x="{x:.1}" y="{y}" width="14" height="14" fill="{}" stroke="grey"/><text x="{:.1}" y="{:.0}">{i} {}</text>"#,
                colour(i as i64),
                x + 20.0,
                y + 12.0,
                escape(name)
            );
        }
    }
}
