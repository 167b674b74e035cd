//! `mmgcn eval`: scores predicted label sequences against the truth, in the standard (MS-TCN)
//! or the authors' definition.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use mmgcn::Error;
use mmgcn::io::sequences::read_label_file;
use mmgcn::metrics::{Report, Variant};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum VariantArg {
    /// MS-TCN's eval.py; -1 frames are unlabelled (no segment, outside accuracy and F1).
    Standard,
    /// The authors' test_bimacs.py (the published tables): lenient F1@k, acc_seg.
    Authors,
}

#[derive(clap::Args)]
pub struct EvalArgs {
    /// Ground truth: a JSON file (an array of labels is one sequence, an array of arrays is
    /// several; or the output of `mmgcn segment`, or the authors' per-sequence file with its
    /// `label`), or a folder of such files.
    #[arg(long, value_name = "FILE|DIR")]
    truth: PathBuf,
    /// Predictions, in the same forms; folders are paired with the truth's by file name.
    #[arg(long, value_name = "FILE|DIR")]
    pred: PathBuf,
    #[arg(long, value_enum, default_value_t = VariantArg::Standard)]
    variant: VariantArg,
    /// Print exactly one JSON object (scores in percent) instead of the table.
    #[arg(long)]
    json: bool,
    /// Number of classes: labels must be in 0..classes, or -1 for an unlabelled frame.
    /// Default: the --graph layout's (bimacs's 14 without one).
    #[arg(long)]
    classes: Option<usize>,
    #[command(flatten)]
    graph: crate::GraphArg,
}

fn invalid(path: &Path, message: impl Into<String>) -> Error {
    Error::Invalid {
        what: path.display().to_string(),
        message: message.into(),
    }
}

/// Pairs of (truth, prediction) files: the two files, or same-named files of two folders.
fn pair_files(truth: &Path, pred: &Path) -> mmgcn::Result<Vec<(PathBuf, PathBuf)>> {
    match (truth.is_dir(), pred.is_dir()) {
        (false, false) => Ok(vec![(truth.to_path_buf(), pred.to_path_buf())]),
        (true, true) => {
            let read = |d: &Path| -> mmgcn::Result<Vec<PathBuf>> {
                let mut v: Vec<PathBuf> = std::fs::read_dir(d)
                    .map_err(|source| Error::Io {
                        path: d.to_path_buf(),
                        source,
                    })?
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.extension().is_some_and(|x| x == "json"))
                    .collect();
                v.sort();
                Ok(v)
            };
            let truths = read(truth)?;
            if truths.is_empty() {
                return Err(invalid(truth, "no .json files in this folder"));
            }
            truths
                .into_iter()
                .map(|t| {
                    let p = pred.join(t.file_name().unwrap_or_default());
                    if p.exists() {
                        Ok((t, p))
                    } else {
                        Err(invalid(
                            &p,
                            format!("no prediction for the truth file {}", t.display()),
                        ))
                    }
                })
                .collect()
        }
        _ => Err(invalid(
            truth,
            format!(
                "--truth and --pred must both be files or both be folders ({} is {})",
                pred.display(),
                if pred.is_dir() { "a folder" } else { "a file" }
            ),
        )),
    }
}

pub fn run(args: &EvalArgs) -> mmgcn::Result<ExitCode> {
    let layout = args
        .graph
        .layout()?
        .unwrap_or_else(mmgcn::layout::Layout::bimacs);
    let classes = args.classes.unwrap_or(layout.num_classes());
    let mut truths = Vec::new();
    let mut preds = Vec::new();
    for (t, p) in pair_files(&args.truth, &args.pred)? {
        let (ts, ps) = (read_label_file(&t, classes)?, read_label_file(&p, classes)?);
        if ts.len() != ps.len() {
            return Err(invalid(
                &p,
                format!(
                    "{} sequences, but {} has {}",
                    ps.len(),
                    t.display(),
                    ts.len()
                ),
            ));
        }
        for (i, (a, b)) in ts.iter().zip(&ps).enumerate() {
            if a.len() != b.len() {
                return Err(invalid(
                    &p,
                    format!(
                        "sequence {i} has {} frames, but its truth in {} has {}",
                        b.len(),
                        t.display(),
                        a.len()
                    ),
                ));
            }
            if !a.iter().any(|&l| l >= 0) {
                return Err(invalid(
                    &t,
                    format!("sequence {i} has no labelled frame (all -1): nothing to score"),
                ));
            }
        }
        truths.extend(ts);
        preds.extend(ps);
    }
    let pairs: Vec<(&[i64], &[i64])> = truths
        .iter()
        .zip(&preds)
        .map(|(t, p)| (t.as_slice(), p.as_slice()))
        .collect();
    let variant = match args.variant {
        VariantArg::Standard => Variant::Standard,
        VariantArg::Authors => Variant::Authors,
    };
    let r = Report::new(variant, classes, &pairs)?;
    if args.json {
        println!("{}", r.to_json());
    } else {
        print_report(&r);
    }
    Ok(ExitCode::SUCCESS)
}

/// The table `eval` and `segment` print, saying which definition the numbers follow.
pub fn print_report(r: &Report) {
    let (which, frames) = match r.variant {
        Variant::Standard => (
            "standard (MS-TCN eval.py; -1 frames unlabelled)",
            "labelled frames",
        ),
        Variant::Authors => ("authors' (GCN-HAU test_bimacs.py)", "frames"),
    };
    println!(
        "metrics, {which}: {} sequences, {} {frames}",
        r.sequences, r.frames
    );
    println!("  accuracy     {:>7.2}", r.accuracy);
    println!("  F1 macro     {:>7.2}", r.f1_macro);
    println!("  F1 weighted  {:>7.2}", r.f1_weighted);
    println!(
        "  F1@10 / 25 / 50  {:.2} / {:.2} / {:.2}",
        r.f1_at[0], r.f1_at[1], r.f1_at[2]
    );
    println!("  edit         {:>7.2}", r.edit);
}
