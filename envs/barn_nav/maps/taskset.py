"""A batch of BARN tasks with their metadata and metrics, and its file format.

A :class:`TaskSet` holds ``N`` tasks as numpy arrays that share the leading
dimension (so ``taskset[idx]`` slices every field at once, and
:meth:`TaskSet.to_tensordict` gives a ``TensorDict`` with ``batch_size=[N]``).
Paths are ragged, so they are stored flat with offsets.

File format: one ``.npz`` (``numpy.savez_compressed`` is not byte-stable across
zlib builds, so files are written uncompressed through a fixed member order and
fixed timestamps; the same content gives the same bytes).
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Sequence

import numpy as np

from barn_nav.geometry import GRID_SIZE

#: names of the per-map difficulty metrics, in column order of ``TaskSet.metrics``
METRIC_NAMES: tuple[str, ...] = (
    "distance_closest_obstacle",
    "average_visibility",
    "dispersion",
    "characteristic_dimension",
    "tortuosity",
)

SPLITS = {"train": 0, "test": 1}


class TaskError(ValueError):
    """A task or task file is malformed; the message names the source and the problem."""


@dataclasses.dataclass
class TaskSet:
    """``N`` tasks on the 30 x 30 BARN lattice.

    Attributes:
        grids: ``[N, 30, 30]`` bool, occupied cells (``grid[r, c]``, r along +x, c along +y).
        fill_prob: ``[N]`` float32, generator fill probability p (NaN when not generated).
        smooth_iters: ``[N]`` int16, generator smoothing passes s (-1 when not generated).
        split: ``[N]`` int8, 0 = train, 1 = test, -1 = unassigned.
        path_length: ``[N]`` float32, shortest collision-free route start -> goal (metres),
            NaN when not computed, inf when there is no route.
        metrics: ``[N, 5]`` float32, BARN difficulty metrics in ``METRIC_NAMES`` order.
        path_points: ``[P, 2]`` float32, all shortest paths' world (x, y) points, concatenated.
        path_offsets: ``[N + 1]`` int64, path i is ``path_points[path_offsets[i]:path_offsets[i+1]]``.
        names: ``[N]`` str, a name per task (e.g. ``world_17`` or ``gen_p0.20_s3_0004``).
        attrs: free-form JSON-able metadata of the whole set (seed, source, version).
    """

    grids: np.ndarray
    fill_prob: np.ndarray
    smooth_iters: np.ndarray
    split: np.ndarray
    path_length: np.ndarray
    metrics: np.ndarray
    path_points: np.ndarray
    path_offsets: np.ndarray
    names: np.ndarray
    attrs: dict = dataclasses.field(default_factory=dict)

    # ------------------------------------------------------------------ build
    @classmethod
    def from_grids(cls, grids: np.ndarray, names: Sequence[str] | None = None, **fields) -> "TaskSet":
        """A task set from grids alone (metadata unknown, metrics not computed)."""
        grids = validate_grids(grids)
        n = grids.shape[0]
        out = dict(
            grids=grids,
            fill_prob=np.full(n, np.nan, np.float32),
            smooth_iters=np.full(n, -1, np.int16),
            split=np.full(n, -1, np.int8),
            path_length=np.full(n, np.nan, np.float32),
            metrics=np.full((n, len(METRIC_NAMES)), np.nan, np.float32),
            path_points=np.zeros((0, 2), np.float32),
            path_offsets=np.zeros(n + 1, np.int64),
            names=np.array(list(names) if names is not None else [f"task_{i:05d}" for i in range(n)]),
        )
        out.update(fields)
        return cls(**out)

    def __len__(self) -> int:
        return int(self.grids.shape[0])

    def path(self, i: int) -> np.ndarray:
        """World (x, y) points of task i's shortest path, ``[n_i, 2]`` (empty if not computed)."""
        return self.path_points[self.path_offsets[i] : self.path_offsets[i + 1]]

    def paths(self) -> list[np.ndarray]:
        return [self.path(i) for i in range(len(self))]

    def with_paths(self, paths: Sequence[np.ndarray]) -> "TaskSet":
        """A copy whose ragged paths are replaced by ``paths`` (one ``[n_i, 2]`` array per task)."""
        if len(paths) != len(self):
            raise TaskError(f"expected {len(self)} paths, got {len(paths)}")
        lengths = np.array([len(p) for p in paths], np.int64)
        offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        points = (
            np.concatenate([np.asarray(p, np.float32).reshape(-1, 2) for p in paths])
            if len(paths) else np.zeros((0, 2), np.float32)
        )
        return dataclasses.replace(self, path_points=points, path_offsets=offsets)

    def __getitem__(self, idx) -> "TaskSet":
        """Select tasks by int, slice, index array or bool mask; paths follow."""
        index = np.arange(len(self))[idx]
        index = np.atleast_1d(index)
        paths = [self.path(int(i)) for i in index]
        sub = TaskSet(
            grids=self.grids[index], fill_prob=self.fill_prob[index],
            smooth_iters=self.smooth_iters[index], split=self.split[index],
            path_length=self.path_length[index], metrics=self.metrics[index],
            path_points=np.zeros((0, 2), np.float32), path_offsets=np.zeros(len(index) + 1, np.int64),
            names=self.names[index], attrs=dict(self.attrs),
        )
        return sub.with_paths(paths)

    def split_indices(self, split: str) -> np.ndarray:
        """Indices of the tasks in ``split`` (``train``/``test``/``all``)."""
        if split == "all":
            return np.arange(len(self))
        if split not in SPLITS:
            raise TaskError(f"unknown split {split!r}; expected one of train, test, all")
        return np.flatnonzero(self.split == SPLITS[split])

    def subset(self, split: str) -> "TaskSet":
        return self[self.split_indices(split)]

    def with_split(self, train_fraction: float, seed: int = 0) -> "TaskSet":
        """A copy with ``round(train_fraction * N)`` tasks (half up) in train, the rest in test.

        The train tasks are drawn uniformly by ``np.random.default_rng(seed)``; a fraction of 1
        (0) puts every task in train (test). Unlike the default set's split
        (:func:`barn_nav.maps.dataset.assign_split`) nothing is stratified: imported maps carry
        no generator parameters. ``attrs`` records ``train_fraction`` and ``split_seed``.
        """
        if not 0.0 <= train_fraction <= 1.0:
            raise TaskError(f"train fraction must be in [0, 1], got {train_fraction}")
        n_train = int(np.floor(train_fraction * len(self) + 0.5 + 1e-9))  # 0.7 * 5 rounds like 3.5
        split = np.full(len(self), SPLITS["test"], np.int8)
        split[np.random.default_rng(seed).permutation(len(self))[:n_train]] = SPLITS["train"]
        out = self[np.arange(len(self))]
        out.split = split
        out.attrs = {**self.attrs, "train_fraction": float(train_fraction), "split_seed": int(seed)}
        return out

    @staticmethod
    def concatenate(sets: Sequence["TaskSet"]) -> "TaskSet":
        if not sets:
            raise TaskError("cannot concatenate an empty list of task sets")
        paths = [p for s in sets for p in s.paths()]
        cat = TaskSet(
            grids=np.concatenate([s.grids for s in sets]),
            fill_prob=np.concatenate([s.fill_prob for s in sets]),
            smooth_iters=np.concatenate([s.smooth_iters for s in sets]),
            split=np.concatenate([s.split for s in sets]),
            path_length=np.concatenate([s.path_length for s in sets]),
            metrics=np.concatenate([s.metrics for s in sets]),
            path_points=np.zeros((0, 2), np.float32), path_offsets=np.zeros(1, np.int64),
            names=np.concatenate([s.names for s in sets]), attrs=dict(sets[0].attrs),
        )
        return cat.with_paths(paths)

    def to_tensordict(self, device=None):
        """``TensorDict(batch_size=[N])`` with ``task`` ([N,30,30] bool) and per-task scalars."""
        import torch
        from tensordict import TensorDict

        return TensorDict(
            {
                "task": torch.as_tensor(self.grids),
                "fill_prob": torch.as_tensor(self.fill_prob),
                "smooth_iters": torch.as_tensor(self.smooth_iters.astype(np.int64)),
                "split": torch.as_tensor(self.split.astype(np.int64)),
                "path_length": torch.as_tensor(self.path_length),
                "metrics": torch.as_tensor(self.metrics),
            },
            batch_size=[len(self)],
            device=device,
        )

    # --------------------------------------------------------------- file io
    def save(self, path: str | os.PathLike) -> Path:
        """Write atomically to ``path`` (``.npz``); the same content gives the same bytes."""
        path = Path(path)
        arrays = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "attrs"}
        arrays["names"] = np.asarray(self.names, dtype=np.str_)
        arrays["attrs_json"] = np.frombuffer(json.dumps(self.attrs, sort_keys=True).encode(), np.uint8)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh, zipfile.ZipFile(fh, "w", zipfile.ZIP_STORED) as zf:
                for key in sorted(arrays):
                    buf = io.BytesIO()
                    np.lib.format.write_array(buf, np.ascontiguousarray(arrays[key]), allow_pickle=False)
                    info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                    zf.writestr(info, buf.getvalue())
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "TaskSet":
        """Read a task file written by :meth:`save`; a bad file raises :class:`TaskError`."""
        path = Path(path)
        if not path.is_file():
            raise TaskError(f"{path}: no such task file")
        if not zipfile.is_zipfile(path):  # np.load would try to unpickle it (and advise doing so)
            raise TaskError(f"{path}: not a task file (not an .npz archive)")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except ValueError as exc:
            if "allow_pickle" in str(exc):  # an object array: task files hold plain arrays only
                raise TaskError(f"{path}: not a task file (it holds pickled Python objects)") from None
            raise TaskError(f"{path}: not a task file (ValueError: {exc})") from None
        except Exception as exc:  # zipfile.BadZipFile, OSError, EOFError ...
            raise TaskError(f"{path}: not a task file ({exc.__class__.__name__}: {exc})") from None
        names = {f.name for f in dataclasses.fields(cls)} - {"attrs"}
        missing = sorted(names - set(data))
        if missing:
            raise TaskError(f"{path}: not a task file (missing arrays: {', '.join(missing)})")
        attrs = json.loads(bytes(data.pop("attrs_json", np.zeros(0, np.uint8))).decode() or "{}")
        ts = cls(**{k: data[k] for k in names}, attrs=attrs)
        try:
            validate_grids(ts.grids)
        except TaskError as exc:
            raise TaskError(f"{path}: {exc}") from None
        return ts


def validate_grids(grids) -> np.ndarray:
    """Check and return ``grids`` as ``[N, 30, 30]`` bool (a single ``[30, 30]`` grid gains N=1).

    Raises :class:`TaskError` for a wrong shape or a non-binary dtype/value.
    """
    arr = np.asarray(grids)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1:] != (GRID_SIZE, GRID_SIZE):
        raise TaskError(f"task grid must have shape [N, {GRID_SIZE}, {GRID_SIZE}], got {list(np.shape(grids))}")
    if arr.dtype != np.bool_:
        if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
            raise TaskError(f"task grid must be boolean or 0/1 numbers, got dtype {arr.dtype}")
        if not np.isin(arr, (0, 1)).all():
            raise TaskError("task grid values must be 0 or 1")
        arr = arr.astype(bool)
    return arr
