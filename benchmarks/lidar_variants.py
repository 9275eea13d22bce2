"""The other ways to cast the ``mjx`` backend's lidar, timed beside the package's own, ranges compared.

    python benchmarks/lidar_variants.py [--num-envs 64] [--steps 20] [--reps 20] [--device cpu|cuda] [--json]

The package keeps one lidar per platform (:meth:`barn_nav.sim.mjx_backend.MjxSim.scan`): on a GPU
the lattice march as one Pallas kernel, elsewhere every cylinder in XLA, in chunks of
:data:`barn_nav.sim.lidar.CHUNK`. This script holds the variants those were chosen from, and
times each of them, jitted alone, on the state of an env driven ``--steps`` random steps over the
shipped tasks' train split, beside the package's scan. Every row also gives its largest difference
from the package's ranges and the beams more than 1 mm off it (a beam that passes within ~1e-7 m
of tangent to a cylinder can hit in one float32 frame and miss in another). The variants:

- brute force in XLA (every beam against every fixed and slot cylinder): the beam-obstacle terms
  laid out ``[N, B, K]`` (reduced over the trailing axis) or ``[K, N, B]`` (over the leading
  one); one broadcast over every obstacle or a loop over chunks of 32 or 64; the slot loop
  stopping after the batch's fullest task or running over every slot; both roots of each term,
  or the near root only with a laser inside a cylinder handled apart (exact because BARN's
  cylinders never overlap);
- brute force as one Pallas kernel (:func:`brute_force_kernel_ranges`: the beams of 4 envs x 256
  beams held in registers per program, walking the cylinders one at a time; on a GPU only);
- the lattice march in XLA (:func:`lattice_march_xla`: one ``while`` loop over the whole batch);
- the package's lidar of the other platform: :meth:`~barn_nav.sim.mjx_backend.MjxSim.scan_cylinders`
  on a GPU, :meth:`~barn_nav.sim.mjx_backend.MjxSim.scan_lattice` where it compiles (a GPU) only.

Pallas kernels run compiled on a GPU only (off it Pallas interprets them, far slower), so they
are timed there only. The exit status is 1 when a variant differs from the package's lidar on
more than 1 in 10^5 beams. This folder is not part of the installed package; ``barn_nav`` must
be importable (``pip install -e .``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from barn_nav.sim import lidar, lidar_lattice
from barn_nav.sim.lidar_lattice import Lattice
from barn_nav.sim.mjx_backend import _occupied_slots  # the slot layout's: occupied slots come first

#: coordinate of padding obstacles (never hit: farther than any range)
FAR = 1.0e6
#: beams more than this far (m) from the package's range count as differing
TOLERANCE = 1e-3
#: the largest share of differing beams a variant may have (tangent rounding)
MAX_DIFFERING = 1e-5


# ------------------------------------------------------------------------------------- brute force, XLA
def _hits(lx, ly, cos_a, sin_a, radius, max_range, obstacles_first: bool, near_only: bool):
    """First hits ``[N, B]`` of laser-frame centres ``[N, K]`` (``[K, N]`` with ``obstacles_first``)."""
    if obstacles_first:  # [K, N, B] terms, reduced over the leading axis (a column reduction in XLA)
        return lidar.first_hits(jnp, lx[:, :, None], ly[:, :, None], cos_a[None, None], sin_a[None, None], radius,
                                max_range, axis=0, near_only=near_only)
    return lidar.first_hits(jnp, lx[:, None], ly[:, None], cos_a[None, :, None], sin_a[None, :, None], radius,
                            max_range, axis=-1, near_only=near_only)


def _cast(lx, ly, cos_a, sin_a, radius, max_range, chunk: int, num_valid, obstacles_first: bool, near_only: bool):
    """The broadcast (``chunk=0``) or chunked reduction over laser-frame centres ``[N, K]`` -> ``[N, B]``."""
    hits = partial(_hits, cos_a=cos_a, sin_a=sin_a, radius=radius, max_range=max_range,
                   obstacles_first=obstacles_first, near_only=near_only)
    n, k = lx.shape
    if chunk <= 0 or chunk >= k:
        return hits(lx.T, ly.T) if obstacles_first else hits(lx, ly)
    pad = (-k) % chunk
    order = (1, 2, 0) if obstacles_first else (1, 0, 2)  # [chunks, chunk, N] or [chunks, N, chunk]
    lx, ly = (jnp.pad(a, ((0, 0), (0, pad)), constant_values=FAR).reshape(n, -1, chunk).transpose(order)
              for a in (lx, ly))
    init = jnp.full((n, cos_a.shape[0]), max_range, jnp.float32)
    if num_valid is None:
        return jax.lax.scan(lambda best, xy: (jnp.minimum(best, hits(*xy)), None), init, (lx, ly))[0]
    num_chunks = jnp.minimum((jnp.asarray(num_valid, jnp.int32) + chunk - 1) // chunk, lx.shape[0])
    return jax.lax.fori_loop(0, num_chunks, lambda i, best: jnp.minimum(best, hits(lx[i], ly[i])), init)


def brute_force_xla_ranges(origin, yaw, centres, angles, radius, max_range, chunk: int = 0, num_valid=None,
                           obstacles_first: bool = False, near_only: bool = False):
    """Every beam against every circle in XLA, ``[N, B]`` ranges (m) of lasers ``origin [N, 2]``, ``yaw [N]``.

    ``centres [K, 2]`` or ``[N, K, 2]``; ``chunk`` 0: one broadcast, else a loop over chunks of that
    many centres carrying the running minimum; ``num_valid``: with ``chunk > 0``, only the first
    ``num_valid`` centres of every row can be hit (the loop stops after their chunk);
    ``obstacles_first``: the ``[K, N, B]`` layout; ``near_only``: near roots and the far wall of the
    circle a laser is inside (disjoint circles only), else both roots (any circles).
    """
    lx, ly = lidar.laser_frame(jnp, origin, yaw, centres)
    cos_a, sin_a = jnp.cos(angles), jnp.sin(angles)
    ranges = _cast(lx, ly, cos_a, sin_a, radius, max_range, chunk, num_valid, obstacles_first, near_only)
    return lidar.with_inside_walls(ranges, lx, ly, cos_a, sin_a, radius, max_range) if near_only else ranges


def scan_brute_force_xla(core, pose, obstacles, chunk: int, obstacles_first: bool, skip_parked: bool,
                         near_only: bool):
    """An :class:`~barn_nav.sim.mjx_backend.MjxSim`'s scan by :func:`brute_force_xla_ranges`: fixed, then slot cylinders."""
    s = core.scene
    origin, yaw = core.laser_pose(pose)
    cast = partial(brute_force_xla_ranges, angles=s.beam_angles, radius=s.radius, max_range=s.max_range, chunk=chunk,
                   obstacles_first=obstacles_first, near_only=near_only)
    fixed = cast(origin, yaw, s.fixed)
    slots = cast(origin, yaw, obstacles, num_valid=_occupied_slots(obstacles).max() if skip_parked else None)
    return jnp.minimum(fixed, slots)


