import json
import tempfile
import unittest
from pathlib import Path

import torch
from safetensors.torch import load_file

from common import TINY
import layout as layouts
from export import CheckpointError, convert, main
from pgcn import PGCN
from pgcn import Widths as PgcnWidths
from tfgcn import TFGCN, Widths


class Export(unittest.TestCase):
    def setUp(self):
        self.dir = tempfile.TemporaryDirectory()
        self.d = Path(self.dir.name)
        torch.manual_seed(0)
        self.state = TFGCN(Widths.divided(8)).state_dict()

    def tearDown(self):
        self.dir.cleanup()

    def save(self, obj, name="c.pt"):
        torch.save(obj, self.d / name)
        return self.d / name

    def test_round_trip_with_module_prefix_and_nesting(self):
        for obj in ({f"module.{k}": v for k, v in self.state.items()}, {"state_dict": self.state}):
            out = self.d / "w.safetensors"
            self.assertEqual(convert(self.save(obj), out), "TFGCN")
            back = load_file(str(out))
            self.assertEqual(set(back), set(self.state))
            for k, v in self.state.items():
                self.assertTrue(torch.equal(back[k], v.to(back[k].dtype)), k)

    def refused(self, obj, pattern):
        out = self.d / "w.safetensors"
        with self.assertRaisesRegex(CheckpointError, pattern):
            convert(self.save(obj), out)
        self.assertFalse(out.exists())
        self.assertFalse((self.d / "w.safetensors.partial").exists())

    def test_unknown_missing_and_misshapen_names(self):
        extra = dict(self.state, **{"decoder.extra.weight": torch.zeros(3)})
        self.refused(extra, r"1 unknown names: \['decoder.extra.weight'\]")
        missing = {k: v for k, v in self.state.items() if k != "encoder.l3.gcn1.alpha"}
        self.refused(missing, r"1 missing names: \['encoder.l3.gcn1.alpha'\]")
        bad = dict(self.state)
        bad["encoder.l2.gcn1.PA"] = torch.zeros(3, 25, 25)
        self.refused(bad, r"`encoder.l2.gcn1.PA` has shape \(3, 25, 25\), expected \(3, 26, 26\)")

    def test_the_layout_goes_into_the_metadata(self):
        from safetensors import safe_open

        ikea = layouts.load("ikea")
        for model in (TFGCN(Widths.divided(8), layout=ikea), PGCN(PgcnWidths.divided(8), layout=ikea)):
            out = self.d / "w.safetensors"
            convert(self.save(model.state_dict()), out, layout=ikea)
            with safe_open(str(out), "pt") as f:
                meta = f.metadata()
            self.assertEqual(layouts.of_metadata(meta), ikea)
        # Without one, the bimacs layout it was checked against.
        convert(self.save(self.state), out)
        with safe_open(str(out), "pt") as f:
            self.assertEqual(layouts.of_metadata(f.metadata()).name, "bimacs")

    def test_a_layout_the_tensors_contradict_is_refused(self):
        self.refused_in(self.state, layouts.load("ikea"), r"(?s)in the layout `ikea`.*data_bn")

    def refused_in(self, obj, layout, pattern):
        out = self.d / "w.safetensors"
        with self.assertRaisesRegex(CheckpointError, pattern):
            convert(self.save(obj), out, layout=layout)
        self.assertFalse(out.exists())

    def test_bad_layouts_are_refused(self):
        bad = [('{"name": "t", "nodes": ["a", "b"], "inward": [[0, 2]], "coordinates": 2, "classes": ["x"]}',
                "outside 0..2"),
               ('{"name": "t", "nodes": ["a", "b"], "inward": [[1, 0], [0, 1]], "coordinates": 2, "classes": ["x"]}',
                "twice"),
               ('{"name": "t", "nodes": ["a"], "inward": [[0, 0]], "coordinates": 2, "classes": ["x"]}', "self-loop"),
               ('{"name": "t", "nodes": [], "coordinates": 2, "classes": ["x"]}', "at least one node"),
               ('{"name": "t", "nodes": ["a"], "coordinates": 4, "classes": ["x"]}', "2 \\(x, y\\) or 3")]
        for text, pattern in bad:
            with self.assertRaisesRegex(ValueError, pattern):
                layouts.from_json(text, "t.json")
        self.assertEqual(layouts.load("ikea").adjacency().shape, (3, 20, 20))

    def test_not_a_checkpoint(self):
        self.refused([1, 2, 3], "expected a state dict")
        self.refused({"a.weight": torch.zeros(2)}, "not a PGCN, TFGCN or MMGCN checkpoint")
        self.refused({"encoder.l1.gcn1.convs.0.conv1.weight": "text"}, "not tensors")
        nan = dict(self.state)
        nan["classifier.out.0.weight"] = torch.full_like(nan["classifier.out.0.weight"], float("nan"))
        self.refused(nan, "NaN")
        junk = self.d / "junk.pt"
        junk.write_bytes(b"not a checkpoint at all")
        with self.assertRaisesRegex(CheckpointError, "not a PyTorch checkpoint"):
            convert(junk, self.d / "w.safetensors")
        with self.assertRaisesRegex(CheckpointError, "no such file"):
            convert(self.d / "absent.pt", self.d / "w.safetensors")

    def test_the_authors_pgcn_names_pass_through(self):
        src = TINY / "pgcn_tiny_T26.weights.safetensors"
        out = self.d / "p.safetensors"
        self.assertEqual(convert(src, out), "PGCN")
        a, b = load_file(str(src)), load_file(str(out))
        self.assertEqual(set(a), set(b))

    def test_pgcn_names_and_shapes_are_checked(self):
        state = load_file(str(TINY / "pgcn_tiny_T26.weights.safetensors"))
        bad = dict(state)
        bad["l3.tcn1.conv.weight"] = torch.zeros(8, 8, 5, 1)
        self.refused(bad, r"(?s)PGCN checkpoint at widths .*`l3.tcn1.conv.weight` has shape \(8, 8, 5, 1\)")
        missing = {k: v for k, v in state.items() if not k.startswith("jpu.dilation4.")}
        self.refused(missing, "missing names")
        extra = dict(state, **{"l2.gcn1.extra.weight": torch.zeros(1)})
        self.refused(extra, "unknown names")
        out = self.d / "p.safetensors"
        convert(TINY / "pgcn_tiny_T26.weights.safetensors", out)
        from safetensors import safe_open
        with safe_open(str(out), "pt") as f:
            self.assertEqual(json.loads(f.metadata()["widths"]), {"encoder": [8, 16, 32], "pyramid": 8})

    def test_mmgcn_names_and_shapes_are_checked(self):
        src = TINY / "mmgcn_tiny_T27.weights.safetensors"
        out = self.d / "m.safetensors"
        self.assertEqual(convert(src, out), "MMGCN")
        self.assertEqual(set(load_file(str(src))), set(load_file(str(out))))
        state = load_file(str(src))
        bad = dict(state)
        bad["image_encoder.inception4c.branch3.1.conv3d.weight"] = torch.zeros(8, 3, 3, 3, 3)
        self.refused(bad, r"(?s)MMGCN checkpoint at widths .*inception4c.branch3.1.conv3d.weight` has shape")
        self.refused({k: v for k, v in state.items() if not k.startswith("task_head.")}, "missing names")

    def test_cli_exit_code(self):
        bad = self.save({"x": torch.zeros(1)})
        self.assertEqual(main([str(bad), str(self.d / "o.safetensors")]), 2)
        self.assertFalse((self.d / "o.safetensors").exists())


if __name__ == "__main__":
    unittest.main()
