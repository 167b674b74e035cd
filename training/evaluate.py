"""Segment held-out sequences with a TFGCN, PGCN or MMGCN checkpoint in PyTorch (float32, eval
mode, whole sequences, as `mmgcn segment --window 0` runs them; MMGCN reads each sequence's
`color_path` frames at 1 fps) and report accuracy, F1@{10,25,50} and edit in the project's
standard definitions.

    python training/evaluate.py models/demo_tfgcn.safetensors held_out/ [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from data import sequence_files  # noqa: E402
from export import DEFINITIONS, CheckpointError, check, kind_of, load_state, strip_module  # noqa: E402
from metrics import report  # noqa: E402
from train import predict_file  # noqa: E402

import layout as layouts  # noqa: E402


def checkpoint_layout(path):
    """The layout a .safetensors checkpoint carries (`mmgcn.layout`), else None (bimacs)."""
    if Path(path).suffix != ".safetensors":
        return None
    from safetensors import safe_open

    with safe_open(str(path), "pt") as f:
        return layouts.of_metadata(f.metadata())


def load_model(path, layout=None):
    """The checkpoint's model in `layout` (else the one it carries, else bimacs), and that layout."""
    layout = layout or checkpoint_layout(path)
    state = strip_module(load_state(path))
    kind = kind_of(state)
    widths = check(state, kind, layout)
    model = DEFINITIONS[kind][0](widths) if layout is None else DEFINITIONS[kind][0](widths, layout=layout)
    model.load_state_dict(state)
    return model.eval(), layout


def segment(model, files, layout=None, quiet=True):
    """Each file's (name, truth, prediction); a progress bar on stderr where it is a terminal,
    unless `quiet`."""
    files = list(files)
    bar = tqdm(files, desc="evaluate", unit="sequence", file=sys.stderr, disable=True if quiet else None)
    return [(str(f), *predict_file(model, f, layout)) for f in bar]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint")
    p.add_argument("sequences", nargs="+", help="JSON sequences or directories of them")
    p.add_argument("--json", help="write the metrics and per-sequence labels here")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--graph", metavar="NAME|FILE", help="the layout of a checkpoint that carries none")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (it is drawn on stderr only where that is a terminal)")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        model, layout = load_model(args.checkpoint, layouts.load(args.graph) if args.graph else None)
        results = segment(model, sequence_files(args.sequences), layout, quiet=args.quiet)
    except (CheckpointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    m = report([(t, p) for _, t, p in results])
    print(f"{m['sequences']} sequences, {m['frames']} labelled frames (PyTorch {torch.__version__}, float32)")
    print(f"accuracy {m['accuracy']:.2f}%  F1 macro {m['f1_macro']:.2f}  F1@10 {m['f1@10']:.2f}  F1@25 {m['f1@25']:.2f}  "
          f"F1@50 {m['f1@50']:.2f}  edit {m['edit']:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "metrics": m,
            "sequences": [{"name": n, "labels": p.tolist()} for n, _, p in results],
        }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
