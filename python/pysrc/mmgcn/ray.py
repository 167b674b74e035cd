"""Segmenting many recordings on a Ray cluster: ``segment_dataset`` maps the recordings over an
actor pool with Ray Data, one ``mmgcn.Model`` loaded per actor (once, not per batch), and
gathers one row per sequence into a table (returned as a ``pyarrow.Table``; written as Parquet
or JSON lines where ``output`` is given).

Needs the ``ray`` extra (``pip install mmgcn[ray]``: Ray Data and pyarrow). On one machine
``ray.init()`` (or nothing: it starts a local cluster) runs the actors in-process; on a
cluster (``ray start --head`` / KubeRay) the same call spreads them over its nodes.

>>> import mmgcn.ray
>>> table = mmgcn.ray.segment_dataset(paths, "model.safetensors", output="labels.parquet")
"""

from __future__ import annotations

import json
import os
import time
from typing import Any, Dict, Iterable, List, Optional, Sequence, Union

import mmgcn

try:
    import pyarrow as pa
    import pyarrow.parquet as pq
    import ray
    import ray.data
except ImportError as e:  # pragma: no cover - the message is the point
    raise ImportError(
        f"mmgcn.ray needs Ray Data and pyarrow ({e.name} is missing): pip install 'mmgcn[ray]'"
    ) from e

__all__ = ["SCHEMA", "segment_dataset", "read_table"]

_METRIC_FIELDS = ["accuracy", "f1_macro", "f1_weighted", "f1@10", "f1@25", "f1@50", "edit"]

#: The table's columns: one row per sequence segmented (a file holding several windows gives
#: several rows), or one row with ``error`` set for a file that could not be read or
#: segmented (``sequence``, ``frames`` and the results then null).
SCHEMA = pa.schema(
    [
        pa.field("path", pa.string()),
        pa.field("sequence", pa.string()),
        pa.field("frames", pa.int64()),
        pa.field("labels", pa.list_(pa.int64())),
        pa.field(
            "segments",
            pa.list_(
                pa.struct(
                    [
                        pa.field("start", pa.int64()),
                        pa.field("end", pa.int64()),
                        pa.field("label", pa.int64()),
                        pa.field("name", pa.string()),
                    ]
                )
            ),
        ),
        # Mean logits per frame, (T, classes), where asked for (``scores=True``).
        pa.field("scores", pa.list_(pa.list_(pa.float32()))),
        # Against the file's own labels, where it has any (scores in percent).
        pa.field("metrics", pa.struct([pa.field(k, pa.float64()) for k in _METRIC_FIELDS])),
        pa.field("executor", pa.string()),
        pa.field("seconds", pa.float64()),
        pa.field("error", pa.string()),
    ]
)


def _error_row(path: str, error: str) -> Dict[str, Any]:
    row = {f.name: None for f in SCHEMA}
    row.update(path=path, error=error)
    return row


class _Segmenter:
    """One Ray actor: loads the model once, then segments each batch of paths."""

    def __init__(self, weights, device, threads, graph, window, hop, scores):
        self.model = mmgcn.Model(weights, device=device, threads=threads, graph=graph)
        self.window, self.hop, self.scores = window, hop, scores

    def _rows(self, path: str, labels: Optional[str]) -> List[Dict[str, Any]]:
        model = self.model
        rows = []
        sequences = mmgcn.read_sequences(path, graph=model, labels=labels, frames=model.takes_images)
        for seq in sequences:
            start = time.perf_counter()
            image = seq.image if model.takes_images else None
            logits = model.segment_logits(seq.motion, image, self.window, self.hop)
            labels, segments = model._labelled(logits)
            metrics = None
            if seq.labels is not None and (seq.labels >= 0).any():
                m = mmgcn.metrics([seq.labels.tolist()], [labels.tolist()], classes=model.classes)
                metrics = {k: float(m[k]) for k in _METRIC_FIELDS}
            rows.append(
                {
                    "path": path,
                    "sequence": seq.name,
                    "frames": int(seq.motion.shape[2]),
                    "labels": labels.tolist(),
                    "segments": [dict(start=s, end=e, label=l, name=n) for s, e, l, n in segments],
                    "scores": logits[0].T.tolist() if self.scores else None,
                    "metrics": metrics,
                    "executor": model.device,
                    "seconds": time.perf_counter() - start,
                    "error": None,
                }
            )
        if not rows:
            rows.append(_error_row(path, f"{path}: holds no sequence"))
        return rows

    def __call__(self, batch: pa.Table) -> pa.Table:
        rows: List[Dict[str, Any]] = []
        for item in batch.to_pylist():
            path, label_file = str(item["path"]), item.get("labels")
            try:
                rows.extend(self._rows(path, label_file))
            except Exception as e:  # a bad file is a row with its error, never a failed job
                rows.append(_error_row(path, f"{type(e).__name__}: {e}"))
        return pa.Table.from_pylist(rows, schema=SCHEMA)


