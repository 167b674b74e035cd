"""PyTorch eager baseline, for `mmgcn bench --torch-script` and `cargo bench --bench whole_model`.

Runs PGCN, TFGCN or MMGCN in PyTorch on the same safetensors weights and input the Rust side
times, eval mode, under torch.no_grad(): by default the definitions in this repository's
`training/` (checked against the authors' code by the golden fixtures, so nothing needs to be
fetched), or the authors' own model code with --authors (a checkout of xh20/GCN-HAU).

Two modes:
- `--batches 1,8,32 --precisions f32,tf32,f16`: for every batch size (the input's first N
  windows) and precision, one warm-up forward, its logits written to --logits as
  `n{N}.{precision}` (float32 safetensors), then --runs timed forwards; one JSON line per cell
  on stdout: {"n", "precision", "median", "best", "torch", "device"} (or "error"). Precisions:
  f32 with TF32 off (cuDNN and cuBLAS would otherwise use TF32, f16's 10-bit mantissa, for
  float32 convolutions), tf32 (PyTorch's default for cuDNN convolutions), f16 (autocast:
  convolutions and matmuls in float16, reductions and norms in float32).
- `--serve`: after the warm-up and the logits (`logits`) it prints one JSON line (`ready`),
  then times one forward for every `run` line read from stdin and prints its seconds on a line
  of its own, until `quit` or the end of stdin (the CPU bench interleaves it with its own).

--device (or MMGCN_TORCH_DEVICE) picks cpu (default) or cuda; on CUDA every forward is
synchronised before its time is taken. Needs torch and numpy (never a CI dependency).

--engine ort runs the same model through ONNX Runtime instead (CPU, `--threads` intra-op
threads, one inter-op): exported with torch's dynamo exporter at the input's exact shape
(torch.onnx.export(..., dynamo=True); onnx, onnxscript and onnxruntime from PyPI), in the
default and --serve modes. The ONNX file goes to a temporary folder, removed at exit.
`--export PATH` writes that export to PATH and exits (for `benches/pytorch/ort_memory.py`,
which measures ONNX Runtime's memory in a process without torch).

--memory (default mode) adds to the JSON line the resident memory once the model is loaded
(`rss_loaded_mib`), its peak (`hwm_mib`), and after the warm-up and 1, 10, 100, ... timed
forwards (`rss_after`), from /proc/self/status (Linux).

--profile N (PyTorch; the default and --batches modes) runs N more forwards under
torch.profiler after each cell's timed ones and prints its per-op table on stderr: each
op's calls and self CPU time per forward and its share, the largest 15 (what
`whole_model --profile` prints for the CPU executor).
"""

import argparse
import contextlib
import json
import os
import sys
import time
import types
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import safetensors_np  # noqa: E402  (beside this script)


def read_safetensors(path):
    """Every tensor of the file as a torch tensor: float32, or int64 where stored so."""
    out = {}
    for name, arr in safetensors_np.read(path).items():
        out[name] = torch.from_numpy(arr.astype(np.float32) if arr.dtype != np.int64 else arr.copy())
    return out


def write_safetensors(path, tensors):
    safetensors_np.write(path, {k: t.detach().to(torch.float32).cpu().numpy() for k, t in tensors.items()})


DEVICE = os.environ.get("MMGCN_TORCH_DEVICE", "cpu")
TRAINING = Path(__file__).resolve().parents[2] / "training"


def build_own(kind, state):
    """This repository's definition of `kind` at the checkpoint's widths."""
    sys.path.insert(0, str(TRAINING))
    from export import DEFINITIONS, check
    name = kind.upper()
    cls, widths_of = DEFINITIONS[name]
    # A checkpoint the runtime writes (mmgcn bench's seeded ones) holds no BatchNorm
    # counters: take the model's own, then check every other name and shape.
    own = cls(widths_of(state)).state_dict()
    for k, v in own.items():
        if k.endswith("num_batches_tracked"):
            state.setdefault(k, v)
    return cls(check(state, name))


@contextlib.contextmanager
def precision_mode(precision):
    """TF32 on or off for float32 convolutions and matmuls; autocast for f16."""
    tf32 = precision == "tf32"
    torch.backends.cudnn.allow_tf32 = tf32
    torch.backends.cuda.matmul.allow_tf32 = tf32
    if precision == "f16":
        with torch.autocast(device_type=DEVICE, dtype=torch.float16):
            yield
    else:
        yield


