"""Task samplers: where each slot's next task comes from.

A sampler answers :meth:`TaskSampler.sample` for a batch of slots with a
TensorDict ``[k]`` holding ``task [k, *task_shape]``, ``is_real [k]`` bool, for
a task that is a row of the real tasks its ``task_index [k]`` (-1 otherwise),
and whatever it needs to learn from the outcome later (a teacher's observation,
action and log-probability). :class:`~gcl.curriculum.transform.CurriculumTransform`
keeps that TensorDict with the slot and hands it back to :meth:`TaskSampler.observe`
once the slot's task is finished, together with the episode statistics
(``("student", "return_mean")``, ... and ``regret`` when there is an
antagonist; see :mod:`gcl.regret`). ``sample`` and ``observe`` run on the host,
at iteration boundaries (:meth:`CurriculumTransform.end_iteration`).

A sampler whose draws need no outcome (:attr:`TaskSampler.draws_on_device`) can
also :meth:`~TaskSampler.draw` task rows on the env's device: the transform then
gives a single-agent slot its next task the moment its task is finished, inside
the collection loop, without the host.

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

    #: whether :meth:`draw` gives tasks on the device (rows of :attr:`tasks`); such a sampler learns nothing
    #: from outcomes, so its draws can be made the moment a task is finished
    draws_on_device: bool = False

    def sample(self, slots: torch.Tensor) -> TensorDict:
        """Tasks for ``slots [k]`` (long): TensorDict[k] with ``task`` and ``is_real``."""
        raise NotImplementedError

    def draw(self, num: int, device: torch.device) -> torch.Tensor:
        """``num`` task rows ``[num]`` int64 drawn on ``device`` (``draws_on_device`` samplers)."""
        raise NotImplementedError(f"{type(self).__name__} does not draw on the device")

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

    Samples carry ``task_index [k]`` (row in ``tasks``) and ``is_real = True``. :meth:`sample` draws
    with the sampler's CPU generator, :meth:`draw` with a generator of its own on the device
    (seeded from ``seed`` at its first draw).
    """

    draws_on_device = True

    def __init__(self, tasks: torch.Tensor, seed: int = 0):
        if tasks.shape[0] == 0:
            raise ValueError("UniformTaskSampler needs at least one task")
        self.tasks = tasks
        self.seed = int(seed)
        self.generator = torch.Generator().manual_seed(seed)
        self.device_generator: torch.Generator | None = None

    def _draw(self, k: int, high: int) -> torch.Tensor:
        return torch.randint(high, (k,), generator=self.generator)

    def _on(self, device) -> torch.Generator:
        """The generator of :meth:`draw` on ``device`` (made at the first draw there)."""
        device = torch.device(device)
        if self.device_generator is None or self.device_generator.device != device:
            self.device_generator = torch.Generator(device=device).manual_seed(self.seed + 1)
        return self.device_generator

    def draw(self, num: int, device: torch.device) -> torch.Tensor:
        return torch.randint(self.tasks.shape[0], (num,), generator=self._on(device), device=device)

    def sample(self, slots: torch.Tensor) -> TensorDict:
        k = slots.numel()
        index = self._draw(k, self.tasks.shape[0])
        return TensorDict({"task": self.tasks[index], "task_index": index,
                           "is_real": torch.ones(k, dtype=torch.bool)}, batch_size=[k])

    def state_dict(self) -> dict:
        device = self.device_generator
        return {"rng": self.generator.get_state(), "device_rng": None if device is None else
                (str(device.device), device.get_state())}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["rng"])
        if state.get("device_rng") is not None:
            device, rng = state["device_rng"]
            self._on(device).set_state(rng)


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
        self._order_on = self.order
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

    def draw(self, num: int, device: torch.device) -> torch.Tensor:
        if self._order_on.device != torch.device(device):  # a copy of the order where the draws are made
            self._order_on = self.order.to(device)
        return self._order_on[torch.randint(self.window(), (num,), generator=self._on(device), device=device)]

    def state_dict(self) -> dict:
        return {**super().state_dict(), "progress": self.progress}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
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
    zero-filled, ``task_index`` -1-filled) and ``is_real`` marks the source (``real`` or not).
    Outcomes go to both samplers, so the generated-task sampler (the teacher) sees the real tasks too.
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
                    fill = -1 if key == "task_index" else 0  # -1: not a row of the real tasks
                    out.set(key, torch.full((k, *value.shape[1:]), fill, dtype=value.dtype, device=value.device))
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
