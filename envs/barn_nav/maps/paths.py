"""Routes from the start, through a task's obstacle field, to the goal.

Two route tests with two jobs; every map the generator accepts passes both.

* **The robot's route** (:func:`has_route`, :func:`shortest_paths`; the reward's route field
  :mod:`barn_nav.sim.route` uses the same raster and graph): can the robot's inscribed disk get
  from the start to the goal? This is what the simulator can drive, and what the decoder G
  (:class:`gcl.vae.TaskDecoder`) and the importers ask of a task.
* **BARN's clearance** (:func:`has_inflated_route`): does the map keep a lattice route
  ``ROUTE_INFLATION`` (2) cells clear of every obstacle, 4-connected, as BARN's generator asks
  of its worlds? This is the generator's acceptance rule (:func:`barn_nav.maps.generator.acceptable`)
  and is stricter: for ``inflation >= 1`` a map that passes it has the robot's route (below;
  tested in ``tests/test_paths.py``).

**The robot's C-space.** The robot is a disk in configuration space: its centre must stay
farther than ``CSPACE_RADIUS`` (inscribed half-width + cylinder radius, 0.29 m) from every
cylinder centre, field and corridor (``FIXED_CYLINDERS``) alike. The corridor's walls and the
field's wall rows form one closed channel, so every route leaves the corridor upwards, crosses
the field between the wall lines and exits above it, where nothing blocks the way to the goal.
One raster serves both functions, so they always agree:

* **Raster.** C-space is sampled on the half lattice, nodes every
  ``RASTER_STEP = CELL / 2 = 0.075 m`` at ``x = FIELD_X0 + 0.075 i``
  (``i = 0 .. 58``) and ``y = FIELD_Y0 + 0.075 j``. A node is free when its
  distance to every cylinder centre exceeds ``CSPACE_RADIUS``. The half lattice
  holds the midpoint of every pair of lattice cells, which is where a gap
  between two cylinders is widest; every passable lattice gap (centre distance
  > 0.58 m, e.g. 4 cells straight, 3 diagonal, or a 4 x 1 knight step) keeps a
  free node there.
* **8-connected, and exact.** Free nodes are joined to their 8 neighbours, and every such edge
  is itself a clear segment: cylinder centres sit on raster nodes, so a disk can come closer to
  an edge's inside than to both its ends only at the midpoint of a diagonal edge, for a centre
  at offset ``(k, 1 - k)``; for the 0.29 m radius those centres block an end as well (closest
  clearance of an edge between free nodes: 0.30 m, tested). So a diagonal step between two
  blocked nodes is a real passage for the disk, not a squeeze: the 3-diagonal-cell gap
  (0.636 m between centres) has free nodes that touch only diagonally, and 4-connectivity
  would wrongly close it.
* :func:`has_route`: connected components of the free raster between a corridor row below
  the field and the first row above it that no field cylinder reaches; a map is routable when
  one component touches both. One labelling of the whole batch (about 35 us a map), or a
  bit-parallel fill for batches of over 1024 maps.
* :func:`shortest_paths`: Dijkstra on the same graph (one block-diagonal sparse
  graph for the whole batch), from the start node to a virtual goal node joined
  to every node of the exit row by its straight-line distance to ``GOAL_XY``;
  then string pulling against the exact cylinder disks (each vertex is joined
  to the farthest later vertex whose segment keeps the clearance), repeated on
  the densified result, which removes the raster's 8-direction bias. Lengths
  are within about 0.5% of the true Euclidean shortest path (measured in
  ``tests/test_paths.py`` against closed-form routes; see ``docs/maps.md``).

**BARN's clearance** is a different question on a different graph: the occupancy lattice
dilated by ``2 k + 1`` square cells, whose free cells BARN's generator joins to their four
cardinal neighbours only (its flood fill, ``JackalMap._getRegion``; its A* never steps between
two diagonal walls). On that lattice a diagonal step between two free cells whose shared
neighbours are both inflated passes within 2.5 cells of an obstacle, not 3: the squeeze the
rule exists to reject. A 4-connected route keeps ``k + 1`` cells (Chebyshev) along every step,
which for ``k >= 1`` (0.30 m or more) is clear of every C-space disk; lattice cell centres and
the midpoints of cardinal steps are raster nodes, and the legs down to the corridor and up
past the field keep the same clearance, so such a route is a route of the raster.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from barn_nav.geometry import (
    CELL,
    CSPACE_RADIUS,
    FIELD_X0,
    FIELD_Y0,
    FIXED_CYLINDERS,
    GOAL_XY,
    GRID_SIZE,
    START_XY,
    scene_cylinders,
)
from barn_nav.maps.taskset import validate_grids

#: spacing of the C-space raster (metres): the half lattice
RASTER_STEP: float = CELL / 2
#: raster nodes across the field, wall line to wall line (x)
RASTER_WIDTH: int = 2 * GRID_SIZE - 1


@dataclasses.dataclass(frozen=True)
class PathConfig:
    """Tunables of :func:`shortest_paths`.

    Attributes:
        smoothing_passes: string-pulling passes (the first on raster nodes, the
            others on the previous result densified every ``densify_step``).
        densify_step: spacing (metres) of the points a later pass may pick as vertices.
        block: candidate vertices tested per visibility query.
        chunk: maps per Dijkstra call (bounds memory).
    """

    smoothing_passes: int = 3
    densify_step: float = 0.02
    block: int = 32
    chunk: int = 64


def _row_index(y: float) -> float:
    return (y - FIELD_Y0) / RASTER_STEP


#: raster row of the start (y = 3.0 m); the start lies on the raster
START_ROW: int = int(round(_row_index(START_XY[1])))
START_COL: int = int(round((START_XY[0] - FIELD_X0) / RASTER_STEP))
#: last corridor row that no field cylinder reaches (y = 4.875 m)
ENTRY_ROW: int = int(np.ceil(_row_index(FIELD_Y0 - CSPACE_RADIUS))) - 1
#: first row above the field that no field cylinder reaches (y = 9.825 m)
EXIT_ROW: int = int(np.floor(_row_index(FIELD_Y0 + CELL * (GRID_SIZE - 1) + CSPACE_RADIUS))) + 1
assert np.isclose(FIELD_Y0 + RASTER_STEP * START_ROW, START_XY[1])
assert np.isclose(FIELD_X0 + RASTER_STEP * START_COL, START_XY[0])


_U64 = np.uint64
_RASTER_MASK = _U64((1 << RASTER_WIDTH) - 1)


def cspace_half_width(dj: int) -> int:
    """Largest raster offset ``|di|`` at which a cylinder ``dj`` raster rows away blocks a node."""
    w = -1
    while ((w + 1) ** 2 + dj * dj) * RASTER_STEP**2 <= CSPACE_RADIUS**2:
        w += 1
    return w


_REACH = max(dj for dj in range(8) if cspace_half_width(dj) >= 0)  # rows a cylinder reaches: 3
_SPREAD = np.zeros(1 << 15, dtype=np.uint64)  # 15-bit r mask -> bits at raster columns 2 r
for _bit in range(15):
    _SPREAD[(np.arange(1 << 15) >> _bit) & 1 == 1] |= _U64(1 << (2 * _bit))


def _scene_columns(grids: np.ndarray, c_lo: int, c_hi: int) -> np.ndarray:
    """Cylinders of lattice columns ``c_lo .. c_hi`` (incl. the corridor) as raster-column bits.

    Returns ``[N, c_hi - c_lo + 1]`` uint64 where bit ``2 r`` is set when lattice cell ``(r, c)``
    holds a cylinder. Columns below the field (``c < 0``) hold the corridor's wall cylinders
    (``FIXED_CYLINDERS``), those above it are empty.
    """
    n = grids.shape[0]
    occ = np.zeros((n, c_hi - c_lo + 1, GRID_SIZE), dtype=bool)  # [N, c, r]
    lo, hi = max(c_lo, 0), min(c_hi, GRID_SIZE - 1)
    if lo <= hi:
        occ[:, lo - c_lo : hi - c_lo + 1, :] = grids[:, :, lo : hi + 1].transpose(0, 2, 1)
    fixed_r = np.rint((FIXED_CYLINDERS[:, 0] - FIELD_X0) / CELL).astype(int)
    fixed_c = np.rint((FIXED_CYLINDERS[:, 1] - FIELD_Y0) / CELL).astype(int)
    keep = (fixed_c >= c_lo) & (fixed_c <= c_hi)
    occ[:, fixed_c[keep] - c_lo, fixed_r[keep]] = True
    weights = (1 << np.arange(GRID_SIZE, dtype=np.int64))
    bits = (occ.astype(np.int64) * weights).sum(-1)  # [N, c] r-bitmask
    return _SPREAD[bits & 0x7FFF] | (_SPREAD[bits >> 15] << _U64(30))


def _shift(x: np.ndarray, d: int) -> np.ndarray:
    return x << _U64(d) if d >= 0 else x >> _U64(-d)


def cspace_bits(grids: np.ndarray, row_lo: int, row_hi: int) -> np.ndarray:
    """Free C-space raster rows as bit masks, ``[N, row_hi - row_lo + 1]`` uint64.

    Bit ``i`` of entry ``[n, k]`` is set when the node ``x = FIELD_X0 + 0.075 i``,
    ``y = FIELD_Y0 + 0.075 (row_lo + k)`` (metres) is farther than ``CSPACE_RADIUS`` from every
    cylinder centre of task ``n``.
    """
    grids = validate_grids(grids)
    c_lo, c_hi = (row_lo - _REACH) // 2, -(-(row_hi + _REACH) // 2)
    cols = _scene_columns(grids, c_lo, c_hi)
    dilated = {}
    for dj in range(-_REACH, _REACH + 1):
        w = cspace_half_width(dj)
        acc = np.zeros_like(cols)
        for di in range(-w, w + 1):
            acc |= _shift(cols, di)
        dilated[dj] = acc
    rows = np.arange(row_lo, row_hi + 1)
    blocked = np.zeros((grids.shape[0], len(rows)), dtype=np.uint64)
    for dj, acc in dilated.items():
        src = rows - dj  # raster row of the cylinders: must be even (2 c)
        even = src % 2 == 0
        blocked[:, even] |= acc[:, src[even] // 2 - c_lo]
    return ~blocked & _RASTER_MASK


def cspace_free(grids: np.ndarray, row_lo: int, row_hi: int) -> np.ndarray:
    """Free C-space raster nodes, ``[N, 59, row_hi - row_lo + 1]`` bool (see :func:`cspace_bits`)."""
    bits = cspace_bits(grids, row_lo, row_hi)
    flat = np.unpackbits(bits.astype("<u8").view(np.uint8).reshape(*bits.shape, 8), axis=-1, bitorder="little")
    return flat[..., :RASTER_WIDTH].astype(bool).transpose(0, 2, 1)


def _fill_row(seed: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Grow ``seed`` bits to the whole runs of set bits of ``free`` that contain them (both ways)."""
    x = seed & free
    for direction in (1, -1):
        gate, step = free, 1
        while step < 64:
            x |= _shift(x, direction * step) & gate
            gate = gate & _shift(gate, direction * step)
            step *= 2
    return x


