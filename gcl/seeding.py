"""The random streams of a run of one or several seeds: each seed draws what it would draw alone.

* :func:`seed_everything`, :func:`rng_state`, :func:`set_rng_state`: the process's global RNGs
  (python, numpy, torch CPU and CUDA).
* :class:`SeedRNG`: one seed's copy of those streams, swapped in for that seed's work.
* :func:`sampler_generators`: the device generators of the collection's action noise
  (:class:`gcl.models.SeededSampler`), one per seed and agent.
"""

from __future__ import annotations

import contextlib
import random
from typing import Any, Sequence

import numpy as np
import torch


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def rng_state(cuda: bool = True) -> dict[str, Any]:
    """Global RNG states (python, numpy, torch CPU and, if ``cuda``, CUDA)."""
    state = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}
    if cuda and torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


class SeedRNG:
    """One seed's host RNG streams (python, numpy, torch CPU and CUDA), in use only inside :meth:`active`.

    A run of ``S`` seeds in one process has one global RNG; each seed's work that draws from it
    (its curriculum's teacher and decoder draws, its networks' initialisation) runs inside its
    ``active()`` block, which swaps the seed's streams in and back out, so every seed draws the
    numbers it would draw alone (seeded by :func:`seed_everything`). The collection's action noise
    does not use it (:class:`~gcl.models.SeededSampler`).
    """

    def __init__(self, seed: int):
        outer = rng_state()
        seed_everything(seed)
        self.state = rng_state()
        set_rng_state(outer)

    @contextlib.contextmanager
    def active(self):
        outer = rng_state()
        set_rng_state(self.state)
        try:
            yield
        finally:
            self.state = rng_state()
            set_rng_state(outer)


def sampler_generators(seeds: Sequence[int], agent: int, device) -> list[torch.Generator]:
    """The action-noise generators of one agent (0 student, 1 antagonist), one per seed, on ``device``."""
    return [torch.Generator(device=device).manual_seed(int(np.random.SeedSequence([seed, agent]).generate_state(1)[0]))
            for seed in seeds]
