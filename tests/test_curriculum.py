"""Samplers, the curriculum transform's slot protocol, grounding, Manual CL, and the method factory."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from barn_nav.sim.config import SettingError
from gcl.config import compose, validate
from gcl.curriculum import (CurriculumTransform, EpsilonMixtureSampler, MethodConfig, OrderedTaskSampler,
                            UniformTaskSampler, build_curriculum)
from gcl.curriculum.methods import VAEDecoderConfig
from gcl.errors import UserError

METHODS = ("base_rl", "manual_cl", "clutr", "gcl", "gcl_wo_real", "gcl_wo_task", "gcl_wo_perf")


def distinct_tasks(n: int) -> torch.Tensor:
    """``n`` different valid-looking grids: walls plus an obstacle at cell (1 + i % 28, i // 28)."""
    grids = torch.zeros(n, 30, 30, dtype=torch.bool)
    grids[:, [0, 29]] = True
    for i in range(n):
        grids[i, 1 + i % 28, i // 28] = True
    return grids


def task_ids(grids: torch.Tensor) -> list[int]:
    """Inverse of :func:`distinct_tasks` (-1 for an all-False row)."""
    out = []
    for g in grids:
        cells = g[1:29].nonzero()
        out.append(-1 if not g.any() else int(cells[0, 0] + 28 * cells[0, 1]))
    return out


def step(transform, rewards, done_envs):
    n = transform.num_envs
    done = torch.zeros(n, 1, dtype=torch.bool)
    done[list(done_envs)] = True
    nxt = TensorDict({"reward": torch.tensor(rewards, dtype=torch.float32)[:, None], "done": done}, [n])
    transform._step(TensorDict({}, [n]), nxt)


def reset(transform, envs):
    mask = torch.zeros(transform.num_envs, 1, dtype=torch.bool)
    mask[list(envs)] = True
    return transform._reset_env_preprocess(TensorDict({"_reset": mask}, [transform.num_envs]))["task"]


# ------------------------------------------------------------------ transform
class ObservedSampler(UniformTaskSampler):
    """Uniform draws on the host at iteration boundaries, keeping what ``observe`` was given."""

    draws_on_device = False

    def __init__(self, tasks, seed=0):
        super().__init__(tasks, seed)
        self.observed = []

    def observe(self, outcome):
        self.observed.append(outcome)


def test_transform_fills_only_reset_envs():
    transform = CurriculumTransform(UniformTaskSampler(distinct_tasks(50), seed=0), num_slots=3, agents_per_slot=2)
    entries = transform._reset_env_preprocess(None)  # initial reset: everyone
    first = entries["task"]
    assert first.shape == (6, 30, 30) and all(i >= 0 for i in task_ids(first))
    assert torch.equal(first[:3], first[3:])  # student i and antagonist i + M share slot i's task
    assert entries["task_index"].tolist() == transform.slot_index.repeat(2).tolist()
    assert task_ids(first[:3]) == transform.slot_index.tolist()  # the rows of the sampler's tasks
    task = reset(transform, [1, 5])
    assert task_ids(task)[0] == -1 and task_ids(task)[2:5] == [-1, -1, -1]
    assert torch.equal(task[1], transform.slot_task[1]) and torch.equal(task[5], transform.slot_task[2])


def test_slot_finishes_when_both_agents_played_replays_until_the_boundary_and_restarts_there():
    sampler = ObservedSampler(distinct_tasks(50), seed=0)
    transform = CurriculumTransform(sampler, num_slots=2, agents_per_slot=2)
    transform._reset_env_preprocess(None)
    old, generation = transform.slot_task[0].clone(), transform.slot_generation.clone()
    step(transform, [1.0, 0.0, 0.0, 0.0], done_envs=[0])  # student of slot 0 finishes (return 1)
    assert torch.equal(reset(transform, [0])[0], old)  # ... and replays the same task
    step(transform, [3.0, 0.0, 0.0, 0.0], done_envs=[0])  # second student episode (return 3)
    assert transform.end_iteration()[1] is None and not sampler.observed  # the antagonist has not finished
    assert transform.pop_log()[0].get("tasks_finished") is None
    step(transform, [0.0, 0.0, 6.0, 0.0], done_envs=[2])  # antagonist of slot 0 finishes (return 6)
    step(transform, [9.0, 0.0, 5.0, 0.0], done_envs=[0, 2])  # replays until the boundary: not scored
    assert torch.equal(transform.slot_generation, generation) and torch.equal(reset(transform, [0, 2])[2], old)
    assert transform.restart_index().tolist() == transform.slot_index.repeat(2).tolist()  # the same rows
    _, restart = transform.end_iteration()
    assert restart.tolist() == [True, False, True, False]  # slot 0's envs start its next task now
    (outcome,) = sampler.observed
    assert outcome["slot"].tolist() == [0] and torch.equal(outcome["task"][0], old)
    assert outcome["student", "return_mean"].tolist() == [2.0] and outcome["student", "episodes"].tolist() == [2]
    assert outcome["antagonist", "return_max"].tolist() == [6.0]
    assert outcome["regret"].tolist() == [4.0]  # flexible: antagonist max 6 - student mean 2
    logs, given = transform.pop_log()
    assert logs["tasks_finished"] == 1.0 and logs["student_return"] == 2.0 and logs["regret"] == 4.0
    assert logs["replay_episodes"] == 2.0 and logs["tasks_given"] == 1.0 and given.shape == (1, 30, 30)
    assert (transform.slot_generation - generation).tolist() == [1, 0]
    assert torch.equal(reset(transform, [2])[2], transform.slot_task[0])  # the antagonist picks the new task up
    # the student, not reset, is still mid-episode on the old task: that episode does not count for the new one
    step(transform, [9.0, 0.0, 0.0, 0.0], done_envs=[0])
    assert transform.episode_count[0].tolist() == [0, 0]


def test_single_agent_slots_get_a_new_task_every_episode_on_the_device():
    transform = CurriculumTransform(UniformTaskSampler(distinct_tasks(50), seed=0), num_slots=4)
    assert transform.draws_on_device
    transform._reset_env_preprocess(None)
    before = transform.slot_generation.clone()
    step(transform, [0.5, 0.0, 2.0, 0.0], done_envs=[0, 2])
    assert (transform.slot_generation - before).tolist() == [1, 0, 1, 0]
    assert task_ids(transform.slot_task) == transform.slot_index.tolist()
    # an env that restarts inside its step: the rows it restarted on become its slot's task
    rows = transform.restart_index()
    td = TensorDict({"task_index": rows}, [4])
    nxt = TensorDict({"reward": torch.ones(4, 1), "done": torch.tensor([[True], [False], [False], [True]])}, [4])
    transform.record(td, nxt)
    assert transform.slot_index[[0, 3]].tolist() == rows[[0, 3]].tolist()
    assert nxt["episode_reward"].reshape(-1).tolist() == [1.0, 1.0, 1.0, 1.0]
    assert transform.end_iteration()[1] is None  # nothing waits for the boundary
    logs, given = transform.pop_log()
    assert logs["tasks_finished"] == 4.0 and logs["student_return"] == pytest.approx((0.5 + 2.0 + 1.0 + 1.0) / 4)
    assert logs["tasks_given"] == 4.0 and logs["fraction_real"] == 1.0 and given.shape == (3, 30, 30)


def test_device_draws_log_the_mean_of_every_task_given_not_of_the_latest_per_slot():
    tasks = distinct_tasks(50)
    value = torch.arange(50, dtype=torch.float64)  # a row measure: the row's own index
    transform = CurriculumTransform(UniformTaskSampler(tasks, seed=0), num_slots=2,
                                    row_measures={"task_row": value})
    transform._reset_env_preprocess(None)
    given = []
    for done_envs in ([0], [0], [0, 1], [0]):  # slot 0 gets four tasks, slot 1 one
        before = transform.slot_generation.clone()
        step(transform, [0.0, 0.0], done_envs=done_envs)
        given += transform.slot_index[transform.slot_generation != before].tolist()
    transform.end_iteration()
    logs, latest = transform.pop_log()
    assert logs["tasks_given"] == 5.0 and len(given) == 5
    assert logs["task_row"] == pytest.approx(sum(given) / 5)
    assert task_ids(latest) == transform.slot_index.tolist()  # the latest per slot: 2 of the 5
    # the tally is part of the checkpoint; one without the measures' sums loads with them zeroed
    state = transform.curriculum_state()
    state["tally"] = state["tally"][:5]
    transform.load_curriculum_state(state)
    assert transform.tally.tolist() == [0.0] * 6


def test_base_rl_and_manual_cl_log_the_exact_density_and_path_length_of_their_tasks(real_tasks):
    from gcl.curriculum.methods import interior_density

    for name in ("base_rl", "manual_cl"):
        cur = build_curriculum(method_cfg(name), real_tasks, num_slots=3, device="cpu", seed=0)
        assert cur.transform.measure_names == ("task_density", "task_path_length")
        cur.transform._reset_env_preprocess(None)
        rows = []
        for _ in range(4):
            step(cur.transform, [1.0, 1.0, 1.0], done_envs=[0, 1, 2])
            rows += cur.transform.slot_index.tolist()
        logs = cur.update()[0]
        grids = torch.from_numpy(np.asarray(real_tasks.grids[rows]))
        assert logs["curriculum/task_density"] == pytest.approx(interior_density(grids).double().mean().item())
        assert logs["curriculum/task_path_length"] == pytest.approx(float(np.mean(real_tasks.path_length[rows])),
                                                                    rel=1e-6)
    assert build_curriculum(method_cfg("gcl"), real_tasks, num_slots=2, device="cpu").transform.measure_names == ()


def test_transform_checks_the_env_batch():
    transform = CurriculumTransform(UniformTaskSampler(distinct_tasks(5)), num_slots=2, agents_per_slot=2)
    with pytest.raises(ValueError, match="expects an env batch of \\[4\\]"):
        transform._check_batch(torch.Size([3]))


def test_example_on_a_non_barn_env_runs(load_script):
    example = load_script("examples/curriculum_any_env.py")
    result = example.main(num_slots=4, steps=120, seed=0)
    assert result["tasks_scored"] > 10 and result["direct_regret"] == 4.0
    assert result["mean_regret"] > 0


# ------------------------------------------------------------------- samplers
def test_grounding_frequency_matches_epsilon():
    real, generated = distinct_tasks(10), distinct_tasks(30)[20:]
    eps, n = 0.3, 20000
    mixture = EpsilonMixtureSampler(UniformTaskSampler(real, seed=1), UniformTaskSampler(generated, seed=2), eps, seed=0)
    drawn = mixture.sample(torch.arange(n) % 64)
    frac = float(drawn["is_real"].float().mean())
    assert abs(frac - eps) < 4 * (eps * (1 - eps) / n) ** 0.5  # 4 sigma
    ids = torch.tensor(task_ids(drawn["task"]))
    assert torch.equal(ids < 10, drawn["is_real"])  # real rows hold real tasks, the others generated ones


def test_mixture_extremes():
    real, generated = distinct_tasks(10), distinct_tasks(30)[20:]
    for eps, expected in ((0.0, False), (1.0, True)):
        mix = EpsilonMixtureSampler(UniformTaskSampler(real), UniformTaskSampler(generated), eps)
        assert bool(mix.sample(torch.arange(100))["is_real"].all() == expected)
    with pytest.raises(ValueError):
        EpsilonMixtureSampler(UniformTaskSampler(real), UniformTaskSampler(generated), 1.5)


def test_manual_cl_schedule_is_monotone_easy_to_hard():
    difficulty = torch.arange(100, 0, -1).double()  # task 99 is the easiest
    sampler = OrderedTaskSampler(distinct_tasks(100), difficulty, start_fraction=0.2, end_fraction=1.0, seed=0)
    windows = [sampler.window(p) for p in np.linspace(0, 1, 101)]
    assert windows[0] == 20 and windows[-1] == 100 and windows[50] == 60
    assert all(a <= b for a, b in zip(windows, windows[1:]))
    sampler.set_progress(0.0)
    drawn = sampler.sample(torch.arange(2000))
    assert drawn["task_index"].min() >= 80  # only the 20 easiest (highest indices here)
    assert set(task_ids(drawn["task"])) == set(drawn["task_index"].tolist())
    sampler.set_progress(1.0)
    assert len(set(sampler.sample(torch.arange(4000))["task_index"].tolist())) == 100
    sampler.set_progress(0.0)  # the device draws follow the same window
    assert sampler.draw(2000, torch.device("cpu")).min() >= 80


def test_device_draws_resume_with_the_sampler_state():
    sampler = UniformTaskSampler(distinct_tasks(50), seed=3)
    sampler.draw(5, torch.device("cpu"))
    state = sampler.state_dict()
    expected = sampler.draw(8, torch.device("cpu"))
    other = UniformTaskSampler(distinct_tasks(50), seed=3)
    other.load_state_dict(state)
    assert torch.equal(other.draw(8, torch.device("cpu")), expected)


# ------------------------------------------------------------- method factory
@pytest.fixture(scope="module")
def real_tasks():
    from barn_nav.maps.dataset import default_taskset

    return default_taskset().subset("train")


def method_cfg(name: str) -> MethodConfig:
    return validate(compose([f"method={name}"])).method


@pytest.mark.parametrize("name", METHODS)
def test_every_method_config_builds(name, real_tasks):
    cur = build_curriculum(method_cfg(name), real_tasks, num_slots=4, device="cpu", seed=0)
    assert cur.name == name
    assert cur.uses_antagonist == (name not in ("base_rl", "manual_cl"))
    assert cur.num_envs == (8 if cur.uses_antagonist else 4)
    snap = cur.snapshot(6)
    assert snap.shape == (6, 30, 30) and snap[:, [0, 29]].all()
    teacher_based = name not in ("base_rl", "manual_cl")
    grounded = name in ("gcl", "gcl_wo_task", "gcl_wo_perf")
    assert isinstance(cur.sampler, EpsilonMixtureSampler) == grounded
    if teacher_based:
        teacher = (cur.sampler.generated if grounded else cur.sampler).teacher
        assert teacher.cfg.state == ("constant" if name == "clutr" else "history")
        assert teacher.cfg.task_in_state == ("noise" if name == "gcl_wo_task" else "latent")
        assert teacher.cfg.perf_in_state == ("noise" if name == "gcl_wo_perf" else "return")
        assert cur.decoder.vae.latent_dim == 32


def test_gcl_teacher_state_records_the_task_played(real_tasks):
    cur = build_curriculum(method_cfg("gcl"), real_tasks, num_slots=2, device="cpu", seed=0)
    transform, teacher = cur.transform, cur.sampler.generated.teacher
    transform._reset_env_preprocess(None)
    played = transform.slot_task[1].clone()
    was_real = bool(transform.slot_sample["is_real"][1])
    assert transform.slot_index[1] == (transform.slot_sample["task_index"][1] if was_real else -1)
    step(transform, [0.0, 4.0, 0.0, 0.0], done_envs=[1])
    step(transform, [0.0, 0.0, 0.0, 7.0], done_envs=[3])
    assert not teacher.observation(torch.tensor([1])).any()  # observed at the iteration boundary
    logs, restart = cur.update()
    obs = teacher.observation(torch.tensor([1]))[0]
    assert torch.allclose(obs[:32], cur.decoder.vae.encode(played[None])[0], atol=1e-6)
    assert obs[32].item() == pytest.approx(4.0 / teacher.cfg.return_scale)
    # real tasks are recorded but not learned from; the teacher learned before choosing the next task
    assert logs.get("teacher/transitions", 0.0) == (0.0 if was_real else 1.0) and teacher.pending == 0
    assert logs["curriculum/regret"] == 3.0 and logs["curriculum/tasks_finished"] == 1.0
    assert restart.tolist() == [False, True, False, True]
    assert 0.0 <= logs["curriculum/fraction_real"] <= 1.0 and logs["curriculum/task_path_length"] >= 10.0


def test_path_length_is_logged_every_interval_and_the_count_survives_a_checkpoint(real_tasks):
    import dataclasses

    from gcl.curriculum.methods import CurriculumLogConfig

    cfg = dataclasses.replace(method_cfg("clutr"), log=CurriculumLogConfig(path_length_sample=2,
                                                                            path_length_interval=3))

    def logged(cur, iterations):
        out = []
        for _ in range(iterations):
            step(cur.transform, [1.0] * 4, done_envs=[0, 1, 2, 3])  # both slots finish: new tasks are given
            logs, restart = cur.update()
            reset(cur.transform, restart.nonzero().flatten().tolist())  # the envs start on them
            out.append("curriculum/task_path_length" in logs)
        return out

    cur = build_curriculum(cfg, real_tasks, num_slots=2, device="cpu", seed=0)
    cur.transform._reset_env_preprocess(None)
    assert logged(cur, 4) == [True, False, False, True]
    resumed = build_curriculum(cfg, real_tasks, num_slots=2, device="cpu", seed=0)
    resumed.load_state_dict(cur.state_dict())
    assert logged(resumed, 3) == logged(cur, 3) == [False, False, True]


def test_gcl_grounding_frequency_end_to_end(real_tasks):
    cur = build_curriculum(method_cfg("gcl"), real_tasks, num_slots=8, device="cpu", seed=0)
    drawn = cur.sampler.sample(torch.arange(2000) % 8)
    frac = float(drawn["is_real"].float().mean())
    assert abs(frac - 0.5) < 4 * (0.25 / 2000) ** 0.5
    real = torch.from_numpy(real_tasks.grids)
    is_train_task = (drawn["task"][:, None] == real[None]).flatten(2).all(-1).any(-1)
    assert is_train_task[drawn["is_real"]].all()


def test_bad_method_configs_are_user_errors(real_tasks):
    with pytest.raises(UserError, match="method.samplr"):
        compose(["method.samplr=uniform"])
    with pytest.raises(SettingError, match="needs antagonist"):
        MethodConfig(name="x", sampler="teacher")
    with pytest.raises(UserError, match="no such VAE checkpoint"):
        build_curriculum(MethodConfig(name="x", sampler="teacher", antagonist=True,
                                      vae=VAEDecoderConfig(checkpoint="/nonexistent/vae.pt")), real_tasks, 2)


def test_curriculum_state_round_trips(real_tasks):
    cfg = method_cfg("gcl")
    cur = build_curriculum(cfg, real_tasks, num_slots=2, seed=0)
    cur.transform._reset_env_preprocess(None)
    cur.set_progress(0.4)
    state = cur.state_dict()
    other = build_curriculum(cfg, real_tasks, num_slots=2, seed=7)
    other.load_state_dict(state)
    assert torch.equal(other.snapshot(2), cur.snapshot(2)) and other.progress == 0.4
    torch.manual_seed(0)
    a = cur.sampler.sample(torch.arange(2))["task"]
    torch.manual_seed(0)
    b = other.sampler.sample(torch.arange(2))["task"]
    assert torch.equal(a, b)
    with pytest.raises(UserError, match="is for method"):
        build_curriculum(method_cfg("clutr"), real_tasks, 2).load_state_dict(state)


def test_gcl_curriculum_drives_barn_env_through_torchrl(real_tasks):
    from torchrl.envs import TransformedEnv

    from barn_nav.env import BarnNavEnv

    cur = build_curriculum(method_cfg("gcl"), real_tasks, num_slots=2, device="cpu", seed=0)
    env = TransformedEnv(BarnNavEnv(cur.num_envs, backend="mujoco", tasks=real_tasks, seed=0), cur.transform)
    td = env.reset()
    base, transform = env.base_env, cur.transform
    # every env got its slot's task: a real one as its pool row, a generated one as a grid (row -1)
    assert torch.equal(base.current_task_index, transform.slot_index.repeat(2))
    assert torch.equal(base.current_tasks, transform.slot_task[torch.arange(4) % 2])
    gen = torch.Generator().manual_seed(0)
    for _ in range(10):
        td["action"] = torch.stack(
            [torch.rand(4, generator=gen) * 2.0, torch.rand(4, generator=gen) * 2.0 - 1.0], -1)
        td = env.step_and_maybe_reset(td)[1]
    assert torch.allclose(transform.episode_return, td["episode_reward"].reshape(-1), atol=1e-4)