# ------------------------------------------------------------------------------------ brute force, Pallas
#: envs and beams per program of the brute-force kernel (powers of two, as Triton requires) and warps per
#: program: 4 x 256 in 4 warps was the fastest of nine blocks on an H200 (docs/benchmarks.md)
BLOCK_ENVS, BLOCK_BEAMS, NUM_WARPS = 4, 256, 4


def _next_pow2(n: int) -> int:
    return 1 << max(0, int(n) - 1).bit_length()


def _brute_force_kernel(count_ref, lx_ref, ly_ref, cos_ref, sin_ref, out_ref, *, radius: float, max_range: float):
    """One ``[E, BB]`` block: ``count_ref [1]`` obstacles to walk, ``lx/ly_ref [K_pad, E]``, ``cos/sin_ref [BB]``.

    The beams stay in registers and the obstacles of the block's envs are walked one at a time with
    a running minimum of near roots, so no beam-obstacle term is written to memory.
    """
    ca, sa = cos_ref[...][None, :], sin_ref[...][None, :]
    r2 = radius * radius

    def body(k, best):  # one obstacle of the E envs against the BB beams
        x, y = lx_ref[k, :][:, None], ly_ref[k, :][:, None]
        along = x * ca + y * sa
        perp = x * sa - y * ca
        disc = r2 - perp * perp
        near = along - jnp.sqrt(jnp.maximum(disc, 0.0))
        return jnp.where((disc >= 0.0) & (near >= 0.0), jnp.minimum(best, near), best)

    out_ref[...] = jax.lax.fori_loop(0, count_ref[0], body, jnp.full(out_ref.shape, max_range, jnp.float32))


