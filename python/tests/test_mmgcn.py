"""The mmgcn Python package against the Rust library: the same logits as `mmgcn forward`
(to the last bit, same executor), forwards from several threads, errors as exceptions,
windowed segmentation equal to the streaming Segmenter, metrics, adapters."""

import json
import os
import pathlib
import struct
import subprocess
import threading

import numpy as np
import pytest

import mmgcn

ROOT = pathlib.Path(__file__).resolve().parents[2]
TINY = ROOT / "tests" / "fixtures" / "tiny"
IN_CI = os.environ.get("CI") in ("true", "1")


def read_safetensors(path):
    """name -> float32 array, from a safetensors file (F32 tensors only)."""
    raw = pathlib.Path(path).read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    body = raw[8 + n :]
    out = {}
    for name, t in header.items():
        if name == "__metadata__" or t["dtype"] != "F32":
            continue
        a, b = t["data_offsets"]
        out[name] = np.frombuffer(body[a:b], dtype="<f4").reshape(t["shape"])
    return out


def cli():
    exe = os.environ.get("MMGCN_BIN", str(ROOT / "target" / "release" / "mmgcn"))
    if not os.path.exists(exe):
        pytest.skip(f"no mmgcn binary at {exe} (build it with cargo build --release)")
    return exe


def fallback_available():
    return any(a["device_type"] == "Cpu" for a in mmgcn.adapters())


@pytest.mark.parametrize("case", ["pgcn_tiny_T26", "tfgcn_tiny_T23", "mmgcn_tiny_T27"])
def test_forward_equals_the_cli_to_the_last_bit(case, tmp_path):
    weights = TINY / f"{case}.weights.safetensors"
    io = TINY / f"{case}.io.safetensors"
    out = tmp_path / "logits.safetensors"
    env = dict(os.environ, XDG_RUNTIME_DIR=str(tmp_path))
    subprocess.run(
        [cli(), "forward", "--device", "cpu", "--weights", str(weights), "--input", str(io), "--output", str(out)],
        check=True,
        capture_output=True,
        env=env,
    )
    want = read_safetensors(out)["logits"]
    inputs = read_safetensors(io)
    model = mmgcn.Model(weights, device="cpu")
    got = model.forward(inputs["motion"], inputs.get("image") if model.takes_images else None)
    assert got.dtype == np.float32 and got.shape == want.shape
    assert np.array_equal(got.view(np.uint32), want.view(np.uint32)), np.abs(got - want).max()
    # The golden fixture's own logits (the authors' code in float64), within 4x PyTorch's own
    # float32 error on the case, the bound of the Rust golden tests.
    meta = json.loads((TINY / f"{case}.json").read_text())
    bound = 4 * meta["torch_float32_vs_reference_max_abs_per_tensor"]["logits"]
    assert np.abs(got - inputs["logits"]).max() <= bound


@pytest.mark.parametrize("device", ["cpu", "fallback"])
def test_one_model_from_four_threads(device):
    if device == "fallback" and not fallback_available():
        if IN_CI:
            pytest.fail("CI=true but no fallback adapter")
        pytest.skip("no fallback adapter")
    model = mmgcn.Model(TINY / "tfgcn_tiny_T23.weights.safetensors", device=device)
    rng = np.random.default_rng(3)
    inputs = [rng.standard_normal((2, 3, 40 + 7 * i, 26, 1), dtype=np.float32) * 100 for i in range(4)]
    alone = [model.forward(x) for x in inputs]
    results = [[None] * 3 for _ in inputs]
    errors = []

    def work(i):
        try:
            for k in range(3):
                results[i][k] = model.forward(inputs[i])
        except Exception as e:  # pragma: no cover - reported below
            errors.append(e)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    for i, want in enumerate(alone):
        for got in results[i]:
            assert np.array_equal(got, want)


def test_both_kernel_families_match_on_the_fallback_adapter():
    if not fallback_available():
        if IN_CI:
            pytest.fail("CI=true but no fallback adapter")
        pytest.skip("no fallback adapter")
    weights = TINY / "tfgcn_tiny_T23.weights.safetensors"
    x = np.random.default_rng(5).standard_normal((2, 3, 37, 26, 1), dtype=np.float32) * 100
    want = mmgcn.Model(weights, device="cpu").forward(x)
    # coop-emulated: the cooperative-matrix kernels' twins, operands as two f16 halves.
    for kernels in ("blocked", "tiled", "coop-emulated"):
        got = mmgcn.Model(weights, device="fallback", kernels=kernels).forward(x)
        # f32 against f32, different summation orders: the parity suite's conv tolerance.
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4 * np.abs(want).max())
    with pytest.raises(ValueError, match="expected tiled, blocked, coop, coop-emulated or auto"):
        mmgcn.Model(weights, device="cpu", kernels="simt")
    # The real family on an adapter without cooperative matrices: refused, saying what it has.
    with pytest.raises(ValueError, match="cooperative-matrix configuration"):
        mmgcn.Model(weights, device="fallback", kernels="coop")


