"""Train a TFGCN (or a PGCN, `--model pgcn`, or an MMGCN, `--model mmgcn`) with the
SmoothLabelMix recipe on fixed-length windows.

    python training/train.py --windows train.npz --val held_out/ --out runs/demo

Writes OUT.pt (a plain state dict under the authors' names, as their `train.py` saves it) and
OUT.json (the recipe, the loss curve and, with --val, held-out metrics). Defaults are the
paper's: SGD, momentum 0.9 Nesterov, weight decay 2e-4, lr 0.2 on a cosine schedule, gradient
norm clipped to 1.0, Gaussian label smoothing (sigma 2) and mixup with Beta(0.2, 0.2).
`--causal` weights each window's loss towards its newest frames, for models that give
provisional streaming labels (the newest frames have the least context after them).
`--drop-nodes ETA` adds the robustness experiment's removal as an augmentation: every window
of a batch loses a fraction of its nodes in every frame (zeroed, as an absent object is),
the fraction drawn per window from [0, ETA]. MMGCN also reads each window's 1 fps camera
frames (the npz's `path`, as `mmgcn scenes --frames` writes it); mixup mixes the motion only,
as the authors' SmoothLabelMix does, and the frames go in as they are.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from data import load_sequence, load_window_frames, load_windows, sequence_files  # noqa: E402
from metrics import report  # noqa: E402
from smooth_label_mix import KINDS, mix_batch, smooth_label_mix_loss, smooth_labels  # noqa: E402
import mmgcn  # noqa: E402
import pgcn  # noqa: E402
import tfgcn  # noqa: E402
import layout as layouts  # noqa: E402

# The definitions this recipe trains, by --model: (model class, its widths type).
MODELS = {"tfgcn": (tfgcn.TFGCN, tfgcn.Widths), "pgcn": (pgcn.PGCN, pgcn.Widths),
          "mmgcn": (mmgcn.MMGCN, mmgcn.Widths)}


def fraction(text):
    """An argparse type: a float in [0, 1]."""
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text}: expected a fraction in [0, 1]")
    return value


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--windows", nargs="+", required=True, help="npz windows (data, label)")
    p.add_argument("--val", nargs="*", default=[], help="held-out JSON sequences or directories")
    p.add_argument("--out", required=True, help="output prefix: OUT.pt and OUT.json")
    p.add_argument("--model", choices=sorted(MODELS), default="tfgcn")
    p.add_argument("--graph", default="bimacs", metavar="NAME|FILE",
                   help="the layout of the windows and the model: bimacs (default), ikea, or a layout "
                        "JSON file (docs/layouts.md); pass the same to export.py")
    p.add_argument("--widths", default="/8",
                   help="'full', '/k', or 'e1,e2,e3/d1,d2,d3/out' (TFGCN) / 'e1,e2,e3/pyramid' (PGCN); MMGCN: "
                        "'full' or '/k', with '+projected' (the paper's encoding), '+mid' or '+early' (fusion)")
    p.add_argument("--causal", action="store_true",
                   help="weight each window's loss towards its newest frames (a linear ramp from 0.25 at the "
                        "first frame to 1.75 at the last, mean 1): the frames provisional streaming labels "
                        "are given for have little context after them")
    p.add_argument("--drop-nodes", type=fraction, default=0.0, metavar="ETA",
                   help="node-drop augmentation: zero a fraction in [0, ETA] of the nodes of every frame")
    p.add_argument("--labels", choices=KINDS, default="gaussian", help="label smoothing")
    p.add_argument("--sigma", type=float, default=2.0)
    p.add_argument("--box-size", type=int, default=5)
    p.add_argument("--edge", choices=("renormalise", "zeros"), default="renormalise")
    p.add_argument("--alpha", type=float, default=0.2, help="mixup Beta(alpha, alpha); 0 = no mixing")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--lr", type=float, default=0.2)
    p.add_argument("--momentum", type=float, default=0.9)
    p.add_argument("--weight-decay", type=float, default=2e-4)
    p.add_argument("--clip", type=float, default=1.0)
    p.add_argument("--warmup-steps", type=int, default=0)
    p.add_argument("--epochs", type=float, default=60.0, help="may be fractional")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="stop early after this long (the cosine schedule still spans --epochs)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--log-every", type=int, default=20)
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (it is drawn on stderr only where that is a terminal)")
    return p.parse_args(argv)


def learning_rate(step, total, base, warmup):
    if step < warmup:
        return base * (step + 1) / warmup
    return base * 0.5 * (1 + math.cos(math.pi * (step - warmup) / max(1, total - warmup)))


def drop_nodes(x, max_fraction, gen):
    """x (N, C, T, V, M) with round(f * V) nodes of every frame zeroed, f ~ U(0, max_fraction)
    per window, the nodes drawn per frame (the robustness experiment's removal, at random
    rates)."""
    if not 0.0 <= max_fraction <= 1.0:
        raise ValueError(f"--drop-nodes {max_fraction}: expected a fraction in [0, 1]")
    if max_fraction == 0.0:
        return x
    n, _, t, v, _ = x.shape
    k = torch.round(torch.rand(n, generator=gen) * max_fraction * v)
    ranks = torch.rand(n, t, v, generator=gen).argsort(-1).argsort(-1)
    dropped = ranks < k[:, None, None]
    return x.masked_fill(dropped[:, None, :, :, None], 0.0)


def newest_frames_weights(t):
    """`--causal`'s per-frame loss weights over a window of `t` frames: a linear ramp from 0.25
    (the oldest frame) to 1.75 (the newest), mean 1, so the loss keeps its scale."""
    if t == 1:
        return torch.ones(1)
    return 0.25 + 1.5 * torch.arange(t, dtype=torch.float32) / (t - 1)


def takes_images(model):
    return isinstance(model, mmgcn.MMGCN)


@torch.no_grad()
def predict(model, motion, image=None):
    """Whole-sequence eval-mode labels for motion (1, 3, T, V, 1) (and MMGCN's frames
    (1, 3, Ti, H, W) in [0, 1])."""
    model.eval()
    inputs = (torch.from_numpy(motion),) + ((torch.from_numpy(image),) if image is not None else ())
    logits = model(*inputs)
    return logits.argmax(dim=1)[0].numpy()


def predict_file(model, path, layout=None):
    """-> (labels, predicted labels) of one JSON sequence, its frames read when the model needs them."""
    if takes_images(model):
        motion, labels, image = load_sequence(path, frames=True, layout=layout)
        return labels, predict(model, motion, image)
    motion, labels = load_sequence(path, layout=layout)
    return labels, predict(model, motion)


def evaluate(model, files, layout=None):
    return report([predict_file(model, f, layout) for f in files])


def window_frames(files):
    """The camera frames of every npz in `files` -> (pictures (P, 3, H, W) uint8, index (N, Ti)
    into them, windows in the files' order)."""
    pictures, index, offset = [], [], 0
    for f in files:
        p, i = load_window_frames(f)
        pictures.append(p)
        index.append(i + offset)
        offset += len(p)
    return np.concatenate(pictures), np.concatenate(index)


def batch_frames(pictures, frame_index, idx):
    """The frames of windows `idx` -> (B, 3, Ti, H, W) float32 in [0, 1]."""
    x = torch.from_numpy(pictures[frame_index[idx]])  # (B, Ti, 3, H, W) bytes
    return x.permute(0, 2, 1, 3, 4).float() / 255.0


def main(argv=None):
    args = parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    gen = torch.Generator().manual_seed(args.seed)

    layout = layouts.load(args.graph)
    parts = [load_windows(p, layout=layout) for p in args.windows]
    motion = np.concatenate([m for m, _ in parts])
    labels = np.concatenate([l for _, l in parts])
    del parts
    n, t = labels.shape
    pictures = frame_index = None
    if args.model == "mmgcn":
        # (load_window_frames checks each file's paths against its own windows' length.)
        pictures, frame_index = window_frames(args.windows)
        if len(frame_index) != n:
            raise ValueError(f"{len(frame_index)} windows have frames, {n} have motion")
    val_files = sequence_files(args.val) if args.val else []
    model_class, widths_class = MODELS[args.model]
    widths = widths_class.parse(args.widths)
    model = model_class(widths, layout=layout)
    params = sum(p.numel() for p in model.parameters())
    steps_per_epoch = n // args.batch
    if steps_per_epoch == 0:
        raise SystemExit(f"{n} windows: fewer than one batch of {args.batch}")
    total = max(1, int(round(args.epochs * steps_per_epoch)))
    if pictures is not None:
        print(f"{len(pictures)} camera frames of {pictures.shape[2]}x{pictures.shape[3]}, "
              f"{frame_index.shape[1]} per window", flush=True)
    print(f"{n} windows of {t} frames; {args.model.upper()} {widths} ({params} parameters); {total} steps "
          f"of {args.batch} ({args.epochs} epochs); labels {args.labels}, mixup alpha {args.alpha}, "
          f"node drop up to {args.drop_nodes}", flush=True)
    opt = torch.optim.SGD(model.parameters(), lr=args.lr, momentum=args.momentum, nesterov=True,
                          weight_decay=args.weight_decay)
    history = []
    t0 = time.time()
    step = 0
    stopped_early = False
    # Off by itself where stderr is not a terminal (disable=None); the step lines go through
    # bar.write so they do not tear it.
    bar = tqdm(total=total, unit="step", desc="train", file=sys.stderr, disable=True if args.quiet else None,
               dynamic_ncols=True)
    while step < total:
        order = rng.permutation(n)
        for b in range(steps_per_epoch):
            if step >= total:
                break
            if args.max_minutes is not None and time.time() - t0 > 60 * args.max_minutes:
                stopped_early = True
                break
            idx = order[b * args.batch:(b + 1) * args.batch]
            x = drop_nodes(torch.from_numpy(motion[idx]), args.drop_nodes, gen)
            y = torch.from_numpy(labels[idx])
            targets, mask = smooth_labels(y, layout.num_classes, args.labels, args.sigma, args.box_size, args.edge)
            if args.causal:
                # A weighted mean over the labelled frames (soft_cross_entropy divides by the sum).
                mask = mask.float() * newest_frames_weights(t)[None, :]
            x, lam, perm = mix_batch(x, args.alpha, rng, gen)
            inputs = (x,) if pictures is None else (x, batch_frames(pictures, frame_index, idx))
            lr = learning_rate(step, total, args.lr, args.warmup_steps)
            for g in opt.param_groups:
                g["lr"] = lr
            model.train()
            logits = model(*inputs)
            loss = smooth_label_mix_loss(logits, targets, mask, lam, perm)
            opt.zero_grad()
            loss.backward()
            if args.clip > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), max_norm=args.clip)
            opt.step()
            step += 1
            bar.update(1)
            if step % args.log_every == 0 or step == total:
                with torch.no_grad():
                    # Against the larger share of each mixed frame's label.
                    y_main, m_main = (y, mask) if lam >= 0.5 else (y[perm], mask[perm])
                    acc = (logits.argmax(1) == y_main)[m_main > 0].float().mean().item()
                history.append({"step": step, "lr": lr, "loss": loss.item(), "train_acc": acc,
                                "seconds": time.time() - t0})
                bar.write(f"step {step}/{total} lr {lr:.4f} loss {loss.item():.4f} acc {100 * acc:.1f}% "
                          f"({time.time() - t0:.0f} s)", file=sys.stdout)
                sys.stdout.flush()
                bar.set_postfix(loss=f"{loss.item():.4f}", refresh=False)
        if stopped_early:
            bar.close()
            print(f"stopped after {args.max_minutes} minutes at step {step}/{total}", flush=True)
            break
    bar.close()
    seconds = time.time() - t0
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    torch.save(state, out.with_suffix(".pt"))
    record = {
        "recipe": {k: v for k, v in vars(args).items() if k not in ("windows", "val", "out")},
        "windows": [str(p) for p in args.windows], "num_windows": n, "window_frames": t,
        "model": args.model, "widths": dataclasses.asdict(widths), "layout": layout.name,
        "parameters": params, "steps": step, "planned_steps": total, "train_seconds": seconds,
        "threads": torch.get_num_threads(), "torch": torch.__version__, "history": history,
    }
    if val_files:
        record["held_out"] = evaluate(model, val_files, layout)
        record["held_out_files"] = len(val_files)
        m = record["held_out"]
        print(f"held-out ({len(val_files)} sequences, {m['frames']} frames): accuracy {m['accuracy']:.2f}%, "
              f"F1@10 {m['f1@10']:.2f}, F1@25 {m['f1@25']:.2f}, F1@50 {m['f1@50']:.2f}, edit {m['edit']:.2f}")
    out.with_suffix(".json").write_text(json.dumps(record, indent=1))
    print(f"trained {step} steps in {seconds:.0f} s; wrote {out.with_suffix('.pt')} and {out.with_suffix('.json')}"
          f" (export with --graph {args.graph})")
    return record


if __name__ == "__main__":
    try:
        main()
    except ValueError as e:  # bad input files: one line, nothing written
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
