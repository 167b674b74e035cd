#!/usr/bin/env python3
"""Writes src/synthetic/{pgcn,tfgcn,mmgcn}.shapes: the authors' state-dict names and
full-width shapes of each model, one `name<TAB>d0,d1,...` line per tensor (BatchNorm's
num_batches_tracked counters left out), for the seeded checkpoints of `mmgcn::synthetic`.

Read from the golden fixtures' safetensors headers (only the headers; no values travel):
PGCN and TFGCN from their full-width fixtures, MMGCN from the reduced fixture with every
channel width times 4 (the reduced case divides the authors' widths by 4; its notes say so),
except the widths that are fixed at any scale: 3 coordinates or colours in, 14 classes, the
26 x 26 adjacency, BatchNorm of the raw input (data_bn, bn3d), and the CTR-GC relation width 8
of the first encoder unit (its conv1 / conv2 outputs and conv4 input).

    python3 tools/gen_synthetic_shapes.py [FIXTURES] [OUT_DIR]

FIXTURES defaults to $MMGCN_FIXTURES or ../shared/fixtures; OUT_DIR to src/synthetic. The
test `synthetic_shapes_are_generated` runs this into a temporary folder and diffs.
"""

import json
import os
import struct
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def header(path):
    with open(path, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        h = json.loads(f.read(n))
    h.pop("__metadata__", None)
    return {k: v["shape"] for k, v in h.items() if not k.endswith("num_batches_tracked")}


def mmgcn_full_width(name, shape):
    """The reduced fixture's shape of `name` at the authors' full width."""
    fixed = (name.startswith(("data_bn.", "image_encoder.bn3d."))
             or name.endswith((".PA", ".alpha")))
    unit1 = name.startswith("motion_encoder.l1.gcn1.convs.")
    relation = unit1 and (".conv1." in name or ".conv2." in name)
    conv4 = unit1 and ".conv4." in name

    def scale(axis, d):
        if fixed or d in (1, 3, 14):
            return d
        if (axis == 0 and relation) or (axis == 1 and conv4):
            return d
        return d * 4 if axis < 2 else d

    return [scale(a, d) for a, d in enumerate(shape)]


def write(path, shapes):
    lines = [f"{k}\t{','.join(map(str, s))}" for k, s in sorted(shapes.items())]
    path.write_text("\n".join(lines) + "\n")


def main():
    fixtures = Path(sys.argv[1] if len(sys.argv) > 1
                    else os.environ.get("MMGCN_FIXTURES", REPO.parent / "shared" / "fixtures"))
    out = Path(sys.argv[2]) if len(sys.argv) > 2 else REPO / "src" / "synthetic"
    out.mkdir(parents=True, exist_ok=True)
    write(out / "pgcn.shapes", header(fixtures / "pgcn_full_T64.weights.safetensors"))
    write(out / "tfgcn.shapes", header(fixtures / "tfgcn_full_T64.weights.safetensors"))
    reduced = header(fixtures / "mmgcn_reduced_T90.weights.safetensors")
    write(out / "mmgcn.shapes", {k: mmgcn_full_width(k, s) for k, s in reduced.items()})


if __name__ == "__main__":
    main()
