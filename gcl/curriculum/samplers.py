"""Task samplers: where each slot's next task comes from.

A sampler answers :meth:`TaskSampler.sample` for a batch of slots with a
TensorDict ``[k]`` holding ``task [k, *task_shape]``, ``is_real [k]`` bool and
whatever it needs to learn from the outcome later (a teacher's observation,
action and log-probability). :class:`~gcl.curriculum.transform.CurriculumTransform`
keeps that TensorDict with the slot and hands it back to :meth:`TaskSampler.observe`
once the slot's task is finished, together with the episode statistics
(``("student", "return_mean")``, ... and ``regret`` when there is an
antagonist; see :mod:`gcl.regret`).

Samplers:

* :class:`UniformTaskSampler`: uniform over a fixed task set (Base RL).
* :class:`OrderedTaskSampler`: Manual CL; tasks sorted by a difficulty
  (shortest path length) and drawn uniformly from an easy-to-hard window.
* :class:`TeacherTaskSampler`: the GCL / CLUTR teacher decoding latents with ``G``.
* :class:`EpsilonMixtureSampler`: grounding; each draw is real with
  probability epsilon, else from the generated-task sampler.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase

from gcl.teacher import Teacher
from gcl.vae import TaskDecoder


class TaskSampler:
    """Interface of a task sampler (subclasses override what they need)."""

    def sample(self, slots: torch.Tensor) -> TensorDict:
        """Tasks for ``slots [k]`` (long): TensorDict[k] with ``task`` and ``is_real``."""
        raise NotImplementedError

    def observe(self, outcome: TensorDictBase) -> None:
        """Finished slot tasks: ``outcome [k]`` has ``slot``, ``sample`` (what :meth:`sample` gave) and stats."""

    def update(self) -> dict[str, float]:
        """Learn from what was observed since the last call; scalars to log."""
        return {}

    def set_progress(self, fraction: float) -> None:
        """Training progress in ``[0, 1]``."""

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass


class UniformTaskSampler(TaskSampler):
    """Uniform draws (with replacement) from ``tasks [N, *task_shape]``.

    Samples carry ``task_index [k]`` (row in ``tasks``) and ``is_real = True``.
    """

    def __init__(self, tasks: torch.Tensor, seed: int = 0):
        if tasks.shape[0] == 0:
            raise ValueError("UniformTaskSampler needs at least one task")
        self.tasks = tasks
        self.generator = torch.Generator().manual_seed(seed)

    def _draw(self, k: int, high: int) -> torch.Tensor:
        return torch.randint(high, (k,), generator=self.generator)

    def sample(self, slots: torch.Tensor) -> TensorDict:
        k = slots.numel()
        index = self._draw(k, self.tasks.shape[0])
        return TensorDict({"task": self.tasks[index], "task_index": index,
                           "is_real": torch.ones(k, dtype=torch.bool)}, batch_size=[k])

    def state_dict(self) -> dict:
        return {"rng": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["rng"])


class OrderedTaskSampler(UniformTaskSampler):
    """Manual CL: uniform over the easiest ``window(progress)`` tasks by ``difficulty [N]``.

    Tasks are sorted by difficulty (ascending, ties by index). At training
    progress ``p`` the window holds the easiest
    ``ceil(N * (start_fraction + (end_fraction - start_fraction) * p))`` tasks,
    so its upper end grows linearly from ``start_fraction`` to ``end_fraction``
    of the sorted list; its lower end stays at the easiest task, so easy tasks
    remain in rotation. ``task_index`` refers to the unsorted ``tasks``.
    """

    def __init__(self, tasks: torch.Tensor, difficulty: torch.Tensor, start_fraction: float = 0.2,
                 end_fraction: float = 1.0, seed: int = 0):
        super().__init__(tasks, seed)
        if not 0.0 < start_fraction <= end_fraction <= 1.0:
            raise ValueError(f"need 0 < start_fraction <= end_fraction <= 1, got {start_fraction}, {end_fraction}")
        difficulty = torch.as_tensor(difficulty, dtype=torch.float64)
        if difficulty.shape != (tasks.shape[0],) or not torch.isfinite(difficulty).all():
            raise ValueError("difficulty must be finite with one value per task")
        self.order = torch.sort(difficulty, stable=True).indices
        self.start_fraction, self.end_fraction = start_fraction, end_fraction
        self.progress = 0.0

    def set_progress(self, fraction: float) -> None:
        self.progress = min(max(float(fraction), 0.0), 1.0)

    def window(self, progress: float | None = None) -> int:
        """Number of (easiest) tasks in play at ``progress`` (default: the current one)."""
        p = self.progress if progress is None else progress
        frac = self.start_fraction + (self.end_fraction - self.start_fraction) * p
        return max(1, min(len(self.order), math.ceil(len(self.order) * frac - 1e-9)))

    def sample(self, slots: torch.Tensor) -> TensorDict:
        k = slots.numel()
        index = self.order[self._draw(k, self.window())]
        return TensorDict({"task": self.tasks[index], "task_index": index,
                           "is_real": torch.ones(k, dtype=torch.bool)}, batch_size=[k])

    def state_dict(self) -> dict:
        return {"rng": self.generator.get_state(), "progress": self.progress}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["rng"])
        self.progress = float(state["progress"])


class TeacherTaskSampler(TaskSampler):
    """Tasks decoded from the teacher's latents, ``task = G(z)``, ``z ~ pi^T(s^T)``.

    Samples carry ``("teacher", "observation" | "action" | "action_log_prob")``,
    the decoder's ``resampled`` / ``fallback`` repair flags and ``is_real = False``.
    :meth:`observe` records every finished task (real or generated) into the
    teacher's state through its VAE encoding and stores a learning transition
    (reward = ``regret``) for those the teacher generated.
    """

    def __init__(self, teacher: Teacher, decoder: TaskDecoder):
        self.teacher = teacher
        self.decoder = decoder

    def sample(self, slots: torch.Tensor) -> TensorDict:
        acted = self.teacher.act(slots).cpu()
        grids, repairs = self.decoder(acted["action"])
        k = slots.numel()
        return TensorDict({"task": grids, "is_real": torch.zeros(k, dtype=torch.bool),
                           "teacher": acted, **repairs}, batch_size=[k])

    def observe(self, outcome: TensorDictBase) -> None:
        slots = outcome["slot"]
        latent = self.decoder.vae.encode(outcome["task"])
        self.teacher.record(slots, latent, outcome["student", "return_mean"])
        own = ~outcome["sample", "is_real"]
        if own.any():
            acted = outcome["sample", "teacher"][own]
            self.teacher.add_transitions(acted, outcome["regret"][own], self.teacher.observation(slots[own]))

    def update(self) -> dict[str, float]:
        return self.teacher.update()

    def state_dict(self) -> dict:
        return {"teacher": self.teacher.state_dict(), "decoder_rng": self.decoder.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.teacher.load_state_dict(state["teacher"])
        self.decoder.generator.set_state(state["decoder_rng"])


class EpsilonMixtureSampler(TaskSampler):
    """Grounding: each slot's new task comes from ``real`` with probability ``epsilon``, else ``generated``.

    The output has the union of both samplers' keys (rows of the other source
    zero-filled) and ``is_real`` marks the source (``real`` or not). Outcomes go to both samplers,
    so the generated-task sampler (the teacher) sees the real tasks too.
    """

    def __init__(self, real: TaskSampler, generated: TaskSampler, epsilon: float, seed: int = 0):
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")
        self.real, self.generated, self.epsilon = real, generated, float(epsilon)
        self.generator = torch.Generator().manual_seed(seed)

    def sample(self, slots: torch.Tensor) -> TensorDict:
        k = slots.numel()
        use_real = torch.rand(k, generator=self.generator) < self.epsilon
        parts = [(use_real, self.real.sample(slots[use_real])), (~use_real, self.generated.sample(slots[~use_real]))]
        out = TensorDict({}, batch_size=[k])
        for mask, part in parts:
            for key, value in part.items(include_nested=True, leaves_only=True):
                if key not in out.keys(include_nested=True, leaves_only=True):
                    out.set(key, torch.zeros((k, *value.shape[1:]), dtype=value.dtype, device=value.device))
                out.get(key)[mask] = value
        out.set("is_real", use_real)
        return out

    def observe(self, outcome: TensorDictBase) -> None:
        self.real.observe(outcome)
        self.generated.observe(outcome)

    def update(self) -> dict[str, float]:
        return {**self.real.update(), **self.generated.update()}

    def set_progress(self, fraction: float) -> None:
        self.real.set_progress(fraction)
        self.generated.set_progress(fraction)

    def state_dict(self) -> dict:
        return {"rng": self.generator.get_state(), "real": self.real.state_dict(),
                "generated": self.generated.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["rng"])
        self.real.load_state_dict(state["real"])
        self.generated.load_state_dict(state["generated"])
