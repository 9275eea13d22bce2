"""Route distance to the goal: a per-task distance field for the progress reward.

Rewarding the drop in *straight-line* goal distance leaves a trap in every BARN map whose
opening is not straight ahead: at the field's edge the way in is sideways, which earns
nothing, so a policy learns to stop there (measured: most failures of a Base RL run on an
H200 were time-outs 1-4 m from the start, see ``docs/training.md``). The drop in the distance
*along the shortest collision-free route* has no such trap: it is a potential (its per-step
differences sum to the route length covered) whose only minimum is the goal.

The field lives on the half lattice of :mod:`barn_nav.maps.paths` (nodes every
``RES = CELL / 2 = 0.075 m``) extended over the whole world: node ``(i, j)`` is at
``x = FIELD_X0 + RES * (i + I0)``, ``y = FIELD_Y0 + RES * (j + J0)`` (``RASTER_SHAPE`` =
``[H, W]`` nodes, from 0.6 m outside the side walls and just below the corridor's back wall to
past the goal). Every cylinder, of the field and of the corridor, sits on an even node, and a
node is free when it is farther than ``CSPACE_RADIUS`` (0.29 m) from every cylinder centre:
the same configuration-space rule, raster and 8-connectivity as the robot's route check
(:func:`barn_nav.maps.paths.has_route`, whose 8-neighbour edges between free nodes are all
clear segments), so the start has a finite route distance exactly when ``has_route`` holds
(tested). The generator accepts only maps that also pass BARN's stricter clearance rule
(:func:`barn_nav.maps.paths.has_inflated_route`), so every generated task has one. On this
raster the rule is a fixed stencil of blocked offsets (``BLOCK_OFFSETS``).

Distances are shortest paths over the 8-neighbour raster (steps of ``RES`` and
``RES * sqrt(2)``) from the nodes within ``GOAL_RADIUS`` of the goal, seeded with their
straight-line distance: with JAX by Bellman-Ford relaxation until nothing changes (a
``lax.while_loop`` of ``SWEEPS_PER_CHECK`` sweeps per check, data-parallel over the batch and
the raster), with numpy by Dijkstra (``scipy.sparse.csgraph``, about 15 ms a map); the two
agree to float32 rounding. Blocked cells take a value from their free neighbours but pass none on, so the field
is defined right up to the obstacles; cells that no free route reaches get ``UNREACHABLE``.
The result over-estimates the true (any-angle) route length by at most 8% (octile metric).
:func:`route_distance` reads the field at any position by bilinear interpolation (positions
outside the raster are clamped onto its border).

Written once for ``numpy`` and ``jax.numpy`` (argument ``xp``), like :mod:`barn_nav.sim.rules`.
"""

from __future__ import annotations

import math

import numpy as np

from barn_nav import geometry as G
from barn_nav.maps.paths import RASTER_STEP, cspace_half_width

#: raster spacing (m): the half lattice of the route check
RES: float = RASTER_STEP
#: raster origin in nodes relative to the field's cell (0, 0)
I0, J0 = -8, -70
#: raster size ``(H, W)``: x from -5.025 to 0.6 m, y from -0.075 to 13.8 m
RASTER_SHAPE: tuple[int, int] = (76, 186)
#: value of cells no route reaches (m); far above any BARN route (~10-20 m)
UNREACHABLE: float = 100.0
#: relaxation sweeps per convergence check (the loop runs until a whole block changes nothing)
SWEEPS_PER_CHECK: int = 8


def _block_offsets() -> tuple[tuple[int, int], ...]:
    """The route check's blocking rule (:func:`barn_nav.maps.paths.cspace_half_width`) as offsets."""
    rows = [(dj, cspace_half_width(dj)) for dj in range(-8, 9)]
    return tuple((di, dj) for dj, w in rows if w >= 0 for di in range(-w, w + 1))


#: raster offsets blocked around an occupied cell (centres closer than ``CSPACE_RADIUS``)
BLOCK_OFFSETS: tuple[tuple[int, int], ...] = _block_offsets()


