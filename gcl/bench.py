"""The method's benchmarks, and the env stack that ``gcl bench env`` times.

:func:`training_stack` is the env stack ``gcl train`` collects from (:class:`gcl.env_stack.CurriculumEnv`
with Base RL's curriculum) over a ``BarnNavEnv``; ``gcl bench env`` and ``gcl bench parts`` pass it to
the world's benchmarks (:mod:`barn_nav.bench`), so they time the calls a training step makes.

:func:`bench_train` times whole training iterations of a composed ``gcl train`` config
(collection with the policy in the loop, PPO update, curriculum update) in a throw-away run
directory, optionally under ``cProfile``.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import numpy as np


def training_stack(env, seed: int = 0):
    """The env stack of ``gcl train`` (:class:`gcl.env_stack.CurriculumEnv`) over ``env``, a ``BarnNavEnv``.

    The curriculum is Base RL's (``build_curriculum`` of the default ``MethodConfig``: a uniform
    real task per episode, drawn on the device, ``seed`` its generator's) over the env's task pool.
    The world's benchmarks take it as ``stack=functools.partial(training_stack, seed=seed)``. On a CUDA
    device its per-step bookkeeping replays as a CUDA graph, as in ``gcl train preset=fast``.
    """
    from barn_nav.maps import TaskSet
    from gcl.curriculum import MethodConfig, build_curriculum
    from gcl.env_stack import CurriculumEnv

    curriculum = build_curriculum(MethodConfig(), TaskSet.from_grids(env.tasks.cpu().numpy()), env.num_envs, seed=seed)
    return CurriculumEnv(env, curriculum, cuda_graphs=env.device.type == "cuda")


def env_stack(backend: str = "mjx", num_envs: int = 1024, device=None, seed: int = 0, tasks=None,
              sim: dict | None = None, check_actions: bool = True):
    """:func:`training_stack` over a new ``BarnNavEnv`` (``sim``: ``SimConfig`` settings that differ from the defaults)."""
    from barn_nav.bench import make_stack

    return make_stack(backend, num_envs, device, seed, tasks, sim, check_actions,
                      functools.partial(training_stack, seed=seed))[1]


# ---------------------------------------------------------------- training loop
@dataclasses.dataclass
class TrainBenchResult:
    """Per-iteration figures of :func:`bench_train` (means over the timed iterations).

    Attributes:
        method: the config's ``method.name``.
        seeds: seeds trained together (``seeds=``; 1 for a single run).
        backend, device: where the env ran.
        num_envs: envs stepped together (students and antagonists of every seed).
        frames_per_iteration: transitions collected per iteration (every seed's).
        warmup_s: the untimed first iterations (compiles, first resets).
        iterations: timed iterations.
        collect_s, update_s, curriculum_s, iteration_s: seconds per iteration of collection,
            PPO update(s), curriculum update, and all of it.
        collect_steps_per_s: transitions per second of the collection phase.
        train_steps_per_s: transitions per second of whole iterations (the training rate, all seeds together).
        profile: ``cProfile`` top functions by own time (text), or ``None``.
    """

    method: str
    seeds: int
    backend: str
    device: str
    num_envs: int
    frames_per_iteration: int
    warmup_s: float
    iterations: int
    collect_s: float
    update_s: float
    curriculum_s: float
    iteration_s: float
    collect_steps_per_s: float
    train_steps_per_s: float
    profile: str | None = None


def bench_train(overrides: list[str], iterations: int = 5, warmup: int = 2, profile: int = 0) -> TrainBenchResult:
    """Time ``iterations`` training iterations of ``gcl train <overrides>`` after ``warmup`` untimed ones.

    The run directory goes to a temporary folder that is deleted afterwards; no evaluation,
    no checkpoints. ``profile > 0`` runs the timed iterations under ``cProfile`` and keeps the
    top ``profile`` functions by own time.
    """
    import cProfile
    import io
    import pstats
    import tempfile

    from gcl.config import compose
    from gcl.trainer import Trainer

    with tempfile.TemporaryDirectory(prefix="gcl-bench-") as tmp:
        cfg = compose([*overrides, f"run_dir={tmp}/run", "trainer.eval_interval=0", "trainer.checkpoint_interval=0",
                       "trainer.progress_bar=false", "trainer.time_budget_s=null", "logger=csv"])
        trainer = Trainer(cfg)
        try:
            t0 = time.perf_counter()
            backend = trainer.base_env.sim_backend
            if hasattr(backend, "warmup"):
                backend.warmup()
            for _ in range(warmup):
                trainer.iterate_seeds()
            warmup_s = time.perf_counter() - t0
            profiler = cProfile.Profile() if profile > 0 else None
            if profiler is not None:
                profiler.enable()
            rows = [trainer.iterate_seeds()[0] for _ in range(iterations)]  # perf/* is the batch's
            if profiler is not None:
                profiler.disable()
        finally:
            trainer.close()
    text = None
    if profiler is not None:
        out = io.StringIO()
        pstats.Stats(profiler, stream=out).sort_stats("tottime").print_stats(profile)
        text = out.getvalue()

    def mean(key):
        return float(np.mean([row[key] for row in rows]))

    frames = trainer.frames_per_batch
    return TrainBenchResult(
        method=str(cfg.method.name), seeds=trainer.num_seeds, backend=trainer.base_env.backend, device=str(trainer.base_env.device),
        num_envs=trainer.num_envs, frames_per_iteration=frames, warmup_s=warmup_s, iterations=iterations,
        collect_s=mean("perf/collect_s"), update_s=mean("perf/update_s"), curriculum_s=mean("perf/curriculum_s"),
        iteration_s=mean("perf/iteration_s"), collect_steps_per_s=frames / mean("perf/collect_s"),
        train_steps_per_s=frames / mean("perf/iteration_s"), profile=text)
