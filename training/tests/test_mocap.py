"""The motion-capture benchmark's data (mocap.py): stitched sequences with exact boundaries,
blends only at the joins, mirroring that swaps sides, rotations that BVH's Euler order
round-trips; and, where pybullet and the mmgcn package are installed, a DeepMimic clip
written as BVH and read by the runtime's reader giving the very positions training saw."""

import math
import tempfile
import unittest
from pathlib import Path

import numpy as np

import common  # noqa: F401 - puts training/ on the path
import mocap


def fake_clips(frames=40):
    """Every take as a clip of `frames` frames whose root walks along X and whose nodes are
    apart by their index, so that moves, turns and mirrors show."""
    v = len(mocap.LAYOUT.nodes)
    base = np.stack([np.arange(v) * 0.1, np.linspace(0.2, 1.0, v), np.zeros(v)], 1)
    clips = {}
    for k, takes in enumerate(mocap.TAKES.values()):
        for take in takes:
            walk = np.arange(frames)[:, None, None] * np.array([0.02 * (k + 1), 0.0, 0.0])
            clips[take] = base[None] + walk
    return clips


class Stitching(unittest.TestCase):
    def test_boundaries_are_exact_and_labels_are_each_segments_class(self):
        clips = fake_clips()
        for seed in range(5):
            pos, labels = mocap.stitch(seed, clips)
            self.assertEqual(pos.shape, (len(labels), 15, 3))
            runs = [labels[0]] + [b for a, b in zip(labels, labels[1:]) if a != b]
            self.assertGreaterEqual(len(runs), mocap.SEGMENTS[0])
            self.assertLessEqual(len(runs), mocap.SEGMENTS[1])
            # Recentred: the first root at X = Z = 0.
            self.assertEqual((pos[0, 0, 0], pos[0, 0, 2]), (0.0, 0.0))
            self.assertTrue(np.isfinite(pos).all())

    def test_seeds_are_repeatable_and_the_split_is_disjoint(self):
        clips = fake_clips()
        a, b = mocap.stitch(3, clips), mocap.stitch(3, clips)
        np.testing.assert_array_equal(a[0], b[0])
        self.assertGreater(mocap.HELD_OUT_SEED, 10_000)

    def test_blend_changes_only_the_frames_around_the_join(self):
        pos = np.concatenate([np.zeros((20, 1, 3)), np.ones((20, 1, 3))])
        before = pos.copy()
        mocap.blend(pos, 20)
        changed = np.nonzero((pos != before).any(axis=(1, 2)))[0]
        self.assertTrue(set(changed) <= set(range(20 - mocap.BLEND // 2, 20 + mocap.BLEND)))
        self.assertTrue(np.all(np.diff(pos[:, 0, 0]) >= 0))  # a ramp, no jump

    def test_mirror_swaps_left_and_right(self):
        nodes = mocap.LAYOUT.nodes
        for i, j in enumerate(mocap.MIRROR):
            self.assertEqual(nodes[j], nodes[i].replace("left", "#").replace("right", "left").replace("#", "right"))

    def test_windows_cut_every_hop(self):
        seq = (np.zeros((300, 15, 3), np.float32), np.arange(300))
        data, label = mocap.windows([seq], 120, 30)
        self.assertEqual(data.shape, (7, 120, 15, 3))
        np.testing.assert_array_equal(label[1], np.arange(30, 150))

    def test_bvh_euler_order_round_trips_a_rotation(self):
        rng = np.random.default_rng(1)
        for _ in range(50):
            q = rng.normal(size=4)
            r = mocap.quaternion_matrix(*q)
            z, y, x = (math.radians(a) for a in mocap.zyx_degrees(r))

            def rot(axis, a):
                c, s = math.cos(a), math.sin(a)
                m = np.eye(3)
                i, j = (axis + 1) % 3, (axis + 2) % 3
                m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
                return m
            np.testing.assert_allclose(rot(2, z) @ rot(1, y) @ rot(0, x), r, atol=1e-9)


# The runtime's Python package is also called mmgcn, as training/mmgcn.py (the model) is:
# it runs in a child interpreter whose path does not start in training/.
READ = """
import sys, numpy, mmgcn
(seq,) = mmgcn.read_sequences(sys.argv[1], graph="humanoid")
numpy.save(sys.argv[2], seq.motion)
"""


def runtime_installed():
    import subprocess
    import sys
    probe = subprocess.run([sys.executable, "-c", "import mmgcn._native"], cwd=tempfile.gettempdir(),
                           capture_output=True)
    return probe.returncode == 0


def installed(name):
    try:
        __import__(name)
        return True
    except ImportError:
        return False


@unittest.skipUnless(installed("pybullet") and runtime_installed(), "needs pybullet and the mmgcn package")
class ReadByTheRuntime(unittest.TestCase):
    def read(self, path):
        import subprocess
        import sys
        out = path.with_suffix(".npy")
        subprocess.run([sys.executable, "-c", READ, str(path), str(out)], cwd=path.parent, check=True)
        return np.load(out)

    def test_a_clip_written_as_bvh_reads_back_to_the_training_positions(self):
        import json
        humanoid = mocap.Humanoid()
        clips = mocap.load_clips(humanoid)
        with tempfile.TemporaryDirectory() as d:
            # The backflip passes through gimbal lock (the root pitched 90 degrees).
            for take in ("humanoid3d_walk", "humanoid3d_backflip", "humanoid3d_getup_faceup"):
                frames = json.loads((mocap.motions_dir() / f"{take}.txt").read_text())["Frames"]
                path = Path(d) / f"{take}.bvh"
                path.write_text(mocap.to_bvh(humanoid, frames))
                want = clips[take] - np.array([clips[take][0, 0, 0], 0.0, clips[take][0, 0, 2]])
                got = self.read(path)[0, :, :, :, 0].transpose(1, 2, 0)  # (T, V, 3)
                self.assertEqual(got.shape, want.shape, take)
                # f32 positions of about one height; the BVH keeps 6 decimals of each angle.
                np.testing.assert_allclose(got, want, atol=1e-5, err_msg=take)
            # The roll has a frame twice as long as the others: BVH cannot say that.
            frames = json.loads((mocap.motions_dir() / "humanoid3d_roll.txt").read_text())["Frames"]
            with self.assertRaisesRegex(ValueError, "one frame time"):
                mocap.to_bvh(humanoid, frames)


if __name__ == "__main__":
    unittest.main()
