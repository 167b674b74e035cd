import unittest

import torch
from safetensors.torch import load_file

from common import TINY, assert_close_to_fixture, block_outputs, fixture, golden_model
from pgcn import PGCN, Widths, widths_of


def model_for(weights):
    return golden_model(PGCN, widths_of, weights)


class Golden(unittest.TestCase):
    """The authors' code (float64, eval mode) computed the fixtures: same weights, same logits."""

    def check(self, weights, io):
        model = model_for(weights)
        data = load_file(str(io))
        with torch.no_grad():
            y = model(data["motion"].double())
        assert_close_to_fixture(self, y, data["logits"].double(), "logits")

    def test_tiny(self):
        self.check(TINY / "pgcn_tiny_T26.weights.safetensors", TINY / "pgcn_tiny_T26.io.safetensors")

    def test_tiny_activations(self):
        """Each block's output, where the fixture stored it: the units, jpu, the head's pools."""
        model = model_for(TINY / "pgcn_tiny_T26.weights.safetensors")
        data = load_file(str(TINY / "pgcn_tiny_T26.io.safetensors"))
        got = block_outputs(model, data)
        with torch.no_grad():
            model(data["motion"].double())
        stored = [k[len("act."):] for k in data if k.startswith("act.")]
        self.assertGreater(len(stored), 15)
        for name in stored:
            want = data[f"act.{name}"].double()
            if name == "data_bn":
                got[name] = got[name].reshape(want.shape)
            self.assertIn(name, got, f"no module named {name}")
            assert_close_to_fixture(self, got[name], want, name)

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
