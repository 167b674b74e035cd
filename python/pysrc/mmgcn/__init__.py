"""PGCN / TFGCN / MMGCN human action segmentation from skeleton joints and object centroids
(and, for MMGCN, 1 fps camera frames), run by the Rust library mmgcn on any GPU wgpu reaches,
on a native CPU executor, or on the f64 reference.

Arrays are NumPy: motion (N, C, T, V, 1) float32 in the model's layout (bimacs: x, y, z of
12 body joints and 14 objects; ikea: x, y of 13 joints and 7 furniture parts), images
(N, 3, Ti, H, W) float32 in [0, 1], logits (N, classes, T) float32.

>>> import mmgcn
>>> model = mmgcn.Model(mmgcn.demo_weights(), device="cpu")
>>> motion, truth = mmgcn.demo_scene()
>>> labels, segments = model.segment(motion)
"""

from __future__ import annotations

import os
import typing
from typing import List, NamedTuple, Optional, Tuple, Union

import numpy as np

from . import _native
from ._native import adapters, demo_weights, scene

# One exception per kind of the library's error: ValueError subclasses for input
# (ShapeError, ParamError, FileError, WeightsError, InvalidInputError), RuntimeError
# subclasses for devices and limits (NoAdapterError, AdapterNotFoundError,
# RequestDeviceError, GpuError, LimitError, whose ``kind`` names the limit).
from ._native import (
    AdapterNotFoundError,
    FileError,
    GpuError,
    InvalidInputError,
    LimitError,
    NoAdapterError,
    ParamError,
    RequestDeviceError,
    ShapeError,
    WeightsError,
)

__all__ = [
    "AdapterNotFoundError",
    "FileError",
    "GpuError",
    "InvalidInputError",
    "LimitError",
    "NoAdapterError",
    "ParamError",
    "RequestDeviceError",
    "ShapeError",
    "WeightsError",
    "CLASS_NAMES",
    "Labels",
    "Model",
    "Pushed",
    "Segmenter",
    "Sequence",
    "adapters",
    "demo_scene",
    "demo_weights",
    "metrics",
    "read_sequences",
    "scene",
]

#: The 14 action classes of the bimacs layout, by label index (a model's own are
#: ``Model.class_names``).
CLASS_NAMES: List[str] = list(_native.CLASS_NAMES)

Segment = Tuple[int, int, int, str]


def _f32(a, what: str) -> np.ndarray:
    """`a` as a C-contiguous float32 array: itself when it already is one, else a converted
    copy (any array-like of real numbers, any strides: a slice, float64, a list). Complex,
    boolean, string and object arrays raise ValueError instead of being cast."""
    if a is None:
        return None
    arr = np.asarray(a)
    if arr.ndim == 0:
        raise ValueError(f"{what}: expected an array, found a scalar ({arr.dtype} {arr!r})")
    if arr.dtype.kind not in "fiu":
        kind = {"c": "complex", "b": "boolean", "U": "string", "S": "bytes", "O": "object"}
        found = kind.get(arr.dtype.kind, str(arr.dtype))
        raise ValueError(f"{what}: expected real numbers (float or integer), found a {found} array ({arr.dtype})")
    return np.ascontiguousarray(arr, dtype=np.float32)


def _count(v, what: str, minimum: int = 0) -> int:
    """`v` as a Python int of at least `minimum` (window, hop, threads, ...), or ValueError
    naming it: negative or fractional counts and non-numbers are refused here instead of as
    OverflowError or TypeError from the conversion."""
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise ValueError(f"{what}: expected an integer of at least {minimum}, found {v!r}")
    v = int(v)
    if v < minimum:
        raise ValueError(f"{what}: expected an integer of at least {minimum}, found {v}")
    if v >= 2**63:
        raise ValueError(f"{what}: expected an integer below 2**63, found {v}")
    return v


def _optional_count(v, what: str, minimum: int = 0) -> Optional[int]:
    return None if v is None else _count(v, what, minimum)


