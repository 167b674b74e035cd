"""Real human motion for training and scoring: the DeepMimic humanoid clips that the PyPI
package `pybullet` ships (`pybullet_data/data/motions/humanoid3d_*.txt`, zlib licence),
turned into 3-D joint positions and stitched into multi-action sequences with exact
boundaries. Nothing of pybullet's data is committed; this script rebuilds it all from the
installed package.

    python training/mocap.py --out runs/humanoid --train 300 --held-out 40

writes OUT/train.npz (windows: `data` (N, T, V, 3), `label` (N, T)), OUT/held_out/*.json
(whole sequences: `nodes` T x V x 3, `label` T) and OUT/manifest.json (the clips, the seeds,
the split, pybullet's version, and the per-frame nearest-centroid baseline's held-out
scores). Train with `train.py --graph humanoid --windows OUT/train.npz --val OUT/held_out`.

What the data is: real motion capture (each clip one performer's take of one action), one
action per clip, so every frame's label is exact. What it is not: natural multi-action
recordings. A sequence is a stitching of clips: random order with repeats, each clip looped
to a few seconds, played at 0.8-1.25x speed, mirrored (left and right swapped) half the
time, turned to a random heading, placed where the last one ended, with the joins blended
over a few frames. Train and held-out sequences come from disjoint seeds: the held-out
sequences are stitchings never seen in training, of the same clips (each action has one
take, two for dance and getup).

Positions are as the runtime's BVH reader makes them (src/io/bvh.rs, the layout's
`motion_capture`): Y up, scaled so that the rest pose's nodes span `height` vertically,
the first frame's root at X = Z = 0, 30 frames per second.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import layout as layouts  # noqa: E402
from metrics import report  # noqa: E402

LAYOUT = layouts.load("humanoid")
FPS = LAYOUT.motion_capture["fps"]
HEIGHT = LAYOUT.motion_capture["height"]
# Each class's clips (takes), by file stem under pybullet_data/data/motions/.
TAKES = {
    "walk": ["humanoid3d_walk"], "run": ["humanoid3d_run"], "jump": ["humanoid3d_jump"],
    "kick": ["humanoid3d_kick"], "punch": ["humanoid3d_punch"], "spinkick": ["humanoid3d_spinkick"],
    "cartwheel": ["humanoid3d_cartwheel"], "crawl": ["humanoid3d_crawl"], "roll": ["humanoid3d_roll"],
    "backflip": ["humanoid3d_backflip"], "dance": ["humanoid3d_dance_a", "humanoid3d_dance_b"],
    "getup": ["humanoid3d_getup_facedown", "humanoid3d_getup_faceup"], "spin": ["humanoid3d_spin"],
}
assert tuple(TAKES) == LAYOUT.classes, "the layout's classes are TAKES's, in order"
# The URDF's joints are the layout's nodes: node `n` is the world position of the child link
# frame of the joint named `n`.
assert LAYOUT.nodes[0] == "root" and len(LAYOUT.nodes) == 15
# A DeepMimic frame: duration, root position (3), root rotation (w, x, y, z), then per joint
# of the URDF after the root a quaternion (w, x, y, z) or, for the knees and elbows, an angle;
# the wrists are fixed and have none.
SPHERICAL = ("chest", "neck", "right_hip", "right_ankle", "right_shoulder", "left_hip", "left_ankle",
             "left_shoulder")
REVOLUTE = ("right_knee", "right_elbow", "left_knee", "left_elbow")
FRAME_ORDER = ("chest", "neck", "right_hip", "right_knee", "right_ankle", "right_shoulder", "right_elbow",
               "left_hip", "left_knee", "left_ankle", "left_shoulder", "left_elbow")
MIRROR = [LAYOUT.nodes.index(n.replace("right_", "#").replace("left_", "right_").replace("#", "left_"))
          for n in LAYOUT.nodes]
BLEND = 6  # frames replaced by a linear blend at each join
SPEED = (0.8, 1.25)
SEGMENTS = (5, 9)  # clips per sequence, inclusive
SECONDS = (2.0, 5.0)  # what a looped clip lasts at least


def motions_dir():
    import pybullet_data
    return Path(pybullet_data.getDataPath()) / "data" / "motions"


def xyzw(wxyz):
    """A DeepMimic quaternion (w, x, y, z), normalised (a few frames' are off unit by up to
    0.5%), in pybullet's order (x, y, z, w)."""
    w, x, y, z = np.asarray(wxyz, dtype=np.float64) / np.linalg.norm(wxyz)
    return [x, y, z, w]


