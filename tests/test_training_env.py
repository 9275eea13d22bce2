"""The env stack training steps (``CurriculumEnv``): host reads per step, the calls ``gcl bench env`` makes,
and its equality with the curriculum transform on TorchRL's own path."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv

from barn_nav.env import BarnNavEnv
from barn_nav.sim.config import SimConfig
from barn_nav.sim.mujoco_backend import MujocoBackend
from gcl.config import compose
from gcl.env_stack import CurriculumEnv
from gcl.trainer import Trainer

TINY = [
    "preset=smoke", "env.num_envs=2", "env.sim.time_limit_s=3", "env.train_time_limit_s=0.9", "trainer.frames_per_env=12",
    "trainer.eval_interval=0", "trainer.checkpoint_interval=0", "trainer.progress_bar=false",
    "trainer.torch_threads=1", "trainer.final_test=false", "ppo.minibatch_size=12", "ppo.epochs=1",
    "model.conv_channels=[4]", "model.hidden=[32]",
]

#: the backend methods that simulate
BACKEND_CALLS = ("step", "step_and_reset", "reset", "restart")


@pytest.fixture
def backend_calls(monkeypatch):
    """Counts of the calls the env makes to the mujoco backend's simulating methods (the real methods, counted
    on the way in; a method's calls of another are its own business)."""
    counts, depth = dict.fromkeys(BACKEND_CALLS, 0), [0]
    for name in BACKEND_CALLS:
        method = getattr(MujocoBackend, name)

        def counted(self, *args, _method=method, _name=name, **kwargs):
            counts[_name] += depth[0] == 0
            depth[0] += 1
            try:
                return _method(self, *args, **kwargs)
            finally:
                depth[0] -= 1

        monkeypatch.setattr(MujocoBackend, name, counted)
    return counts


