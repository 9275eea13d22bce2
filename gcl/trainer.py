"""The training loop: collect -> PPO update(s) -> curriculum update -> log -> eval -> checkpoint.

:class:`Trainer` builds, from one resolved config (``configs/config.yaml``):

* the task splits (``train`` minus a fixed 10% ``val``; ``test`` is never trained on),
* the curriculum (``gcl.curriculum.build_curriculum``) over the training maps,
* a :class:`~barn_nav.env.BarnNavEnv` of ``M`` student envs (``2M`` with an
  antagonist: ``[0, M)`` student, ``[M, 2M)`` antagonist) whose task pool is
  the training maps, driven with the curriculum as a :class:`CurriculumEnv`
  (the env stack that ``gcl bench env`` times too),
* a :class:`~gcl.ppo.PPOAgent` per agent, a :class:`~gcl.logging.RunLogger`,
  and a run directory (:mod:`gcl.runs`).

Collection is the trainer's own loop over ``CurriculumEnv.step_and_maybe_reset``
(the policy of both agents, then one env call and the curriculum's device-side
bookkeeping per step), as TorchRL's ``sota-implementations`` loop over a
collector; nothing is read on the host during it but the env's action check
(``env.check_actions``). Checkpoints are taken at iteration boundaries and hold
everything the next iteration depends on: weights, optimisers, shuffling and
global RNG states, the curriculum, the simulator state
(``BarnNavEnv.get_sim_state``) and the carried tensordict (``TensorDict.to_dict``),
all through public TorchRL and tensordict API. On the CPU backend a resumed run
therefore continues exactly as if it had never stopped. SIGINT/SIGTERM finish the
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
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import CudaGraphModule, TensorDictModuleBase
from torchrl import compile_with_warmup
from torchrl.envs.utils import ExplorationType, set_exploration_type

from gcl.config import CompileConfig, load, to_dict, to_yaml, validate
from gcl.errors import UserError
from gcl.env_factory import load_taskset, make_base_env, task_splits
from gcl.evaluate import EvalResult, evaluate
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


def collection_policy(policy, compiling: CompileConfig, device: torch.device):
    """``policy`` as collection calls it: compiled (``compile.policy``, TorchRL's ``compile_with_warmup``) and/or
    replayed as CUDA graphs (``compile.cudagraphs``, tensordict's ``CudaGraphModule``), as TorchRL's collectors do."""
    if compiling.policy:
        policy = compile_with_warmup(policy, warmup=1, **compiling.torch_compile_kwargs())
    if compiling.cudagraphs:
        policy = CudaGraphModule(policy, in_keys=[], out_keys=[], device=device)
    return policy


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


#: the keys of :func:`episode_stats` after ``episodes``, and the ``"next"`` entries they average
EPISODE_STATS = {"return": "episode_reward", "success": "success", "collision": "collision", "progress": "progress",
                 "steps": "step_count"}


def episode_stats(batch: TensorDictBase) -> dict[str, float]:
    """Means over the episodes that finished inside a collected batch ``[N, T]`` (NaN if none); one host read."""
    nxt = batch["next"]
    done = nxt["done"].squeeze(-1)
    sums = [torch.where(done, nxt[key].squeeze(-1).double(), 0.0).sum() for key in EPISODE_STATS.values()]
    count, *sums = torch.stack([done.sum().double(), *sums]).tolist()
    return {"episodes": count, **{k: (v / count if count else math.nan) for k, v in zip(EPISODE_STATS, sums)}}


class CurriculumEnv:
    """The env stack that training and ``gcl bench env`` step: a ``BarnNavEnv`` whose tasks a curriculum gives.

    Per step, :meth:`step_and_maybe_reset`: one ``BarnNavEnv.step_and_maybe_reset`` (one backend
    call: the step and the restarts of the envs it ended, each on the pool row of its input's
    ``task_index``), then the curriculum transform's bookkeeping (:meth:`CurriculumTransform.record`)
    and the rows the envs restart on at the next step (:meth:`CurriculumTransform.restart_index`),
    written as the returned tensordict's ``task_index``. All of it tensor ops on the env's device:
    nothing is read on the host but the env's action check.

    At an iteration boundary, :meth:`end_iteration`: the curriculum's update
    (:meth:`Curriculum.update`), then a TorchRL reset (``env.reset`` with ``_reset`` and the
    curriculum's ``task`` / ``task_index``) of the envs whose slot got a new task. The curriculum's
    real tasks must be the env's task pool, row for row (the trainer builds both from the
    training split).

    Args:
        env: the ``BarnNavEnv`` (``num_envs == curriculum.num_envs``).
        curriculum: a :class:`~gcl.curriculum.Curriculum`; its transform's tables go to the env's device.

    Attributes:
        td: the carried tensordict (the next step's input), after :meth:`reset`.
    """

    def __init__(self, env, curriculum):
        if env.num_envs != curriculum.num_envs:
            raise ValueError(f"the env has {env.num_envs} envs, the curriculum {curriculum.num_envs}")
        self.env, self.curriculum, self.transform = env, curriculum, curriculum.transform
        self.transform.set_device(env.device)
        self.td: TensorDictBase | None = None

    @property
    def num_envs(self) -> int:
        return self.env.num_envs

    def reset(self, envs: torch.Tensor | None = None) -> TensorDictBase:
        """Start the episodes of every env (or those where ``envs [N]`` bool) on the curriculum's tasks.

        Sets and returns :attr:`td`. A TorchRL reset (a few host reads), once per iteration at most.
        """
        n, dev = self.env.num_envs, self.env.device
        mask = torch.ones(n, dtype=torch.bool, device=dev) if envs is None else envs.to(dev)
        entries = self.transform.reset_entries(TensorDict({"_reset": mask.unsqueeze(-1)}, batch_size=[n], device=dev))
        if self.td is None or envs is None:
            td = self.env.reset(entries)
        else:
            td = self.env.reset(self.td.update(entries))
        td = td.exclude("task", "_reset")
        self.td = td.set("task_index", self.transform.restart_index())
        return self.td

    def step_and_maybe_reset(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        """TorchRL's ``step_and_maybe_reset`` of the stack: ``(tensordict with "next", next step's input)``."""
        tensordict, carried = self.env.step_and_maybe_reset(tensordict)
        self.transform.record(tensordict, tensordict.get("next"))
        return tensordict, carried.set("task_index", self.transform.restart_index())

    @torch.no_grad()
    def collect(self, policy, steps: int) -> TensorDictBase:
        """``steps`` steps of ``policy`` (sampled actions) from :attr:`td`: the batch ``[N, steps]``."""
        td, out = self.td, []
        with set_exploration_type(ExplorationType.RANDOM):
            for _ in range(steps):
                acted = policy(td)
                if acted is not td:
                    td.update(acted)
                step, td = self.step_and_maybe_reset(td)
                out.append(step)
        self.td = td
        return torch.stack(out, dim=1)

    def end_iteration(self) -> dict[str, float]:
        """The curriculum's update at an iteration boundary, and the restart of the envs given new tasks."""
        logs, restart = self.curriculum.update()
        if restart is not None:
            self.reset(restart)
        return logs

    def state_dict(self) -> dict[str, Any]:
        """The simulator, the carried tensordict and the curriculum (CPU copies)."""
        return {"sim": self.env.get_sim_state(), "td": self.td.cpu().to_dict(),
                "curriculum": self.curriculum.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.curriculum.load_state_dict(state["curriculum"])
        self.env.set_sim_state(state["sim"])
        self.td = TensorDict(state["td"], batch_size=self.env.batch_size).to(self.env.device)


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

        # env stack, agents, policy
        self.base_env = make_base_env(vars(cfg.env), self.num_envs, self.splits["train"].grids, cfg.seed,
                                      time_limit_s=cfg.env.train_time_limit_s)
        self.env = CurriculumEnv(self.base_env, self.curriculum)
        compiling = cfg.compile
        update_compile = compiling.torch_compile_kwargs() if compiling.update else None
        self.student = PPOAgent(*make_agent_modules(cfg.model, self.base_env), cfg.ppo, seed=cfg.seed, name="student",
                                compile=update_compile)
        self.antagonist = None
        policy = self.student.actor
        if self.curriculum.uses_antagonist:
            self.antagonist = PPOAgent(*make_agent_modules(cfg.model, self.base_env), cfg.ppo, seed=cfg.seed + 1,
                                       name="antagonist", compile=update_compile)
            policy = SplitPolicy(self.student.actor, self.antagonist.actor, self.num_slots)
        self.frames_per_batch = self.num_envs * tcfg.frames_per_env
        self.policy = collection_policy(policy, compiling, self.base_env.device)
        self._eval_envs: dict[str, Any] = {}
        self.iteration, self.frames, self.wall_time = 0, 0, 0.0
        self.snapshots_done: list[float] = []
        if state is not None:
            self._restore(state)
        else:
            self.env.reset()
        self.logger = RunLogger(self.run.root, cfg.logger, self.run.root.name,
                                wandb_id=None if state is None else state.get("wandb_id"),
                                job_type=cfg.method.name, tags=(cfg.method.name, f"seed={cfg.seed}"))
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
            "env": self.env.state_dict(),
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
        self.env.load_state_dict(state["env"])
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
            self.logger.log_summary({f"test/{k}": v for k, v in result.summary.items()})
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
        batch = self.env.collect(self.policy, tcfg.frames_per_env)
        if self.base_env.device.type == "cuda":  # the collection queues its work: wait for it to time it
            torch.cuda.synchronize(self.base_env.device)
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
        scalars.update({k if "/" in k else f"curriculum/{k}": float(v) for k, v in self.env.end_iteration().items()})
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
