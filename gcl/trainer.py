"""The training loop: collect -> PPO update(s) -> curriculum update -> log -> eval -> checkpoint.

:class:`Trainer` builds, from one resolved config (``configs/config.yaml``):

* the task splits (``train`` minus a fixed 10% ``val``; ``test`` is never trained on),
* the curriculum (``gcl.curriculum.build_curriculum``) over the training maps,
* a :class:`~barn_nav.env.BarnNavEnv` of ``M`` student envs (``2M`` with an
  antagonist: ``[0, M)`` student, ``[M, 2M)`` antagonist) wrapped in a
  :class:`~torchrl.envs.TransformedEnv` with :class:`~torchrl.envs.RewardSum`
  (per-episode return) and the curriculum's transform,
* a TorchRL :class:`~torchrl.collectors.Collector` (``Collector`` is torchrl
  0.14's name of ``SyncDataCollector``) running the policy of both agents,
* a :class:`~gcl.ppo.PPOAgent` per agent, a :class:`~gcl.logging.RunLogger`,
  and a run directory (:mod:`gcl.runs`).

Checkpoints are taken at iteration boundaries and hold everything the next
iteration depends on: weights, optimisers, shuffling and global RNG states,
the curriculum, the simulator state (``BarnNavEnv.get_sim_state``) and the
collector's carried tensordict. On the CPU backend a resumed run therefore
continues exactly as if it had never stopped. SIGINT/SIGTERM finish the
current iteration, save a checkpoint and stop (exit status ``128 + signal``).
"""

from __future__ import annotations

import math
import random
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.envs import Compose, RewardSum, TransformedEnv
from torchrl.envs.utils import ExplorationType

from gcl.config import load, to_dict, to_yaml, validate
from gcl.errors import UserError
from gcl.evaluate import EvalResult, evaluate, load_taskset, make_base_env, task_splits
from gcl.logging import RunLogger
from gcl.models import make_agent_modules
from gcl.ppo import PPOAgent, TrainingDiverged
from gcl.resources import checkout_root
from gcl.runs import create_run_dir, load_checkpoint, open_run_dir, save_checkpoint, write_meta, write_text_atomic

REPO_ROOT = checkout_root()

#: fractions of training at which pictures of the tasks being trained on are saved
SNAPSHOT_FRACTIONS = (0.25, 0.5, 0.75, 1.0)


