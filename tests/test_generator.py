"""The cellular-automaton generator: walls, smoothing rule, determinism, rejection."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from barn_nav.maps import TaskError
from barn_nav.maps.generator import (
    SmoothingRule,
    acceptable,
    acceptance_rates,
    bench_maps,
    cellular_automaton,
    draw_equal_rounds,
    generate_grids,
    generate_taskset,
    hollow,
    neighbour_counts,
    parameter_pairs,
    smooth,
)
from barn_nav.maps.paths import has_inflated_route, has_route

pairs = st.sampled_from(parameter_pairs())
seeds = st.integers(0, 2**32 - 1)


def reference_smooth(grid: np.ndarray, rule=SmoothingRule()) -> np.ndarray:
    """Cell-by-cell statement of the rule (beyond the wall rows: filled; beyond c edges: empty)."""
    n = grid.shape[0]
    out = grid.copy()
    for r in range(n):
        for c in range(n):
            count = 0
            for i in range(r - 1, r + 2):
                for j in range(c - 1, c + 2):
                    if (i, j) == (r, c):
                        continue
                    if i < 0 or i >= n:
                        count += 1
                    elif 0 <= j < n:
                        count += int(grid[i, j])
            if count >= rule.fill_at:
                out[r, c] = True
            elif count <= rule.clear_at:
                out[r, c] = False
    out[[0, n - 1], :] = True
    return out


@settings(max_examples=25, deadline=None)
@given(seed=seeds, p=st.floats(0.0, 0.6))
def test_smooth_matches_cellwise_rule(seed, p):
    grid = np.random.default_rng(seed).random((30, 30)) < p
    grid[[0, 29]] = True
    np.testing.assert_array_equal(smooth(grid[None])[0], reference_smooth(grid))


def test_smoothing_hand_cases():
    grid = np.zeros((30, 30), bool)
    grid[[0, 29]] = True
    grid[10, 10] = True  # isolated: 0 neighbours -> cleared
    grid[20, 19:22] = grid[21, 19] = grid[21, 21] = True  # (21, 20) has 5 filled neighbours -> filled
    grid[5, 5] = grid[5, 6] = True  # (5, 5) and (5, 6) have 1 neighbour each -> cleared
    grid[15, 15:17] = grid[16, 15] = True  # each has 2 neighbours -> kept
    out = smooth(grid[None])[0]
    assert not out[10, 10] and out[21, 20]
    assert not out[5, 5] and not out[5, 6]
    assert out[15, 15] and out[15, 16] and out[16, 15]
    assert out[[0, 29]].all()
    # next to a wall row: 3 wall neighbours + 2 more filled -> filled
    counts = neighbour_counts(grid[None])[0]
    assert counts[1, 10] == 3 and counts[28, 10] == 3
    # corner (0, 0): beyond the wall row counts filled (3, corner included), (0, 1) is wall (1),
    # beyond the open edge counts empty, row 1 is empty here
    assert counts[0, 0] == 4


@settings(max_examples=10, deadline=None)
@given(seed=seeds, pair=pairs, n=st.integers(0, 12))
def test_generated_grids_are_valid_and_routable(seed, pair, n):
    grids = generate_grids(np.random.default_rng(seed), n, *pair)
    assert grids.shape == (n, 30, 30) and grids.dtype == np.bool_
    assert grids[:, [0, 29], :].all()
    assert has_route(grids).all()


@settings(max_examples=10, deadline=None)
@given(seed=seeds, pair=pairs)
def test_generation_is_deterministic(seed, pair):
    a = generate_grids(np.random.default_rng(seed), 7, *pair)
    b = generate_grids(np.random.default_rng(seed), 7, *pair)
    np.testing.assert_array_equal(a, b)


def test_rejection_removes_unroutable_draws():
    rng = np.random.default_rng(3)
    raw = cellular_automaton(rng, 400, 0.30, 2)
    assert 0.0 < has_route(raw).mean() < 0.6  # dense maps are often blocked
    assert has_route(generate_grids(np.random.default_rng(3), 40, 0.30, 2)).all()


def test_occupancy_grows_with_fill_probability():
    rng = np.random.default_rng(0)
    means = [cellular_automaton(rng, 300, p, 3).sum(axis=(1, 2)).mean() for p in (0.15, 0.20, 0.25, 0.30)]
    assert np.all(np.diff(means) > 20)


def test_edge_columns_are_sparser_like_real_barn():
    grids = cellular_automaton(np.random.default_rng(1), 2000, 0.20, 3)
    interior = grids[:, 1:29]
    edge, middle = interior[:, :, [0, 29]].mean(), interior[:, :, 5:25].mean()
    assert 0.35 < edge / middle < 0.65


def test_per_pair_taskset_layout_and_determinism():
    ts = generate_taskset(seed=5, n_per_pair=2, with_metrics=False, design="per_pair")
    assert len(ts) == 24 and ts.names[0] == "gen_p0.15_s2_0000" and ts.names[1] == "gen_p0.15_s2_0001"
    np.testing.assert_allclose(ts.fill_prob[::2], np.repeat([0.15, 0.20, 0.25, 0.30], 3))
    np.testing.assert_array_equal(ts.smooth_iters[::2], np.tile([2, 3, 4], 4))
    again = generate_taskset(seed=5, n_per_pair=2, with_metrics=False, design="per_pair")
    np.testing.assert_array_equal(ts.grids, again.grids)
    other = generate_taskset(seed=6, n_per_pair=2, with_metrics=False, design="per_pair")
    assert not np.array_equal(ts.grids, other.grids)


def test_equal_draws_does_not_depend_on_block_size():
    a = draw_equal_rounds(7, 50)
    b = draw_equal_rounds(7, 50, block=3)
    np.testing.assert_array_equal(a.grids, b.grids)
    np.testing.assert_array_equal(a.pair, b.pair)
    assert a.rounds == b.rounds


def test_equal_draws_keeps_the_first_routable_maps_in_round_order():
    # the robot's C-space rule alone (inflation 0), under which every p = 0.15 draw is routable
    small, large = draw_equal_rounds(2, 90, inflation=0), draw_equal_rounds(2, 180, inflation=0)
    assert has_route(large.grids).all() and np.all(np.diff(large.pair) >= 0)
    for j in range(12):  # the smaller set is a per-pair prefix of the larger one
        head = small.grids[small.pair == j]
        np.testing.assert_array_equal(head, large.grids[large.pair == j][: len(head)])
    counts = np.bincount(large.pair, minlength=12)
    assert counts.sum() == 180 and counts.max() <= large.rounds
    assert counts[:3].min() >= large.rounds - 1  # p = 0.15 is always routable: one map per round
    assert counts[9:].sum() < counts[:3].sum() / 2  # p = 0.30 is mostly rejected


def test_equal_draws_counts_follow_acceptance_rates():
    drawn = draw_equal_rounds(0, 1200)
    expected = acceptance_rates(seed=1, n=400) * drawn.rounds
    counts = np.bincount(drawn.pair, minlength=12)
    assert np.all(np.abs(counts - expected) < 4 * np.sqrt(expected + 1))


def test_equal_draws_taskset_names_and_size():
    ts = generate_taskset(seed=5, n_per_pair=2, with_metrics=False, design="equal_draws")
    assert len(ts) == 24 and ts.attrs["design"] == "equal_draws" and ts.attrs["n_maps"] == 24
    assert ts.names[0] == "gen_p0.15_s2_0000" and ts.names[1] == "gen_p0.15_s2_0001"
    assert len(generate_taskset(seed=5, n_maps=13, with_metrics=False, design="equal_draws")) == 13
    assert has_route(ts.grids).all()


def test_bad_design_raises():
    with pytest.raises(TaskError, match="unknown design"):
        generate_taskset(design="uniform", with_metrics=False)
    with pytest.raises(TaskError, match="n_per_pair"):
        generate_taskset(design="per_pair", n_maps=10, with_metrics=False)
    with pytest.raises(TaskError, match="unknown design"):
        bench_maps(10, design="uniform")


@pytest.mark.parametrize("design", ["equal_draws", "per_pair"])
def test_bench_maps_reports_rates(design):
    result = bench_maps(120, design=design)
    assert result["maps"] == 120 and result["seconds"] > 0
    # equal draws: about 2.5 draws per map; per pair: the p = 0.30 pairs need hundreds each
    assert (1.0 <= result["draws_per_map"] < 5.0) if design == "equal_draws" else (result["draws_per_map"] > 20)


def _wall_with_gap(width: int) -> np.ndarray:
    """A grid whose column c = 15 is filled except ``width`` cells in the middle of the field."""
    grid = np.zeros((30, 30), dtype=bool)
    grid[[0, 29]] = True
    grid[:, 15] = True
    lo = 15 - width // 2
    grid[lo : lo + width, 15] = False
    return grid


def test_inflated_route_needs_five_free_cells_where_the_robot_needs_three():
    grids = np.stack([_wall_with_gap(w) for w in (2, 3, 4, 5)])
    # C-space route (0.29 m from centres): a gap of 3 cells is 0.6 m between centres
    np.testing.assert_array_equal(has_route(grids), [False, True, True, True])
    # 2-cell inflation: a route cell 3 cells (0.45 m) from every centre needs 5 free cells
    np.testing.assert_array_equal(has_inflated_route(grids, 2), [False, False, False, True])
    np.testing.assert_array_equal(has_inflated_route(grids, 1), [False, True, True, True])
    np.testing.assert_array_equal(has_inflated_route(grids, 0), [True, True, True, True])
    with pytest.raises(ValueError, match="inflation"):
        has_inflated_route(grids, -1)


def test_acceptance_is_the_inflated_route_and_the_cspace_route():
    raw = cellular_automaton(np.random.default_rng(4), 600, 0.25, 3)
    ok = acceptable(raw)
    np.testing.assert_array_equal(ok, has_inflated_route(raw) & has_route(raw))
    assert 0 < ok.mean() < has_route(raw).mean()  # stricter than the robot's C-space alone
    np.testing.assert_array_equal(acceptable(raw, inflation=0), has_route(raw))
    assert has_inflated_route(generate_grids(np.random.default_rng(4), 5, 0.30, 2)).all()


def test_hollow_drops_only_enclosed_cells():
    grid = np.zeros((1, 30, 30), dtype=bool)
    grid[:, [0, 29]] = True
    grid[:, 10:13, 10:13] = True  # a 3 x 3 block: only its centre is enclosed
    out = hollow(grid)
    assert out.sum() == grid.sum() - 1 and not out[0, 11, 11]
    np.testing.assert_array_equal(out[:, [0, 29]], grid[:, [0, 29]])  # wall rows stay


@pytest.mark.parametrize("args", [(-1, 0.2, 3), (3, 1.0, 3), (3, -0.1, 3), (3, 0.2, -1)])
def test_bad_parameters_raise(args):
    with pytest.raises(TaskError):
        generate_grids(np.random.default_rng(0), *args)


def test_impossible_density_gives_up():
    with pytest.raises(TaskError, match="were accepted"):
        generate_grids(np.random.default_rng(0), 5, 0.9, 1, max_draws=4)
