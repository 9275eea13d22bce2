"""The two simulation backends agree (mjx on CPU JAX vs the MuJoCo C engine), and checkpoint exactly."""

from __future__ import annotations

import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from barn_nav import geometry as G
from barn_nav.maps import TaskError
from barn_nav.sim import make_backend
from barn_nav.mjcf import compile_slot_scene
from barn_nav.sim.config import DeviceError, RewardConfig, SettingError, SimConfig
from barn_nav.sim.lidar import ray_circle_ranges, ray_circle_ranges_np
from barn_nav.sim.mjx_backend import MjxBackend, MjxSim
from barn_nav.sim.mujoco_backend import MujocoBackend

N = 4
STEPS = 50


def hand_made_tasks() -> torch.Tensor:
    """0: open field (drive straight to the goal); 1: a full barrier row at y = 5.925 (collide);
    2: random clutter with a clear lane; 3: staggered posts."""
    open_field = G.open_field()
    barrier = G.open_field()
    barrier[:, 5] = True
    clutter = G.open_field() | (np.random.default_rng(0).random((30, 30)) < 0.12)
    clutter[10:20, :] = False
    clutter[list(G.WALL_ROWS)] = True
    posts = G.open_field()
    posts[2:28:5, 3::6] = True
    return torch.as_tensor(np.stack([open_field, barrier, clutter, posts]))


def default_tasks() -> torch.Tensor | None:
    if importlib.util.find_spec("barn_nav.maps.dataset") is None:
        return None
    from barn_nav.maps.dataset import default_taskset

    return torch.as_tensor(default_taskset().grids[:N])


@pytest.fixture(scope="module")
def backends():
    return MjxBackend(N, device="cpu"), MujocoBackend(N)


def straight_then_random(seed: int) -> torch.Tensor:
    """Actions ``[STEPS, N, 2]``: envs 0/1 drive straight at full speed; 2/3 wander."""
    rng = np.random.default_rng(seed)
    actions = np.zeros((STEPS, N, 2), np.float32)
    actions[:, :2] = (2.0, 0.0)
    actions[:, 2:] = rng.uniform((-0.5, -1.5), (2.0, 1.5), (STEPS, 2, 2))
    return torch.as_tensor(actions)