class Humanoid:
    """pybullet's DeepMimic humanoid (humanoid/humanoid.urdf at DeepMimic's scale 0.25, so
    metres), posed frame by frame for its joints' world positions."""

    def __init__(self):
        import pybullet
        import pybullet_data
        self.pb = pybullet
        self.client = pybullet.connect(pybullet.DIRECT)
        pybullet.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        self.body = pybullet.loadURDF("humanoid/humanoid.urdf", globalScaling=0.25, physicsClientId=self.client)
        names = [pybullet.getJointInfo(self.body, j, physicsClientId=self.client)[1].decode()
                 for j in range(pybullet.getNumJoints(self.body, physicsClientId=self.client))]
        if sorted(names) != sorted(LAYOUT.nodes):
            raise RuntimeError(f"humanoid.urdf's joints are {names}, not the layout's nodes")
        self.index = {n: j for j, n in enumerate(names)}
        self.links = [self.index[n] for n in LAYOUT.nodes]

    def positions(self, frame=None):
        """(15, 3) joint positions of a DeepMimic frame (44 values), or of the rest pose."""
        pb, c, b = self.pb, self.client, self.body
        if frame is None:
            pb.resetBasePositionAndOrientation(b, [0, 0, 0], [0, 0, 0, 1], physicsClientId=c)
            for name, j in self.index.items():
                if name in SPHERICAL:
                    pb.resetJointStateMultiDof(b, j, [0, 0, 0, 1], physicsClientId=c)
                elif name in REVOLUTE:
                    pb.resetJointState(b, j, 0.0, physicsClientId=c)
        else:
            pb.resetBasePositionAndOrientation(b, frame[1:4], xyzw(frame[4:8]), physicsClientId=c)
            at = 8
            for name in FRAME_ORDER:
                if name in SPHERICAL:
                    pb.resetJointStateMultiDof(b, self.index[name], xyzw(frame[at:at + 4]), physicsClientId=c)
                    at += 4
                else:
                    pb.resetJointState(b, self.index[name], frame[at], physicsClientId=c)
                    at += 1
            assert at == len(frame) == 44, f"a DeepMimic frame has 44 values, found {len(frame)}"
        states = pb.getLinkStates(b, self.links, computeForwardKinematics=True, physicsClientId=c)
        return np.array([s[4] for s in states], dtype=np.float64)


def quaternion_matrix(w, x, y, z):
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def zyx_degrees(r):
    """Angles (z, y, x) in degrees with r = Rz(z) Ry(y) Rx(x): BVH's `Zrotation Yrotation
    Xrotation`."""
    y = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    if math.hypot(r[0, 0], r[1, 0]) < 1e-6:
        # Gimbal lock (y = +-90 degrees): only z - x (or z + x) is defined; x = 0 takes it.
        return [math.degrees(math.atan2(-r[0, 1], r[1, 1])), math.degrees(y), 0.0]
    return [math.degrees(math.atan2(r[1, 0], r[0, 0])), math.degrees(y), math.degrees(math.atan2(r[2, 1], r[2, 2]))]


def to_bvh(humanoid, frames):
    """A DeepMimic clip (its frames, 44 values each) as BVH text: the humanoid's joints with
    their rest offsets in metres, every rotation as `Zrotation Yrotation Xrotation` degrees,
    the root's position first; the knees and elbows turn about Z, as the URDF's axes say. The
    runtime reads it back (`mmgcn segment --input clip.bvh`) to the positions `load_clips`
    gives (training/tests/test_mocap.py checks it)."""
    durations = {round(f[0], 6) for f in frames[:-1] or frames}
    if len(durations) != 1:
        # BVH has one frame time; resampling rotations here would need slerp.
        raise ValueError(f"the clip's frames last {sorted(durations)} s: BVH needs one frame time")
    rest = humanoid.positions()
    parent = {"root": None, "chest": "root", "neck": "chest", "right_hip": "root", "right_knee": "right_hip",
              "right_ankle": "right_knee", "right_shoulder": "chest", "right_elbow": "right_shoulder",
              "right_wrist": "right_elbow", "left_hip": "root", "left_knee": "left_hip",
              "left_ankle": "left_knee", "left_shoulder": "chest", "left_elbow": "left_shoulder",
              "left_wrist": "left_elbow"}
    order, lines = [], ["HIERARCHY"]

    def write(name, depth):
        pad = "  " * depth
        i = LAYOUT.nodes.index(name)
        off = rest[i] - (rest[LAYOUT.nodes.index(parent[name])] if parent[name] else 0.0)
        lines.append(f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}")
        pos = "Xposition Yposition Zposition " if depth == 0 else ""
        lines.append(f"{pad}  CHANNELS {6 if depth == 0 else 3} {pos}Zrotation Yrotation Xrotation")
        order.append(name)
        for child in LAYOUT.nodes:
            if parent[child] == name:
                write(child, depth + 1)
        lines.append(pad + "}")

    write("root", 0)
    lines += ["MOTION", f"Frames: {len(frames)}", f"Frame Time: {frames[0][0]:.7f}"]
    for f in frames:
        local = {"root": quaternion_matrix(*f[4:8])}
        at = 8
        for name in FRAME_ORDER:
            if name in SPHERICAL:
                local[name] = quaternion_matrix(*f[at:at + 4])
                at += 4
            else:
                c, s = math.cos(f[at]), math.sin(f[at])
                local[name] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
                at += 1
        row = list(f[1:4])
        for name in order:
            row += zyx_degrees(local.get(name, np.eye(3)))
        lines.append(" ".join(f"{x:.6f}" for x in row))
    return "\n".join(lines) + "\n"