@pytest.mark.parametrize("method, seeds", [("base_rl", None), ("gcl", None), ("gcl", "[0,1]")])
def test_a_training_step_reads_nothing_on_the_host(taskset_path, tmp_path, host_reads, method, seeds):
    """The env stack's step and the policy read no value on the host (the action check aside: one per step when
    on); a PPO update reads two values, whatever its epochs (the most truncated steps of a seed, which sizes
    their critic pass, and the NaN guard; its GAE reads none), and copies its scalars once; an iteration's other
    reads are the boundary's (logging, the curriculum's tables, the restarts' reset)."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    trainer = Trainer(compose([*TINY, f"env.taskset={taskset_path}", f"method={method}", "ppo.epochs=3",
                               f"run_dir={tmp_path / 'run'}", "trainer.iterations=3",
                               *([f"seeds={seeds}"] if seeds else [])]))
    try:
        agents = 2 if trainer.antagonist is not None else 1
        for check, per_step in ((True, 1), (False, 0)):
            trainer.base_env.check_actions = check
            td, reads, policy_reads, restarts = trainer.env.td, 0, 0, 0
            for _ in range(12):
                with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                    with host_reads() as counter:
                        td = trainer.policy(td)
                    policy_reads += counter.count
                    with host_reads() as counter:
                        step, td = trainer.env.step_and_maybe_reset(td)
                    reads += counter.count
                restarts += int(step["next", "done"].sum())
            trainer.env.td = td
            assert restarts >= 2  # episodes ended and restarted inside the steps
            assert reads == 12 * per_step
            assert policy_reads == 0
        batch = trainer.env.collect(trainer.policy, 12)
        with host_reads() as counter:
            trainer.student.update(batch[: trainer.num_seeds * trainer.num_slots])
        assert counter.count == 2  # (and one copy of the scalars to the host at the end)
        with host_reads() as counter:  # a boundary's restart of every env: its checks and TorchRL's merge
            trainer.env.reset(torch.ones(trainer.num_envs, dtype=torch.bool))
        assert counter.count <= 6
        with host_reads() as counter:
            trainer.iterate()
        print(f"{method}: per step: env stack 0, policy 0; per iteration {counter.count}")
    finally:
        trainer.close()


def test_bench_env_makes_the_backend_calls_of_a_training_step(taskset_path, tmp_path, backend_calls):
    """``gcl bench env`` times the stack training steps: per step one ``step_and_reset``, nothing else."""
    from barn_nav.bench import bench_env
    from gcl.bench import training_stack

    trainer = Trainer(compose([*TINY, f"env.taskset={taskset_path}", f"run_dir={tmp_path / 'run'}",
                                      "trainer.iterations=1"]))
    try:
        assert isinstance(trainer.env, CurriculumEnv) and trainer.env.env is trainer.base_env
        backend_calls.update(dict.fromkeys(BACKEND_CALLS, 0))
        trainer.env.collect(trainer.policy, 12)
        train = dict(backend_calls)
    finally:
        trainer.close()
    backend_calls.update(dict.fromkeys(BACKEND_CALLS, 0))
    result = bench_env(backend="mujoco", num_envs=4, steps=7, warmup_steps=2, stack=training_stack)
    assert result.steps_per_s > 0
    bench = dict(backend_calls)
    assert train == {"step": 0, "step_and_reset": 12, "reset": 0, "restart": 0}
    # the bench's reset (one restart on pool rows), its compiling step, warm-up and timed steps
    assert bench == {"step": 0, "step_and_reset": 1 + 2 + 7, "reset": 0, "restart": 1}


def test_the_stack_is_the_curriculum_transform_on_torchrl_s_path(real_tasks_small):
    """``CurriculumEnv`` (restarts inside the env's step, rows given before it) and ``TransformedEnv`` with the
    same transform (TorchRL's step, then a reset that the transform fills) give the same episodes, tasks and
    scores, across an iteration boundary where slots get new tasks (GCL: teacher, grounding, two agents)."""
    from gcl.config import compose, validate
    from gcl.curriculum import build_curriculum

    cfg = validate(compose(["method=gcl"])).method
    n_slots, steps = 2, 30
    runs = []
    for stack in ("ours", "torchrl"):
        torch.manual_seed(0)
        curriculum = build_curriculum(cfg, real_tasks_small, n_slots, "cpu", seed=0)
        env = BarnNavEnv(2 * n_slots, backend="mujoco", tasks=real_tasks_small, sim=SimConfig(time_limit_s=1.5),
                         seed=0)
        if stack == "ours":
            driver = CurriculumEnv(env, curriculum)
            td = driver.reset()
        else:
            driver = TransformedEnv(env, curriculum.transform)
            td = driver.reset()
        out, logs = [], []
        for t in range(steps):
            td["action"] = torch.tensor([[1.5, 0.4], [2.0, 0.0], [1.0, -0.3], [2.0, 0.2]])
            step, td = driver.step_and_maybe_reset(td)
            out.append(step["next"].select("pose", "lidar", "reward", "done", "episode_reward").clone())
            if t % 10 == 9:  # an iteration boundary
                scalars, restart = curriculum.update()
                logs.append({k: v for k, v in scalars.items() if k.startswith("curriculum/")})
                if restart is not None:
                    if stack == "ours":
                        td = driver.reset(restart)
                    else:
                        td = driver.reset(td.set("_reset", restart.unsqueeze(-1)))
        runs.append((torch.stack(out), logs, env.current_tasks, curriculum.transform.slot_task.clone()))
    (a, logs_a, tasks_a, slots_a), (b, logs_b, tasks_b, slots_b) = runs
    assert (a["done"].sum() >= 4) and any(log.get("curriculum/tasks_finished", 0) for log in logs_a)
    assert (a == b).all() and logs_a == logs_b
    assert torch.equal(tasks_a, tasks_b) and torch.equal(slots_a, slots_b)


@pytest.fixture(scope="module")
def real_tasks_small():
    from barn_nav.maps.dataset import default_taskset

    return default_taskset().subset("train")[:12]


def test_the_stack_checks_its_sizes():
    from gcl.bench import env_stack

    stack = env_stack("mujoco", num_envs=2, seed=0)
    with pytest.raises(ValueError, match="the env has 3 envs, the curriculum 2"):
        CurriculumEnv(BarnNavEnv(3, backend="mujoco"), stack.curricula)
    td = stack.reset()
    assert td["task_index"].shape == (2,) and (td["task_index"] >= 0).all()
    assert torch.equal(stack.env.current_task_index, stack.transforms[0].slot_index)
    state = stack.state_dict()
    td["action"] = torch.zeros(2, 2)
    first = stack.step_and_maybe_reset(td.clone())
    stack.load_state_dict(state)
    second = stack.step_and_maybe_reset(TensorDict(state["td"], [2]).set("action", torch.zeros(2, 2)))
    assert (first[0]["next"] == second[0]["next"]).all()