def test_other_layouts_and_dtypes_are_converted_not_refused():
    model = mmgcn.Model(TINY / "tfgcn_tiny_T23.weights.safetensors", device="cpu")
    x = np.random.default_rng(6).standard_normal((2, 3, 30, 26, 1), dtype=np.float32) * 100
    want = model.forward(x)
    # float64, Fortran order and a strided slice all mean the same float32 values.
    assert np.array_equal(model.forward(x.astype(np.float64)), want)
    assert np.array_equal(model.forward(np.asfortranarray(x)), want)
    wide = np.zeros((2, 3, 60, 26, 1), dtype=np.float32)
    wide[:, :, ::2] = x
    assert np.array_equal(model.forward(wide[:, :, ::2]), want)


def test_f16_storage_runs_on_the_fallback_adapter_and_is_refused_on_the_cpu():
    if not fallback_available():
        if IN_CI:
            pytest.fail("CI=true but no fallback adapter")
        pytest.skip("no fallback adapter")
    model = mmgcn.Model(mmgcn.demo_weights(), device="fallback", precision="f16")
    assert model.precision == "f16"
    x = np.ascontiguousarray(mmgcn.demo_scene()[0][:, :, :120])
    want = mmgcn.Model(mmgcn.demo_weights(), device="cpu").forward(x)
    got = model.forward(x)
    # The trained demo model's f16 bound (tests/golden_model.rs): 1e-2 of the logits' scale,
    # and 98% of frames with the same class.
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-2 * np.abs(want).max())
    assert (got.argmax(1) == want.argmax(1)).mean() >= 0.98
    with pytest.raises(ValueError, match="SHADER_F16"):
        mmgcn.Model(mmgcn.demo_weights(), device="cpu", precision="f16")
    with pytest.raises(ValueError, match="expected f32 or f16"):
        mmgcn.Model(mmgcn.demo_weights(), device="cpu", precision="bf16")


def test_errors_are_python_exceptions(tmp_path):
    with pytest.raises(ValueError, match="No such file|cannot read|not found"):
        mmgcn.Model(tmp_path / "missing.safetensors", device="cpu")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError):
        mmgcn.Model(bad, device="cpu")
    with pytest.raises(ValueError, match="f16"):
        mmgcn.Model(mmgcn.demo_weights(), precision="f16")
    with pytest.raises(RuntimeError):
        mmgcn.Model(mmgcn.demo_weights(), device="no adapter is called this")
    with pytest.raises(mmgcn.AdapterNotFoundError):
        mmgcn.Model(mmgcn.demo_weights(), device="no adapter is called this")
    with pytest.raises(mmgcn.FileError):
        mmgcn.Model(tmp_path / "missing.safetensors", device="cpu")
    with pytest.raises(mmgcn.InvalidInputError, match="not a readable safetensors"):
        mmgcn.Model(bad, device="cpu")
    model = mmgcn.Model(mmgcn.demo_weights(), device="cpu")
    with pytest.raises(ValueError, match="25 nodes"):
        model.forward(np.zeros((1, 3, 30, 25, 1), np.float32))
    # Each kind is its own class, and a subclass of the built-in callers caught before: a
    # window the model cannot take is refused input (a shape the ops refuse is a ShapeError).
    with pytest.raises(mmgcn.InvalidInputError, match="25 nodes"):
        model.forward(np.zeros((1, 3, 30, 25, 1), np.float32))
    assert issubclass(mmgcn.ShapeError, ValueError)
    assert issubclass(mmgcn.LimitError, RuntimeError)
    assert not issubclass(mmgcn.ShapeError, mmgcn.WeightsError)
    x = np.zeros((1, 3, 30, 26, 1), np.float32)
    x[0, 1, 7, 4, 0] = np.nan
    with pytest.raises(ValueError, match="frame 7"):
        model.forward(x)
    with pytest.raises(ValueError, match="hop"):
        model.segment(np.zeros((1, 3, 300, 26, 1), np.float32), window=30, hop=31)
    # Another layout (2-D, 20 nodes) is refused before any window is cut, not a panic.
    with pytest.raises(ValueError, match="2 channels"):
        model.segment(np.zeros((1, 2, 150, 20, 1), np.float32))
    with pytest.raises(ValueError, match="variant"):
        mmgcn.metrics([[0]], [[0]], variant="other")