def load_clips(humanoid):
    """{take: (positions (F, V, 3) at FPS, scaled to HEIGHT, root-relative at frame 0)}."""
    rest = humanoid.positions()
    scale = HEIGHT / float(np.ptp(rest[:, 1]))
    clips = {}
    for takes in TAKES.values():
        for take in takes:
            doc = json.loads((motions_dir() / f"{take}.txt").read_text())
            frames = doc["Frames"]
            pos = np.stack([humanoid.positions(f) for f in frames]) * scale
            # A frame's first value is how long it lasts; the last frame's is unused.
            times = np.concatenate([[0.0], np.cumsum([f[0] for f in frames[:-1]])])
            clips[take] = resample(pos, times, FPS)
    return clips


def resample(pos, times, fps):
    """pos (F, V, 3) at `times` seconds -> (T, V, 3) at `fps`, linear between frames."""
    out_t = np.arange(0.0, times[-1] + 1e-9, 1.0 / fps)
    flat = pos.reshape(len(pos), -1)
    return np.stack([np.interp(out_t, times, flat[:, k]) for k in range(flat.shape[1])], 1).reshape(
        len(out_t), *pos.shape[1:])


def yaw(pos, angle, about):
    """pos turned by `angle` radians about the vertical axis through `about` (3,)."""
    c, s = math.cos(angle), math.sin(angle)
    out = pos - about
    x, z = out[..., 0].copy(), out[..., 2].copy()
    out[..., 0], out[..., 2] = c * x + s * z, -s * x + c * z
    return out + about


def placed(seg, at):
    """seg moved so its first root is at `at`'s X and Z."""
    shift = np.array([at[0] - seg[0, 0, 0], 0.0, at[2] - seg[0, 0, 2]])
    return seg + shift


def looped(clip, frames):
    """The clip repeated to at least `frames` frames, each repeat starting where the last ended."""
    parts = [clip]
    while sum(len(p) for p in parts) < frames:
        parts.append(placed(clip, parts[-1][-1, 0]))
    return np.concatenate(parts)


def augmented_segment(clip, rng):
    """One segment: the clip at a random speed, looped to a few seconds, maybe mirrored."""
    speed = rng.uniform(*SPEED)
    t = np.arange(len(clip)) / FPS
    seg = resample(clip, t / speed, FPS)
    seg = looped(seg, int(rng.uniform(*SECONDS) * FPS))
    if rng.random() < 0.5:
        seg = seg[:, MIRROR] * np.array([-1.0, 1.0, 1.0])
    return seg


def stitch(seed, clips):
    """One sequence of seed `seed` -> (positions (T, V, 3) float32, labels (T,) int64)."""
    rng = np.random.default_rng(seed)
    classes = list(TAKES)
    count = int(rng.integers(SEGMENTS[0], SEGMENTS[1] + 1))
    parts, labels, last = [], [], None
    for _ in range(count):
        label = int(rng.choice([k for k in range(len(classes)) if k != last]))
        take = TAKES[classes[label]][int(rng.integers(len(TAKES[classes[label]])))]
        seg = augmented_segment(clips[take], rng)
        seg = yaw(seg, rng.uniform(0, 2 * math.pi), seg[0, 0])
        end = parts[-1][-1, 0] if parts else np.zeros(3)
        parts.append(placed(seg, end))
        labels.append(np.full(len(seg), label, dtype=np.int64))
        last = label
    pos = np.concatenate(parts)
    join = 0
    for p in parts[:-1]:
        join += len(p)
        blend(pos, join)
    pos = pos - np.array([pos[0, 0, 0], 0.0, pos[0, 0, 2]])
    return pos.astype(np.float32), np.concatenate(labels)