#: batches up to this size are labelled (one 8-connected labelling of the whole batch, about 35 us a
#: map); larger ones take the bit-parallel fill, whose Python row sweeps cost about 20 ms whatever the
#: batch plus about 20 us a map (2-core CPU, 2026-12-24: 50 maps 1.9 vs 20.8 ms, 750 maps 25 vs 35 ms,
#: 6000 maps 224 vs 143 ms)
_LABEL_BATCH = 1024

#: 8-connected within a raster ``[59, rows]``, never across the maps of a batch ``[N, 59, rows]``
_WITHIN_MAP_8 = np.zeros((3, 3, 3), dtype=bool)
_WITHIN_MAP_8[1] = True


def _first_to_last(labels: np.ndarray, count: int) -> np.ndarray:
    """Per map of a labelled batch ``[N, A, B]`` (``count`` components, 0 = background): whether some
    component holds both a cell of the first column ``[:, :, 0]`` and a cell of the last ``[:, :, -1]``, ``[N]``."""
    touches_first = np.zeros(count + 1, dtype=bool)
    touches_first[labels[:, :, 0].ravel()] = True
    touches_first[0] = False
    return touches_first[labels[:, :, -1]].any(axis=1)


def _has_route_labelled(grids: np.ndarray) -> np.ndarray:
    """:func:`has_route` by 8-connected labelling of the batch's free rasters (same answer): a map is
    routable when some component holds both a node of the entry row and a node of the exit row."""
    from scipy import ndimage

    free = cspace_free(grids, ENTRY_ROW, EXIT_ROW)  # [N, 59, rows]
    return _first_to_last(*ndimage.label(free, structure=_WITHIN_MAP_8))


