"""ONNX Runtime alone on an exported model, for `cargo bench --bench memory`: one process
that imports numpy and onnxruntime only (not torch, whose import and model would count in
its resident memory), runs `--forwards` forwards of the ONNX file on the input's `motion`
(and `image`), writes the logits, and prints one JSON line: the resident memory once the
session is loaded (`rss_loaded_mib`), its peak over the forwards (`hwm_mib`, the counter
`/usr/bin/time -v` reports as its maximum resident set size), and the resident memory after
forward 1, 10, 100, ... (`rss_after`).

    python ort_memory.py --onnx model.onnx --input in.safetensors --logits out.safetensors
        [--threads 2] [--forwards 1]
"""

import argparse
import json
import struct

import numpy as np
import onnxruntime as ort


def status_mib(field):
    """A field of /proc/self/status (VmRSS, VmHWM) in MiB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024.0
    raise KeyError(field)


def read_f32(path):
    with open(path, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        header = json.loads(f.read(n))
        data = f.read()
    out = {}
    for name, meta in header.items():
        if name == "__metadata__":
            continue
        if meta["dtype"] != "F32":
            raise SystemExit(f"{path}: {name} is {meta['dtype']}, expected F32")
        a, b = meta["data_offsets"]
        out[name] = np.frombuffer(data[a:b], dtype=np.float32).reshape(meta["shape"]).copy()
    return out


def write_f32(path, tensors):
    header, blobs, offset = {}, [], 0
    for name, a in tensors.items():
        b = np.ascontiguousarray(a, dtype=np.float32).tobytes()
        header[name] = {"dtype": "F32", "shape": list(a.shape), "data_offsets": [offset, offset + len(b)]}
        blobs.append(b)
        offset += len(b)
    h = json.dumps(header).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for b in blobs:
            f.write(b)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--onnx", required=True)
    p.add_argument("--input", required=True)
    p.add_argument("--logits", required=True)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--forwards", type=int, default=1)
    a = p.parse_args()
    inputs = read_f32(a.input)
    options = ort.SessionOptions()
    options.intra_op_num_threads = a.threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    session = ort.InferenceSession(a.onnx, options, providers=["CPUExecutionProvider"])
    names = [i.name for i in session.get_inputs()]
    feeds = dict(zip(names, (inputs[k] for k in ("motion", "image") if k in inputs)))
    loaded = status_mib("VmRSS")
    after = {}
    for i in range(1, a.forwards + 1):
        logits = session.run(None, feeds)[0]
        if i == 1:
            write_f32(a.logits, {"logits": logits})
        if i in (1, 10, 100, 1000) or i == a.forwards:
            after[str(i)] = status_mib("VmRSS")
    print(json.dumps({"engine": "ort", "ort": ort.__version__, "rss_loaded_mib": loaded,
                      "hwm_mib": status_mib("VmHWM"), "rss_after": after}), flush=True)


if __name__ == "__main__":
    main()
