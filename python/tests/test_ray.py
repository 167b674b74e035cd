"""mmgcn.ray on a local Ray cluster (2 CPUs): 40 generated scenes plus a corrupt and an empty
file, each recording's labels equal to Model.segment's bit for bit, bad files as rows with
their errors, resume from the output, Parquet and JSON lines."""

import os
import pathlib
import subprocess

import numpy as np
import pytest

import mmgcn

IN_CI = os.environ.get("CI") in ("true", "1")
if not IN_CI:
    pytest.importorskip("ray", reason="the ray extra is not installed (pip install 'mmgcn[ray]')")
import ray  # noqa: E402

import mmgcn.ray  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[2]
COUNT = 40


def cli():
    exe = os.environ.get("MMGCN_BIN", str(ROOT / "target" / "release" / "mmgcn"))
    if not os.path.exists(exe):
        pytest.skip(f"no mmgcn binary at {exe} (build it with cargo build --release)")
    return exe


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("scenes")
    subprocess.run(
        [cli(), "scenes", "--count", str(COUNT), "--seed", "100", "--sequences", str(d)],
        check=True,
        capture_output=True,
    )
    scenes = sorted(str(p) for p in d.glob("scene_*.json"))
    assert len(scenes) == COUNT
    corrupt, empty = d / "corrupt.json", d / "empty.npz"
    corrupt.write_text('{"nodes": [[[1.0, 2.0')
    empty.write_bytes(b"")
    # The bad files among the good, not at the end.
    return scenes[:10] + [str(corrupt)] + scenes[10:30] + [str(empty)] + scenes[30:]


def by_path(table):
    rows = table.to_pylist()
    return {r["path"]: r for r in rows}, rows


def test_every_recording_is_a_row_equal_to_model_segment(cluster, recordings, tmp_path):
    out = tmp_path / "labels.parquet"
    table = mmgcn.ray.segment_dataset(
        recordings, mmgcn.demo_weights(), output=out, per_actor=dict(num_cpus=1), actors=2, progress=False
    )
    rows, ordered = by_path(table)
    assert [r["path"] for r in ordered] == recordings, "one row per recording, in the order given"
    assert table.schema == mmgcn.ray.SCHEMA
    model = mmgcn.Model(mmgcn.demo_weights(), device="cpu", threads=1)
    for path in recordings:
        row = rows[path]
        if path.endswith(("corrupt.json", "empty.npz")):
            assert row["error"] and os.path.basename(path) in row["error"], row
            assert row["labels"] is None and row["frames"] is None
            continue
        assert row["error"] is None, row["error"]
        (seq,) = mmgcn.read_sequences(path)
        labels, segments = model.segment(seq.motion)
        assert row["labels"] == labels.tolist(), path
        assert [tuple(s.values()) for s in row["segments"]] == [tuple(s) for s in segments]
        assert row["frames"] == seq.motion.shape[2]
        assert row["executor"] == model.device
        want = mmgcn.metrics([seq.labels.tolist()], [labels.tolist()])
        assert row["metrics"]["accuracy"] == want["accuracy"]
        assert row["scores"] is None
    assert mmgcn.ray.read_table(out).to_pylist() == ordered
    assert not [p for p in os.listdir(tmp_path) if "partial" in p], "no half-written table left"


def test_rerunning_with_the_same_output_skips_what_is_done(cluster, recordings, tmp_path):
    out = tmp_path / "labels.jsonl"
    first = recordings[:12]  # ten scenes and the corrupt file
    mmgcn.ray.segment_dataset(first, mmgcn.demo_weights(), output=out, actors=2, progress=False)
    before, _ = by_path(mmgcn.ray.read_table(out))
    assert len(before) == 12
    table = mmgcn.ray.segment_dataset(
        recordings[:20], mmgcn.demo_weights(), output=out, actors=2, checkpoint_every=3, progress=False
    )
    after, ordered = by_path(table)
    assert [r["path"] for r in ordered] == recordings[:20]
    for path in first:
        if before[path]["error"] is None:
            # Kept from the file, not segmented again: the timing is the first run's.
            assert after[path] == before[path]
        else:
            assert after[path]["error"], "a failed recording is tried again and fails again"
    for path in recordings[12:20]:
        assert after[path]["error"] is None and after[path]["labels"]


def test_a_dataset_of_paths_and_scores(cluster, recordings):
    picked = [p for p in recordings if p.endswith("json")][:4]
    ds = ray.data.from_items([{"path": p} for p in picked])
    table = mmgcn.ray.segment_dataset(ds, mmgcn.demo_weights(), scores=True, window=60, hop=20, progress=False)
    model = mmgcn.Model(mmgcn.demo_weights(), device="cpu", threads=1)
    for row in table.to_pylist():
        (seq,) = mmgcn.read_sequences(row["path"])
        logits = model.segment_logits(seq.motion, window=60, hop=20)
        np.testing.assert_array_equal(np.array(row["scores"], dtype=np.float32), logits[0].T)


def test_bad_arguments_are_refused_before_any_work(cluster, recordings, tmp_path):
    with pytest.raises(ValueError, match=r"\.parquet or \.jsonl"):
        mmgcn.ray.segment_dataset(recordings, mmgcn.demo_weights(), output=tmp_path / "x.csv")
    with pytest.raises(ValueError, match="per_actor"):
        mmgcn.ray.segment_dataset(recordings, mmgcn.demo_weights(), per_actor=dict(cpus=1))
    with pytest.raises(ValueError, match="one path"):
        mmgcn.ray.segment_dataset(recordings[0], mmgcn.demo_weights())
    with pytest.raises(ValueError, match="not a readable safetensors"):
        mmgcn.ray.segment_dataset(recordings, b"not weights")


def test_a_npy_with_its_labels_beside_it_gets_metrics(cluster, recordings, tmp_path):
    (seq,) = mmgcn.read_sequences(recordings[0])
    np.save(tmp_path / "one.npy", seq.motion)  # the IKEA feeder's (N, C, T, V, M)
    np.save(tmp_path / "one_labels.npy", seq.labels)
    pairs = [(str(tmp_path / "one.npy"), str(tmp_path / "one_labels.npy")), str(tmp_path / "one.npy")]
    with pytest.raises(ValueError, match="listed twice"):
        mmgcn.ray.segment_dataset(pairs, mmgcn.demo_weights(), progress=False)
    table = mmgcn.ray.segment_dataset(pairs[:1] + [recordings[0]], mmgcn.demo_weights(), progress=False)
    npy, json_row = table.to_pylist()
    assert npy["error"] is None and npy["metrics"] is not None
    assert npy["labels"] == json_row["labels"] and npy["metrics"] == json_row["metrics"]
