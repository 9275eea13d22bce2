"""The shipped default set: reproducible bytes, BARN's route rule, stratified split, agreement with real BARN."""

import subprocess
import sys
from collections import deque
from pathlib import Path

import numpy as np
import pytest

from barn_nav.maps import TaskError
from barn_nav.maps.dataset import (
    COMPARED,
    DEFAULT_TASKSET_PATH,
    assign_split,
    build_default_taskset,
    compare_with_real,
    default_taskset,
    load_barn300,
    resolve_taskset,
    train_counts,
)
from barn_nav.maps.generator import cellular_automaton, generate_taskset, hollow, parameter_pairs
from barn_nav.maps.paths import ROUTE_INFLATION, has_inflated_route, has_route

BARN = Path(__file__).resolve().parents[2] / "shared" / "barn"


@pytest.fixture(scope="module")
def default():
    return default_taskset()


def test_rebuild_reproduces_shipped_file_byte_for_byte(tmp_path):
    out = build_default_taskset(seed=0).save(tmp_path / "rebuilt.npz")
    assert out.read_bytes() == DEFAULT_TASKSET_PATH.read_bytes()


def test_default_set_contents(default):
    assert len(default) == 300
    assert default.grids[:, [0, 29]].all() and has_route(default.grids).all()
    assert np.isfinite(default.path_length).all() and (default.path_length >= 10.0).all()
    assert np.isfinite(default.metrics).all()
    assert (np.diff(default.path_offsets) >= 2).all()
    assert resolve_taskset("default").names.tolist() == default.names.tolist()


def test_default_design_is_25_accepted_maps_per_pair(default):
    assert default.attrs["design"] == "per_pair" and default.attrs["seed"] == 0
    assert default.attrs["inflation"] == ROUTE_INFLATION == 2
    counts = np.array([(np.isclose(default.fill_prob, p) & (default.smooth_iters == s)).sum()
                       for p, s in parameter_pairs()])
    np.testing.assert_array_equal(counts, 25)
    assert has_inflated_route(default.grids).all()
    assert default.grids[:, 1:29].sum(axis=(1, 2)).max() <= 340  # fits the simulator's obstacle slots


def barn_flood_fill_route(grid: np.ndarray, inflation: int = 2) -> bool:
    """Statement of BARN's acceptance, one cell at a time: a cell is open when no obstacle lies
    in the ``2 inflation + 1`` square around it (beyond the wall rows: obstacles, beyond the open
    edges: none); flood-fill the open cells from the entry column over the four cardinal
    neighbours and see whether the fill reaches the exit column."""
    n, k = grid.shape[0], inflation
    outside = np.pad(np.pad(grid, ((k, k), (0, 0)), constant_values=True), ((0, 0), (k, k)))
    is_open = {(r, c): not outside[r : r + 2 * k + 1, c : c + 2 * k + 1].any() for r in range(n) for c in range(n)}
    seen = {(r, 0) for r in range(n) if is_open[r, 0]}
    queue = deque(seen)
    while queue:
        r, c = queue.popleft()
        for cell in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if is_open.get(cell, False) and cell not in seen:
                seen.add(cell)
                queue.append(cell)
    return any(c == n - 1 for _, c in seen)


def test_every_shipped_map_has_a_4_connected_route_2_cells_clear(default):
    """BARN's rule, checked cell by cell on every map of the shipped set (and on a diagonal
    squeeze, which it rejects)."""
    from test_paths import diagonal_squeeze

    assert not barn_flood_fill_route(diagonal_squeeze())
    assert all(barn_flood_fill_route(grid) for grid in default.grids)
    raw = cellular_automaton(np.random.default_rng(2), 40, 0.25, 3)
    np.testing.assert_array_equal([barn_flood_fill_route(g) for g in raw], has_inflated_route(raw))


def test_split_is_stratified_210_90(default):
    assert (default.split == 0).sum() == 210 and (default.split == 1).sum() == 90
    for p, s in parameter_pairs():
        sel = np.isclose(default.fill_prob, p) & (default.smooth_iters == s)
        assert (default.split[sel] == 0).sum() in (np.floor(0.7 * sel.sum()), np.ceil(0.7 * sel.sum()))
    assert len(default.subset("train")) == 210


@pytest.mark.parametrize("sizes, total", [
    ([25] * 12, 210),  # every share is 17.5: six pairs get 17, six get 18
    ([33, 33, 33, 32, 31, 31, 23, 26, 29, 10, 10, 9], 210),  # rounded shares add up to 209
    ([5, 5, 5], 11),  # 3.5 each -> 4 each = 12 against round_half_up(10.5) = 11: one gives back
    ([1, 1, 1, 1], 3),  # 0.7 each -> 1 each = 4, one pair gives one back
    ([3, 3], 4),  # 2.1 each -> 2 each
])
def test_train_counts_are_exact_and_within_one_of_share(sizes, total):
    sizes = np.array(sizes)
    counts = train_counts(sizes, np.random.default_rng(0))
    assert counts.sum() == total == np.floor(0.7 * sizes.sum() + 0.5)
    assert np.all(counts >= np.floor(0.7 * sizes)) and np.all(counts <= np.ceil(0.7 * sizes))
    again = train_counts(sizes, np.random.default_rng(0))
    np.testing.assert_array_equal(counts, again)


def test_split_depends_on_seed_only():
    ts = generate_taskset(seed=1, n_per_pair=5, with_metrics=False)
    a = assign_split(ts, seed=3).split.copy()
    b = assign_split(ts, seed=3).split.copy()
    c = assign_split(ts, seed=4).split.copy()
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert (a == 0).sum() == 42  # round(0.7 * 60)


def test_package_import_is_light():
    code = ("import sys, barn_nav.maps as m; "
            "assert callable(m.has_route) and callable(m.import_meshes) and callable(m.export_task); "
            "print(' '.join(k for k in ('trimesh', 'matplotlib', 'PIL') if k in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_load_barn300_rejects_garbage(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(TaskError, match="bad.npz"):
        load_barn300(bad)


def test_generated_set_agrees_with_real_barn(default):
    if not (BARN / "barn300.npz").is_file():
        pytest.skip(f"real BARN data not found at {BARN} (../shared/barn next to the checkout)")
    real = load_barn300(BARN / "barn300.npz")
    assert real.shape == (300, 30, 30) and real.sum(axis=(1, 2)).mean() == pytest.approx(167.1, abs=0.05)
    rows = compare_with_real(default, real)
    overall = rows[0]
    assert overall["group"] == "all" and len(rows) == 1 + 12
    for key, _ in COMPARED:  # cells, path length and the five difficulty metrics
        assert abs(overall[f"gen_{key}"] / overall[f"real_{key}"] - 1) < 0.05, key


def test_published_worlds_fix_the_acceptance_rule():
    """All 300 published worlds keep a 2-cell-inflated route, most lose a 3-cell one, and none
    holds an enclosed cylinder (what :func:`hollow` removes from generated grids)."""
    if not (BARN / "barn300.npz").is_file():
        pytest.skip(f"real BARN data not found at {BARN} (../shared/barn next to the checkout)")
    real = load_barn300(BARN / "barn300.npz")
    assert has_inflated_route(real, 2).all()
    assert has_inflated_route(real, 3).mean() < 0.35
    np.testing.assert_array_equal(hollow(real), real)
