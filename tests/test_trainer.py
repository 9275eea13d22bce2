"""The training loop on the real CPU (mujoco) simulator with tiny sizes: artefacts, exact resume, errors."""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from barn_nav.sim.config import RewardConfig, SimConfig
from gcl.config import compose
from gcl.errors import UserError
from gcl.trainer import Trainer

TINY = [
    "preset=smoke", "env.num_envs=2", "env.sim.time_limit_s=3", "trainer.iterations=4", "trainer.frames_per_env=12",
    "trainer.eval_interval=2", "trainer.eval_max_maps=2", "trainer.checkpoint_interval=2",
    "trainer.progress_bar=false", "trainer.torch_threads=1", "trainer.snapshot_tasks=2",
    "ppo.minibatch_size=12", "ppo.epochs=2", "model.conv_channels=[4]", "model.hidden=[32]",
]


def tiny_cfg(taskset_path, *overrides):
    return compose([*TINY, f"env.taskset={taskset_path}", *overrides])


def read_metrics(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def run(cfg, until=None):
    trainer = Trainer(cfg)
    try:
        scalars = trainer.train(until)
    finally:
        trainer.close()
    return trainer, scalars


def test_env_config_carries_the_simulator_defaults():
    env = compose(["preset=paper"]).env  # a preset that leaves the simulator alone
    as_yaml = lambda cfg: {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(cfg).items()}
    assert OmegaConf.to_container(env.sim) == as_yaml(SimConfig())
    assert OmegaConf.to_container(env.reward) == as_yaml(RewardConfig())


def test_tiny_run_writes_its_artefacts(taskset_path, tmp_path):
    trainer, scalars = run(tiny_cfg(taskset_path, f"run_dir={tmp_path / 'run'}"))
    root = tmp_path / "run"
    rows = read_metrics(root / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4]
    assert [int(r["frames"]) for r in rows] == [24, 48, 72, 96]
    assert rows[1]["val/success_rate"] != "" and rows[0]["val/success_rate"] == ""
    for key in ("student/loss_objective", "student/entropy", "perf/env_steps_per_s", "curriculum/tasks_given"):
        assert np.isfinite(float(rows[-1][key])), key
    test = json.loads((root / "eval" / "test.json").read_text())
    assert test["summary"]["episodes"] == 8 and test["split"] == "test"
    assert scalars["test/episodes"] == 8
    assert (root / "eval" / "test.md").read_text().startswith("Evaluation on split `test`")
    assert sorted(p.name for p in (root / "media").iterdir()) == [
        f"tasks_{mark}.{ext}" for mark in ("025", "050", "075", "100") for ext in ("npz", "png")]
    assert np.load(root / "media" / "tasks_100.npz")["grids"].shape[1:] == (30, 30)
    assert OmegaConf.load(root / "config.yaml").trainer.iterations == 4
    assert "commit" in json.loads((root / "meta.json").read_text())["git"]
    state = torch.load(root / "checkpoints" / "last.pt", weights_only=False)
    assert state["iteration"] == 4 and state["frames"] == 96


def test_train_time_limit_shortens_training_episodes_only(taskset_path, tmp_path):
    trainer = Trainer(tiny_cfg(taskset_path, f"run_dir={tmp_path / 'run'}", "env.train_time_limit_s=0.6"))
    try:
        batch = trainer.env.collect(trainer.policy, 12)  # 12 steps per env: every training episode ends by step 4
        assert int(batch["next", "step_count"].max()) <= 4
        assert trainer.base_env.sim.max_steps == 4
        trainer.evaluate_split("val", max_maps=1)
        (eval_env,) = trainer._eval_envs.values()
        assert eval_env.sim.max_steps == SimConfig(time_limit_s=3).max_steps == 20  # env.sim.time_limit_s
    finally:
        trainer.close()


@pytest.mark.parametrize("method", ["base_rl", "gcl"])
def test_stopped_and_resumed_run_matches_an_uninterrupted_one(taskset_path, tmp_path, method):
    """Bit for bit on the CPU: metrics, test evaluation and weights; GCL's teacher, task slots and restarts too."""
    straight, _ = run(tiny_cfg(taskset_path, f"method={method}", f"run_dir={tmp_path / 'a'}"))
    first, _ = run(tiny_cfg(taskset_path, f"method={method}", f"run_dir={tmp_path / 'b'}"), until=2)
    assert first.iteration == 2 and not (tmp_path / "b" / "eval").exists()
    resumed, _ = run(compose([f"resume={tmp_path / 'b'}"]))
    assert resumed.iteration == 4

    def comparable(root):
        return [{k: v for k, v in row.items() if not k.startswith("perf/")}
                for row in read_metrics(root / "metrics.csv")]

    assert comparable(tmp_path / "a") == comparable(tmp_path / "b")
    assert sum(float(row["curriculum/tasks_finished"] or 0) for row in comparable(tmp_path / "a")) > 0
    eval_a = json.loads((tmp_path / "a" / "eval" / "test.json").read_text())
    eval_b = json.loads((tmp_path / "b" / "eval" / "test.json").read_text())
    assert eval_a == eval_b
    for pa, pb in zip(straight.student.actor.parameters(), resumed.student.actor.parameters()):
        assert torch.equal(pa, pb)
    if method == "gcl":
        teacher = lambda t: t.curriculum.sampler.generated.teacher  # noqa: E731
        for pa, pb in zip(teacher(straight).agent.actor.parameters(), teacher(resumed).agent.actor.parameters()):
            assert torch.equal(pa, pb)
        assert torch.equal(straight.curriculum.transform.slot_task, resumed.curriculum.transform.slot_task)


def test_existing_run_dir_is_an_error(taskset_path, tmp_path):
    (tmp_path / "taken").mkdir()
    with pytest.raises(UserError, match="run directory already exists"):
        Trainer(tiny_cfg(taskset_path, f"run_dir={tmp_path / 'taken'}"))


def test_resume_without_checkpoint_is_an_error(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.yaml").write_text("seed: 0\n")
    with pytest.raises(UserError, match="no checkpoint"):
        Trainer(compose([f"resume={tmp_path / 'run'}"]))
    with pytest.raises(UserError, match="no such run directory"):
        Trainer(compose([f"resume={tmp_path / 'absent'}"]))


def test_nan_reward_stops_with_a_clear_error_and_keeps_the_checkpoint(taskset_path, tmp_path):
    cfg = tiny_cfg(taskset_path, f"run_dir={tmp_path / 'run'}", "env.reward.time=nan")
    with pytest.raises(UserError, match=r"student: PPO loss is nan .* no checkpoint had been saved yet"):
        run(cfg)
    assert not (tmp_path / "run" / "checkpoints" / "last.pt").exists()  # nothing good to keep yet


def test_gcl_method_trains_student_and_antagonist(taskset_path, tmp_path):
    cfg = tiny_cfg(taskset_path, "method=gcl", f"run_dir={tmp_path / 'run'}", "trainer.iterations=2",
                   "trainer.eval_interval=0", "trainer.final_test=false")
    trainer, scalars = run(cfg)
    assert trainer.num_envs == 4 and trainer.antagonist is not None
    assert np.isfinite(scalars["student/loss_critic"]) and np.isfinite(scalars["antagonist/loss_critic"])
    student = torch.cat([p.flatten() for p in trainer.student.actor.parameters()])
    antagonist = torch.cat([p.flatten() for p in trainer.antagonist.actor.parameters()])
    assert not torch.equal(student, antagonist)


def test_wandb_offline_run_is_written_under_the_run_dir(taskset_path, tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_SILENT", "true")
    # wandb's console capture patches the process's stdout/stderr for good; pytest closes the files it patched
    monkeypatch.setenv("WANDB_CONSOLE", "off")
    run(tiny_cfg(taskset_path, f"run_dir={tmp_path / 'run'}", "logger=wandb", "trainer.iterations=2"))
    offline = list((tmp_path / "run" / "wandb").rglob("*.wandb"))
    assert offline, "no offline W&B run file was written"
    assert offline[0].stat().st_size > 0


def test_time_budget_stops_the_run_unfinished_and_resume_finishes_it(taskset_path, tmp_path):
    """Wall time stops a run (checkpoint, no final test) but never moves its schedules: those follow iterations."""
    trainer, scalars = run(tiny_cfg(taskset_path, f"run_dir={tmp_path / 'run'}", "trainer.iterations=6",
                                    "trainer.time_budget_s=0.01", "ppo.anneal_lr=true"))
    assert trainer.iteration == 1 and not trainer.finished and "test/episodes" not in scalars
    assert not (tmp_path / "run" / "eval" / "test.json").exists()
    assert scalars["student/lr"] == pytest.approx(3e-4)  # progress 0 at the first iteration, whatever its wall time
    resumed, scalars = run(compose([f"resume={tmp_path / 'run'}"]), until=3)
    assert resumed.iteration == 2  # the budget is spent: one more iteration, then it stops again
    assert scalars["student/lr"] == pytest.approx(3e-4 * (1 - 1 / 6))


@pytest.mark.parametrize("method", ["base_rl", "manual_cl", "clutr", "gcl", "gcl_wo_real", "gcl_wo_task",
                                    "gcl_wo_perf"])
def test_every_method_runs_end_to_end_on_the_cpu(method, taskset_path, tmp_path):
    """``preset=smoke`` sized down: collect, update, curriculum update, validation and the final test."""
    trainer, scalars = run(tiny_cfg(taskset_path, f"method={method}", f"run_dir={tmp_path / 'run'}",
                                    "trainer.iterations=2"))
    assert trainer.iteration == 2 and scalars["test/episodes"] == 8
    assert (trainer.antagonist is not None) == (method not in ("base_rl", "manual_cl"))
    assert np.isfinite(scalars["student/loss_objective"])
    if trainer.antagonist is not None:
        assert np.isfinite(scalars["antagonist/loss_objective"])


def test_compiled_update_and_policy_train_like_the_eager_run(taskset_path, tmp_path):
    from torch._dynamo.utils import counters

    eager, _ = run(tiny_cfg(taskset_path, f"run_dir={tmp_path / 'eager'}", "trainer.iterations=2"))
    counters.clear()
    compiled, _ = run(tiny_cfg(taskset_path, f"run_dir={tmp_path / 'compiled'}", "trainer.iterations=2",
                               "compile.update=true", "compile.policy=true", "compile.backend=aot_eager"))
    rows_eager, rows_compiled = read_metrics(tmp_path / "eager" / "metrics.csv"), \
        read_metrics(tmp_path / "compiled" / "metrics.csv")
    assert counters["stats"]["unique_graphs"] >= 2  # the policy and the minibatch loss were traced
    for a, b in zip(rows_eager, rows_compiled):
        for key in ("student/loss_critic", "student/grad_norm", "train/return", "train/episodes", "frames"):
            assert float(b[key]) == pytest.approx(float(a[key]), rel=1e-3, abs=1e-5, nan_ok=True), key
    for pa, pb in zip(eager.student.actor.parameters(), compiled.student.actor.parameters()):
        torch.testing.assert_close(pa, pb, rtol=1e-3, atol=1e-5)


@pytest.mark.parametrize("override, message", [
    ("compile.mode=fastest", "invalid compile.mode='fastest': must be one of default, reduce-overhead"),
    ("compile.backend=nope", "invalid compile.backend='nope': must be one of"),
    ("compile.cudagraphs=true", "invalid compile.cudagraphs=True: needs a CUDA device; the env runs on cpu"),
    ("compile.tf32=true", "invalid compile.tf32=True: needs a CUDA device; the env runs on cpu"),
    ("compile.policy=true compile.cudagraphs=true",
     r"invalid compile.policy=True: cannot be combined with compile.cudagraphs=true"),
])
def test_bad_compile_settings_are_clear_errors_and_write_nothing(taskset_path, tmp_path, override, message):
    with pytest.raises(UserError, match=message):
        Trainer(tiny_cfg(taskset_path, f"run_dir={tmp_path / 'run'}", *override.split()))
    assert not (tmp_path / "run").exists()
