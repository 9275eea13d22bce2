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
``terminated`` (goal or collision) and ``truncated`` (time limit) ``[N, 1]``.

Tasks. The env holds a task pool (``tasks``, loaded once into the backend; ``mjx`` prepares
every task's slot layout, start lidar and route field there). A reset tensordict may carry ``_reset`` (``[N, 1]`` bool,
which envs to reset), ``task`` (``[N, 30, 30]`` bool) and ``task_index`` (``[N]`` int64, rows of
the pool). An env being reset starts on pool row ``task_index`` if that is ``>= 0``, else on
its ``task`` row if that row holds a task (an all-False row means "no task given"), else on a
task drawn uniformly from the pool with the env's own seeded :class:`torch.Generator`. A
``task`` row for an env that is *not* being reset is an error; ``task_index`` rows of envs not
being reset are ignored. A reset with given entries reads one value on the host (its checks).

Stepping, one path. :meth:`~BarnNavEnv.step_and_maybe_reset` steps every env and restarts the
envs whose episode ended, in one backend call (``step_and_reset``: on ``mjx`` one jitted
function of masked selects, nothing read on the host but the action check). Where each finished
env restarts is its input's ``task_index`` (a *restart entry*, given before the step): ``>= 0``
a pool row, ``-1`` the task it was playing (a task given as a grid stays that env's until it is
reset onto another); without the entry, a uniform draw from the pool, one per env per call. The
``"next"`` tensordict holds each finished episode's last step (its outcomes, and the true final
observation for bootstrapping); the returned one holds the restarted observations, what
TorchRL's ``step``, ``step_mdp`` and a reset of the done envs give (tested). :meth:`step`
(TorchRL's, no restart) is the same backend step without the restarts: an env whose episode
has ended and that is stepped again stays where it ended, same observation and outcomes,
``done`` still set, reward 0 (evaluation steps a batch until every env has finished once; the
``mujoco`` backend skips the finished envs' simulation).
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
        tasks: the task pool: a :class:`~barn_nav.maps.TaskSet`, a ``[M, 30, 30]`` bool
            array/tensor, or ``None`` for the default set's train split.
        sim: simulation settings (:class:`~barn_nav.sim.config.SimConfig`).
        reward: reward weights (:class:`~barn_nav.sim.config.RewardConfig`).
        seed: seed of the task draws and of the backend.
        check_actions: raise ``ValueError`` on out-of-spec actions (one fused
            reduction and one host read per step; turn off for the last few
            percent of GPU throughput once a policy is known to be bounded).

    Attributes:
        current_task_index: ``[N]`` int64, each env's row of the task pool,
            ``-1`` when its task was given as a grid in a reset tensordict.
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
        self.tasks = task_tensor(tasks).to(device)
        # checked once here, so restarts on pool rows need no check (no host read)
        check_slot_tasks(torch.ones(len(self.tasks), dtype=torch.bool, device=device), self.tasks,
                         self.sim.max_interior_obstacles, source="the env's task pool")
        self._rng = torch.Generator(device=device)
        self._rng.manual_seed(int(seed))
        self._backend = _make_backend(backend, num_envs, self.sim, self.reward_config, device, int(seed))
        self._backend.load_pool(self.tasks, check_tasks=False)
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

    def _draw(self) -> torch.Tensor:
        """``[N]`` pool rows drawn uniformly with the env's generator (one per env)."""
        return torch.randint(len(self.tasks), (self.num_envs,), generator=self._rng, device=self.device)

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        n, dev = self.num_envs, self.device
        mask = None if tensordict is None else tensordict.get("_reset", None)
        mask = torch.ones(n, dtype=torch.bool, device=dev) if mask is None else mask.to(dev).reshape(n).bool()
        given = None if tensordict is None else tensordict.get("task", None)
        index = None if tensordict is None else tensordict.get("task_index", None)

        rows = self._draw()
        by_index = torch.zeros(n, dtype=torch.bool, device=dev)
        has_task = torch.zeros(n, dtype=torch.bool, device=dev)
        if index is not None:
            index = self._check_task_index(index)
            by_index = index >= 0
            rows = torch.where(by_index, index, rows)
        if given is not None:
            given = self._check_task_rows(given)
            has_task = given.flatten(1).any(1)
        by_grid = mask & has_task & ~by_index
        if given is not None or index is not None:  # one host read for every check
            stray = has_task & ~mask  # tasks given for envs that are not being reset
            misfit = by_grid & misfit_slot_tasks(given, self.sim.max_interior_obstacles) if given is not None \
                else by_grid
            beyond = mask & by_index & (rows >= len(self.tasks))
            flags = torch.stack([stray.any(), misfit.any(), beyond.any(), by_grid.any()]).tolist()
            if flags[0]:
                env = int(stray.nonzero()[0, 0])
                raise ValueError(f"reset tensordict gives a task for env {env}, which is not being reset")
            if flags[1]:
                raise_slot_misfit(by_grid, given, self.sim.max_interior_obstacles, source="reset 'task'")
            if flags[2]:
                env = int(beyond.nonzero()[0, 0])
                raise ValueError(f"reset 'task_index' of env {env} is {int(rows[env])}, beyond the env's task pool "
                                f"of {len(self.tasks)} tasks")
        out = self._backend.restart(mask & ~by_grid, rows)  # masked selects: no host read
        if given is not None and flags[3]:
            out = self._backend.reset(by_grid, given, check_tasks=False)  # reads the rows in its mask only
        new_index = torch.where(by_grid, torch.full_like(rows, -1), rows)
        self.current_task_index = torch.where(mask, new_index, self.current_task_index)
        td = self._observation(out)
        false = torch.zeros(n, 1, dtype=torch.bool, device=dev)
        td.update({"done": false, "terminated": false.clone(), "truncated": false.clone()})
        return td

    def _check_task_rows(self, task: torch.Tensor) -> torch.Tensor:
        n = self.num_envs
        if task.shape != (n, GRID_SIZE, GRID_SIZE):
            raise ValueError(f"reset 'task' must have shape [{n}, {GRID_SIZE}, {GRID_SIZE}], got {list(task.shape)}")
        if task.dtype != torch.bool:
            raise TypeError(f"reset 'task' must be a bool tensor, got dtype {task.dtype}")
        return task.to(self.device)

    def _check_task_index(self, index: torch.Tensor) -> torch.Tensor:
        n = self.num_envs
        if index.numel() != n or index.dtype not in (torch.int32, torch.int64):
            raise TypeError(f"'task_index' must be an int tensor of {n} rows, got {index.dtype} {list(index.shape)}")
        return index.to(self.device, torch.int64).reshape(n)

    # ------------------------------------------------------------------- step
    def step_and_maybe_reset(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        """Step, then restart the envs that are done, in one backend call (see the module docstring).

        ``tensordict`` holds ``action`` and optionally the restart entry ``task_index`` (``[N]``:
        ``>= 0`` a pool row, ``-1`` the task the env is on). Returns ``(tensordict with "next",
        the next step's input)``: the second holds the restarted observations, ``done`` all False,
        the input's other entries (the action ...) zeroed where an env restarted, as TorchRL's
        partial reset zeroes them, and ``task_index`` as it was. Nothing is read on the host but
        the action check's one value.
        """
        if tensordict.device != self.device:
            tensordict = tensordict.to(self.device)
        if tensordict.batch_size != self.batch_size:
            raise ValueError(f"expected a tensordict of batch size {list(self.batch_size)}, "
                             f"got {list(tensordict.batch_size)}")
        n = self.num_envs
        action = tensordict.get("action")
        if self.check_actions:
            self._check_action(action)
        given = tensordict.get("task_index", None)
        rows = self._draw() if given is None else self._check_task_index(given)
        stepped, restarted = self._backend.step_and_reset(action, rows)
        next_td = self._step_output(stepped)
        tensordict.set("next", next_td)
        done = next_td.get("done").reshape(n)
        self.current_task_index = torch.where(done & (rows >= 0), rows, self.current_task_index)
        carried = tensordict.exclude("next", "task_index", *next_td.keys(True, True))
        for key in carried.keys(True, True):
            value = carried.get(key)
            carried.set(key, value.masked_fill(done.reshape(n, *[1] * (value.ndim - 1)), 0))
        out = self._observation(restarted)
        false = torch.zeros(3, n, 1, dtype=torch.bool, device=self.device)
        out.update({"done": false[0], "terminated": false[1], "truncated": false[2]})
        out.update(carried)
        if given is not None:
            out.set("task_index", given)
        return tensordict, out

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
        if not bool(excess <= ACTION_TOLERANCE):  # one reduction, one host read; NaN fails too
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
