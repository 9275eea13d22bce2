"""The training loop: collect -> PPO update(s) -> curriculum update -> log -> eval -> checkpoint.

:class:`Trainer` builds, from one resolved config (``configs/config.yaml``), for each of its
``S`` seeds (``seeds``, or the one ``seed``):

* the task splits (``train`` minus a fixed 10% ``val``; ``test`` is never trained on),
* the seed's curriculum (``gcl.curriculum.build_curriculum``) over the training maps,
* a run directory (:mod:`gcl.runs`) and a :class:`~gcl.logging.RunLogger`,

and, shared by the seeds: one :class:`~barn_nav.env.BarnNavEnv` of ``S * A * M`` envs (``M``
task slots per seed, ``A = 2`` with an antagonist), driven with the curricula as a
:class:`~gcl.env_stack.CurriculumEnv` (the env stack that ``gcl bench env`` times too), and one
:class:`~gcl.ppo.PPOAgent` per agent whose networks hold every seed's weights
(:mod:`gcl.models`). What is shared is the work; what a seed learns is its own (see
"Seeds" below).

Env layout, agent-major (:class:`~gcl.env_stack.SeedLayout`): env ``a * S * M + s * M + i`` is agent ``a``
(0 student, 1 antagonist) of seed ``s`` on that seed's slot ``i``. The student rows
``[0, S * M)`` and the antagonist rows ``[S * M, 2 * S * M)`` are seed-major, as the networks
read them. With one seed this is the single-run layout: ``[0, M)`` student, ``[M, 2M)`` antagonist.

Collection is the trainer's own loop over ``CurriculumEnv.step_and_maybe_reset``
(the policy of both agents, then one env call and the curricula's device-side
bookkeeping per step), as TorchRL's ``sota-implementations`` loop over a
collector; nothing is read on the host during it but the env's action check
(``env.check_actions``). Checkpoints are taken at iteration boundaries, one per seed in the
seed's run directory, and hold everything that seed's next iteration depends on, in the
layout of a one-seed run: weights, optimisers, shuffling, sampling and host RNG states, the
curriculum, the seed's envs' simulator state (``BarnNavEnv.get_sim_state`` rows) and carried
tensordict (``TensorDict.to_dict``), all through public TorchRL and tensordict API. On the CPU
backend a resumed run therefore continues exactly as if it had never stopped. SIGINT/SIGTERM
finish the current iteration, save the checkpoints and stop (exit status ``128 + signal``).

Seeds. Seed ``s`` has its own networks (initialised under its own RNG), Adam state, gradient
clip and NaN guard (:class:`~gcl.ppo.PPOAgent`), minibatch shuffling generator, action-noise
generators (:class:`~gcl.models.SeededSampler`), curriculum (its own generators, teacher and
task slots) and host RNG streams (:class:`~gcl.seeding.SeedRNG`, swapped in for the seed's host-side work:
building its curriculum and networks, its curriculum's updates). So a seed trains as it would
alone: on the CPU a 2-seed run gives each seed the metrics and weights of that seed's run
alone, up to float rounding (``tests/test_seeds.py``).

With ``trainer.overlap_curriculum`` the curricula's update (:meth:`CurriculumEnv.end_iteration`) runs in a
second thread beside the agents' PPO updates, from a process's second iteration on; the two share no
state, so the numbers are the same (``tests/test_seeds.py``).

Schedules (the learning rate's decay, Manual CL's window) follow training progress,
``iteration / trainer.iterations``, i.e. env-steps: never wall time, so a method's schedule does
not depend on the card or on its own speed.
"""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import sys
import time
from concurrent.futures import ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig

from gcl.config import Config, load, to_dict, to_yaml, validate
from gcl.env_factory import load_taskset, make_base_env, task_splits
from gcl.env_stack import CurriculumEnv, SplitPolicy, collection_policy, episode_stats
from gcl.errors import UserError
from gcl.evaluate import EvalResult, evaluate_seeds
from gcl.logging import RunLogger
from gcl.models import make_agent_modules
from gcl.ppo import PPOAgent, TrainingDiverged, join_seeds
from gcl.seeding import SeedRNG, sampler_generators
from gcl.resources import checkout_root
from gcl.runs import (RunDir, create_run_dir, load_checkpoint, open_run_dir, save_checkpoint, write_meta,
                      write_text_atomic)

REPO_ROOT = checkout_root()

