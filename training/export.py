"""Convert a PyTorch checkpoint to the safetensors file the mmgcn runtime loads.

    python training/export.py runs/demo.pt models/demo.safetensors

    python training/export.py runs/ikea.pt models/demo_tfgcn_ikea.safetensors --graph ikea

Takes a plain state dict saved with `torch.save` (this recipe's OUT.pt, or the authors'
`train.py` checkpoints), optionally nested under "state_dict" / "model" / "weights", with any
`module.` prefix (DataParallel) stripped. A TFGCN, PGCN or MMGCN state dict is recognised by
its names and checked name by name and shape by shape against that model's definition
(`tfgcn.py`, `pgcn.py`, `mmgcn.py`) at the checkpoint's own widths. Anything else is refused
with a message, and nothing is written.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mmgcn import MMGCN  # noqa: E402
from mmgcn import widths_of as mmgcn_widths_of  # noqa: E402
from pgcn import PGCN  # noqa: E402
from pgcn import widths_of as pgcn_widths_of  # noqa: E402
from tfgcn import TFGCN, widths_of  # noqa: E402

import layout as layouts  # noqa: E402


class CheckpointError(ValueError):
    pass


def load_state(path):
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such file")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file
        try:
            return load_file(str(path))
        except Exception as e:  # noqa: BLE001
            raise CheckpointError(f"{path}: not a readable safetensors file ({e})") from None
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001
        raise CheckpointError(f"{path}: not a PyTorch checkpoint that loads without running code "
                              f"(torch.load weights_only): {e}") from None
    for key in ("state_dict", "model", "weights"):
        if isinstance(obj, dict) and key in obj and isinstance(obj[key], dict):
            obj = obj[key]
    if not isinstance(obj, dict) or not obj:
        raise CheckpointError(f"{path}: expected a state dict (name -> tensor), found {type(obj).__name__}")
    bad = [k for k, v in obj.items() if not isinstance(k, str) or not torch.is_tensor(v)]
    if bad:
        raise CheckpointError(f"{path}: {len(bad)} entries are not tensors, e.g. {bad[:3]}")
    return obj


def strip_module(state):
    return {k[len("module."):] if k.startswith("module.") else k: v for k, v in state.items()}


def kind_of(state):
    names = list(state)
    if any(n.startswith(("motion_encoder.", "image_encoder.")) for n in names):
        return "MMGCN"
    if any(n.startswith("encoder.l1.gcn1.convs.") for n in names):
        return "TFGCN"
    if any(n.startswith("l1.gcn1.conv_a.") for n in names):
        return "PGCN"
    raise CheckpointError(
        f"not a PGCN, TFGCN or MMGCN checkpoint: expected names like `encoder.l1.gcn1.convs.0.conv1.weight`"
        f" (TFGCN), `l1.gcn1.conv_a.0.weight` (PGCN) or `motion_encoder.l1...` (MMGCN); found "
        f"{len(names)} names, e.g. {names[:4]}")


def check_against(state, kind, model, widths_of, layout=None):
    """Every name and shape must be `model`'s at the checkpoint's own widths, in `layout`
    (bimacs when None). Returns the widths."""
    try:
        widths = widths_of(state)
        expected = (model(widths) if layout is None else model(widths, layout=layout)).state_dict()
    except (ValueError, RuntimeError) as e:
        raise CheckpointError(f"{kind} checkpoint with unreadable widths: {e}") from None
    problems = []
    unknown = sorted(set(state) - set(expected))
    missing = sorted(set(expected) - set(state))
    if unknown:
        problems.append(f"{len(unknown)} unknown names: {unknown[:8]}")
    if missing:
        problems.append(f"{len(missing)} missing names: {missing[:8]}")
    for k in sorted(set(state) & set(expected)):
        if tuple(state[k].shape) != tuple(expected[k].shape):
            problems.append(f"`{k}` has shape {tuple(state[k].shape)}, expected {tuple(expected[k].shape)}")
    if problems:
        where = "" if layout is None else f" in the layout `{layout.name}`"
        raise CheckpointError(f"{kind} checkpoint at widths {widths}{where} does not match the model:\n  "
                              + "\n  ".join(problems))
    return widths


# Each kind's definition and the function that reads its widths back from a state dict.
DEFINITIONS = {"TFGCN": (TFGCN, widths_of), "PGCN": (PGCN, pgcn_widths_of), "MMGCN": (MMGCN, mmgcn_widths_of)}


def check(state, kind, layout=None):
    """`check_against` for `kind`'s definition in `layout`; returns the checkpoint's widths."""
    model, widths_of_kind = DEFINITIONS[kind]
    return check_against(state, kind, model, widths_of_kind, layout)


def convert(src, dst, metadata=None, layout=None):
    """Reads `src`, checks it in `layout` (bimacs when None), writes `dst` (float32; BN
    counters stay int64) with the layout in its metadata (`mmgcn.layout`). Returns the kind."""
    layout = layout or layouts.load("bimacs")
    state = strip_module(load_state(src))
    kind = kind_of(state)
    meta = {"source": Path(src).name, "model": kind}
    meta["widths"] = json.dumps(dataclasses.asdict(check(state, kind, layout)))
    meta[layouts.METADATA_KEY] = layout.to_json()
    meta.update(metadata or {})
    out = {}
    for k, v in state.items():
        if v.is_floating_point():
            v = v.to(torch.float32)
        elif k.endswith("num_batches_tracked"):
            v = v.to(torch.int64)
        else:
            raise CheckpointError(f"`{k}` has dtype {v.dtype}: expected a floating-point tensor")
        if v.is_floating_point() and not torch.isfinite(v).all():
            raise CheckpointError(f"`{k}` holds NaN or infinite values")
        out[k] = v.contiguous()
    from safetensors.torch import save_file
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".partial")
    try:
        save_file(out, str(tmp), metadata=meta)
        os.replace(tmp, dst)
    finally:
        if tmp.exists():
            tmp.unlink()
    return kind


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", help=".pt state dict (or .safetensors)")
    p.add_argument("output", help="the .safetensors file to write")
    p.add_argument("--note", help="a line saying how the weights were trained (metadata `training`)")
    p.add_argument("--graph", default="bimacs", metavar="NAME|FILE",
                   help="the layout it was trained on: bimacs (default), ikea, or a layout JSON file; "
                        "written into the metadata, where the runtime reads it")
    args = p.parse_args(argv)
    try:
        layout = layouts.load(args.graph)
        kind = convert(args.checkpoint, args.output, {"training": args.note} if args.note else None, layout)
    except (CheckpointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {kind} weights to {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
