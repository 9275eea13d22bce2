"""CurriculumTransform: a TorchRL transform that gives each env its task at reset and scores it.

Works for any batched TorchRL env whose reset accepts a task tensor
(``task_key``, shape ``[N, *task_shape]``, all-zero rows for envs not being
reset) and that reports ``reward`` and ``done``. Everything it does per step is
tensor ops on the env's device (no value is read on the host); the host takes
part once per iteration, in :meth:`CurriculumTransform.end_iteration`.

Slots. The ``N`` envs are grouped into ``M = num_slots`` task slots;
``agents_per_slot = A`` envs play each slot (``N = A * M``), env ``a * M + i``
being agent ``a`` on slot ``i`` (agent 0 = student, 1 = antagonist). A slot
holds one task at a time:

* every env of the slot starts its episodes on the slot's task; an env that
  finishes an episode before its partners replays the same task;
* once every agent of the slot finished at least ``episodes_per_task`` episodes
  *started on that task*, the slot's task is finished: its episode statistics
  (per agent: mean and max return, see :mod:`gcl.regret`) and, with two agents,
  its regret are final.

What comes next depends on the sampler (:mod:`gcl.curriculum.samplers`):

* **On the device, at once**: a sampler that draws on the device
  (:attr:`~gcl.curriculum.samplers.TaskSampler.draws_on_device`: uniform real
  tasks, Manual CL's window) with one agent per slot gives the slot its next task
  the moment its task is finished, and the env starts its next episode on it
  (Base RL: a fresh uniform task every episode, as in the paper; Manual CL: a
  fresh task from the window of this iteration's training progress).
* **At the iteration boundary**: otherwise (the teacher, grounding, two agents),
  the slot's envs replay the finished task until :meth:`end_iteration`, called
  once per collector iteration. There the finished tasks go to the sampler's
  ``observe`` (slot order), the sampler learns (``update``: the teacher's PPO
  step on the decisions completed this iteration), draws the slots' next tasks
  (``sample``, on the host: the teacher's policy and the VAE decode with route
  repair), and those slots' envs restart on them at once (``end_iteration``
  returns which envs; the caller resets them). Replay episodes train the agents
  but are not scored; they are counted in the logs (``replay_episodes``).

What the boundary does to GCL (paper Algorithm 1). Each teacher decision ``a_t``
is made from the exact state ``s_t``: the latent and student return of the
task the slot finished before (``observe`` runs before ``sample``), one decision
per finished task, as in Algorithm 1; the policy that decides is the one updated
at the end of the iteration in which the previous task finished (Algorithm 1's
order: update, then act). Algorithm 1 plays each teacher task for one iteration;
here a task is played until both agents finished ``episodes_per_task`` episodes
on it (which can take several iterations) and then replayed for the rest of that
iteration. The cost is the replay time, at most one iteration per task.

Per step (:meth:`record`, TorchRL's ``_step``): episode returns (written to the
``"next"`` tensordict as ``return_key``, like TorchRL's ``RewardSum``), per-slot
episode counts, sums and maxima of the episodes that count, which slots finished,
generation counters: masked tensor ops over the whole batch. Per reset
(:meth:`reset_entries`, TorchRL's ``_reset_env_preprocess``): the reset envs'
slot tasks under ``task_key`` and, where a task is a row of the sampler's real
tasks, that row under ``index_key`` (an env whose task pool is those rows, like
``BarnNavEnv``, restarts from the row instead of the grid). An env that restarts
inside its own step (``BarnNavEnv.step_and_maybe_reset``) is given, before each
step, the row it restarts on if that step ends its episode (:meth:`restart_index`).
"""

from __future__ import annotations

import functools

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from gcl.cuda_graphs import GraphedFunction
from gcl.curriculum.samplers import TaskSampler
from gcl.regret import compute_regret
from gcl.transfer import to_device

AGENT_NAMES = ("student", "antagonist")

