"""Regret formulas on hand-computed cases."""

import pytest
import torch
from tensordict import TensorDict

from gcl.regret import compute_regret, episode_stats, flexible_regret, paired_regret


def _stats(student, antagonist, student_counts=None, antagonist_counts=None):
    return TensorDict({
        "student": episode_stats(torch.tensor(student), student_counts),
        "antagonist": episode_stats(torch.tensor(antagonist), antagonist_counts),
    }, batch_size=[len(student)])


def test_episode_stats_mean_and_max_ignore_padding():
    stats = episode_stats(torch.tensor([[1.0, 3.0, 100.0], [-2.0, 0.0, 0.0]]), torch.tensor([2, 1]))
    assert stats["return_mean"].tolist() == [2.0, -2.0]
    assert stats["return_max"].tolist() == [3.0, -2.0]


def test_episode_stats_rejects_rows_without_episodes():
    with pytest.raises(ValueError):
        episode_stats(torch.zeros(2, 3), torch.tensor([0, 1]))


def test_antagonist_better():
    # student (1, 3): mean 2; antagonist (4, 6): mean 5, max 6
    stats = _stats([[1.0, 3.0]], [[4.0, 6.0]])
    assert paired_regret(stats).tolist() == [4.0]  # 6 - 2
    assert flexible_regret(stats).tolist() == [4.0]  # antagonist is better: 6 - 2


def test_student_better():
    # student (5, 7): mean 6, max 7; antagonist (1, 2): mean 1.5, max 2
    stats = _stats([[5.0, 7.0]], [[1.0, 2.0]])
    assert paired_regret(stats).tolist() == [0.0]  # max(2 - 6, 0)
    assert flexible_regret(stats).tolist() == [5.5]  # student is better: 7 - 1.5


def test_single_episodes_and_ties():
    # one episode each: max = mean; a tie counts the antagonist as better (regret 0)
    stats = _stats([[2.0], [3.0], [-1.0]], [[2.0], [1.0], [4.0]])
    assert paired_regret(stats).tolist() == [0.0, 0.0, 5.0]
    assert flexible_regret(stats).tolist() == [0.0, 2.0, 5.0]


def test_flexible_is_never_negative_and_at_least_paired():
    gen = torch.Generator().manual_seed(0)
    stats = _stats(torch.randn(500, 3, generator=gen).tolist(), torch.randn(500, 3, generator=gen).tolist())
    flexible, paired = flexible_regret(stats), paired_regret(stats)
    assert (flexible >= 0).all() and (paired >= 0).all()
    antagonist_better = stats["antagonist", "return_mean"] >= stats["student", "return_mean"]
    assert torch.equal(flexible[antagonist_better], paired[antagonist_better])


def test_compute_regret_writes_the_key_and_rejects_unknown_kinds():
    stats = _stats([[5.0, 7.0]], [[1.0, 2.0]])
    assert compute_regret(stats, "paired", out_key="r")["r"].tolist() == [0.0]
    assert compute_regret(stats)["regret"].tolist() == [5.5]
    with pytest.raises(ValueError, match="unknown regret kind"):
        compute_regret(stats, "minimax")
