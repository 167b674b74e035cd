#!/usr/bin/env python3
"""Copies a golden fixture's io file keeping only what `mmgcn forward` reads: `motion`,
`image` (MMGCN) and `logits`, dropping the stored activations (most of its size), so that the
case fits the trip to a GPU machine. Standard library only.

    python3 benches/gpu/slim_io.py IN.io.safetensors OUT.io.safetensors
"""

import json
import os
import struct
import sys

KEEP = ("motion", "image", "logits")


def main(src, dst):
    with open(src, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        header = json.loads(f.read(n))
        data = f.read()
    out_header, blobs, offset = {}, [], 0
    for name in KEEP:
        if name not in header:
            continue
        meta = dict(header[name])
        a, b = meta["data_offsets"]
        blobs.append(data[a:b])
        meta["data_offsets"] = [offset, offset + (b - a)]
        offset += b - a
        out_header[name] = meta
    missing = [k for k in ("motion", "logits") if k not in out_header]
    if missing:
        sys.exit(f"{src}: no {missing} tensor")
    if "__metadata__" in header:
        out_header["__metadata__"] = header["__metadata__"]
    text = json.dumps(out_header).encode()
    text += b" " * ((8 - len(text) % 8) % 8)
    tmp = dst + ".partial"
    with open(tmp, "wb") as f:
        f.write(struct.pack("<Q", len(text)))
        f.write(text)
        for blob in blobs:
            f.write(blob)
    os.replace(tmp, dst)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
