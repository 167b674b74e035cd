import unittest

import torch
from safetensors.torch import load_file

from common import TINY, VARIANTS, assert_close_to_fixture, block_outputs, fixture, golden_model
import tfgcn
from mmgcn import MMGCN, Widths, smooth, widths_of


class Golden(unittest.TestCase):
    """The authors' code (float64, eval mode) computed the fixtures: same weights, same logits,
    the same task scores and each block's stored output."""

    def check(self, weights, io):
        model = golden_model(MMGCN, widths_of, weights)
        data = load_file(str(io))
        got = block_outputs(model, data)
        with torch.no_grad():
            out = model({"motion": data["motion"].double(), "image": data["image"].double()})
        assert_close_to_fixture(self, out["pred_motion"], data["logits"].double(), "logits")
        assert_close_to_fixture(self, out["pred_task"], data["pred_task"].double(), "pred_task")
        stored = [k[len("act."):] for k in data if k.startswith("act.")]
        self.assertGreater(len(stored), 15)
        for name in stored:
            want = data[f"act.{name}"].double()
            self.assertIn(name, got, f"no module named {name}")
            assert_close_to_fixture(self, got[name].reshape(want.shape), want, name)

    def test_tiny(self):
        self.check(TINY / "mmgcn_tiny_T27.weights.safetensors", TINY / "mmgcn_tiny_T27.io.safetensors")

    def test_reduced_width(self):
        w = fixture("mmgcn_reduced_T90.weights.safetensors")
        if w is None:
            self.skipTest("full-width fixtures not found (MMGCN_FIXTURES)")
        self.check(w, fixture("mmgcn_reduced_T90.io.safetensors"))


class Variants(unittest.TestCase):
    """The paper's variants (the 768-wide encoding with a 1x1 conv to 512; mid and early
    fusion): their golden cases are this definition's own float64 runs (`golden.py`); the
    runtime is held to them."""

    def test_the_committed_cases_are_what_golden_py_makes(self):
        import golden

        for case in golden.CASES:
            with self.subTest(case):
                self.check_case(golden, case)

    def check_case(self, golden, case):
        # The weights regenerate (to float32 rounding: the calibration's float64 sums may
        # round the other way on another machine), and the stored tensors are the float64
        # forward of the committed weights, every one of them.
        weights, io, _ = golden.make(case, *golden.CASES[case])
        committed = load_file(str(VARIANTS / f"{case}.weights.safetensors"))
        self.assertEqual(set(weights), set(committed))
        for k, v in committed.items():
            torch.testing.assert_close(weights[k], v, rtol=1e-5, atol=1e-6, msg=k)
        stored = load_file(str(VARIANTS / f"{case}.io.safetensors"))
        self.assertEqual(set(io), set(stored))
        model = golden_model(MMGCN, widths_of, VARIANTS / f"{case}.weights.safetensors")
        again = golden.run(model, stored["motion"].double(), stored["image"].double())
        for k in again:
            assert_close_to_fixture(self, again[k], stored[k].double(), k)

    def test_the_cases_load_by_their_names_and_reproduce_their_logits(self):
        for case, fusion, projection in [("mmgcn_projected_tiny_T27", "late", 64),
                                         ("mmgcn_mid_tiny_T27", "mid", 0),
                                         ("mmgcn_early_tiny_T27", "early", 0)]:
            model = golden_model(MMGCN, widths_of, VARIANTS / f"{case}.weights.safetensors")
            self.assertEqual((model.widths.fusion, model.widths.projection), (fusion, projection))
            data = load_file(str(VARIANTS / f"{case}.io.safetensors"))
            with torch.no_grad():
                out = model(data["motion"].double(), data["image"].double())
            assert_close_to_fixture(self, out, data["logits"].double(), f"{case} logits")

    def test_single_stream_fusions_drop_the_motion_stream(self):
        mid = MMGCN(Widths.divided(8).fused("mid")).state_dict()
        early = MMGCN(Widths.divided(8).fused("early")).state_dict()
        self.assertFalse(any(k.startswith("decoder1.") for k in list(mid) + list(early)))
        self.assertTrue(any(k.startswith("motion_encoder.") for k in mid))
        self.assertFalse(any(k.startswith("motion_encoder.") for k in early))
        self.assertEqual(tuple(mid["image_extractor.res.weight"].shape), (64, 64 + 32, 1, 1))
        self.assertEqual(tuple(early["image_extractor.res.weight"].shape), (64, 64 + 3, 1, 1))
        with self.assertRaisesRegex(ValueError, "fusion 'side'"):
            Widths.divided(8).fused("side")

    def test_full_width_has_the_papers_shapes(self):
        state = MMGCN(Widths().projected()).state_dict()
        self.assertEqual(tuple(state["pose_projection.weight"].shape), (512, 768, 1, 1))
        self.assertEqual(tuple(state["image_extractor.res.weight"].shape), (512, 1024, 1, 1))
        self.assertEqual(Widths.parse("/8+projected"), Widths.divided(8).projected(8))
        with self.assertRaisesRegex(ValueError, "projected"):
            Widths.parse("/8+side")


