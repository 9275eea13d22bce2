"""CurriculumTransform: a TorchRL transform that gives each env its task at reset and scores it.

Works for any batched TorchRL env whose reset accepts a task tensor
(``task_key``, shape ``[N, *task_shape]``, all-zero rows for envs not being
reset) and that reports ``reward`` and ``done``.

Slots. The ``N`` envs are grouped into ``M = num_slots`` task slots;
``agents_per_slot = A`` envs play each slot (``N = A * M``), env ``a * M + i``
being agent ``a`` on slot ``i`` (agent 0 = student, 1 = antagonist). A slot
holds one task at a time:

* every env of the slot is reset onto the slot's current task; an env that
  finishes an episode before its partners replays the same task;
* once every agent of the slot finished at least ``episodes_per_task``
  episodes *started on that task*, the slot's task is finished: its episode
  statistics (per agent: mean and max return, see :mod:`gcl.regret`) and, with
  two agents, its regret, go to the sampler's ``observe``, and the sampler
  draws the slot's next task at once. Each env picks the new task up at its
  next reset (an env still mid-episode finishes the old task first; that
  episode trains the agent but does not count for the new task).

With ``A = 1`` a slot is one env and it gets a new task after every episode.
Outcomes and the tasks handed out since the last :meth:`pop_log` are kept for
logging.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.transforms import Transform

from gcl.curriculum.samplers import TaskSampler
from gcl.regret import compute_regret

AGENT_NAMES = ("student", "antagonist")


class CurriculumTransform(Transform):
    """Fill the reset ``task_key`` from a :class:`TaskSampler` and report finished slot tasks back to it.

    Args:
        sampler: gives tasks (``sample(slots)``) and receives outcomes (``observe``).
        num_slots: M, task slots.
        agents_per_slot: A, 1 (student only) or 2 (student and antagonist).
        task_key: the reset entry the env reads its task from.
        task_shape: shape of one task (``(30, 30)`` for BARN).
        task_dtype: dtype of the task entry.
        reward_key, done_key: per-step entries of the env's ``next`` tensordict (``[N, 1]`` or ``[N]``).
        regret: ``flexible`` or ``paired`` (see :mod:`gcl.regret`); used when A = 2.
        episodes_per_task: episodes every agent of a slot plays before the task is finished.
    """

    def __init__(self, sampler: TaskSampler, num_slots: int, agents_per_slot: int = 1, task_key="task",
                 task_shape: tuple[int, ...] = (30, 30), task_dtype: torch.dtype = torch.bool,
                 reward_key="reward", done_key="done", regret: str = "flexible", episodes_per_task: int = 1):
        super().__init__(in_keys=[], out_keys=[])
        if agents_per_slot not in (1, 2):
            raise ValueError(f"agents_per_slot must be 1 or 2, got {agents_per_slot}")
        if num_slots < 1 or episodes_per_task < 1:
            raise ValueError("num_slots and episodes_per_task must be >= 1")
        self.sampler = sampler
        self.num_slots, self.agents_per_slot = num_slots, agents_per_slot
        self.num_envs = num_slots * agents_per_slot
        self.task_key, self.task_shape, self.task_dtype = task_key, tuple(task_shape), task_dtype
        self.reward_key, self.done_key = reward_key, done_key
        self.regret_kind, self.episodes_per_task = regret, episodes_per_task
        m, a = num_slots, agents_per_slot
        self.slot_task = torch.zeros((m, *self.task_shape), dtype=task_dtype)
        self.slot_sample: TensorDict | None = None  # what the sampler gave, per slot
        self.slot_generation = torch.zeros(m, dtype=torch.long)
        self.env_generation = torch.full((self.num_envs,), -1, dtype=torch.long)
        self.episode_return = torch.zeros(self.num_envs)
        self.return_sum = torch.zeros(m, a)
        self.return_max = torch.full((m, a), -torch.inf)
        self.episode_count = torch.zeros(m, a, dtype=torch.long)
        self._outcomes: list[TensorDict] = []
        self._given: list[TensorDict] = []

    # ----------------------------------------------------------- slot logic
    @property
    def started(self) -> bool:
        return self.slot_sample is not None

    def env_slot(self, env: torch.Tensor) -> torch.Tensor:
        """Slot of each env index (``env % M``)."""
        return env % self.num_slots

    def start(self) -> None:
        """Draw every slot's first task (done by the first reset; a no-op once started)."""
        if not self.started:
            self._assign(torch.arange(self.num_slots))

    def _assign(self, slots: torch.Tensor) -> None:
        """Draw new tasks for ``slots [k]`` and reset their statistics."""
        drawn = self.sampler.sample(slots).cpu()
        if self.slot_sample is None:  # the first draw is for every slot: it fixes the layout
            self.slot_sample = drawn[torch.zeros(self.num_slots, dtype=torch.long)].clone()
        self.slot_sample[slots] = drawn
        self.slot_task[slots] = drawn["task"].to(self.task_dtype)
        self.slot_generation[slots] += 1
        self.return_sum[slots] = 0.0
        self.return_max[slots] = -torch.inf
        self.episode_count[slots] = 0
        self._given.append(drawn.select("task", "is_real"))

    def _finish(self, slots: torch.Tensor) -> None:
        """Score the finished tasks of ``slots [k]``, report them, draw the next ones."""
        counts = self.episode_count[slots].clamp_min(1)
        outcome = TensorDict({"slot": slots, "task": self.slot_task[slots],
                              "sample": self.slot_sample[slots]}, batch_size=[slots.numel()])
        for a in range(self.agents_per_slot):
            outcome[AGENT_NAMES[a]] = TensorDict({
                "return_mean": self.return_sum[slots, a] / counts[:, a],
                "return_max": self.return_max[slots, a],
                "episodes": self.episode_count[slots, a],
            }, batch_size=[slots.numel()])
        if self.agents_per_slot == 2:
            compute_regret(outcome, self.regret_kind)
        self.sampler.observe(outcome)
        self._outcomes.append(outcome.exclude("sample", "task"))
        self._assign(slots)

    def pop_log(self) -> tuple[TensorDict | None, TensorDict | None]:
        """``(outcomes, tasks_given)`` since the last call, each a TensorDict[k] or None if empty."""
        outcomes = torch.cat(self._outcomes) if self._outcomes else None
        given = torch.cat(self._given) if self._given else None
        self._outcomes, self._given = [], []
        return outcomes, given

    # ------------------------------------------------------- transform hooks
    def _check_batch(self, batch_size) -> None:
        if tuple(batch_size) != (self.num_envs,):
            raise ValueError(f"CurriculumTransform expects an env batch of [{self.num_envs}] "
                             f"({self.num_slots} slots x {self.agents_per_slot} agents), got {list(batch_size)}")

    def _reset_env_preprocess(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        # idempotent for a given reset (TorchRL may run it more than once per reset): tasks are drawn
        # in _step when a slot finishes, here they are only handed out
        parent = self.parent
        batch_size = parent.batch_size if parent is not None else torch.Size([self.num_envs])
        self._check_batch(batch_size)
        device = parent.device if parent is not None else None
        if tensordict is None:
            tensordict = TensorDict({}, batch_size=batch_size, device=device)
        reset = tensordict.get("_reset", None)
        reset = (torch.ones(self.num_envs, dtype=torch.bool) if reset is None
                 else reset.reshape(self.num_envs, -1).any(-1).cpu())
        self.start()
        envs = reset.nonzero().squeeze(-1)
        slots = self.env_slot(envs)
        task = torch.zeros((self.num_envs, *self.task_shape), dtype=self.task_dtype)
        task[envs] = self.slot_task[slots]
        self.env_generation[envs] = self.slot_generation[slots]
        self.episode_return[envs] = 0.0
        tensordict.set(self.task_key, task.to(tensordict.device) if tensordict.device is not None else task)
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        reward = next_tensordict.get(self.reward_key).reshape(self.num_envs, -1).sum(-1).detach().cpu()
        done = next_tensordict.get(self.done_key).reshape(self.num_envs, -1).any(-1).cpu()
        self.episode_return += reward
        if done.any():
            envs = done.nonzero().squeeze(-1)
            slots, agents = self.env_slot(envs), envs // self.num_slots
            current = self.env_generation[envs] == self.slot_generation[slots]
            envs, slots, agents = envs[current], slots[current], agents[current]
            ret = self.episode_return[envs]
            self.return_sum.index_put_((slots, agents), ret, accumulate=True)
            self.episode_count.index_put_((slots, agents), torch.ones_like(slots), accumulate=True)
            flat = slots * self.agents_per_slot + agents
            self.return_max.view(-1).scatter_reduce_(0, flat, ret, reduce="amax")
            self.episode_return[done] = 0.0
            finished = (self.episode_count >= self.episodes_per_task).all(-1)
            finished_slots = finished.nonzero().squeeze(-1)
            if finished_slots.numel():
                self._finish(finished_slots)
        return next_tensordict

    # ------------------------------------------------------------ checkpoint
    #: per-env / per-slot episode bookkeeping carried by checkpoints (so a resume is exact)
    _BOOKKEEPING = ("slot_task", "slot_generation", "env_generation", "episode_return", "return_sum",
                    "return_max", "episode_count")

    def curriculum_state(self) -> dict:
        """Slot tasks, sampler outputs and the running episode bookkeeping (copies)."""
        state = {k: getattr(self, k).clone() for k in self._BOOKKEEPING}
        state["slot_sample"] = None if self.slot_sample is None else self.slot_sample.to_dict()
        return state

    def load_curriculum_state(self, state: dict) -> None:
        """Restore :meth:`curriculum_state`; what was logged since construction is dropped."""
        for key in self._BOOKKEEPING:
            getattr(self, key).copy_(state[key])
        sample = state["slot_sample"]
        self.slot_sample = None if sample is None else TensorDict(sample, batch_size=[self.num_slots])
        self._outcomes, self._given = [], []