def has_route(grids: np.ndarray, chunk: int = 16384) -> np.ndarray:
    """The robot's route: whether its inscribed disk gets from start to goal, ``[N]`` bool.

    What the simulator can drive (the C-space raster of the module docstring, whose 8-connected
    edges are all clear segments); BARN's stricter clearance rule is :func:`has_inflated_route`.
    Up to ``_LABEL_BATCH`` maps, one connected-component labelling of the batch's free rasters;
    beyond, a bit-parallel flood fill (8-connected) of the free raster, one uint64 per raster row,
    from the corridor row ``ENTRY_ROW`` to the exit row ``EXIT_ROW``, sweeping up and down until no
    reached set changes (the faster of the two at each size; same answers).

    Args:
        grids: ``[N, 30, 30]`` (or one ``[30, 30]``) occupancy.
        chunk: maps processed together (bounds memory).
    """
    grids = validate_grids(grids)
    if grids.shape[0] <= _LABEL_BATCH:
        return _has_route_labelled(grids)
    out = np.zeros(grids.shape[0], dtype=bool)
    for lo in range(0, grids.shape[0], chunk):
        free = cspace_bits(grids[lo : lo + chunk], ENTRY_ROW, EXIT_ROW)
        reach = np.zeros_like(free)
        reach[:, 0] = free[:, 0]
        n_rows = free.shape[1]
        changed = True
        while changed:
            before = reach.copy()
            for order in (range(1, n_rows), range(n_rows - 2, -1, -1)):
                for k in order:
                    prev = reach[:, k - 1] if order.step == 1 else reach[:, k + 1]
                    seed = prev | (prev << _U64(1)) | (prev >> _U64(1)) | reach[:, k]
                    reach[:, k] = _fill_row(seed, free[:, k])
            changed = bool((reach != before).any())
        out[lo : lo + chunk] = reach[:, -1] != 0
    return out