def read_table(output: Union[str, os.PathLike]) -> pa.Table:
    """A table ``segment_dataset`` wrote (.parquet or .jsonl)."""
    output = os.fspath(output)
    if output.endswith(".parquet"):
        return pq.read_table(output, schema=SCHEMA)
    with open(output, encoding="utf-8") as f:
        rows = [json.loads(line) for line in f if line.strip()]
    return pa.Table.from_pylist(rows, schema=SCHEMA)


def _write_table(table: pa.Table, output: str) -> None:
    """Writes beside `output` and renames into place: an interrupted write leaves the old file
    (or none), never half a table."""
    tmp = f"{output}.partial-{os.getpid()}"
    try:
        if output.endswith(".parquet"):
            pq.write_table(table, tmp)
        else:
            with open(tmp, "w", encoding="utf-8") as f:
                for row in table.to_pylist():
                    f.write(json.dumps(row) + "\n")
        os.replace(tmp, output)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _recordings_of(recordings) -> Dict[str, Optional[str]]:
    """Each recording's path and the label file beside it (a .npy's, else None), in order."""
    if isinstance(recordings, ray.data.Dataset):
        names = recordings.schema().names
        if "path" not in names:
            raise ValueError(f"recordings: expected a Dataset with a `path` column, found columns {names}")
        columns = ["path"] + (["labels"] if "labels" in names else [])
        pairs = [(r["path"], r.get("labels")) for r in recordings.select_columns(columns).iter_rows()]
    elif isinstance(recordings, (str, os.PathLike)):
        raise ValueError("recordings: expected a list of paths or a ray.data.Dataset, found one path; pass [path]")
    else:
        pairs = [r if isinstance(r, tuple) else (r, None) for r in recordings]
    out: Dict[str, Optional[str]] = {}
    for item in pairs:
        if len(item) != 2:
            raise ValueError(f"recordings: expected a path or a (path, labels) pair, found {item!r}")
        path, labels = os.fspath(item[0]), None if item[1] is None else os.fspath(item[1])
        if path in out:
            raise ValueError(f"recordings: {path} is listed twice")
        out[path] = labels
    return out


