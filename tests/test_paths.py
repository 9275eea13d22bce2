"""Routes: C-space raster, has_route / shortest_paths agreement, exact lengths, BARN's clearance rule, real worlds."""

from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from barn_nav.geometry import CSPACE_RADIUS, FIELD_X0, FIELD_Y0, GOAL_XY, START_XY, open_field, scene_cylinders
from barn_nav.maps.generator import cellular_automaton
from barn_nav.maps.paths import (
    ENTRY_ROW,
    EXIT_ROW,
    RASTER_STEP,
    START_ROW,
    cspace_free,
    has_inflated_route,
    has_route,
    path_length,
    shortest_paths,
)

BARN = Path(__file__).resolve().parents[2] / "shared" / "barn"


def clearance(path: np.ndarray, centres: np.ndarray) -> float:
    """Smallest distance from the polyline (densely sampled) to any centre."""
    t = np.linspace(0, 1, 50)[:, None]
    pts = np.concatenate([a + t * (b - a) for a, b in zip(path[:-1], path[1:])])
    return float(np.sqrt(((pts[:, None] - centres[None]) ** 2).sum(-1)).min())


@pytest.fixture(scope="module")
def random_grids() -> np.ndarray:
    rng = np.random.default_rng(7)
    return np.concatenate([cellular_automaton(rng, 60, p, s) for p in (0.2, 0.3, 0.35) for s in (2, 4)])


def test_cspace_raster_matches_brute_force(random_grids):
    free = cspace_free(random_grids[:12], START_ROW, EXIT_ROW)
    x = FIELD_X0 + RASTER_STEP * np.arange(59)
    y = FIELD_Y0 + RASTER_STEP * np.arange(START_ROW, EXIT_ROW + 1)
    xx, yy = np.meshgrid(x, y, indexing="ij")
    for grid, f in zip(random_grids[:12], free):
        c = scene_cylinders(grid)
        d2 = ((xx[..., None] - c[:, 0]) ** 2 + (yy[..., None] - c[:, 1]) ** 2).min(-1)
        np.testing.assert_array_equal(f, d2 > CSPACE_RADIUS**2)


def test_has_route_matches_component_labelling(random_grids):
    free = cspace_free(random_grids, ENTRY_ROW, EXIT_ROW)
    structure = np.zeros((3, 3, 3), bool)
    structure[1] = True
    labels, n = ndimage.label(free, structure=structure)
    entry = np.zeros(n + 1, bool)
    entry[labels[:, :, 0]] = True
    entry[0] = False
    expected = entry[labels[:, :, -1]].any(axis=1)
    assert 0.1 < expected.mean() < 0.9  # the sample has both kinds
    np.testing.assert_array_equal(has_route(random_grids), expected)


def test_has_route_and_shortest_paths_agree(random_grids):
    routable = has_route(random_grids)
    lengths, paths = shortest_paths(random_grids)
    np.testing.assert_array_equal(np.isfinite(lengths), routable)
    for grid, length, path in zip(random_grids, lengths, paths):
        if not np.isfinite(length):
            assert path.shape == (0, 2)
            continue
        np.testing.assert_allclose(path[0], START_XY)
        np.testing.assert_allclose(path[-1], GOAL_XY)
        assert length == pytest.approx(path_length(path))
        assert clearance(path, scene_cylinders(grid)) > CSPACE_RADIUS  # raster edges are clear segments


def test_empty_field_is_the_straight_line():
    lengths, paths = shortest_paths(open_field())
    assert lengths[0] == pytest.approx(10.0, abs=1e-9)
    assert len(paths[0]) == 2


def test_single_cylinder_detour_matches_closed_form():
    grid = open_field()
    grid[14, 15] = True  # centre (-2.325, 7.425), 0.075 m left of the straight line
    centre = np.array([FIELD_X0 + 0.15 * 14, FIELD_Y0 + 0.15 * 15])
    s, g, rad = np.array(START_XY) - centre, np.array(GOAL_XY) - centre, CSPACE_RADIUS
    d1, d2 = np.hypot(*s), np.hypot(*g)
    wrap = np.arctan2(g[1], g[0]) - np.arctan2(s[1], s[0])  # passing on the +x side
    exact = np.sqrt(d1**2 - rad**2) + np.sqrt(d2**2 - rad**2) + rad * (wrap - np.arccos(rad / d1) - np.arccos(rad / d2))
    length = shortest_paths(grid)[0][0]
    assert exact < length < exact * 1.001


@pytest.mark.parametrize("gap, passable", [(2, False), (3, True)])
def test_gap_width(gap, passable):
    """A wall across the field with one gap of ``gap`` empty cells: 3 cells (0.6 m between
    centres > 2 x 0.29 m) let the robot through, 2 cells (0.45 m) do not."""
    grid = open_field()
    grid[:, 15] = True
    grid[12 : 12 + gap, 15] = False
    assert has_route(grid)[0] == passable
    assert np.isfinite(shortest_paths(grid)[0][0]) == passable


def test_diagonal_gap_is_passable():
    """A diagonal wall (r = c) with cylinders (12, 12) and (15, 15) 3 diagonal cells apart
    (0.636 m): the gap's midpoint lies off the lattice, on the half-lattice raster, and its free
    nodes touch only diagonally, so the robot's route needs the 8-connected raster."""
    grid = open_field()
    diagonal = np.arange(1, 29)
    grid[diagonal, diagonal] = True
    assert not has_route(grid)[0]
    grid[[13, 14], [13, 14]] = False
    assert has_route(grid)[0]
    assert np.isfinite(shortest_paths(grid)[0][0])
    free = cspace_free(grid[None], ENTRY_ROW, EXIT_ROW)[0]
    labels, _ = ndimage.label(free)  # 4-connected
    assert not np.intersect1d(labels[:, 0][labels[:, 0] > 0], labels[:, -1]).size


