"""Evaluation of a navigation policy over every map of a split (the paper's test metrics).

One env per (map, episode); each env is given its map through the reset
``task`` key, all envs step together under the policy (deterministic actions
for trained policies) until every env has finished its first episode. The
finished episodes' outcomes give:

=================== ========================================================
key                 meaning
=================== ========================================================
``success_rate``    Task Success (%): episodes reaching the goal without collision
``progress``        Navigation Progress (%): mean fraction of start-goal distance covered
``avg_steps``       Avg. Steps over successful episodes (NaN when none succeeded: JSON
                    ``null``, ``-`` in the markdown table)
``avg_reward``      Avg. Reward: mean episode return
``avg_speed``       Avg. Speed (m/s): mean of ``path_length / (steps * control_dt)``
``barn_score``      BARN challenge metric: mean of
                    ``success * T_opt / clip(T, 2 T_opt, 8 T_opt)``, with
                    ``T_opt = task path length / 2 m/s`` and ``T = steps * control_dt``
``collision_rate``  % of episodes that ended in a collision
``timeout_rate``    % of episodes that hit the time limit
=================== ========================================================
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from barn_nav.maps import TaskError, TaskSet

#: BARN challenge reference speed (m/s) of ``T_opt``
BARN_OPTIMAL_SPEED = 2.0
#: BARN metric clip of the traversal time, in multiples of ``T_opt``
BARN_TIME_CLIP = (2.0, 8.0)

SPLITS = ("train", "val", "test")

#: metric keys in table order, with their display names
METRIC_NAMES: dict[str, str] = {
    "success_rate": "Task Success (%)",
    "progress": "Navigation Progress (%)",
    "avg_steps": "Avg. Steps",
    "avg_reward": "Avg. Reward",
    "avg_speed": "Avg. Speed (m/s)",
    "barn_score": "BARN score",
    "collision_rate": "Collision (%)",
    "timeout_rate": "Timeout (%)",
}


def load_actor(model_cfg: Mapping[str, Any], actor_state: Mapping[str, Any], env):
    """A trained actor (a checkpoint's ``state["student"]["actor"]``) for ``env``, on its device.

    Args:
        model_cfg: the run's ``model`` config (the architecture the weights belong to).
        actor_state: the actor's ``state_dict``.
        env: the env it will act in (its specs size the networks).
    """
    from gcl.models import make_agent_modules

    actor, _ = make_agent_modules(model_cfg, env)
    actor.load_state_dict(actor_state)
    return actor.to(env.device)


# -------------------------------------------------------------------- metrics
def barn_score(success: torch.Tensor, steps: torch.Tensor, optimal_length: torch.Tensor,
               control_dt: float) -> torch.Tensor:
    """Per-episode BARN metric ``success * T_opt / clip(T, 2 T_opt, 8 T_opt)``, ``[E]`` in [0, 0.5].

    Args:
        success: ``[E]`` bool.
        steps: ``[E]`` control steps of each episode.
        optimal_length: ``[E]`` the task's shortest path length (m); ``T_opt`` = length / 2 m/s.
        control_dt: seconds per control step.
    """
    t_opt = optimal_length.double() / BARN_OPTIMAL_SPEED
    t = steps.double() * control_dt
    lo, hi = BARN_TIME_CLIP
    score = t_opt / torch.minimum(torch.maximum(t, lo * t_opt), hi * t_opt)
    return torch.where(success.bool(), score, torch.zeros_like(score))


def summarize(outcomes: Mapping[str, torch.Tensor], control_dt: float) -> dict[str, float]:
    """The metrics table (module docstring) from per-episode outcomes.

    Args:
        outcomes: ``[E]`` tensors ``success``, ``collision``, ``truncated`` (bool),
            ``progress`` (fraction), ``steps`` (int), ``reward`` (return),
            ``path_length`` (m driven) and ``optimal_length`` (task shortest path, m).
        control_dt: seconds per control step.
    """
    success = outcomes["success"].bool()
    steps = outcomes["steps"].double()
    duration = (steps * control_dt).clamp_min(control_dt)
    speed = outcomes["path_length"].double() / duration
    return {
        "episodes": int(success.numel()),
        "success_rate": 100.0 * success.double().mean().item(),
        "progress": 100.0 * outcomes["progress"].double().mean().item(),
        "avg_steps": steps[success].mean().item() if success.any() else math.nan,
        "avg_reward": outcomes["reward"].double().mean().item(),
        "avg_speed": speed.mean().item(),
        "barn_score": barn_score(success, outcomes["steps"], outcomes["optimal_length"], control_dt).mean().item(),
        "collision_rate": 100.0 * outcomes["collision"].double().mean().item(),
        "timeout_rate": 100.0 * outcomes["truncated"].double().mean().item(),
    }


# ---------------------------------------------------------------- evaluation
#: metrics of the per-difficulty table (a subset of :data:`METRIC_NAMES`)
GROUP_METRICS: tuple[str, ...] = ("success_rate", "progress", "barn_score", "collision_rate", "timeout_rate")


def _finite_or_none(summary: Mapping[str, float]) -> dict[str, float | None]:
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in summary.items()}


def _cell(value: float) -> str:
    """A metric in a markdown table: two decimals, ``-`` for an undefined one (NaN)."""
    return "-" if math.isnan(value) else f"{value:.2f}"


@dataclasses.dataclass
class EvalResult:
    """Summary metrics plus the per-episode outcomes they came from.

    ``by_fill_prob`` holds the same summary per generator fill probability ``p`` (keys like
    ``"0.15"``), BARN's difficulty knob; it is empty when the maps were not generated (imported
    worlds have no ``p``). ``tasks`` names the task set the maps came from (a file path, or
    ``default``); ``None`` when not known.
    """

    split: str
    policy: str
    episodes_per_map: int
    summary: dict[str, float]
    episodes: dict[str, list]
    by_fill_prob: dict[str, dict[str, float]] = dataclasses.field(default_factory=dict)
    tasks: str | None = None

    def to_json(self) -> str:
        return json.dumps(
            {"tasks": self.tasks, "split": self.split, "policy": self.policy,
             "episodes_per_map": self.episodes_per_map,
             "summary": _finite_or_none(self.summary),
             "by_fill_prob": {p: _finite_or_none(s) for p, s in self.by_fill_prob.items()},
             "episodes": self.episodes},
            indent=2,
        )

    def to_markdown(self) -> str:
        where = f"`{self.tasks}` split `{self.split}`" if self.tasks else f"split `{self.split}`"
        head = f"Evaluation on {where} ({self.summary['episodes']} episodes, " \
               f"{self.episodes_per_map} per map), policy `{self.policy}`\n\n"
        rows = ["| Metric | Value |", "|---|---:|"]
        rows += [f"| {name} | {_cell(self.summary[key])} |" for key, name in METRIC_NAMES.items()]
        if self.by_fill_prob:
            rows += ["", "By generator fill probability p (BARN's difficulty):", "",
                     "| p | Episodes | " + " | ".join(METRIC_NAMES[k] for k in GROUP_METRICS) + " |",
                     "|---:|---:|" + "---:|" * len(GROUP_METRICS)]
            rows += [f"| {p} | {s['episodes']} | " + " | ".join(_cell(s[k]) for k in GROUP_METRICS) + " |"
                     for p, s in self.by_fill_prob.items()]
        return head + "\n".join(rows) + "\n"

    def save(self, out_dir: str | Path, stem: str) -> tuple[Path, Path]:
        """Write ``<stem>.json`` and ``<stem>.md`` into ``out_dir``."""
        from gcl.runs import write_text_atomic

        out_dir = Path(out_dir)
        return (write_text_atomic(out_dir / f"{stem}.json", self.to_json() + "\n"),
                write_text_atomic(out_dir / f"{stem}.md", self.to_markdown()))


@torch.no_grad()
def run_first_episodes(env, policy: Callable[[TensorDictBase], TensorDictBase], grids: torch.Tensor,
                       max_steps: int) -> dict[str, torch.Tensor]:
    """Step every env of ``env`` from a reset on ``grids`` until each has finished once.

    TorchRL's ``step`` (no restarts): an env that finished stays where it ended (``BarnNavEnv``; the
    ``mujoco`` backend skips its simulation) while the others go on.

    Args:
        env: a BarnNavEnv (or a TransformedEnv over one) with ``num_envs == len(grids)``.
        policy: maps a tensordict of observations to one with ``action``.
        grids: ``[E, 30, 30]`` bool, env i's task.
        max_steps: safety bound on the loop (the env's time limit ends episodes first).

    Returns:
        ``[E]`` CPU tensors ``success``, ``collision``, ``truncated``, ``progress``,
        ``steps``, ``reward``, ``path_length`` of each env's first episode.
    """
    n = grids.shape[0]
    dev = env.device
    td = env.reset(TensorDict({"task": grids.to(dev)}, batch_size=env.batch_size, device=dev))
    finished = torch.zeros(n, dtype=torch.bool, device=dev)
    ret = torch.zeros(n, dtype=torch.float64, device=dev)
    out = {k: torch.zeros(n, dtype=torch.bool, device=dev) for k in ("success", "collision", "truncated")}
    out.update(progress=torch.zeros(n, device=dev), path_length=torch.zeros(n, device=dev),
               steps=torch.zeros(n, dtype=torch.int64, device=dev))
    for _ in range(max_steps + 1):
        td = env.step(policy(td))
        nxt = td["next"]
        live = ~finished
        ret += torch.where(live, nxt["reward"].reshape(n).double(), 0.0)
        done = nxt["done"].reshape(n) & live
        for key, src in (("success", "success"), ("collision", "collision"), ("truncated", "truncated"),
                         ("progress", "progress"), ("path_length", "path_length"), ("steps", "step_count")):
            out[key] = torch.where(done, nxt[src].reshape(n).to(out[key].dtype), out[key])
        finished |= done
        if bool(finished.all()):  # the loop's one host read per step
            break
        td = step_mdp(td)
    if not bool(finished.all()):
        raise RuntimeError(f"{int((~finished).sum())} evaluation episodes did not end within {max_steps} steps")
    out["reward"] = ret.float()
    return {k: v.cpu() for k, v in out.items()}


def evaluate(policy, env, tasks: TaskSet, episodes_per_map: int = 1, split: str = "test",
             policy_name: str = "student", deterministic: bool = True, tasks_name: str | None = None) -> EvalResult:
    """Evaluate ``policy`` over every map of ``tasks``, ``episodes_per_map`` envs per map.

    Args:
        policy: a TorchRL policy (actor module); run under
            ``ExplorationType.DETERMINISTIC`` (the squashed Gaussian's ``tanh(loc)`` action),
            or ``ExplorationType.RANDOM`` (sampled actions, as in training) when not ``deterministic``.
        env: an env with ``len(tasks) * episodes_per_map`` envs and ``env.sim``
            (see :func:`gcl.env_factory.make_base_env`); env ``m * episodes_per_map + k`` plays map ``m``.
        tasks: the maps (their ``path_length`` gives the BARN metric's ``T_opt``).
        episodes_per_map: episodes per map (they differ only through a stochastic policy).
        split, policy_name, tasks_name: labels stored in the result (``tasks_name``: the task
            file the maps came from).
    """
    return evaluate_seeds(policy, env, tasks, episodes_per_map, split, policy_name, deterministic, tasks_name)[0]


def evaluate_seeds(policy, env, tasks: TaskSet, episodes_per_map: int = 1, split: str = "test",
                   policy_name: str = "student", deterministic: bool = True, tasks_name: str | None = None,
                   num_seeds: int = 1) -> list[EvalResult]:
    """:func:`evaluate` of the ``S = num_seeds`` seeds of a seed-stacked ``policy`` (:mod:`gcl.models`), together.

    ``env`` has ``S * len(tasks) * episodes_per_map`` envs, seed-major: seed ``s`` plays every map
    on envs ``[s * E, (s + 1) * E)``. Returns one result per seed.
    """
    if len(tasks) == 0:
        raise TaskError(f"split {split!r} has no maps to evaluate on")
    if not np.isfinite(tasks.path_length).all():
        raise TaskError(f"split {split!r}: some maps have no finite path_length (BARN metric needs it)")
    e = len(tasks) * episodes_per_map
    if env.batch_size != torch.Size([num_seeds * e]):
        raise ValueError(f"evaluation env has batch size {list(env.batch_size)}, expected [{num_seeds * e}]"
                         + (f" ({num_seeds} seeds x {e})" if num_seeds > 1 else ""))
    base = getattr(env, "base_env", env)
    grids = torch.as_tensor(tasks.grids).repeat_interleave(episodes_per_map, 0)
    exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    with set_exploration_type(exploration), torch.random.fork_rng(devices=[]):
        outcomes = run_first_episodes(env, policy, grids.repeat(num_seeds, 1, 1), base.sim.max_steps)
    optimal = torch.as_tensor(tasks.path_length).repeat_interleave(episodes_per_map, 0)
    names = np.repeat(np.asarray(tasks.names), episodes_per_map).tolist()
    fill = np.repeat(np.asarray(tasks.fill_prob, np.float64), episodes_per_map).round(3)
    results = []
    for s in range(num_seeds):
        seed_outcomes = {k: v[s * e:(s + 1) * e] for k, v in outcomes.items()}
        seed_outcomes["optimal_length"] = optimal
        summary = summarize(seed_outcomes, base.sim.control_dt)
        episodes = {"map": names, **{k: v.tolist() for k, v in seed_outcomes.items()}}
        by_fill_prob = {}
        if np.isfinite(fill).all():
            for p in np.unique(fill):
                rows = torch.as_tensor(fill == p)
                by_fill_prob[f"{p:g}"] = summarize({k: v[rows] for k, v in seed_outcomes.items()}, base.sim.control_dt)
        results.append(EvalResult(split, policy_name, episodes_per_map, summary, episodes, by_fill_prob, tasks_name))
    return results
