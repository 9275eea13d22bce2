"""The envs and task splits of a run: the one home of the env factory that training, evaluation and
``gcl bench env`` share.

* :func:`load_taskset`: the run's task file (``env.taskset``; ``None``: the package default).
* :func:`task_splits`: its ``train`` / ``val`` / ``test`` splits (``env.val_fraction``, ``env.val_seed``).
* :func:`make_base_env`: a :class:`barn_nav.env.BarnNavEnv` from the ``env`` config group.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import numpy as np

from barn_nav.maps import TaskError, TaskSet
from barn_nav.sim.config import SettingError


def task_splits(taskset: TaskSet, val_fraction: float, val_seed: int) -> dict[str, TaskSet]:
    """``{"train", "val", "test"}`` of a task set.

    ``val`` is a fixed ``val_fraction`` of the train split (rounded, but at least one map
    when ``val_fraction > 0`` and at least one map stays in train), chosen by ``val_seed``
    (independent of the run seed, so every run validates on the same maps);
    ``train`` is the rest. ``test`` is the task set's test split, never trained on.
    """
    train_idx = taskset.split_indices("train")
    test_idx = taskset.split_indices("test")
    if len(train_idx) == 0:
        raise TaskError("the task set has no train split (give an imported set one with "
                        "gcl maps import --split)")
    if not 0.0 <= val_fraction < 1.0:
        raise SettingError("val_fraction", val_fraction, "must be in [0, 1)",
                           f"val_fraction must be in [0, 1), got {val_fraction}")
    n_val = int(round(val_fraction * len(train_idx)))
    if val_fraction > 0:
        if len(train_idx) < 2:
            raise TaskError(f"the train split has {len(train_idx)} map; holding validation maps out of it "
                            f"(val_fraction {val_fraction}) needs at least 2 (or set env.val_fraction=0)")
        n_val = min(max(n_val, 1), len(train_idx) - 1)  # a small set still validates, and still trains
    perm = np.random.default_rng(val_seed).permutation(len(train_idx))
    val_idx = np.sort(train_idx[perm[:n_val]])
    keep_idx = np.sort(train_idx[perm[n_val:]])
    return {"train": taskset[keep_idx], "val": taskset[val_idx], "test": taskset[test_idx]}


def load_taskset(path: str | None) -> TaskSet:
    """The task set of a run: a ``.npz`` file, or the package default when ``path`` is ``None``."""
    if path is None:
        from barn_nav.maps.dataset import default_taskset

        return default_taskset()
    return TaskSet.load(path)


# ---------------------------------------------------------------- environment
def make_base_env(env_cfg: Mapping[str, Any], num_envs: int, tasks, seed: int, time_limit_s: float | None = None):
    """A :class:`barn_nav.env.BarnNavEnv` from the ``env`` config group.

    Args:
        env_cfg: ``backend``, ``device`` (``null``: the backend default), ``sim`` and
            ``reward`` (overrides of ``SimConfig``/``RewardConfig``), ``check_actions``.
        num_envs: batch size.
        tasks: task pool of envs reset without a task.
        seed: env seed (task draws and backend).
        time_limit_s: episode time limit (s) replacing ``env.sim.time_limit_s`` (the trainer's
            ``env.train_time_limit_s``); ``None`` keeps the sim config's.
    """
    from barn_nav.env import BarnNavEnv
    from barn_nav.sim.config import RewardConfig, SimConfig

    sim = SimConfig.from_dict(env_cfg.get("sim"))
    if time_limit_s is not None:
        sim = dataclasses.replace(sim, time_limit_s=float(time_limit_s))
    return BarnNavEnv(
        num_envs=num_envs,
        backend=str(env_cfg["backend"]),
        device=env_cfg.get("device"),
        tasks=tasks,
        sim=sim,
        reward=RewardConfig.from_dict(env_cfg.get("reward")),
        seed=seed,
        check_actions=bool(env_cfg.get("check_actions", True)),
    )
