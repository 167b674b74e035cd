import unittest

import numpy as np
import torch
from safetensors.torch import load_file

from common import TINY, fixture
from tfgcn import TFGCN, Widths, adjacency, widths_of


def golden(weights, io):
    w = load_file(str(weights))
    model = TFGCN(widths_of(w)).double()
    model.load_state_dict(w)
    model.eval()
    data = load_file(str(io))
    with torch.no_grad():
        y = model(data["motion"].double())
    return y, data["logits"].double()


class Golden(unittest.TestCase):
    """The authors' code (float64, eval mode) computed the fixtures: same weights, same logits."""

    def check(self, weights, io):
        y, ref = golden(weights, io)
        err = (y - ref).abs().max().item()
        scale = ref.abs().max().item()
        # The fixtures hold float32 logits: 1e-6 relative is the storage rounding.
        self.assertLess(err, 1e-6 * scale + 1e-7, f"max abs {err} at logit scale {scale}")

    def test_tiny(self):
        self.check(TINY / "tfgcn_tiny_T23.weights.safetensors", TINY / "tfgcn_tiny_T23.io.safetensors")

    def test_full_width(self):
        w = fixture("tfgcn_full_T64.weights.safetensors")
        if w is None:
            self.skipTest("full-width fixtures not found (MMGCN_FIXTURES)")
        self.check(w, fixture("tfgcn_full_T64.io.safetensors"))

    def test_default_widths_have_the_authors_names(self):
        w = fixture("tfgcn_full_T64.weights.safetensors")
        if w is None:
            self.skipTest("full-width fixtures not found (MMGCN_FIXTURES)")
        theirs = {k: tuple(v.shape) for k, v in load_file(str(w)).items()}
        ours = {k: tuple(v.shape) for k, v in TFGCN().state_dict().items()}
        self.assertEqual(ours, theirs)


class Structure(unittest.TestCase):
    def test_widths(self):
        self.assertEqual(Widths.parse("/8"), Widths((8, 16, 32), (32, 48, 64), 64))
        self.assertEqual(Widths.parse("full"), Widths())
        self.assertEqual(Widths.parse("16,32,64/64,96,128/128").out, 128)
        with self.assertRaisesRegex(ValueError, "expected"):
            Widths.parse("8,16")
        m = TFGCN(Widths.parse("16,32,64/64,96,128/128"))
        self.assertEqual(widths_of(m.state_dict()), Widths((16, 32, 64), (64, 96, 128), 128))

    def test_adjacency_columns_sum_to_one_or_zero(self):
        a = adjacency()
        self.assertEqual(a.shape, (3, 26, 26))
        np.testing.assert_array_equal(a[0], np.eye(26))
        for m in a[1:]:
            sums = m.sum(axis=0)
            self.assertTrue(np.all((np.abs(sums - 1) < 1e-6) | (sums == 0)))
        self.assertEqual(a[1][:, 12:].sum(), 0.0)  # objects: self-loops only

    def test_odd_lengths_and_strides(self):
        m = TFGCN(Widths.divided(8)).eval()
        for t in (1, 2, 97):
            y = m(torch.randn(2, 3, t, 26, 1) * 100)
            self.assertEqual(tuple(y.shape), (2, 14, t))
            self.assertTrue(torch.isfinite(y).all())
        self.assertEqual(tuple(m({"motion": torch.randn(1, 3, 9, 26, 1)})["pred_motion"].shape), (1, 14, 9))


if __name__ == "__main__":
    unittest.main()
