"""Curricula for BARN built from a method config: Base RL, Manual CL, CLUTR, GCL and its ablations.

:func:`build_curriculum` is the trainer's factory. A method is a :class:`MethodConfig`
(``configs/method/<name>.yaml`` overrides its defaults, which are Base RL's):

``sampler``
    ``uniform`` (Base RL), ``ordered`` (Manual CL) or ``teacher`` (CLUTR, GCL).
``antagonist``
    run an antagonist beside the student (regret needs it).
``epsilon``
    grounding probability: a slot's new task is a real training task with this
    probability, else the teacher's decode (teacher sampler only).
``regret``
    ``flexible`` (the paper) or ``paired``.
``episodes_per_task``
    episodes each agent of a slot plays before the slot's task is scored.
``ordered``
    Manual CL window (:class:`OrderedWindowConfig`): ``start_fraction``, ``end_fraction`` of
    the path-length-sorted training tasks.
``vae``
    the task decoder (:class:`VAEDecoderConfig`): ``checkpoint`` (path; relative paths are
    tried from the working directory, then the shipped files: :func:`gcl.resources.resolve_path`),
    ``repair_tries``,
    ``repair_sigma``.
``teacher``
    :class:`gcl.teacher.TeacherConfig` (``history``, ``state``, ``task_in_state``,
    ``perf_in_state``, ``ppo`` ...).
``log``
    ``path_length_sample``: tasks given per measured iteration whose shortest path is
    measured for the difficulty log; ``path_length_interval``: measured every that many
    iterations (the first one included); each measurement costs about 3.5 ms a task on the host.
    Samplers that draw real tasks on the device (Base RL, Manual CL) log instead the exact mean
    obstacle density and shortest path of every task given, from per-task values summed on the
    device (:func:`row_measures`, the transform's ``row_measures``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from barn_nav.geometry import WALL_ROWS
from barn_nav.maps import TaskError, TaskSet
from barn_nav.sim.config import SettingError, check_fields, setting
from gcl.curriculum.samplers import (EpsilonMixtureSampler, OrderedTaskSampler, TaskSampler,
                                     TeacherTaskSampler, UniformTaskSampler)
from gcl.curriculum.transform import CurriculumTransform
from gcl.errors import UserError
from gcl.regret import REGRET_KINDS
from gcl.resources import resolve_path
from gcl.teacher import Teacher, TeacherConfig
from gcl.vae import DecodeConfig, TaskDecoder, TaskVAE

SAMPLERS = ("uniform", "ordered", "teacher")


@dataclasses.dataclass(frozen=True)
class OrderedWindowConfig:
    """Manual CL's easy-to-hard window over the path-length-sorted training tasks
    (:class:`~gcl.curriculum.samplers.OrderedTaskSampler`): its upper end grows linearly with
    training progress from ``start_fraction`` to ``end_fraction`` of the sorted list."""

    start_fraction: float = setting(0.2, gt=0, le=1)
    end_fraction: float = setting(1.0, gt=0, le=1)

    def __post_init__(self):
        check_fields(self)
        if self.end_fraction < self.start_fraction:
            raise SettingError("end_fraction", self.end_fraction, f"must be >= start_fraction ({self.start_fraction})")


@dataclasses.dataclass(frozen=True)
class VAEDecoderConfig:
    """The task VAE the teacher's latents are decoded by, and how invalid decodes are repaired
    (:class:`gcl.vae.DecodeConfig`, whose defaults these are)."""

    checkpoint: str = "assets/vae_real.pt"
    repair_tries: int = setting(DecodeConfig.repair_tries, ge=0)
    repair_sigma: float = setting(DecodeConfig.repair_sigma, gt=0)

    def __post_init__(self):
        check_fields(self)


@dataclasses.dataclass(frozen=True)
class CurriculumLogConfig:
    """What the curriculum measures for its log: the shortest path of ``path_length_sample`` tasks given,
    every ``path_length_interval`` iterations (the host computes them, about 3.5 ms a task)."""

    path_length_sample: int = setting(16, ge=1)
    path_length_interval: int = setting(1, ge=1)

    def __post_init__(self):
        check_fields(self)


@dataclasses.dataclass(frozen=True)
class MethodConfig:
    """A curriculum method (see the module docstring for the meaning of each key); the defaults are Base RL."""

    name: str = "base_rl"
    sampler: str = setting("uniform", choices=SAMPLERS)
    antagonist: bool = False
    epsilon: float = setting(0.0, ge=0, le=1)
    regret: str = setting("flexible", choices=REGRET_KINDS)
    episodes_per_task: int = setting(1, ge=1)
    ordered: OrderedWindowConfig = OrderedWindowConfig()
    vae: VAEDecoderConfig = VAEDecoderConfig()
    teacher: TeacherConfig = TeacherConfig()
    log: CurriculumLogConfig = CurriculumLogConfig()

    def __post_init__(self):
        check_fields(self)
        if self.sampler == "teacher" and not self.antagonist:
            raise SettingError("antagonist", self.antagonist, "the teacher's reward is regret, which needs antagonist: true")


#: the per-task values a device-drawing curriculum sums for its log (``curriculum/<name>``)
ROW_MEASURES = ("task_density", "task_path_length")


def interior_density(grids: torch.Tensor) -> torch.Tensor:
    """Obstacle fraction of the cells off the wall rows, per grid: ``[B, 30, 30]`` -> ``[B]``."""
    return grids[..., WALL_ROWS[0] + 1 : WALL_ROWS[1], :].float().mean((-1, -2))


def row_measures(real_tasks: TaskSet, tasks: torch.Tensor, lengths: np.ndarray | None = None) -> dict[str, torch.Tensor]:
    """:data:`ROW_MEASURES` of every real task: ``{"task_density": [K], "task_path_length": [K]}`` float64.

    ``lengths``: the tasks' shortest paths (m) where already known (Manual CL's order); else
    :func:`path_lengths`. Without a route for every task the path length is left out (its mean would
    be infinite); the curriculum then logs a sample's, as for the teacher's tasks.
    """
    out = {"task_density": interior_density(tasks).double()}
    lengths = path_lengths(real_tasks) if lengths is None else lengths
    if np.isfinite(lengths).all():
        out["task_path_length"] = torch.from_numpy(np.asarray(lengths, dtype=np.float64))
    return out


class Curriculum:
    """A method's task curriculum, as the trainer uses it.

    Attributes:
        name: the method's name.
        uses_antagonist: the trainer runs ``2 * num_slots`` envs, ``[0, M)`` student and
            ``[M, 2M)`` antagonist; env ``i`` and ``i + M`` play slot ``i``'s task.
        transform: the :class:`CurriculumTransform` that gives the envs their tasks and scores them.
        sampler: where the tasks come from.
        decoder: the VAE decoder G (teacher methods) or None.
    """

    def __init__(self, name: str, transform: CurriculumTransform, sampler: TaskSampler,
                 decoder: TaskDecoder | None = None, path_length_sample: int = 16, path_length_interval: int = 1):
        self.name = name
        self.transform = transform
        self.sampler = sampler
        self.decoder = decoder
        self.uses_antagonist = transform.agents_per_slot == 2
        self.path_length_sample, self.path_length_interval = path_length_sample, path_length_interval
        self.updates = 0  # boundaries passed (the path-length log runs on every path_length_interval-th)
        self.progress = 0.0
        self._repairs_seen = (0, 0, 0)

    @property
    def num_envs(self) -> int:
        return self.transform.num_envs

    def set_progress(self, fraction: float) -> None:
        """Training progress in ``[0, 1]`` (Manual CL's window follows it)."""
        self.progress = min(max(float(fraction), 0.0), 1.0)
        self.sampler.set_progress(self.progress)

    def update(self) -> tuple[dict[str, float], torch.Tensor | None]:
        """Once per collector iteration (the boundary): the teacher's PPO update, the next tasks, the scalars.

        Returns ``(scalars, envs to restart now)``: :meth:`CurriculumTransform.end_iteration`'s
        ``[N]`` bool mask of the envs whose slot got its next task (None if none did); the caller
        resets them onto it.
        """
        logs, restart = self.transform.end_iteration()
        logs = dict(logs)
        scalars, given = self.transform.pop_log()
        for key in ("tasks_finished", "student_return", "antagonist_return", "regret", "tasks_given",
                    "fraction_real", "replay_episodes", *ROW_MEASURES):
            if key in scalars:
                logs[f"curriculum/{key}"] = scalars[key]
        summed = self.transform.measure_names  # measured on the device, of every task given
        if given is not None:
            if "task_density" not in summed:
                logs["curriculum/task_density"] = interior_density(given).mean().tolist()
            if "task_path_length" not in summed and self.updates % self.path_length_interval == 0:
                logs["curriculum/task_path_length"] = self._mean_path_length(given)
        if isinstance(self.sampler, OrderedTaskSampler):
            logs["curriculum/window_fraction"] = self.sampler.window() / len(self.sampler.order)
        if self.decoder is not None:
            now = (self.decoder.num_decoded, self.decoder.num_resampled, self.decoder.num_fallback)
            delta = [a - b for a, b in zip(now, self._repairs_seen)]
            self._repairs_seen = now
            logs["curriculum/decoded"] = float(delta[0])
            logs["curriculum/decode_resampled"] = float(delta[1])
            logs["curriculum/decode_fallback"] = float(delta[2])
        self.updates += 1
        return logs, restart

    def _mean_path_length(self, tasks: torch.Tensor) -> float:
        from barn_nav.maps.paths import shortest_paths

        lengths, _ = shortest_paths(tasks[: self.path_length_sample].numpy())
        lengths = lengths[np.isfinite(lengths)]
        return float(lengths.mean()) if lengths.size else float("nan")

    def snapshot(self, k: int) -> torch.Tensor:
        """``k`` tasks being played now, ``[k, 30, 30]`` bool on the host: slots ``0, 1, ...`` (cycling).

        Before the first reset the slots are filled by the sampler first.
        """
        self.transform.start()
        slots = torch.arange(k, device=self.transform.device) % self.transform.num_slots
        return self.transform.slot_task[slots].cpu()

    def state_dict(self) -> dict:
        return {"name": self.name, "progress": self.progress, "updates": self.updates,
                "sampler": self.sampler.state_dict(), "transform": self.transform.curriculum_state()}

    def load_state_dict(self, state: dict) -> None:
        if state.get("name") != self.name:
            raise UserError(f"curriculum state is for method {state.get('name')!r}, not {self.name!r}")
        self.set_progress(state["progress"])
        self.updates = int(state.get("updates", 0))  # checkpoints of before the counter: count from 0
        self.sampler.load_state_dict(state["sampler"])
        self.transform.load_curriculum_state(state["transform"])


def path_lengths(real_tasks: TaskSet) -> np.ndarray:
    """Shortest path length (m) of every task, computed where the task set lacks it (not finite: no route)."""
    lengths = np.asarray(real_tasks.path_length, dtype=np.float64).copy()
    missing = np.isnan(lengths)
    if missing.any():
        from barn_nav.maps.paths import shortest_paths

        lengths[missing] = shortest_paths(real_tasks.grids[missing])[0]
    return lengths


def _difficulty(real_tasks: TaskSet) -> np.ndarray:
    """Manual CL's order: :func:`path_lengths`, every task with a route."""
    lengths = path_lengths(real_tasks)
    if not np.isfinite(lengths).all():
        bad = int(np.flatnonzero(~np.isfinite(lengths))[0])
        raise TaskError(f"training task {real_tasks.names[bad]} has no route from start to goal")
    return lengths


def build_curriculum(cfg: MethodConfig, real_tasks: TaskSet, num_slots: int, device=None, seed: int = 0) -> Curriculum:
    """The curriculum of a method (``configs/method/<name>.yaml``) over ``real_tasks``.

    Args:
        cfg: the method; see the module docstring.
        real_tasks: the real training tasks (e.g. ``default_taskset().subset("train")``).
        num_slots: M, task slots; the env batch is ``M`` (no antagonist) or ``2 M``.
        device: where the teacher's networks and the task VAE live (the training device: the
            boundary's decodes and teacher updates are many small kernels).
        seed: seeds every random draw of the curriculum.
    """
    if len(real_tasks) == 0:
        raise TaskError("the real task set is empty")
    tasks = torch.from_numpy(np.asarray(real_tasks.grids, dtype=bool))
    decoder, measures = None, None
    if cfg.sampler == "uniform":
        sampler: TaskSampler = UniformTaskSampler(tasks, seed=seed)
        measures = row_measures(real_tasks, tasks)
    elif cfg.sampler == "ordered":
        lengths = _difficulty(real_tasks)
        sampler = OrderedTaskSampler(tasks, torch.from_numpy(lengths), cfg.ordered.start_fraction,
                                     cfg.ordered.end_fraction, seed=seed)
        measures = row_measures(real_tasks, tasks, lengths)
    else:
        vae, train_grids, _ = TaskVAE.load(resolve_path(cfg.vae.checkpoint), device=device)
        decode = DecodeConfig(repair_tries=cfg.vae.repair_tries, repair_sigma=cfg.vae.repair_sigma)
        decoder = TaskDecoder(vae, train_grids, decode, generator=torch.Generator().manual_seed(seed + 3))
        teacher = Teacher(vae.latent_dim, num_slots, cfg.teacher, device=device, seed=seed + 2)
        sampler = TeacherTaskSampler(teacher, decoder)
        if cfg.epsilon > 0:
            sampler = EpsilonMixtureSampler(UniformTaskSampler(tasks, seed=seed), sampler, cfg.epsilon,
                                            seed=seed + 1)
    agents = 2 if cfg.antagonist else 1
    transform = CurriculumTransform(sampler, num_slots, agents_per_slot=agents, regret=cfg.regret,
                                    episodes_per_task=cfg.episodes_per_task,
                                    row_measures=measures if sampler.draws_on_device and agents == 1 else None)
    return Curriculum(cfg.name, transform, sampler, decoder, cfg.log.path_length_sample,
                      cfg.log.path_length_interval)