@partial(jax.jit, static_argnames=("radius", "max_range", "interpret", "block_envs", "block_beams", "num_warps"))
def brute_force_kernel_near_ranges(lx, ly, cos_a, sin_a, counts, *, radius: float, max_range: float,
                                   interpret: bool = False, block_envs: int = BLOCK_ENVS,
                                   block_beams: int = BLOCK_BEAMS, num_warps: int = NUM_WARPS):
    """Near-root first hit of every beam, ``[N, B]`` float32 (m, at most ``max_range``), one Pallas kernel.

    ``lx, ly [N, K]``: laser-frame centres; ``cos_a, sin_a [B]``: beam directions; ``counts [N]``:
    how many leading centres of each row count (a block of envs walks up to its largest);
    ``interpret``: Pallas' interpreter (any backend; for tests on the CPU).
    """
    from jax.experimental import pallas as pl

    n, k = lx.shape
    b = cos_a.shape[0]
    e, bb = block_envs, block_beams
    n_pad, b_pad, k_pad = -(-n // e) * e, -(-b // bb) * bb, _next_pow2(k)
    counts = jnp.minimum(counts.astype(jnp.int32), k)
    ignored = jnp.arange(k)[None, :] >= counts[:, None]

    def obstacles_first(a):  # [N, K] -> [K_pad, N_pad]: one obstacle of E envs is one contiguous load
        a = jnp.where(ignored, FAR, a.astype(jnp.float32))
        return jnp.pad(a.T, ((0, k_pad - k), (0, n_pad - n)), constant_values=FAR)

    block_counts = jnp.pad(counts, (0, n_pad - n)).reshape(-1, e).max(axis=1)  # [N_pad / E]
    beams = [jnp.pad(c.astype(jnp.float32), (0, b_pad - b)) for c in (cos_a, sin_a)]
    params = {}
    if not interpret:
        from jax.experimental.pallas import triton as plgpu

        params = dict(compiler_params=plgpu.CompilerParams(num_warps=num_warps, num_stages=1))
    ranges = pl.pallas_call(
        partial(_brute_force_kernel, radius=float(radius), max_range=float(max_range)),
        out_shape=jax.ShapeDtypeStruct((n_pad, b_pad), jnp.float32),
        grid=(n_pad // e, b_pad // bb),
        in_specs=[pl.BlockSpec((1,), lambda i, j: (i,)),
                  pl.BlockSpec((k_pad, e), lambda i, j: (0, i)),
                  pl.BlockSpec((k_pad, e), lambda i, j: (0, i)),
                  pl.BlockSpec((bb,), lambda i, j: (j,)),
                  pl.BlockSpec((bb,), lambda i, j: (j,))],
        out_specs=pl.BlockSpec((e, bb), lambda i, j: (i, j)),
        interpret=interpret,
        name="lidar_brute_force",
        **params,
    )(block_counts, obstacles_first(lx), obstacles_first(ly), *beams)
    return ranges[:n, :b]


def brute_force_kernel_ranges(origin, yaw, centres, angles, counts, radius: float, max_range: float,
                              interpret: bool = False):
    """Ranges ``[N, B]`` among disjoint circles ``centres [N, K, 2]``, the first ``counts [N]`` of each row.

    The near roots in :func:`brute_force_kernel_near_ranges`, the far wall of a circle a laser is
    inside in XLA (:func:`barn_nav.sim.lidar.with_inside_walls`).
    """
    lx, ly = lidar.laser_frame(jnp, origin, yaw, centres)
    cos_a, sin_a = jnp.cos(angles), jnp.sin(angles)
    near = brute_force_kernel_near_ranges(lx, ly, cos_a, sin_a, counts, radius=radius, max_range=max_range,
                                          interpret=interpret)
    counted = jnp.arange(lx.shape[1])[None, :] < counts[:, None]
    lx, ly = jnp.where(counted, lx, FAR), jnp.where(counted, ly, FAR)
    return lidar.with_inside_walls(near, lx, ly, cos_a, sin_a, radius, max_range)


def scan_brute_force_kernel(core, pose, obstacles, interpret: bool = False):
    """An :class:`~barn_nav.sim.mjx_backend.MjxSim`'s scan by the kernel: fixed and occupied slots in one walk."""
    s, n = core.scene, pose.shape[0]
    origin, yaw = core.laser_pose(pose)
    centres = jnp.concatenate([jnp.broadcast_to(s.fixed, (n, *s.fixed.shape)), obstacles.astype(jnp.float32)], axis=1)
    counts = s.fixed.shape[0] + _occupied_slots(obstacles)
    return brute_force_kernel_ranges(origin, yaw, centres, s.beam_angles, counts, float(s.radius), float(s.max_range),
                                     interpret=interpret)


# ------------------------------------------------------------------------------------ lattice march, XLA
@partial(jax.jit, static_argnames=("lattice", "radius", "max_range"))
def lattice_march_xla(origin, yaw, words, angles, *, lattice: Lattice, radius: float, max_range: float):
    """:func:`barn_nav.sim.lidar_lattice.lattice_ranges` in XLA: the march over the whole ``[N, B]`` batch in one loop.

    The ``while`` loop runs until the batch's longest beam stops (the kernel's programs each stop
    after their own).
    """
    n = origin.shape[0]
    ox = jnp.broadcast_to(origin[:, :1].astype(jnp.float32), (n, angles.shape[0]))
    oy = jnp.broadcast_to(origin[:, 1:].astype(jnp.float32), ox.shape)
    dx, dy = lidar_lattice.beam_directions(jnp.cos(yaw)[:, None], jnp.sin(yaw)[:, None], jnp.cos(angles)[None],
                                           jnp.sin(angles)[None])
    words = words.astype(jnp.int32)
    return lidar_lattice.march(ox, oy, dx.astype(jnp.float32), dy.astype(jnp.float32),
                               lambda iy: jnp.take_along_axis(words, iy, axis=1), lattice, radius, max_range, jnp.any)


def scan_lattice_xla(core, pose, obstacles):
    """An :class:`~barn_nav.sim.mjx_backend.MjxSim`'s scan by :func:`lattice_march_xla`."""
    s = core.scene
    origin, yaw = core.laser_pose(pose)
    return lattice_march_xla(origin, yaw, core.occupancy(obstacles), s.beam_angles, lattice=core.lattice,
                             radius=float(s.radius), max_range=float(s.max_range))


# ------------------------------------------------------------------------------------------ the variants
def brute_force_xla_settings():
    """``(chunk, obstacles_first, skip_parked, near_only)`` of every brute-force XLA variant (20)."""
    broadcast = [(0, first, False, near) for first in (False, True) for near in (False, True)]
    return broadcast + [(chunk, first, skip, near) for near in (False, True) for skip in (True, False)
                        for first in (False, True) for chunk in (32, 64)]


def variants(core) -> dict:
    """Name -> ``scan(pose, obstacles) -> [N, B]`` of every variant that runs compiled on ``core``'s device."""
    out = {}
    for chunk, first, skip, near in brute_force_xla_settings():
        layout = "[K, N, B]" if first else "[N, B, K]"
        loop = "one broadcast" if not chunk else f"chunks of {chunk}, " + ("to the fullest" if skip else "all slots")
        name = f"brute force, XLA, {layout}, {loop}, {'near root' if near else 'both roots'}"
        out[name] = partial(scan_brute_force_xla, core, chunk=chunk, obstacles_first=first, skip_parked=skip,
                            near_only=near)
    out["lattice march, XLA while loop"] = partial(scan_lattice_xla, core)
    if core.on_gpu:
        out["brute force, Pallas kernel"] = partial(scan_brute_force_kernel, core)
        out["every cylinder, XLA (the package's CPU lidar)"] = core.scan_cylinders
    return out


def _time(fn, args, reps: int) -> tuple[float, np.ndarray]:
    """Milliseconds per call of jitted ``fn(*args)`` (after a compiling call), and its result."""
    result = jax.block_until_ready(fn(*args))
    t0 = time.perf_counter()
    for _ in range(reps):
        out = fn(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - t0) / reps * 1e3, np.asarray(result)


def env_state(num_envs: int, steps: int, device: str, seed: int = 0):
    """An ``mjx`` backend on the shipped train tasks after ``steps`` uniform random actions: ``(core, pose, obstacles)``."""
    import torch

    from barn_nav.maps.dataset import default_taskset
    from barn_nav.sim.mjx_backend import MjxBackend

    backend = MjxBackend(num_envs, device=device, seed=seed)
    tasks = default_taskset()
    grids = torch.as_tensor(tasks.grids[tasks.split_indices("train")])
    backend.reset(torch.ones(num_envs, dtype=torch.bool), grids[torch.arange(num_envs) % len(grids)])
    sim = backend.core.sim
    gen = torch.Generator().manual_seed(seed)
    low, high = torch.tensor([sim.v_min, -sim.w_max]), torch.tensor([sim.v_max, sim.w_max])
    for _ in range(steps):
        backend.step(low + (high - low) * torch.rand(num_envs, 2, generator=gen))
    return backend.core, backend.state.pose, backend.state.obstacles


def compare(core, pose, obstacles, reps: int = 20, names=None) -> list[dict]:
    """Time the package's scan and each variant (all, or those ``names``) on one state; rows as dicts.

    Each row: ``variant``, ``ms`` per scan, ``max_diff`` (m) from the package's ranges, ``differing``
    beams (more than :data:`TOLERANCE` off) and ``beams``.
    """
    ms, want = _time(jax.jit(core.scan), (pose, obstacles), reps)
    own = "lattice march, Pallas kernel" if core.on_gpu else "every cylinder, XLA"
    rows = [dict(variant=f"{own} (the package's lidar here)", ms=ms, max_diff=0.0, differing=0, beams=want.size)]
    for name, fn in variants(core).items():
        if names is not None and name not in names:
            continue
        ms, got = _time(jax.jit(fn), (pose, obstacles), reps)
        diff = np.abs(got - want)
        rows.append(dict(variant=name, ms=ms, max_diff=float(diff.max()), differing=int((diff > TOLERANCE).sum()),
                         beams=want.size))
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python benchmarks/lidar_variants.py", description=__doc__.split("\n")[0])
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=20, help="random steps before the timed scans")
    parser.add_argument("--reps", type=int, default=20, help="timed calls per variant")
    parser.add_argument("--device", default=None, help="torch device of the env (default: cuda if available)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)
    if args.device is None:
        import torch

        args.device = "cuda" if torch.cuda.is_available() else "cpu"
    core, pose, obstacles = env_state(args.num_envs, args.steps, args.device, args.seed)
    rows = compare(core, pose, obstacles, args.reps)
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        print(f"lidar scans, {args.num_envs} envs x {core.sim.num_beams} beams, {jax.devices()[0].device_kind}, "
              f"{args.reps} calls each (after {args.steps} random steps)")
        width = max(len(r["variant"]) for r in rows)
        print(f"{'variant':<{width}}  {'ms/scan':>9}  {'max diff m':>10}  {'> 1 mm':>7}")
        for r in rows:
            print(f"{r['variant']:<{width}}  {r['ms']:>9.3f}  {r['max_diff']:>10.2e}  {r['differing']:>7}")
    bad = [r["variant"] for r in rows if r["differing"] > MAX_DIFFERING * r["beams"]]
    if bad:
        print(f"differ from the package's lidar: {', '.join(bad)}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
