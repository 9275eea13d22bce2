"""Regret of a task from the student's and the antagonist's episode returns.

Plain functions over a :class:`~tensordict.TensorDict` of per-task episode
statistics, so they work for any environment. The input has batch size ``[K]``
(one row per task) and the entries::

    ("student", "return_mean")      [K]  mean return of the student's episodes on the task
    ("student", "return_max")       [K]  best return of the student's episodes on the task
    ("antagonist", "return_mean")   [K]
    ("antagonist", "return_max")    [K]

(:func:`episode_stats` builds them from raw returns.) Both PAIRED variants of
Dennis et al. (2020) are provided:

* ``paired``: ``max(antagonist max - student mean, 0)``; the antagonist is the
  reference agent by role.
* ``flexible`` (GCL, paper Sec. III-B): the *better* agent (higher mean return
  on the task) is the reference, ``better max - other mean``; it is never
  negative because ``max >= mean >= other mean``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

REGRET_KINDS = ("paired", "flexible")


def episode_stats(returns: torch.Tensor, counts: torch.Tensor | None = None) -> TensorDict:
    """Mean and max over episodes: ``returns [K, E]`` (E episodes per task) -> TensorDict[K].

    ``counts [K]`` (optional) says how many leading episodes of each row are real;
    the rest is padding and ignored. Every row must have at least one episode.
    """
    returns = torch.as_tensor(returns, dtype=torch.float32)
    if returns.ndim != 2:
        raise ValueError(f"returns must have shape [K, E], got {list(returns.shape)}")
    k, e = returns.shape
    if counts is None:
        counts = torch.full((k,), e, dtype=torch.long, device=returns.device)
    if (counts < 1).any() or (counts > e).any():
        raise ValueError("every task needs between 1 and E episodes")
    valid = torch.arange(e, device=returns.device) < counts[:, None]
    mean = torch.where(valid, returns, 0.0).sum(-1) / counts
    best = torch.where(valid, returns, -torch.inf).amax(-1)
    return TensorDict({"return_mean": mean, "return_max": best}, batch_size=[k])


def paired_regret(stats: TensorDictBase) -> torch.Tensor:
    """PAIRED regret ``max(antagonist max - student mean, 0)``, shape ``[K]``."""
    gap = stats["antagonist", "return_max"] - stats["student", "return_mean"]
    return gap.clamp_min(0.0)


def flexible_regret(stats: TensorDictBase) -> torch.Tensor:
    """Flexible regret: the better agent's max return minus the other's mean return, ``[K]``.

    "Better" is decided on the mean return; ties count the antagonist as better.
    """
    s_mean, s_max = stats["student", "return_mean"], stats["student", "return_max"]
    a_mean, a_max = stats["antagonist", "return_mean"], stats["antagonist", "return_max"]
    antagonist_better = a_mean >= s_mean
    return torch.where(antagonist_better, a_max - s_mean, s_max - a_mean)


def compute_regret(stats: TensorDictBase, kind: str = "flexible", out_key="regret") -> TensorDictBase:
    """Write ``regret [K]`` (``kind`` in :data:`REGRET_KINDS`) into ``stats`` and return it."""
    if kind == "paired":
        stats.set(out_key, paired_regret(stats))
    elif kind == "flexible":
        stats.set(out_key, flexible_regret(stats))
    else:
        raise ValueError(f"unknown regret kind {kind!r}; expected one of {', '.join(REGRET_KINDS)}")
    return stats
