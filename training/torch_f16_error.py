"""PyTorch's own half-precision error on each golden fixture, for the runtime's f16 bound.

For every case it loads the fixture's weights into this folder's definition (checked against
the authors' code by the golden tests), converts the model with `.half()`, runs the fixture's
inputs and compares the logits with the float64 reference stored in the fixture. The
definitions compute the sinusoidal encoding in float32 whatever their input (as the authors'
code does), which `.half()` modules then refuse, so every module with weights casts its
floating inputs to its own dtype first; nothing else is changed.

    python training/torch_f16_error.py [--out tests/fixtures/torch_f16.json]

Writes {case: {"logits_max_abs", "logits_rel", "f32_logits_max_abs"}} with the torch version;
`tests/golden_f16.rs` holds the runtime's f16 storage to 1.5x these.
"""

import argparse
import copy
import json
import os
import sys
from pathlib import Path

import torch
from safetensors.torch import load_file

TRAINING = Path(__file__).resolve().parent
REPO = TRAINING.parent
sys.path.insert(0, str(TRAINING))
from export import DEFINITIONS, check, kind_of  # noqa: E402

FULL = ["pgcn_full_T64", "tfgcn_full_T64", "mmgcn_reduced_T90"]
TINY = ["pgcn_tiny_T26", "tfgcn_tiny_T23", "mmgcn_tiny_T27"]
VARIANTS = ["mmgcn_projected_tiny_T27", "mmgcn_mid_tiny_T27", "mmgcn_early_tiny_T27"]


def cast_inputs(module, args):
    w = next(module.parameters(recurse=False), None)
    if w is None:
        return None
    return tuple(a.to(w.dtype) if torch.is_tensor(a) and a.is_floating_point() else a for a in args)


def logits(model, io, dtype):
    args = [io["motion"].to(dtype)]
    if "image" in io:
        args.append(io["image"].to(dtype))
    with torch.no_grad():
        return model(*args).double()


def case_error(folder, case):
    w = load_file(str(folder / f"{case}.weights.safetensors"))
    io = load_file(str(folder / f"{case}.io.safetensors"))
    kind = kind_of(w)
    model = DEFINITIONS[kind][0](check(w, kind))
    model.load_state_dict(w, strict=False)
    model = model.eval().float()
    half = copy.deepcopy(model).half()
    for m in half.modules():
        m.register_forward_pre_hook(cast_inputs)
    ref = io["logits"].double()
    f32 = (logits(model, io, torch.float32) - ref).abs().max().item()
    err = (logits(half, io, torch.float16) - ref).abs().max().item()
    return {"logits_max_abs": err, "logits_rel": err / ref.abs().max().item(), "f32_logits_max_abs": f32}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=str(REPO / "tests" / "fixtures" / "torch_f16.json"))
    a = p.parse_args()
    full = Path(os.environ.get("MMGCN_FIXTURES", REPO.parent / "shared" / "fixtures"))
    folders = [(full, FULL), (REPO / "tests/fixtures/tiny", TINY), (REPO / "tests/fixtures/variants", VARIANTS)]
    out = {"torch": torch.__version__, "device": "cpu", "cases": {}}
    for folder, cases in folders:
        for case in cases:
            out["cases"][case] = case_error(folder, case)
            print(case, out["cases"][case], flush=True)
    Path(a.out).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
