"""BARN's five difficulty metrics on hand-made grids and paths."""

import numpy as np
import pytest

from barn_nav.geometry import CELL, GOAL_XY, START_XY, open_field
from barn_nav.maps import METRIC_NAMES, TaskError
from barn_nav.maps.generator import generate_grids
from barn_nav.maps.metrics import batch_difficulty_metrics, difficulty_metrics, metric_maps, path_cells
from barn_nav.maps.paths import shortest_paths

STRAIGHT = np.array([START_XY, GOAL_XY])


def test_straight_path_cells():
    cells = path_cells(STRAIGHT)
    # x = -2.25 is halfway between r = 14 and r = 15; rint rounds half to even -> r = 14
    np.testing.assert_array_equal(cells[:, 1], np.arange(30))
    assert set(cells[:, 0]) == {14}


def test_empty_field_metric_values():
    m = difficulty_metrics(open_field(), STRAIGHT)
    assert m.shape == (len(METRIC_NAMES),)
    assert m[0] == pytest.approx(14 * CELL)  # cell r = 14 is 14 cells from wall row 0
    maps = metric_maps(open_field())
    assert maps[2, 14, 15] == 0  # no obstacle within 3 cells: no switches
    assert maps[3, 14, 15] == pytest.approx(27 * CELL)  # free cells r = 1..28 besides itself
    assert m[4] == pytest.approx(1.0)


def test_hand_case_at_one_cell():
    """Cell (14, 15) with one cylinder two cells ahead at (14, 17), walls at r = 0 and 29."""
    grid = open_field()
    grid[14, 17] = True
    closest, visibility, dispersion, characteristic = metric_maps(grid)[:, 14, 15]
    assert closest == pytest.approx(2 * CELL)
    # free cells per ray, the cell included: +r 15, -r 14, +c 2, -c 16; diagonals 15, 15, 14, 14
    expected = ((15 + 14 + 2 + 16) * CELL + (15 + 15 + 14 + 14) * CELL * np.sqrt(2)) / 8
    assert visibility == pytest.approx(expected)
    assert dispersion == 2  # one of 16 rays blocked within 3 cells: two switches
    # spans without the cell: along r 27, along c 15 + 1, diagonals 27 x sqrt(2)
    assert characteristic == pytest.approx(16 * CELL)


def test_occupied_cells_are_zero():
    grid = open_field()
    maps = metric_maps(grid)
    assert (maps[:, 0] == 0).all() and (maps[:, 29] == 0).all()


def test_tortuosity_of_a_detour():
    path = np.array([START_XY, (-1.25, 8.0), GOAL_XY])
    expected = (np.hypot(1.0, 5.0) * 2) / 10.0
    assert difficulty_metrics(open_field(), path)[4] == pytest.approx(expected)


def test_no_route_gives_nan():
    assert np.isnan(difficulty_metrics(open_field(), np.zeros((0, 2)))).all()


def test_harder_maps_score_harder():
    rng = np.random.default_rng(0)
    easy = generate_grids(rng, 20, 0.15, 3)
    hard = generate_grids(rng, 20, 0.30, 3)
    m_easy = batch_difficulty_metrics(easy, shortest_paths(easy)[1]).mean(0)
    m_hard = batch_difficulty_metrics(hard, shortest_paths(hard)[1]).mean(0)
    assert m_hard[0] < m_easy[0]  # closer obstacles
    assert m_hard[1] < m_easy[1]  # less visibility
    assert m_hard[3] < m_easy[3]  # narrower passages
    assert m_hard[4] > m_easy[4]  # more winding


def test_bad_input():
    with pytest.raises(TaskError):
        difficulty_metrics(np.zeros((29, 30), bool), STRAIGHT)
    with pytest.raises(TaskError):
        batch_difficulty_metrics(np.zeros((2, 30, 30), bool), [STRAIGHT])