#: fractions of training at which pictures of the tasks being trained on are saved
SNAPSHOT_FRACTIONS = (0.25, 0.5, 0.75, 1.0)

#: Python's thread switch interval (s) while the curriculum runs beside the update (``trainer.overlap_curriculum``)
OVERLAP_SWITCH_INTERVAL_S = 0.001

#: the file in a batched run's directory naming its seeds' run directories
BATCH_FILE = "seeds.json"


# ------------------------------------------------------------------ run dirs
def device_name(env_cfg) -> str:
    """The card (or ``cpu``) a run's env and networks use, for ``meta.json``."""
    from barn_nav.env import default_device

    device = torch.device(env_cfg.device) if env_cfg.device else default_device(env_cfg.backend)
    return torch.cuda.get_device_name(device) if device.type == "cuda" else device.type


def _seed_dirs(cfg: Config) -> tuple[RunDir | None, list[RunDir]]:
    """A new run's directories: ``(batch directory or None, one run directory per seed)``."""
    if cfg.seeds is None:
        return None, [create_run_dir(cfg.run_dir, cfg.runs_root, cfg.method.name, cfg.seed)]
    batch = create_run_dir(cfg.run_dir, cfg.runs_root, cfg.method.name, "_".join(map(str, cfg.seeds)))
    write_text_atomic(batch.root / BATCH_FILE, json.dumps({"seeds": list(cfg.seeds)}) + "\n")
    return batch, [create_run_dir(batch.root / f"s{seed}", cfg.runs_root, cfg.method.name, seed) for seed in cfg.seeds]


def open_batch(path: str | Path) -> tuple[RunDir | None, list[RunDir]]:
    """An existing run to resume: a run directory, or a batched run's directory (its ``seeds.json``)."""
    root = Path(path)
    listing = root / BATCH_FILE
    if listing.is_file():
        seeds = json.loads(listing.read_text())["seeds"]
        return RunDir(root), [open_run_dir(root / f"s{seed}") for seed in seeds]
    return None, [open_run_dir(root)]


def seed_config(cfg: Config, seed: int, run: RunDir) -> Config:
    """The config of one seed of a run, as a one-seed run of it would have (``seeds`` unset)."""
    return dataclasses.replace(cfg, seed=int(seed), seeds=None, run_dir=str(run.root), resume=None)


