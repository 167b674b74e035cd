import json
import tempfile
import unittest
from pathlib import Path

import numpy as np
import torch

from export import convert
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