def yaw_gap(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.remainder(a - b + torch.pi, 2 * torch.pi) - torch.pi


def run_both(backends, grids, actions):
    jx, mj = backends
    mask = torch.ones(N, dtype=torch.bool)
    outs = [(jx.reset(mask, grids), mj.reset(mask, grids))]
    for action in actions:
        outs.append((jx.step(action), mj.step(action)))
    return outs


def tangent_gap(pose: torch.Tensor, grid: torch.Tensor, beam: int) -> float:
    """How close (m) beam ``beam`` at ``pose`` passes to grazing any cylinder of ``grid``."""
    pose = pose.double().numpy()
    sim = SimConfig()
    heading = pose[2] + sim.beam_angles()[beam]
    ox, oy, _ = sim.laser_offset
    origin = pose[:2] + [ox * np.cos(pose[2]) - oy * np.sin(pose[2]), ox * np.sin(pose[2]) + oy * np.cos(pose[2])]
    rel = G.scene_cylinders(grid.numpy()) - origin
    perp = rel[:, 0] * np.sin(heading) - rel[:, 1] * np.cos(heading)
    return float(np.abs(np.abs(perp) - G.CYLINDER_RADIUS).min())


def assert_parity(outs, grids):
    first_done = {}
    for t, (a, b) in enumerate(outs):
        assert set(a) == set(b)
        for key in a:
            assert a[key].shape == b[key].shape and a[key].dtype == b[key].dtype, key
        for flag in ("collision", "success", "terminated", "truncated"):
            assert torch.equal(a[flag], b[flag]), (t, flag, a[flag], b[flag])
        torch.testing.assert_close(a["step_count"], b["step_count"])
        live = ~torch.tensor([i in first_done for i in range(N)])
        xy_gap = (a["pose"][:, :2] - b["pose"][:, :2]).abs().max(-1).values
        assert (xy_gap[live] < 1e-2).all(), (t, xy_gap)
        assert (yaw_gap(a["pose"][:, 2], b["pose"][:, 2]).abs()[live] < 1e-3).all()
        off = ((a["lidar"] - b["lidar"]).abs() >= 1e-3) & live[:, None]
        for i, j in torch.nonzero(off).tolist():  # float32 vs float64 may disagree only at a tangent
            assert tangent_gap(b["pose"][i], grids[i], j) < 1e-5, (t, i, j, a["lidar"][i, j], b["lidar"][i, j])
        assert off.sum() <= 2, (t, off.sum())
        torch.testing.assert_close(a["reward"][live], b["reward"][live], atol=1e-4, rtol=0)
        torch.testing.assert_close(a["progress"][live], b["progress"][live], atol=1e-5, rtol=0)
        torch.testing.assert_close(a["path_length"][live], b["path_length"][live], atol=1e-4, rtol=0)
        for i in torch.nonzero(a["terminated"]).flatten().tolist():
            first_done.setdefault(i, t)
    return first_done


def test_parity_hand_made_tasks(backends):
    outs = run_both(backends, hand_made_tasks(), straight_then_random(0))
    done = assert_parity(outs, hand_made_tasks())
    last_a, _ = outs[-1]
    # the designed episodes: env 0 reaches the goal, env 1 hits the barrier
    success_step = next(t for t, (a, _) in enumerate(outs) if a["success"][0])
    collision_step = next(t for t, (a, _) in enumerate(outs) if a["collision"][1])
    assert done[0] == success_step and done[1] == collision_step
    assert 25 <= success_step <= 40 and 5 <= collision_step <= 20
    a, b = outs[success_step]
    assert a["reward"][0] > 10 and a["goal"][0, 0] < G.GOAL_RADIUS
    a, b = outs[collision_step]
    assert a["reward"][1] < -9
    # a finished episode stays where it ended: its step count stops at its last step
    assert last_a["step_count"].tolist() == [done.get(i, STEPS) for i in range(N)]


def test_parity_default_tasks(backends):
    grids = default_tasks()
    if grids is None:
        pytest.skip("barn_nav.maps.dataset.default_taskset is not available yet")
    assert_parity(run_both(backends, grids, straight_then_random(1)), grids)


def test_mujoco_lidar_equals_the_rangefinder_sensors_reading_for_reading(backends):
    _, mj = backends
    grids = default_tasks() if default_tasks() is not None else hand_made_tasks()
    mj.reset(torch.ones(N, dtype=torch.bool), grids)
    rng = np.random.default_rng(0)
    max_range = mj.sim.max_range
    for _ in range(5):  # poses in the corridor and across the field, any heading
        mj.pose[:] = np.column_stack([rng.uniform(-4.3, -0.2, N), rng.uniform(1.0, 11.0, N), rng.uniform(-np.pi, np.pi, N)])
        for i in range(N):
            mj._scan(i)
            sensor = mj.sensor_ranges(i)
            np.testing.assert_array_equal(mj.lidar[i], np.where(sensor < 0, max_range, np.minimum(sensor, max_range)))
            assert (sensor >= 0).sum() > 100  # the field and walls are in sight
            # and both are the exact 2D ray-circle ranges (float64 twin of the mjx lidar)
            pose, sim = mj.pose[i], mj.sim
            ox, oy, _ = sim.laser_offset
            c, s_ = np.cos(pose[2]), np.sin(pose[2])
            origin = pose[None, :2] + [[ox * c - oy * s_, ox * s_ + oy * c]]
            exact = ray_circle_ranges_np(origin, pose[None, 2], G.scene_cylinders(grids[i].numpy()),
                                               sim.beam_angles(), G.CYLINDER_RADIUS, max_range)[0]
            assert np.abs(mj.lidar[i] - exact).max() < 1e-6


def test_partial_reset_keeps_other_envs(backends):
    for backend in backends:
        grids = hand_made_tasks()
        backend.reset(torch.ones(N, dtype=torch.bool), grids)
        for _ in range(3):
            before = backend.step(torch.full((N, 2), 1.0))
        mask = torch.tensor([False, True, False, False])
        out = backend.reset(mask, grids.flip(0))
        assert out["step_count"].tolist() == [3, 0, 3, 3]
        torch.testing.assert_close(out["pose"][1], torch.tensor([*G.START_XY, G.START_YAW]))
        torch.testing.assert_close(out["pose"][[0, 2, 3]], before["pose"][[0, 2, 3]])
        assert torch.equal(backend.get_state()["grids"][1], grids.flip(0)[1])
        assert torch.equal(backend.get_state()["grids"][0], grids[0])


@pytest.mark.parametrize("which", [0, 1])
def test_checkpoint_resume_is_bit_identical(backends, which):
    backend = backends[which]
    backend.reset(torch.ones(N, dtype=torch.bool), hand_made_tasks())
    actions = straight_then_random(2)
    for action in actions[:5]:
        backend.step(action)
    saved = backend.get_state()
    first = [backend.step(action) for action in actions[5:10]]
    backend.reset(torch.ones(N, dtype=torch.bool), hand_made_tasks().flip(0))  # scramble
    backend.set_state(saved)
    second = [backend.step(action) for action in actions[5:10]]
    for a, b in zip(first, second):
        for key in a:
            assert torch.equal(a[key], b[key]), key


def test_mjx_rollout_equals_steps(backends):
    jx = backends[0]
    actions = straight_then_random(3)[:12]
    mask = torch.ones(N, dtype=torch.bool)
    jx.reset(mask, hand_made_tasks())
    stepped = [jx.step(a) for a in actions]
    jx.reset(mask, hand_made_tasks())
    rolled = jx.rollout(actions)
    for t, out in enumerate(stepped):
        for key in out:
            torch.testing.assert_close(rolled[key][t], out[key], atol=1e-5, rtol=0)


def test_mjx_rollout_auto_reset(backends):
    jx = backends[0]
    jx.reset(torch.ones(N, dtype=torch.bool), hand_made_tasks())
    out = jx.rollout(torch.tensor([[2.0, 0.0]]).expand(30, N, 2).contiguous(), auto_reset=True)
    hit = int(torch.nonzero(out["collision"][:, 1]).flatten()[0])
    assert out["step_count"][hit, 1] == hit + 1 and out["step_count"][hit + 1, 1] == 1  # restarted
    assert not out["collision"][hit + 1, 1]
    torch.testing.assert_close(out["path_length"][hit + 1, 1], out["path_length"][0, 1])


def test_the_closed_form_laser_pose_equals_mjx_kinematics():
    """``MjxSim.laser_pose`` (the laser site's rigid offset) is where ``mjx.kinematics`` puts the model's laser site."""
    import mujoco
    from mujoco import mjx

    from barn_nav import mjcf

    sim = SimConfig(num_beams=16, max_interior_obstacles=40)  # small model: fast to compile
    mj_model = _slot_model(sim)
    core = MjxSim(sim, RewardConfig(), mj_model)
    site = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, mjcf.LASER_SITE)
    rng = np.random.default_rng(6)
    pose = jnp.asarray(np.stack([rng.uniform(-4, 0, 8), rng.uniform(0, 13, 8), rng.uniform(-3.1, 3.1, 8)], -1),
                       jnp.float32)

    @jax.jit
    def kinematic(pose):
        data = jax.vmap(lambda q: mjx.kinematics(core.model, mjx.make_data(core.model).replace(qpos=q)))(pose)
        xmat = data.site_xmat[:, site]
        return data.site_xpos[:, site, :2], jnp.arctan2(xmat[:, 1, 0], xmat[:, 0, 0])

    for a, b in zip(core.laser_pose(pose), kinematic(pose)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-5)
    np.testing.assert_allclose(np.asarray(core.scene.beam_angles), sim.beam_angles(), atol=1e-6)