def segment_dataset(
    recordings: Union[Iterable[Union[str, os.PathLike]], "ray.data.Dataset"],
    weights: Union[str, os.PathLike, bytes],
    output: Optional[Union[str, os.PathLike]] = None,
    device: str = "cpu",
    per_actor: Optional[Dict[str, float]] = None,
    actors: Optional[int] = None,
    window: int = 120,
    hop: int = 30,
    graph: Optional[Union[str, os.PathLike]] = None,
    scores: bool = False,
    checkpoint_every: int = 64,
    progress: bool = True,
) -> pa.Table:
    """Segments every recording (paths, ``(path, labels)`` pairs where a .npy's labels are a
    file beside it, or a ``ray.data.Dataset`` with a ``path`` and optionally a ``labels``
    column) on an actor pool and returns the table (``SCHEMA``: one row per sequence), in the order the
    recordings were given.

    weights: a checkpoint path or its bytes (every actor loads it once). device: the executor
    of each actor's ``Model`` (``"cpu"``, ``"gpu"``, ``"auto"``, ...). per_actor: the Ray
    resources each actor holds, e.g. ``dict(num_cpus=2)`` or ``dict(num_gpus=0.5)`` (two actors
    per GPU); default one CPU, and the CPU executor's threads are its ``num_cpus``. actors: the
    pool's size (default: as many as the cluster's free resources hold). window, hop: as
    ``Model.segment``; the labels equal it bit for bit. scores: also keep the mean logits per
    frame. graph: the layout of a checkpoint that carries none.

    output: a ``.parquet`` or ``.jsonl`` file. Rows of recordings it already holds without an
    error are kept and those recordings skipped (re-running resumes an interrupted job; rows
    with errors are tried again). It is rewritten, whole and atomically, every
    ``checkpoint_every`` recordings and at the end. A file that cannot be read or segmented is
    a row with its ``error``, never a failed job. progress: Ray Data's progress bars.
    """
    window = mmgcn._count(window, "window")
    hop = mmgcn._count(hop, "hop", 1)
    checkpoint_every = mmgcn._count(checkpoint_every, "checkpoint_every", 1)
    per_actor = dict(per_actor or {"num_cpus": 1})
    unknown = set(per_actor) - {"num_cpus", "num_gpus", "memory", "resources"}
    if unknown:
        raise ValueError(f"per_actor: expected num_cpus, num_gpus, memory or resources, found {sorted(unknown)}")
    if output is not None:
        output = os.fspath(output)
        if not output.endswith((".parquet", ".jsonl")):
            raise ValueError(f"output: expected a .parquet or .jsonl file, found {output!r}")
    if isinstance(weights, os.PathLike):
        weights = os.fspath(weights)
    if isinstance(graph, os.PathLike):
        graph = os.fspath(graph)
    # The checkpoint is checked here, once, so a bad one fails the call rather than every row.
    threads = max(1, int(per_actor.get("num_cpus", 1) or 1))
    mmgcn.Model(weights, device="cpu", threads=1, graph=graph)

    label_files = _recordings_of(recordings)
    paths = list(label_files)
    old: List[Dict[str, Any]] = []
    if output is not None and os.path.exists(output):
        old = read_table(output).to_pylist()
    done = {r["path"] for r in old if r["error"] is None}
    todo = [p for p in paths if p not in done]
    # Rows of the recordings done before stay (those of other recordings too); a recording
    # tried again loses its old error row.
    retried = set(todo)
    kept = [r for r in old if r["path"] not in retried]

    if not ray.is_initialized():
        ray.init(ignore_reinit_error=True, log_to_driver=False)
    ray.data.DataContext.get_current().enable_progress_bars = bool(progress)

    new: List[Dict[str, Any]] = []
    if todo:
        pool = actors if actors is not None else _pool_size(per_actor, len(todo))
        items = [{"path": p, "labels": label_files[p]} for p in todo]
        ds = ray.data.from_items(items, override_num_blocks=len(todo))
        results = ds.map_batches(
            _Segmenter,
            fn_constructor_kwargs=dict(
                weights=weights,
                device=device,
                threads=threads if device in ("cpu", "auto") else None,
                graph=graph,
                window=window,
                hop=hop,
                scores=bool(scores),
            ),
            batch_size=1,
            batch_format="pyarrow",
            compute=ray.data.ActorPoolStrategy(size=max(1, int(pool))),
            **per_actor,
        )
        since = 0
        for batch in results.iter_batches(batch_size=None, batch_format="pyarrow"):
            rows = batch.to_pylist()
            new.extend(rows)
            since += len({r["path"] for r in rows})
            if output is not None and since >= checkpoint_every:
                _write_table(_ordered(kept + new, paths), output)
                since = 0
    table = _ordered(kept + new, paths)
    if output is not None:
        _write_table(table, output)
    return table


def _pool_size(per_actor: Dict[str, float], jobs: int) -> int:
    """As many actors as the cluster's resources hold in all (at least one, at most one per
    recording)."""
    total = ray.cluster_resources()
    fits = []
    for key, name in (("num_cpus", "CPU"), ("num_gpus", "GPU")):
        need = per_actor.get(key) or 0
        if need:
            fits.append(int(total.get(name, 0) // need))
    return max(1, min([jobs] + fits))


def _ordered(rows: Sequence[Dict[str, Any]], paths: Sequence[str]) -> pa.Table:
    """Rows in the order of `paths` (a file's own sequences in the order read)."""
    rank = {p: i for i, p in enumerate(paths)}
    rows = sorted(rows, key=lambda r: rank.get(r["path"], len(rank)))
    return pa.Table.from_pylist(list(rows), schema=SCHEMA)