#: the per-iteration counters of :class:`CurriculumTransform` (device, read at :meth:`~CurriculumTransform.end_iteration`)
TALLY = ("tasks_finished", "student_return_sum", "replay_episodes", "tasks_given", "tasks_given_real")


def _per_env(per_slot: torch.Tensor, agents: int) -> torch.Tensor:
    """A per-slot tensor ``[M, ...]`` per env ``[A * M, ...]`` (env ``a * M + i`` is on slot ``i``; a copy)."""
    return per_slot.repeat(agents, *[1] * (per_slot.ndim - 1))


def _cleared(slots, slot_generation, slot_finished, return_sum, return_max, episode_count):
    """The slot statistics after the slots where ``slots [M]`` (bool) start over: a new task generation."""
    keep = ~slots[:, None]
    return (slot_generation + slots, slot_finished & ~slots, torch.where(keep, return_sum, 0.0),
            torch.where(keep, return_max, -torch.inf), torch.where(keep, episode_count, 0))


#: the tables one step's bookkeeping (:func:`record_step`) reads and rewrites, in its argument order
STEP_TABLES = ("episode_return", "env_generation", "slot_generation", "slot_finished", "episode_count", "return_sum",
               "return_max", "tally")
#: the tables it rewrites too where finished tasks are replaced on the device
DEVICE_DRAW_TABLES = ("slot_task", "slot_index", "slot_real", "slot_given")