def test_the_cpu_lidar_equals_the_numpy_reference_on_disjoint_circles():
    """``ray_circle_ranges`` (near roots in chunks, the circle a laser is inside apart) against the float64 reference.

    Circles on a lattice like BARN's (radius half the spacing), kept ones first and the rest parked, a
    laser inside a circle; shared and per-row centres, counts that do and do not fill a chunk.
    """
    rng = np.random.default_rng(5)
    lattice = np.stack(np.meshgrid(np.arange(-4, 5) * 0.6, np.arange(-4, 5) * 0.6), -1).reshape(-1, 2)  # 81
    keep = rng.random((3, len(lattice))) < 0.5
    keep[0, 40] = True
    order = np.argsort(~keep, axis=1, kind="stable")  # kept circles first, as the slot layout does
    centres = np.where(keep[..., None], lattice[None], 100.0 + np.arange(len(lattice))[:, None])
    centres = np.take_along_axis(centres, order[..., None], axis=1)
    origin = rng.uniform(-1, 1, (3, 2))
    origin[0] = lattice[40] + [0.05, -0.1]  # laser 0 inside the circle at the lattice's centre
    yaw = rng.uniform(-np.pi, np.pi, 3)
    angles = np.linspace(-2.0, 2.0, 33)
    want = ray_circle_ranges_np(origin, yaw, centres, angles, 0.3, 5.0)
    assert (want[0] < 0.3 + 0.12).all()  # its far wall, on every beam
    assert 0.2 < (want[1:] < 5.0).mean() < 0.95
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    for num_valid in (None, int(keep.sum(1).max()), len(lattice)):
        got = ray_circle_ranges(f32(origin), f32(yaw), f32(centres), f32(angles), 0.3, 5.0, num_valid=num_valid)
        np.testing.assert_allclose(np.asarray(got), want, atol=2e-5)
    for shared in (lattice[:20], lattice[:70]):  # one set of circles for every laser: fewer than a chunk, more
        got = ray_circle_ranges(f32(origin), f32(yaw), f32(shared), f32(angles), 0.3, 5.0)
        np.testing.assert_allclose(np.asarray(got), ray_circle_ranges_np(origin, yaw, shared, angles, 0.3, 5.0),
                                   atol=2e-5)


