"""Golden cases from the authors' own code (a checkout of `xh20/GCN-HAU` given by --authors,
not part of this repository), at full width, in any of its layouts, with the float64 outputs
stored in float64:

    python training/golden_authors.py OUT --authors ../GCN-HAU --case tfgcn_ikea_full_T133

Per case, in the layout of the shared fixtures: CASE.weights.safetensors (seeded random
weights with calibrated BatchNorm statistics, stored in the case's dtype), CASE.io.safetensors
(`motion` in float32; `logits` and the tapped block outputs `act.*` of the float64 run, in
float64) and CASE.json (`torch_float32_vs_reference_max_abs_per_tensor`: the same model's own
float32 error against its float64 run, per tensor).

The authors' code runs unchanged but for what float64 on a CPU needs (the same patches the
shared fixtures name): `.cuda()` is the identity, MMGCN's Gaussian kernel and fresh LayerNorm
take the input's dtype, and `matplotlib` (imported by the graph files for plots) is stubbed.
Weights follow the shared fixtures' recipe: conv W ~ N(0, 1/fan_in), bias ~ N(0, 0.05),
BatchNorm weight U(0.5, 1.5), bias N(0, 0.1); PGCN's PA ~ N(0, 0.1), TFGCN's PA = A +
N(0, 0.1), alpha U(0.2, 1); each BatchNorm's statistics are those of the input it meets on
calibration data (in execution order, float64), the variance floored at 1% of the layer's mean
variance, then mean += N(0, 0.1) sigma and var *= U(0.5, 2); data_bn's at the scale of the
raw coordinates.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import types
from pathlib import Path

import torch
import torch.nn as nn

# case -> (model, layout, T, N, weights dtype, seed).
CASES = {
    "tfgcn_ikea_full_T133": ("tfgcn", "ikea", 133, 2, torch.float16, 2101),
    "pgcn_ikea_full_T133": ("pgcn", "ikea", 133, 2, torch.float16, 2102),
    "tfgcn_ikea_full_T97_N3": ("tfgcn", "ikea", 97, 3, torch.float16, 2103),
    "pgcn_bimacs_full_T97": ("pgcn", "bimacs", 97, 2, torch.float16, 2104),
    "tfgcn_bimacs_full_T121_N3": ("tfgcn", "bimacs", 121, 3, torch.float16, 2105),
}
LAYOUTS = {
    # graph, nodes, coordinates, classes, centre, spread
    "bimacs": ("graph.bimacs_partbdy.Graph", 26, 3, 14, (0.0, -200.0, 900.0), 150.0),
    "ikea": ("graph.ikea.Graph", 20, 2, 32, (320.0, 240.0), 60.0),
}
# What each graph's constructor takes besides the labelling mode.
GRAPH_ARGS = {
    "bimacs": {"num_node": 26},
    "ikea": {},
}
TAPPED = ("data_bn", "l1", "l5", "l10", "jpu", "encoder.l1", "encoder.l5", "encoder.l10", "decoder")
CALIBRATION_SEQUENCES = 8


def import_authors(path: Path):
    """The authors' modules, importable from `path`, with the float64-on-CPU patches."""
    sys.path.insert(0, str(path))
    for name in ("matplotlib", "matplotlib.pyplot"):
        sys.modules.setdefault(name, types.ModuleType(name))
    torch.Tensor.cuda = lambda self, *a, **k: self  # their PGCN moves A with .cuda()
    from model import pgcn, tfgcn  # noqa: E402

    return {"pgcn": pgcn.Model, "tfgcn": tfgcn.Model}


def build(models, kind, layout):
    graph, v, c, classes, _, _ = LAYOUTS[layout]
    args = dict(num_class=classes, num_point=v, num_person=1, graph=graph,
                graph_args={"labeling_mode": "spatial", **GRAPH_ARGS[layout]}, in_channels=c)
    # PGCN's own `dataset='ikea'` branch reads num_point before setting it; its default
    # branch takes the graph as given.
    return models[kind](**args)


def inputs(layout, n, t, gen):
    """Coordinates exactly representable in float32 (both runs see the same numbers)."""
    _, v, c, _, centre, spread = LAYOUTS[layout]
    x = torch.tensor(centre).view(1, c, 1, 1, 1) + spread * torch.randn(n, c, t, v, 1, generator=gen)
    return x.float()