def test_raster_edges_between_free_nodes_are_clear_segments(random_grids):
    """Every 8-neighbour edge of the C-space raster between two free nodes keeps more than
    ``CSPACE_RADIUS`` from every cylinder centre over its whole length (the closest is 0.30 m)."""
    x = FIELD_X0 + RASTER_STEP * np.arange(59)
    y = FIELD_Y0 + RASTER_STEP * np.arange(START_ROW, EXIT_ROW + 1)
    closest = np.inf
    for grid, free in zip(random_grids[::6], cspace_free(random_grids[::6], START_ROW, EXIT_ROW)):
        centres = scene_cylinders(grid)
        for di, dk in ((1, 0), (0, 1), (1, 1), (1, -1)):
            tail = free[: 59 - di, max(0, -dk) : free.shape[1] - max(0, dk)]
            head = free[di:, max(0, dk) : free.shape[1] - max(0, -dk)]
            i, k = np.nonzero(tail & head)
            k = k + max(0, -dk)
            a, d = np.stack([x[i], y[k]], 1), np.array([di, dk]) * RASTER_STEP
            t = np.clip(((centres[None] - a[:, None]) @ d) / (d @ d), 0.0, 1.0)  # [E, M]
            gap = np.hypot(*np.moveaxis(a[:, None] + t[..., None] * d - centres[None], -1, 0))
            closest = min(closest, float(gap.min()))
    assert CSPACE_RADIUS < closest == pytest.approx(0.30)


def diagonal_squeeze() -> np.ndarray:
    """A wall of cylinders along the anti-diagonal ``r + c = 29``, its gap cells r = 13..16 left
    out. Inflated by 2 cells, the only free cells on either side of the gap that touch are
    (14, 14) and (15, 15), diagonally: both cells they share, (14, 15) and (15, 14), are
    inflated by the wall cylinders (12, 17) and (17, 12)."""
    grid = open_field()
    rows = np.array([r for r in range(1, 29) if not 13 <= r <= 16])
    grid[rows, 29 - rows] = True
    return grid


def test_diagonal_squeeze_between_inflated_cells_is_rejected():
    """BARN's flood fill joins the inflated map's free cells over the four cardinal neighbours
    only: a map whose only passage is a corner between two inflated cells has no route 2 cells
    clear, although the 8-connected inflated lattice and the robot's C-space both pass it."""
    from barn_nav.maps.generator import acceptable

    grid = diagonal_squeeze()
    assert not has_inflated_route(grid)[0] and not acceptable(grid[None])[0]
    assert has_route(grid)[0]  # the gap is 1.06 m wide: the robot gets through head-on
    inflated = ndimage.binary_dilation(np.pad(grid, ((2, 2), (0, 0)), constant_values=True),
                                       np.ones((5, 5), bool))[2:-2]
    labels, _ = ndimage.label(~inflated, structure=np.ones((3, 3), bool))  # 8-connected: passes
    assert np.intersect1d(labels[:, 0][labels[:, 0] > 0], labels[:, -1]).size
    assert not inflated[14, 14] and not inflated[15, 15] and inflated[14, 15] and inflated[15, 14]
    grid[12, 17] = False  # frees (14, 15): a cardinal passage
    assert has_inflated_route(grid)[0]


@pytest.mark.parametrize("inflation", [1, 2])
def test_inflated_route_implies_the_robots_route(inflation):
    """A 4-connected route ``inflation`` cells clear is a route of the C-space raster (the
    generator's acceptance never hands the simulator a map it cannot drive)."""
    rng = np.random.default_rng(11)
    grids = np.concatenate([cellular_automaton(rng, 400, p, s) for p in (0.20, 0.25, 0.30) for s in (1, 3)])
    inflated = has_inflated_route(grids, inflation)
    routable = has_route(grids)
    assert 0.05 < inflated.mean() < routable.mean() < 1.0
    assert routable[inflated].all()


def test_bad_input_raises():
    from barn_nav.maps import TaskError

    with pytest.raises(TaskError):
        has_route(np.zeros((2, 30, 29), bool))
    with pytest.raises(TaskError):
        shortest_paths(np.full((30, 30), 2))


def test_every_real_world_is_routable():
    if not (BARN / "barn300.npz").is_file():
        pytest.skip(f"real BARN data not found at {BARN} (../shared/barn next to the checkout)")
    from barn_nav.maps.dataset import load_barn300

    grids = load_barn300(BARN / "barn300.npz")
    assert has_route(grids).all()


def test_batch_labelling_agrees_with_the_bit_parallel_fill(monkeypatch):
    """has_route labels batches up to paths._LABEL_BATCH maps and fills larger ones bit-parallel: same
    answers, and a labelled batch answers each map as that map alone."""
    from barn_nav.maps import paths
    from barn_nav.maps.generator import cellular_automaton

    rng = np.random.default_rng(3)
    grids = np.concatenate([cellular_automaton(rng, 40, p, 2) for p in (0.2, 0.3, 0.35)])
    labelled = paths.has_route(grids)  # 120 maps: labelled
    alone = np.concatenate([paths.has_route(grids[i:i + 1]) for i in range(len(grids))])
    monkeypatch.setattr(paths, "_LABEL_BATCH", 8)
    filled = paths.has_route(grids)  # the bit-parallel fill
    assert labelled.any() and not labelled.all()
    np.testing.assert_array_equal(labelled, filled)
    np.testing.assert_array_equal(labelled, alone)
