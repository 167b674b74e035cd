import json
import tempfile
import unittest
from pathlib import Path

import numpy as np

from common import fixture
from data import load_sequence, load_windows
from metrics import edit_score, report, segment_counts


class Windows(unittest.TestCase):
    def setUp(self):
        self.dir = tempfile.TemporaryDirectory()
        self.d = Path(self.dir.name)

    def tearDown(self):
        self.dir.cleanup()

    def npz(self, **arrays):
        p = self.d / "w.npz"
        np.savez(p, **arrays)
        return p

    def test_the_authors_layout(self):
        rng = np.random.default_rng(0)
        data = rng.normal(size=(3, 17, 26, 4)).astype(np.float32)
        label = rng.integers(-1, 14, size=(3, 17))
        motion, lab = load_windows(self.npz(data=data, label=label))
        self.assertEqual(motion.shape, (3, 3, 17, 26, 1))
        np.testing.assert_array_equal(motion[1, 2, 5, :, 0], data[1, 5, :, 2])
        np.testing.assert_array_equal(lab, label)

    def test_bad_windows(self):
        ok = np.zeros((2, 5, 26, 3), np.float32) + 1
        lab = np.zeros((2, 5), np.int64)
        cases = [
            (dict(data=np.ones((2, 5, 25, 3)), label=lab), r"expected \(N, T, 26, C >= 3\)"),
            (dict(data=ok, label=lab + 14), "label 14 is out of range"),
            (dict(data=ok, label=np.zeros((2, 6), np.int64)), r"`label` has shape \(2, 6\), expected \(2, 5\)"),
            (dict(data=ok), "no `label` array"),
            (dict(data=ok, label=lab + 0.5), "expected integers"),
        ]
        for arrays, pattern in cases:
            with self.assertRaisesRegex(ValueError, pattern):
                load_windows(self.npz(**arrays))
        nan = ok.copy()
        nan[1, 3, 7, 0] = np.nan
        with self.assertRaisesRegex(ValueError, "window 1, frame 3, node 7"):
            load_windows(self.npz(data=nan, label=lab))

    def test_bad_sequences(self):
        p = self.d / "s.json"
        p.write_text(json.dumps({"nodes": np.ones((4, 26, 4)).tolist(), "label": [0, 1, 2, 99]}))
        with self.assertRaisesRegex(ValueError, "label 99 is out of range"):
            load_sequence(p)
        p.write_text(json.dumps({"nodes": np.ones((4, 20, 4)).tolist(), "label": [0, 1, 2, 3]}))
        with self.assertRaisesRegex(ValueError, r"expected \(T, 26, >= 3\)"):
            load_sequence(p)


class Metrics(unittest.TestCase):
    """Against the MS-TCN eval.py numbers in metrics_public.json (project standard: -1 frames
    form no segment and are not scored)."""

    def setUp(self):
        p = fixture("metrics_public.json")
        if p is None:
            self.skipTest("metrics_public.json not found (MMGCN_FIXTURES)")
        self.doc = json.loads(p.read_text())

    def test_cases(self):
        for case in self.doc["cases"]:
            gt, pred = case["gt"], case["pred"]
            for k, (tp, fp, fn) in case["mstcn_tp_fp_fn_ignore_minus1"].items():
                self.assertEqual(segment_counts(pred, gt, float(k)), (tp, fp, fn), case["name"])
            m = report([(np.array(gt), np.array(pred))])
            if any(g >= 0 for g in gt):
                self.assertAlmostEqual(m["accuracy"], 100 * case["accuracy_labelled"], places=9, msg=case["name"])
                self.assertAlmostEqual(m["f1_macro"], 100 * case["f1_macro_labelled"], places=9, msg=case["name"])
            for k, v in case["mstcn_f1_ignore_minus1"].items():
                self.assertAlmostEqual(m[f"f1@{int(float(k) * 100)}"], v, places=9, msg=case["name"])
            if -1 not in gt and -1 not in pred:
                self.assertAlmostEqual(edit_score(pred, gt), case["mstcn_edit"], places=9, msg=case["name"])

    def test_aggregates(self):
        for agg in self.doc["aggregates"]:
            pairs = [(np.array(s["gt"]), np.array(s["pred"])) for s in agg["sequences"]]
            m = report(pairs)
            for k, v in agg["mstcn_f1_ignore_minus1"].items():
                self.assertAlmostEqual(m[f"f1@{int(float(k) * 100)}"], v, places=9, msg=agg["name"])


if __name__ == "__main__":
    unittest.main()