def _fixed_occupancy() -> np.ndarray:
    """``[H, W]`` bool: the corridor cylinders on the raster."""
    occ = np.zeros(RASTER_SHAPE, bool)
    idx = np.rint((G.FIXED_CYLINDERS - [G.FIELD_X0, G.FIELD_Y0]) / RES).astype(int) - [I0, J0]
    occ[idx[:, 0], idx[:, 1]] = True
    return occ


def _goal_seed() -> np.ndarray:
    """``[H, W]`` float64: straight-line distance to the goal within ``GOAL_RADIUS``, else inf."""
    h, w = RASTER_SHAPE
    x = G.FIELD_X0 + RES * (np.arange(h) + I0)
    y = G.FIELD_Y0 + RES * (np.arange(w) + J0)
    d = np.hypot(x[:, None] - G.GOAL_XY[0], y[None, :] - G.GOAL_XY[1])
    return np.where(d < G.GOAL_RADIUS, d, np.inf)


FIXED_OCCUPANCY: np.ndarray = _fixed_occupancy()
GOAL_SEED: np.ndarray = _goal_seed()


def _shift(a, di: int, dj: int, fill, xp):
    """``out[:, i, j] = a[:, i + di, j + dj]`` (``fill`` outside) for ``[N, H, W]``, ``|di|, |dj| <= 1``."""
    h, w = a.shape[-2:]
    padded = xp.pad(a, ((0, 0), (1, 1), (1, 1)), constant_values=fill)
    return padded[:, 1 + di: 1 + di + h, 1 + dj: 1 + dj + w]


def free_cells(grids, xp):
    """Configuration-space free cells of tasks, ``grids [N, 30, 30] bool -> [N, H, W] bool``."""
    n = grids.shape[0]
    h, w = RASTER_SHAPE
    occ = xp.broadcast_to(xp.asarray(FIXED_OCCUPANCY), (n, h, w))
    spread = xp.zeros((n, 2 * G.GRID_SIZE - 1, 2 * G.GRID_SIZE - 1), bool)
    if xp is np:
        spread[:, ::2, ::2] = grids
    else:
        spread = spread.at[:, ::2, ::2].set(grids.astype(bool))
    span = 2 * G.GRID_SIZE - 1
    occ = occ | xp.pad(spread, ((0, 0), (-I0, h - span + I0), (-J0, w - span + J0)))
    reach = max(max(abs(di), abs(dj)) for di, dj in BLOCK_OFFSETS)
    padded = xp.pad(occ, ((0, 0), (reach, reach), (reach, reach)))
    blocked = xp.zeros((n, h, w), bool)
    for di, dj in BLOCK_OFFSETS:
        blocked = blocked | padded[:, reach + di: reach + di + h, reach + dj: reach + dj + w]
    return ~blocked


_ORTHOGONAL = ((-1, 0), (1, 0), (0, -1), (0, 1))
_DIAGONAL = ((-1, -1), (-1, 1), (1, -1), (1, 1))


def _relax(dist, sources, xp):
    """One Bellman-Ford sweep: every cell takes the best neighbour + step (``[N, H, W]``)."""
    best = dist
    for di, dj in _ORTHOGONAL:
        best = xp.minimum(best, _shift(sources, di, dj, xp.inf, xp) + RES)
    step = RES * math.sqrt(2.0)
    for di, dj in _DIAGONAL:
        best = xp.minimum(best, _shift(sources, di, dj, xp.inf, xp) + step)
    return best


