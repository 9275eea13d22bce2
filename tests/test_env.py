"""BarnNavEnv: specs, resets with tasks, errors, episode outcomes and checkpoints, on both backends."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs, step_mdp

from barn_nav import geometry as geo
from barn_nav.env import BarnNavEnv
from barn_nav.maps import TaskError
from barn_nav.sim.config import SimConfig

N = 3
BACKENDS = ("mjx", "mujoco")


def wall_across() -> np.ndarray:
    """Side walls plus a full row of cylinders across the field at y = 6.675 m: no way through."""
    grid = geo.open_field()
    grid[:, 10] = True
    return grid


def scattered(seed: int) -> np.ndarray:
    grid = geo.open_field()
    grid[1:-1] |= np.random.default_rng(seed).random((geo.GRID_SIZE - 2, geo.GRID_SIZE)) < 0.1
    return grid


POOL = np.stack([geo.open_field(), wall_across(), scattered(1), scattered(2)])
EMPTY, WALL = 0, 1


@pytest.fixture(scope="module", params=BACKENDS)
def env(request):
    """One env per backend for the whole module (MJX compiles once per env instance)."""
    return BarnNavEnv(num_envs=N, backend=request.param, device="cpu", tasks=POOL, seed=0)


def reset_with(env, tasks: np.ndarray | None = None, mask=None):
    td = TensorDict({}, batch_size=[env.num_envs])
    if tasks is not None:
        td["task"] = torch.as_tensor(tasks)
    if mask is not None:
        td["_reset"] = torch.as_tensor(mask).reshape(-1, 1)
    return env.reset(td)


def drive(env, td, action, steps: int):
    """Step a constant action for ``steps`` control steps; returns the stacked step tensordicts."""
    out = []
    td = td.exclude("task")
    for _ in range(steps):
        td["action"] = torch.as_tensor(action, dtype=torch.float32).expand(env.num_envs, 2).clone()
        td = env.step(td)
        out.append(td.clone())
        td = step_mdp(td)
    return torch.stack(out, dim=1)


FORWARD = (2.0, 0.0)


def test_check_env_specs(env):
    check_env_specs(env, seed=0)
    spec = env.observation_spec
    assert spec["lidar"].shape == (N, env.sim.num_beams)
    assert spec["step_count"].dtype == torch.int64
    assert env.action_spec.space.low[0].tolist() == pytest.approx([env.sim.v_min, -env.sim.w_max])
    assert env.action_spec.space.high[0].tolist() == pytest.approx([env.sim.v_max, env.sim.w_max])


def test_reset_with_given_tasks(env):
    td = reset_with(env, POOL[[EMPTY, WALL, 2]])
    assert torch.equal(env.current_tasks, torch.as_tensor(POOL[[EMPTY, WALL, 2]]))
    assert env.current_task_index.tolist() == [-1, -1, -1]
    start = torch.tensor([*geo.START_XY, geo.START_YAW])
    torch.testing.assert_close(td["pose"], start.expand(N, 3))
    assert not td["done"].any()
    assert (td["lidar"] >= 0).all() and (td["lidar"] <= env.sim.max_range).all()


def test_partial_reset_keeps_other_envs(env):
    td = reset_with(env, POOL[[EMPTY, EMPTY, EMPTY]])
    td = step_mdp(drive(env, td, FORWARD, 3)[:, -1])
    moved = td["pose"].clone()
    assert (moved[:, 1] > geo.START_XY[1] + 0.3).all()

    tasks = np.zeros_like(POOL[:N])
    tasks[0] = POOL[WALL]
    td["_reset"] = torch.tensor([[True], [False], [True]])
    td["task"] = torch.as_tensor(tasks)
    td = env.reset(td)
    assert torch.equal(env.current_tasks[0], torch.as_tensor(POOL[WALL]))
    assert torch.equal(env.current_tasks[1], torch.as_tensor(POOL[EMPTY]))  # untouched
    assert env.current_task_index[0] == -1 and env.current_task_index[1] == -1
    assert 0 <= int(env.current_task_index[2]) < len(POOL)  # drawn: no task given for env 2
    assert torch.equal(env.current_tasks[2], torch.as_tensor(POOL[int(env.current_task_index[2])]))
    torch.testing.assert_close(td["pose"][0], torch.tensor([*geo.START_XY, geo.START_YAW]))
    torch.testing.assert_close(td["pose"][1], moved[1])
    assert td["step_count"][:, 0].tolist() == [0, 3, 0]


def test_no_task_given_draws_from_pool_with_seed(env):
    draws = []
    for _ in range(2):
        env.set_seed(123)
        reset_with(env, np.zeros_like(POOL[:N]))
        draws.append(env.current_task_index.clone())
        assert torch.equal(env.current_tasks, torch.as_tensor(POOL)[env.current_task_index])
    assert torch.equal(draws[0], draws[1])
    assert ((draws[0] >= 0) & (draws[0] < len(POOL))).all()
    reset_with(env)  # no "task" key at all: every env draws
    assert (env.current_task_index >= 0).all()


def test_task_for_env_not_reset_is_an_error(env):
    reset_with(env, POOL[[EMPTY, EMPTY, EMPTY]])
    tasks = np.zeros_like(POOL[:N])
    tasks[1] = POOL[WALL]
    with pytest.raises(ValueError, match="env 1"):
        reset_with(env, tasks, mask=[True, False, True])


@pytest.mark.parametrize(
    "task, error, match",
    [
        (torch.zeros(N, 30, 29, dtype=torch.bool), ValueError, "shape"),
        (torch.zeros(N, 30, 30, dtype=torch.float32), TypeError, "bool"),
    ],
)
def test_a_reset_task_of_the_wrong_shape_or_dtype_is_an_argument_error(env, task, error, match):
    td = TensorDict({"task": task}, batch_size=[N])
    with pytest.raises(error, match=match):
        env.reset(td)


def test_task_that_does_not_fit_the_scene_is_an_error():
    sim = SimConfig(max_interior_obstacles=100)
    crowded = geo.open_field()
    crowded[1:5] = True  # 120 interior cells
    with pytest.raises(TaskError, match=r"task pool: task 1 has 120 occupied interior cells.*100 obstacle slots"):
        BarnNavEnv(1, backend="mujoco", tasks=np.stack([geo.open_field(), crowded]), sim=sim)
    env = BarnNavEnv(2, backend="mujoco", tasks=geo.open_field()[None], sim=sim)
    env.reset()
    tasks = np.zeros((2, 30, 30), bool)
    tasks[1] = crowded
    with pytest.raises(TaskError, match=r"reset 'task': task 1 has 120 occupied interior cells"):
        reset_with(env, tasks)
    tasks[1, 29, 3] = False
    with pytest.raises(TaskError, match="side-wall"):
        reset_with(env, tasks)


def test_bad_task_pool_raises_task_error():
    with pytest.raises(TaskError, match="shape"):
        BarnNavEnv(1, backend="mujoco", tasks=np.zeros((2, 30, 31), bool))
    with pytest.raises(TaskError, match="empty"):
        BarnNavEnv(1, backend="mujoco", tasks=np.zeros((2, 30, 30), bool))


def test_action_outside_spec_raises(env):
    td = reset_with(env, POOL[[EMPTY, EMPTY, EMPTY]])
    high = env.action_spec.space.high
    td["action"] = high + 1e-7  # within the tolerance
    td = step_mdp(env.step(td))
    bad = high.clone()
    bad[2, 1] += 0.01
    td["action"] = bad
    with pytest.raises(ValueError, match="env 2"):
        env.step(td)
    td["action"] = torch.full((N, 2), float("nan"))
    with pytest.raises(ValueError, match="env 0"):
        env.step(td)


def test_forward_reaches_goal_and_wall_collides(env):
    td = reset_with(env, POOL[[EMPTY, WALL, EMPTY]])
    roll = drive(env, td, FORWARD, 40)
    nxt = roll["next"]
    done = nxt["done"][..., 0]
    first = done.int().argmax(1)
    assert done.any(1).all()
    at_done = nxt[torch.arange(N), first]
    # empty field: success on the done step, with the episode's outcome attached
    for i in (0, 2):
        assert at_done["success"][i] and not at_done["collision"][i]
        assert at_done["terminated"][i] and not at_done["truncated"][i]
        assert at_done["progress"][i] > 0.85
        distance = geo.GOAL_XY[1] - geo.START_XY[1] - geo.GOAL_RADIUS
        assert at_done["path_length"][i].item() == pytest.approx(distance, abs=0.35)
        assert at_done["step_count"][i].item() == first[i].item() + 1
        assert not nxt["success"][i, : first[i]].any()
    # wall of cylinders at y = 6.675: collision, no success
    assert at_done["collision"][1] and not at_done["success"][1]
    wall_y = geo.FIELD_Y0 + 10 * geo.CELL
    assert at_done["pose"][1, 1] < wall_y
    assert at_done["reward"][1] < 0


def test_a_finished_episode_stays_where_it_ended_until_reset(env):
    td = reset_with(env, POOL[[EMPTY, WALL, EMPTY]])
    roll = drive(env, td, FORWARD, 60)["next"]  # every episode ends by step ~40 (success / collision)
    first = roll["done"][..., 0].int().argmax(1)
    for i in range(N):
        after = roll[i, first[i]:]  # the done step and every step after it
        for key in ("pose", "lidar", "velocity", "goal", "success", "collision", "progress", "path_length",
                    "step_count", "done", "terminated", "truncated"):
            assert (after[key] == after[key][:1]).all(), (i, key)
        assert (after["reward"][1:] == 0).all()
    assert roll["success"][[0, 2], -1].all() and roll["collision"][1, -1] and not roll["success"][1, -1]


def test_step_and_maybe_reset_restarts_finished_envs(env):
    td = reset_with(env, POOL[[WALL, WALL, WALL]])
    for _ in range(30):
        td["action"] = torch.tensor(FORWARD).expand(N, 2).clone()
        step, td = env.step_and_maybe_reset(td)
        if step["next", "done"].any():
            break
    assert step["next", "collision"].all()
    assert (td["step_count"] == 0).all() and not td["done"].any()
    assert (env.current_task_index >= 0).all()  # auto-reset gives no task: drawn from the pool


def test_step_and_maybe_reset_reads_on_the_host_only_the_action_check(env, host_reads):
    # one backend call per step, restarts or not: no any-done test, no reset merge, no task checks
    for check, expected in ((True, 1), (False, 0)):
        env.check_actions = check
        td = reset_with(env, POOL[[WALL, WALL, EMPTY]])
        td["task_index"] = torch.tensor([-1, EMPTY, WALL])
        reads, restarted = [], 0
        try:
            for _ in range(30):
                td["action"] = torch.tensor(FORWARD).expand(N, 2).clone()
                with host_reads() as counter:
                    step, td = env.step_and_maybe_reset(td)
                reads.append(counter.count)
                restarted += int(step["next", "done"].sum())
        finally:
            env.check_actions = True
        assert restarted >= 2 and reads == [expected] * 30


def test_reset_takes_pool_rows_before_grids_and_checks_them(env):
    tasks = np.zeros_like(POOL[:N])
    tasks[[0, 1]] = POOL[2]
    td = env.reset(TensorDict({"task": torch.as_tensor(tasks), "task_index": torch.tensor([WALL, -1, 3])}, [N]))
    assert env.current_task_index.tolist() == [WALL, -1, 3]
    assert torch.equal(env.current_tasks, torch.as_tensor(POOL[[WALL, 2, 3]]))
    assert (td["step_count"] == 0).all()
    td = env.reset(TensorDict({"_reset": torch.tensor([[False], [True], [False]]),
                               "task_index": torch.tensor([0, EMPTY, 0])}, [N]))
    assert env.current_task_index.tolist() == [WALL, EMPTY, 3]  # rows of envs not reset are ignored
    with pytest.raises(ValueError, match=r"'task_index' of env 2 is 4, beyond the env's task pool of 4 tasks"):
        env.reset(TensorDict({"task_index": torch.tensor([0, 1, 4])}, [N]))
    with pytest.raises(TypeError, match="'task_index' must be an int tensor of 3 rows"):
        env.reset(TensorDict({"task_index": torch.zeros(N)}, [N]))


def run_steps(env, td, actions, entries=None):
    """``step_and_maybe_reset`` over ``actions [T, N, 2]`` (restart entries ``entries [T, N]`` if given)."""
    out = []
    for t, action in enumerate(actions):
        td["action"] = action.clone()
        if entries is not None:
            td["task_index"] = entries[t].clone()
        step, td = env.step_and_maybe_reset(td)
        out.append((step.clone(), td.clone(), env.current_task_index.clone(), env.current_tasks))
    return out


@pytest.mark.parametrize("backend", BACKENDS)
def test_step_and_maybe_reset_is_step_step_mdp_and_a_reset_of_the_done_envs(backend):
    """The one step path (step and restarts in one backend call) gives what TorchRL's ``step``, ``step_mdp``
    and a reset of the done envs with the same entries give (backend ``step`` and ``restart``/``reset``).

    Restart entries: pool rows, and -1 (the same task, here a grid given at the first reset for env 0).
    Four tasks, a short time limit: envs finish by collision and time limit at different steps.
    """
    sim = SimConfig(time_limit_s=3.0)
    n, steps = 6, 40
    env = BarnNavEnv(num_envs=n, backend=backend, device="cpu", tasks=POOL, seed=3, sim=sim)
    low, high = env.action_spec.space.low, env.action_spec.space.high
    actions = low + (high - low) * torch.rand(steps, n, 2, generator=torch.Generator().manual_seed(1))
    actions[:, : n // 2] = torch.tensor([high[0, 0], 0.0])  # half the envs drive straight ahead: they crash
    entries = torch.randint(-1, len(POOL), (steps, n), generator=torch.Generator().manual_seed(2))
    entries[:, 0] = -1  # env 0 keeps its own task
    first = torch.zeros(n, 30, 30, dtype=torch.bool)
    first[0] = torch.as_tensor(scattered(5))
    start = TensorDict({"task": first, "task_index": torch.tensor([-1, 0, 1, 2, 3, 1])}, [n])
    fused = run_steps(env, env.reset(start.clone()).exclude("task"), actions, entries)
    td, unfused = env.reset(start.clone()).exclude("task", "task_index"), []
    for t in range(steps):
        td["action"] = actions[t].clone()
        step = env.step(td)
        done = step["next", "done"].reshape(n)
        index = torch.where(entries[t] >= 0, entries[t], env.current_task_index)  # -1: the task it is on
        own = torch.where((index < 0)[:, None, None], env.current_tasks, torch.zeros_like(first))
        td = env.step_mdp(step)  # the env's: it keeps the action, as its step_and_maybe_reset does
        td.update({"_reset": done[:, None], "task_index": index, "task": own & done[:, None, None]})
        td = env.reset(td).exclude("task", "task_index")
        unfused.append((step.clone(), td.clone(), env.current_task_index.clone(), env.current_tasks))
    done = torch.stack([s["next", "done"].reshape(-1) for s, *_ in fused])
    assert (done.any(1) & ~done.all(1)).sum() >= 3  # restarts of some envs, at several steps
    assert torch.stack([s["next", "collision"].reshape(-1) for s, *_ in fused]).any()
    assert torch.stack([s["next", "truncated"].reshape(-1) for s, *_ in fused]).any()
    assert done[:, 0].any() and (torch.stack([index for *_, index, _ in fused])[:, 0] == -1).all()
    assert len({int(i) for *_, index, _ in fused for i in index[1:]}) > 1  # restarts on several pool tasks
    for t, ((a_step, a_next, a_index, a_tasks), (b_step, b_next, b_index, b_tasks)) in enumerate(zip(fused, unfused)):
        assert_same(a_step.exclude("task_index"), b_step)
        rows = a_step["next", "done"].reshape(-1)
        assert torch.equal(a_next["task_index"], entries[t])  # the restart entries are carried as given
        a_next = a_next.exclude("task_index")
        assert (a_next["action"][rows] == 0).all()  # zeroed on restarted rows, as TorchRL's partial reset does
        assert_same(a_next, b_next)
        assert torch.equal(a_index, b_index) and torch.equal(a_tasks, b_tasks)
        assert torch.equal(a_tasks[a_index >= 0], torch.as_tensor(POOL)[a_index[a_index >= 0]])
    assert torch.equal(fused[-1][3][0], first[0])  # env 0 replayed its own task throughout


def test_sim_state_resumes_bit_identically(env):
    env.set_seed(7)
    td = reset_with(env, POOL[[2, 3, EMPTY]])
    gen = torch.Generator().manual_seed(0)

    def actions(k):
        low, high = env.action_spec.space.low, env.action_spec.space.high
        return [low + (high - low) * torch.rand(N, 2, generator=gen) for _ in range(k)]

    def run(td, acts):
        outs = []
        for a in acts:
            td["action"] = a
            step, td = env.step_and_maybe_reset(td)
            outs.append(step["next"].clone())
        return torch.stack(outs, 1), td

    _, td = run(td, actions(5))
    state = env.get_sim_state()
    saved_td = td.clone()
    acts = actions(25)
    first, _ = run(td, acts)
    first_tasks = env.current_tasks.clone()
    env.set_sim_state(state)
    second, _ = run(saved_td, acts)
    assert (first == second).all()
    assert torch.equal(first_tasks, env.current_tasks)


def test_constructor_errors():
    with pytest.raises(ValueError, match="backend"):
        BarnNavEnv(1, backend="gazebo", tasks=POOL)
    with pytest.raises(ValueError, match="num_envs"):
        BarnNavEnv(0, backend="mujoco", tasks=POOL)
    with pytest.raises(ValueError, match="CPU"):
        BarnNavEnv(1, backend="mujoco", device="cuda", tasks=POOL)


def assert_same(a: TensorDict, b: TensorDict) -> None:
    """Same keys, same values; floats up to the rounding of two compiled graphs (route distances ~10 m)."""
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        torch.testing.assert_close(a[key], b[key], rtol=1e-6, atol=1e-5, msg=lambda m, key=key: f"{key}: {m}")
