"""Route distance field: matches the planner's shortest paths, numpy == JAX, and drives the reward."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from barn_nav import geometry as G
from barn_nav.maps.dataset import default_taskset
from barn_nav.maps.paths import cspace_free, has_route
from barn_nav.sim import make_backend, route
from barn_nav.sim.config import RewardConfig, SettingError


def gated_wall() -> np.ndarray:
    """A wall across the field at y = 6.675 m with one opening at x = -3.825 .. -3.675 m (left)."""
    grid = G.open_field()
    grid[:, 10] = True
    grid[3:7, 10] = False  # cells r = 3..6 free; the robot's centre fits through r = 4, 5
    return grid


def test_free_cells_are_the_route_checks_cspace():
    grids = default_taskset().grids[:12]
    lo, hi = -40, 80  # raster rows (y = FIELD_Y0 + 0.075 row): corridor, field and above
    want = cspace_free(grids, lo, hi)  # [N, 59, rows], x = FIELD_X0 + 0.075 i between the wall lines
    got = route.free_cells(grids, np)[:, -route.I0: -route.I0 + 59, lo - route.J0: hi - route.J0 + 1]
    np.testing.assert_array_equal(got, want)


def test_route_from_start_matches_the_planner_on_real_maps():
    tasks = default_taskset()
    pick = np.arange(0, len(tasks), 10)
    field = route.route_field(tasks.grids[pick], np)
    start = np.tile(np.array([G.START_XY]), (len(pick), 1))
    ratio = route.route_distance(field, start, np) / tasks.path_length[pick]
    # 8-neighbour distances over-estimate the any-angle shortest path by at most ~8%
    assert np.all(ratio > 0.99) and np.all(ratio < 1.08), ratio


def test_start_is_reachable_exactly_when_has_route_says_so():
    """The route field and the robot's route check are one notion of "has a route": on dense
    automaton maps (some blocked) the start's route distance is finite exactly where
    ``has_route`` holds, and every map the generator accepts has one."""
    from barn_nav.maps.generator import acceptable, cellular_automaton

    rng = np.random.default_rng(5)
    grids = np.concatenate([cellular_automaton(rng, 12, p, 2) for p in (0.20, 0.30)])
    routable, accepted = has_route(grids), acceptable(grids)
    assert 0 < accepted.sum() < routable.sum() < len(grids)
    field = route.route_field(grids, np)
    start = np.tile(np.array([G.START_XY]), (len(grids), 1))
    reached = route.route_distance(field, start, np) < route.UNREACHABLE
    np.testing.assert_array_equal(reached, routable)
    assert reached[accepted].all()


def test_open_field_route_is_the_straight_line():
    field = route.route_field(G.open_field()[None], np)
    points = np.array([[-2.25, 3.0], [-2.25, 8.0], [-1.0, 10.0]])
    euclid = np.hypot(points[:, 0] - G.GOAL_XY[0], points[:, 1] - G.GOAL_XY[1])
    got = route.route_distance(np.repeat(field, 3, 0), points, np)
    np.testing.assert_allclose(got, euclid, rtol=0.09)
    assert np.all(got >= euclid - 1e-9)


def test_numpy_and_jax_fields_agree():
    grids = np.stack([G.open_field(), gated_wall(), default_taskset().grids[7]])
    field_np = route.route_field(grids, np)
    field_jax = np.asarray(jax.jit(lambda g: route.route_field(g, jnp))(jnp.asarray(grids)))
    assert field_jax.dtype == np.float32
    np.testing.assert_allclose(field_jax, field_np, atol=1e-4)
    xy = np.array([[-2.25, 3.0], [-3.0, 6.0], [-0.3, 12.0]])
    np.testing.assert_allclose(np.asarray(route.route_distance(jnp.asarray(field_jax), jnp.asarray(xy), jnp)),
                               route.route_distance(field_np, xy, np), atol=1e-4)


def test_route_leads_sideways_to_the_opening():
    grid = gated_wall()
    assert has_route(grid[None])[0]
    field = route.route_field(grid[None], np)
    centre, toward_gap, away = np.array([[-2.25, 6.0], [-3.0, 6.0], [-1.5, 6.0]])
    d = route.route_distance(np.repeat(field, 3, 0), np.stack([centre, toward_gap, away]), np)
    assert d[1] < d[0] < d[2]
    # the straight line says the opposite of "toward the gap is better"
    euclid = np.hypot(np.array([centre[0], toward_gap[0]]) - G.GOAL_XY[0], 6.0 - G.GOAL_XY[1])
    assert euclid[1] > euclid[0]


def test_unreachable_cells_get_the_cap():
    grid = G.open_field()
    grid[:, 10] = True  # no opening: nothing below the wall reaches the goal
    field = route.route_field(grid[None], np)
    assert route.route_distance(field, np.array([G.START_XY]), np)[0] == pytest.approx(route.UNREACHABLE)


@pytest.mark.parametrize("backend", ["mujoco", "mjx"])
def test_reward_pays_the_route_distance_covered(backend):
    grids = torch.from_numpy(np.stack([gated_wall(), gated_wall()]))
    rewards = {}
    for kind in ("route", "euclidean"):
        b = make_backend(backend, 2, reward=RewardConfig(progress_distance=kind), device="cpu")
        b.reset(torch.ones(2, dtype=torch.bool), grids)
        # env 0 turns left (toward the opening, +x is the robot's right at yaw pi/2), env 1 right
        action = torch.tensor([[1.0, 3.0], [1.0, -3.0]])
        total = torch.zeros(2)
        for _ in range(4):
            total += b.step(action)["reward"]
        rewards[kind] = total
    assert rewards["route"][0] > rewards["route"][1]  # the route pays for heading to the opening
    assert abs(float(rewards["euclidean"][0] - rewards["euclidean"][1])) < 0.02  # the straight line is blind


def test_bad_progress_distance_is_rejected():
    with pytest.raises(SettingError, match="progress_distance"):
        RewardConfig(progress_distance="manhattan")
    with pytest.raises(SettingError, match="progress_distance"):
        RewardConfig.from_dict({"progress_distance": "geodesic"})


def test_mjx_route_cache_gives_the_computed_fields():
    from barn_nav.sim.mjx_backend import MjxBackend

    pool = torch.from_numpy(default_taskset().grids[:3])
    cached = MjxBackend(4, device="cpu")
    assert cached.route_cache is not None
    reference = MjxBackend(4, device="cpu")
    reference.route_cache = None  # always computes
    everyone = torch.ones(4, dtype=torch.bool)
    first = pool[[0, 1, 2, 0]]
    for backend in (cached, reference):
        backend.reset(everyone, first)
    assert int(cached.route_cache.count) == 3  # env 3 repeats task 0: kept once
    # every row known now: the fields come from the cache, and match a fresh computation
    again = pool[[2, 0, 1, 1]]
    for backend in (cached, reference):
        backend.reset(everyone, again)
    assert int(cached.route_cache.count) == 3
    np.testing.assert_array_equal(np.asarray(cached.state.route_field), np.asarray(reference.state.route_field))
    action = torch.tensor([[1.0, 0.5]] * 4)
    torch.testing.assert_close(cached.step(action)["reward"], reference.step(action)["reward"])
    # a partial reset with one new task mixes cached and computed rows
    new = pool[[0, 0, 0, 0]].clone()
    new[2, 10, 12] = ~new[2, 10, 12]
    mask = torch.tensor([False, False, True, False])
    for backend in (cached, reference):
        backend.reset(mask, new)
    assert int(cached.route_cache.count) == 4
    np.testing.assert_array_equal(np.asarray(cached.state.route_field), np.asarray(reference.state.route_field))


def test_mujoco_route_cache_starting_over_keeps_the_rows_it_held(monkeypatch):
    from barn_nav.sim import mujoco_backend

    monkeypatch.setattr(mujoco_backend, "ROUTE_CACHE_TASKS", 2)
    pool = torch.from_numpy(default_taskset().grids[:3])
    backend = make_backend("mujoco", 2, device="cpu")
    reference = route.route_field(pool.numpy(), np)
    everyone = torch.ones(2, dtype=torch.bool)
    backend.reset(everyone, pool[[0, 1]])  # the cache holds tasks 0 and 1 (the first reset's empty grid went)
    # task 0 is cached, task 2 is new: the cache is full and starts over, task 0's field still comes back
    backend.reset(everyone, pool[[0, 2]])
    np.testing.assert_array_equal(backend.route_field, reference[[0, 2]])
    assert len(backend._route_cache) == 1


def test_route_cache_starts_over_when_full():
    import jax.numpy as jnp

    from barn_nav.sim.mjx_backend import new_route_cache, route_cache_insert, route_cache_keys, route_cache_lookup

    cache = new_route_cache(2, (1, 1))
    grids = np.zeros((3, 30, 30), bool)
    grids[1, 0, 0] = grids[2, 0, 1] = True
    grids = jnp.asarray(grids)
    fields = jnp.arange(3.0).reshape(3, 1, 1)
    # rows 0 and 1 are new; row 1 twice in one insertion is kept once
    rows = jnp.asarray([0, 1, 1])
    cache = route_cache_insert(cache, route_cache_keys(cache, grids[rows]), grids[rows], fields[rows],
                               jnp.asarray([True, True, True]))
    _, slot, hit = route_cache_lookup(cache, grids)
    assert int(cache.count) == 2 and hit.tolist() == [True, True, False] and slot[:2].tolist() == [0, 1]
    cache = route_cache_insert(cache, route_cache_keys(cache, grids[2:]), grids[2:], fields[2:], jnp.asarray([True]))
    _, slot, hit = route_cache_lookup(cache, grids)
    assert int(cache.count) == 1 and hit.tolist() == [False, False, True]
    assert float(cache.fields[slot[2], 0, 0]) == 2.0
    # a held key with a different grid behind it (a hash collision) is not a hit
    forged = cache._replace(keys=cache.keys.at[0].set(route_cache_keys(cache, grids[1:2])[0]),
                            grids=cache.grids.at[0].set(grids[0]))
    assert route_cache_lookup(forged, grids[1:2])[2].tolist() == [False]


def test_mjx_reset_picks_rows_on_the_device_in_both_bucket_sizes():
    """Above 64 envs a reset of few envs uses the small bucket and a mass reset the whole batch;
    both give the state of a backend that computes every field (the first mass reset computes each
    of its 5 tasks once for its 80 rows)."""
    from barn_nav.sim.mjx_backend import MjxBackend

    n = 80
    pool = torch.from_numpy(default_taskset().grids[:5])
    cached = MjxBackend(n, device="cpu")
    reference = MjxBackend(n, device="cpu")
    reference.route_cache = None
    assert cached.bucket == 64
    action = torch.tensor([[1.0, 0.3]]).repeat(n, 1)
    resets = [(torch.ones(n, dtype=torch.bool), pool[torch.arange(n) % 5]),  # 80 > 64: the whole batch
              (torch.arange(n) % 20 == 3, pool[(torch.arange(n) + 1) % 5]),  # 4 envs: the small bucket
              (torch.arange(n) >= 10, pool[torch.arange(n) % 3])]  # 70 envs: the whole batch again
    for mask, grids in resets:
        outs = [backend.reset(mask, grids) for backend in (cached, reference)]
        for key in outs[1]:
            torch.testing.assert_close(outs[0][key], outs[1][key], msg=key)
        for a, b in zip(cached.state, reference.state):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        torch.testing.assert_close(cached.step(action)["reward"], reference.step(action)["reward"])
    assert int(cached.route_cache.count) == 5


def test_missing_fields_gives_each_new_task_its_field_in_passes():
    """The fields of the rows a reset lacks, in passes of ``chunk`` tasks: rows sharing a task take its
    one field, known rows keep theirs, and a hash shared by two different grids computes both."""
    from barn_nav.sim.mjx_backend import MjxBackend, new_route_cache, route_cache_keys

    core = MjxBackend(4, device="cpu").core
    tasks = default_taskset().grids[:4]
    rows = [0, 1, 0, 2, 3, 1, 2, 0]  # tasks 0, 1, 2 repeated; row 4 (task 3) is known
    grids = jnp.asarray(tasks[rows])
    missing = jnp.asarray([True, True, True, True, False, True, True, False])  # row 7 (task 0) is known too
    known = jnp.full((len(rows), *route.RASTER_SHAPE), -1.0)
    keys = route_cache_keys(new_route_cache(1, (1, 1)), grids)
    keys = keys.at[3].set(keys[1])  # task 2 at row 3 under task 1's hash: told apart by its grid
    fields = jax.jit(core.missing_fields, static_argnames="chunk")(known, keys, grids, missing, chunk=2)
    expected = np.asarray(route.route_field(jnp.asarray(tasks), jnp))[rows]
    got = np.asarray(fields)
    for i, m in enumerate(np.asarray(missing)):
        np.testing.assert_array_equal(got[i], expected[i] if m else -1.0, err_msg=f"row {i}")