def test_odd_inputs_are_refused_as_value_errors():
    """What a new user tries: each refused with a ValueError (TypeError for a model that is
    not one) naming what was expected, never cast, overflowed or run."""
    model = mmgcn.Model(mmgcn.demo_weights(), device="cpu")
    x = np.zeros((1, 3, 30, 26, 1), np.float32)
    with pytest.raises(ValueError, match="complex"):
        model.forward(x.astype(np.complex64))
    with pytest.raises(ValueError, match="boolean"):
        model.forward(x.astype(bool))
    with pytest.raises(ValueError, match="scalar"):
        model.forward(np.float32(3))
    with pytest.raises(ValueError, match="window: expected an integer of at least 0, found -1"):
        model.segment(x, window=-1)
    with pytest.raises(ValueError, match="hop"):
        model.segment_logits(x, hop=-5)
    with pytest.raises(ValueError, match="threads"):
        mmgcn.Model(mmgcn.demo_weights(), device="cpu", threads=-2)
    # More threads than the executor takes: refused before any thread starts.
    with pytest.raises(ValueError, match="1 to 1024 threads"):
        mmgcn.Model(mmgcn.demo_weights(), device="cpu", threads=2**63 - 1)
    with pytest.raises(TypeError, match="mmgcn.Model, found NoneType"):
        mmgcn.Segmenter(None)
    with pytest.raises(ValueError, match="provisional_lag"):
        mmgcn.Segmenter(model, provisional_lag=-1)
    # metrics() refuses what `mmgcn eval` refuses: labels outside 0..classes-1, no classes.
    with pytest.raises(ValueError, match="label of frame 1 is 14"):
        mmgcn.metrics([[0, 14]], [[0, 0]])
    with pytest.raises(ValueError, match="outside"):
        mmgcn.metrics([[0, 0]], [[0, -3]])
    with pytest.raises(ValueError, match="classes"):
        mmgcn.metrics([[0]], [[0]], classes=0)
    assert mmgcn.metrics([[0, -1, 2]], [[0, 1, 2]], classes=3)["accuracy"] == 100.0


def test_segment_equals_the_segmenter_and_scores_the_demo():
    model = mmgcn.Model(mmgcn.demo_weights(), device="cpu")
    assert (model.kind, model.classes) == ("TFGCN", 14)
    motion, truth = mmgcn.demo_scene()
    labels, segments = model.segment(motion)
    assert labels.shape == (motion.shape[2],) and segments[0][0] == 0
    assert segments[-1][1] == motion.shape[2]
    assert all(name in mmgcn.CLASS_NAMES for (_, _, _, name) in segments)

    seg = mmgcn.Segmenter(model, window=120, hop=30)
    assert seg.latency_frames == 120
    streamed = []
    t = motion.shape[2]
    for f in range(t):
        frame = np.ascontiguousarray(motion[0, :, f, :, 0][None])  # (1, 3, 26)
        start, got, scores = seg.push(frame).final
        assert start == len(streamed) and scores.shape == (len(got), 14)
        streamed.extend(got.tolist())
        assert len(streamed) + seg.latency_frames > f
    start, got, _ = seg.finish()
    streamed.extend(got.tolist())
    assert streamed == labels.tolist()

    report = mmgcn.metrics([truth.tolist()], [labels.tolist()])
    assert set(report) == {
        "variant", "sequences", "frames", "accuracy", "f1_macro", "f1_weighted",
        "f1@10", "f1@25", "f1@50", "edit",
    }
    assert report["variant"] == "standard" and report["frames"] == t
    assert report["accuracy"] >= 75.0, report