def build(kind, authors, state):
    """The model of `kind`: the authors' code from `authors`, else this repository's."""
    if authors is None:
        return build_own(kind, state)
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
    global DEVICE
    p = argparse.ArgumentParser()
    p.add_argument("--model", choices=["pgcn", "tfgcn", "mmgcn"], required=True)
    p.add_argument("--weights", required=True)
    p.add_argument("--input", required=True, help="safetensors with motion (and image)")
    p.add_argument("--logits", required=True)
    p.add_argument("--authors", help="a checkout of the authors' repository (default: training/)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--device", default=DEVICE, help="cpu or cuda")
    p.add_argument("--batches", help="batch sizes: time each, the input's first N windows")
    p.add_argument("--precisions", default="f32", help="f32, tf32, f16 (comma-separated)")
    p.add_argument("--serve", action="store_true", help="time one forward per `run` line on stdin")
    p.add_argument("--engine", choices=["torch", "ort"], default="torch",
                   help="PyTorch eager, or ONNX Runtime on the model exported from it")
    p.add_argument("--export", metavar="PATH",
                   help="write the dynamo export at the input's shape to PATH and exit")
    p.add_argument("--memory", action="store_true",
                   help="print resident memory (loaded, peak, after forwards) in the JSON line")
    p.add_argument("--profile", type=int, default=0, metavar="N",
                   help="after the timed forwards, N more under torch.profiler: its per-op "
                        "table (self CPU time, per forward) on stderr (torch engine)")
    a = p.parse_args()
    DEVICE = a.device
    if a.profile < 0:
        sys.exit(f"--profile: expected a count of forwards, 0 or more, found {a.profile}")
    if a.profile and (a.engine != "torch" or a.serve or a.export):
        found = [f for f, on in (("--engine ort", a.engine != "torch"), ("--serve", a.serve),
                                 ("--export", a.export)) if on]
        sys.exit(f"--profile: expected PyTorch without --serve or --export, found {' '.join(found)}")
    unknown = set(a.precisions.split(",")) - {"f32", "tf32", "f16"}
    if unknown:
        sys.exit(f"--precisions: expected f32, tf32 or f16, found {sorted(unknown)}")
    torch.set_num_threads(a.threads)
    if DEVICE not in ("cpu", "cuda"):
        sys.exit(f"--device: expected cpu or cuda, found {DEVICE!r}")
    if DEVICE == "cuda" and not torch.cuda.is_available():
        sys.exit("--device cuda, but this PyTorch sees no CUDA device")
    model = load(a.model, a.authors, a.weights)
    inputs = read_safetensors(a.input)
    about = {"threads": torch.get_num_threads(), "torch": torch.__version__, "device": DEVICE}
    if a.batches:
        if a.engine == "ort":
            sys.exit("--engine ort: --batches is not supported (an export per batch size)")
        cells(model, inputs, a, about)
        return
    data = {k: inputs[k].to(DEVICE) for k in ("motion", "image") if k in inputs}
    if a.export:
        args = tuple(data[k] for k in ("motion", "image") if k in data)
        with torch.no_grad(), contextlib.redirect_stdout(sys.stderr):
            torch.onnx.export(Forward(model).eval(), args, a.export, dynamo=True)
        return
    loaded = status_mib("VmRSS") if a.memory else None
    with torch.no_grad():
        if a.engine == "ort":
            run, ort_version = ort_runner(model, data, a.threads)
            about.update(engine="ort", ort=ort_version)
        else:
            def run():
                return forward(model, data)
        logits = run().cpu()
        write_safetensors(a.logits, {"logits": logits})
        if a.serve:
            serve(run, about)
            return
        times, after = [], {}
        for i in range(1, a.runs + 1):
            t0 = time.perf_counter()
            run()
            times.append(time.perf_counter() - t0)
            if a.memory and (i in (1, 10, 100, 1000) or i == a.runs):
                after[str(i)] = status_mib("VmRSS")
        if a.profile:
            print_profile(run, a.profile)
    times.sort()
    if a.memory:
        about.update(rss_loaded_mib=loaded, hwm_mib=status_mib("VmHWM"), rss_after=after)
    print(json.dumps({"median": times[len(times) // 2], "best": times[0], **about}))


def print_profile(run, forwards):
    """`forwards` runs of `run` under torch.profiler; its table of the ops by self CPU time,
    each op's times divided by `forwards`, on stderr."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(forwards):
            run()
    rows = [e for e in prof.key_averages() if e.self_cpu_time_total > 0]
    total = sum(e.self_cpu_time_total for e in rows)
    print(f"torch.profiler, per forward ({forwards} forwards): {total / forwards / 1e6:.4f} s "
          "self CPU time in all", file=sys.stderr)
    print(f"  {'op':<36} {'calls':>6} {'s':>9} {'share':>7}", file=sys.stderr)
    for e in sorted(rows, key=lambda e: -e.self_cpu_time_total)[:15]:
        print(f"  {e.key:<36} {e.count // forwards:>6} {e.self_cpu_time_total / forwards / 1e6:>9.5f} "
              f"{100 * e.self_cpu_time_total / total:>6.1f}%", file=sys.stderr)


def status_mib(field):
    """A field of /proc/self/status (VmRSS, VmHWM: what /usr/bin/time -v reports as the
    maximum resident set size) in MiB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024.0
    raise KeyError(field)


def load(kind, authors, weights):
    """The model with the checkpoint's weights, float32, eval mode, on DEVICE."""
    state = read_safetensors(weights)
    model = build(kind, authors, state).float().eval()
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
    return model.to(DEVICE)


def forward(model, data):
    out = model(data)
    out = out[0] if isinstance(out, tuple) else out
    out = out["pred_motion"] if isinstance(out, dict) else out
    if DEVICE == "cuda":
        torch.cuda.synchronize()
    return out


class Forward(torch.nn.Module):
    """The model as the exporter wants it: tensors in, the logits tensor out."""

    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, motion, image=None):
        data = {"motion": motion} if image is None else {"motion": motion, "image": image}
        return forward(self.model, data)


def ort_runner(model, data, threads):
    """The model exported at `data`'s shapes and loaded in ONNX Runtime: (run, version)."""
    import tempfile

    import onnxruntime as ort

    if DEVICE != "cpu":
        sys.exit("--engine ort runs on the CPU only")
    args = tuple(data[k] for k in ("motion", "image") if k in data)
    folder = tempfile.TemporaryDirectory()
    path = os.path.join(folder.name, "model.onnx")
    # The exporter reports its steps on stdout, which --serve keeps for its protocol.
    with contextlib.redirect_stdout(sys.stderr):
        torch.onnx.export(Forward(model).eval(), args, path, dynamo=True)
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    session = ort.InferenceSession(path, options, providers=["CPUExecutionProvider"])
    feeds = {i.name: a.numpy() for i, a in zip(session.get_inputs(), args)}

    def run():
        return torch.from_numpy(session.run(None, feeds)[0])

    run.folder = folder  # removed with the runner, not before: the session may map the file
    return run, ort.__version__


def cells(model, inputs, a, about):
    """Every (batch size, precision): logits of the warm-up, then the timed forwards."""
    logits = {}
    for n in (int(b) for b in a.batches.split(",")):
        data = {k: inputs[k][:n].to(DEVICE) for k in ("motion", "image") if k in inputs}
        for precision in a.precisions.split(","):
            cell = {"n": n, "precision": precision, **about}
            try:
                with torch.no_grad(), precision_mode(precision):
                    logits[f"n{n}.{precision}"] = forward(model, data).float().cpu()
                    times = []
                    for _ in range(a.runs):
                        t0 = time.perf_counter()
                        forward(model, data)
                        times.append(time.perf_counter() - t0)
                    if a.profile:
                        print(f"N = {n}, {precision}:", file=sys.stderr)
                        print_profile(lambda: forward(model, data), a.profile)
                times.sort()
                cell.update(median=times[len(times) // 2], best=times[0])
            except (RuntimeError, ValueError) as e:  # out of memory, an unsupported type
                cell["error"] = str(e).splitlines()[0] if str(e) else type(e).__name__
            print(json.dumps(cell), flush=True)
        del data
        if DEVICE == "cuda":
            torch.cuda.empty_cache()
    write_safetensors(a.logits, logits)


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