def test_scan_from_a_shared_pose_casts_the_fixed_cylinders_once_with_the_same_ranges():
    """``MjxSim.scan(shared_pose=True)`` (a reset's start pose on every row) reads what the per-row scan reads."""
    sim = SimConfig(num_beams=16, max_interior_obstacles=40)
    core = MjxSim(sim, RewardConfig(), _slot_model(sim))
    grids = np.stack([G.open_field()] * 3)
    grids[1, 1:-1, 3:6] = True  # a block just ahead of the start pose
    grids[2, 5:9, 0:30:4] = True
    pose = jnp.broadcast_to(jnp.array([*G.START_XY, G.START_YAW], jnp.float32), (3, 3))
    obstacles = core.slots_from_grids(jnp.asarray(grids))
    per_row, shared = (jax.jit(core.scan, static_argnames="shared_pose")(pose, obstacles, shared_pose=flag)
                       for flag in (False, True))
    assert shared.shape == per_row.shape == (3, 16)
    np.testing.assert_allclose(np.asarray(shared), np.asarray(per_row), atol=1e-5)  # float32, fused differently
    assert (np.asarray(shared)[1] < np.asarray(shared)[0]).any()  # the block is seen


def test_the_lidar_is_chosen_by_the_jax_platform_not_by_a_setting():
    sim = SimConfig(num_beams=16, max_interior_obstacles=40)
    core = MjxSim(sim, RewardConfig(), _slot_model(sim), device=jax.devices("cpu")[0])
    assert not core.on_gpu  # every cylinder in XLA here; on a GPU the lattice kernel (tests/test_lidar_lattice.py)
    for removed in ("lidar_chunk", "lidar_method", "mjx_kinematics"):  # speed settings are not the user's
        with pytest.raises(SettingError, match=f"unknown key '{removed}'"):
            SimConfig.from_dict({removed: 0})