def test_provisional_labels_come_at_once_and_leave_the_final_ones_alone():
    model = mmgcn.Model(mmgcn.demo_weights(), device="cpu")
    motion, _ = mmgcn.demo_scene()
    labels, _ = model.segment(motion)
    seg = mmgcn.Segmenter(model, window=120, hop=30, provisional_lag=5)
    final = []
    for f in range(200):
        frame = np.ascontiguousarray(motion[0, :, f, :, 0][None])
        pushed = seg.push(frame)
        final.extend(pushed.final.labels.tolist())
        p = pushed.provisional
        # Every frame not final, up to 5 before the newest, has a provisional label.
        assert p.start == len(final), (f, p.start, len(final))
        assert p.start + len(p.labels) == max(f + 1 - 5, len(final)), f
        assert p.scores.shape == (len(p.labels), 14)
    for f in range(200, motion.shape[2]):
        final.extend(seg.push(np.ascontiguousarray(motion[0, :, f, :, 0][None])).final.labels.tolist())
    final.extend(seg.finish().labels.tolist())
    assert final == labels.tolist()
    with pytest.raises(ValueError, match="below the window"):
        mmgcn.Segmenter(model, window=30, hop=10, provisional_lag=30)
    with pytest.raises(ValueError, match="provisional_lag"):
        mmgcn.Segmenter(model, window=30, hop=10, provisional_lag=-1)
    # Odd frames raise, with provisional labels on, and the stream goes on.
    seg = mmgcn.Segmenter(model, window=30, hop=10, provisional_lag=0)
    seg.push(np.zeros((3, 3, 26), np.float32))
    for bad in (np.zeros((3, 26), np.float32), np.zeros((1, 3, 20), np.float32)):
        with pytest.raises(ValueError, match="frame 3"):
            seg.push(bad)
    pushed = seg.push(np.zeros((1, 3, 26), np.float32))
    assert pushed.provisional.start + len(pushed.provisional.labels) == 4


def test_a_bad_frame_leaves_the_stream_usable():
    model = mmgcn.Model(mmgcn.demo_weights(), device="cpu")
    seg = mmgcn.Segmenter(model, window=30, hop=10)
    seg.push(np.zeros((5, 3, 26), np.float32))
    with pytest.raises(ValueError, match="frame 5"):
        seg.push(np.zeros((1, 3, 20), np.float32))
    seg.push(np.zeros((40, 3, 26), np.float32))
    start, labels, _ = seg.finish()
    assert start + len(labels) == 45


def test_mmgcn_takes_images_and_adapters_are_listed():
    model = mmgcn.Model(TINY / "mmgcn_tiny_T27.weights.safetensors", device="cpu")
    assert model.takes_images
    io = read_safetensors(TINY / "mmgcn_tiny_T27.io.safetensors")
    with pytest.raises(ValueError, match="camera frames"):
        model.forward(io["motion"])
    assert model.forward(io["motion"], io["image"]).shape == (2, 14, 27)
    for a in mmgcn.adapters():
        assert {"name", "backend", "device_type", "driver"} <= set(a)


def test_layouts_come_from_the_checkpoint_or_graph():
    ikea = ROOT / "tests" / "fixtures" / "layouts" / "tfgcn_ikea_tiny_T29.weights.safetensors"
    model = mmgcn.Model(ikea, device="cpu")
    assert (model.nodes, model.channels, model.classes) == (20, 2, 32)
    assert model.class_names[31] == "other" and model.node_names[13] == "table_top"
    assert model.layout["name"] == "ikea"
    motion = read_safetensors(ROOT / "tests" / "fixtures" / "layouts" / "tfgcn_ikea_tiny_T29.io.safetensors")["motion"]
    labels, segments = model.segment(motion[:1])
    assert labels.shape == (29,) and all(s[3] in model.class_names for s in segments)
    # A checkpoint that carries its layout refuses another; one that carries none is told.
    with pytest.raises(ValueError, match="carries the layout `ikea`"):
        mmgcn.Model(ikea, device="cpu", graph="bimacs")
    bare = TINY / "tfgcn_tiny_T23.weights.safetensors"
    with pytest.raises(ValueError, match="PA"):
        mmgcn.Model(bare, device="cpu", graph="ikea")
    assert mmgcn.Model(bare, device="cpu", graph="bimacs").class_names == mmgcn.CLASS_NAMES
    with pytest.raises(ValueError, match="no such file"):
        mmgcn.Model(bare, device="cpu", graph="no-such-layout.json")


def test_cpu_kernel_levels_agree_with_each_other_and_bad_ones_are_refused():
    weights = mmgcn.demo_weights()
    motion, _ = mmgcn.demo_scene()
    window = np.ascontiguousarray(motion[:, :, :97])
    logits = {}
    for level in ["widest", "native", "avx512", "avx2", "portable"]:
        model = mmgcn.Model(weights, device="cpu", cpu_kernels=level)
        logits[level] = model.forward(window)
    for level, got in logits.items():
        np.testing.assert_allclose(got, logits["portable"], rtol=1e-4, atol=1e-4, err_msg=level)
    with pytest.raises(ValueError, match="avx2"):
        mmgcn.Model(weights, device="cpu", cpu_kernels="avx3")