def _model(model, what: str = "model") -> "Model":
    if not isinstance(model, Model):
        raise TypeError(f"{what}: expected an mmgcn.Model, found {type(model).__name__}")
    return model


def demo_scene() -> Tuple[np.ndarray, np.ndarray]:
    """The built-in demo scene (pour from a bottle into a cup, then cut on a board):
    motion (1, 3, T, 26, 1) float32 and its ground-truth labels (T,) int64."""
    return _native.demo_scene()


class Model:
    """A PGCN, TFGCN or MMGCN checkpoint (safetensors under the authors' names), loaded on an
    executor.

    weights: a path (str or os.PathLike) or the file's bytes (e.g. ``demo_weights()``).
    device: ``"auto"`` (the faster of a hardware GPU and the native CPU executor on this
    model, measured once and cached; the CPU executor without a GPU), ``"gpu"``,
    ``"fallback"`` (lavapipe), ``"cpu"``, ``"reference"`` (f64, slow), or an adapter's name.
    threads: the CPU executor's threads (default: every core, or RAYON_NUM_THREADS).
    kernels: the WGSL kernel family a wgpu adapter runs: ``"auto"`` (``"blocked"`` on CPU
    adapters such as lavapipe, ``"tiled"`` on hardware), ``"tiled"`` or ``"blocked"`` (the old
    names ``"gpu"`` and ``"cpu"`` are still read, for one release); the native CPU executor
    and the reference ignore it.
    precision: how a wgpu adapter stores weights and activations: ``"f32"``, or ``"f16"``
    (half the memory traffic, f32 arithmetic; the adapter needs SHADER_F16, and the native
    CPU executor and the reference raise ValueError for it).
    cpu_kernels: the native CPU executor's kernels: ``"widest"`` (the widest this CPU has;
    the default, or MMGCN_CPU_KERNELS; ``"native"`` is its old spelling), ``"avx512"``, ``"avx2"`` or ``"portable"``; a level the
    CPU lacks comes down to the widest it has. Other executors ignore it.
    graph: the layout of a checkpoint that carries none (the authors' own, converted): a
    built-in name (``"bimacs"``, ``"ikea"``) or a layout JSON file's path. Checkpoints
    exported by ``training/export.py`` carry theirs; without either, bimacs.

    Bad checkpoints and inputs raise ValueError with the library's message; a missing or
    failing device raises RuntimeError. Forwards release the GIL, and one Model may be used
    from several threads (forwards on a wgpu adapter take turns).
    """

    def __init__(
        self,
        weights: Union[str, os.PathLike, bytes],
        device: str = "auto",
        threads: Optional[int] = None,
        kernels: str = "auto",
        precision: str = "f32",
        graph: Optional[Union[str, os.PathLike]] = None,
        cpu_kernels: Optional[str] = None,
    ) -> None:
        if isinstance(weights, os.PathLike):
            weights = os.fspath(weights)
        if isinstance(graph, os.PathLike):
            graph = os.fspath(graph)
        self._native = _native.NativeModel(
            weights, device, _optional_count(threads, "threads", 1), kernels, precision, graph, cpu_kernels
        )

    @property
    def kind(self) -> str:
        """'PGCN', 'TFGCN' or 'MMGCN'."""
        return self._native.kind

    @property
    def classes(self) -> int:
        """Output classes (the layout's: 14 for bimacs, 32 for ikea)."""
        return self._native.classes

    @property
    def class_names(self) -> List[str]:
        """The layout's class names, by label index."""
        return self._native.class_names

    @property
    def node_names(self) -> List[str]:
        """The layout's node names, by index."""
        return self._native.node_names

    @property
    def nodes(self) -> int:
        """Graph nodes V of the layout."""
        return self._native.nodes

    @property
    def channels(self) -> int:
        """Input channels C per node (2 or 3 coordinates, plus a confidence if it takes one)."""
        return self._native.channels

    @property
    def layout(self) -> dict:
        """The layout (name, nodes, inward links, coordinates, confidence, classes)."""
        import json

        return json.loads(self._native.layout)

    @property
    def takes_images(self) -> bool:
        """Whether forward needs camera frames (MMGCN)."""
        return self._native.takes_images

    @property
    def device(self) -> str:
        """Which executor runs the model, and why it was chosen."""
        return self._native.device

    @property
    def precision(self) -> str:
        """How the executor stores tensors: 'f32' or 'f16'."""
        return self._native.precision

    def forward(self, motion, image=None) -> np.ndarray:
        """motion (N, C, T, V, 1) and, for MMGCN, image (N, 3, Ti, H, W) -> logits
        (N, classes, T) float32: the same numbers as ``mmgcn forward`` on the same executor."""
        return self._native.forward(_f32(motion, "motion"), _f32(image, "image"))

    def segment_logits(self, motion, image=None, window: int = 120, hop: int = 30, batch: int = 4) -> np.ndarray:
        """One sequence (1, C, T, V, 1) as windows of `window` frames every `hop` frames, the
        logits of overlapping windows averaged per frame -> (1, classes, T). ``window=0`` runs
        the whole sequence in one forward. MMGCN's image is the sequence's 1 fps frames
        (1, 3, I, H, W), image i being motion frame 15 + 30 i."""
        return self._native.segment_logits(
            _f32(motion, "motion"),
            _f32(image, "image"),
            _count(window, "window"),
            _count(hop, "hop"),
            _count(batch, "batch", 1),
        )

    def segment(self, motion, image=None, window: int = 120, hop: int = 30) -> Tuple[np.ndarray, List[Segment]]:
        """One sequence -> (labels (T,) int64, segments [(start, end, label, name)], end
        exclusive), from ``segment_logits``."""
        return self._labelled(self.segment_logits(motion, image, window, hop))

    def _labelled(self, logits: np.ndarray) -> Tuple[np.ndarray, List[Segment]]:
        """Mean logits (1, classes, T) -> labels (T,) int64 and their segments."""
        labels = logits[0].argmax(axis=0).astype(np.int64)
        return labels, _native.label_segments(labels.tolist(), self.class_names)


