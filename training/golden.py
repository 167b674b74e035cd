"""Golden cases for the model variants the authors' code does not have (the paper's 768-wide
encoding projected to 512, ...) and for the authors' models in their second layout (IKEA ASM:
2-D, 20 nodes, 32 classes), produced by this folder's definitions in float64 in the layout of
the shared fixtures, so the runtime checks them as it checks the authors' cases:

    python training/golden.py tests/fixtures/variants --case mmgcn_projected_tiny_T27 ...
    python training/golden.py tests/fixtures/layouts --case tfgcn_ikea_tiny_T29 pgcn_ikea_tiny_T31

Per case: CASE.weights.safetensors (seeded random weights, BatchNorm statistics included, in
float32), CASE.io.safetensors (inputs, the float64 logits and block outputs, stored as
float32) and CASE.json (shapes, and `torch_float32_vs_reference_max_abs_per_tensor`: this
definition's own float32 error against its float64 run, per tensor, the yardstick the
runtime's tolerance is a multiple of).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

sys.path.insert(0, str(Path(__file__).resolve().parent))
import layout as layouts  # noqa: E402
import mmgcn  # noqa: E402
import pgcn  # noqa: E402
import tfgcn  # noqa: E402

# case -> (widths, frames T, camera frames (Ti, H, W), windows N, seed).
CASES = {
    "mmgcn_projected_tiny_T27": (mmgcn.Widths.divided(8).projected(8), 27, (2, 96, 128), 2, 7),
    "mmgcn_mid_tiny_T27": (mmgcn.Widths.divided(8).fused("mid"), 27, (2, 96, 128), 2, 8),
    "mmgcn_early_tiny_T27": (mmgcn.Widths.divided(8).fused("early"), 27, (2, 96, 128), 2, 9),
}
# Motion-only cases in another layout: case -> (model, layout, widths, frames T, windows N,
# seed). The authors' IKEA ASM setting (2-D pixel coordinates, 20 nodes, 32 classes) at the
# tiny widths; the checkpoints carry their layout in the metadata, as export.py writes it.
LAYOUT_CASES = {
    "tfgcn_ikea_tiny_T29": ("tfgcn", "ikea", tfgcn.Widths.divided(8), 29, 2, 11),
    "pgcn_ikea_tiny_T31": ("pgcn", "ikea", pgcn.Widths.divided(8), 31, 2, 12),
    # Sizes off every tile and window, three windows a batch, outputs kept in float64.
    # T = 82: PGCN's pyramid pooling resizes 2 bins to 82 frames, where PyTorch's nearest
    # index (an f32 scale) is not floor(dst * in / out).
    "pgcn_bimacs_tiny_T82_N3": ("pgcn", "bimacs", pgcn.Widths.divided(8), 82, 3, 13),
    "tfgcn_ikea_tiny_T133_N3": ("tfgcn", "ikea", tfgcn.Widths.divided(8), 133, 3, 14),
    "pgcn_ikea_tiny_T97_N3": ("pgcn", "ikea", pgcn.Widths.divided(8), 97, 3, 15),
}
# Cases whose logits are stored in float64 (the reference is checked against them to 1e-9,
# not only to float32's rounding), with fewer taps (in float32) to keep the files small.
F64_OUTPUTS = {"pgcn_bimacs_tiny_T82_N3", "tfgcn_ikea_tiny_T133_N3", "pgcn_ikea_tiny_T97_N3"}
F64_TAPPED = ("data_bn", "encoder.l10", "l10")
MOTION_MODELS = {"tfgcn": tfgcn.TFGCN, "pgcn": pgcn.PGCN}
MOTION_TAPPED = ("data_bn", "encoder.l1", "encoder.l5", "encoder.l10", "decoder", "classifier",
                 "l1", "l5", "l10", "jpu", "head")
# Batches of random inputs the BatchNorm statistics are calibrated on.
CALIBRATION_BATCHES = 8
# Module outputs stored as `act.NAME` (those the variant has), and the classifier's input as
# `in.classifier`.
TAPPED = ("data_bn", "pose_encoder", "motion_encoder.l10", "image_encoder", "image_extractor", "decoder1",
          "classifier")


def randomise(model, gen, batches):
    """Seeded weights: PyTorch's initialisation (drawn after seeding), BatchNorm affines away
    from identity, then every BatchNorm's statistics calibrated on `batches` of inputs
    (train-mode passes, cumulative averages), so activations keep their scale through the
    depth as a trained model's do. The refinement sees only N x Ti x cells values per channel
    a batch, so a variance can come out near zero; it is floored at 0.05, or 1/sqrt(var)
    compounds over the bottlenecks into a case no float32 run can follow."""
    for m in model.modules():
        if isinstance(m, (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d)):
            c = m.num_features
            m.weight.copy_(0.5 + torch.rand(c, generator=gen))
            m.bias.copy_(0.1 * torch.randn(c, generator=gen))
            m.momentum = None
            m.reset_running_stats()
        elif hasattr(m, "alpha") and isinstance(m.alpha, nn.Parameter):
            m.alpha.copy_(0.5 + torch.rand(m.alpha.shape, generator=gen))
    model.train()
    for motion, image in batches:
        model(motion, image)
    model.eval()
    for m in model.modules():
        if isinstance(m, (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d)):
            m.running_var.clamp_(min=0.05)


def run(model, motion, image):
    """-> {name: tensor}: the logits and the tapped block outputs."""
    out, hooks = {}, []
    modules = dict(model.named_modules())
    for name in (n for n in TAPPED if n in modules):
        module = modules[name]
        hooks.append(module.register_forward_hook(lambda _m, _i, y, name=name: out.__setitem__(f"act.{name}", y)))
    hooks.append(model.classifier.register_forward_pre_hook(
        lambda _m, x: out.__setitem__("in.classifier", x[0])))
    with torch.no_grad():
        out["logits"] = model(motion, image)
    for h in hooks:
        h.remove()
    return out


def make(case, widths, t, frames, n, seed):
    gen = torch.Generator().manual_seed(seed)
    ti, h, w = frames

    def inputs():
        # Exactly representable in float32, so both runs see the same numbers.
        motion = (torch.tensor([0.0, -200.0, 900.0]).view(1, 3, 1, 1, 1)
                  + 150.0 * torch.randn(n, 3, t, mmgcn.NUM_NODES, 1, generator=gen))
        return motion, torch.rand(n, 3, ti, h, w, generator=gen)

    motion, image = inputs()
    torch.manual_seed(seed)
    model = mmgcn.MMGCN(widths)
    calibration = [(m.double(), i.double()) for m, i in (inputs() for _ in range(CALIBRATION_BATCHES))]
    with torch.no_grad():
        # In float64, so the statistics (rounded to float32 below) do not depend on the
        # machine's float32 kernels or thread count.
        randomise(model.double(), gen, calibration)
    weights = {k: v.detach().float().contiguous() for k, v in model.state_dict().items()}
    model.load_state_dict(weights)  # the float32 values both runs use
    want = run(model.double(), motion.double(), image.double())
    got = run(model.float(), motion.float(), image.float())
    errors = {k: float((got[k].double() - want[k]).abs().max()) for k in want}
    io = {"motion": motion.float(), "image": image.float()}
    io.update({k: v.float().contiguous() for k, v in want.items()})
    return weights, io, errors


def layout_inputs(layout, n, t, gen):
    """Coordinates of `layout`: 2-D pixels around the middle of a 640x480 picture, 3-D
    millimetres as the bimacs cases; rounded to float32 values both runs see alike."""
    if layout.coordinates == 2:
        centre, spread = torch.tensor([320.0, 240.0]), 60.0
    else:
        centre, spread = torch.tensor([0.0, -200.0, 900.0]), 150.0
    c = centre.view(1, -1, 1, 1, 1)
    x = c + spread * torch.randn(n, layout.coordinates, t, layout.num_nodes, 1, generator=gen)
    if layout.confidence:
        x = torch.cat([x, torch.rand(n, 1, t, layout.num_nodes, 1, generator=gen)], dim=1)
    return x.float()


def make_layout_case(kind, layout_name, widths, t, n, seed, wide=False):
    """A motion-only model in another layout: seeded weights, calibrated statistics, the
    float64 logits and taps, and PyTorch's own float32 error per tensor."""
    layout = layouts.load(layout_name)
    gen = torch.Generator().manual_seed(seed)
    motion = layout_inputs(layout, n, t, gen)
    torch.manual_seed(seed)
    model = MOTION_MODELS[kind](widths, layout=layout)
    calibration = [(layout_inputs(layout, n, t, gen).double(), None) for _ in range(CALIBRATION_BATCHES)]
    with torch.no_grad():
        randomise(_MotionOnly(model.double()), gen, calibration)
    weights = {k: v.detach().float().contiguous() for k, v in model.state_dict().items()}
    model.load_state_dict(weights)
    want = run_motion(model.double(), motion.double())
    got = run_motion(model.float(), motion.float())
    errors = {k: float((got[k].double() - want[k]).abs().max()) for k in want}
    if wide:
        keep = {"logits"} | {f"act.{t}" for t in F64_TAPPED}
        want = {k: v for k, v in want.items() if k in keep}
        errors = {k: v for k, v in errors.items() if k in keep}
    io = {"motion": motion}
    io.update({k: (v.clone() if wide and k == "logits" else v.float()).contiguous() for k, v in want.items()})
    return layout, weights, io, errors