def _dijkstra_field(free: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """Numpy/scipy twin of the relaxation: ``free [N, H, W]``, ``seed [H, W]`` -> distances (inf unreached)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    n, h, w = free.shape
    nodes = np.arange(n * h * w).reshape(n, h, w)
    flat_free = free.reshape(-1)

    def span(d, size):
        lo, hi = max(0, -d), size - max(0, d)
        return slice(lo, hi), slice(lo + d, hi + d)

    src, dst, weight = [], [], []
    for di, dj in _ORTHOGONAL + _DIAGONAL:  # edge u -> v: v takes a value from its free neighbour u
        (ui, vi), (uj, vj) = span(di, h), span(dj, w)
        u, v = nodes[:, ui, uj].reshape(-1), nodes[:, vi, vj].reshape(-1)
        keep = flat_free[u]
        src.append(u[keep])
        dst.append(v[keep])
        weight.append(np.full(int(keep.sum()), RES * math.hypot(di, dj)))
    source = n * h * w  # a virtual node joined to the goal nodes by their straight-line distance
    seeds = np.broadcast_to(seed, (n, h, w)).reshape(-1)
    goal = np.flatnonzero(np.isfinite(seeds) & flat_free)
    src.append(np.full(goal.size, source))
    dst.append(goal)
    weight.append(seeds[goal] + 1e-12)  # scipy drops explicit zero weights
    graph = coo_matrix((np.concatenate(weight), (np.concatenate(src), np.concatenate(dst))),
                       shape=(source + 1, source + 1)).tocsr()
    return dijkstra(graph, directed=True, indices=source)[:source].reshape(n, h, w)


def route_field(grids, xp):
    """Route distance to the goal (m) on the raster, ``grids [N, 30, 30] bool -> [N, H, W]``.

    Float64 with numpy (Dijkstra), float32 with JAX (jit-able relaxation in a
    ``lax.while_loop``, at most ``H * W`` sweeps, enough for any grid).
    """
    free = free_cells(grids, xp)
    if xp is np:
        dist = _dijkstra_field(free, GOAL_SEED)
        return np.where(np.isfinite(dist), dist, UNREACHABLE)
    seed = xp.broadcast_to(xp.asarray(GOAL_SEED, dtype=xp.float32), free.shape)
    dist = xp.where(free, seed, xp.inf)
    blocks = -(-(RASTER_SHAPE[0] * RASTER_SHAPE[1]) // SWEEPS_PER_CHECK)

    def block(d):
        for _ in range(SWEEPS_PER_CHECK):
            d = _relax(d, xp.where(free, d, xp.inf), xp)
        return d

    import jax

    def cond(carry):
        i, _, changed = carry
        return changed & (i < blocks)

    def body(carry):
        i, d, _ = carry
        new = block(d)
        return i + 1, new, xp.any(new != d)

    _, dist, _ = jax.lax.while_loop(cond, body, (xp.int32(0), dist, xp.asarray(True)))
    return xp.where(xp.isfinite(dist), dist, UNREACHABLE)


def route_distance(field, xy, xp, rows=None):
    """Route distance (m) at world positions ``xy [N, 2]`` in fields ``[N, H, W]`` -> ``[N]`` (bilinear).

    ``rows [N]`` (int): position ``n`` reads field ``rows[n]`` of ``field [R, H, W]`` instead of field ``n``.
    """
    h, w = RASTER_SHAPE
    fi = xp.clip((xy[:, 0] - G.FIELD_X0) / RES - I0, 0.0, h - 1.0)
    fj = xp.clip((xy[:, 1] - G.FIELD_Y0) / RES - J0, 0.0, w - 1.0)
    i0 = xp.clip(xp.floor(fi), 0, h - 2).astype(xp.int32)
    j0 = xp.clip(xp.floor(fj), 0, w - 2).astype(xp.int32)
    ti, tj = fi - i0, fj - j0
    flat = field.reshape(field.shape[0], h * w)

    def at(di, dj):
        index = (i0 + di) * w + (j0 + dj)
        if rows is not None:
            return flat[rows, index]
        return xp.take_along_axis(flat, index[:, None], axis=1)[:, 0]

    return ((1 - ti) * ((1 - tj) * at(0, 0) + tj * at(0, 1))
            + ti * ((1 - tj) * at(1, 0) + tj * at(1, 1)))
