"""Reading training windows and whole sequences, with the checks the runtime makes.

- Windows: the authors' npz (`data` (N, T, V, C >= 3) or (N, C, T, V, M), `label` (N, T)), as
  `mmgcn scenes --windows` writes them.
- Sequences: the authors' per-sequence JSON (`nodes` T x V x 4, `label` T), as
  `mmgcn scenes --sequences` writes them; a directory means every *.json in it.
- Camera frames (MMGCN): the windows' `path` (N, T) and the sequences' `color_path` (T) name
  image files relative to their file's folder; as the authors' feeder does, frames
  15, 45, 75, ... (`[15::30]`) are read, RGB bytes, (3, Ti, H, W).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

NUM_NODES = 26
NUM_CLASSES = 14
# 1 fps from 30 fps motion: the middle frame of every second (the feeder's `half_step:T:step`).
FRAME_STEP = 30


def _check_labels(where, label, classes=NUM_CLASSES):
    if label.size and (label.min() < -1 or label.max() >= classes):
        bad = label[(label < -1) | (label >= classes)][0]
        raise ValueError(f"{where}: label {bad} is out of range: labels are 0..{classes - 1} or -1")


def _channels(layout):
    """(channels to keep of what a file stores per node, V, classes) for `layout` (bimacs
    without one): the coordinates, then the confidence stored right after them when the
    layout takes one."""
    if layout is None:
        return list(range(3)), NUM_NODES, NUM_CLASSES
    return list(range(layout.channels)), layout.num_nodes, layout.num_classes


def load_windows(path, nodes=NUM_NODES, layout=None):
    """-> (motion (N, C, T, V, 1) float32, labels (N, T) int64), in `layout` (a
    `layout.Layout`; bimacs's 3-D 26 nodes without one)."""
    keep, nodes, classes = (_channels(layout) if layout is not None
                            else (list(range(3)), nodes, NUM_CLASSES))
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - any unreadable file gets the same message
        raise ValueError(f"{path}: not a readable .npz archive ({e})") from None
    with z:
        for name in ("data", "label"):
            if name not in z.files:
                raise ValueError(f"{path}: no `{name}` array (found {sorted(z.files)}); expected "
                                 "`data` (N, T, V, C >= 3) and `label` (N, T)")
        data = np.asarray(z["data"])
        label = np.asarray(z["label"])
    k = len(keep)
    if data.ndim == 4:
        n, t, v, c = data.shape
        if v != nodes or c < k:
            raise ValueError(f"{path}: `data` has shape {data.shape}, expected (N, T, {nodes}, C >= {k})")
        motion = data[..., keep].transpose(0, 3, 1, 2)[..., None]
    elif data.ndim == 5:
        n, c, t, v, m = data.shape
        if c != k or v != nodes or m != 1:
            raise ValueError(f"{path}: `data` has shape {data.shape}, expected (N, {k}, T, {nodes}, 1)")
        motion = data
    else:
        raise ValueError(f"{path}: `data` has shape {data.shape}, expected (N, T, {nodes}, C >= {k})")
    if n == 0 or t == 0:
        raise ValueError(f"{path}: `data` has shape {data.shape}: no windows")
    if label.shape != (n, t):
        raise ValueError(f"{path}: `label` has shape {label.shape}, expected ({n}, {t})")
    if not np.issubdtype(label.dtype, np.integer):
        raise ValueError(f"{path}: `label` has dtype {label.dtype}, expected integers")
    _check_labels(path, label, classes)
    motion = np.ascontiguousarray(motion, dtype=np.float32)
    if not np.isfinite(motion).all():
        i = np.argwhere(~np.isfinite(motion))[0]
        raise ValueError(f"{path}: `data` has a non-finite value in window {i[0]}, frame {i[2]}, node {i[3]}")
    return motion, label.astype(np.int64)


def load_sequence(path, nodes=NUM_NODES, frames=False, layout=None):
    """One JSON sequence -> (motion (1, C, T, V, 1) float32, labels (T,) int64) in `layout`
    (bimacs without one), and with `frames` its 1 fps camera frames as a third item
    (`sequence_frames`), the file read once."""
    keep, nodes, classes = (_channels(layout) if layout is not None
                            else (list(range(3)), nodes, NUM_CLASSES))
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except Exception as e:  # noqa: BLE001
        raise ValueError(f"{path}: not readable JSON ({e})") from None
    if "nodes" not in doc or "label" not in doc:
        raise ValueError(f"{path}: expected `nodes` (T x {nodes} x 4) and `label` (T)")
    x = np.asarray(doc["nodes"], dtype=np.float32)
    if x.ndim != 3 or x.shape[1] != nodes or x.shape[2] < len(keep) or x.shape[0] == 0:
        raise ValueError(f"{path}: `nodes` has shape {x.shape}, expected (T, {nodes}, >= {len(keep)})")
    label = np.asarray(doc["label"])
    if label.shape != (x.shape[0],) or not np.issubdtype(label.dtype, np.integer):
        raise ValueError(f"{path}: `label` must be {x.shape[0]} integers, got shape {label.shape}")
    _check_labels(path, label, classes)
    motion = np.ascontiguousarray(x[:, :, keep].transpose(2, 0, 1)[None, ..., None])
    if frames:
        return motion, label.astype(np.int64), sequence_frames(path, doc)
    return motion, label.astype(np.int64)


def sampled(t):
    """The frame indices 1 fps sampling reads from T frames: 15, 45, ... below T."""
    return list(range(FRAME_STEP // 2, t, FRAME_STEP))


def read_image(path):
    """One image file -> RGB bytes (3, H, W) uint8."""
    from PIL import Image  # only MMGCN's frames need Pillow

    try:
        with Image.open(path) as im:
            rgb = np.asarray(im.convert("RGB"))
    except FileNotFoundError:
        raise ValueError(f"{path}: no such image file") from None
    except Exception as e:  # noqa: BLE001
        raise ValueError(f"{path}: not a readable image ({e})") from None
    return np.ascontiguousarray(rgb.transpose(2, 0, 1))


def _stack(where, images):
    shapes = {im.shape for im in images}
    if len(shapes) != 1:
        raise ValueError(f"{where}: the frames differ in size ({sorted(shapes)}); one size is needed")
    return np.stack(images)


def load_window_frames(path):
    """The frames of the windows in `path` (an npz with `path` (N, T)) -> (pictures (P, 3, H, W)
    uint8, each distinct file once; index (N, Ti) into them)."""
    path = Path(path)
    with np.load(path, allow_pickle=False) as z:
        if "path" not in z.files:
            raise ValueError(f"{path}: no `path` array: the windows carry no camera frames (write them "
                             "with `mmgcn scenes --windows FILE --frames HxW`)")
        names = np.asarray(z["path"])
    if names.ndim != 2:
        raise ValueError(f"{path}: `path` has shape {names.shape}, expected (N, T)")
    picks = sampled(names.shape[1])
    if not picks:
        raise ValueError(f"{path}: windows of {names.shape[1]} frames sample no camera frame")
    chosen = names[:, picks]
    empty = np.argwhere(chosen == "")
    if len(empty):
        w, k = empty[0]
        raise ValueError(f"{path}: window {w} has no file for frame {picks[k]}, which 1 fps sampling reads")
    distinct, index = np.unique(chosen, return_inverse=True)
    pictures = _stack(path, [read_image(path.parent / str(f)) for f in distinct])
    return pictures, index.reshape(chosen.shape).astype(np.int64)


def sequence_frames(path, doc):
    """The 1 fps frames of the JSON sequence `doc` read from `path` (its `color_path`) ->
    (1, 3, Ti, H, W) float32 in [0, 1]."""
    files = doc.get("color_path")
    if not isinstance(files, list):
        raise ValueError(f"{path}: no `color_path` list: MMGCN needs the sequence's camera frames")
    t = len(doc.get("nodes", []))
    if len(files) != t:
        raise ValueError(f"{path}: `color_path` has {len(files)} entries for {t} frames")
    images = []
    for f in sampled(t):
        if not isinstance(files[f], str) or not files[f]:
            raise ValueError(f"{path}: `color_path` entry {f} is {files[f]!r}; 1 fps sampling reads it")
        images.append(read_image(path.parent / files[f]))
    if not images:
        raise ValueError(f"{path}: {t} frames sample no camera frame")
    return (_stack(path, images).transpose(1, 0, 2, 3)[None] / np.float32(255)).astype(np.float32)


def sequence_files(paths):
    out = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            found = sorted(p.glob("*.json"), key=lambda f: (len(f.name), f.name))
            if not found:
                raise ValueError(f"{p}: no .json sequences in this directory")
            out.extend(found)
        else:
            out.append(p)
    return out
