import json
import tempfile
import unittest
from pathlib import Path

import numpy as np
import torch

import common  # noqa: F401  (first: puts training/ on the path)
from export import convert
from pgcn import PGCN
from pgcn import Widths as PgcnWidths
from tfgcn import TFGCN, Widths
import train


class Train(unittest.TestCase):
    def setUp(self):
        self.dir = tempfile.TemporaryDirectory()
        self.d = Path(self.dir.name)
        rng = np.random.default_rng(4)
        data = (rng.normal(size=(40, 30, 26, 3)) * 200 + 600).astype(np.float32)
        label = np.repeat(rng.integers(0, 14, size=(40, 3)), 10, axis=1)
        label[0, :4] = -1
        np.savez(self.d / "w.npz", data=data, label=label)

    def tearDown(self):
        self.dir.cleanup()

    def test_a_few_steps_write_a_loadable_checkpoint(self):
        out = self.d / "run"
        rec = train.main(["--windows", str(self.d / "w.npz"), "--out", str(out), "--epochs", "0.4",
                          "--batch", "8", "--log-every", "1", "--seed", "3"])
        self.assertEqual(rec["steps"], 2)
        self.assertTrue(all(np.isfinite(h["loss"]) for h in rec["history"]))
        state = torch.load(out.with_suffix(".pt"), weights_only=True)
        TFGCN(Widths.divided(8)).load_state_dict(state)
        self.assertEqual(json.loads(out.with_suffix(".json").read_text())["recipe"]["labels"], "gaussian")
        self.assertEqual(convert(out.with_suffix(".pt"), self.d / "x.safetensors"), "TFGCN")
        # The cosine schedule: lr starts at the base and decays.
        self.assertAlmostEqual(train.learning_rate(0, 100, 0.2, 0), 0.2)
        self.assertAlmostEqual(train.learning_rate(50, 100, 0.2, 0), 0.1)
        self.assertAlmostEqual(train.learning_rate(5, 100, 0.2, 10), 0.12)

    def test_pgcn_trains_with_node_drop(self):
        out = self.d / "p"
        rec = train.main(["--windows", str(self.d / "w.npz"), "--out", str(out), "--epochs", "0.2",
                          "--batch", "8", "--log-every", "1", "--model", "pgcn", "--drop-nodes", "0.3"])
        self.assertEqual((rec["model"], rec["steps"]), ("pgcn", 1))
        self.assertEqual(rec["widths"], {"encoder": (8, 16, 32), "pyramid": 8})
        self.assertTrue(np.isfinite(rec["history"][0]["loss"]))
        PGCN(PgcnWidths.divided(8)).load_state_dict(torch.load(out.with_suffix(".pt"), weights_only=True))
        self.assertEqual(convert(out.with_suffix(".pt"), self.d / "p.safetensors"), "PGCN")

    def test_another_layout_trains_and_exports_with_it(self):
        import layout as layouts
        from safetensors import safe_open

        rng = np.random.default_rng(5)
        data = (rng.normal(size=(24, 30, 20, 3)) * 50 + 300).astype(np.float32)  # x, y, confidence
        label = np.repeat(rng.integers(0, 32, size=(24, 3)), 10, axis=1)
        np.savez(self.d / "ikea.npz", data=data, label=label)
        out = self.d / "ikea"
        rec = train.main(["--windows", str(self.d / "ikea.npz"), "--out", str(out), "--epochs", "0.4",
                          "--batch", "8", "--graph", "ikea", "--model", "tfgcn"])
        self.assertEqual((rec["layout"], rec["steps"]), ("ikea", 1))
        ikea = layouts.load("ikea")
        convert(out.with_suffix(".pt"), self.d / "i.safetensors", layout=ikea)
        with safe_open(str(self.d / "i.safetensors"), "pt") as f:
            self.assertEqual(layouts.of_metadata(f.metadata()), ikea)
            self.assertEqual(tuple(f.get_tensor("data_bn.running_mean").shape), (40,))
        # The windows of one layout do not train a model of another.
        with self.assertRaisesRegex(ValueError, "expected"):
            train.main(["--windows", str(self.d / "ikea.npz"), "--out", str(out), "--epochs", "0.4"])

    def test_causal_weights_the_newest_frames(self):
        w = train.newest_frames_weights(30)
        self.assertAlmostEqual(float(w.mean()), 1.0, places=6)
        self.assertAlmostEqual(float(w[0]), 0.25)
        self.assertAlmostEqual(float(w[-1]), 1.75)
        self.assertTrue(bool((w[1:] > w[:-1]).all()))
        out = self.d / "c"
        rec = train.main(["--windows", str(self.d / "w.npz"), "--out", str(out), "--epochs", "0.2",
                          "--batch", "8", "--model", "pgcn", "--causal"])
        self.assertTrue(rec["recipe"]["causal"])
        self.assertTrue(np.isfinite(rec["history"][-1]["loss"]))

    def test_node_drop_zeroes_whole_nodes_at_the_drawn_rates(self):
        x = torch.rand(64, 3, 20, 26, 1) + 1.0
        y = train.drop_nodes(x, 0.5, torch.Generator().manual_seed(0))
        zero = (y == 0).all(dim=1)[..., 0]  # (N, T, V): every coordinate of a node, or none
        self.assertTrue(((y == 0).any(dim=1)[..., 0] == zero).all())
        per_frame = zero.sum(-1)  # one count per window, the same in every frame
        self.assertTrue((per_frame == per_frame[:, :1]).all())
        self.assertLessEqual(per_frame.max().item(), 13)
        self.assertGreater(len(set(per_frame[:, 0].tolist())), 5)  # rates vary across windows
        # Which nodes varies from frame to frame; kept values are untouched.
        self.assertFalse((zero[:, 0] == zero[:, 1]).all())
        torch.testing.assert_close(y[~zero[:, None, :, :, None].expand_as(y)], x[~zero[:, None, :, :, None].expand_as(x)])
        self.assertIs(train.drop_nodes(x, 0.0, torch.Generator()), x)
        with self.assertRaisesRegex(ValueError, "expected a fraction"):
            train.drop_nodes(x, 1.5, torch.Generator())
        with self.assertRaises(SystemExit):  # argparse refuses it before anything is read
            train.parse_args(["--windows", "w.npz", "--out", "o", "--drop-nodes", "-0.1"])

    def windows_with_frames(self):
        """w.npz's windows (T = 30: one camera frame each, frame 15) with `path` naming PNGs,
        as `mmgcn scenes --frames` writes them."""
        from PIL import Image

        z = np.load(self.d / "w.npz")
        n, t = z["label"].shape
        path = np.full((n, t), "", dtype="<U20")
        (self.d / "w.frames").mkdir()
        rng = np.random.default_rng(5)
        for i in range(n):
            name = f"w.frames/{i // 2}.png"  # pairs of windows share a frame, as overlapping ones do
            if i % 2 == 0:
                Image.fromarray(rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)).save(self.d / name)
            path[i, 15] = name
        np.savez(self.d / "wf.npz", data=z["data"], label=z["label"], path=path)
        return path

    def test_mmgcn_trains_on_the_windows_frames(self):
        path = self.windows_with_frames()
        pictures, index = train.window_frames([self.d / "wf.npz"])
        self.assertEqual((pictures.shape, index.shape), ((20, 3, 24, 32), (40, 1)))
        self.assertEqual(index[5, 0], index[4, 0])
        x = train.batch_frames(pictures, index, np.array([3, 0]))
        self.assertEqual(tuple(x.shape), (2, 3, 1, 24, 32))
        self.assertTrue(0.0 <= x.min() and x.max() <= 1.0)
        out = self.d / "m"
        rec = train.main(["--windows", str(self.d / "wf.npz"), "--out", str(out), "--epochs", "0.2",
                          "--batch", "8", "--log-every", "1", "--model", "mmgcn"])
        self.assertEqual((rec["model"], rec["steps"]), ("mmgcn", 1))
        self.assertTrue(np.isfinite(rec["history"][0]["loss"]))
        self.assertEqual(convert(out.with_suffix(".pt"), self.d / "m.safetensors"), "MMGCN")
        # A window whose sampled frame has no file is refused by name, before training.
        path[7, 15] = ""
        z = np.load(self.d / "wf.npz")
        np.savez(self.d / "gap.npz", data=z["data"], label=z["label"], path=path)
        with self.assertRaisesRegex(ValueError, "window 7 has no file for frame 15"):
            train.main(["--windows", str(self.d / "gap.npz"), "--out", str(self.d / "g"), "--model", "mmgcn"])
        self.assertFalse((self.d / "g.pt").exists())

    def test_mmgcn_without_frames_is_refused_with_the_reason(self):
        with self.assertRaisesRegex(ValueError, "no `path` array.*--frames"):
            train.main(["--windows", str(self.d / "w.npz"), "--out", str(self.d / "m"), "--model", "mmgcn"])
        self.assertFalse((self.d / "m.pt").exists())

    def test_bad_windows_write_nothing(self):
        np.savez(self.d / "bad.npz", data=np.ones((4, 30, 26, 3), np.float32),
                 label=np.full((4, 30), 14))
        out = self.d / "never"
        with self.assertRaisesRegex(ValueError, "label 14 is out of range"):
            train.main(["--windows", str(self.d / "bad.npz"), "--out", str(out), "--epochs", "1"])
        self.assertFalse(out.with_suffix(".pt").exists())
        self.assertFalse(out.with_suffix(".json").exists())


if __name__ == "__main__":
    unittest.main()