def record_step(agents: int, episodes_per_task: int, tasks: torch.Tensor | None, measures: torch.Tensor | None,
                reward: torch.Tensor, done: torch.Tensor, *tables: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """One step of :class:`CurriculumTransform`'s bookkeeping as a pure function (what its ``record`` replays).

    Args:
        agents: ``A``, agents per slot.
        episodes_per_task: episodes every agent of a slot plays before its task is finished.
        tasks: the device sampler's tasks ``[K, *task_shape]`` (device draws), else ``None``.
        measures: their row measures ``[K, J]`` float64 (device draws; ``None``: none).
        reward, done: the step's ``[N, ...]`` rewards and done flags (summed / any-ed over trailing dims).
        tables: :data:`STEP_TABLES` (``[N]``, ``[M]``, ``[M, A]`` and the tally), then with device draws the rows
            ``[N]`` int64 each env restarted on and :data:`DEVICE_DRAW_TABLES`.

    Returns:
        The episode returns so far ``[N, 1]``, then the new ``tables`` (the rows left out).
    """
    n = reward.shape[0]
    m = n // agents
    (episode_return, env_generation, slot_generation, slot_finished, episode_count, return_sum, return_max,
     tally) = tables[:len(STEP_TABLES)]
    reward = reward.reshape(n, -1).sum(-1).detach().float()
    done = done.reshape(n, -1).any(-1)
    ret = episode_return + reward
    finished = _per_env(slot_finished, agents)
    counted = (done & (env_generation == _per_env(slot_generation, agents)) & ~finished).reshape(agents, m).T  # [M, A]
    per_slot = ret.reshape(agents, m).T
    episode_count = episode_count + counted
    return_sum = return_sum + torch.where(counted, per_slot, 0.0)
    return_max = torch.where(counted, torch.maximum(return_max, per_slot), return_max)
    tally = tally.clone()
    tally[2] += (done & finished).sum()
    ended = (episode_count >= episodes_per_task).all(-1) & ~slot_finished  # [M]
    device_tables = ()
    if tasks is not None:  # the finished slots take the rows their envs restarted on
        rows, slot_task, slot_index, slot_real, slot_given = tables[len(STEP_TABLES):]
        mean = return_sum[:, 0] / episode_count[:, 0].clamp_min(1)
        tally[0] += ended.sum()
        tally[1] += torch.where(ended, mean, 0.0).sum()
        slot_task = torch.where(ended.reshape(-1, *[1] * (tasks.ndim - 1)), tasks[rows], slot_task)
        device_tables = (slot_task, torch.where(ended, rows, slot_index), slot_real | ended, slot_given | ended)
        slot_generation, slot_finished, return_sum, return_max, episode_count = _cleared(
            ended, slot_generation, slot_finished, return_sum, return_max, episode_count)
        given = ended.sum()
        tally[3] += given
        tally[4] += given
        if measures is not None:
            tally[len(TALLY):] += torch.where(ended[:, None], measures[rows], 0.0).sum(0)
    else:
        slot_finished = slot_finished | ended
    episode_return = torch.where(done, 0.0, ret)
    env_generation = torch.where(done, _per_env(slot_generation, agents), env_generation)
    return (ret.unsqueeze(-1), episode_return, env_generation, slot_generation, slot_finished, episode_count,
            return_sum, return_max, tally, *device_tables)


class CurriculumTransform(Transform):
    """Fill the reset ``task_key`` from a :class:`TaskSampler` and report finished slot tasks back to it.

    Args:
        sampler: gives tasks (``sample(slots)``, or ``draw`` on the device) and receives outcomes (``observe``).
        num_slots: M, task slots.
        agents_per_slot: A, 1 (student only) or 2 (student and antagonist).
        task_key: the reset entry the env reads its task from.
        task_shape: shape of one task (``(30, 30)`` for BARN).
        task_dtype: dtype of the task entry.
        reward_key, done_key: per-step entries of the env's ``next`` tensordict (``[N, 1]`` or ``[N]``).
        regret: ``flexible`` or ``paired`` (see :mod:`gcl.regret`); used when A = 2.
        episodes_per_task: episodes every agent of a slot plays before the task is finished.
        index_key: the reset entry for a task's row among the sampler's real tasks (``[N]`` int64, -1
            where the task is not such a row); ``None``: none is written.
        return_key: the ``"next"`` entry of each env's episode return so far (``[N, 1]``).
        device: where the slot tables live (default: the env's device, at the first reset).
        row_measures: per-row values of the sampler's real tasks (``{name: [K]}``, e.g. obstacle density,
            shortest path), of which, with device draws, the log reports the mean over every task given
            (:meth:`pop_log`), summed on the device as the tasks are drawn.

    Attributes (``[M]`` per slot, ``[N]`` per env, ``[M, A]`` per slot and agent; on ``device``):
        slot_task, slot_index, slot_real, slot_generation, slot_finished; env_generation,
        episode_return; return_sum, return_max, episode_count.
    """

    def __init__(self, sampler: TaskSampler, num_slots: int, agents_per_slot: int = 1, task_key="task",
                 task_shape: tuple[int, ...] = (30, 30), task_dtype: torch.dtype = torch.bool,
                 reward_key="reward", done_key="done", regret: str = "flexible", episodes_per_task: int = 1,
                 index_key="task_index", return_key="episode_reward", device=None,
                 row_measures: dict[str, torch.Tensor] | None = None):
        super().__init__(in_keys=[], out_keys=[])
        if agents_per_slot not in (1, 2):
            raise ValueError(f"agents_per_slot must be 1 or 2, got {agents_per_slot}")
        if num_slots < 1 or episodes_per_task < 1:
            raise ValueError("num_slots and episodes_per_task must be >= 1")
        self.sampler = sampler
        self.num_slots, self.agents_per_slot = num_slots, agents_per_slot
        self.num_envs = num_slots * agents_per_slot
        self.task_key, self.task_shape, self.task_dtype = task_key, tuple(task_shape), task_dtype
        self.reward_key, self.done_key, self.index_key, self.return_key = reward_key, done_key, index_key, return_key
        self.regret_kind, self.episodes_per_task = regret, episodes_per_task
        #: whether finished tasks are replaced on the device at once (else at :meth:`end_iteration`)
        self.draws_on_device = bool(sampler.draws_on_device) and agents_per_slot == 1
        self.device = None if device is None else torch.device(device)
        measures = dict(row_measures or {})
        #: names of the row measures, summed in the tally after :data:`TALLY`'s counters
        self.measure_names: tuple[str, ...] = tuple(measures)
        self._measures = (torch.stack([torch.as_tensor(v, dtype=torch.float64) for v in measures.values()], -1)
                          if measures else None)  # [K, J]
        self._measures_on: torch.Tensor | None = None
        self.slot_sample: TensorDict | None = None  # what the sampler gave, per slot (host)
        self._tasks_on: torch.Tensor | None = None  # the device sampler's tasks, on the device
        self._outcomes: list[TensorDict] = []
        self._given: list[TensorDict] = []
        self._replays = 0.0
        self._device_log: tuple[torch.Tensor, torch.Tensor] | None = None
        self._graph_steps = False
        self._step_fn: GraphedFunction | None = None

    # ----------------------------------------------------------- slot logic
    @property
    def started(self) -> bool:
        return self.slot_sample is not None

    def set_device(self, device) -> None:
        """Where the slot tables live (moves them if the curriculum has started)."""
        self.device = torch.device(device)
        if self.started:
            for key in self._TABLES:
                setattr(self, key, getattr(self, key).to(self.device))

    def start(self, device=None) -> None:
        """Draw every slot's first task (done by the first reset; a no-op once started)."""
        if self.started:
            return
        if self.device is None:
            self.device = torch.device(device) if device is not None else torch.device("cpu")
        m, a, n, dev = self.num_slots, self.agents_per_slot, self.num_envs, self.device
        self.slot_task = torch.zeros((m, *self.task_shape), dtype=self.task_dtype, device=dev)
        self.slot_index = torch.full((m,), -1, dtype=torch.long, device=dev)
        self.slot_real = torch.zeros(m, dtype=torch.bool, device=dev)
        self.slot_generation = torch.zeros(m, dtype=torch.long, device=dev)
        self.slot_finished = torch.zeros(m, dtype=torch.bool, device=dev)
        self.slot_given = torch.zeros(m, dtype=torch.bool, device=dev)
        self.env_generation = torch.full((n,), -1, dtype=torch.long, device=dev)
        self.episode_return = torch.zeros(n, device=dev)
        self.return_sum = torch.zeros(m, a, device=dev)
        self.return_max = torch.full((m, a), -torch.inf, device=dev)
        self.episode_count = torch.zeros(m, a, dtype=torch.long, device=dev)
        self.tally = torch.zeros(self._tally_size, dtype=torch.float64, device=dev)
        slots = torch.arange(m)
        self._assign(slots, self.sampler.sample(slots))

    @property
    def _tally_size(self) -> int:
        return len(TALLY) + len(self.measure_names)

    def _per_env(self, per_slot: torch.Tensor) -> torch.Tensor:
        """A per-slot tensor ``[M, ...]`` per env ``[N, ...]`` (env ``a * M + i`` is on slot ``i``; a copy)."""
        return _per_env(per_slot, self.agents_per_slot)

    def _clear(self, slots: torch.Tensor) -> None:
        """Start the statistics of the slots where ``slots [M]`` (bool) over: a new task generation."""
        (self.slot_generation, self.slot_finished, self.return_sum, self.return_max,
         self.episode_count) = _cleared(slots, self.slot_generation, self.slot_finished, self.return_sum,
                                        self.return_max, self.episode_count)

    def _assign(self, slots: torch.Tensor, drawn: TensorDict) -> None:
        """Give ``slots [k]`` (host long) the sampler's tasks ``drawn`` (host TensorDict[k])."""
        drawn = drawn.cpu()
        if self.slot_sample is None:  # the first draw is for every slot: it fixes the layout
            self.slot_sample = drawn[torch.zeros(self.num_slots, dtype=torch.long)].clone()
        self.slot_sample[slots] = drawn
        at = to_device(slots, self.device)  # copies that do not wait for the device (the agents' updates)
        index = drawn.get("task_index", None)
        index = torch.full((slots.numel(),), -1, dtype=torch.long) if index is None else index.long()
        self.slot_task[at] = to_device(drawn["task"], self.device, self.task_dtype)
        self.slot_index[at] = to_device(index, self.device)
        self.slot_real[at] = to_device(drawn["is_real"], self.device)
        mask = torch.zeros(self.num_slots, dtype=torch.bool)
        mask[slots] = True
        self._clear(to_device(mask, self.device))
        self._given.append(drawn.select("task", "is_real"))

    def _tasks_on_device(self) -> torch.Tensor:
        if self._tasks_on is None or self._tasks_on.device != self.device:
            self._tasks_on = self.sampler.tasks.to(self.device, self.task_dtype)
        return self._tasks_on

    def _measures_on_device(self) -> torch.Tensor:
        if self._measures_on is None or self._measures_on.device != self.device:
            self._measures_on = self._measures.to(self.device)
        return self._measures_on

    def use_cuda_graph(self, enabled: bool = True) -> None:
        """Replay each step's bookkeeping (:meth:`record`) as one CUDA graph on a CUDA device
        (:class:`~gcl.cuda_graphs.GraphedFunction`): the same kernels, one launch."""
        self._graph_steps = bool(enabled)
        self._step_fn = None

    def _step_function(self) -> GraphedFunction:
        device_draws = self.draws_on_device
        tasks = self._tasks_on_device() if device_draws else None
        measures = self._measures_on_device() if device_draws and self._measures is not None else None
        fn = self._step_fn
        if fn is None or fn.constants[0] is not tasks or fn.constants[1] is not measures:
            step = functools.partial(record_step, self.agents_per_slot, self.episodes_per_task, tasks, measures)
            fn = self._step_fn = GraphedFunction(step, enabled=self._graph_steps, constants=(tasks, measures))
        return fn

    def record(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        """One step's bookkeeping from ``next_tensordict``'s reward and done (device ops only: :func:`record_step`).

        An env whose episode ended is taken to start its next one at once (TorchRL's
        ``step_and_maybe_reset``, or a reset right after), on the task :meth:`reset_entries` or
        :meth:`restart_index` gives it. With device draws, a slot whose task finished here takes the
        row its env restarted on (``tensordict``'s ``index_key``), or a fresh draw without one.
        """
        tables = [getattr(self, key) for key in STEP_TABLES]
        if self.draws_on_device:
            rows = tensordict.get(self.index_key, None) if self.index_key is not None else None
            rows = self.sampler.draw(self.num_slots, self.device) if rows is None else rows.reshape(self.num_envs).long()
            tables += [rows, *(getattr(self, key) for key in DEVICE_DRAW_TABLES)]
        fn = self._step_function()
        ret, *tables = fn(next_tensordict.get(self.reward_key), next_tensordict.get(self.done_key), *tables)
        for key, value in zip(STEP_TABLES + (DEVICE_DRAW_TABLES if self.draws_on_device else ()), tables):
            setattr(self, key, value)
        next_tensordict.set(self.return_key, ret.clone() if fn.captured else ret)  # a replay's outputs are reused
        return next_tensordict

    def restart_index(self) -> torch.Tensor:
        """``[N]`` int64: the row of the sampler's real tasks each env restarts on if its next step ends its
        episode (-1: a task that is no such row, which the env replays; with device draws, a fresh draw
        where that episode finishes the slot's task). For envs that restart inside their own step."""
        if self.draws_on_device:  # one agent per slot: env i is slot i
            fresh = self.sampler.draw(self.num_slots, self.device)
            return torch.where(self.episode_count[:, 0] + 1 >= self.episodes_per_task, fresh, self.slot_index)
        return self._per_env(self.slot_index)

    def reset_entries(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        """Write the reset envs' tasks into ``tensordict`` (``task_key`` and ``index_key``; device ops only).

        The envs reset are those of its ``_reset`` (all without one); their episode returns start over.
        """
        parent = self.parent
        batch_size = parent.batch_size if parent is not None else torch.Size([self.num_envs])
        self._check_batch(batch_size)
        device = parent.device if parent is not None else (None if tensordict is None else tensordict.device)
        self.start(device)
        if tensordict is None:
            tensordict = TensorDict({}, batch_size=batch_size, device=self.device)
        reset = tensordict.get("_reset", None)
        reset = (torch.ones(self.num_envs, dtype=torch.bool, device=self.device) if reset is None
                 else reset.reshape(self.num_envs, -1).any(-1).to(self.device))
        shape = (-1, *[1] * len(self.task_shape))
        task = torch.where(reset.reshape(shape), self._per_env(self.slot_task), torch.zeros((), dtype=self.task_dtype,
                                                                                             device=self.device))
        tensordict.set(self.task_key, task.to(tensordict.device) if tensordict.device is not None else task)
        if self.index_key is not None:
            index = torch.where(reset, self._per_env(self.slot_index), -1)
            tensordict.set(self.index_key, index.to(tensordict.device) if tensordict.device is not None else index)
        self.env_generation = torch.where(reset, self._per_env(self.slot_generation), self.env_generation)
        self.episode_return = torch.where(reset, 0.0, self.episode_return)
        return tensordict

    def end_iteration(self) -> tuple[dict[str, float], torch.Tensor | None]:
        """The iteration boundary: report finished tasks, let the sampler learn, hand out the next tasks.

        Reads the slot tables on the host once. Without device draws, the finished slots' outcomes go
        to ``sampler.observe``, then ``sampler.update()`` runs, then ``sampler.sample`` draws their next
        tasks. Returns ``(the sampler's update scalars, the envs to restart now [N] bool or None)``.
        """
        if not self.started:
            return {}, None
        m, a = self.num_slots, self.agents_per_slot
        packed = torch.cat([self.tally, self.slot_finished.double(), self.slot_given.double(),
                            self.return_sum.double().flatten(), self.return_max.double().flatten(),
                            self.episode_count.double().flatten()]).cpu()  # the one read
        self.tally.zero_()
        tally, packed = packed[:self._tally_size].tolist(), packed[self._tally_size:]
        finished, given, sums, maxima, counts = packed.split([m, m, m * a, m * a, m * a])
        self._replays += tally[2]
        if self.draws_on_device:
            self._device_log = (tally, given.bool().nonzero().squeeze(-1))
            self.slot_given.zero_()
            return dict(self.sampler.update()), None
        slots = finished.bool().nonzero().squeeze(-1)
        if slots.numel():
            sums, maxima, counts = (x.reshape(m, a)[slots].float() for x in (sums, maxima, counts))
            outcome = TensorDict({"slot": slots, "task": self.slot_sample["task"][slots],
                                  "sample": self.slot_sample[slots]}, batch_size=[slots.numel()])
            for agent in range(a):
                outcome[AGENT_NAMES[agent]] = TensorDict({
                    "return_mean": sums[:, agent] / counts[:, agent].clamp_min(1),
                    "return_max": maxima[:, agent],
                    "episodes": counts[:, agent].long(),
                }, batch_size=[slots.numel()])
            if a == 2:
                compute_regret(outcome, self.regret_kind)
            self.sampler.observe(outcome)
            self._outcomes.append(outcome.exclude("sample", "task"))
        logs = dict(self.sampler.update())
        if not slots.numel():
            return logs, None
        self._assign(slots, self.sampler.sample(slots))
        restart = torch.zeros(m, dtype=torch.bool)
        restart[slots] = True
        return logs, self._per_env(to_device(restart, self.device))

    def pop_log(self) -> tuple[dict[str, float], torch.Tensor | None]:
        """``(scalars, tasks given)`` since the last call.

        Scalars: ``tasks_finished``, ``student_return`` (mean over the finished tasks; with two
        agents also ``antagonist_return`` and ``regret``), ``tasks_given``, ``fraction_real``,
        ``replay_episodes``; with device draws also each row measure's mean over the tasks given.
        Tasks given: ``[k, *task_shape]`` on the host (every task given at the boundaries; with device
        draws the latest task given to each slot, which over-represents the tasks that take longest),
        or None.
        """
        out: dict[str, float] = {"replay_episodes": self._replays}
        given = None
        if self.draws_on_device:
            if self._device_log is not None:
                tally, slots = self._device_log
                out["tasks_finished"] = tally[0]
                if tally[0] > 0:
                    out["student_return"] = tally[1] / tally[0]
                out["tasks_given"] = tally[3]
                if tally[3] > 0:
                    out["fraction_real"] = tally[4] / tally[3]
                    for j, name in enumerate(self.measure_names):
                        out[name] = tally[len(TALLY) + j] / tally[3]
                if slots.numel():
                    given = self.slot_task[slots.to(self.device)].cpu()
        else:
            if self._outcomes:
                outcomes = torch.cat(self._outcomes)
                out["tasks_finished"] = float(outcomes.batch_size[0])
                for key, name in ((("student", "return_mean"), "student_return"),
                                  (("antagonist", "return_mean"), "antagonist_return"), ("regret", "regret")):
                    if key in outcomes.keys(True):
                        values = outcomes[key].tolist()
                        out[name] = sum(values) / len(values)
            if self._given:
                tasks = torch.cat(self._given)
                real = tasks["is_real"].tolist()
                out["tasks_given"] = float(len(real))
                out["fraction_real"] = sum(real) / len(real)
                given = tasks["task"]
        self._device_log = None
        self._outcomes, self._given, self._replays = [], [], 0.0
        return out, given

    # ------------------------------------------------------- transform hooks
    def _check_batch(self, batch_size) -> None:
        if tuple(batch_size) != (self.num_envs,):
            raise ValueError(f"CurriculumTransform expects an env batch of [{self.num_envs}] "
                             f"({self.num_slots} slots x {self.agents_per_slot} agents), got {list(batch_size)}")

    def _reset_env_preprocess(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        # idempotent for a given reset (TorchRL may run it more than once per reset)
        return self.reset_entries(tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        ret = self.episode_return.unsqueeze(-1)
        return tensordict_reset.set(self.return_key, ret.to(tensordict_reset.device) if tensordict_reset.device else ret)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self.record(tensordict, next_tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.return_key] = Unbounded(shape=(*observation_spec.shape, 1), dtype=torch.float32,
                                                      device=observation_spec.device)
        return observation_spec

    # ------------------------------------------------------------ checkpoint
    #: the device tables carried by checkpoints (so a resume is exact)
    _TABLES = STEP_TABLES + DEVICE_DRAW_TABLES

    def curriculum_state(self) -> dict:
        """Slot tables, sampler outputs and the running episode bookkeeping (CPU copies)."""
        if not self.started:
            return {"slot_sample": None}
        state = {k: getattr(self, k).cpu().clone() for k in self._TABLES}
        state["slot_sample"] = self.slot_sample.to_dict()
        return state

    def load_curriculum_state(self, state: dict) -> None:
        """Restore :meth:`curriculum_state` (onto :attr:`device`); what was logged since construction is dropped."""
        if state["slot_sample"] is None:
            return
        if self.device is None:
            self.device = torch.device("cpu")
        for key in self._TABLES:
            setattr(self, key, state[key].to(self.device).clone())
        if self.tally.numel() != self._tally_size:  # a checkpoint without (or with other) row measures
            self.tally = torch.zeros(self._tally_size, dtype=torch.float64, device=self.device)
        self.slot_sample = TensorDict(state["slot_sample"], batch_size=[self.num_slots])
        self._outcomes, self._given, self._replays, self._device_log = [], [], 0.0, None