def test_read_sequences_reads_what_the_cli_reads(tmp_path):
    subprocess.run(
        [cli(), "scenes", "--count", "2", "--seed", "5", "--sequences", str(tmp_path / "seqs"),
         "--windows", str(tmp_path / "w.npz"), "--window", "40", "--stride", "200"],
        check=True, capture_output=True,
    )
    (one,) = mmgcn.read_sequences(tmp_path / "seqs" / "scene_5.json")
    assert one.name.endswith("scene_5.json")
    assert one.motion.dtype == np.float32 and one.motion.shape[:2] == (1, 3) and one.motion.shape[3:] == (26, 1)
    assert one.labels.dtype == np.int64 and one.labels.shape == (one.motion.shape[2],)
    assert one.image is None
    # The same scene, as the generator gives it (the JSON holds millimetres to 2 decimals).
    motion, truth = mmgcn.scene(5)
    np.testing.assert_allclose(one.motion, motion, rtol=0, atol=0.005 + 1e-4)
    np.testing.assert_array_equal(one.labels, truth)
    windows = mmgcn.read_sequences(tmp_path / "w.npz", graph="bimacs")
    assert len(windows) >= 2 and all(w.motion.shape[2] == 40 for w in windows)
    # A model's own layout reads as that layout.
    model = mmgcn.Model(mmgcn.demo_weights(), device="cpu")
    (same,) = mmgcn.read_sequences(tmp_path / "seqs" / "scene_5.json", graph=model)
    np.testing.assert_array_equal(same.motion, one.motion)
    with pytest.raises(mmgcn.InvalidInputError, match="ikea"):
        mmgcn.read_sequences(tmp_path / "seqs" / "scene_5.json", graph="ikea")
    (tmp_path / "bad.json").write_text("{ not json")
    with pytest.raises(ValueError, match="bad.json"):
        mmgcn.read_sequences(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="expected a .json"):
        mmgcn.read_sequences(tmp_path / "w.txt")


def bvh_chain(frames, frame_time):
    """A root sliding 0.5 along X per frame and an arm 2 out along X, in BVH."""
    rows = "".join(f"{0.5 * f} 0 0 {10.0 * f}\n" for f in range(frames))
    return ("HIERARCHY\nROOT base\n{\n OFFSET 0 1 0\n CHANNELS 3 Xposition Yposition Zposition\n"
            " JOINT arm\n {\n  OFFSET 2 0 0\n  CHANNELS 1 Yrotation\n  End Site\n  {\n   OFFSET 1 0 0\n  }\n }\n}\n"
            f"MOTION\nFrames: {frames}\nFrame Time: {frame_time}\n{rows}")


def test_read_sequences_reads_bvh_motion_capture(tmp_path):
    layout = {"name": "chain", "nodes": ["base", "arm", "tip"], "coordinates": 3, "classes": ["a"],
              "motion_capture": {"joints": {"tip": "arm_end"}}}
    (tmp_path / "chain.json").write_text(json.dumps(layout))
    (tmp_path / "r.bvh").write_text(bvh_chain(21, 0.05))
    (seq,) = mmgcn.read_sequences(tmp_path / "r.bvh", graph=str(tmp_path / "chain.json"))
    # At its own 20 fps: 21 frames; the root's X is 0.5 per frame, the arm 2 beyond it.
    assert seq.motion.shape == (1, 3, 21, 3, 1) and seq.labels is None
    np.testing.assert_allclose(seq.motion[0, 0, :, 0, 0], 0.5 * np.arange(21), atol=1e-6)
    np.testing.assert_allclose(seq.motion[0, 0, :, 1, 0], 0.5 * np.arange(21) + 2, atol=1e-6)
    # Resampled to 10 fps: every other frame.
    (half,) = mmgcn.read_sequences(tmp_path / "r.bvh", graph=str(tmp_path / "chain.json"), fps=10)
    np.testing.assert_array_equal(half.motion, seq.motion[:, :, ::2])
    # The humanoid demo model's layout wants a skeleton this file lacks: every node named.
    model = mmgcn.Model(ROOT / "models" / "demo_pgcn_humanoid.safetensors", device="cpu")
    assert model.layout["name"] == "humanoid"
    with pytest.raises(mmgcn.InvalidInputError, match="left_wrist"):
        mmgcn.read_sequences(tmp_path / "r.bvh", graph=model)
