"""Seeds as a batch dimension: a run of 2 seeds gives each seed what that seed's run alone gives.

The seeds share the env batch and every forward/backward; each keeps its own networks, Adam state,
clip, shuffling, action noise, curriculum and host RNG streams (``gcl.trainer`` module docstring).
The arithmetic of a seed is the same alone and batched except where a vectorised CPU kernel
rounds a tensor's tail differently (Adam's fused multiply-adds), so weights agree to float
rounding (``ATOL``), and every logged metric that is not a timing agrees to ``RTOL``.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from gcl.config import compose
from gcl.errors import UserError
from gcl.trainer import Trainer

from test_trainer import TINY

RTOL, ATOL = 1e-4, 1e-5


def rows_of(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def train(overrides, until=None):
    trainer = Trainer(compose([*TINY, "trainer.torch_threads=1", *overrides]))
    try:
        trainer.train(until)
    finally:
        trainer.close()
    return trainer


def assert_same_metrics(alone, batched):
    assert len(alone) == len(batched)
    for a, b in zip(alone, batched):
        for key, value in a.items():
            if key.startswith("perf/") and not key.endswith("env_steps"):
                continue  # timings
            if value in ("", "nan") or b[key] in ("", "nan"):
                assert value == b[key], key
            else:
                assert float(b[key]) == pytest.approx(float(value), rel=RTOL, abs=ATOL), key


def assert_same_weights(alone: dict, batched: dict):
    for part in ("actor", "critic"):
        for key, value in alone[part].items():
            torch.testing.assert_close(batched[part][key], value, rtol=RTOL, atol=ATOL, msg=f"{part}.{key}")


@pytest.mark.parametrize("method", ["base_rl", "gcl"])
def test_two_seeds_batched_train_each_seed_as_alone(method, taskset_path, tmp_path):
    common = [f"env.taskset={taskset_path}", f"method={method}", "trainer.iterations=3", "trainer.eval_interval=2"]
    batched = train([*common, "seeds=[3,5]", f"run_dir={tmp_path / 'both'}"])
    assert batched.num_envs == 2 * batched.num_slots * (2 if method == "gcl" else 1)
    for seed in (3, 5):
        alone = train([*common, f"seed={seed}", f"run_dir={tmp_path / f'alone{seed}'}"])
        mine, theirs = tmp_path / "both" / f"s{seed}", tmp_path / f"alone{seed}"
        assert_same_metrics(rows_of(theirs / "metrics.csv"), rows_of(mine / "metrics.csv"))
        state_alone = torch.load(theirs / "checkpoints" / "last.pt", weights_only=False)
        state_batched = torch.load(mine / "checkpoints" / "last.pt", weights_only=False)
        for agent in ("student", "antagonist") if method == "gcl" else ("student",):
            assert_same_weights(state_alone[agent], state_batched[agent])
        test_alone = json.loads((theirs / "eval" / "test.json").read_text())["summary"]
        test_batched = json.loads((mine / "eval" / "test.json").read_text())["summary"]
        assert test_batched.keys() == test_alone.keys()
        for key, value in test_alone.items():
            assert test_batched[key] == (value if value is None else pytest.approx(value, rel=RTOL, abs=ATOL)), key
        assert (mine / "config.yaml").is_file() and (mine / "media" / "tasks_100.png").is_file()
    # the seeds really differ
    assert rows_of(tmp_path / "both" / "s3" / "metrics.csv")[-1]["student/loss_critic"] != \
        rows_of(tmp_path / "both" / "s5" / "metrics.csv")[-1]["student/loss_critic"]


def test_a_stopped_batched_run_resumes_as_if_never_stopped(taskset_path, tmp_path):
    common = [f"env.taskset={taskset_path}", "method=gcl", "trainer.iterations=3", "seeds=[0,1]"]
    train([*common, f"run_dir={tmp_path / 'straight'}"])
    first = train([*common, f"run_dir={tmp_path / 'stopped'}"], until=1)
    assert not first.finished and first.iteration == 1
    resumed = train([f"resume={tmp_path / 'stopped'}"])
    assert resumed.finished and resumed.seeds == [0, 1]
    for seed in (0, 1):
        assert rows_of(tmp_path / "stopped" / f"s{seed}" / "metrics.csv")[1:] and all(
            row_a == row_b or all(k.startswith("perf/") or row_a[k] == row_b[k] for k in row_a)
            for row_a, row_b in zip(rows_of(tmp_path / "straight" / f"s{seed}" / "metrics.csv"),
                                    rows_of(tmp_path / "stopped" / f"s{seed}" / "metrics.csv")))
        a = torch.load(tmp_path / "straight" / f"s{seed}" / "checkpoints" / "last.pt", weights_only=False)
        b = torch.load(tmp_path / "stopped" / f"s{seed}" / "checkpoints" / "last.pt", weights_only=False)
        for key, value in a["student"]["actor"].items():
            assert torch.equal(value, b["student"]["actor"][key]), key
    # one seed of a batched run is a run directory of its own: it resumes (here: evaluates) alone
    alone = Trainer(compose([f"resume={tmp_path / 'stopped' / 's1'}"]))
    try:
        assert alone.seeds == [1] and alone.finished
        result = alone.evaluate_split("val", max_maps=1)
        assert result.summary["episodes"] == 1
    finally:
        alone.close()


@pytest.mark.parametrize("seeds, message", [("[1,1]", "must be distinct seeds"), ("[]", "must not be empty")])
def test_bad_seeds_are_clear_errors(seeds, message, taskset_path, tmp_path):
    with pytest.raises(UserError, match=message):
        Trainer(compose([*TINY, f"env.taskset={taskset_path}", f"seeds={seeds}", f"run_dir={tmp_path / 'run'}"]))
    assert not (tmp_path / "run").exists()


def test_episode_stats_are_per_seed():
    from tensordict import TensorDict

    from gcl.env_stack import episode_stats

    done = torch.tensor([[True, False], [False, False], [True, True], [False, True]]).unsqueeze(-1)
    nxt = TensorDict({"done": done, **{k: torch.arange(8.0).reshape(4, 2, 1) for k in
                                       ("episode_reward", "success", "collision", "progress", "step_count")}}, [4, 2])
    stats = episode_stats(TensorDict({"next": nxt}, [4, 2]), num_seeds=2)
    assert [s["episodes"] for s in stats] == [1, 3]
    assert stats[0]["return"] == 0.0 and stats[1]["return"] == pytest.approx((4 + 5 + 7) / 3)
    nxt["done"] = torch.zeros_like(done)
    assert np.isnan(episode_stats(TensorDict({"next": nxt}, [4, 2]), 2)[0]["return"])


def test_the_curriculum_beside_the_update_computes_the_same(taskset_path, tmp_path):
    """``trainer.overlap_curriculum``: the curricula's update in a second thread while the agents' PPO updates
    run changes nothing but time: the same metrics, the same weights (student, antagonist, teachers), bit for bit."""
    common = [f"env.taskset={taskset_path}", "method=gcl", "trainer.iterations=4", "seeds=[0,1]"]
    train([*common, f"run_dir={tmp_path / 'serial'}"])
    overlapped = train([*common, "trainer.overlap_curriculum=true", f"run_dir={tmp_path / 'overlap'}"])
    assert overlapped._curriculum_thread is not None  # the thread did run (from the second iteration on)
    for seed in (0, 1):
        serial, overlap = (rows_of(tmp_path / run / f"s{seed}" / "metrics.csv") for run in ("serial", "overlap"))
        assert len(serial) == len(overlap) == 4
        for a, b in zip(serial, overlap):
            assert {k: v for k, v in a.items() if not k.startswith("perf/")} == \
                   {k: v for k, v in b.items() if not k.startswith("perf/")}
        a, b = (torch.load(tmp_path / run / f"s{seed}" / "checkpoints" / "last.pt", weights_only=False)
                for run in ("serial", "overlap"))
        for agent in ("student", "antagonist"):
            for part in ("actor", "critic"):
                for key, value in a[agent][part].items():
                    assert torch.equal(value, b[agent][part][key]), (agent, part, key)
        teacher_a = a["env"]["curriculum"]["sampler"]["generated"]["teacher"]["agent"]
        teacher_b = b["env"]["curriculum"]["sampler"]["generated"]["teacher"]["agent"]
        for key, value in teacher_a["actor"].items():
            assert torch.equal(value, teacher_b["actor"][key]), key
