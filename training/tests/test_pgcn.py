import unittest

import torch
from safetensors.torch import load_file

from common import TINY, fixture
from pgcn import PGCN, Widths, widths_of


def model_for(weights):
    w = load_file(str(weights))
    model = PGCN(widths_of(w)).double()
    model.load_state_dict(w)
    return model.eval()


def close(test, got, ref, what):
    err = (got - ref).abs().max().item()
    scale = ref.abs().max().item()
    # The fixtures hold float32 tensors: 1e-6 relative is the storage rounding.
    test.assertLess(err, 1e-6 * scale + 1e-7, f"{what}: max abs {err} at scale {scale}")


class Golden(unittest.TestCase):
    """The authors' code (float64, eval mode) computed the fixtures: same weights, same logits."""

    def check(self, weights, io):
        model = model_for(weights)
        data = load_file(str(io))
        with torch.no_grad():
            y = model(data["motion"].double())
        close(self, y, data["logits"].double(), "logits")

    def test_tiny(self):
        self.check(TINY / "pgcn_tiny_T26.weights.safetensors", TINY / "pgcn_tiny_T26.io.safetensors")

    def test_tiny_activations(self):
        """Each block's output, where the fixture stored it: the units, jpu, the head's pools."""
        model = model_for(TINY / "pgcn_tiny_T26.weights.safetensors")
        data = load_file(str(TINY / "pgcn_tiny_T26.io.safetensors"))
        got = {}

        def keep(name):
            return lambda _m, _i, out: got.__setitem__(name, out)

        for name, module in model.named_modules():
            if f"act.{name}" in data:
                module.register_forward_hook(keep(name))
        with torch.no_grad():
            model(data["motion"].double())
        stored = [k[len("act."):] for k in data if k.startswith("act.")]
        self.assertGreater(len(stored), 15)
        for name in stored:
            want = data[f"act.{name}"].double()
            if name == "data_bn":
                got[name] = got[name].reshape(want.shape)
            self.assertIn(name, got, f"no module named {name}")
            close(self, got[name], want, name)

    def test_full_width(self):
        w = fixture("pgcn_full_T64.weights.safetensors")
        if w is None:
            self.skipTest("full-width fixtures not found (MMGCN_FIXTURES)")
        self.check(w, fixture("pgcn_full_T64.io.safetensors"))

    def test_default_widths_have_the_authors_names(self):
        w = fixture("pgcn_full_T64.weights.safetensors")
        if w is None:
            self.skipTest("full-width fixtures not found (MMGCN_FIXTURES)")
        theirs = {k: tuple(v.shape) for k, v in load_file(str(w)).items()}
        ours = {k: tuple(v.shape) for k, v in PGCN().state_dict().items()}
        self.assertEqual(ours, theirs)


class Structure(unittest.TestCase):
    def test_widths(self):
        self.assertEqual(Widths.parse("/8"), Widths((8, 16, 32), 8))
        self.assertEqual(Widths.parse("full"), Widths())
        self.assertEqual(Widths.parse("16,32,64/16").pyramid, 16)
        for bad in ("8,16", "8,16/4", "a,b,c/4"):
            with self.assertRaises(ValueError):
                Widths.parse(bad)
        m = PGCN(Widths.parse("16,32,64/16"))
        self.assertEqual(widths_of(m.state_dict()), Widths((16, 32, 64), 16))
        with self.assertRaisesRegex(ValueError, "not a PGCN"):
            widths_of({"a.weight": torch.zeros(1)})

    def test_odd_lengths_and_strides(self):
        m = PGCN(Widths.divided(8)).eval()
        for t in (1, 2, 97):
            y = m(torch.randn(2, 3, t, 26, 1) * 100)
            self.assertEqual(tuple(y.shape), (2, 14, t))
            self.assertTrue(torch.isfinite(y).all())
        self.assertEqual(tuple(m({"motion": torch.randn(1, 3, 9, 26, 1)})["pred_motion"].shape), (1, 14, 9))

    def test_trains(self):
        """Gradients reach every parameter (the attention's scalar c_i and PA included)."""
        m = PGCN(Widths.divided(8)).train()
        y = m(torch.randn(2, 3, 16, 26, 1))
        y.square().mean().backward()
        dead = [k for k, p in m.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
        self.assertEqual(dead, [])


if __name__ == "__main__":
    unittest.main()