class SplitPolicy(TensorDictModuleBase):
    """Student actor on envs ``[0, M)``, antagonist actor on ``[M, 2M)`` of a ``[2M]`` batch."""

    def __init__(self, student, antagonist, num_slots: int):
        super().__init__()
        self.student, self.antagonist, self.num_slots = student, antagonist, num_slots
        self.in_keys = list(student.in_keys)
        self.out_keys = list(student.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        m = self.num_slots
        first = self.student(tensordict[:m].clone(False))
        second = self.antagonist(tensordict[m:].clone(False))
        out = torch.cat([first, second], 0)
        tensordict.update(out.select(*self.out_keys, strict=False))
        return tensordict


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def rng_state() -> dict[str, Any]:
    """Global RNG states (python, numpy, torch CPU and CUDA)."""
    state = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def episode_stats(batch: TensorDictBase) -> dict[str, float]:
    """Means over the episodes that finished inside a collector batch ``[N, T]`` (NaN if none)."""
    nxt = batch["next"]
    done = nxt["done"].squeeze(-1)
    count = int(done.sum())
    stats = {"episodes": float(count)}
    if count == 0:
        return {**stats, **{k: math.nan for k in ("return", "success", "collision", "progress", "steps")}}
    return {
        **stats,
        "return": nxt["episode_reward"].squeeze(-1)[done].float().mean().item(),
        "success": nxt["success"].squeeze(-1)[done].float().mean().item(),
        "collision": nxt["collision"].squeeze(-1)[done].float().mean().item(),
        "progress": nxt["progress"].squeeze(-1)[done].float().mean().item(),
        "steps": nxt["step_count"].squeeze(-1)[done].float().mean().item(),
    }


class Trainer:
    """One training run, new or resumed.

    Args:
        cfg: the composed config (``configs/config.yaml``), checked first
            (:func:`gcl.config.validate`: a bad value raises before anything is written).
            ``cfg.resume`` set to a run directory continues that run with its own saved
            config (other settings of ``cfg`` are ignored); otherwise a new run directory is
            created (``cfg.run_dir`` or ``<runs_root>/<date>_<time>_<method>_s<seed>``).

    Attributes:
        cfg: the run's typed config (:class:`gcl.config.Config`).
    """

    def __init__(self, cfg: DictConfig):
        self._stop_signal: int | None = None
        state = None
        cfg = validate(cfg)
        if cfg.resume is not None:
            self.run = open_run_dir(cfg.resume)
            cfg = load(self.run.config)
            state = load_checkpoint(self.run.checkpoint)
        else:
            self.run = create_run_dir(cfg.run_dir, cfg.runs_root, cfg.method.name, cfg.seed)
            write_text_atomic(self.run.config, to_yaml(cfg))
            write_meta(self.run, REPO_ROOT)
        self.cfg = cfg
        tcfg = cfg.trainer
        if tcfg.torch_threads is not None:
            torch.set_num_threads(tcfg.torch_threads)
        seed_everything(cfg.seed)

        # tasks and curriculum
        self.splits = task_splits(load_taskset(cfg.env.taskset), cfg.env.val_fraction, cfg.env.val_seed)
        self.num_slots = cfg.env.num_envs
        from gcl.curriculum import build_curriculum

        self.curriculum = build_curriculum(cfg.method, self.splits["train"], self.num_slots, "cpu", cfg.seed)
        self.num_envs = self.num_slots * (2 if self.curriculum.uses_antagonist else 1)

        # env, agents, collector
        self.base_env = make_base_env(vars(cfg.env), self.num_envs, self.splits["train"].grids, cfg.seed,
                                      time_limit_s=cfg.env.train_time_limit_s)
        self.env = TransformedEnv(self.base_env, Compose(RewardSum(), self.curriculum.transform))
        compiling = cfg.compile
        update_compile = compiling.torch_compile_kwargs() if compiling.update else None
        self.student = PPOAgent(*make_agent_modules(cfg.model, self.env), cfg.ppo, seed=cfg.seed, name="student",
                                compile=update_compile)
        self.antagonist = None
        policy = self.student.actor
        if self.curriculum.uses_antagonist:
            self.antagonist = PPOAgent(*make_agent_modules(cfg.model, self.env), cfg.ppo, seed=cfg.seed + 1,
                                       name="antagonist", compile=update_compile)
            policy = SplitPolicy(self.student.actor, self.antagonist.actor, self.num_slots)
        self.frames_per_batch = self.num_envs * tcfg.frames_per_env
        self.collector = Collector(
            self.env, policy, frames_per_batch=self.frames_per_batch, total_frames=-1,
            exploration_type=ExplorationType.RANDOM, trust_policy=True, auto_register_policy_transforms=False,
            compile_policy=compiling.torch_compile_kwargs() if compiling.policy else None,
            cudagraph_policy=compiling.cudagraphs,
        )
        self._eval_envs: dict[str, Any] = {}
        self.iteration, self.frames, self.wall_time = 0, 0, 0.0
        self.snapshots_done: list[float] = []
        if state is not None:
            self._restore(state)
        self.logger = RunLogger(self.run.root, cfg.logger, self.run.root.name,
                                wandb_id=None if state is None else state.get("wandb_id"))
        self.logger.csv.truncate(self.iteration)

    # ------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict[str, Any]:
        """Everything the next iteration depends on (see module docstring)."""
        return {
            "iteration": self.iteration,
            "frames": self.frames,
            "wall_time": self.wall_time,
            "snapshots_done": list(self.snapshots_done),
            "student": self.student.state_dict(),
            "antagonist": None if self.antagonist is None else self.antagonist.state_dict(),
            "curriculum": self.curriculum.state_dict(),
            "sim": self.base_env.get_sim_state(),
            "carrier": self.collector._carrier.clone().cpu(),
            "traj_pool": self.collector._traj_pool.state_dict(),
            "rng": rng_state(),
            "wandb_id": self.logger.wandb_id if hasattr(self, "logger") else None,
            "config": to_dict(self.cfg),
        }

    def _restore(self, state: dict[str, Any]) -> None:
        self.iteration, self.frames = int(state["iteration"]), int(state["frames"])
        self.wall_time = float(state["wall_time"])
        self.snapshots_done = list(state["snapshots_done"])
        self.student.load_state_dict(state["student"])
        if self.antagonist is not None:
            self.antagonist.load_state_dict(state["antagonist"])
        self.curriculum.load_state_dict(state["curriculum"])
        self.base_env.set_sim_state(state["sim"])
        self.collector._carrier.update_(state["carrier"].to(self.collector._carrier.device))
        self.collector._traj_pool.load_state_dict(state["traj_pool"])
        set_rng_state(state["rng"])

    def save(self) -> Path:
        return save_checkpoint(self.run.checkpoint, self.state_dict())

    # --------------------------------------------------------------- signals
    def _on_signal(self, signum, frame) -> None:
        if self._stop_signal is not None:  # a second signal: stop now, keep the last checkpoint
            raise KeyboardInterrupt
        self._stop_signal = signum
        print(f"\ngcl: got {signal.Signals(signum).name}; finishing iteration {self.iteration + 1}, "
              f"then saving a checkpoint", file=sys.stderr, flush=True)

    # ------------------------------------------------------------------ eval
    def evaluate_split(self, split: str, max_maps: int | None = None, episodes_per_map: int = 1) -> EvalResult:
        """Deterministic evaluation of the student on ``split`` (``val`` / ``test`` / ``train``)."""
        tasks = self.splits[split]
        if max_maps is not None:
            tasks = tasks[:max_maps]
        key = f"{split}:{len(tasks)}:{episodes_per_map}"
        if key not in self._eval_envs:
            self._eval_envs[key] = make_base_env(vars(self.cfg.env), len(tasks) * episodes_per_map, tasks.grids,
                                                 self.cfg.seed)
        return evaluate(self.student.actor, self._eval_envs[key], tasks, episodes_per_map, split)

    # ------------------------------------------------------------------ media
    def progress(self) -> float:
        """Training progress in [0, 1]: iterations done, or wall time spent of ``trainer.time_budget_s``."""
        tcfg = self.cfg.trainer
        fraction = self.iteration / tcfg.iterations
        if tcfg.time_budget_s is not None:
            fraction = max(fraction, self.wall_time / tcfg.time_budget_s)
        return min(fraction, 1.0)

    def _maybe_snapshot(self) -> None:
        fraction = self.progress()
        for mark in SNAPSHOT_FRACTIONS:
            if fraction + 1e-9 >= mark and mark not in self.snapshots_done:
                grids = self.curriculum.snapshot(self.cfg.trainer.snapshot_tasks).cpu().numpy()
                path = self.run.media / f"tasks_{int(round(mark * 100)):03d}.png"
                self.snapshots_done.append(mark)
                try:
                    save_task_montage(grids, path, f"tasks trained on at {mark:.0%} (iteration {self.iteration})")
                except ImportError as exc:  # a headless GPU box without matplotlib: keep training
                    print(f"gcl: task snapshot skipped ({exc})", file=sys.stderr)
                    continue
                self.logger.log_image("media/tasks", path, self.frames)

    # ------------------------------------------------------------------ train
    def train(self, until: int | None = None) -> dict[str, float]:
        """Run iterations up to ``until`` (default: ``trainer.iterations``), checkpointing on the way.

        Returns the last logged row of scalars. When the run reaches
        ``trainer.iterations`` it also evaluates on the test split (if
        ``trainer.final_test``) and writes ``eval/test.{json,md}``.
        """
        tcfg = self.cfg.trainer
        total = tcfg.iterations
        until = total if until is None else min(int(until), total)
        handlers = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        scalars: dict[str, float] = {}
        bar = None
        try:
            if tcfg.progress_bar:
                from tqdm.auto import tqdm

                bar = tqdm(total=total, initial=self.iteration, unit="it", dynamic_ncols=True,
                           desc=self.run.root.name, file=sys.stdout)
            while self.iteration < until and self.progress() < 1.0:
                scalars = self.iterate()
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(ret=f"{scalars.get('train/return', math.nan):.2f}",
                                    succ=f"{scalars.get('train/success', math.nan):.2f}",
                                    fps=f"{scalars['perf/env_steps_per_s']:.0f}")
                interval = tcfg.checkpoint_interval
                if self._stop_signal is not None or self.iteration == until or self.progress() >= 1.0 or (
                        interval > 0 and self.iteration % interval == 0):
                    self.save()
                if self._stop_signal is not None:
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
        if self._stop_signal is None and self.progress() >= 1.0 and tcfg.final_test:
            result = self.evaluate_split("test", episodes_per_map=tcfg.eval_episodes_per_map)
            result.save(self.run.eval_dir, "test")
            scalars = {**scalars, **{f"test/{k}": v for k, v in result.summary.items()}}
        return scalars

    def iterate(self) -> dict[str, float]:
        """One iteration (collect, PPO update(s), curriculum update, log, periodic eval); its scalars."""
        tcfg = self.cfg.trainer
        total = tcfg.iterations
        fraction = self.progress()
        self.curriculum.set_progress(fraction)
        self.student.set_progress(fraction)
        start = time.perf_counter()
        batch = self.collector.rollout()
        collect_s = time.perf_counter() - start
        m = self.num_slots
        student_batch = batch[:m] if self.antagonist is not None else batch
        scalars = {f"train/{k}": v for k, v in episode_stats(student_batch).items()}
        scalars.update({f"student/{k}": v for k, v in self.student.update(student_batch).items()})
        if self.antagonist is not None:
            antagonist_batch = batch[m:]
            scalars.update({f"antagonist/{k}": v for k, v in episode_stats(antagonist_batch).items()})
            scalars.update({f"antagonist/{k}": v for k, v in self.antagonist.update(antagonist_batch).items()})
        update_s = time.perf_counter() - start - collect_s
        scalars.update({k if "/" in k else f"curriculum/{k}": float(v) for k, v in self.curriculum.update().items()})
        curriculum_s = time.perf_counter() - start - collect_s - update_s
        self.iteration += 1
        self.frames += batch.numel()
        interval = tcfg.eval_interval
        if interval > 0 and (self.iteration % interval == 0 or self.iteration == total):
            result = self.evaluate_split("val", tcfg.eval_max_maps, tcfg.eval_episodes_per_map)
            scalars.update({f"val/{k}": v for k, v in result.summary.items()})
        iteration_s = time.perf_counter() - start
        self.wall_time += iteration_s
        scalars.update({"perf/env_steps_per_s": batch.numel() / collect_s, "perf/iteration_s": iteration_s,
                        "perf/collect_s": collect_s, "perf/update_s": update_s, "perf/curriculum_s": curriculum_s,
                        "perf/wall_time_s": self.wall_time})
        self.logger.log(self.iteration, self.frames, scalars)
        self._maybe_snapshot()
        return scalars

    def close(self) -> None:
        self.logger.close()
        self.collector.shutdown(close_env=True)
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
