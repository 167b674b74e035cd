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

For the cases in DRAWN, whose conditioning makes one figure a lottery (one f16 rounding of the
inputs moves PyTorch's own error several-fold), it also writes "draws": PyTorch's f16 error on
DRAWS copies of the inputs, each value x scaled by (1 + NOISE * u) with u in [-1, 1) from
xorshift64 seeded by the draw's number (`perturbed`, which the Rust test repeats bit for bit),
against a float64 forward of that same copy. The test compares the medians.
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


# One f16 rounding's worth of relative noise (half an f16 ulp at 1).
NOISE = 2.0**-11
DRAWS = 8
DRAWN = ["mmgcn_early_tiny_T27"]


def xorshift_uniform(seed, count):
    """count values in [-1, 1): xorshift64 (13, 7, 17) from seed * 0x9E3779B97F4A7C15 | 1,
    the top 53 bits of each state as a fraction."""
    s = (seed * 0x9E3779B97F4A7C15 | 1) & (2**64 - 1)
    out = []
    for _ in range(count):
        s ^= (s << 13) & (2**64 - 1)
        s ^= s >> 7
        s ^= (s << 17) & (2**64 - 1)
        out.append((s >> 11) / 2.0**53 * 2.0 - 1.0)
    return out


def perturbed(t, seed):
    """t (float32) with every value scaled by float32(1 + NOISE * u), u from xorshift_uniform."""
    u = torch.tensor(xorshift_uniform(seed, t.numel()), dtype=torch.float64)
    factor = (1.0 + NOISE * u).to(torch.float32).reshape(t.shape)
    return t.to(torch.float32) * factor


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
    out = {"logits_max_abs": err, "logits_rel": err / ref.abs().max().item(), "f32_logits_max_abs": f32}
    if case in DRAWN:
        out["draws"] = drawn_errors(model, half, io)
    return out


def drawn_errors(model, half, io):
    """PyTorch's f16 error on each perturbed copy of the inputs, against float64 on that copy.
    Draw d perturbs motion with seed 2d + 1 and the image with seed 2d + 2."""
    double = copy.deepcopy(model).double()
    errors = []
    for d in range(DRAWS):
        copy_io = {"motion": perturbed(io["motion"], 2 * d + 1)}
        if "image" in io:
            copy_io["image"] = perturbed(io["image"], 2 * d + 2)
        ref = logits(double, copy_io, torch.float64)
        errors.append((logits(half, copy_io, torch.float16) - ref).abs().max().item())
    return {"noise": NOISE, "errors": errors}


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
