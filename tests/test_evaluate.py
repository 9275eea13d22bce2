"""Evaluation metrics on hand-computed cases, the task splits, and a real evaluation rollout."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from torchrl.collectors import RandomPolicy

from barn_nav.maps import TaskError
from barn_nav.maps.generator import generate_taskset
from barn_nav.maps.paths import shortest_paths
from barn_nav.sim.config import SettingError
from gcl.env_factory import make_base_env, task_splits
from gcl.evaluate import barn_score, evaluate, summarize

CONTROL_DT = 0.15


def small_taskset(n_per_pair: int = 2):
    """24 generated routable maps with path lengths; every third one is a test map."""
    ts = generate_taskset(seed=0, n_per_pair=n_per_pair, with_metrics=False)
    lengths, paths = shortest_paths(ts.grids)
    ts = ts.with_paths(paths)
    ts.path_length = lengths.astype(np.float32)
    ts.split = np.where(np.arange(len(ts)) % 3 == 2, 1, 0).astype(np.int8)
    return ts


def test_barn_score_hand_cases():
    # T_opt = 10 m / 2 m/s = 5 s; the time is clipped to [10 s, 40 s]
    steps = torch.tensor([20, 200 / 3, 400 / 3, 1000, 20]).round().long()  # 3 s, 10 s, 20 s, 150 s, 3 s
    success = torch.tensor([True, True, True, True, False])
    score = barn_score(success, steps, torch.full((5,), 10.0), CONTROL_DT)
    t = steps.double() * CONTROL_DT
    expected = [5 / 10, 5 / max(t[1].item(), 10), 5 / t[2].item(), 5 / 40, 0.0]
    assert score.tolist() == pytest.approx(expected)
    assert score[0] == 0.5 and score[3] == 0.125 and score[4] == 0.0


def test_summarize_hand_case():
    outcomes = {
        "success": torch.tensor([True, False, True, False]),
        "collision": torch.tensor([False, True, False, False]),
        "truncated": torch.tensor([False, False, False, True]),
        "progress": torch.tensor([1.0, 0.5, 1.0, 0.3]),
        "steps": torch.tensor([40, 10, 60, 666]),
        "reward": torch.tensor([20.0, -6.0, 19.0, 1.0]),
        "path_length": torch.tensor([12.0, 3.0, 12.0, 6.66]),
        "optimal_length": torch.tensor([10.0, 10.0, 12.0, 10.0]),
    }
    s = summarize(outcomes, CONTROL_DT)
    assert s["episodes"] == 4
    assert s["success_rate"] == pytest.approx(50.0)
    assert s["progress"] == pytest.approx(70.0)
    assert s["avg_steps"] == pytest.approx(50.0)  # successful episodes only
    assert s["avg_reward"] == pytest.approx(8.5)
    speeds = [12 / 6.0, 3 / 1.5, 12 / 9.0, 6.66 / 99.9]
    assert s["avg_speed"] == pytest.approx(np.mean(speeds))
    # success 1: T = 6 s, T_opt = 5 s -> 5 / 10; success 2: T = 9 s, T_opt = 6 s -> 6 / 12
    assert s["barn_score"] == pytest.approx((0.5 + 0.5) / 4)
    assert s["collision_rate"] == 25.0 and s["timeout_rate"] == 25.0


def test_avg_steps_is_nan_without_successes():
    outcomes = {k: torch.zeros(2, dtype=torch.bool) for k in ("success", "collision", "truncated")}
    outcomes.update(progress=torch.zeros(2), steps=torch.ones(2, dtype=torch.long), reward=torch.zeros(2),
                    path_length=torch.zeros(2), optimal_length=torch.full((2,), 10.0))
    assert math.isnan(summarize(outcomes, CONTROL_DT)["avg_steps"])


def test_task_splits_are_fixed_disjoint_and_keep_test_out():
    ts = small_taskset()
    a, b = task_splits(ts, 0.1, 0), task_splits(ts, 0.1, 0)
    assert len(a["val"]) == round(0.1 * 16) == 2 and len(a["train"]) == 14 and len(a["test"]) == 8
    assert list(a["val"].names) == list(b["val"].names)
    names = [set(a[s].names) for s in ("train", "val", "test")]
    assert not (names[0] & names[1]) and not (names[0] & names[2]) and not (names[1] & names[2])
    assert set(a["test"].names) == set(ts.subset("test").names)
    with pytest.raises(SettingError, match="val_fraction"):
        task_splits(ts, 1.0, 0)


def test_task_splits_of_a_small_set_still_validate_and_train():
    ts = small_taskset()[:4]
    ts.split = np.array([0, 0, 0, 1], np.int8)  # e.g. four imported worlds with a 0.75 train share
    splits = task_splits(ts, 0.1, 0)  # 0.1 * 3 rounds to 0; one map is held out all the same
    assert [len(splits[s]) for s in ("train", "val", "test")] == [2, 1, 1]
    assert [len(task_splits(ts, 0.0, 0)[s]) for s in ("train", "val")] == [3, 0]
    ts.split = np.array([0, 0, 1, 1], np.int8)
    assert [len(task_splits(ts, 0.9, 0)[s]) for s in ("train", "val")] == [1, 1]  # train keeps a map
    ts.split = np.array([0, 1, 1, 1], np.int8)
    with pytest.raises(TaskError, match="needs at least 2"):
        task_splits(ts, 0.1, 0)
    ts.split[:] = -1
    with pytest.raises(TaskError, match="no train split .*gcl maps import --split"):
        task_splits(ts, 0.1, 0)


def test_random_policy_evaluation_plays_each_map_once_per_episode():
    torch.manual_seed(0)
    ts = small_taskset()[:4]
    env = make_base_env({"backend": "mujoco", "sim": {"time_limit_s": 4.5}}, num_envs=8, tasks=ts.grids, seed=0)
    result = evaluate(RandomPolicy(env.action_spec), env, ts, episodes_per_map=2, split="test", policy_name="random")
    s = result.summary
    assert s["episodes"] == 8
    assert result.episodes["map"] == [n for n in ts.names for _ in range(2)]
    assert torch.equal(env.current_tasks, torch.as_tensor(ts.grids).repeat_interleave(2, 0))
    assert all(1 <= k <= 30 for k in result.episodes["steps"])  # 4.5 s / 0.15 s = 30 steps at most
    ends = np.array(result.episodes["success"]) | np.array(result.episodes["collision"]) \
        | np.array(result.episodes["truncated"])
    assert ends.all()
    assert 0.0 <= s["progress"] <= 100.0 and s["success_rate"] == 0.0  # 10 m in 4.5 s is out of reach
    assert "| Task Success (%) |" in result.to_markdown()
    # per difficulty p: the groups partition the episodes and average back to the summary
    groups = result.by_fill_prob
    assert set(groups) == {f"{p:g}" for p in np.unique(ts.fill_prob.round(3))}
    assert sum(g["episodes"] for g in groups.values()) == 8
    assert sum(g["episodes"] * g["progress"] for g in groups.values()) / 8 == pytest.approx(s["progress"])
    assert f"| {next(iter(groups))} | " in result.to_markdown()
    env.close()


def test_imported_maps_have_no_difficulty_groups():
    ts = small_taskset()[:2]
    ts.fill_prob = np.full(2, np.nan, np.float32)  # as for imported BARN worlds
    env = make_base_env({"backend": "mujoco", "sim": {"time_limit_s": 1.5}}, num_envs=2, tasks=ts.grids, seed=0)
    result = evaluate(RandomPolicy(env.action_spec), env, ts, split="all", tasks_name="own/worlds.npz")
    assert result.by_fill_prob == {} and "fill probability" not in result.to_markdown()
    saved = json.loads(result.to_json())
    assert saved["by_fill_prob"] == {} and saved["tasks"] == "own/worlds.npz" and saved["split"] == "all"
    # no success in 1.5 s: the average steps are undefined, null in JSON and '-' in the table
    assert result.summary["success_rate"] == 0.0 and saved["summary"]["avg_steps"] is None
    table = result.to_markdown()
    assert table.startswith("Evaluation on `own/worlds.npz` split `all` (2 episodes")
    assert "| Avg. Steps | - |" in table and "nan" not in table
    env.close()


def test_evaluation_env_size_must_match():
    ts = small_taskset()[:2]
    env = make_base_env({"backend": "mujoco"}, num_envs=3, tasks=ts.grids, seed=0)
    with pytest.raises(ValueError, match=r"expected \[2\]"):
        evaluate(RandomPolicy(env.action_spec), env, ts)
    env.close()