class Trainer:
    """One training run of one or several seeds, new or resumed.

    Args:
        cfg: the composed config (``configs/config.yaml``), checked first
            (:func:`gcl.config.validate`: a bad value raises before anything is written).
            ``cfg.seeds`` trains those seeds together (one run directory each, ``<run_dir>/s<seed>``);
            otherwise the one ``cfg.seed``. ``cfg.resume`` set to a run directory (or a batched run's
            directory) continues that run with its own saved config (other settings of ``cfg`` are
            ignored); otherwise new run directories are created (``cfg.run_dir`` or
            ``<runs_root>/<date>_<time>_<method>_s<seed>``).

    Attributes:
        cfg: the first seed's typed config (:class:`gcl.config.Config`); ``cfgs``: every seed's.
        seeds: the seeds, in batch order; ``runs``, ``curricula``, ``loggers``: one per seed
            (``run``, ``curriculum``, ``logger``: the first seed's).
    """

    def __init__(self, cfg: DictConfig):
        self._stop_signal: int | None = None
        states = None
        cfg = validate(cfg)
        if cfg.resume is not None:
            self.batch_dir, self.runs = open_batch(cfg.resume)
            self.cfgs = [load(run.config) for run in self.runs]
            states = [load_checkpoint(run.checkpoint) for run in self.runs]
        else:
            self.batch_dir, self.runs = _seed_dirs(cfg)
            seeds = cfg.seeds if cfg.seeds is not None else (cfg.seed,)
            self.cfgs = [seed_config(cfg, seed, run) for seed, run in zip(seeds, self.runs)]
            for seed_cfg, run in zip(self.cfgs, self.runs):
                write_text_atomic(run.config, to_yaml(seed_cfg))
                write_meta(run, REPO_ROOT, {"device": device_name(cfg.env),
                                            **({"seeds_batched": list(seeds)} if self.batched else {})})
        self.cfg = cfg = self.cfgs[0]
        self.seeds = [c.seed for c in self.cfgs]
        self._check_seeds_agree()
        self.run = self.runs[0]
        tcfg = cfg.trainer
        if tcfg.torch_threads is not None:
            torch.set_num_threads(tcfg.torch_threads)
        self.rngs = [SeedRNG(seed) for seed in self.seeds]

        # tasks, env, curricula
        self.splits = task_splits(load_taskset(cfg.env.taskset), cfg.env.val_fraction, cfg.env.val_seed)
        self.num_slots = cfg.env.num_envs
        agents = 2 if cfg.method.antagonist else 1
        self.num_envs = len(self.seeds) * agents * self.num_slots
        self.base_env = make_base_env(vars(cfg.env), self.num_envs, self.splits["train"].grids, cfg.seed,
                                      time_limit_s=cfg.env.train_time_limit_s)
        device = self.base_env.device
        from gcl.curriculum import build_curriculum

        self.curricula = []
        for seed, rng in zip(self.seeds, self.rngs):
            with rng.active():
                self.curricula.append(build_curriculum(cfg.method, self.splits["train"], self.num_slots, device, seed))
        self.curriculum = self.curricula[0]

        # env stack, agents, policy
        compiling = cfg.compile
        self.env = CurriculumEnv(self.base_env, self.curricula, self.rngs, cuda_graphs=compiling.cudagraphs)
        torch.backends.cuda.matmul.allow_tf32 = compiling.tf32  # the process's setting: each trainer sets its own
        agent_kwargs = {"compile": compiling.torch_compile_kwargs() if compiling.update else None,
                        "cudagraphs": compiling.cudagraphs, "autocast": compiling.autocast}
        initialisers = [rng.active for rng in self.rngs]
        self.student = PPOAgent(*make_agent_modules(cfg.model, self.base_env, initialisers), cfg.ppo,
                                seeds=self.seeds, name="student", **agent_kwargs)
        self.generators = [sampler_generators(self.seeds, 0, device)]
        policy = collection_policy(self.student.actor, self.generators[0], compiling, device)
        self.antagonist = None
        if self.curriculum.uses_antagonist:
            self.antagonist = PPOAgent(*make_agent_modules(cfg.model, self.base_env, initialisers), cfg.ppo,
                                       seeds=[s + 1 for s in self.seeds], name="antagonist", **agent_kwargs)
            self.generators.append(sampler_generators(self.seeds, 1, device))
            policy = SplitPolicy(policy, collection_policy(self.antagonist.actor, self.generators[1], compiling, device),
                                 len(self.seeds) * self.num_slots)
        self.policy = policy
        self.frames_per_batch = self.num_envs * tcfg.frames_per_env
        self._eval_envs: dict[str, Any] = {}
        self._curriculum_thread: ThreadPoolExecutor | None = None
        self._iterations_here = 0  # iterations of this process (the first one captures the updates' graphs)
        self.iteration, self.frames, self.wall_time = 0, 0, 0.0
        self.snapshots_done: list[float] = []
        if states is not None:
            self._restore(states)
        else:
            self.env.reset()
        self.loggers = [RunLogger(run.root, c.logger, run.root.name,
                                  wandb_id=None if states is None else state.get("wandb_id"),
                                  job_type=c.method.name, tags=(c.method.name, f"seed={c.seed}"))
                        for run, c, state in zip(self.runs, self.cfgs, states or [None] * len(self.runs))]
        self.logger = self.loggers[0]
        for logger in self.loggers:
            logger.csv.truncate(self.iteration)

    def _check_seeds_agree(self) -> None:
        """The seeds of one batched run share everything but the seed (a resumed batch is checked too)."""
        if len(set(self.seeds)) != len(self.seeds):
            raise UserError(f"seeds must be distinct, got {self.seeds}")
        first = to_dict(dataclasses.replace(self.cfgs[0], seed=0, run_dir=None))
        for c in self.cfgs[1:]:
            if to_dict(dataclasses.replace(c, seed=0, run_dir=None)) != first:
                raise UserError(f"the seeds' configs of {self.batch_dir.root if self.batch_dir else 'this run'} "
                                f"differ in more than the seed")

    @property
    def batched(self) -> bool:
        """A run of ``seeds=[...]`` (a batch directory with one run directory per seed)."""
        return self.batch_dir is not None

    @property
    def num_seeds(self) -> int:
        return len(self.seeds)

    @property
    def finished(self) -> bool:
        """The run reached ``trainer.iterations`` (and, with ``trainer.final_test``, every seed's test result is written)."""
        if self.iteration < self.cfg.trainer.iterations:
            return False
        return not self.cfg.trainer.final_test or all((run.eval_dir / "test.json").is_file() for run in self.runs)

    # ------------------------------------------------------------- checkpoint
    def state_dict(self, seed_index: int = 0) -> dict[str, Any]:
        """Everything seed ``seed_index``'s next iteration depends on (see module docstring), as a one-seed run's."""
        agents = [self.student] + ([self.antagonist] if self.antagonist is not None else [])
        return {
            "iteration": self.iteration,
            "frames": self.frames,
            "wall_time": self.wall_time,
            "snapshots_done": list(self.snapshots_done),
            "student": self.student.state_dict(seed_index),
            "antagonist": None if self.antagonist is None else self.antagonist.state_dict(seed_index),
            "sampler_rng": [gens[seed_index].get_state() for gens in self.generators[: len(agents)]],
            "env": self.env.state_dict(seed_index),
            "rng": self.rngs[seed_index].state,
            "wandb_id": self.loggers[seed_index].wandb_id if hasattr(self, "loggers") else None,
            "config": to_dict(self.cfgs[seed_index]),
        }

    def _restore(self, states: list[dict[str, Any]]) -> None:
        iterations = {int(s["iteration"]) for s in states}
        if len(iterations) != 1:
            raise UserError(f"{self.batch_dir.root}: its seeds' checkpoints are at different iterations "
                            f"{sorted(iterations)}")
        first = states[0]
        self.iteration, self.frames = int(first["iteration"]), int(first["frames"])
        self.wall_time = float(first["wall_time"])
        self.snapshots_done = list(first["snapshots_done"])
        self.student.load_state_dict(join_seeds(self.student, [s["student"] for s in states]))
        if self.antagonist is not None:
            self.antagonist.load_state_dict(join_seeds(self.antagonist, [s["antagonist"] for s in states]))
        for agent, gens in enumerate(self.generators):
            for gen, state in zip(gens, states):
                gen.set_state(state["sampler_rng"][agent])
        self.env.load_state_dict([s["env"] for s in states])
        for rng, state in zip(self.rngs, states):
            rng.state = state["rng"]

    def save(self) -> list[Path]:
        """Every seed's checkpoint (each in its run directory)."""
        return [save_checkpoint(run.checkpoint, self.state_dict(i)) for i, run in enumerate(self.runs)]

    # --------------------------------------------------------------- signals
    def _on_signal(self, signum, frame) -> None:
        if self._stop_signal is not None:  # a second signal: stop now, keep the last checkpoint
            raise KeyboardInterrupt
        self._stop_signal = signum
        print(f"\ngcl: got {signal.Signals(signum).name}; finishing iteration {self.iteration + 1}, "
              f"then saving a checkpoint", file=sys.stderr, flush=True)

    # ------------------------------------------------------------------ eval
    def evaluate_seeds(self, split: str, max_maps: int | None = None, episodes_per_map: int = 1) -> list[EvalResult]:
        """Deterministic evaluation of every seed's student on ``split`` (``val`` / ``test`` / ``train``), together."""
        tasks = self.splits[split]
        if max_maps is not None:
            tasks = tasks[:max_maps]
        key = f"{split}:{len(tasks)}:{episodes_per_map}"
        if key not in self._eval_envs:
            grids = np.concatenate([tasks.grids] * self.num_seeds)
            self._eval_envs[key] = make_base_env(vars(self.cfg.env), self.num_seeds * len(tasks) * episodes_per_map,
                                                 grids, self.cfg.seed)
        return evaluate_seeds(self.student.actor, self._eval_envs[key], tasks, episodes_per_map, split,
                              num_seeds=self.num_seeds)

    def evaluate_split(self, split: str, max_maps: int | None = None, episodes_per_map: int = 1):
        """:meth:`evaluate_seeds`: one :class:`EvalResult`, or one per seed for a batched run."""
        results = self.evaluate_seeds(split, max_maps, episodes_per_map)
        return results if self.batched else results[0]

    # ------------------------------------------------------------------ media
    def progress(self) -> float:
        """Training progress in [0, 1]: iterations done of ``trainer.iterations`` (env-steps, never wall time)."""
        return min(self.iteration / self.cfg.trainer.iterations, 1.0)

    def _maybe_snapshot(self) -> None:
        fraction = self.progress()
        for mark in SNAPSHOT_FRACTIONS:
            if fraction + 1e-9 >= mark and mark not in self.snapshots_done:
                self.snapshots_done.append(mark)
                for run, curriculum, logger in zip(self.runs, self.curricula, self.loggers):
                    grids = curriculum.snapshot(self.cfg.trainer.snapshot_tasks).cpu().numpy()
                    path = run.media / f"tasks_{int(round(mark * 100)):03d}.png"
                    path.parent.mkdir(parents=True, exist_ok=True)
                    np.savez_compressed(path.with_suffix(".npz"), grids=grids, fraction=mark, iteration=self.iteration)
                    try:
                        save_task_montage(grids, path, f"tasks trained on at {mark:.0%} (iteration {self.iteration})")
                    except ImportError as exc:  # a headless GPU box without matplotlib: keep training
                        print(f"gcl: task snapshot skipped ({exc})", file=sys.stderr)
                        continue
                    logger.log_image("media/tasks", path, self.frames)

    # ------------------------------------------------------------------ train
    def train(self, until: int | None = None, deadline: float | None = None):
        """Run iterations up to ``until`` (default: ``trainer.iterations``), checkpointing on the way.

        Args:
            until: stop after this iteration.
            deadline: a ``time.monotonic()`` value: training stops at the first iteration boundary
                after it, with a checkpoint, unfinished (``trainer.time_budget_s`` sets one from the
                training time already spent). Resume it later with ``resume=``.

        Returns the last logged row of scalars (one dict; a batched run: one per seed). When the
        run reaches ``trainer.iterations`` it also evaluates on the test split (if
        ``trainer.final_test``) and writes ``eval/test.{json,md}`` in every seed's run directory.
        """
        tcfg = self.cfg.trainer
        total = tcfg.iterations
        until = total if until is None else min(int(until), total)
        if tcfg.time_budget_s is not None:
            budget = time.monotonic() + max(tcfg.time_budget_s - self.wall_time, 0.0)
            deadline = budget if deadline is None else min(deadline, budget)
        handlers = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        rows: list[dict[str, float]] = [{} for _ in self.seeds]
        bar = None
        try:
            if tcfg.progress_bar:
                from tqdm.auto import tqdm

                bar = tqdm(total=total, initial=self.iteration, unit="it", dynamic_ncols=True,
                           desc=(self.batch_dir or self.run).root.name, file=sys.stdout)
            while self.iteration < until:
                rows = self.iterate_seeds()
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(ret=f"{rows[0].get('train/return', math.nan):.2f}",
                                    succ=f"{rows[0].get('train/success', math.nan):.2f}",
                                    fps=f"{rows[0]['perf/env_steps_per_s']:.0f}")
                interval = tcfg.checkpoint_interval
                out_of_time = deadline is not None and time.monotonic() >= deadline
                if self._stop_signal is not None or out_of_time or self.iteration == until or (
                        interval > 0 and self.iteration % interval == 0):
                    self.save()
                if self._stop_signal is not None or out_of_time:
                    break
        except TrainingDiverged as exc:
            kept = (f"the last good checkpoint is {self.run.checkpoint}" if self.run.checkpoint.is_file()
                    else "no checkpoint had been saved yet")
            raise UserError(f"{exc}; training stopped at iteration {self.iteration + 1}, {kept}") from None
        finally:
            if bar is not None:
                bar.close()
            for s, h in handlers.items():
                signal.signal(s, h)
        if self._stop_signal is None and self.iteration >= total and tcfg.final_test:
            results = self.evaluate_seeds("test", episodes_per_map=tcfg.eval_episodes_per_map)
            for i, (run, result) in enumerate(zip(self.runs, results)):
                result.save(run.eval_dir, "test")
                self.loggers[i].log_summary({f"test/{k}": v for k, v in result.summary.items()})
                rows[i] = {**rows[i], **{f"test/{k}": v for k, v in result.summary.items()}}
        return rows if self.batched else rows[0]

    def iterate(self):
        """One iteration of every seed; its scalars (one dict; a batched run: one per seed)."""
        rows = self.iterate_seeds()
        return rows if self.batched else rows[0]

    def iterate_seeds(self) -> list[dict[str, float]]:
        """One iteration (collect, PPO update(s), curriculum update, log, periodic eval); each seed's scalars."""
        tcfg = self.cfg.trainer
        total = tcfg.iterations
        fraction = self.progress()
        for curriculum in self.curricula:
            curriculum.set_progress(fraction)
        self.student.set_progress(fraction)
        if self.antagonist is not None:
            self.antagonist.set_progress(fraction)
        start = time.perf_counter()
        batch = self.env.collect(self.policy, tcfg.frames_per_env)
        if self.base_env.device.type == "cuda":  # the collection queues its work: wait for it to time it
            torch.cuda.synchronize(self.base_env.device)
        collect_s = time.perf_counter() - start
        s, k = self.num_seeds, self.num_seeds * self.num_slots
        student_batch = batch[:k] if self.antagonist is not None else batch
        rows = [{f"train/{key}": v for key, v in stats.items()} for stats in episode_stats(student_batch, s)]
        pending = None
        if tcfg.overlap_curriculum and self._iterations_here > 0:
            if self._curriculum_thread is None:
                self._curriculum_thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gcl-curriculum")
                # the update's thread takes the GIL back after every replay of its minibatch step: let it wait
                # at most 1 ms (Python's default switch interval is 5 ms) while the curriculum's thread runs
                self._switch_interval = sys.getswitchinterval()
                sys.setswitchinterval(min(self._switch_interval, OVERLAP_SWITCH_INTERVAL_S))
            pending = self._curriculum_thread.submit(self._update_curricula)
        try:
            for row, stats in zip(rows, self.student.update(student_batch)):
                row.update({f"student/{key}": v for key, v in stats.items()})
            if self.antagonist is not None:
                antagonist_batch = batch[k:]
                for row, stats in zip(rows, episode_stats(antagonist_batch, s)):
                    row.update({f"antagonist/{key}": v for key, v in stats.items()})
                for row, stats in zip(rows, self.antagonist.update(antagonist_batch)):
                    row.update({f"antagonist/{key}": v for key, v in stats.items()})
        finally:
            update_s = time.perf_counter() - start - collect_s
            if pending is not None:  # the curricula finish before anything else happens (an error included)
                wait([pending])
        curriculum_logs, curriculum_s = self._update_curricula() if pending is None else pending.result()
        for row, logs in zip(rows, curriculum_logs):
            row.update({key if "/" in key else f"curriculum/{key}": float(v) for key, v in logs.items()})
        self._iterations_here += 1
        self.iteration += 1
        self.frames += batch.numel() // s
        interval = tcfg.eval_interval
        if interval > 0 and (self.iteration % interval == 0 or self.iteration == total):
            for row, result in zip(rows, self.evaluate_seeds("val", tcfg.eval_max_maps, tcfg.eval_episodes_per_map)):
                row.update({f"val/{key}": v for key, v in result.summary.items()})
        iteration_s = time.perf_counter() - start
        self.wall_time += iteration_s
        student_steps = self.iteration * self.num_slots * tcfg.frames_per_env
        perf = {"perf/env_steps_per_s": batch.numel() / collect_s, "perf/train_steps_per_s": batch.numel() / iteration_s,
                "perf/iteration_s": iteration_s, "perf/collect_s": collect_s, "perf/update_s": update_s,
                "perf/curriculum_s": curriculum_s, "perf/wall_time_s": self.wall_time,
                "perf/student_env_steps": student_steps,
                "perf/antagonist_env_steps": student_steps if self.antagonist is not None else 0}
        for row, logger in zip(rows, self.loggers):
            row.update(perf)
            logger.log(self.iteration, self.frames, row)
        self._maybe_snapshot()
        return rows

    def _update_curricula(self) -> tuple[list[dict[str, float]], float]:
        """The curricula's update at the iteration boundary (:meth:`CurriculumEnv.end_iteration`): each seed's
        scalars and the seconds it took."""
        start = time.perf_counter()
        logs = self.env.end_iteration()
        return logs, time.perf_counter() - start

    def close(self) -> None:
        if self._curriculum_thread is not None:
            self._curriculum_thread.shutdown()
            sys.setswitchinterval(self._switch_interval)
        for logger in self.loggers:
            logger.close()
        self.base_env.close()
        for env in self._eval_envs.values():
            env.close()


def save_task_montage(grids: np.ndarray, path: Path, title: str) -> Path:
    """A PNG grid of task pictures (``grids [k, 30, 30]`` bool), each drawn by ``barn_nav.maps.render.draw_task``."""
    import matplotlib.pyplot as plt

    from barn_nav.maps.render import draw_task

    k = len(grids)
    cols = int(math.ceil(math.sqrt(k)))
    rows = int(math.ceil(k / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(2.0 * cols, 2.4 * rows + 0.4), squeeze=False)
    for i, ax in enumerate(axes.flat):
        if i < k:
            draw_task(grids[i], ax=ax)
        ax.set_axis_off()
    fig.suptitle(title, fontsize=9)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
