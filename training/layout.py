"""Layouts: a model's nodes (names and inward links), coordinates (2-D or 3-D, optionally with
a confidence) and classes, read from the same JSON files the Rust runtime builds in
(`layouts/*.json`, schema in docs/layouts.md), with the runtime's checks.

    layout = load("ikea")            # a built-in name, or a layout JSON file's path
    model = tfgcn.TFGCN(widths, layout=layout)

`export.py` writes `layout.to_json()` into the checkpoint's metadata under `mmgcn.layout`,
where the runtime reads it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

METADATA_KEY = "mmgcn.layout"
BUILTIN_DIR = Path(__file__).resolve().parent.parent / "layouts"
BUILTIN = ("bimacs", "ikea", "humanoid")
FIELDS = ("name", "nodes", "inward", "coordinates", "confidence", "classes", "motion_capture")
MOTION_CAPTURE_FIELDS = ("fps", "height", "recentre", "joints")


@dataclass(frozen=True)
class Layout:
    name: str
    nodes: tuple
    inward: tuple  # (child, parent) index pairs
    coordinates: int
    confidence: bool
    classes: tuple
    # How motion-capture recordings map onto the layout (docs/layouts.md), as its JSON text
    # (a frozen dataclass holds no dict); "" when the layout says nothing of it.
    motion_capture_json: str = ""

    @property
    def motion_capture(self) -> dict:
        return json.loads(self.motion_capture_json) if self.motion_capture_json else {}

    @property
    def num_nodes(self) -> int:
        return len(self.nodes)

    @property
    def channels(self) -> int:
        """Input channels: the coordinates, and the confidence when the model takes one."""
        return self.coordinates + int(self.confidence)

    @property
    def num_classes(self) -> int:
        return len(self.classes)

    def adjacency(self) -> np.ndarray:
        """(3, V, V) float32: identity, normalised inward, normalised outward."""
        return adjacency_of(self.inward, self.num_nodes)

    def to_json(self) -> str:
        doc = {
            "name": self.name, "nodes": list(self.nodes), "inward": [list(p) for p in self.inward],
            "coordinates": self.coordinates, "confidence": self.confidence, "classes": list(self.classes),
        }
        if self.motion_capture_json:
            doc["motion_capture"] = self.motion_capture
        return json.dumps(doc)


def column_normalised(links, v):
    """(V, V): a link (i, j) sets M[j, i] = 1; each column divided by its sum (empty columns
    stay zero)."""
    m = np.zeros((v, v))
    for i, j in links:
        m[j, i] = 1.0
    sums = m.sum(axis=0)
    out = np.zeros_like(m)
    nonzero = sums > 0
    out[:, nonzero] = m[:, nonzero] / sums[nonzero]
    return out


def adjacency_of(inward, v):
    """(3, V, V) float32: identity, normalised inward, normalised outward."""
    outward = [(j, i) for i, j in inward]
    return np.stack([np.eye(v), column_normalised(inward, v), column_normalised(outward, v)]).astype(np.float32)


def _fail(origin, message):
    raise ValueError(f"layout {origin}: {message}")


def _unique(origin, what, names):
    seen = set()
    for i, n in enumerate(names):
        if not isinstance(n, str) or not n.strip():
            _fail(origin, f"{what} {i} is {n!r}, not a non-empty name")
        if n in seen:
            _fail(origin, f"the {what} name `{n}` appears twice")
        seen.add(n)


def _links(origin, raw, nodes):
    links, seen = [], set()
    for k, pair in enumerate(raw):
        if not isinstance(pair, (list, tuple)) or len(pair) != 2:
            _fail(origin, f"`inward`[{k}] is {pair!r}, not a [child, parent] pair")
        ends = []
        for x in pair:
            if isinstance(x, str):
                if x not in nodes:
                    _fail(origin, f"`inward`[{k}] names `{x}`, which is not in `nodes`")
                ends.append(nodes.index(x))
            elif isinstance(x, int) and not isinstance(x, bool):
                ends.append(x)
            else:
                _fail(origin, f"`inward`[{k}]: {x!r} is neither an index nor a name")
        i, j = ends
        if not (0 <= i < len(nodes) and 0 <= j < len(nodes)):
            _fail(origin, f"link ({i}, {j}) names a node outside 0..{len(nodes)}")
        if i == j:
            _fail(origin, f"link ({i}, {i}) is a self-loop; the identity subset already holds those")
        if (min(i, j), max(i, j)) in seen:
            _fail(origin, f"link ({i}, {j}) appears twice (as ({i}, {j}) or ({j}, {i}))")
        seen.add((min(i, j), max(i, j)))
        links.append((i, j))
    return tuple(links)


def from_json(text: str, origin: str = "(text)") -> Layout:
    """A layout from its JSON, checked as the runtime checks it."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        _fail(origin, f"not valid JSON: {e}")
    if not isinstance(doc, dict):
        _fail(origin, "expected a JSON object")
    unknown = [k for k in doc if k not in FIELDS]
    if unknown:
        _fail(origin, f"unknown field `{unknown[0]}`; the fields are {', '.join(FIELDS)}")
    name = doc.get("name")
    if not isinstance(name, str) or not name.strip():
        _fail(origin, "no `name` string")
    nodes = doc.get("nodes")
    if not isinstance(nodes, list) or not nodes:
        _fail(origin, "a layout needs at least one node (`nodes`, a list of names)")
    _unique(origin, "node", nodes)
    coordinates = doc.get("coordinates")
    if coordinates not in (2, 3):
        _fail(origin, f"`coordinates` must be 2 (x, y) or 3 (x, y, z); found {coordinates!r}")
    confidence = doc.get("confidence", False)
    if not isinstance(confidence, bool):
        _fail(origin, f"`confidence` must be true or false; found {confidence!r}")
    classes = doc.get("classes")
    if not isinstance(classes, list) or not classes:
        _fail(origin, "`classes` is empty: a layout needs at least one class")
    _unique(origin, "class", classes)
    inward = _links(origin, doc.get("inward", []), nodes)
    mc = _motion_capture(origin, doc.get("motion_capture"), nodes)
    return Layout(name, tuple(nodes), inward, coordinates, confidence, tuple(classes), mc)