#: BARN's route clearance: lattice cells a generated map's route keeps from every obstacle
ROUTE_INFLATION: int = 2


def has_inflated_route(grids: np.ndarray, inflation: int = ROUTE_INFLATION) -> np.ndarray:
    """BARN's acceptance rule: a 4-connected lattice route ``inflation`` cells clear, ``[N]`` bool.

    The occupancy lattice is dilated by a ``(2 inflation + 1)``-cell square (cells beyond the
    wall rows count as filled, beyond the open edges as empty); a task passes when one
    **4-connected** component of the free cells (cardinal neighbours only, as BARN's flood fill)
    touches both the entry column ``c = 0`` and the exit column ``c = 29``. Every point of the
    route, between cells too, is then at least ``inflation + 1`` cells (Chebyshev) from every
    cylinder centre: 0.45 m for the default 2, against the robot's 0.408 m circumscribed radius
    plus a cylinder's radius, so the robot passes in any heading. An 8-connected component
    would also join free cells that touch only at a corner between two inflated cells, where
    the clearance drops to 2.5 cells (0.375 m).

    All 300 published worlds pass this rule and only 27% pass it with ``inflation=3``
    (``docs/maps.md``). For ``inflation >= 1`` it implies :func:`has_route` (module docstring);
    ``inflation=0`` tests the bare lattice.

    Args:
        grids: ``[N, 30, 30]`` (or one ``[30, 30]``) occupancy.
        inflation: clearance in lattice cells (>= 0).
    """
    from scipy import ndimage

    grids = validate_grids(grids)
    if inflation < 0:
        raise ValueError(f"inflation must be >= 0, got {inflation}")
    k = int(inflation)
    padded = np.pad(grids, ((0, 0), (k, k), (0, 0)), constant_values=True)
    padded = np.pad(padded, ((0, 0), (0, 0), (k, k)), constant_values=False)
    if k:
        padded = ndimage.binary_dilation(padded, np.ones((1, 2 * k + 1, 2 * k + 1), dtype=bool))
    free = ~padded[:, k : k + GRID_SIZE, k : k + GRID_SIZE]
    cardinal = np.zeros((3, 3, 3), dtype=bool)
    cardinal[1] = ndimage.generate_binary_structure(2, 1)  # 4-connected within a map, never across maps
    return _first_to_last(*ndimage.label(free, structure=cardinal))  # entry column c = 0, exit c = 29


