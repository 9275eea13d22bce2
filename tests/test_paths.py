"""Routes: C-space raster, has_route / shortest_paths agreement, exact lengths, real worlds."""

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
        assert clearance(path, scene_cylinders(grid)) > CSPACE_RADIUS - 0.005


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
    (0.636 m): the gap's midpoint lies off the lattice, on the half-lattice raster."""
    grid = open_field()
    diagonal = np.arange(1, 29)
    grid[diagonal, diagonal] = True
    assert not has_route(grid)[0]
    grid[[13, 14], [13, 14]] = False
    assert has_route(grid)[0]
    assert np.isfinite(shortest_paths(grid)[0][0])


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


def test_small_batch_labelling_agrees_with_the_bit_parallel_fill():
    """has_route answers small batches by labelling and large ones by the bit fill: same answers."""
    from barn_nav.maps import paths
    from barn_nav.maps.generator import cellular_automaton

    rng = np.random.default_rng(3)
    grids = np.concatenate([cellular_automaton(rng, 40, p, 2) for p in (0.2, 0.3, 0.35)])
    big = paths.has_route(grids)  # 120 maps: the bit-parallel fill
    small = np.concatenate([paths.has_route(grids[i:i + 8]) for i in range(0, len(grids), 8)])
    assert big.any() and not big.all()
    np.testing.assert_array_equal(big, small)
