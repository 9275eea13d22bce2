"""The ``mjx`` backend: batched BARN simulation in pure JAX, constants from the MJX model.

Why not ``mjx.step``: measured on an H100 at 4096 envs x 300 obstacles, MJX contacts cost
407 ms/step, 720 MJX rangefinders 67 ms/step (and MJX ray casting has no cylinder case), and
a bare ``mjx.step`` of the 3-DOF base has a 12-16 ms floor, while the exact 2D ray-circle
lidar runs at over 5 M scans/s. So the robot is integrated by :mod:`barn_nav.sim.rules`,
collision is the exact footprint-rectangle vs cylinder test of :mod:`barn_nav.sim.lidar` at
every substep, and the lidar is the exact 2D ray-circle cast once per control step.

MJX is the single source of geometry: the slot scene of :func:`barn_nav.mjcf.compile_slot_scene`
goes through ``mjx.put_model`` and :class:`SceneConstants` reads the footprint box, the laser
site, the beam directions (rangefinder site frames), the cylinder radius, the range cutoff and
the fixed cylinders from it. The MJX copy of the model has collisions switched off (MJX has no
box-cylinder pair and the backend never asks MJX for contacts).

Layers: :class:`SimState` (a pytree held on the device), :class:`MjxSim` (pure functions
``reset``, ``step``, ``rollout`` over states, jit-able) and :class:`MjxBackend` (the torch
interface shared with the ``mujoco`` backend, bridged by DLPack without host copies).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from functools import partial
from typing import Callable, NamedTuple

import barn_nav.sim  # noqa: F401  (sets the XLA memory flags before jax loads)
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import torch
import torch.utils.dlpack
from mujoco import mjx

from barn_nav import geometry as G
from barn_nav import mjcf
from barn_nav.sim import check_action, check_reset_args, check_state_keys, lidar, lidar_lattice, route, rules
from barn_nav.sim.config import DeviceError, RewardConfig, SimConfig


class SimState(NamedTuple):
    """Batched simulator state (``N`` envs, ``K`` obstacle slots, ``B`` beams), float32."""

    pose: jax.Array  #: [N, 3] x, y (m), yaw (rad), world frame
    velocity: jax.Array  #: [N, 2] tracked body velocity v (m/s), w (rad/s)
    obstacles: jax.Array  #: [N, K, 2] slot cylinder centres (m); unused slots parked far away
    step_count: jax.Array  #: [N] int32 control steps this episode
    path_length: jax.Array  #: [N] metres driven this episode
    start_distance: jax.Array  #: [N] start-goal distance of the episode (m)
    success: jax.Array  #: [N] bool, last step reached the goal
    collision: jax.Array  #: [N] bool, last step collided
    lidar: jax.Array  #: [N, B] ranges at the current pose (m)
    route_field: jax.Array  #: [N, H, W] route distance to the goal (m), or [N, 1, 1] zeros when unused
    pool_row: jax.Array  #: [N] int32 the env's task as a row of the :class:`TaskPool`; -1: its own (``route_field``)
    start_lidar: jax.Array  #: [N, B] ranges at the start pose of the env's task (m): a restart on the same task


class TaskPool(NamedTuple):
    """``P`` tasks prepared once, so that restarting an env on one is a row lookup (a pytree on the device).

    Everything a reset writes that depends on the task alone: its slot layout, the lidar at the
    start pose and its route field. :meth:`MjxSim.restart` restarts envs on rows of it without
    computing anything, so a restart costs the same whatever the number of rows.
    """

    grids: jax.Array  #: [P, 30, 30] bool the tasks
    obstacles: jax.Array  #: [P, K, 2] their slot cylinder centres (m)
    lidar: jax.Array  #: [P, B] ranges at the start pose (m)
    route_field: jax.Array  #: [P, H, W] their route fields (m), or [P, 1, 1] zeros when unused


class SceneConstants(NamedTuple):
    """Geometry read from the compiled slot scene (arrays on the device)."""

    fixed: jax.Array  #: [F, 2] fixed cylinder centres (corridor + side walls)
    cells: jax.Array  #: [840, 2] interior cell centres in slot-fill order
    parked: jax.Array  #: [K, 2] parking positions of unused slots
    beam_angles: jax.Array  #: [B] beam directions in the body frame (rad)
    laser_xy: jax.Array  #: [2] laser position in the body frame (m)
    half_extents: jax.Array  #: [2] footprint half length, half width (m)
    footprint_xy: jax.Array  #: [2] footprint centre in the body frame (m)
    radius: float  #: cylinder radius (m)
    max_range: float  #: rangefinder cutoff (m)

    @classmethod
    def from_model(cls, mj_model: mujoco.MjModel, model: mjx.Model, num_slots: int) -> "SceneConstants":
        def gid(name):
            return mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, name)

        def sid(name):
            return mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, name)

        geom_pos, geom_size = np.asarray(model.geom_pos), np.asarray(model.geom_size)
        site_pos, site_quat = np.asarray(model.site_pos), np.asarray(model.site_quat)
        names = [mj_model.geom(i).name for i in range(mj_model.ngeom)]
        fixed = [i for i, n in enumerate(names) if n.startswith(mjcf.FIXED_PREFIX)]
        chassis, slot0 = gid(mjcf.CHASSIS_GEOM), gid(f"{mjcf.SLOT_PREFIX}000")
        beam_sites = mj_model.sensor_objid[mj_model.sensor_type == mujoco.mjtSensor.mjSENS_RANGEFINDER]
        zaxis = np.zeros((len(beam_sites), 9))
        for row, quat in zip(zaxis, site_quat[beam_sites].astype(np.float64)):
            mujoco.mju_quat2Mat(row, quat)
        zaxis = zaxis.reshape(-1, 3, 3)[:, :, 2]
        f32 = lambda a: jnp.asarray(np.asarray(a, np.float32))  # noqa: E731
        return cls(
            fixed=f32(geom_pos[fixed, :2]),
            cells=f32(mjcf.interior_cell_centres()),
            parked=f32(mjcf.parked_slots(num_slots)),
            beam_angles=f32(np.arctan2(zaxis[:, 1], zaxis[:, 0])),
            laser_xy=f32(site_pos[sid(mjcf.LASER_SITE), :2]),
            half_extents=f32(geom_size[chassis, :2]),
            footprint_xy=f32(geom_pos[chassis, :2]),
            radius=float(geom_size[slot0, 0]),
            max_range=float(np.asarray(model.sensor_cutoff)[0]),
        )


def _occupied_slots(obstacles):
    """Occupied (not parked) slots per env ``[N]`` of slot centres ``[N, K, 2]``; they fill the first slots."""
    return (obstacles[..., 0] < mjcf.PARK_X0 - 1.0).sum(axis=1)


def _start_poses(n: int):
    """``[N, 3]`` float32: every env at the start pose (x, y m, yaw rad)."""
    return jnp.broadcast_to(jnp.array([*G.START_XY, G.START_YAW], jnp.float32), (n, 3))


def _restart(state: SimState, mask, obstacles, lidar_at, **changes) -> SimState:
    """``state`` with the envs where ``mask [N]`` restarted at the start pose among ``obstacles [N, K, 2]``.

    Their step count, odometer, velocity and outcomes start over, and their lidar (and
    ``start_lidar``) is ``lidar_at(pose [N, 3], obstacles [N, K, 2]) -> [N, B]`` of the restarted
    state (read on the ``mask`` rows only). ``changes``: other :class:`SimState` fields, as given.
    Rows outside ``mask`` keep theirs.
    """
    m1 = mask[:, None]
    pose = jnp.where(m1, _start_poses(mask.shape[0]), state.pose)
    obstacles = jnp.where(mask[:, None, None], obstacles.astype(jnp.float32), state.obstacles)
    lidar = jnp.where(m1, lidar_at(pose, obstacles), state.lidar)
    return state._replace(
        pose=pose,
        velocity=jnp.where(m1, 0.0, state.velocity),
        obstacles=obstacles,
        step_count=jnp.where(mask, 0, state.step_count),
        path_length=jnp.where(mask, 0.0, state.path_length),
        start_distance=jnp.where(mask, rules.START_GOAL_DISTANCE, state.start_distance),
        success=state.success & ~mask,
        collision=state.collision & ~mask,
        lidar=lidar,
        start_lidar=jnp.where(m1, lidar, state.start_lidar),
        **changes,
    )


def _body_point(pose, xy):
    """World position of body-frame point ``xy [2]`` for poses ``[N, 3]`` -> ``[N, 2]``."""
    c, s = jnp.cos(pose[:, 2]), jnp.sin(pose[:, 2])
    return pose[:, :2] + jnp.stack([c * xy[0] - s * xy[1], s * xy[0] + c * xy[1]], axis=-1)


class MjxSim:
    """Pure, jit-able simulation functions over :class:`SimState` (this object is immutable).

    Args:
        sim, reward: configs (static).
        mj_model: the compiled slot scene (``MjModel`` of :func:`barn_nav.mjcf.compile_slot_scene`).
        device: JAX device for the constants.
    """

    def __init__(self, sim: SimConfig, reward: RewardConfig, mj_model: mujoco.MjModel, device=None):
        self.sim, self.reward = sim, reward
        self.num_slots = sim.max_interior_obstacles
        #: whether JAX runs on a GPU here, which picks the lidar (:meth:`scan`)
        self.on_gpu = (device or jax.devices()[0]).platform in ("gpu", "cuda")
        mj_model = _without_contacts(mj_model)
        self.model = mjx.put_model(mj_model, device=device)
        with jax.default_device(device) if device is not None else contextlib.nullcontext():
            self.scene = SceneConstants.from_model(mj_model, self.model, self.num_slots)
            #: the lattice every cylinder of the scene sits on (fixed ones and every slot's cell)
            self.lattice = lidar_lattice.Lattice.around(
                np.concatenate([np.asarray(self.scene.fixed), np.asarray(self.scene.cells)]), G.CELL,
                self.scene.radius)
            #: ``[ny]`` int32 occupancy rows of the fixed cylinders
            self.fixed_words = lidar_lattice.occupancy(self.lattice, self.scene.fixed[None])[0]
        #: distance (m) from the footprint centre beyond which no cylinder centre can touch the footprint
        #: (half diagonal + radius + 1 mm)
        self.footprint_reach = float(np.hypot(*np.asarray(self.scene.half_extents, np.float64))) + self.scene.radius + 1e-3

    # ----------------------------------------------------------------- geometry
    def slots_from_grids(self, grids):
        """Slot positions of tasks, ``grids [N, 30, 30] bool -> [N, K, 2]`` (on device, no loops).

        Occupied interior cells fill the first slots in row-major order, the rest are parked.
        Tasks with more interior cells than slots keep only the first ``K`` (the torch
        interface rejects them before they get here).
        """
        flat = grids[:, mjcf.INTERIOR_ROWS].reshape(grids.shape[0], -1)
        order = jnp.argsort(jnp.logical_not(flat).astype(jnp.int8), axis=1, stable=True)[:, : self.num_slots]
        valid = jnp.arange(self.num_slots)[None, :] < flat.sum(axis=1, keepdims=True)
        return jnp.where(valid[..., None], self.scene.cells[order], self.scene.parked[None])

    @property
    def uses_route(self) -> bool:
        """Whether the progress reward reads the route distance field."""
        return self.reward.progress_distance == "route"

    def route_fields(self, grids):
        """Route distance fields of tasks, ``grids [N, 30, 30] -> [N, H, W]`` (``[N, 1, 1]`` zeros if unused)."""
        if not self.uses_route:
            return jnp.zeros((grids.shape[0], 1, 1), jnp.float32)
        return route.route_field(grids, jnp)

    def route_distance(self, state: SimState, pose, pool: TaskPool | None = None):
        """Route distance to the goal ``[N]`` (m) at poses ``[N, 3]`` (zeros if unused).

        Envs on a ``pool`` task (``state.pool_row >= 0``) read the pool's field, the others their own.
        """
        if not self.uses_route:
            return jnp.zeros(pose.shape[0], jnp.float32)
        own = route.route_distance(state.route_field, pose[:, :2], jnp)
        if pool is None:
            return own
        pooled = route.route_distance(pool.route_field, pose[:, :2], jnp, rows=jnp.maximum(state.pool_row, 0))
        return jnp.where(state.pool_row >= 0, pooled, own)

    def make_pool(self, grids) -> TaskPool:
        """The :class:`TaskPool` of tasks ``grids [P, 30, 30]`` bool (slot layouts, start lidar, route fields)."""
        obstacles = self.slots_from_grids(grids)
        start = _start_poses(grids.shape[0])
        return TaskPool(grids=grids, obstacles=obstacles, lidar=self.scan(start, obstacles, shared_pose=True),
                        route_field=self.route_fields(grids))

    def laser_pose(self, pose):
        """Laser origin ``[N, 2]`` and heading ``[N]`` of robot poses ``[N, 3]`` (the laser site's rigid offset)."""
        return _body_point(pose, self.scene.laser_xy), pose[:, 2]

    def scan(self, pose, obstacles, words=None, shared_pose: bool = False):
        """Lidar ranges ``[N, B]`` at poses ``[N, 3]`` among fixed + slot cylinders ``[N, K, 2]``.

        The fastest lidar of this device's platform, the same ranges up to float32 rounding at
        tangents: on a GPU :meth:`scan_lattice` (the march as one Pallas kernel; H100, 16384 envs:
        0.87 ms per scan against 3.26 ms for every cylinder in a Pallas kernel and 6.4 ms in XLA,
        ``docs/benchmarks.md``), elsewhere :meth:`scan_cylinders` (Pallas only interprets kernels off
        the GPU, and the march in XLA is about twice as slow on the CPU). ``benchmarks/lidar_variants.py``
        times every variant.
        ``words``: the :meth:`occupancy` of ``obstacles`` when the caller has it (the march reads it).
        ``shared_pose``: every row is at ``pose[0]`` (a reset's start pose; see :meth:`scan_cylinders`).
        """
        if self.on_gpu:
            return self.scan_lattice(pose, obstacles, words)
        return self.scan_cylinders(pose, obstacles, shared_pose)

    def scan_cylinders(self, pose, obstacles, shared_pose: bool = False):
        """:meth:`scan` by testing every beam against every fixed and occupied slot cylinder, in XLA.

        :func:`~barn_nav.sim.lidar.ray_circle_ranges` in chunks; the slot loop stops after the
        batch's fullest task. ``shared_pose``: every row is at ``pose[0]``, so the fixed cylinders
        are cast from one row. Under ``jit`` that row is a constant, which XLA folds at compile time
        (cheap for one row, seconds for a batch of 16384).
        """
        origin, yaw = self.laser_pose(pose)
        s = self.scene
        at = slice(0, 1) if shared_pose else slice(None)
        fixed = lidar.ray_circle_ranges(origin[at], yaw[at], s.fixed, s.beam_angles, s.radius, s.max_range)
        # occupied slots come first in every row: cast only up to the batch's fullest task
        slots = lidar.ray_circle_ranges(origin, yaw, obstacles, s.beam_angles, s.radius, s.max_range,
                                        num_valid=_occupied_slots(obstacles).max())
        return jnp.minimum(fixed, slots)

    def scan_lattice(self, pose, obstacles, words=None):
        """:meth:`scan` by marching the lattice (:func:`~barn_nav.sim.lidar_lattice.lattice_ranges`).

        One Pallas kernel, compiled through Triton on a GPU and run by Pallas' interpreter
        elsewhere (slowly: for tests). XLA does not fold the kernel's call, so a reset's shared
        start pose needs no special case.
        """
        s = self.scene
        origin, yaw = self.laser_pose(pose)
        words = self.occupancy(obstacles) if words is None else words
        return lidar_lattice.lattice_ranges(origin, yaw, words, s.beam_angles, lattice=self.lattice, radius=s.radius,
                                            max_range=s.max_range, interpret=not self.on_gpu)

    def occupancy(self, obstacles):
        """Occupied lattice cells ``[N, ny]`` int32 (:func:`~barn_nav.sim.lidar_lattice.occupancy`), fixed cylinders included."""
        return self.fixed_words[None] + lidar_lattice.occupancy(self.lattice, obstacles)  # parked slots drop out

    def collides(self, pose, obstacles, words=None):
        """Footprint overlap ``[N]`` bool at poses ``[N, 3]``.

        With the occupancy ``words`` of ``obstacles`` (:meth:`occupancy`) the footprint is tested
        against the cylinders of the lattice cells around it only
        (:func:`~barn_nav.sim.lidar_lattice.near_cylinders`: 49 instead of every cylinder; the
        same result); without, against every fixed and slot cylinder.
        """
        s = self.scene
        box = jnp.concatenate([_body_point(pose, s.footprint_xy), pose[:, 2:]], axis=-1)
        if words is not None:
            near = lidar_lattice.near_cylinders(self.lattice, words, box[:, :2], self.footprint_reach)
            return lidar.footprint_collides(box, near, s.half_extents, s.radius)
        return (lidar.footprint_collides(box, s.fixed, s.half_extents, s.radius)
                | lidar.footprint_collides(box, obstacles, s.half_extents, s.radius))

    # ------------------------------------------------------------------ episode
    def init_state(self, num_envs: int) -> SimState:
        """Every env at the start of an empty field (all slots parked); call :meth:`reset` next.

        One env is reset and broadcast to ``num_envs`` (under ``jit`` everything here is a
        constant, and XLA would otherwise fold the first scan of every env at compile time).
        """
        empty = self.route_fields(jnp.zeros((1, G.GRID_SIZE, G.GRID_SIZE), bool))
        one = self.reset(_empty_state(1, self.num_slots, self.sim.num_beams, empty.shape[1:]),
                         jnp.ones(1, bool), self.scene.parked[None], empty)
        return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (num_envs, *x.shape[1:])), one)

    def reset(self, state: SimState, mask, new_obstacles, new_field=None) -> SimState:
        """Restart the envs where ``mask [N]`` at the start pose among ``new_obstacles [N, K, 2]``.

        ``new_field`` (``[N, H, W]``, see :meth:`route_fields`) replaces their route fields; without
        it they keep theirs (a restart on the same task). Rows outside ``mask`` are ignored.
        """
        changes = {} if new_field is None else dict(
            route_field=jnp.where(mask[:, None, None], new_field, state.route_field),
            pool_row=jnp.where(mask, -1, state.pool_row))
        return _restart(state, mask, new_obstacles, self.scan, **changes)

    def restart(self, state: SimState, pool: TaskPool, mask, rows) -> SimState:
        """Restart the envs where ``mask [N]`` at the start of pool tasks ``rows [N]`` (int; ignored elsewhere).

        A row of -1 restarts the env on the task it is on (a pool task or its own), from its
        ``start_lidar``. Row lookups and masked selects only, the same work whatever ``mask`` holds:
        no branch, no gather of a variable number of envs, nothing read on the host.
        """
        rows = rows.astype(jnp.int32)
        pooled = rows >= 0
        at = jnp.maximum(rows, 0)
        obstacles = jnp.where(pooled[:, None, None], pool.obstacles[at], state.obstacles)
        lidar = jnp.where(pooled[:, None], pool.lidar[at], state.start_lidar)
        return _restart(state, mask, obstacles, lambda pose, obstacles: lidar,
                        pool_row=jnp.where(mask & pooled, rows, state.pool_row))

    def reset_from_grids(self, state: SimState, mask, grids) -> SimState:
        """:meth:`reset` with the obstacles and route fields of task grids ``[N, 30, 30]`` bool."""
        return self.reset(state, mask, self.slots_from_grids(grids), self.route_fields(grids))

    def reset_rows(self, state: SimState, rows, grids, fields=None) -> SimState:
        """Restart only the envs ``rows [R]`` (int; entries ``>= N`` are padding) on ``grids [R, 30, 30]``.

        The work (slot layout, route field, first lidar scan) is done for the ``R`` rows alone and scattered
        back, so resetting a few envs of a large batch costs a few envs, not the batch. ``fields``
        (``[R, H, W]``, e.g. from a cache of known tasks) skips computing the route fields.
        """
        obstacles = self.slots_from_grids(grids)
        fields = self.route_fields(grids) if fields is None else fields
        r = rows.shape[0]
        pose = _start_poses(r)

        def put(full, value):
            return full.at[rows].set(jnp.broadcast_to(value, (r, *full.shape[1:])).astype(full.dtype),
                                     mode="drop")

        lidar = self.scan(pose, obstacles, shared_pose=True)
        return SimState(
            pose=put(state.pose, pose),
            velocity=put(state.velocity, 0.0),
            obstacles=put(state.obstacles, obstacles),
            step_count=put(state.step_count, 0),
            path_length=put(state.path_length, 0.0),
            start_distance=put(state.start_distance, rules.START_GOAL_DISTANCE),
            success=put(state.success, False),
            collision=put(state.collision, False),
            lidar=put(state.lidar, lidar),
            route_field=put(state.route_field, fields),
            pool_row=put(state.pool_row, -1),
            start_lidar=put(state.start_lidar, lidar),
        )

    def reset_masked(self, state: SimState, cache: RouteCache | None, mask, grids, bucket: int):
        """Restart the envs where ``mask [N]`` on their rows of ``grids [N, 30, 30]``, all on the device.

        The restarted rows are gathered into ``bucket`` padded rows when they fit (the usual trickle
        of finished episodes), else into ``N``, so the work scales with the rows restarted and the
        caller need not count them: one ``lax.switch`` whose index XLA reads on the host (one device
        sync per reset). Their route fields come from ``cache``; only the tasks it lacks have theirs
        computed (:meth:`missing_fields`: once per distinct task, ``bucket`` tasks a pass) and added
        to it. ``cache=None`` computes every field and caches nothing. Returns ``(state, cache,
        outputs)`` with the outputs of :meth:`observe`.
        """
        n = mask.shape[0]
        sizes = (bucket, n) if bucket < n else (n,)
        too_many = (mask.sum() > bucket).astype(jnp.int32)

        def rows_of(size):  # the restarted rows, padded with n; and the grid row of each
            rows = jnp.nonzero(mask, size=size, fill_value=n)[0].astype(jnp.int32)
            return rows, jnp.minimum(rows, n - 1)

        if not self.uses_route or cache is None:
            def restart(size):
                rows, at = rows_of(size)
                return self.reset_rows(state, rows, grids[at]), cache
        else:
            keys, slot, hit = route_cache_lookup(cache, grids)

            def restart(size):
                rows, at = rows_of(size)
                missing = (rows < n) & ~hit[at]
                fields = self.missing_fields(cache.fields[slot[at]], keys[at], grids[at], missing, chunk=bucket)
                new_cache = route_cache_insert(cache, keys[at], grids[at], fields, missing)
                return self.reset_rows(state, rows, grids[at], fields), new_cache

        branches = [partial(restart, size) for size in sizes]
        state, cache = jax.lax.switch(too_many, branches) if len(branches) > 1 else branches[0]()
        return state, cache, self.observe(state)

    def missing_fields(self, fields, keys, grids, missing, chunk: int):
        """``fields [R, H, W]`` with the route fields of the rows where ``missing [R]`` computed.

        Each distinct task among them (``keys [R, 2]`` hashes, confirmed on ``grids [R, 30, 30]``) is
        computed once, however many rows play it (a student and its antagonist share theirs), in
        passes of ``chunk`` tasks: a ``lax.fori_loop`` over as many passes as there are tasks to
        compute, so a reset that brings few new tasks computes few fields whatever its row count.
        Each field is the one :meth:`route_fields` gives the task alone (the relaxation runs every
        row to its own fixed point).
        """
        r = missing.shape[0]
        index = jnp.arange(r, dtype=jnp.int32)
        representative = first_with_key(keys, missing)
        same = (grids[representative] == grids).reshape(r, -1).all(1)  # a hash collision computes its own
        representative = jnp.where(same, representative, index)
        compute = missing & (representative == index)
        passes = -(-r // chunk)
        todo = jnp.nonzero(compute, size=passes * chunk, fill_value=r)[0].astype(jnp.int32)

        def one_pass(i, fields):
            rows = jax.lax.dynamic_slice(todo, (i * chunk,), (chunk,))
            return fields.at[rows].set(self.route_fields(grids[jnp.minimum(rows, r - 1)]), mode="drop")

        count = compute.sum(dtype=jnp.int32)
        fields = jax.lax.fori_loop(0, (count + chunk - 1) // chunk, one_pass, fields)
        return fields[representative]

    def step(self, state: SimState, action, pool: TaskPool | None = None) -> tuple[SimState, dict]:
        """One control step for every env: ``action [N, 2]`` = commanded (v, w).

        Envs whose episode is over (:func:`~barn_nav.sim.rules.episode_over`) stay as they are,
        with reward 0. ``pool``: the :class:`TaskPool` the envs with ``pool_row >= 0`` run tasks
        of (their route fields). Returns the new state and the outputs (see :meth:`observe`, plus
        ``reward``).
        """
        sim = self.sim
        command = rules.clip_command(action.astype(jnp.float32), sim, jnp)
        pose, velocity, odometer = state.pose, state.velocity, state.path_length
        over = rules.episode_over(state.success, state.collision, state.step_count, sim, jnp)  # frozen envs
        words = self.occupancy(state.obstacles)  # for the collision tests and the lattice lidar
        hit = jnp.zeros(pose.shape[0], bool)
        for _ in range(sim.substeps):
            new = rules.substep(pose, velocity, odometer, command, sim, jnp)
            keep = hit | over
            pose, velocity, odometer = (jnp.where(keep.reshape(-1, *([1] * (a.ndim - 1))), a, b)
                                        for a, b in zip((pose, velocity, odometer), new))
            hit = hit | (self.collides(pose, state.obstacles, words) & ~over)
        step_count = jnp.where(over, state.step_count, state.step_count + 1)
        out = rules.episode_step(state.pose, pose, hit, step_count, state.start_distance, sim, self.reward, jnp,
                                 prev_route=self.route_distance(state, state.pose, pool),
                                 route=self.route_distance(state, pose, pool))
        new_state = SimState(pose=pose, velocity=velocity, obstacles=state.obstacles, step_count=step_count,
                             path_length=odometer, start_distance=state.start_distance,
                             success=jnp.where(over, state.success, out["success"]),
                             collision=jnp.where(over, state.collision, hit),
                             lidar=jnp.where(over[:, None], state.lidar, self.scan(pose, state.obstacles, words=words)),
                             route_field=state.route_field, pool_row=state.pool_row, start_lidar=state.start_lidar)
        return new_state, self.observe(new_state, jnp.where(over, 0.0, out["reward"]))

    def step_and_reset(self, state: SimState, pool: TaskPool, action, rows) -> tuple[SimState, dict, dict]:
        """:meth:`step`, then the envs it ended restart on pool tasks ``rows [N]`` (:meth:`restart`; -1: same task).

        Returns ``(state, step outputs, outputs after the restarts)`` (:meth:`observe`): the first
        hold each finished episode's last step, the second what the next step starts from.
        """
        state, out = self.step(state, action, pool)
        state = self.restart(state, pool, out["terminated"] | out["truncated"], rows)
        return state, out, self.observe(state)

    def observe(self, state: SimState, reward=None) -> dict:
        """The backend outputs of a state (``reward`` defaults to zeros)."""
        n = state.pose.shape[0]
        terminated = state.success | state.collision
        goal = rules.goal_observation(state.pose, jnp)
        return dict(
            lidar=state.lidar, goal=goal, velocity=state.velocity, pose=state.pose,
            reward=jnp.zeros(n, jnp.float32) if reward is None else reward.astype(jnp.float32),
            terminated=terminated,
            truncated=(state.step_count >= self.sim.max_steps) & ~terminated,
            success=state.success, collision=state.collision,
            progress=jnp.clip(1.0 - goal[:, 0] / state.start_distance, 0.0, 1.0),
            path_length=state.path_length, step_count=state.step_count,
        )

    def rollout(self, state: SimState, actions, auto_reset: bool = False,
                pool: TaskPool | None = None) -> tuple[SimState, dict]:
        """``T`` steps in one ``lax.scan``: ``actions [T, N, 2]`` -> (state, outputs stacked ``[T, ...]``).

        With ``auto_reset`` an env that terminates or truncates restarts at the start of the same
        task right after the step (its outputs at that step are the final ones). ``pool``: as in
        :meth:`step`.
        """

        def body(s, action):
            s, out = self.step(s, action, pool)
            if auto_reset:
                s = self.reset(s, out["terminated"] | out["truncated"], s.obstacles)
            return s, out

        return jax.lax.scan(body, state, actions)


def _without_contacts(mj_model: mujoco.MjModel) -> mujoco.MjModel:
    """A copy with every geom out of collision (MJX lacks box-cylinder; contacts are not used)."""
    model = mj_model.__copy__()
    model.geom_contype[:] = 0
    model.geom_conaffinity[:] = 0
    return model


def _empty_state(n: int, k: int, b: int, field_shape: tuple[int, int]) -> SimState:
    f = jnp.zeros
    return SimState(pose=f((n, 3)), velocity=f((n, 2)), obstacles=f((n, k, 2)), step_count=f(n, jnp.int32),
                    path_length=f(n), start_distance=jnp.full(n, rules.START_GOAL_DISTANCE, jnp.float32),
                    success=f(n, bool), collision=f(n, bool), lidar=f((n, b)), route_field=f((n, *field_shape)),
                    pool_row=jnp.full(n, -1, jnp.int32), start_lidar=f((n, b)))


# ------------------------------------------------------------------- torch interface
def _jax_device(device: torch.device):
    platform = "gpu" if device.type == "cuda" else "cpu"
    try:
        devices = jax.devices(platform)
    except RuntimeError as exc:
        raise DeviceError(f"mjx backend: JAX has no {platform} device for torch device {device} ({exc})") from None
    return devices[device.index or 0]


def _packed_step(core: MjxSim, state: SimState, pool: TaskPool | None, action):
    state, out = core.step(state, action, pool)
    return state, pack_outputs(out)


def _packed_step_and_reset(core: MjxSim, state: SimState, pool: TaskPool, inputs):
    """The step and restart of :meth:`MjxSim.step_and_reset` on :func:`pack_inputs`' array; the outputs, then the
    outputs after the restarts, as one ``[2, N, B + 15]`` array."""
    state, out, restarted = core.step_and_reset(state, pool, *unpack_inputs(inputs))
    return state, jnp.stack([pack_outputs(out), pack_outputs(restarted)])


def _packed_restart(core: MjxSim, state: SimState, pool: TaskPool, mask, rows):
    state = core.restart(state, pool, mask, rows)
    return state, pack_outputs(core.observe(state))


def _packed_reset(core: MjxSim, state: SimState, cache: RouteCache | None, mask, grids, bucket: int):
    state, cache, out = core.reset_masked(state, cache, mask, grids, bucket)
    return state, cache, pack_outputs(out)


@dataclasses.dataclass(frozen=True)
class _Compiled:
    """The simulator of one ``(SimConfig, RewardConfig, device)`` and its jitted functions (:func:`_compiled`)."""

    mj_model: mujoco.MjModel
    core: MjxSim
    reset_rows: Callable
    reset_masked: Callable
    step: Callable
    step_and_reset: Callable
    restart: Callable
    make_pool: Callable
    route_fields: Callable
    rollout: Callable


@functools.lru_cache(maxsize=8)
def _compiled(sim: SimConfig, reward: RewardConfig, jax_device) -> _Compiled:
    """The :class:`MjxSim` of a config on ``jax_device`` and its jitted functions, made once per process.

    JAX keeps compiled code per jitted function and input shapes, so every :class:`MjxBackend` of
    one config shares these functions: a backend of a size compiled before compiles nothing.
    The state (and the route cache) is donated to the step, reset and restart, i.e. updated in
    place: a reset writes its rows alone instead of copying every array of the batch (the route
    fields are 56 KB per env). The outputs that torch views are arrays of their own
    (:func:`pack_outputs`), never the state's.
    """
    mj_model = mujoco.MjModel.from_xml_string(mjcf.compile_slot_scene(sim=sim))
    core = MjxSim(sim, reward, mj_model, device=jax_device)
    return _Compiled(
        mj_model=mj_model, core=core,
        reset_rows=jax.jit(core.reset_rows),  # the bare row reset (benchmarks time it alone)
        reset_masked=jax.jit(functools.partial(_packed_reset, core), static_argnames=("bucket",),
                             donate_argnums=(0, 1)),
        step=jax.jit(functools.partial(_packed_step, core), donate_argnums=0),
        step_and_reset=jax.jit(functools.partial(_packed_step_and_reset, core), donate_argnums=0),
        restart=jax.jit(functools.partial(_packed_restart, core), donate_argnums=0),
        make_pool=jax.jit(core.make_pool),
        route_fields=jax.jit(core.route_fields),
        rollout=jax.jit(core.rollout, static_argnames=("auto_reset",)),
    )


def reset_bucket(num_envs: int) -> int:
    """Padded row count of a reset of few envs: 1/16 of the batch, at least 64 (at most the batch).

    :meth:`MjxSim.reset_masked` restarts up to this many envs in one padded block of rows and
    more as the whole batch, so the reset has two shapes (the small one covers the usual
    trickle of finished episodes; the whole batch the first reset and mass resets).
    """
    return min(num_envs, max(64, num_envs // 16))


def to_jax(tensor: torch.Tensor) -> jax.Array:
    """Zero-copy torch -> JAX (DLPack), same device."""
    return jax.dlpack.from_dlpack(tensor.contiguous())


def to_torch(array: jax.Array) -> torch.Tensor:
    """Zero-copy JAX -> torch (DLPack), same device."""
    return torch.utils.dlpack.from_dlpack(array)


class RouteCache(NamedTuple):
    """Route fields of tasks seen before, so a task's field is computed once (a pytree on the device).

    A task is looked up by two 32-bit hashes of its grid (weighted sums of its cells with random
    weights, wrapping) and confirmed by comparing the grids, so a hit is always the same task.
    Holds up to ``C`` tasks; when an insertion would overflow it, it starts over (empty).
    Functions: :func:`new_route_cache`, :func:`route_cache_lookup`, :func:`route_cache_insert`.
    """

    weights: jax.Array  #: [900, 2] uint32 hash weights
    keys: jax.Array  #: [C, 2] uint32 hashes of the held grids
    grids: jax.Array  #: [C, 30, 30] bool held grids
    fields: jax.Array  #: [C, H, W] float32 their route fields
    count: jax.Array  #: [] int32 tasks held (the first ``count`` entries)


def new_route_cache(capacity: int, field_shape: tuple[int, ...]) -> RouteCache:
    """An empty :class:`RouteCache` of ``capacity`` tasks with fields of ``field_shape``."""
    weights = np.random.default_rng(0).integers(0, 2**32, (G.GRID_SIZE * G.GRID_SIZE, 2), dtype=np.uint32)
    return RouteCache(weights=jnp.asarray(weights), keys=jnp.zeros((capacity, 2), jnp.uint32),
                      grids=jnp.zeros((capacity, G.GRID_SIZE, G.GRID_SIZE), bool),
                      fields=jnp.zeros((capacity, *field_shape), jnp.float32), count=jnp.zeros((), jnp.int32))


def route_cache_keys(cache: RouteCache, grids) -> jax.Array:
    """Hashes ``[R, 2]`` uint32 of ``grids [R, 30, 30]``."""
    cells = grids.reshape(grids.shape[0], -1).astype(jnp.uint32)
    return (cells[:, :, None] * cache.weights[None]).sum(1, dtype=jnp.uint32)


def route_cache_lookup(cache: RouteCache, grids) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(keys [R, 2], slot [R], hit [R] bool)`` of ``grids [R, 30, 30]``."""
    keys = route_cache_keys(cache, grids)
    held = jnp.arange(cache.keys.shape[0]) < cache.count
    match = (keys[:, None, :] == cache.keys[None]).all(-1) & held[None]
    slot = match.argmax(1)
    hit = match.any(1) & (cache.grids[slot] == grids).reshape(grids.shape[0], -1).all(1)
    return keys, slot, hit


def first_with_key(keys, rows) -> jax.Array:
    """``[R]`` int32: for each row where ``rows [R]`` (bool), the first such row with its key (``keys [R, 2]``);
    for the other rows, the row itself. One sort of the rows by (not selected, key, row)."""
    r = keys.shape[0]
    index = jnp.arange(r, dtype=jnp.int32)
    order = jnp.lexsort((index, keys[:, 1], keys[:, 0], ~rows))  # the selected rows first, by key, then by row
    sorted_keys = keys[order]
    starts = jnp.concatenate([jnp.ones(1, bool), (sorted_keys[1:] != sorted_keys[:-1]).any(-1)])
    start = jax.lax.cummax(jnp.where(starts, index, 0))  # the sorted position of each run's first row
    first = jnp.zeros(r, jnp.int32).at[order].set(order[start].astype(jnp.int32))
    return jnp.where(rows, first, index)


def route_cache_insert(cache: RouteCache, keys, grids, fields, new) -> RouteCache:
    """Add the rows where ``new [R]`` (``keys [R, 2]``, ``grids``, ``fields``); a task repeated among them once."""
    capacity = cache.keys.shape[0]
    first = new & (first_with_key(keys, new) == jnp.arange(keys.shape[0]))  # a task repeated among them once
    added = first.sum(dtype=jnp.int32)
    start = jnp.where(cache.count + added > capacity, 0, cache.count)
    pos = jnp.where(first, start + jnp.cumsum(first, dtype=jnp.int32) - 1, capacity)  # capacity: dropped
    return RouteCache(weights=cache.weights, keys=cache.keys.at[pos].set(keys, mode="drop"),
                      grids=cache.grids.at[pos].set(grids, mode="drop"),
                      fields=cache.fields.at[pos].set(fields, mode="drop"),
                      count=jnp.minimum(start + added, capacity))


#: the outputs of a step after the ``lidar`` beams, side by side in one ``[N, B + 15]`` float32 array:
#: (key, width), width 0 for an ``[N]`` output; the flags as 0 / 1 and the step count as its value
#: (exact: counts stay far below 2**24)
FLOAT_TAIL: tuple[tuple[str, int], ...] = (("goal", 2), ("velocity", 2), ("pose", 3), ("reward", 0), ("progress", 0),
                                          ("path_length", 0))
#: the bool outputs of a step, the columns after :data:`FLOAT_TAIL`'s
FLAG_KEYS: tuple[str, ...] = ("terminated", "truncated", "success", "collision")
#: columns of a packed output after the beams
TAIL_WIDTH: int = sum(width or 1 for _, width in FLOAT_TAIL) + len(FLAG_KEYS) + 1


def pack_outputs(out: dict) -> jax.Array:
    """Step outputs (:meth:`MjxSim.observe`) as one float32 array ``[N, B + 15]``: the beams, :data:`FLOAT_TAIL`,
    :data:`FLAG_KEYS` (0 / 1), the step count.

    One DLPack crossing per call instead of one per output; :func:`unpack_outputs` slices it back
    into the named outputs (views, but for the flags and the counts: one conversion each).
    """
    n = out["reward"].shape[0]
    columns = [out["lidar"]] + [out[key].reshape(n, -1) for key, _ in FLOAT_TAIL]
    columns += [jnp.stack([out[key] for key in FLAG_KEYS], axis=1), out["step_count"].reshape(n, 1)]
    return jnp.concatenate([c.astype(jnp.float32) for c in columns], axis=1)


def unpack_outputs(packed: jax.Array) -> dict[str, torch.Tensor]:
    """The named torch outputs of :func:`pack_outputs`' array ``[N, B + 15]``: float views; the flags bool and
    the step count int32, one conversion each."""
    return unpack_floats(to_torch(packed))


def unpack_floats(floats: torch.Tensor) -> dict[str, torch.Tensor]:
    """:func:`unpack_outputs` of the array as a torch tensor."""
    col = floats.shape[-1] - TAIL_WIDTH
    out = {"lidar": floats[..., :col]}
    for key, width in FLOAT_TAIL:
        out[key] = floats[..., col:col + width] if width else floats[..., col]
        col += width or 1
    flags = floats[..., col:col + len(FLAG_KEYS)] != 0
    out.update({key: flags[..., i] for i, key in enumerate(FLAG_KEYS)})
    out["step_count"] = floats[..., -1].to(torch.int32)
    return out


def pack_inputs(action: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """``action [N, 2]`` and pool ``rows [N]`` (int) as one float32 ``[N, 3]`` tensor: one DLPack crossing
    (rows as values: exact below 2**24, which :meth:`MjxBackend.load_pool` checks)."""
    return torch.cat([action.float(), rows.reshape(-1, 1).float()], 1)


def unpack_inputs(packed) -> tuple[jax.Array, jax.Array]:
    """:func:`pack_inputs`' ``[N, 3]`` array as ``(action [N, 2] float32, rows [N] int32)``."""
    return packed[:, :2], packed[:, 2].astype(jnp.int32)


#: tasks whose route fields an ``MjxBackend`` keeps (about 56 KB each)
ROUTE_CACHE_TASKS: int = 1024

#: :class:`SimState` entries that ``get_state`` leaves out (functions of the grids)
_DERIVED_STATE = ("route_field",)


class MjxBackend:
    """Batched BARN simulation on JAX behind the torch backend interface.

    Args:
        num_envs: ``N``.
        sim, reward: configs (defaults when ``None``).
        device: torch device of the tensors in and out (``"cuda"``, ``"cuda:1"``, ``"cpu"``);
            JAX runs on the matching device.
        seed: kept for the shared backend signature; the simulation is deterministic.

    The interface (shared with the ``mujoco`` backend):

    * :meth:`load_pool`: the tasks envs are restarted on by row (:class:`TaskPool`, prepared once).
    * :meth:`reset`: restart envs on tasks given as grids (their own copies). One jitted call
      (:meth:`MjxSim.reset_masked`) that takes route fields from :attr:`route_cache`, computing
      only those of new tasks (XLA reads the index of its one ``lax.switch`` on the host).
    * :meth:`restart`: restart envs on pool rows, or on the task they are on (row -1). One jitted
      call of masked selects (:meth:`MjxSim.restart`), nothing read on the host.
    * :meth:`step`: one control step; envs whose episode is over stay as they are.
    * :meth:`step_and_reset`: one control step, then the envs it ended restart as :meth:`restart`
      says, in one jitted call with no branch and no host read (:meth:`MjxSim.step_and_reset`).

    All outputs are dicts of torch tensors on ``device`` (zero-copy views of JAX buffers, crossing
    as three packed arrays: :func:`pack_outputs`): ``lidar [N, B]``, ``goal [N, 2]``,
    ``velocity [N, 2]``, ``pose [N, 3]`` float32, ``reward [N]``, ``progress [N]``,
    ``path_length [N]`` float32, ``terminated``, ``truncated``, ``success``, ``collision`` ``[N]``
    bool, ``step_count [N]`` int32. Call :meth:`reset` (or :meth:`restart` on pool rows) with
    every env in the mask before the first step.
    """

    name = "mjx"

    def __init__(self, num_envs: int, sim: SimConfig | None = None, reward: RewardConfig | None = None,
                 device: str | torch.device = "cuda", seed: int = 0):
        self.num_envs, self.seed = int(num_envs), int(seed)
        self.sim, self.reward = sim or SimConfig(), reward or RewardConfig()
        self.device = torch.device(device)
        self.jax_device = _jax_device(self.device)
        # backends of one config share the simulator and its jitted functions, so a second backend
        # (an evaluation env beside the training env, a test's) reuses what the first compiled
        compiled = _compiled(self.sim, self.reward, self.jax_device)
        self.mj_model, self.core = compiled.mj_model, compiled.core
        (self._reset_rows, self._reset_masked, self._step, self._step_and_reset, self._restart, self._make_pool,
         self._route_fields, self._rollout) = (compiled.reset_rows, compiled.reset_masked, compiled.step,
                                               compiled.step_and_reset, compiled.restart, compiled.make_pool,
                                               compiled.route_fields, compiled.rollout)
        self.bucket = reset_bucket(self.num_envs)
        # committed to the device, like every later state and cache (so the first calls compile once)
        with jax.default_device(self.jax_device):
            self.state = jax.device_put(jax.jit(self.core.init_state, static_argnums=0)(self.num_envs), self.jax_device)
        #: route fields of the tasks seen so far (``None``: compute every field at every reset)
        self.route_cache = (jax.device_put(new_route_cache(ROUTE_CACHE_TASKS, route.RASTER_SHAPE), self.jax_device)
                            if self.core.uses_route else None)
        #: the tasks :meth:`restart` and :meth:`step_and_reset` restart envs on (:meth:`load_pool`); ``None`` until loaded
        self.pool: TaskPool | None = None
        self._own_grids = torch.zeros(self.num_envs, G.GRID_SIZE, G.GRID_SIZE, dtype=torch.bool, device=self.device)

    def _packed_step(self, state: SimState, pool: TaskPool | None, action):
        return _packed_step(self.core, state, pool, action)

    def _packed_step_and_reset(self, state: SimState, pool: TaskPool, inputs):
        return _packed_step_and_reset(self.core, state, pool, inputs)

    @property
    def grids(self) -> torch.Tensor:
        """``[N, 30, 30]`` bool, each env's task (do not modify it; :meth:`get_state` returns a copy)."""
        if self.pool is None:
            return self._own_grids
        row = to_torch(self.state.pool_row).to(torch.int64)  # a copy: the state's buffers are donated
        pooled = to_torch(self.pool.grids)[row.clamp(min=0)]  # the pool is never donated
        return torch.where((row >= 0)[:, None, None], pooled, self._own_grids)

    def load_pool(self, grids: torch.Tensor, check_tasks: bool = True) -> None:
        """Prepare the tasks ``grids [P, 30, 30]`` bool that :meth:`restart` and :meth:`step_and_reset` use.

        Their slot layouts, start-pose lidar and route fields are computed once here. The tasks must
        fit the scene (checked unless ``check_tasks=False``, as in :meth:`reset`). Loading another
        pool moves the envs running tasks of the old one onto their own copies (as if those tasks
        had been given to :meth:`reset`).
        """
        check_reset_args(torch.ones(grids.shape[0], dtype=torch.bool, device=grids.device), grids, grids.shape[0],
                         self.core.num_slots, self.name, check_tasks)
        if grids.shape[0] >= 2**24:  # rows cross to the step as float32 values (pack_inputs)
            raise ValueError(f"{self.name}.load_pool: a pool of {grids.shape[0]} tasks; at most {2**24 - 1}")
        if self.pool is not None:
            self._forget_pool()
        grids = grids.to(self.device).clone()  # the pool keeps it (zero-copy): its own copy
        self.pool = jax.device_put(self._make_pool(to_jax(grids)), self.jax_device)

    def _forget_pool(self) -> None:
        grids = self.grids
        pooled = self.state.pool_row >= 0
        fields = self._route_fields(to_jax(grids.contiguous()))
        self.state = self.state._replace(route_field=jnp.where(pooled[:, None, None], fields, self.state.route_field),
                                         pool_row=jnp.full_like(self.state.pool_row, -1))
        self._own_grids = grids
        self.pool = None

    def _check_pool_rows(self, rows: torch.Tensor, method: str) -> None:
        if self.pool is None:
            raise RuntimeError(f"{self.name}.{method}: no task pool; call load_pool first")
        if rows.shape != (self.num_envs,) or rows.dtype not in (torch.int32, torch.int64):
            raise ValueError(f"{self.name}.{method}: rows must be an int tensor of shape [{self.num_envs}], "
                            f"got {rows.dtype} {list(rows.shape)}")

    def _check_rows(self, rows: torch.Tensor, method: str) -> jax.Array:
        self._check_pool_rows(rows, method)
        return to_jax(rows.to(self.device, torch.int32))

    def step_and_reset(self, action: torch.Tensor, rows: torch.Tensor) -> tuple[dict, dict]:
        """:meth:`step`, then the envs that finished restart on pool rows ``rows [N]`` (int; -1: on the same task).

        One jitted call. Returns ``(step outputs, outputs after the restarts)``, the same keys as
        :meth:`step`'s (the second with ``reward`` 0). Needs :meth:`load_pool`. ``rows`` is read
        only where an env finished; rows must be below the pool size (not checked: a gather
        clamps them).
        """
        check_action(action, self.num_envs, self.name)
        self._check_pool_rows(rows, "step_and_reset")
        inputs = to_jax(pack_inputs(action.to(self.device), rows.to(self.device)))
        self.state, both = self._step_and_reset(self.state, self.pool, inputs)
        stepped, restarted = to_torch(both)
        return unpack_floats(stepped), unpack_floats(restarted)

    def restart(self, mask: torch.Tensor, rows: torch.Tensor) -> dict[str, torch.Tensor]:
        """Restart envs where ``mask [N]`` on pool rows ``rows [N]`` (int; -1: on the task they are on).

        One jitted call of masked selects, nothing read on the host. Needs :meth:`load_pool`.
        """
        if not isinstance(mask, torch.Tensor) or mask.dtype != torch.bool or tuple(mask.shape) != (self.num_envs,):
            raise ValueError(f"{self.name}.restart: mask must be a bool tensor of shape [{self.num_envs}]")
        jax_rows = self._check_rows(rows, "restart")
        self.state, out = self._restart(self.state, self.pool, to_jax(mask.to(self.device)), jax_rows)
        return unpack_outputs(out)

    def reset(self, mask: torch.Tensor, grids: torch.Tensor, check_tasks: bool = True) -> dict[str, torch.Tensor]:
        """Restart envs where ``mask [N]`` on tasks ``grids [N, 30, 30]`` (other rows ignored).

        ``check_tasks=False`` skips checking that the selected tasks fit the scene (for callers
        that checked them, e.g. an env whose task pool was checked once).
        """
        check_reset_args(mask, grids, self.num_envs, self.core.num_slots, self.name, check_tasks)
        mask, grids = mask.to(self.device), grids.to(self.device).contiguous()
        self.state, self.route_cache, out = self._reset_masked(self.state, self.route_cache, to_jax(mask), to_jax(grids),
                                                               bucket=self.bucket)
        self._own_grids = torch.where(mask[:, None, None], grids, self._own_grids)
        return unpack_outputs(out)

    def warmup(self) -> None:
        """Compile the step, the reset and, with a pool, the restarts now (the state and the cache's content are
        left unchanged)."""
        n = self.num_envs
        nobody = to_jax(torch.zeros(n, dtype=torch.bool, device=self.device))  # resets no env: same cache content
        self.state, self.route_cache, out = self._reset_masked(self.state, self.route_cache, nobody,
                                                               to_jax(self._own_grids.contiguous()), bucket=self.bucket)
        jax.block_until_ready(out)
        action = to_jax(torch.zeros(n, 2, device=self.device))
        copy = jax.tree_util.tree_map(jnp.copy, self.state)  # the step donates (consumes) the state it is given
        jax.block_until_ready(self._step(copy, self.pool, action))
        if self.pool is not None:
            rows = jnp.zeros(n, jnp.int32, device=self.jax_device)
            copy = jax.tree_util.tree_map(jnp.copy, self.state)
            inputs = to_jax(pack_inputs(torch.zeros(n, 2, device=self.device), torch.zeros(n, device=self.device)))
            jax.block_until_ready(self._step_and_reset(copy, self.pool, inputs))
            copy = jax.tree_util.tree_map(jnp.copy, self.state)
            jax.block_until_ready(self._restart(copy, self.pool, nobody, rows))

    def step(self, action: torch.Tensor) -> dict[str, torch.Tensor]:
        """One control step with ``action [N, 2]`` = commanded (v m/s, w rad/s), clipped to the limits."""
        check_action(action, self.num_envs, self.name)
        self.state, out = self._step(self.state, self.pool, to_jax(action.to(self.device, torch.float32)))
        return unpack_outputs(out)

    def rollout(self, actions: torch.Tensor, auto_reset: bool = False) -> dict[str, torch.Tensor]:
        """``T`` steps in one compiled scan, ``actions [T, N, 2]`` -> outputs ``[T, N, ...]``."""
        self.state, out = self._rollout(self.state, to_jax(actions.to(self.device, torch.float32)),
                                        auto_reset=auto_reset, pool=self.pool)
        return {key: to_torch(value) for key, value in out.items()}

    def get_state(self) -> dict[str, torch.Tensor]:
        """Everything needed to continue bit-identically (copies, safe to keep).

        The route fields are not included: they are a function of ``grids``, recomputed by
        :meth:`set_state`.
        """
        d = {k: to_torch(v).clone() for k, v in self.state._asdict().items() if k not in _DERIVED_STATE}
        d["grids"] = self.grids.clone()
        return d

    def set_state(self, state: dict[str, torch.Tensor]) -> None:
        """Restore a :meth:`get_state` dict (raises ``ValueError`` on missing keys or shapes).

        An env that was on a pool row stays on it where this backend's pool holds the same task
        there; otherwise it gets its own copy of its task.
        """
        check_state_keys(state, self.name)
        fields = {}
        for key, current in self.state._asdict().items():
            if key in _DERIVED_STATE:
                continue
            value = state[key].to(self.device)
            if tuple(value.shape) != tuple(current.shape):
                raise ValueError(f"{self.name}.set_state: {key} has shape {list(value.shape)}, "
                                f"expected {list(current.shape)}")
            fields[key] = jnp.array(to_jax(value.contiguous()), dtype=current.dtype, copy=True)  # JAX's own (donated)
        grids = state["grids"].to(self.device, torch.bool).clone()
        if tuple(grids.shape) != tuple(self._own_grids.shape):
            raise ValueError(f"{self.name}.set_state: grids has shape {list(grids.shape)}, "
                            f"expected {list(self._own_grids.shape)}")
        fields["route_field"] = self._route_fields(to_jax(grids))
        row = state["pool_row"].to(self.device, torch.int64)
        if self.pool is None:
            row = torch.full_like(row, -1)
        else:
            pool_grids = to_torch(self.pool.grids)
            same = (pool_grids[row.clamp(0, pool_grids.shape[0] - 1)] == grids).flatten(1).all(1)
            row = torch.where((row >= 0) & (row < pool_grids.shape[0]) & same, row, -1)
        fields["pool_row"] = jnp.array(to_jax(row.to(torch.int32).contiguous()), copy=True)
        self.state = SimState(**fields)
        self._own_grids = grids