# ---------------------------------------------------------------- shortest paths
def _node_xy(i: np.ndarray, k: np.ndarray) -> np.ndarray:
    return np.stack([FIELD_X0 + RASTER_STEP * i, FIELD_Y0 + RASTER_STEP * (START_ROW + k)], axis=-1)


def _raster_paths(free: np.ndarray) -> list[np.ndarray | None]:
    """Dijkstra over a batch of free rasters ``[B, 59, K]`` -> per map node path ``[n, 2]`` xy or None."""
    b, width, rows = free.shape
    per_map = width * rows
    goal = b * per_map + np.arange(b)  # one virtual goal node per map
    ids = np.arange(b * per_map).reshape(b, width, rows)
    src, dst, wgt = [], [], []
    for di, dk in ((1, 0), (0, 1), (1, 1), (1, -1)):
        tail = (slice(None), slice(0, width - di), slice(max(0, -dk), rows - max(0, dk)))
        head = (slice(None), slice(di, width), slice(max(0, dk), rows - max(0, -dk)))
        ok = free[tail] & free[head]
        ia, ic = ids[tail][ok], ids[head][ok]
        src.append(ia)
        dst.append(ic)
        wgt.append(np.full(ia.shape, RASTER_STEP * np.hypot(di, dk)))
    exit_nodes = free[:, :, -1]
    m_idx, i_idx = np.nonzero(exit_nodes)
    exit_xy = _node_xy(i_idx, np.full_like(i_idx, rows - 1))
    src.append(ids[m_idx, i_idx, rows - 1])
    dst.append(goal[m_idx])
    wgt.append(np.hypot(exit_xy[:, 0] - GOAL_XY[0], exit_xy[:, 1] - GOAL_XY[1]))
    n_nodes = b * per_map + b
    graph = coo_matrix(
        (np.concatenate(wgt), (np.concatenate(src), np.concatenate(dst))), shape=(n_nodes, n_nodes)
    ).tocsr()
    starts = ids[:, START_COL, 0]
    dist, pred, _ = dijkstra(graph, directed=False, indices=starts, min_only=True, return_predecessors=True)
    out: list[np.ndarray | None] = []
    for m in range(b):
        if not np.isfinite(dist[goal[m]]) or not free[m, START_COL, 0]:
            out.append(None)
            continue
        node, chain = pred[goal[m]], []
        while node >= 0:
            chain.append(node)
            node = pred[node]
        local = np.array(chain[::-1]) - m * per_map
        xy = _node_xy(local // rows, local % rows)
        out.append(np.concatenate([xy, np.array([GOAL_XY])]))
    return out


def _segments_clear(a: np.ndarray, b: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Whether segments ``a -> b[k]`` keep more than ``CSPACE_RADIUS`` from every centre, ``[K]``."""
    d = b - a  # [K, 2]
    rel = centres[None, :, :] - a[None, None, :]  # [1, M, 2]
    dd = np.maximum((d * d).sum(-1), 1e-18)[:, None]
    t = np.clip((rel * d[:, None, :]).sum(-1) / dd, 0.0, 1.0)  # [K, M]
    closest = a + t[..., None] * d[:, None, :]
    gap2 = ((closest - centres[None]) ** 2).sum(-1)
    return (gap2 > CSPACE_RADIUS**2).all(axis=1)


def _pull(points: np.ndarray, centres: np.ndarray, block: int) -> np.ndarray:
    """Greedy string pulling of a clear polyline ``[n, 2]``.

    From each kept vertex, walk forward (``block`` candidates at a time) while the straight
    segment to the candidate stays clear; keep the last clear candidate and repeat from it.
    Only the cylinders inside the candidates' bounding box (grown by the clearance) are tested.
    """
    keep = [0]
    anchor, last = 0, len(points) - 1
    while anchor < last:
        best, start = anchor + 1, anchor + 1
        while start <= last:
            cand = points[start : start + block]
            lo = np.minimum(cand.min(0), points[anchor]) - CSPACE_RADIUS
            hi = np.maximum(cand.max(0), points[anchor]) + CSPACE_RADIUS
            near = centres[((centres >= lo) & (centres <= hi)).all(axis=1)]
            clear = _segments_clear(points[anchor], cand, near)
            if clear.all():
                best, start = start + len(cand) - 1, start + block
                continue
            first_blocked = int(np.argmin(clear))
            best = max(best, start + first_blocked - 1)
            break
        keep.append(best)
        anchor = best
    return points[keep]


def _densify(points: np.ndarray, step: float) -> np.ndarray:
    seg = np.diff(points, axis=0)
    n = np.maximum(np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / step).astype(int), 1)
    parts = [points[i] + np.linspace(0.0, 1.0, n[i], endpoint=False)[:, None] * seg[i] for i in range(len(seg))]
    return np.concatenate(parts + [points[-1:]])


def path_length(path_xy: np.ndarray) -> float:
    """Length (metres) of a polyline ``[n, 2]``."""
    seg = np.diff(np.asarray(path_xy, dtype=np.float64), axis=0)
    return float(np.hypot(seg[:, 0], seg[:, 1]).sum())


def shortest_paths(grids: np.ndarray, config: PathConfig = PathConfig()) -> tuple[np.ndarray, list[np.ndarray]]:
    """Shortest collision-free routes start -> field -> goal.

    Args:
        grids: ``[N, 30, 30]`` (or one ``[30, 30]``) occupancy.
        config: smoothing and batching tunables.

    Returns:
        ``(lengths, paths)``: ``lengths [N]`` float64 metres (``inf`` without a route) and one
        world ``(x, y)`` polyline ``[n_i, 2]`` per task from ``START_XY`` to ``GOAL_XY``
        (``[0, 2]`` without a route). A route exists exactly where :func:`has_route` says so.
    """
    grids = validate_grids(grids)
    n = grids.shape[0]
    lengths = np.full(n, np.inf)
    paths: list[np.ndarray] = [np.zeros((0, 2))] * n
    for lo in range(0, n, config.chunk):
        batch = grids[lo : lo + config.chunk]
        raster = _raster_paths(cspace_free(batch, START_ROW, EXIT_ROW))
        for m, nodes in enumerate(raster):
            if nodes is None:
                continue
            centres = scene_cylinders(batch[m])
            path = _pull(nodes, centres, config.block)
            for _ in range(config.smoothing_passes - 1):
                path = _pull(_densify(path, config.densify_step), centres, config.block)
            paths[lo + m] = path
            lengths[lo + m] = path_length(path)
    return lengths, paths
