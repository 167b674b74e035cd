"""The paper's ablation (Table, rows 1-6) on the synthetic scenes: original (one-hot), linear
(box) and Gaussian labels, each without and with mixing; every row trained with the same
seed, windows and step budget, scored on the same held-out sequences.

    python training/ablation.py --windows train.npz --val held_out/ --out runs/ablation --epochs 0.75

Writes OUT/ROW.pt / ROW.json per row and OUT/ablation.md (a Markdown table) and
OUT/ablation.json.

`--mmgcn` runs the MMGCN variants instead (windows with camera frames, Gaussian labels with
mixing, widths / 8): the authors' late fusion, the same with the paper's projected encoding,
mid fusion and early fusion; the table is OUT/variants.md (and .json).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import train  # noqa: E402

ROWS = [("onehot", 0.0), ("box", 0.0), ("gaussian", 0.0), ("onehot", 0.2), ("box", 0.2), ("gaussian", 0.2)]
NAMES = {"onehot": "original", "box": "linear (box 5)", "gaussian": "Gaussian (sigma 2)"}
# MMGCN variants: (name, --widths, what the table calls it).
VARIANTS = [("late", "/8", "late (the authors' code: sinusoidal encoding in the refinement + motion stream)"),
            ("projected", "/8+projected", "late, the paper's encoding (768 / 8 wide, 1x1 conv to 512 / 8)"),
            ("mid", "/8+mid", "mid (graph-encoder features in the refinement)"),
            ("early", "/8+early", "early (raw coordinates in the refinement)")]


def row_name(i):
    labels, alpha = ROWS[i - 1]
    return f"row{i}_{labels}_{'mix' if alpha else 'nomix'}"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--windows", nargs="+", required=True)
    p.add_argument("--val", nargs="+", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--epochs", type=float, default=0.75)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--rows", default=None, help="which rows to run (1-based; default all)")
    p.add_argument("--mmgcn", action="store_true", help="the MMGCN variants instead of rows 1-6")
    args, rest = p.parse_known_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.mmgcn:
        return variants(args, rest, out)
    args.rows = args.rows or "1,2,3,4,5,6"
    for i in [int(r) for r in args.rows.split(",")]:
        labels, alpha = ROWS[i - 1]
        cmd = ["--windows", *args.windows, "--val", *args.val, "--out", str(out / row_name(i)),
               "--labels", labels, "--alpha", str(alpha), "--epochs", str(args.epochs),
               "--seed", str(args.seed), *rest]
        if args.threads:
            cmd += ["--threads", str(args.threads)]
        print(f"== row {i}: labels {labels}, mixing {'yes' if alpha else 'no'}", flush=True)
        train.main(cmd)
    # The table covers every row trained into OUT so far, so rows can run in separate
    # processes (e.g. one per core) and the last one to finish writes the whole table.
    results = []
    for i, (labels, alpha) in enumerate(ROWS, start=1):
        f = (out / row_name(i)).with_suffix(".json")
        if f.exists():
            record = json.loads(f.read_text())
            results.append({"row": i, "labels": labels, "mixing": bool(alpha), "steps": record["steps"],
                            "train_seconds": record["train_seconds"], **record["held_out"]})
    write_table(out / "ablation", ["row", "labels", "mixing"], results,
                lambda r: [r["row"], NAMES[r["labels"]], "yes" if r["mixing"] else "no"])


def variants(args, rest, out):
    rows = [int(r) for r in (args.rows or ",".join(str(i) for i in range(1, len(VARIANTS) + 1))).split(",")]
    for i in rows:
        name, widths, _ = VARIANTS[i - 1]
        cmd = ["--windows", *args.windows, "--val", *args.val, "--out", str(out / f"mmgcn_{name}"),
               "--model", "mmgcn", "--widths", widths, "--epochs", str(args.epochs), "--seed", str(args.seed),
               *rest]
        if args.threads:
            cmd += ["--threads", str(args.threads)]
        print(f"== MMGCN variant {i}: {name} ({widths})", flush=True)
        train.main(cmd)
    results = []
    for i, (name, widths, said) in enumerate(VARIANTS, start=1):
        f = (out / f"mmgcn_{name}").with_suffix(".json")
        if f.exists():
            record = json.loads(f.read_text())
            results.append({"row": i, "variant": name, "widths": widths, "parameters": record["parameters"],
                            "steps": record["steps"], "train_seconds": record["train_seconds"],
                            **record["held_out"]})
    write_table(out / "variants", ["variant", "parameters"], results,
                lambda r: [VARIANTS[r["row"] - 1][2], f"{r['parameters']:,}"])


METRICS = [("accuracy", "accuracy"), ("F1 macro", "f1_macro"), ("F1@10", "f1@10"), ("F1@25", "f1@25"),
           ("F1@50", "f1@50"), ("edit", "edit")]


def write_table(stem, columns, results, cells):
    """STEM.md (the leading `columns`, filled by `cells(result)`, then the metrics) and
    STEM.json; the table is printed too."""
    head = columns + [name for name, _ in METRICS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        values = [str(c) for c in cells(r)] + [f"{r[key]:.2f}" for _, key in METRICS]
        lines.append("| " + " | ".join(values) + " |")
    stem.with_suffix(".md").write_text("\n".join(lines) + "\n")
    stem.with_suffix(".json").write_text(json.dumps(results, indent=1))
    print("\n".join(lines))


if __name__ == "__main__":
    try:
        main()
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