class Sequence(NamedTuple):
    """One sequence of a recording file: ``name`` (the file, and the window's index where a
    file holds several), ``motion`` (1, C, T, V, 1) float32 in the layout's channels and
    nodes, ``labels`` (T,) int64 where the file has them (-1: unlabelled), else None, and
    ``image`` (1, 3, Ti, H, W) float32 where the file holds camera frames (or names them and
    they were asked for), else None."""

    name: str
    motion: np.ndarray
    labels: Optional[np.ndarray]
    image: Optional[np.ndarray]


def read_sequences(
    path: Union[str, os.PathLike],
    graph: Optional[Union[str, os.PathLike, "Model"]] = None,
    labels: Optional[Union[str, os.PathLike]] = None,
    frames: bool = False,
    fps: Optional[float] = None,
) -> List[Sequence]:
    """Every sequence of a recording file, read as ``mmgcn segment`` reads it: the authors'
    per-sequence JSON (``nodes``, ``label``, ``color_path``), .npz windows (``data``,
    ``label``), the authors' IKEA feeder's .npy (its labels from ``labels``: a .npy or a
    JSON label file), .safetensors (``motion``, optional ``label`` and ``image``) or BVH
    motion capture (joint positions by forward kinematics, each node the joint its layout
    names for it).

    graph: the layout to read it in: a built-in name (``"bimacs"``, ``"ikea"``), a layout
    JSON file, or a ``Model`` (its own layout); bimacs when None. frames: load the camera
    frames a JSON file names (1 fps, as MMGCN takes them). fps: the rate a .bvh is resampled
    to (else the layout's ``motion_capture.fps``, else the file's own). A file that cannot be
    read raises ValueError (``FileError``, ``InvalidInputError``, ...) naming the file and the
    problem."""
    layout = None
    if isinstance(graph, Model):
        graph, layout = None, graph._native.layout
    elif isinstance(graph, os.PathLike):
        graph = os.fspath(graph)
    if labels is not None:
        labels = os.fspath(labels)
    fps = None if fps is None else float(fps)
    read = _native.read_sequences(os.fspath(path), graph, layout, labels, bool(frames), fps)
    return [Sequence(*s) for s in read]


