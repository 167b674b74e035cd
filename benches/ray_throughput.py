"""Recordings per second and frames per second of mmgcn.ray.segment_dataset on a local Ray
cluster, beside the single-process path (read_sequences + Model.segment in a loop), on the
same recordings; every Ray row's labels are checked equal to the single process's first.

    python benches/ray_throughput.py --count 40 [--cpus 2] [--weights FILE] [--mmgcn BIN]

Needs the package with its ray extra installed (pip install 'mmgcn[ray]') and the mmgcn CLI
(to generate the scenes: `mmgcn scenes --count N`).
"""

import argparse
import os
import subprocess
import tempfile
import time

import mmgcn
import mmgcn.ray
import ray


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--count", type=int, default=40)
    p.add_argument("--cpus", type=int, default=2)
    p.add_argument("--weights", default=None, help="a checkpoint (default: the built-in demo model)")
    p.add_argument("--mmgcn", default=os.environ.get("MMGCN_BIN", "target/release/mmgcn"))
    p.add_argument("--rounds", type=int, default=2)
    a = p.parse_args()
    weights = a.weights or mmgcn.demo_weights()
    with tempfile.TemporaryDirectory() as d:
        subprocess.run([a.mmgcn, "scenes", "--count", str(a.count), "--sequences", d], check=True, capture_output=True)
        paths = sorted(os.path.join(d, f) for f in os.listdir(d) if f.endswith(".json"))
        frames = sum(mmgcn.read_sequences(p)[0].motion.shape[2] for p in paths)

        def single():
            model = mmgcn.Model(weights, device="cpu", threads=a.cpus)
            return {p: model.segment(s.motion)[0].tolist() for p in paths for s in mmgcn.read_sequences(p)}

        ray.init(num_cpus=a.cpus, include_dashboard=False, log_to_driver=False)
        setups = {
            "single process": None,
            f"ray, {a.cpus} actors x 1 CPU": dict(num_cpus=1),
            f"ray, 1 actor x {a.cpus} CPUs": dict(num_cpus=a.cpus),
        }
        want = single()
        print(f"{len(paths)} recordings, {frames} frames, {a.cpus} CPUs; best of {a.rounds} rounds")
        print("| path | seconds | recordings/s | frames/s |")
        print("|---|---|---|---|")
        for name, per_actor in setups.items():
            best = float("inf")
            for _ in range(a.rounds):
                start = time.perf_counter()
                if per_actor is None:
                    got = single()
                else:
                    table = mmgcn.ray.segment_dataset(paths, weights, per_actor=per_actor, progress=False)
                    got = {r["path"]: r["labels"] for r in table.to_pylist()}
                best = min(best, time.perf_counter() - start)
                assert got == want, f"{name}: labels differ from the single process's"
            print(f"| {name} | {best:.2f} | {len(paths) / best:.1f} | {frames / best:.0f} |")
        ray.shutdown()


if __name__ == "__main__":
    main()
