"""TorchRL environment for BARN navigation, batched over ``num_envs`` worlds.

:class:`BarnNavEnv` is a batch-locked :class:`~torchrl.envs.EnvBase` whose
batch size is ``[num_envs]``. Each env drives one robot through its own task
(a ``[30, 30]`` bool grid, see :mod:`barn_nav.geometry`). The simulation runs
on one of two backends with the same interface (:mod:`barn_nav.sim`):

* ``"mjx"``: JAX/MJX, one jitted step for the whole batch; on a GPU the tensors
  cross between JAX and torch through DLPack without a host copy.
* ``"mujoco"``: the MuJoCo C engine on the CPU, one ``MjData`` per env.

Observation (all ``[N, ...]``):

=============== ========= ========= ==========================================
key             shape     dtype     meaning
=============== ========= ========= ==========================================
``lidar``       [N, 720]  float32   ranges (m), 0 .. ``sim.max_range``
``goal``        [N, 2]    float32   (distance m, bearing rad) in the robot frame
``velocity``    [N, 2]    float32   body velocity (v m/s, w rad/s)
``pose``        [N, 3]    float32   world (x m, y m, yaw rad)
``success``     [N, 1]    bool      reached the goal this episode
``collision``   [N, 1]    bool      hit a cylinder this episode
``progress``    [N, 1]    float32   fraction of the start-goal distance covered
``path_length`` [N, 1]    float32   metres driven this episode
``step_count``  [N, 1]    int64     control steps taken this episode
=============== ========= ========= ==========================================

The per-episode outcomes (``success`` ... ``step_count``) come out with every
step, so on the step where ``done`` is set they hold the finished episode's
result: evaluation and curricula read them from the rollout directly.

Action: ``[N, 2]`` commanded (v m/s, w rad/s), bounded by the
:class:`~barn_nav.sim.config.SimConfig` limits. Actions outside the spec raise
``ValueError`` (there is no silent clipping). Reward ``[N, 1]``; ``done``,
``terminated`` (goal or collision) and ``truncated`` (time limit) ``[N, 1]``. An env whose
episode has ended and that is stepped again without a reset stays where it ended: same
observation and outcomes, ``done`` still set, reward 0 (evaluation steps a batch until every
env has finished once; the ``mujoco`` backend skips the finished envs' simulation).

Reset: the reset tensordict may carry ``_reset`` (``[N, 1]`` bool, which envs
to reset) and ``task`` (``[N, 30, 30]`` bool). For an env being reset, an
all-False ``task`` row means "no task given": a task is drawn uniformly from
``tasks`` with the env's own seeded :class:`torch.Generator`; any other row is
that env's new task. A task row for an env that is *not* being reset is an
error.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from barn_nav.geometry import GRID_SIZE
from barn_nav.maps import TaskError, TaskSet, validate_grids
from barn_nav.mjcf import check_slot_tasks, misfit_slot_tasks, raise_slot_misfit
from barn_nav.sim.config import RewardConfig, SimConfig

BACKENDS = ("mjx", "mujoco")

#: tolerance (in action units) of the out-of-spec action check
ACTION_TOLERANCE = 1e-6

_OBSERVATION_KEYS = ("lidar", "goal", "velocity", "pose")
_OUTCOME_KEYS = ("success", "collision", "progress", "path_length", "step_count")


def default_device(backend: str) -> torch.device:
    """Where ``backend`` keeps its tensors by default: mjx on CUDA if present, mujoco on the CPU."""
    if backend == "mjx" and torch.cuda.is_available():
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def task_tensor(tasks: TaskSet | np.ndarray | torch.Tensor | None) -> torch.Tensor:
    """The task pool of an env as a ``[M, 30, 30]`` bool CPU tensor.

    ``None`` gives the default task set's train split. An empty pool, or a pool
    holding an all-False grid (the "no task given" sentinel), raises
    :class:`~barn_nav.maps.TaskError`.
    """
    if tasks is None:
        from barn_nav.maps.dataset import default_taskset

        grids = default_taskset().subset("train").grids
    elif isinstance(tasks, TaskSet):
        grids = tasks.grids
    elif isinstance(tasks, torch.Tensor):
        grids = tasks.detach().cpu().numpy()
    else:
        grids = tasks
    grids = validate_grids(grids)
    if grids.shape[0] == 0:
        raise TaskError("the env's task pool is empty")
    empty = np.flatnonzero(~grids.reshape(grids.shape[0], -1).any(axis=1))
    if empty.size:
        raise TaskError(f"task {int(empty[0])} of the env's task pool is empty (an all-False grid means 'no task')")
    return torch.from_numpy(np.ascontiguousarray(grids))


def _make_backend(backend: str, num_envs: int, sim: SimConfig, reward: RewardConfig, device: torch.device, seed: int):
    if backend == "mjx":
        from barn_nav.sim.mjx_backend import MjxBackend

        return MjxBackend(num_envs, sim=sim, reward=reward, device=device, seed=seed)
    from barn_nav.sim.mujoco_backend import MujocoBackend

    return MujocoBackend(num_envs, sim=sim, reward=reward, seed=seed)


class BarnNavEnv(EnvBase):
    """A batch of BARN navigation worlds behind the TorchRL env API.

    Args:
        num_envs: number of worlds ``N`` stepped together (the batch size).
        backend: ``"mjx"`` (JAX, GPU when available) or ``"mujoco"`` (CPU).
        device: torch device of the tensors; defaults to :func:`default_device`.
            The mujoco backend runs on the CPU only.
        tasks: the task pool resets draw from: a :class:`~barn_nav.maps.TaskSet`,
            a ``[M, 30, 30]`` bool array/tensor, or ``None`` for the default set's
            train split.
        sim: simulation settings (:class:`~barn_nav.sim.config.SimConfig`).
        reward: reward weights (:class:`~barn_nav.sim.config.RewardConfig`).
        seed: seed of the task draws and of the backend.
        check_actions: raise ``ValueError`` on out-of-spec actions (one fused
            reduction and one host sync per step; turn off for the last few
            percent of GPU throughput once a policy is known to be bounded).

    Attributes:
        current_task_index: ``[N]`` int64, each env's index into the task pool,
            ``-1`` when its task was given in the reset tensordict.
        host_reads: whether resets read on the host which envs are done (TorchRL's way; on by
            default on the CPU, off on a GPU: see :meth:`maybe_reset`).
        fused_step_and_reset: whether :meth:`step_and_maybe_reset` is one backend call when the
            backend has one (``mjx``) and :attr:`host_reads` is off (see there).
    """

    batch_locked = True

    def __init__(
        self,
        num_envs: int = 1,
        backend: str = "mjx",
        device: torch.device | str | None = None,
        tasks: TaskSet | np.ndarray | torch.Tensor | None = None,
        sim: SimConfig | None = None,
        reward: RewardConfig | None = None,
        seed: int = 0,
        check_actions: bool = True,
    ):
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; expected one of {', '.join(BACKENDS)}")
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        device = default_device(backend) if device is None else torch.device(device)
        if backend == "mujoco" and device.type != "cpu":
            raise ValueError(f"the mujoco backend runs on the CPU; got device {device}")
        num_envs = int(num_envs)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.num_envs = num_envs
        self.backend = backend
        self.sim = sim if sim is not None else SimConfig()
        self.reward_config = reward if reward is not None else RewardConfig()
        self.check_actions = bool(check_actions)
        #: whether resets read on the host, as TorchRL does, which envs are done and whether all
        #: rows are reset (free on the CPU; on a GPU each read waits for the queued work, so a
        #: GPU env does without: see :meth:`maybe_reset` and :meth:`_reset_proc_data`)
        self.host_reads = device.type == "cpu"
        self.fused_step_and_reset = True
        self.tasks = task_tensor(tasks).to(device)
        # checked once here, so resets that draw from the pool need no check (no host sync)
        check_slot_tasks(torch.ones(len(self.tasks), dtype=torch.bool, device=device), self.tasks,
                         self.sim.max_interior_obstacles, source="the env's task pool")
        self._rng = torch.Generator(device=device)
        self._rng.manual_seed(int(seed))
        self._backend = _make_backend(backend, num_envs, self.sim, self.reward_config, device, int(seed))
        self.current_task_index = torch.full((num_envs,), -1, dtype=torch.int64, device=device)
        self._make_specs()

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        n, dev, sim = self.num_envs, self.device, self.sim
        low = torch.tensor([sim.v_min, -sim.w_max], dtype=torch.float32, device=dev)
        high = torch.tensor([sim.v_max, sim.w_max], dtype=torch.float32, device=dev)
        self._action_mid = (high + low) / 2
        self._action_half = (high - low) / 2

        def flag():
            return Categorical(2, shape=(n, 1), dtype=torch.bool, device=dev)

        def real(*shape):
            return Unbounded(shape=(n, *shape), dtype=torch.float32, device=dev)

        self.observation_spec = Composite(
            lidar=Bounded(0.0, sim.max_range, shape=(n, sim.num_beams), dtype=torch.float32, device=dev),
            goal=real(2),
            velocity=real(2),
            pose=real(3),
            success=flag(),
            collision=flag(),
            progress=real(1),
            path_length=real(1),
            step_count=Unbounded(shape=(n, 1), dtype=torch.int64, device=dev),
            shape=(n,),
            device=dev,
        )
        self.action_spec = Bounded(low.expand(n, 2), high.expand(n, 2), shape=(n, 2), dtype=torch.float32, device=dev)
        self.reward_spec = real(1)
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=(n,), device=dev)

    @property
    def current_tasks(self) -> torch.Tensor:
        """``[N, 30, 30]`` bool, each env's task (a new tensor)."""
        return self._backend.grids.to(self.device, copy=True)

    @property
    def sim_backend(self):
        """The simulation backend (``MjxBackend`` or ``MujocoBackend``) behind this env."""
        return self._backend

    # ----------------------------------------------------------------- seeding
    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self._rng.manual_seed(int(seed))

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        n, dev = self.num_envs, self.device
        mask = None if tensordict is None else tensordict.get("_reset", None)
        mask = torch.ones(n, dtype=torch.bool, device=dev) if mask is None else mask.to(dev).reshape(n).bool()
        given = None if tensordict is None else tensordict.get("task", None)

        draw = torch.randint(len(self.tasks), (n,), generator=self._rng, device=dev)
        new_tasks, new_index = self.tasks[draw], draw
        if given is not None:
            given = self._check_task_rows(given)
            has_task = given.flatten(1).any(1)
            stray = has_task & ~mask  # tasks given for envs that are not being reset
            misfit = has_task & misfit_slot_tasks(given, self.sim.max_interior_obstacles)  # do not fit the scene
            if (stray | misfit).any():  # one host sync for both checks
                if stray.any():
                    env = int(stray.nonzero()[0, 0])
                    raise ValueError(f"reset tensordict gives a task for env {env}, which is not being reset")
                raise_slot_misfit(has_task, given, self.sim.max_interior_obstacles, source="reset 'task'")
            new_tasks = torch.where(has_task[:, None, None], given, new_tasks)
            new_index = torch.where(has_task, torch.full_like(draw, -1), draw)
        self.current_task_index = torch.where(mask, new_index, self.current_task_index)

        out = self._backend.reset(mask, new_tasks, check_tasks=False)  # reads the rows in mask only
        td = self._observation(out)
        false = torch.zeros(n, 1, dtype=torch.bool, device=dev)
        td.update({"done": false, "terminated": false.clone(), "truncated": false.clone()})
        return td

    def _reset_check_done(self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase) -> None:
        """Skip TorchRL's check that no env is done after a reset.

        :meth:`_reset` returns ``done``, ``terminated`` and ``truncated`` all False by
        construction, so the check cannot fail, and it reads each of them on the host: three
        device syncs per reset on a GPU, that is, per step of ``step_and_maybe_reset``.
        """

    def step_and_maybe_reset(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        """Step, then reset the envs that are done: TorchRL's ``step_and_maybe_reset``.

        With :attr:`fused_step_and_reset` on a backend that has it (``mjx``) and without
        :attr:`host_reads` (a GPU env), the step and the restarts of the finished envs on tasks
        drawn from the pool are one jitted backend call with nothing read on the host (the
        action check aside), and the two tensordicts are built straight from its outputs: the same
        result as the unfused path (``step``, ``step_mdp``, :meth:`maybe_reset`), tested. The draws
        are the same too: one per env per call from the env's generator, used where an env
        finished. Inputs with a ``"next"`` entry or partial steps (``"_step"``) take the unfused path.
        """
        if not (self.fused_step_and_reset and not self.host_reads and hasattr(self._backend, "step_and_reset")
                and "next" not in tensordict.keys() and "_step" not in tensordict.keys()):
            return super().step_and_maybe_reset(tensordict)
        if tensordict.device != self.device:
            tensordict = tensordict.to(self.device)
        self._assert_tensordict_shape(tensordict)
        n = self.num_envs
        action = tensordict.get("action")
        if self.check_actions:
            self._check_action(action)
        rows = torch.randint(len(self.tasks), (n,), generator=self._rng, device=self.device)
        if self._backend.pool is None:
            self._backend.load_pool(self.tasks, check_tasks=False)  # checked by __init__
        stepped, restarted = self._backend.step_and_reset(action, rows)
        next_td = self._step_proc_data(self._step_output(stepped))
        tensordict.set("next", next_td)
        done = next_td.get("done")
        self.current_task_index = torch.where(done.reshape(n), rows, self.current_task_index)
        # step_mdp + the reset's merge: what was not an output (the action ...) is zeroed where an env
        # restarted; the observation is the restarted one (the stepped one elsewhere); no env is done
        carried = tensordict.exclude("next", *next_td.keys(True, True))
        for key in carried.keys(True, True):
            value = carried.get(key)
            carried.set(key, value.masked_fill(done.reshape(n, *[1] * (value.ndim - 1)), 0))
        tensordict_ = self._observation(restarted)
        false = torch.zeros(3, n, 1, dtype=torch.bool, device=self.device)
        tensordict_.update({"done": false[0], "terminated": false[1], "truncated": false[2]})
        return tensordict, tensordict_.update(carried)

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Reset the envs that are done (the ``step_and_maybe_reset`` half after ``step_mdp``).

        Without :attr:`host_reads` (a GPU env) this does not read on the host whether any env
        is done (TorchRL's ``any_done``, one device sync per step that waits for the step's GPU
        work): it always resets, with ``_reset`` set to ``done``; a reset of no env changes
        nothing. With :attr:`host_reads` it is TorchRL's ``maybe_reset``.
        """
        if self.host_reads:
            return super().maybe_reset(tensordict)
        tensordict.set("_reset", tensordict.get("done").clone())
        return self.reset(tensordict, select_reset_only=True)

    def _reset_proc_data(self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase) -> TensorDictBase:
        """Merge a reset's output into the input tensordict on the reset rows.

        With :attr:`host_reads`, TorchRL's merge, which reads ``_reset.all()`` and, for a partial
        reset, builds its padding value on the host (two device syncs per reset on a GPU).
        Without, the same merge as TorchRL's partial reset whatever the rows, without host
        reads: entries of the reset output replace the input's on the reset rows (entries new
        to the input are zero elsewhere); entries only in the input (e.g. the last ``action``)
        are zeroed on those rows. (TorchRL's full reset keeps those instead.)
        """
        if self.host_reads:
            return super()._reset_proc_data(tensordict, tensordict_reset)
        self._complete_done(self.full_done_spec, tensordict_reset)
        if tensordict is None:
            return tensordict_reset
        reset = tensordict.pop("_reset", None)
        if reset is None:
            return tensordict.update(tensordict_reset)
        rows = reset.reshape(self.batch_size)
        new_keys = set(tensordict_reset.keys(True, True))
        for key in tensordict.keys(True, True):
            if key not in new_keys:
                old = tensordict.get(key)
                tensordict.set(key, old.masked_fill(rows.reshape(-1, *[1] * (old.ndim - 1)), 0))
        for key in new_keys:
            new, old = tensordict_reset.get(key), tensordict.get(key, None)
            at = rows.reshape(-1, *[1] * (new.ndim - 1))
            tensordict.set(key, new.masked_fill(~at, 0) if old is None else torch.where(at, new, old))
        return tensordict

    def _check_task_rows(self, task: torch.Tensor) -> torch.Tensor:
        n = self.num_envs
        if task.shape != (n, GRID_SIZE, GRID_SIZE):
            raise TaskError(f"reset 'task' must have shape [{n}, {GRID_SIZE}, {GRID_SIZE}], got {list(task.shape)}")
        if task.dtype != torch.bool:
            raise TaskError(f"reset 'task' must be a bool tensor, got dtype {task.dtype}")
        return task.to(self.device)

    # ------------------------------------------------------------------- step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        if self.check_actions:
            self._check_action(action)
        return self._step_output(self._backend.step(action))

    def _step_output(self, out: dict[str, torch.Tensor]) -> TensorDict:
        """The ``"next"`` tensordict of a backend step's outputs: observation, outcomes, reward, done flags."""
        td = self._observation(out)
        terminated = out["terminated"].reshape(self.num_envs, 1).bool()
        truncated = out["truncated"].reshape(self.num_envs, 1).bool()
        td.update(
            {
                "reward": out["reward"].reshape(self.num_envs, 1).float(),
                "terminated": terminated,
                "truncated": truncated,
                "done": terminated | truncated,
            }
        )
        return td

    def _check_action(self, action: torch.Tensor) -> None:
        if action.shape != (self.num_envs, 2):
            raise ValueError(f"action must have shape [{self.num_envs}, 2], got {list(action.shape)}")
        excess = ((action - self._action_mid).abs() - self._action_half).amax()
        if not bool(excess <= ACTION_TOLERANCE):  # one reduction, one sync; NaN fails too
            row = ((action - self._action_mid).abs() - self._action_half > ACTION_TOLERANCE) | action.isnan()
            env = int(row.any(1).nonzero()[0, 0])
            low, high = self._action_mid - self._action_half, self._action_mid + self._action_half
            raise ValueError(
                f"action of env {env} is {action[env].tolist()}, outside the action spec "
                f"[{low.tolist()}, {high.tolist()}] (v m/s, w rad/s)"
            )

    def _observation(self, out: dict[str, torch.Tensor]) -> TensorDict:
        n = self.num_envs
        fields = {key: out[key].float() for key in _OBSERVATION_KEYS}
        fields.update(
            success=out["success"].reshape(n, 1).bool(),
            collision=out["collision"].reshape(n, 1).bool(),
            progress=out["progress"].reshape(n, 1).float(),
            path_length=out["path_length"].reshape(n, 1).float(),
            step_count=out["step_count"].reshape(n, 1).long(),
        )
        return TensorDict(fields, batch_size=self.batch_size, device=self.device)

    # -------------------------------------------------------------- checkpoint
    def get_sim_state(self) -> dict[str, Any]:
        """Everything needed to resume this env exactly: backend state, task RNG, current tasks."""
        return {
            "backend": self._backend.get_state(),
            "rng": self._rng.get_state(),
            "current_tasks": self.current_tasks.clone(),
            "current_task_index": self.current_task_index.clone(),
        }

    def set_sim_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_sim_state` (same ``num_envs``, backend and task pool)."""
        tasks = state["current_tasks"]
        if tuple(tasks.shape) != (self.num_envs, GRID_SIZE, GRID_SIZE):
            raise ValueError(
                f"sim state is for {tasks.shape[0]} envs, this env has {self.num_envs}"
            )
        self._backend.set_state(state["backend"])  # holds the tasks (``current_tasks``)
        self._rng.set_state(state["rng"])
        self.current_task_index = state["current_task_index"].to(self.device, torch.int64).clone()