def blend(pos, join):
    """Replaces the BLEND frames around `join` by a linear blend between their neighbours."""
    a, b = join - BLEND // 2 - 1, join + BLEND - BLEND // 2
    if a < 0 or b >= len(pos):
        return
    w = (np.arange(a + 1, b) - a)[:, None, None] / (b - a)
    pos[a + 1:b] = (1 - w) * pos[a] + w * pos[b]


def windows(sequences, length, hop):
    """Fixed-length windows of every sequence -> data (N, T, V, 3), label (N, T)."""
    data, label = [], []
    for pos, lab in sequences:
        for s in range(0, len(pos) - length + 1, hop):
            data.append(pos[s:s + length])
            label.append(lab[s:s + length])
    return np.stack(data), np.stack(label)


def centroid_baseline(train, held_out):
    """Per-frame nearest class centroid of the root-relative pose: the trivial baseline."""
    def feature(pos):
        return (pos - pos[:, :1]).reshape(len(pos), -1)
    x = np.concatenate([feature(p) for p, _ in train])
    y = np.concatenate([l for _, l in train])
    centroids = np.stack([x[y == k].mean(0) for k in range(len(TAKES))])
    pairs = []
    for pos, lab in held_out:
        d = ((feature(pos)[:, None, :] - centroids[None]) ** 2).sum(-1)
        pairs.append((lab, d.argmin(1)))
    return report(pairs)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--bvh", action="store_true",
                   help="also write each clip as OUT/bvh/<take>.bvh, which `mmgcn segment --input` reads")
    p.add_argument("--train", type=int, default=300, help="training sequences (seeds 0..N)")
    p.add_argument("--held-out", type=int, default=40, help="held-out sequences (seeds from 1,000,000)")
    p.add_argument("--window", type=int, default=120)
    p.add_argument("--hop", type=int, default=30)
    return p.parse_args(argv)


HELD_OUT_SEED = 1_000_000


def main(argv=None):
    args = parse_args(argv)
    humanoid = Humanoid()
    clips = load_clips(humanoid)
    train = [stitch(s, clips) for s in range(args.train)]
    held = [stitch(HELD_OUT_SEED + s, clips) for s in range(args.held_out)]
    data, label = windows(train, args.window, args.hop)
    args.out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out / "train.npz", data=data, label=label)
    (args.out / "held_out").mkdir(exist_ok=True)
    for i, (pos, lab) in enumerate(held):
        doc = {"nodes": np.round(pos, 5).tolist(), "label": lab.tolist()}
        (args.out / "held_out" / f"seq_{i:03d}.json").write_text(json.dumps(doc))
    baseline = centroid_baseline(train, held)
    manifest = {
        "pybullet": importlib.metadata.version("pybullet"),
        "clips": {k: {t: len(clips[t]) for t in v} for k, v in TAKES.items()}, "fps": FPS,
        "train_seeds": [0, args.train], "held_out_seeds": [HELD_OUT_SEED, HELD_OUT_SEED + args.held_out],
        "windows": int(len(data)), "window": args.window, "hop": args.hop,
        "train_frames": int(sum(len(l) for _, l in train)), "held_out_frames": int(sum(len(l) for _, l in held)),
        "nearest_centroid_held_out": baseline,
    }
    (args.out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    if args.bvh:
        (args.out / "bvh").mkdir(exist_ok=True)
        for takes in TAKES.values():
            for take in takes:
                frames = json.loads((motions_dir() / f"{take}.txt").read_text())["Frames"]
                try:
                    (args.out / "bvh" / f"{take}.bvh").write_text(to_bvh(humanoid, frames))
                except ValueError as e:
                    print(f"{take}: not written as BVH: {e}")
    print(f"{len(clips)} clips; {args.train} training sequences -> {len(data)} windows of {args.window}; "
          f"{args.held_out} held-out sequences ({manifest['held_out_frames']} frames)")
    print("nearest-centroid baseline, held out: " + ", ".join(f"{k} {v:.2f}" for k, v in baseline.items()
                                                             if isinstance(v, float)))
    return manifest


if __name__ == "__main__":
    main()
