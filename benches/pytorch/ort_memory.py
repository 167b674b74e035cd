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
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort

sys.path.insert(0, str(Path(__file__).resolve().parent))
import safetensors_np  # noqa: E402  (beside this script)


def status_mib(field):
    """A field of /proc/self/status (VmRSS, VmHWM) in MiB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024.0
    raise KeyError(field)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--onnx", required=True)
    p.add_argument("--input", required=True)
    p.add_argument("--logits", required=True)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--forwards", type=int, default=1)
    a = p.parse_args()
    inputs = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in safetensors_np.read(a.input).items()}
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
            safetensors_np.write(a.logits, {"logits": logits})
        if i in (1, 10, 100, 1000) or i == a.forwards:
            after[str(i)] = status_mib("VmRSS")
    print(json.dumps({"engine": "ort", "ort": ort.__version__, "rss_loaded_mib": loaded,
                      "hwm_mib": status_mib("VmHWM"), "rss_after": after}), flush=True)


if __name__ == "__main__":
    main()