class Labels(NamedTuple):
    """Labels of frames ``start .. start + len(labels)``: ``labels`` (K,) int64 and their mean
    logits ``scores`` (K, classes) float32."""

    start: int
    labels: np.ndarray
    scores: np.ndarray


class Pushed(NamedTuple):
    """What ``Segmenter.push`` returns: the labels that became ``final`` with this push, and
    the ``provisional`` labels of the frames not yet final (empty when not asked for)."""

    final: Labels
    provisional: Labels


class Segmenter:
    """Online segmentation: ``push`` frames as they arrive, get back the labels that are now
    final. Frame f's label comes with the push of frame f + window at the latest
    (``latency_frames``); ``finish`` returns the rest and starts over. Its labels equal
    ``Model.segment`` with the same window and hop, bit for bit.

    ``provisional_lag``: also return provisional labels, for the frames not yet final that
    have this many newer frames (0: up to the newest frame), from a window ending at the
    newest frame: on every push that brings frames (``every_push``, one extra forward a push)
    or only when a regular window ends there, every ``hop`` frames (no extra forward). They
    are revised by every push until final; the final labels do not change."""

    def __init__(
        self,
        model: Model,
        window: int = 120,
        hop: int = 30,
        provisional_lag: Optional[int] = None,
        every_push: bool = True,
    ) -> None:
        self._native = _native.NativeSegmenter(
            _model(model)._native,
            _count(window, "window", 1),
            _count(hop, "hop", 1),
            _optional_count(provisional_lag, "provisional_lag"),
            bool(every_push),
        )

    @property
    def latency_frames(self) -> int:
        """At most this many frames arrive between a frame and its final label."""
        return self._native.latency_frames

    def push(self, frames, images=None) -> Pushed:
        """frames (F, C, V) float32 (the model's layout's channels and nodes) and, for MMGCN, the 1 fps images (I, 3, H, W) that came with
        them -> ``Pushed(final, provisional)``, each ``Labels(start, labels, scores)``. A bad
        frame raises ValueError naming its index and leaves the stream as it was."""
        final, provisional = self._native.push(_f32(frames, "frames"), _f32(images, "images"))
        return Pushed(Labels(*final), Labels(*provisional))

    def finish(self) -> Labels:
        """Runs the closing window and returns every label not yet returned."""
        return Labels(*self._native.finish())


def metrics(
    truth: typing.Sequence[typing.Sequence[int]],
    pred: typing.Sequence[typing.Sequence[int]],
    variant: str = "standard",
    classes: int = 14,
) -> dict:
    """Scores predicted label sequences against the truth (one list per sequence; -1 truth
    frames are unlabelled): the ten keys of ``mmgcn eval --json`` (variant, sequences, frames,
    accuracy, f1_macro, f1_weighted, f1@10, f1@25, f1@50, edit; scores in percent).
    ``variant``: "standard" (MS-TCN) or "authors" (GCN-HAU's test_bimacs.py). Labels must be
    in ``0 .. classes - 1`` or -1, as ``mmgcn eval`` requires; others raise ValueError."""

    def label(x, where: str) -> int:
        if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, np.integer)):
            raise ValueError(f"{where}: expected an integer label, found {x!r}")
        x = int(x)
        if not -1 <= x < 2**62:
            raise ValueError(f"{where}: label {x} is outside 0..{classes - 1} and not -1")
        return x

    def as_lists(seqs, which):
        return [[label(x, f"{which} sequence {i}, frame {f}") for f, x in enumerate(s)] for i, s in enumerate(seqs)]

    return _native.metrics(as_lists(truth, "truth"), as_lists(pred, "prediction"), variant, _count(classes, "classes", 1))
