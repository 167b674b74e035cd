import sys
import unittest
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from smooth_label_mix import (mix_batch, mixed_targets, smooth_label_mix_loss, smooth_labels,  # noqa: E402
                              smoothing_kernel, soft_cross_entropy)


def step_labels(t=60, at=30, a=2, b=5):
    y = torch.full((1, t), a, dtype=torch.long)
    y[0, at:] = b
    return y


class Smoothing(unittest.TestCase):
    def test_gaussian_kernel_is_13_taps_sigma_2(self):
        k = smoothing_kernel("gaussian", 2.0)
        self.assertEqual(k.numel(), 13)
        self.assertAlmostEqual(float(k.sum()), 1.0, places=12)
        self.assertAlmostEqual(float(k[6] / k[4]), float(np.exp(4 / 8)), places=9)

    def test_a_transition_becomes_an_s_curve_summing_to_one(self):
        y = step_labels()
        s, mask = smooth_labels(y, 14, "gaussian")
        self.assertTrue(mask.all())
        np.testing.assert_allclose(s.sum(1).numpy(), 1.0, atol=1e-6)
        a, b = s[0, 2].numpy(), s[0, 5].numpy()
        # Far from the step: one-hot. Across it: strictly monotone, symmetric, 0.5 between
        # frames 29 and 30 (the step is at 30), tails inside +-6 frames.
        np.testing.assert_allclose(a[:24], 1.0, atol=1e-7)
        np.testing.assert_allclose(b[36:], 1.0, atol=1e-7)
        self.assertTrue((np.diff(b[23:37]) > 0).all())
        np.testing.assert_allclose(b[29] + b[30], 1.0, atol=1e-6)
        np.testing.assert_allclose(b[30:36], 1 - b[29:23:-1], atol=1e-6)
        self.assertTrue(0.5 < b[30] < 0.7)
        # Other classes stay zero.
        self.assertEqual(float(s[0, [0, 1, 3, 4, 6]].abs().max()), 0.0)

    def test_box_makes_a_linear_ramp(self):
        s, _ = smooth_labels(step_labels(), 14, "box", box_size=5)
        b = s[0, 5].numpy()
        np.testing.assert_allclose(b[27:33], [0, 0.2, 0.4, 0.6, 0.8, 1.0], atol=1e-6)
        np.testing.assert_allclose(s.sum(1).numpy(), 1.0, atol=1e-6)

    def test_edges_and_unlabelled_frames(self):
        y = step_labels()
        y[0, 40:45] = -1
        s, mask = smooth_labels(y, 14, "gaussian")
        self.assertEqual(mask.sum().item(), 55)
        np.testing.assert_allclose(s.sum(1)[mask].numpy(), 1.0, atol=1e-6)
        self.assertEqual(float(s[0, :, 40:45].abs().max()), 0.0)
        # The authors' zero padding loses mass at the window edge; the interior is the same.
        z, _ = smooth_labels(step_labels(), 14, "gaussian", edge="zeros")
        self.assertLess(float(z[0, :, 0].sum()), 0.7)
        r, _ = smooth_labels(step_labels(), 14, "gaussian")
        np.testing.assert_allclose(z[0, :, 10:50].numpy(), r[0, :, 10:50].numpy(), atol=1e-6)
        # ... and is exactly a depthwise conv of the one-hot labels.
        onehot = F.one_hot(step_labels(), 14).double().permute(0, 2, 1)
        k = smoothing_kernel("gaussian").view(1, 1, -1).expand(14, 1, -1)
        ref = F.conv1d(onehot, k, padding=6, groups=14)
        np.testing.assert_allclose(z.numpy(), ref.numpy(), atol=1e-6)

    def test_onehot_is_unchanged(self):
        y = torch.randint(0, 14, (3, 40), generator=torch.Generator().manual_seed(3))
        s, _ = smooth_labels(y, 14, "onehot")
        self.assertTrue(torch.equal(s.argmax(1), y))
        self.assertEqual(float(s.max()), 1.0)

    def test_bad_labels_are_refused(self):
        with self.assertRaisesRegex(ValueError, "labels must be in -1..13, found 0..14"):
            smooth_labels(torch.tensor([[0, 14]]), 14)
        with self.assertRaisesRegex(ValueError, r"labels must be \(B, T\)"):
            smooth_labels(torch.tensor([0, 1]), 14)
        with self.assertRaisesRegex(ValueError, "label smoothing 'tri'"):
            smooth_labels(torch.tensor([[0, 1]]), 14, "tri")


class Mixing(unittest.TestCase):
    def test_mixed_labels_are_the_same_convex_combination_as_the_inputs(self):
        g = torch.Generator().manual_seed(7)
        x = torch.randn(6, 3, 50, 26, 1, generator=g) * 300
        y = torch.randint(0, 14, (6, 50), generator=g)
        s, mask = smooth_labels(y, 14, "gaussian")
        rng = np.random.default_rng(5)
        mixed, lam, perm = mix_batch(x, 0.2, rng, g)
        self.assertTrue(0.0 <= lam <= 1.0)
        self.assertFalse(torch.equal(perm, torch.arange(6)))
        np.testing.assert_allclose(mixed.numpy(), (lam * x + (1 - lam) * x[perm]).numpy(), rtol=1e-6, atol=1e-3)
        t, both = mixed_targets(s, mask, lam, perm)
        np.testing.assert_allclose(t.numpy(), (lam * s + (1 - lam) * s[perm]).numpy(), atol=1e-6)
        np.testing.assert_allclose(t.sum(1).numpy(), 1.0, atol=1e-6)
        # The two-term loss equals one soft-target CE against the mixed labels.
        logits = torch.randn(6, 14, 50, generator=g)
        two = smooth_label_mix_loss(logits, s, mask, lam, perm)
        one = soft_cross_entropy(logits, t, both)
        self.assertAlmostEqual(two.item(), one.item(), places=5)

    def test_lambda_follows_beta_0_2(self):
        rng = np.random.default_rng(1)
        x = torch.ones(4, 3, 5, 26, 1)
        lams = np.array([mix_batch(x, 0.2, rng)[1] for _ in range(4000)])
        # Beta(0.2, 0.2): mean 1/2, variance 1/(4 * 1.4), mostly near 0 or 1.
        self.assertAlmostEqual(lams.mean(), 0.5, delta=0.03)
        self.assertAlmostEqual(lams.var(), 1 / 5.6, delta=0.01)
        self.assertGreater(((lams < 0.1) | (lams > 0.9)).mean(), 0.5)

    def test_no_mixing_is_the_identity(self):
        x = torch.randn(4, 3, 5, 26, 1)
        mixed, lam, perm = mix_batch(x, 0.0)
        self.assertIs(mixed, x)
        self.assertEqual(lam, 1.0)

    def test_loss_ignores_unlabelled_frames(self):
        g = torch.Generator().manual_seed(2)
        y = torch.randint(0, 14, (2, 30), generator=g)
        logits = torch.randn(2, 14, 30, generator=g)
        s, mask = smooth_labels(y, 14, "onehot")
        full = soft_cross_entropy(logits, s, mask)
        self.assertAlmostEqual(full.item(), F.cross_entropy(logits, y).item(), places=5)
        y2 = y.clone()
        y2[:, :10] = -1
        s2, m2 = smooth_labels(y2, 14, "onehot")
        part = soft_cross_entropy(logits, s2, m2)
        self.assertAlmostEqual(part.item(), F.cross_entropy(logits, y2, ignore_index=-1).item(), places=5)


if __name__ == "__main__":
    unittest.main()