def _motion_capture(origin, mc, nodes):
    """`motion_capture`, checked as the runtime checks it, as canonical JSON text ("" if absent)."""
    if mc is None:
        return ""
    if not isinstance(mc, dict):
        _fail(origin, f"`motion_capture` must be an object; found {mc!r}")
    unknown = [k for k in mc if k not in MOTION_CAPTURE_FIELDS]
    if unknown:
        _fail(origin, f"unknown field `motion_capture.{unknown[0]}`; its fields are {', '.join(MOTION_CAPTURE_FIELDS)}")
    fps, height = mc.get("fps"), mc.get("height")
    if fps is not None and not (isinstance(fps, (int, float)) and 0 < fps <= 1000):
        _fail(origin, f"`motion_capture.fps` must be in (0, 1000]; found {fps!r}")
    if height is not None and not (isinstance(height, (int, float)) and 0 < height < float("inf")):
        _fail(origin, f"`motion_capture.height` must be a finite number above 0; found {height!r}")
    if not isinstance(mc.get("recentre", False), bool):
        _fail(origin, f"`motion_capture.recentre` must be true or false; found {mc['recentre']!r}")
    for node, names in (mc.get("joints") or {}).items():
        if node not in nodes:
            _fail(origin, f"`motion_capture.joints` names `{node}`, which is not in `nodes`")
        names = [names] if isinstance(names, str) else names
        if not isinstance(names, list) or not names or not all(isinstance(n, str) and n.strip() for n in names):
            _fail(origin, f"`motion_capture.joints.{node}` needs non-empty joint names")
    return json.dumps(mc, sort_keys=True)


def load(name_or_file) -> Layout:
    """A built-in layout by name (bimacs, ikea, humanoid), or a layout JSON file."""
    if str(name_or_file) in BUILTIN:
        path = BUILTIN_DIR / f"{name_or_file}.json"
    else:
        path = Path(name_or_file)
        if not path.exists():
            _fail(name_or_file, f"not a built-in layout ({', '.join(BUILTIN)}) and no such file")
    return from_json(path.read_text(), str(path))


def of_metadata(metadata) -> Layout | None:
    """The layout a checkpoint's safetensors metadata carries, if any."""
    text = (metadata or {}).get(METADATA_KEY)
    return None if text is None else from_json(text, f"metadata {METADATA_KEY}")
