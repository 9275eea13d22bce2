"""BARN's five difficulty metrics (Perille et al. 2020, "Benchmarking Metric Ground Navigation").

Each metric is computed on the task's occupancy lattice (``grid[r, c]``, walls
included) and averaged over the lattice cells the shortest path visits inside
the field (consecutive repeats removed), as in BARN. Distances are in metres
(one cell = ``CELL`` = 0.15 m; a diagonal step = 0.15 * sqrt(2) m); BARN's own
code reports cells, so divide by 0.15 to compare with its numbers.

``METRIC_NAMES`` order (``barn_nav.maps.taskset``):

* ``distance_closest_obstacle``: Euclidean distance from the cell centre to the
  nearest occupied cell centre (small = cramped).
* ``average_visibility``: mean over the 8 compass directions of how far one sees
  from the cell before a ray meets an occupied cell or leaves the lattice:
  (number of free cells on the ray, the cell itself included) x step length.
* ``dispersion``: number of switches between "blocked" and "open" going round
  16 rays (the 8 compass directions and the 8 in between, slope 1/2 and 2); a
  ray is blocked when it meets an occupied cell within ``DISPERSION_RADIUS``
  cells (steps of the in-between rays count double). Many switches = many gaps.
* ``characteristic_dimension``: the narrowest free span through the cell over 4
  axes (along r, along c, both diagonals): free cells on both sides up to the
  first obstacle or the lattice edge, the cell itself excluded, x step length.
* ``tortuosity``: path length / straight-line distance between its end points
  (1 = straight).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy import ndimage

from barn_nav.geometry import CELL, GRID_SIZE, world_to_cell
from barn_nav.maps.taskset import METRIC_NAMES, TaskError

#: dispersion look-out radius, in cells (BARN's value)
DISPERSION_RADIUS: int = 3

_COMPASS = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)]
# counter-clockwise round the cell, 16 rays (BARN's order)
_RAYS16 = [(0, 1), (1, 2), (1, 1), (2, 1), (1, 0), (2, -1), (1, -1), (1, -2),
           (0, -1), (-2, -1), (-1, -1), (-1, -2), (-1, 0), (-2, 1), (-1, 1), (-1, 2)]
_AXES = [(1, 0), (0, 1), (1, 1), (1, -1)]


def _shifted(grid_pad: np.ndarray, dr: int, dc: int, pad: int) -> np.ndarray:
    """``out[r, c] = grid[r + dr, c + dc]`` (the padding value outside), shape ``[30, 30]``."""
    return grid_pad[pad + dr : pad + dr + GRID_SIZE, pad + dc : pad + dc + GRID_SIZE]


def _free_run(free: np.ndarray, dr: int, dc: int, include_self: bool) -> np.ndarray:
    """Consecutive free cells along ``(dr, dc)`` from each cell, ``[30, 30]`` int."""
    pad = GRID_SIZE
    padded = np.pad(free, pad, constant_values=False)
    alive = free.copy() if include_self else np.ones_like(free)
    count = alive.astype(np.int64) if include_self else np.zeros(free.shape, np.int64)
    for k in range(1, GRID_SIZE):
        alive &= _shifted(padded, k * dr, k * dc, pad)
        if not alive.any():
            break
        count += alive
    return count


def metric_maps(grid: np.ndarray) -> np.ndarray:
    """The four per-cell metrics of one grid, ``[4, 30, 30]`` float64 (metres / switch counts).

    Order: distance to closest obstacle, average visibility, dispersion, characteristic
    dimension. Values on occupied cells are 0.
    """
    grid = np.asarray(grid, dtype=bool)
    free = ~grid
    closest = ndimage.distance_transform_edt(free) * CELL if grid.any() else np.full(grid.shape, np.inf)

    visibility = np.zeros(grid.shape)
    for dr, dc in _COMPASS:
        visibility += _free_run(free, dr, dc, include_self=True) * CELL * np.hypot(dr, dc)
    visibility /= len(_COMPASS)

    pad = 2 * DISPERSION_RADIUS
    occ_pad = np.pad(grid, pad, constant_values=False)
    blocked = []
    for dr, dc in _RAYS16:
        weight = 2 if 2 in (abs(dr), abs(dc)) else 1
        steps = -(-DISPERSION_RADIUS // weight)
        hit = np.zeros(grid.shape, dtype=bool)
        for k in range(1, steps + 1):
            hit |= _shifted(occ_pad, k * dr, k * dc, pad)
        blocked.append(hit)
    blocked = np.stack(blocked)
    dispersion = (blocked != np.roll(blocked, 1, axis=0)).sum(0).astype(np.float64)

    spans = [
        (_free_run(free, dr, dc, False) + _free_run(free, -dr, -dc, False)) * CELL * np.hypot(dr, dc)
        for dr, dc in _AXES
    ]
    characteristic = np.min(spans, axis=0)
    out = np.stack([closest, visibility, dispersion, characteristic])
    out[:, grid] = 0.0
    return out


def path_cells(path_xy: np.ndarray) -> np.ndarray:
    """Lattice cells ``(r, c)`` a world path visits inside the field, in order, ``[m, 2]`` int.

    The polyline is sampled every ``CELL / 4``; consecutive repeats are removed.
    """
    path_xy = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    if len(path_xy) < 2:
        pts = path_xy
    else:
        seg = np.diff(path_xy, axis=0)
        n = np.maximum(np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / (CELL / 4)).astype(int), 1)
        pts = np.concatenate(
            [path_xy[i] + np.linspace(0, 1, n[i], endpoint=False)[:, None] * seg[i] for i in range(len(seg))]
            + [path_xy[-1:]]
        )
    cells = world_to_cell(pts)
    inside = ((cells >= 0) & (cells < GRID_SIZE)).all(axis=1)
    cells = cells[inside]
    if len(cells) == 0:
        return cells
    keep = np.concatenate([[True], (np.diff(cells, axis=0) != 0).any(axis=1)])
    return cells[keep]


def difficulty_metrics(grid: np.ndarray, path_xy: np.ndarray) -> np.ndarray:
    """BARN's five difficulty metrics of one task along its path, ``[5]`` float64 (METRIC_NAMES order).

    Args:
        grid: ``[30, 30]`` occupancy.
        path_xy: ``[n, 2]`` world path start -> goal (metres), e.g. from ``shortest_paths``.
            An empty path (no route) gives NaN for every metric.
    """
    grid = np.asarray(grid, dtype=bool)
    if grid.shape != (GRID_SIZE, GRID_SIZE):
        raise TaskError(f"task grid must have shape [{GRID_SIZE}, {GRID_SIZE}], got {list(grid.shape)}")
    path_xy = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    cells = path_cells(path_xy)
    if len(path_xy) < 2 or len(cells) == 0:
        return np.full(len(METRIC_NAMES), np.nan)
    maps = metric_maps(grid)
    along = maps[:, cells[:, 0], cells[:, 1]].mean(axis=1)
    seg = np.diff(path_xy, axis=0)
    arc = np.hypot(seg[:, 0], seg[:, 1]).sum()
    chord = np.hypot(*(path_xy[-1] - path_xy[0]))
    tortuosity = arc / chord if chord > 0 else np.nan
    return np.concatenate([along, [tortuosity]])


def batch_difficulty_metrics(grids: np.ndarray, paths: Sequence[np.ndarray]) -> np.ndarray:
    """:func:`difficulty_metrics` for ``N`` tasks, ``[N, 5]`` float64."""
    grids = np.asarray(grids, dtype=bool)
    if len(paths) != len(grids):
        raise TaskError(f"expected {len(grids)} paths, got {len(paths)}")
    if len(grids) == 0:
        return np.zeros((0, len(METRIC_NAMES)))
    return np.stack([difficulty_metrics(g, p) for g, p in zip(grids, paths)])