class _MotionOnly(nn.Module):
    """`model(motion, image)` for a motion-only model, as `randomise` calls it."""

    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, motion, _image):
        return self.model(motion)


def run_motion(model, motion):
    out, hooks = {}, []
    modules = dict(model.named_modules())
    for name in (n for n in MOTION_TAPPED if n in modules):
        hooks.append(modules[name].register_forward_hook(
            lambda _m, _i, y, name=name: out.__setitem__(f"act.{name}", y)))
    with torch.no_grad():
        out["logits"] = model(motion)
    for h in hooks:
        h.remove()
    return out


def write_layout_case(out, case):
    from safetensors.torch import save_file

    kind, layout_name, widths, t, n, seed = LAYOUT_CASES[case]
    layout, weights, io, errors = make_layout_case(kind, layout_name, widths, t, n, seed, case in F64_OUTPUTS)
    save_file(weights, str(out / f"{case}.weights.safetensors"),
              metadata={layouts.METADATA_KEY: layout.to_json(), "source": f"training/golden.py {case}"})
    save_file(io, str(out / f"{case}.io.safetensors"))
    doc = {
        "model": kind,
        "source": f"training/golden.py ({case}: {widths}, layout {layout_name})",
        "layout": layout_name,
        "seed": seed,
        "shapes": {k: list(v.shape) for k, v in io.items()},
        "torch_float32_vs_reference_max_abs_per_tensor": errors,
        "torch": torch.__version__,
    }
    (out / f"{case}.json").write_text(json.dumps(doc, indent=1) + "\n")
    print(f"{case}: logits scale {float(io['logits'].abs().max()):.3g}, torch float32 error {errors['logits']:.3g}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", help="folder for the cases")
    p.add_argument("--case", nargs="*", choices=sorted(CASES) + sorted(LAYOUT_CASES),
                   help="only these (default: all)")
    args = p.parse_args(argv)
    from safetensors.torch import save_file

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)  # one thread: the float32 error does not depend on the machine's
    for case in args.case or sorted(CASES) + sorted(LAYOUT_CASES):
        if case in LAYOUT_CASES:
            write_layout_case(out, case)
            continue
        widths, t, frames, n, seed = CASES[case]
        weights, io, errors = make(case, widths, t, frames, n, seed)
        save_file(weights, str(out / f"{case}.weights.safetensors"))
        save_file(io, str(out / f"{case}.io.safetensors"))
        doc = {
            "model": "mmgcn",
            "source": f"training/golden.py ({case}: {widths})",
            "fusion": widths.fusion,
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