class Structure(unittest.TestCase):
    def test_widths_read_back(self):
        for w in (Widths.divided(8), Widths.divided(4), Widths.divided(8).projected(8),
                  Widths.divided(8).fused("mid"), Widths.divided(4).fused("early")):
            self.assertEqual(widths_of(MMGCN(w).state_dict()), w)
        with self.assertRaisesRegex(ValueError, "not an MMGCN"):
            widths_of({"a.weight": torch.zeros(1)})

    def test_default_widths_have_the_authors_shapes(self):
        """At the authors' widths the names are the tiny fixture's and every shape is 8 times
        its width (the tiny fixture is the authors' model with every width divided by 8)."""
        tiny = {k: tuple(v.shape) for k, v in load_file(str(TINY / "mmgcn_tiny_T27.weights.safetensors")).items()}
        ours = {k: tuple(v.shape) for k, v in MMGCN(Widths.divided(8)).state_dict().items()}
        self.assertEqual(ours, tiny)
        full = MMGCN().state_dict()
        self.assertEqual(set(full), set(tiny))
        self.assertEqual(tuple(full["classifier.out.0.weight"].shape), (14, 1024, 1, 1))
        self.assertEqual(tuple(full["image_extractor.res.weight"].shape), (512, 896, 1, 1))
        self.assertEqual(tuple(full["image_encoder.inception5b.branch2.1.conv3d.weight"].shape),
                         (384, 192, 3, 3, 3))

    def test_shapes_and_gradients(self):
        m = MMGCN(Widths.divided(8)).train()
        y = m(torch.randn(2, 3, 30, 26, 1), torch.rand(2, 3, 2, 60, 80))
        self.assertEqual(tuple(y.shape), (2, 14, 30))
        y.square().mean().backward()
        unused = {k for k, p in m.named_parameters() if p.grad is None}
        # Only the task head lies off the logits' path.
        self.assertTrue(all(k.startswith("task_head.") for k in unused), sorted(unused)[:5])
        self.assertEqual(tfgcn.Widths.divided(8), m.widths.motion)

    def test_smoothing_is_the_authors_gaussian(self):
        y = torch.zeros(1, 1, 5, dtype=torch.float64)
        y[0, 0, 2] = 1.0
        k = torch.exp(-torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64) / 2)
        torch.testing.assert_close(smooth(y)[0, 0, 1:4], k / k.sum(), rtol=0, atol=1e-15)
        self.assertEqual(smooth(torch.ones(1, 1, 4, dtype=torch.float64))[0, 0, 0].item(),
                         (k[1] + k[2]).item() / k.sum().item())


if __name__ == "__main__":
    unittest.main()