def _slot_model(sim: SimConfig):
    """The compiled slot scene of ``sim``."""
    import mujoco

    return mujoco.MjModel.from_xml_string(compile_slot_scene(sim=sim))


def test_bad_input(backends):
    mask = torch.ones(N, dtype=torch.bool)
    good = hand_made_tasks()
    for backend in backends:
        with pytest.raises(ValueError, match=r"grids must be a bool tensor of shape \[4, 30, 30\]"):
            backend.reset(mask, good[:, :29])
        with pytest.raises(ValueError, match="grids must be a bool tensor"):
            backend.reset(mask, good.float())
        with pytest.raises(ValueError, match="mask must be a bool tensor"):
            backend.reset(mask[:3], good)
        crowded = good.clone()
        crowded[2, 1:29] = True
        with pytest.raises(TaskError, match="task 2 has 840 occupied interior cells.*sim.max_interior_obstacles"):
            backend.reset(mask, crowded)
        backend.reset(torch.tensor([True, True, False, True]), crowded)  # rows outside the mask are ignored
        with pytest.raises(ValueError, match=r"action must be a float tensor of shape \[4, 2\]"):
            backend.step(torch.zeros(N, 3))
        with pytest.raises(ValueError, match="set_state: missing keys"):
            backend.set_state({"pose": torch.zeros(N, 3)})
    with pytest.raises(SettingError, match="unknown simulation backend 'bullet'"):
        make_backend("bullet", 2)
    with pytest.raises(DeviceError, match="CPU only"):
        MujocoBackend(1, device="meta")


def test_mjx_task_pool_errors_and_reload():
    """``step_and_reset`` needs a loaded pool and int rows; reloading the pool keeps every env's task."""
    backend = MjxBackend(N, device="cpu")
    tasks = hand_made_tasks()
    backend.reset(torch.ones(N, dtype=torch.bool), tasks)
    actions = straight_then_random(4)
    rows = torch.arange(N).flip(0)
    with pytest.raises(RuntimeError, match="no task pool; call load_pool first"):
        backend.step_and_reset(actions[0], rows)
    crowded = tasks.clone()
    crowded[2, 1:29] = True
    with pytest.raises(TaskError, match="task 2 has 840 occupied interior cells"):
        backend.load_pool(crowded)
    backend.load_pool(tasks)
    with pytest.raises(ValueError, match=r"rows must be an int tensor of shape \[4\]"):
        backend.step_and_reset(actions[0], rows.float())
    for action in actions[:25]:
        stepped, restarted = backend.step_and_reset(action, rows)
    on_pool = np.asarray(backend.state.pool_row) >= 0
    assert on_pool.any() and not on_pool.all()  # the envs driving straight crashed or arrived and restarted
    grids = backend.grids
    assert torch.equal(grids[torch.as_tensor(on_pool)], tasks[rows][torch.as_tensor(on_pool)])
    saved = jax.tree_util.tree_map(jnp.copy, backend.state)
    expected = [backend.step(action) for action in actions[25:35]]
    backend.state = saved
    backend.load_pool(tasks[[1]])  # the envs on the old pool's tasks get their own copies
    assert (np.asarray(backend.state.pool_row) == -1).all() and torch.equal(backend.grids, grids)
    for action, want in zip(actions[25:35], expected):
        got = backend.step(action)
        for key in want:
            torch.testing.assert_close(got[key], want[key], rtol=1e-6, atol=1e-5)