def randomise(model, gen, kind, calibration):
    for name, p in model.named_parameters():
        if name.endswith("PA"):
            base = p.detach().clone() if kind == "tfgcn" else torch.zeros_like(p)
            p.copy_(base + 0.1 * torch.randn(p.shape, generator=gen, dtype=p.dtype))
        elif name.endswith("alpha"):
            p.copy_(0.2 + 0.8 * torch.rand(p.shape, generator=gen, dtype=p.dtype))
    for m in model.modules():
        if isinstance(m, (nn.Conv1d, nn.Conv2d, nn.Conv3d)):
            fan_in = m.weight[0].numel()
            m.weight.copy_(torch.randn(m.weight.shape, generator=gen, dtype=m.weight.dtype) / math.sqrt(fan_in))
            if m.bias is not None:
                m.bias.copy_(0.05 * torch.randn(m.bias.shape, generator=gen, dtype=m.bias.dtype))
        elif isinstance(m, (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d)):
            m.weight.copy_(0.5 + torch.rand(m.num_features, generator=gen, dtype=m.weight.dtype))
            m.bias.copy_(0.1 * torch.randn(m.num_features, generator=gen, dtype=m.bias.dtype))
    calibrate(model, gen, calibration)


def calibrate(model, gen, batch):
    """Each BatchNorm's statistics from the input it receives, in execution order (one eval
    pass: a pre-hook sets them before the layer runs)."""
    bns = [m for m in model.modules() if isinstance(m, (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d))]

    def hook(m, args):
        x = args[0]
        dims = [d for d in range(x.dim()) if d != 1]
        mean, var = x.mean(dims), x.var(dims, unbiased=False)
        if m is model.data_bn:
            var = var.clamp(100.0, 6e4)
        else:
            var = var.clamp(min=0.01 * float(var.mean()))
        sigma = var.sqrt()
        m.running_mean.copy_(mean + 0.1 * torch.randn(mean.shape, generator=gen, dtype=mean.dtype) * sigma)
        m.running_var.copy_(var * (0.5 + 1.5 * torch.rand(var.shape, generator=gen, dtype=var.dtype)))

    handles = [bn.register_forward_pre_hook(hook) for bn in bns]
    model.eval()
    with torch.no_grad():
        model({"motion": batch})
    for h in handles:
        h.remove()


def run(model, motion):
    out, hooks = {}, []
    modules = dict(model.named_modules())
    for name in (n for n in TAPPED if n in modules):
        hooks.append(modules[name].register_forward_hook(
            lambda _m, _i, y, name=name: out.__setitem__(f"act.{name}", y)))
    with torch.no_grad():
        out["logits"] = model({"motion": motion})["pred_motion"]
    for h in hooks:
        h.remove()
    return out


def make(models, case):
    kind, layout, t, n, dtype, seed = CASES[case]
    gen = torch.Generator().manual_seed(seed)
    motion = inputs(layout, n, t, gen)
    torch.manual_seed(seed)
    model = build(models, kind, layout).double()
    calibration = torch.cat([inputs(layout, 1, t, gen) for _ in range(CALIBRATION_SEQUENCES)]).double()
    with torch.no_grad():
        randomise(model, gen, kind, calibration)
    stored = {k: (v.to(dtype) if v.is_floating_point() else v).contiguous()
              for k, v in model.state_dict().items()}
    model.load_state_dict({k: v.double() if v.is_floating_point() else v for k, v in stored.items()})
    want = run(model.double().eval(), motion.double())
    got = run(model.float().eval(), motion.float())
    errors = {k: float((got[k].double() - want[k]).abs().max()) for k in want}
    io = {"motion": motion}
    io.update({k: v.contiguous() for k, v in want.items()})
    return stored, io, errors


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", help="folder for the cases")
    p.add_argument("--authors", required=True, type=Path, help="a checkout of xh20/GCN-HAU")
    p.add_argument("--case", nargs="*", choices=sorted(CASES), help="only these (default: all)")
    args = p.parse_args(argv)
    from safetensors.torch import save_file

    models = import_authors(args.authors.resolve())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)  # the float32 error then does not depend on the machine's threads
    for case in args.case or sorted(CASES):
        kind, layout, t, n, dtype, seed = CASES[case]
        weights, io, errors = make(models, case)
        save_file(weights, str(out / f"{case}.weights.safetensors"),
                  metadata={"source": f"xh20/GCN-HAU model/{kind}.py, training/golden_authors.py {case}"})
        save_file(io, str(out / f"{case}.io.safetensors"))
        doc = {
            "model": kind,
            "source": f"xh20/GCN-HAU model/{kind}.py (training/golden_authors.py {case})",
            "layout": layout,
            "N": n,
            "T": t,
            "weights_dtype": str(dtype).removeprefix("torch."),
            "reference_dtype": "float64",
            "outputs_dtype": "float64",
            "seed": seed,
            "shapes": {k: list(v.shape) for k, v in io.items()},
            "torch_float32_vs_reference_max_abs_per_tensor": errors,
            "torch": torch.__version__,
        }
        (out / f"{case}.json").write_text(json.dumps(doc, indent=1) + "\n")
        scale = float(io["logits"].abs().max())
        print(f"{case}: logits scale {scale:.3g}, torch float32 error {errors['logits']:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
