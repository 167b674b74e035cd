"""PyTorch CPU eager baseline for `cargo bench --bench whole_model -- --torch ...`.

Runs the authors' own model code (PGCN, TFGCN or MMGCN from a checkout of their repository,
given with --authors; nothing of it lives in this repository) with the same safetensors
weights and the same input the Rust bench times, float32, eval mode, under torch.no_grad(),
with --threads intra-op threads. Prints one JSON object: the median and best seconds per
forward over --runs timed runs after one warm-up, and writes the logits (N, classes, T) to
--logits as float32 safetensors, which the bench compares with the CPU reference, so that the
baseline is checked like every other timing.

With --serve it times nothing by itself: after the warm-up and the logits it prints one JSON
line (`ready`), then times one forward for every `run` line read from stdin and prints its
seconds on a line of its own, until `quit` or the end of stdin. The bench uses this to
interleave PyTorch's forwards with its own, round by round, so that the two are timed under
the same machine load.

`MMGCN_TORCH_DEVICE=cuda` runs it on the GPU instead (PyTorch CUDA eager, each forward
synchronised before its time is taken), for `benches/gpu/run.sh`; the default is the CPU.

Needs torch and numpy (not a dependency of the project; installed by hand or by the bench's
caller, never by CI).
"""

import argparse
import json
import os
import struct
import sys
import time
import types

import numpy as np
import torch


def read_safetensors(path):
    with open(path, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        header = json.loads(f.read(n))
        data = f.read()
    dtypes = {"F32": np.float32, "F16": np.float16, "F64": np.float64, "I64": np.int64}
    out = {}
    for name, meta in header.items():
        if name == "__metadata__":
            continue
        a, b = meta["data_offsets"]
        arr = np.frombuffer(data[a:b], dtype=dtypes[meta["dtype"]]).reshape(meta["shape"])
        out[name] = torch.from_numpy(arr.astype(np.float32) if arr.dtype != np.int64 else arr.copy())
    return out


def write_safetensors(path, tensors):
    header, blobs, offset = {}, [], 0
    for name, t in tensors.items():
        b = t.detach().contiguous().to(torch.float32).numpy().tobytes()
        header[name] = {"dtype": "F32", "shape": list(t.shape), "data_offsets": [offset, offset + len(b)]}
        blobs.append(b)
        offset += len(b)
    h = json.dumps(header).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for b in blobs:
            f.write(b)


DEVICE = os.environ.get("MMGCN_TORCH_DEVICE", "cpu")


def build(kind, authors):
    sys.path.insert(0, authors)
    # The authors' graph module imports matplotlib for a plot in its __main__ only.
    for name in ("matplotlib", "matplotlib.pyplot"):
        sys.modules.setdefault(name, types.ModuleType(name))
    # PGCN's graph conv moves its adjacency with `.cuda()` unconditionally: keep it on the CPU
    # when the CPU is what runs.
    if DEVICE == "cpu":
        torch.Tensor.cuda = lambda self, *args, **kwargs: self
    graph = "graph.bimacs_partbdy.Graph"
    args = {"labeling_mode": "spatial", "num_node": 26}
    if kind == "pgcn":
        from model.pgcn import Model
        return Model(num_class=14, num_point=26, graph=graph, graph_args=args)
    if kind == "tfgcn":
        from model.tfgcn import Model
        return Model(num_class=14, num_point=26, graph=graph, graph_args=args)
    from model.mmgcn import Model
    return Model(num_class=14, num_point=26, graph=graph, graph_args=args)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--model", choices=["pgcn", "tfgcn", "mmgcn"], required=True)
    p.add_argument("--weights", required=True)
    p.add_argument("--input", required=True, help="safetensors with motion (and image)")
    p.add_argument("--logits", required=True)
    p.add_argument("--authors", required=True, help="a checkout of the authors' repository")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--serve", action="store_true", help="time one forward per `run` line on stdin")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    if DEVICE not in ("cpu", "cuda"):
        sys.exit(f"MMGCN_TORCH_DEVICE: expected cpu or cuda, found {DEVICE!r}")
    if DEVICE == "cuda" and not torch.cuda.is_available():
        sys.exit("MMGCN_TORCH_DEVICE=cuda, but this PyTorch sees no CUDA device")
    model = build(a.model, a.authors).float().eval()
    state = read_safetensors(a.weights)
    own = model.state_dict()
    # The checkpoint holds what the Rust side reads; the auxiliary task head of MMGCN may be
    # absent from a bench checkpoint and is not part of the segmentation output.
    missing = [k for k in own if k not in state and "num_batches_tracked" not in k]
    if any(not k.startswith("task_head") for k in missing):
        sys.exit(f"weights lack {missing[:5]}")
    unknown = [k for k in state if k not in own]
    if unknown:
        sys.exit(f"weights have names the model lacks: {unknown[:5]}")
    model.load_state_dict({**own, **state}, strict=True)
    model = model.to(DEVICE)
    inputs = read_safetensors(a.input)
    data = {"motion": inputs["motion"].to(DEVICE)}
    if "image" in inputs:
        data["image"] = inputs["image"].to(DEVICE)
    with torch.no_grad():
        def run():
            out = model(data)
            out = out[0] if isinstance(out, tuple) else out
            out = out["pred_motion"] if isinstance(out, dict) else out
            if DEVICE == "cuda":
                torch.cuda.synchronize()
            return out
        logits = run().cpu()
        write_safetensors(a.logits, {"logits": logits})
        about = {"threads": torch.get_num_threads(), "torch": torch.__version__, "device": DEVICE}
        if a.serve:
            serve(run, about)
            return
        times = []
        for _ in range(a.runs):
            t0 = time.perf_counter()
            run()
            times.append(time.perf_counter() - t0)
    times.sort()
    print(json.dumps({"median": times[len(times) // 2], "best": times[0], **about}))


def serve(run, about):
    """One timed forward per `run` line on stdin, its seconds printed on a line."""
    print(json.dumps({"ready": True, **about}), flush=True)
    for line in sys.stdin:
        command = line.strip()
        if command == "quit":
            break
        if command != "run":
            sys.exit(f"serve: unknown command {command!r} (expected run or quit)")
        t0 = time.perf_counter()
        run()
        print(time.perf_counter() - t0, flush=True)


if __name__ == "__main__":
    main()