def test_restarts_on_pool_rows_and_on_the_same_task_agree_across_backends(backends):
    """``step_and_reset`` / ``restart``: both backends restart the same envs on the same tasks, from the same start.

    Rows: a pool row (another task, or the one the env is on) or -1 (the task it is on, here its own grid).
    """
    tasks = hand_made_tasks()
    rows = torch.tensor([1, -1, 0, 3])
    for backend in backends:
        backend.load_pool(tasks)
        backend.reset(torch.ones(N, dtype=torch.bool), tasks.flip(0))  # own copies first
    actions = straight_then_random(5)
    restarts = 0
    for action in actions[:45]:
        (a, a_next), (b, b_next) = (backend.step_and_reset(action, rows) for backend in backends)
        for flag in ("collision", "success", "terminated", "truncated"):
            assert torch.equal(a[flag], b[flag]), flag
        done = a["terminated"] | a["truncated"]
        restarts += int(done.sum())
        for out in (a_next, b_next):
            assert (out["step_count"][done] == 0).all() and not (out["terminated"] | out["truncated"])[done].any()
            torch.testing.assert_close(out["pose"][done], torch.tensor([*G.START_XY, G.START_YAW]).expand(int(done.sum()), 3))
        torch.testing.assert_close(a_next["lidar"][done], b_next["lidar"][done], atol=1e-3, rtol=0)
        assert torch.equal(a_next["step_count"].long(), b_next["step_count"].long())
        assert np.array_equal(np.asarray(backends[0].state.pool_row), backends[1].pool_row)
        assert torch.equal(backends[0].grids, backends[1].grids)
    assert restarts >= 4
    grids = backends[0].grids
    assert torch.equal(grids[[0, 2]], tasks[[1, 0]]) and torch.equal(grids[1], tasks.flip(0)[1])
    state = [backend.get_state() for backend in backends]
    for backend in backends:  # a restart on pool rows without a step, and -1: the same task again
        out = backend.restart(torch.tensor([True, True, False, False]), torch.tensor([2, -1, 0, 0]))
        assert out["step_count"].tolist()[:2] == [0, 0]
    assert torch.equal(backends[0].grids, backends[1].grids) and torch.equal(backends[0].grids[0], tasks[2])
    for backend, saved in zip(backends, state):
        backend.set_state(saved)
        assert torch.equal(backend.grids, grids)


def test_a_step_crosses_dlpack_as_one_array_each_way():
    """The fused step's inputs (action and restart rows) and outputs (every named output of the step and of the
    restarts) cross as single float32 arrays, and come back exactly: rows and step counts as values, flags as 0 / 1."""
    from barn_nav.sim.mjx_backend import (FLAG_KEYS, pack_inputs, pack_outputs, to_jax, unpack_inputs,
                                          unpack_outputs)

    n = 6
    action = torch.randn(n, 2)
    rows = torch.tensor([0, -1, 5, 2**24 - 1, 1234567, -1])
    jax_action, jax_rows = unpack_inputs(to_jax(pack_inputs(action, rows)))
    assert np.array_equal(np.asarray(jax_action), action.numpy())
    assert jax_rows.dtype == jnp.int32 and np.array_equal(np.asarray(jax_rows), rows.numpy())
    key = jax.random.PRNGKey(0)
    out = {"lidar": jax.random.uniform(key, (n, 9)), "goal": jnp.ones((n, 2)), "velocity": -jnp.ones((n, 2)),
           "pose": jnp.arange(3 * n, dtype=jnp.float32).reshape(n, 3), "reward": jnp.linspace(-1, 1, n),
           "progress": jnp.full(n, 0.25), "path_length": jnp.full(n, 3.5),
           "step_count": jnp.array([0, 1, 2, 999, 12345, 7], jnp.int32)}
    out.update({k: jnp.arange(n) % (i + 2) == 0 for i, k in enumerate(FLAG_KEYS)})
    back = unpack_outputs(pack_outputs(out))
    assert set(back) == set(out)
    for k, v in out.items():
        got = back[k]
        assert got.dtype == {jnp.bool_: torch.bool, jnp.int32: torch.int32}.get(v.dtype.type, torch.float32), k
        assert np.array_equal(got.numpy(), np.asarray(v)), k
