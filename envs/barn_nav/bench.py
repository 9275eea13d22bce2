"""Throughput benchmarks of the BARN environment and of a naive MJX reference.

:func:`bench_env` times ``step_and_maybe_reset`` of a :class:`barn_nav.env.BarnNavEnv`, or of
the env stack that ``stack(env)`` builds over it (``gcl bench env`` passes the stack ``gcl train``
collects from, :func:`gcl.bench.training_stack`), with random actions drawn on the env's device
inside its action spec (no policy, and no host sync: :func:`random_actions`). One
``BarnNavEnv.step_and_maybe_reset`` is the step and the restarts of the envs it ended, in one
backend call. :func:`bench_env_parts` times the parts of such a step one by one.

:func:`bench_reference` times the straightforward way to build the same task in
MJX: the robot box and the task's cylinders as MJX-native CAPSULE geoms (MJX
collides and ray-casts capsules, not cylinders), the lidar as 720 MuJoCo
rangefinder sensors, contacts from MJX's collision driver. A control step is
``substeps`` calls of ``mjx.step`` (timestep ``control_dt / substeps``; by default
the env's ``SimConfig.substeps``, so both check collisions equally often), the
rangefinders evaluated on the last one only (the others run a copy of the model with
sensors disabled). Every reference world drives the same task. Its per-control-step
function (set the body velocity from the action, ``mjx.step`` x substeps, read the
rangefinders and contacts, reward, done, auto-reset) is one
``jax.jit(jax.vmap(...))`` called from a Python loop with random actions drawn on
the device by ``jax.random``: a jitted loop without the TorchRL layer, so the
measured ratio is, if anything, in the reference's favour. Its inputs are committed
to the device before the first call, so that call is the only compile (uncommitted
first inputs would make the second call compile again, inside the timed loop).

Each benchmark runs in a fresh spawned process (:func:`run_isolated`) so compile
times and peak-memory figures of one do not leak into the other. The training
benchmark is the method's: :func:`gcl.bench.bench_train`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import multiprocessing
import sys
import time
from typing import Callable

import numpy as np


#: untimed control steps after the compiling one: the env's, and the (slow) reference's
WARMUP_STEPS, REFERENCE_WARMUP_STEPS = 5, 2


@dataclasses.dataclass
class BenchResult:
    """One benchmark's figures.

    Attributes:
        name: what was timed (``env`` or ``reference``).
        backend: ``mjx`` or ``mujoco``.
        device: the device it ran on (``cuda:0``, ``cpu`` ...).
        num_envs: worlds stepped together.
        steps: timed control steps (after the first, compiling call and ``warmup_steps``).
        setup_s: building the env/model (s).
        compile_s: the first reset + step, which traces and compiles (s).
        run_s: the timed steps (s).
        steps_per_s: env-steps per second, ``num_envs * steps / run_s``.
        peak_torch_mb: ``torch.cuda.max_memory_allocated`` (MiB), ``None`` off CUDA.
        peak_jax_mb: JAX device ``peak_bytes_in_use`` (MiB), ``None`` where JAX does not report it.
        batch: worlds per jitted call of the reference when it steps its worlds in sub-batches
            (``None``: all in one call, and for the env).
        warmup_steps: untimed control steps between the compiling call and the timed ones.
        substeps: ``mjx.step`` calls per control step of the reference (``None`` for the env).
        check_actions: whether the env checked every action against its spec (one host read per
            step; ``None`` for the reference).
    """

    name: str
    backend: str
    device: str
    num_envs: int
    steps: int
    setup_s: float
    compile_s: float
    run_s: float
    steps_per_s: float
    peak_torch_mb: float | None
    peak_jax_mb: float | None
    batch: int | None = None
    warmup_steps: int = 0
    substeps: int | None = None
    check_actions: bool | None = None


def _jax_peak_mb() -> float | None:
    try:
        import jax

        stats = jax.local_devices()[0].memory_stats()
    except Exception:  # backends without memory stats (CPU) raise or return None
        return None
    if not stats or "peak_bytes_in_use" not in stats:
        return None
    return stats["peak_bytes_in_use"] / 2**20


def _sync(device) -> None:
    """Wait for all queued torch and JAX work."""
    import torch

    if torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)
    if "jax" in __import__("sys").modules:
        import jax

        for array in jax.live_arrays():
            array.block_until_ready()


def _torch_peak_mb(device) -> float | None:
    import torch

    if torch.device(device).type != "cuda":
        return None
    return torch.cuda.max_memory_allocated(device) / 2**20


def random_actions(env):
    """A function of no arguments drawing uniform actions ``[N, 2]`` inside ``env.action_spec`` on its device.

    It reads nothing back on the host. TorchRL's ``Bounded.rand`` checks its draw against the
    bounds with two ``.any()`` reads per call: two device syncs per step on a GPU, which would
    be timed as the env's (a policy's actions cost none).
    """
    import torch

    spec = env.action_spec
    low, high = spec.space.low, spec.space.high

    def draw():
        return torch.minimum(torch.rand(spec.shape, device=low.device).mul_(high - low).add_(low), high)

    return draw


def make_stack(backend: str, num_envs: int, device, seed: int, tasks, sim: dict | None, check_actions: bool,
               stack: Callable | None = None):
    """``(env, stepped)``: a new ``BarnNavEnv`` and what a benchmark steps, ``stack(env)`` (``None``: the env)."""
    from barn_nav.env import BarnNavEnv
    from barn_nav.sim.config import SimConfig

    env = BarnNavEnv(num_envs=num_envs, backend=backend, device=device, tasks=tasks, seed=seed,
                     sim=SimConfig.from_dict(sim), check_actions=check_actions)
    return env, (env if stack is None else stack(env))


def bench_env(backend: str = "mjx", num_envs: int = 1024, steps: int = 1000, device=None, seed: int = 0,
              tasks=None, sim: dict | None = None, warmup_steps: int = WARMUP_STEPS,
              check_actions: bool = True, stack: Callable | None = None) -> BenchResult:
    """Time ``step_and_maybe_reset`` of a ``BarnNavEnv`` (or of ``stack(env)``) with random on-device actions.

    Args:
        backend: ``mjx`` or ``mujoco``.
        num_envs: worlds per env.
        steps: timed control steps.
        device: torch device (default: the backend's default).
        seed: env and action seed.
        tasks: the env's task pool (``None``: default train split).
        sim: :class:`~barn_nav.sim.config.SimConfig` settings that differ from the defaults.
        warmup_steps: untimed steps after the compiling one.
        check_actions: the env's ``check_actions`` (its one host read per step).
        stack: a function of the ``BarnNavEnv`` returning the env stack to time (an ``EnvBase`` with
            ``reset`` and ``step_and_maybe_reset``; picklable, a module-level function, for
            :func:`run_isolated`); ``None`` times the env itself.
    """
    import torch

    torch.manual_seed(seed)
    t0 = time.perf_counter()
    env, stack = make_stack(backend, num_envs, device, seed, tasks, sim, check_actions, stack)
    dev = env.device
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)
    setup_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    td = stack.reset()
    actions = random_actions(env)
    td.set("action", actions())
    _, td = stack.step_and_maybe_reset(td)  # a step is one call of one shape: compiled here, nothing compiles later
    _sync(dev)
    compile_s = time.perf_counter() - t0

    def run(n):
        nonlocal td
        t0 = time.perf_counter()
        for _ in range(n):
            td.set("action", actions())
            _, td = stack.step_and_maybe_reset(td)
        _sync(dev)
        return time.perf_counter() - t0

    run(warmup_steps)
    run_s = run(steps)
    return BenchResult("env", backend, str(dev), num_envs, steps, setup_s, compile_s, run_s,
                       num_envs * steps / run_s, _torch_peak_mb(dev), _jax_peak_mb(), warmup_steps=warmup_steps,
                       check_actions=check_actions)


@dataclasses.dataclass
class PartTiming:
    """Mean wall time of one part of an env step (see :func:`bench_env_parts`).

    Attributes:
        part: what was timed.
        ms: milliseconds per call.
        steps_per_s: ``num_envs / seconds per call`` (env-steps/s if every call were one step).
    """

    part: str
    ms: float
    steps_per_s: float


def bench_env_parts(backend: str = "mjx", num_envs: int = 1024, reps: int = 50, device=None, seed: int = 0,
                    tasks=None, sim: dict | None = None, check_actions: bool = True,
                    stack: Callable | None = None) -> list[PartTiming]:
    """Time the parts of a step of ``stack(env)`` (as :func:`bench_env`) one by one, after warm-up steps.

    Each part is called once untimed, then ``reps`` times between device syncs. For every
    backend: the stack's ``step_and_maybe_reset``, the env's, ``BarnNavEnv.step`` and the
    backend's ``step_and_reset`` and ``step``.
    For ``mjx`` also: the jitted JAX step (alone and with the restarts), and jitted alone its lidar scan, one
    footprint-collision substep and one route-distance lookup; a partial reset of 1/16 of the
    envs, by the backend and by TorchRL (``env.reset`` with ``_reset`` and their tasks), with
    the route fields cached (the steady state of a fixed task pool); the jitted small-bucket
    ``reset_rows`` with cached and with computed route fields; and the route-cache lookup.
    (The other ways to cast the lidar: ``benchmarks/lidar_variants.py``.)
    ``sim``: :class:`~barn_nav.sim.config.SimConfig` settings that differ from the defaults;
    ``check_actions``: the env's; ``stack``: as :func:`bench_env` (``None``: the env itself).
    """
    import torch
    from tensordict import TensorDict

    torch.manual_seed(seed)
    env, stack = make_stack(backend, num_envs, device, seed, tasks, sim, check_actions, stack)
    dev, sim = env.device, env.sim_backend
    td = stack.reset()
    if hasattr(sim, "warmup"):
        sim.warmup()
    actions = random_actions(env)
    for _ in range(20):
        td.set("action", actions())
        _, td = stack.step_and_maybe_reset(td)
    action = actions()
    timings: list[PartTiming] = []

    def timed(part, fn, n=reps):
        result = fn()  # noqa: F841  (kept alive so that _sync waits for it)
        _sync(dev)
        t0 = time.perf_counter()
        for _ in range(n):
            result = fn()  # noqa: F841
        _sync(dev)
        dt = (time.perf_counter() - t0) / n
        timings.append(PartTiming(part, dt * 1e3, num_envs / dt))

    def full_step():
        nonlocal td
        td.set("action", actions())
        _, td = stack.step_and_maybe_reset(td)
        return td

    rows = torch.randint(len(env.tasks), (num_envs,), device=dev)
    if stack is not env:
        timed(f"stack.step_and_maybe_reset ({type(stack).__name__})", full_step)
    timed("env.step_and_maybe_reset", lambda: env.step_and_maybe_reset(td.clone(False).set("action", action)))
    timed("env.step (no reset)", lambda: env.step(td.clone(False).set("action", action)))
    timed("backend.step_and_reset", lambda: sim.step_and_reset(action, rows))
    timed("backend.step", lambda: sim.step(action))
    if backend == "mjx":
        import jax

        from barn_nav.sim import mjx_backend as mjx_mod

        jax_action = mjx_mod.to_jax(action.contiguous())
        step = jax.jit(sim._packed_step)  # not donating its state (the backend's step does)
        timed("jitted JAX step", lambda: step(sim.state, sim.pool, jax_action))
        fused, inputs = jax.jit(sim._packed_step_and_reset), mjx_mod.to_jax(mjx_mod.pack_inputs(action, rows))
        timed("jitted JAX step + restarts on pool tasks", lambda: fused(sim.state, sim.pool, inputs))
        core, state = sim.core, sim.state
        scan, collides, occupancy = jax.jit(core.scan), jax.jit(core.collides), jax.jit(core.occupancy)
        distance = jax.jit(core.route_distance)
        # the pieces of the jitted step, each jitted alone (the step runs them fused)
        timed(f"  lidar scan (1 per step; {'lattice march, Pallas' if core.on_gpu else 'every cylinder, XLA'})",
              lambda: scan(state.pose, state.obstacles))
        words = occupancy(state.obstacles)
        timed(f"  footprint collision (1 of {core.sim.substeps} per step; near lattice cells)",
              lambda: collides(state.pose, state.obstacles, words))
        timed("  footprint collision against every cylinder", lambda: collides(state.pose, state.obstacles))
        timed("  lattice occupancy (1 per step)", lambda: occupancy(state.obstacles))
        timed("  route distance lookup (1 of 2 per step)", lambda: distance(state, state.pose, sim.pool))
        size = sim.bucket
        count = max(1, num_envs // 16)
        mask = torch.zeros(num_envs, dtype=torch.bool, device=dev)
        mask[:count] = True
        grids = env.tasks[torch.arange(num_envs, device=dev) % len(env.tasks)]
        sim.reset(torch.ones(num_envs, dtype=torch.bool, device=dev), grids)  # their route fields are cached now
        timed(f"backend.reset of {count} envs", lambda: sim.reset(mask, grids, check_tasks=False))
        given = TensorDict({"_reset": mask[:, None], "task": grids & mask[:, None, None]}, batch_size=[num_envs],
                           device=dev)
        timed(f"env.reset of {count} envs (TorchRL partial reset)", lambda: env.reset(given.clone()))
        rows = torch.full((size,), num_envs, dtype=torch.int32, device=dev)
        rows[:count] = torch.arange(count, dtype=torch.int32, device=dev)
        jrows, jgrids = mjx_mod.to_jax(rows), mjx_mod.to_jax(grids[:size].contiguous())
        if sim.route_cache is not None:
            lookup = jax.jit(mjx_mod.route_cache_lookup)
            _, slot, _ = lookup(sim.route_cache, jgrids)
            fields = sim.route_cache.fields[slot]
            timed(f"reset_rows, {size} rows, cached fields", lambda: sim._reset_rows(sim.state, jrows, jgrids, fields))
            timed(f"reset_rows, {size} rows, computed fields", lambda: sim._reset_rows(sim.state, jrows, jgrids),
                  max(1, reps // 10))
            timed(f"route cache lookup, {size} rows", lambda: lookup(sim.route_cache, jgrids))
        else:
            timed(f"reset_rows, {size} rows", lambda: sim._reset_rows(sim.state, jrows, jgrids))
    return timings


def format_parts(parts: list[PartTiming]) -> str:
    """A plain-text table of :func:`bench_env_parts`."""
    width = max(len(p.part) for p in parts)
    lines = [f"{'part':<{width}}  {'ms/call':>9}  {'envs/s':>12}", f"{'-' * width}  {'-' * 9}  {'-' * 12}"]
    lines += [f"{p.part:<{width}}  {p.ms:9.3f}  {p.steps_per_s:12,.0f}" for p in parts]
    return "\n".join(lines)


# ----------------------------------------------------------- naive MJX reference
def reference_mjcf(grid: np.ndarray, sim=None, substeps: int = 1) -> str:
    """MJCF of one task with capsule obstacles and one rangefinder per lidar beam.

    The robot is a box (the footprint, 0.30 m tall) on slide x / slide y / hinge yaw
    joints; each cylinder of the scene becomes a vertical capsule of the same radius
    and 1 m height (MJX's ray caster needs at least one material, hence
    ``obstacle``); beams are rangefinder sites at the laser mount, their z axes along
    the beam directions of ``sim``. The timestep is ``sim.control_dt / substeps``.
    """
    from barn_nav import geometry as geo
    from barn_nav.sim.config import SimConfig

    sim = sim if sim is not None else SimConfig()
    r = geo.CYLINDER_RADIUS
    half_len = geo.CYLINDER_HEIGHT / 2 - r
    obstacles = "\n".join(
        f'    <geom type="capsule" size="{r} {half_len}" pos="{x:.4f} {y:.4f} {geo.CYLINDER_HEIGHT / 2}" material="obstacle"/>'
        for x, y in geo.scene_cylinders(grid)
    )
    ox, oy, oz = sim.laser_offset
    sites, sensors = [], []
    for i, a in enumerate(sim.beam_angles()):
        sites.append(f'      <site name="beam{i}" pos="{ox} {oy} {oz}" zaxis="{math.cos(a):.6f} {math.sin(a):.6f} 0"/>')
        sensors.append(f'    <rangefinder site="beam{i}" cutoff="{sim.max_range}"/>')
    sx, sy = geo.START_XY
    return f"""<mujoco model="barn_reference">
  <option timestep="{sim.control_dt / substeps}" gravity="0 0 0" integrator="Euler"/>
  <asset>
    <material name="obstacle" rgba="0.3 0.3 0.3 1"/>
  </asset>
  <worldbody>
{obstacles}
    <body name="base" pos="{sx} {sy} 0">
      <joint name="slide_x" type="slide" axis="1 0 0"/>
      <joint name="slide_y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <geom type="box" size="{geo.ROBOT_LENGTH / 2} {geo.ROBOT_WIDTH / 2} 0.15" pos="0 0 0.18" mass="17"/>
{chr(10).join(sites)}
    </body>
  </worldbody>
  <sensor>
{chr(10).join(sensors)}
  </sensor>
</mujoco>
"""


def _reference_step_fn(model, sim, reward, substeps: int = 1):
    """The jitted, vmapped per-control-step function of the reference and its reset state.

    One control step is ``substeps`` calls of ``mjx.step`` on ``model`` (whose timestep is
    ``control_dt / substeps``), all but the last with sensors disabled; the step collides if
    any of them has a penetrating contact.
    """
    import jax
    import jax.numpy as jnp
    import mujoco
    from mujoco import mjx

    from barn_nav import geometry as geo

    mx = mjx.put_model(model)
    mx_quiet = mx
    if substeps > 1:  # the substeps before the last skip the rangefinders
        quiet = model.__copy__()
        quiet.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_SENSOR
        mx_quiet = mjx.put_model(quiet)
    goal = jnp.array(geo.GOAL_XY)
    start_dist = float(np.hypot(geo.GOAL_XY[0] - geo.START_XY[0], geo.GOAL_XY[1] - geo.START_XY[1]))
    d0 = mjx.make_data(mx)
    d0 = jax.jit(mjx.forward)(mx, d0.replace(qpos=d0.qpos.at[2].set(geo.START_YAW)))
    low = jnp.array([sim.v_min, -sim.w_max])
    high = jnp.array([sim.v_max, sim.w_max])

    def step(d, t, action):
        # qpos = (x, y) offset from the start along world axes, absolute yaw
        start = jnp.array(geo.START_XY)
        prev = jnp.linalg.norm(goal - start - d.qpos[:2])
        v, w = action[0], action[1]
        collided = jnp.zeros((), bool)
        for i in range(substeps):  # the velocity command is held over the control step
            yaw = d.qpos[2]
            d = mjx.step(mx if i == substeps - 1 else mx_quiet,
                         d.replace(qvel=jnp.stack([v * jnp.cos(yaw), v * jnp.sin(yaw), w])))
            collided = collided | jnp.any(d._impl.contact.dist < 0)
        dist = jnp.linalg.norm(goal - start - d.qpos[:2])
        lidar = jnp.where(d.sensordata < 0, sim.max_range, d.sensordata)
        success = dist < geo.GOAL_RADIUS
        t = t + 1
        done = collided | success | (t >= sim.max_steps)
        r = (reward.progress * (prev - dist) + reward.time
             + reward.collision * collided + reward.success * success)
        d = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), d0, d)
        t = jnp.where(done, 0, t)
        obs = (lidar, jnp.stack([dist, 1.0 - dist / start_dist]), r, done)
        return d, t, obs

    batched = jax.jit(jax.vmap(step))

    def rand_actions(key, n):
        return jax.random.uniform(key, (n, 2), minval=low, maxval=high)

    return batched, d0, jax.jit(rand_actions, static_argnums=1)


def bench_reference(num_envs: int = 1024, steps: int = 1000, seed: int = 0, tasks=None,
                    batch: int | None = None, warmup_steps: int = REFERENCE_WARMUP_STEPS,
                    substeps: int | None = None) -> BenchResult:
    """Time the naive MJX reference (see the module docstring) on the pool's first task.

    Args:
        num_envs: reference worlds.
        steps: timed control steps.
        seed: action seed.
        tasks: task pool (``None``: default train split); the first task is driven.
        batch: worlds per jitted call (``None``: all). With ``batch < num_envs`` every control
            step calls the same jitted step on ``ceil(num_envs / batch)`` sub-batches in turn, so
            memory stays that of ``batch`` worlds (the reference needs about 5.6 MiB per world);
            the sub-batch calls are dispatched without waiting, so a saturated GPU does the same
            work per world as one large call.
        warmup_steps: untimed control steps after the compiling one.
        substeps: ``mjx.step`` calls per control step (``None``: ``SimConfig.substeps``, the env's
            collision-check rate; 1 checks three times less often than the env).
    """
    import barn_nav.sim  # noqa: F401  (the same XLA settings as the env, before jax loads)
    import jax
    import mujoco

    from barn_nav.env import task_tensor
    from barn_nav.sim.config import RewardConfig, SimConfig

    if batch is not None and batch < 1:
        raise ValueError(f"reference batch must be at least 1, got {batch}")
    sim, reward = SimConfig(), RewardConfig()
    substeps = sim.substeps if substeps is None else int(substeps)
    if substeps < 1:
        raise ValueError(f"reference substeps must be at least 1, got {substeps}")
    t0 = time.perf_counter()
    grid = task_tensor(tasks)[0].numpy()
    model = mujoco.MjModel.from_xml_string(reference_mjcf(grid, sim, substeps))
    step, d0, rand_actions = _reference_step_fn(model, sim, reward, substeps)
    sizes = [min(batch or num_envs, num_envs - start) for start in range(0, num_envs, batch or num_envs)]
    # committed to the device like every later state, so the first call is the only compile
    device = jax.local_devices()[0]
    parts = jax.device_put([(jax.tree_util.tree_map(lambda x, n=n: jax.numpy.broadcast_to(x, (n, *x.shape)), d0),
                             jax.numpy.zeros(n, dtype=jax.numpy.int32)) for n in sizes], device)
    key = jax.device_put(jax.random.PRNGKey(seed), device)
    setup_s = time.perf_counter() - t0

    def control_step(parts, key):
        out, obs = [], None
        for (data, t), n in zip(parts, sizes):
            key, sub = jax.random.split(key)
            data, t, obs = step(data, t, rand_actions(sub, n))
            out.append((data, t))
        return out, obs, key

    t0 = time.perf_counter()
    parts, obs, key = control_step(parts, key)
    jax.block_until_ready((parts, obs))
    compile_s = time.perf_counter() - t0

    def run(n):
        nonlocal parts, obs, key
        t0 = time.perf_counter()
        for _ in range(n):
            parts, obs, key = control_step(parts, key)
        jax.block_until_ready((parts, obs))
        return time.perf_counter() - t0

    run(warmup_steps)
    run_s = run(steps)
    return BenchResult("reference", "mjx", str(device), num_envs, steps, setup_s, compile_s, run_s,
                       num_envs * steps / run_s, None, _jax_peak_mb(), sizes[0] if len(sizes) > 1 else None,
                       warmup_steps, substeps)


# ---------------------------------------------------------------- running both
def _call(name: str, kwargs: dict):
    # the child's prints (mujoco.mjx prints a line when its optional warp backend is missing) go to
    # stderr, so the parent's stdout (``--json``) stays clean
    with contextlib.redirect_stdout(sys.stderr):
        return _call_here(name, kwargs)


def _call_here(name: str, kwargs: dict):
    if name == "parts":
        return [dataclasses.asdict(p) for p in bench_env_parts(**kwargs)]
    fn = {"env": bench_env, "reference": bench_reference}[name]
    return dataclasses.asdict(fn(**kwargs))


def run_isolated(name: str, **kwargs):
    """Run benchmark ``name`` (``env`` / ``reference`` / ``parts``) in a fresh spawned process.

    Returns a :class:`BenchResult`, or for ``parts`` a list of :class:`PartTiming`.
    """
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(1) as pool:
        out = pool.apply(_call, (name, kwargs))
    if name == "parts":
        return [PartTiming(**p) for p in out]
    return BenchResult(**out)


def format_table(results: list[BenchResult]) -> str:
    """A plain-text table of benchmark results, one row each.

    The last column is the env's steps/s at the row's ``num_envs`` over the row's: how many
    times faster the env is than the reference at the same batch size (``-`` without an env row).
    """
    header = ["bench", "backend", "device", "num_envs", "steps", "env-steps/s", "compile s", "setup s",
              "torch MiB", "jax MiB", "env / this"]

    def mb(x):
        return "-" if x is None else f"{x:.0f}"

    env_rate = {r.num_envs: r.steps_per_s for r in results if r.name == "env"}
    rows = [header]
    for r in results:
        rate = f"{r.steps_per_s:,.0f}" if r.steps_per_s >= 100 else f"{r.steps_per_s:.2f}"
        ratio = f"{env_rate[r.num_envs] / r.steps_per_s:.2f}x" if r.num_envs in env_rate else "-"
        name = r.name
        if r.substeps is not None:
            name += f", {r.substeps} substep{'s' if r.substeps > 1 else ''}"
        if r.batch is not None:
            name += f" ({math.ceil(r.num_envs / r.batch)} x {r.batch})"
        if r.check_actions is False:
            name += ", no action check"
        rows.append([name, r.backend, r.device, str(r.num_envs), str(r.steps), rate, f"{r.compile_s:.2f}",
                     f"{r.setup_s:.2f}", mb(r.peak_torch_mb), mb(r.peak_jax_mb), ratio])
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    lines = ["  ".join(cell.rjust(w) for cell, w in zip(row, widths)) for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
