"""Paths shared by the tests: the repository, its committed tiny fixtures, the full-width
fixtures (MMGCN_FIXTURES, default ../shared/fixtures beside the repository) and the CLI."""

import os
import subprocess
import sys
from pathlib import Path

TRAINING = Path(__file__).resolve().parents[1]
REPO = TRAINING.parent
sys.path.insert(0, str(TRAINING))
TINY = REPO / "tests" / "fixtures" / "tiny"
VARIANTS = REPO / "tests" / "fixtures" / "variants"
FIXTURES = Path(os.environ.get("MMGCN_FIXTURES", REPO.parent / "shared" / "fixtures"))


def fixture(name):
    """A full-width fixture path, or None (a failure under CI=true)."""
    p = FIXTURES / name
    if p.exists():
        return p
    if os.environ.get("CI") == "true":
        raise FileNotFoundError(f"CI=true and the fixture {p} is missing (set MMGCN_FIXTURES)")
    return None


def mmgcn(*args, check=True):
    """Runs the CLI (built in release mode first if needed) and returns the completed process."""
    cmd = ["cargo", "run", "--release", "--quiet", "--", *map(str, args)]
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True,
                       env={**os.environ, "XDG_RUNTIME_DIR": os.environ.get("XDG_RUNTIME_DIR", "/tmp")})
    if check and p.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stdout}\n{p.stderr}")
    return p


def golden_model(cls, widths_of, weights):
    """`cls` at the widths of the safetensors file `weights`, loaded from it: float64, eval."""
    from safetensors.torch import load_file
    w = load_file(str(weights))
    model = cls(widths_of(w)).double()
    model.load_state_dict(w)
    return model.eval()


def assert_close_to_fixture(test, got, ref, what):
    """The fixtures hold float32 tensors: 1e-6 of the scale is their storage rounding."""
    err = (got - ref).abs().max().item()
    scale = ref.abs().max().item()
    test.assertLess(err, 1e-6 * scale + 1e-7, f"{what}: max abs {err} at scale {scale}")


def block_outputs(model, stored):
    """Hooks every module of `model` whose name has an `act.NAME` in `stored`; returns the dict
    the next forward fills with their outputs."""
    got = {}
    for name, module in model.named_modules():
        if f"act.{name}" in stored:
            module.register_forward_hook(lambda _m, _i, out, name=name: got.__setitem__(name, out))
    return got
