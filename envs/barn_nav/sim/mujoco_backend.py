"""The ``mujoco`` backend: BARN simulation on the MuJoCo C engine, one model and data per env.

The reference implementation of the ``mjx`` backend's shortcuts: the same motion and episode
rules (:mod:`barn_nav.sim.rules`, numpy float64), but collision from MuJoCo's own contacts
(chassis box vs cylinder, penetration ``dist < 0``) at every substep and the lidar from
MuJoCo's own ray caster (no hit -> ``max_range``).

Each env owns a copy of the slot scene whose obstacle slots sit where its task puts them
(``model.geom_pos``) and an ``MjData`` whose ``qpos`` is the integrated pose. Per substep:
``mj_kinematics`` + ``mj_collision``; per control step, at the final pose: the 720 rays of the
model's rangefinder sites in one ``mj_multiRay`` call. That is what the rangefinder sensors
compute (one ``mj_ray`` per site from the site along its z axis, excluding the site's body),
batched: the readings are identical to ``mj_sensorPos``'s (tested) at about a third of the
cost. No ``mj_step``: the base is driven kinematically, there are no dynamics. CPU only; tensors
in and out are CPU torch tensors.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch

from barn_nav import geometry as G
from barn_nav import mjcf
from barn_nav.sim import check_action, check_reset_args, check_state_keys, route, rules
from barn_nav.sim.config import DeviceError, RewardConfig, SimConfig

#: tasks whose route fields a ``MujocoBackend`` keeps (about 110 KB each)
ROUTE_CACHE_TASKS: int = 1024

_STATE_DTYPES = {"pose": np.float64, "velocity": np.float64, "obstacles": np.float64, "step_count": np.int32,
                 "path_length": np.float64, "start_distance": np.float64, "success": np.bool_,
                 "collision": np.bool_, "lidar": np.float64, "pool_row": np.int64, "start_lidar": np.float64}


class MujocoBackend:
    """BARN simulation on MuJoCo behind the torch backend interface (see ``MjxBackend``).

    Args:
        num_envs: ``N`` (one ``MjModel`` + ``MjData`` each).
        sim, reward: configs (defaults when ``None``).
        device: must be ``"cpu"``.
        seed: kept for the shared backend signature; the simulation is deterministic.

    State is float64 numpy; outputs are float32/bool/int32 CPU torch tensors with the same keys
    and shapes as ``MjxBackend``, and the same methods (``load_pool``, ``reset``, ``restart``,
    ``step``, ``step_and_reset``): a restart on a pool row places that task's slots (route fields
    come from the cache, computed at a task's first use); a restart on the same task (row -1)
    keeps them and the start lidar.
    """

    name = "mujoco"

    def __init__(self, num_envs: int, sim: SimConfig | None = None, reward: RewardConfig | None = None,
                 device: str | torch.device = "cpu", seed: int = 0):
        self.num_envs, self.seed = int(num_envs), int(seed)
        self.sim, self.reward = sim or SimConfig(), reward or RewardConfig()
        self.device = torch.device(device)
        if self.device.type != "cpu":
            raise DeviceError(f"mujoco backend runs on the CPU only, got device {self.device}")
        base = mujoco.MjModel.from_xml_string(mjcf.compile_slot_scene(sim=self.sim))
        names = [base.geom(i).name for i in range(base.ngeom)]
        self._slot_geoms = np.array([i for i, n in enumerate(names) if n.startswith(mjcf.SLOT_PREFIX)])
        self._chassis = mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_GEOM, mjcf.CHASSIS_GEOM)
        self._beams = np.flatnonzero(base.sensor_type == mujoco.mjtSensor.mjSENS_RANGEFINDER)
        self._range_adr = base.sensor_adr[self._beams]
        self._beam_sites = base.sensor_objid[self._beams]
        self._laser_body = int(base.site_bodyid[self._beam_sites[0]])
        scratch = mujoco.MjData(base)
        mujoco.mj_kinematics(base, scratch)
        if (base.site_bodyid[self._beam_sites] != self._laser_body).any() or \
                np.ptp(scratch.site_xpos[self._beam_sites], axis=0).max() > 1e-12:
            raise ValueError("mujoco backend: the rangefinder sites must share one body and one position "
                            "(one laser), as assets/jackal.xml has them")
        self._ray_geom = np.zeros(len(self._beams), np.int32)
        self._ray_dist = np.zeros(len(self._beams))
        self.num_slots = len(self._slot_geoms)
        self.models = [base.__copy__() for _ in range(self.num_envs)]
        self.datas = [mujoco.MjData(m) for m in self.models]
        n, k, b = self.num_envs, self.num_slots, len(self._beams)
        self.pose = np.tile(np.array([*G.START_XY, G.START_YAW]), (n, 1))
        self.velocity = np.zeros((n, 2))
        self.obstacles = np.broadcast_to(mjcf.parked_slots(k), (n, k, 2)).copy()
        self.step_count = np.zeros(n, np.int32)
        self.path_length = np.zeros(n)
        self.start_distance = np.full(n, rules.START_GOAL_DISTANCE)
        self.success = np.zeros(n, bool)
        self.collision = np.zeros(n, bool)
        self.lidar = np.zeros((n, b))
        self.pool_row = np.full(n, -1, np.int64)  # the env's task as a row of the pool; -1: its own
        self.start_lidar = np.zeros((n, b))  # the lidar at the start pose of the env's task
        self.grids = torch.zeros(n, G.GRID_SIZE, G.GRID_SIZE, dtype=torch.bool)
        self.pool: torch.Tensor | None = None  # [P, 30, 30] bool, the tasks of load_pool
        self._pool_obstacles: np.ndarray | None = None  # [P, K, 2] their slot positions
        self._route_cache: dict[bytes, np.ndarray] = {}
        empty = self._route_fields(self.grids[:1].numpy())
        self.route_field = np.repeat(empty, n, axis=0)
        self._place(np.arange(n))
        for i in range(n):
            self._scan(i)
        self.start_lidar[:] = self.lidar

    def _route_fields(self, grids: np.ndarray) -> np.ndarray:
        """Route distance fields ``[n, H, W]`` float64 of ``grids [n, 30, 30]`` (``[n, 1, 1]`` zeros if unused).

        Fields of tasks seen before come from a cache (up to ``ROUTE_CACHE_TASKS`` tasks, then it
        starts over), the others are computed in one batch.
        """
        if self.reward.progress_distance != "route":
            return np.zeros((len(grids), 1, 1))
        grids = np.asarray(grids, bool)
        keys = [np.packbits(g).tobytes() for g in grids]
        first: dict[bytes, int] = {}  # unseen task -> its first row
        for i, k in enumerate(keys):
            if k not in self._route_cache:
                first.setdefault(k, i)
        missing = dict(zip(first, route.route_field(grids[list(first.values())], np))) if first else {}
        fields = np.stack([missing[k] if k in missing else self._route_cache[k] for k in keys])
        if len(self._route_cache) + len(missing) > ROUTE_CACHE_TASKS:  # read before the cache starts over
            self._route_cache.clear()
        self._route_cache.update(missing)
        return fields

    def _route_distance(self, pose: np.ndarray) -> np.ndarray | None:
        if self.reward.progress_distance != "route":
            return None
        return route.route_distance(self.route_field, pose[:, :2], np)

    # -------------------------------------------------------------- MuJoCo calls
    def _place(self, envs) -> None:
        """Write slot positions of ``envs`` into their models."""
        for i in envs:
            self.models[i].geom_pos[self._slot_geoms, :2] = self.obstacles[i]

    def _collides(self, i: int) -> bool:
        """Pose env ``i`` at ``self.pose[i]``; whether the chassis penetrates an obstacle."""
        m, d = self.models[i], self.datas[i]
        d.qpos[:] = self.pose[i]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        con = d.contact[: d.ncon]
        touches = (con.geom[:, 0] == self._chassis) | (con.geom[:, 1] == self._chassis)
        return bool(np.any(touches & (con.dist < 0)))

    def _scan(self, i: int) -> None:
        """Rangefinder rays of env ``i`` at ``self.pose[i]`` into ``self.lidar[i]`` (one ``mj_multiRay``)."""
        m, d = self.models[i], self.datas[i]
        d.qpos[:] = self.pose[i]
        mujoco.mj_kinematics(m, d)
        origin = d.site_xpos[self._beam_sites[0]]
        directions = d.site_xmat[self._beam_sites][:, [2, 5, 8]]  # each site's z axis, world frame
        mujoco.mj_multiRay(m, d, origin, directions.ravel(), None, 1, self._laser_body, self._ray_geom,
                           self._ray_dist, None, len(self._beams), self.sim.max_range)
        ranges = self._ray_dist
        self.lidar[i] = np.where(ranges < 0, self.sim.max_range, np.minimum(ranges, self.sim.max_range))

    def sensor_ranges(self, i: int) -> np.ndarray:
        """Env ``i``'s rangefinder *sensor* readings at ``self.pose[i]`` (``mj_sensorPos``; -1: no hit).

        What :meth:`_scan` reproduces with one ``mj_multiRay``; the tests compare the two.
        """
        m, d = self.models[i], self.datas[i]
        d.qpos[:] = self.pose[i]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_sensorPos(m, d)
        return d.sensordata[self._range_adr].copy()

    # ------------------------------------------------------------------ episode
    def _outputs(self, reward=None) -> dict[str, torch.Tensor]:
        terminated = self.success | self.collision
        goal = rules.goal_observation(self.pose, np)
        f32 = lambda a: torch.as_tensor(np.asarray(a, np.float32))  # noqa: E731
        return dict(
            lidar=f32(self.lidar), goal=f32(goal), velocity=f32(self.velocity), pose=f32(self.pose),
            reward=f32(np.zeros(self.num_envs) if reward is None else reward),
            terminated=torch.as_tensor(terminated),
            truncated=torch.as_tensor((self.step_count >= self.sim.max_steps) & ~terminated),
            success=torch.as_tensor(self.success.copy()), collision=torch.as_tensor(self.collision.copy()),
            progress=f32(np.clip(1.0 - goal[:, 0] / self.start_distance, 0.0, 1.0)),
            path_length=f32(self.path_length), step_count=torch.as_tensor(self.step_count.copy()),
        )

    def load_pool(self, grids: torch.Tensor, check_tasks: bool = True) -> None:
        """The tasks ``grids [P, 30, 30]`` bool that :meth:`restart` and :meth:`step_and_reset` restart envs on.

        Loading another pool moves the envs running tasks of the old one onto their own copies.
        """
        check_reset_args(torch.ones(grids.shape[0], dtype=torch.bool), grids, grids.shape[0], self.num_slots,
                         self.name, check_tasks)
        self.pool_row[:] = -1
        self.pool = grids.cpu().clone()
        self._pool_obstacles = mjcf.slot_positions(self.pool.numpy(), self.num_slots)

    def _start(self, envs: np.ndarray) -> None:
        """Put ``envs`` at the start pose with their counters and outcomes cleared."""
        self.pose[envs] = [*G.START_XY, G.START_YAW]
        self.velocity[envs] = 0.0
        self.step_count[envs] = 0
        self.path_length[envs] = 0.0
        self.start_distance[envs] = rules.START_GOAL_DISTANCE
        self.success[envs] = False
        self.collision[envs] = False

    def reset(self, mask: torch.Tensor, grids: torch.Tensor, check_tasks: bool = True) -> dict[str, torch.Tensor]:
        """Restart envs where ``mask [N]`` on tasks ``grids [N, 30, 30]`` (other rows ignored).

        ``check_tasks=False`` skips checking that the selected tasks fit the scene (for callers
        that checked them, e.g. an env whose task pool was checked once).
        """
        check_reset_args(mask, grids, self.num_envs, self.num_slots, self.name, check_tasks)
        envs = np.flatnonzero(mask.numpy())
        if len(envs):
            self.obstacles[envs] = mjcf.slot_positions(grids[envs].numpy(), self.num_slots)
            self.grids[envs] = grids[envs]
            self.route_field[envs] = self._route_fields(grids[envs].numpy())
        self.pool_row[envs] = -1
        self._start(envs)
        self._place(envs)
        for i in envs:
            self._scan(i)
        self.start_lidar[envs] = self.lidar[envs]
        return self._outputs()

    def restart(self, mask: torch.Tensor, rows: torch.Tensor) -> dict[str, torch.Tensor]:
        """Restart envs where ``mask [N]`` on pool rows ``rows [N]`` (int; -1: on the task they are on)."""
        if self.pool is None:
            raise RuntimeError(f"{self.name}.restart: no task pool; call load_pool first")
        if rows.shape != (self.num_envs,) or rows.dtype not in (torch.int32, torch.int64):
            raise ValueError(f"{self.name}.restart: rows must be an int tensor of shape [{self.num_envs}], "
                            f"got {rows.dtype} {list(rows.shape)}")
        rows = rows.cpu().numpy()
        envs = np.flatnonzero(mask.cpu().numpy())
        moved = envs[(rows[envs] >= 0) & (rows[envs] != self.pool_row[envs])]  # onto another task
        if len(moved):
            at = rows[moved]
            self.obstacles[moved] = self._pool_obstacles[at]
            self.grids[moved] = self.pool[at]
            self.route_field[moved] = self._route_fields(self.pool[at].numpy())
            self.pool_row[moved] = at
            self._place(moved)
        self._start(envs)
        for i in moved:
            self._scan(i)
        self.start_lidar[moved] = self.lidar[moved]
        same = np.setdiff1d(envs, moved)  # on the task they were on: its slots are in place
        self.lidar[same] = self.start_lidar[same]
        return self._outputs()

    def step_and_reset(self, action: torch.Tensor, rows: torch.Tensor) -> tuple[dict, dict]:
        """:meth:`step`, then the envs that finished restart on pool rows ``rows [N]`` (-1: on the same task).

        Returns ``(step outputs, outputs after the restarts)`` (the second with ``reward`` 0).
        """
        if self.pool is None:
            raise RuntimeError(f"{self.name}.step_and_reset: no task pool; call load_pool first")
        out = self.step(action)
        return out, self.restart(out["terminated"] | out["truncated"], rows)

    def step(self, action: torch.Tensor) -> dict[str, torch.Tensor]:
        """One control step with ``action [N, 2]`` = commanded (v m/s, w rad/s), clipped to the limits.

        Envs whose episode is over are skipped (no collision test, no scan) and keep their state.
        """
        check_action(action, self.num_envs, self.name)
        # float32 command, exactly what the mjx backend sees, then float64 from here on
        command = rules.clip_command(action.detach().cpu().numpy().astype(np.float32).astype(np.float64),
                                     self.sim, np)
        prev_pose = self.pose.copy()
        prev_route = self._route_distance(prev_pose)
        over = rules.episode_over(self.success, self.collision, self.step_count, self.sim, np)  # frozen envs
        hit = np.zeros(self.num_envs, bool)
        for _ in range(self.sim.substeps):
            pose, velocity, odometer = rules.substep(self.pose, self.velocity, self.path_length, command, self.sim, np)
            moving = ~hit & ~over
            self.pose[moving], self.velocity[moving] = pose[moving], velocity[moving]
            self.path_length[moving] = odometer[moving]
            for i in np.flatnonzero(moving):
                hit[i] = self._collides(i)
        self.step_count[~over] += 1
        out = rules.episode_step(prev_pose, self.pose, hit, self.step_count, self.start_distance,
                                 self.sim, self.reward, np, prev_route=prev_route,
                                 route=self._route_distance(self.pose))
        self.success = np.where(over, self.success, out["success"])
        self.collision = np.where(over, self.collision, hit)
        for i in np.flatnonzero(~over):
            self._scan(i)
        return self._outputs(np.where(over, 0.0, out["reward"]))

    # --------------------------------------------------------------- checkpoint
    def get_state(self) -> dict[str, torch.Tensor]:
        """Everything needed to continue bit-identically (copies, safe to keep)."""
        d = {k: torch.as_tensor(np.array(getattr(self, k))) for k in _STATE_DTYPES}
        d["grids"] = self.grids.clone()
        return d

    def set_state(self, state: dict[str, torch.Tensor]) -> None:
        """Restore a :meth:`get_state` dict (raises ``ValueError`` on missing keys or shapes)."""
        check_state_keys(state, self.name)
        for key, dtype in _STATE_DTYPES.items():
            value = np.array(torch.as_tensor(state[key]).cpu().numpy(), dtype=dtype)
            if value.shape != getattr(self, key).shape:
                raise ValueError(f"{self.name}.set_state: {key} has shape {list(value.shape)}, "
                                f"expected {list(getattr(self, key).shape)}")
            setattr(self, key, value)
        grids = torch.as_tensor(state["grids"]).cpu().to(torch.bool).clone()
        if tuple(grids.shape) != tuple(self.grids.shape):
            raise ValueError(f"{self.name}.set_state: grids has shape {list(grids.shape)}, "
                            f"expected {list(self.grids.shape)}")
        self.grids = grids
        self.route_field = self._route_fields(grids.numpy())
        # an env stays on its pool row where this backend's pool holds the same task there
        row = self.pool_row
        if self.pool is None:
            row[:] = -1
        else:
            valid = (row >= 0) & (row < len(self.pool))
            same = valid & (self.pool.numpy()[np.where(valid, row, 0)] == grids.numpy()).reshape(len(row), -1).all(1)
            row[~same] = -1
        self._place(range(self.num_envs))
