"""The lidar by marching each beam through the obstacle lattice: a few cells per beam, not every cylinder.

Every cylinder of a BARN world sits on one lattice of square cells (0.15 m; the field's 30 x 30
cells and the corridor below them make a 30 x 64 lattice) and its radius is at most half a cell,
so each cylinder lies inside its own cell. A beam's first hit is therefore in the first occupied
cell along the beam whose cylinder it meets: the cells a ray crosses come in order of distance
along it, and a hit inside a cell is nearer than any point of a cell crossed later. So instead of
testing each beam against all ~300 cylinders (:func:`barn_nav.sim.lidar.ray_circle_ranges`), each beam walks
its cells (Amanatides and Woo's traversal), reads one bit per cell from a bitmask of the env's
occupied cells, tests the one cylinder of each occupied cell and stops at the first hit. In a
BARN field that is tens of cells per beam.

The hit of a cell's cylinder is the smallest non-negative root of the ray-circle equation (as
:func:`barn_nav.sim.lidar.ray_circle_ranges`): a laser inside a cylinder reads its far wall, the
first cell visited. Ranges are capped at ``max_range``; a beam leaving the lattice hits nothing more.

Occupancy is one int32 word per lattice row (``y``), bit ``i`` for column ``i`` (``x``): a
lattice has at most 31 columns. The march (:func:`march`) runs as one Pallas kernel,
:func:`lattice_ranges`: a grid of ``E`` envs x ``BB`` beams per program, each program looping until
its last beam stops; on a GPU through Triton, elsewhere in Pallas' interpreter (slow: for tests).
This is the ``mjx`` backend's lidar on a GPU. (In XLA the march is one ``while`` loop over the
whole batch that runs until the batch's longest beam stops, slower than the kernel on a GPU and
than :func:`barn_nav.sim.lidar.ray_circle_ranges` on the CPU: ``benchmarks/lidar_variants.py``.)
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

#: envs and beams per program of the kernel (powers of two), and warps per program: one warp of 32 beams,
#: because a program loops until its own longest beam stops, so the fewer beams it holds the sooner it
#: ends (H100, 16384 envs: 0.87 ms per scan against 1.80 ms for 1 x 256 beams in 4 warps; docs/benchmarks.md)
BLOCK_ENVS = 1
BLOCK_BEAMS = 32
NUM_WARPS = 1
#: cells each beam advances between two checks of whether any beam of the program still marches (the
#: check is a reduction over the block; checking every 1-8 cells timed about the same)
CELLS_PER_CHECK = 4


class Lattice(NamedTuple):
    """A lattice of square cells: column ``i``, row ``j`` spans ``x0 + cell * [i, i + 1]``, ``y0 + cell * [j, j + 1]``."""

    x0: float  #: left edge (m)
    y0: float  #: bottom edge (m)
    cell: float  #: cell side (m)
    nx: int  #: columns (x), at most 31
    ny: int  #: rows (y)

    @classmethod
    def around(cls, centres, cell: float, radius: float, tol: float = 1e-4) -> "Lattice":
        """The smallest lattice of side ``cell`` whose cell centres include every centre ``[M, 2]`` (m).

        Raises ``ValueError`` when a centre is off the lattice (beyond ``tol``), a cylinder of
        ``radius`` does not fit in its cell, or the lattice needs more than 31 columns.
        """
        centres = np.asarray(centres, np.float64).reshape(-1, 2)
        if radius > cell / 2 + 1e-6:  # float32 radii round up by ~1e-9 m
            raise ValueError(f"lattice lidar: radius {radius} m does not fit a {cell} m cell")
        base = centres[0] - cell / 2
        index = np.rint((centres - base) / cell - 0.5)
        off = np.abs(base + (index + 0.5) * cell - centres).max()
        if off > tol:
            raise ValueError(f"lattice lidar: a centre is {off:.2e} m off the {cell} m lattice")
        lo, hi = index.min(axis=0), index.max(axis=0)
        x0, y0 = base + lo * cell
        nx, ny = (hi - lo + 1).astype(int)
        if nx > 31:
            raise ValueError(f"lattice lidar: {nx} columns; at most 31 fit an int32 row")
        return cls(float(x0), float(y0), float(cell), int(nx), int(ny))

    def cells(self, centres):
        """Column and row ``[..., 2]`` int32 of centres ``[..., 2]`` (m); off-lattice ones get row ``ny``."""
        ix = jnp.floor((centres[..., 0] - self.x0) / self.cell).astype(jnp.int32)
        iy = jnp.floor((centres[..., 1] - self.y0) / self.cell).astype(jnp.int32)
        outside = (ix < 0) | (ix >= self.nx) | (iy < 0) | (iy >= self.ny)
        return jnp.where(outside, 0, ix), jnp.where(outside, self.ny, iy)


def occupancy(lattice: Lattice, centres):
    """Row bitmasks ``[N, ny]`` int32 of cylinder centres ``[N, K, 2]`` (m): bit ``i`` of row ``j`` is cell ``(i, j)``.

    Centres outside the lattice (e.g. parked slots) are left out. Centres must lie in distinct
    cells (the bits are summed).
    """
    n = centres.shape[0]
    ix, iy = lattice.cells(centres)
    bits = jnp.left_shift(jnp.int32(1), ix)
    rows = jnp.broadcast_to(jnp.arange(n)[:, None], iy.shape)
    return jnp.zeros((n, lattice.ny), jnp.int32).at[rows, iy].add(bits, mode="drop")


def near_cylinders(lattice: Lattice, words, xy, reach: float):
    """Centres ``[N, W * W, 2]`` (m) of the cylinders within ``reach`` (m) of points ``xy [N, 2]`` (m), and more.

    The occupied cells of ``words [N, ny]`` (:func:`occupancy`) in the ``W x W`` window of cells
    around each point that holds every cell centre within ``reach`` of it (``W`` fixed by ``reach``
    and the cell side); the window's empty cells and those off the lattice are placed 1e6 m away.
    A collision test against these centres gives what it gives against all of them, for shapes
    within ``reach`` of the point.
    """
    h = lattice.cell
    w = int(np.floor(2 * reach / h)) + 2
    steps = jnp.arange(w, dtype=jnp.int32)
    ix = jnp.floor((xy[:, 0] - reach - lattice.x0) / h).astype(jnp.int32)[:, None] + steps  # [N, W] columns
    iy = jnp.floor((xy[:, 1] - reach - lattice.y0) / h).astype(jnp.int32)[:, None] + steps  # [N, W] rows
    row = jnp.take_along_axis(words, jnp.clip(iy, 0, lattice.ny - 1), axis=1)
    row = jnp.where((iy >= 0) & (iy < lattice.ny), row, 0)
    bit = jnp.right_shift(row[:, :, None], jnp.clip(ix, 0, 31)[:, None, :]) & 1  # [N, W rows, W columns]
    occupied = (bit == 1) & ((ix >= 0) & (ix < lattice.nx))[:, None, :]
    cx = lattice.x0 + (ix.astype(jnp.float32) + 0.5) * h
    cy = lattice.y0 + (iy.astype(jnp.float32) + 0.5) * h
    centres = jnp.stack(jnp.broadcast_arrays(cx[:, None, :], cy[:, :, None]), axis=-1)
    centres = jnp.where(occupied[..., None], centres, 1e6)
    return centres.reshape(xy.shape[0], w * w, 2)


def march(ox, oy, dx, dy, row_word, lattice: Lattice, radius: float, max_range: float, any_active,
          cells_per_check: int = CELLS_PER_CHECK):
    """First hit along rays ``o + t d`` (``t >= 0``, ``|d| = 1``), every argument ``[..]`` (same shape).

    ``row_word(iy)`` returns the occupancy word of row ``iy`` (int32, same shape, ``iy`` in range)
    for each ray's env; ``any_active(active)`` reduces a bool array to a scalar bool. Every ray
    takes ``cells_per_check`` cells per loop step, and the loop runs until no ray is active.
    Returns the ranges (m), at most ``max_range``. The kernel of :func:`lattice_ranges` runs it on
    one block of rays.
    """
    h, nx, ny = lattice.cell, lattice.nx, lattice.ny
    x1, y1 = lattice.x0 + nx * h, lattice.y0 + ny * h
    tiny = 1e-20
    dx = jnp.where(dx == 0.0, tiny, dx)  # a ray along an axis never crosses the other axis' lines
    dy = jnp.where(dy == 0.0, tiny, dy)
    inv_x, inv_y = 1.0 / dx, 1.0 / dy
    # the part of the ray inside the lattice's box (slabs)
    ax, bx = (lattice.x0 - ox) * inv_x, (x1 - ox) * inv_x
    ay, by = (lattice.y0 - oy) * inv_y, (y1 - oy) * inv_y
    t_in = jnp.maximum(jnp.maximum(jnp.minimum(ax, bx), jnp.minimum(ay, by)), 0.0)
    t_out = jnp.minimum(jnp.minimum(jnp.maximum(ax, bx), jnp.maximum(ay, by)), max_range)
    ix = jnp.clip(jnp.floor((ox + t_in * dx - lattice.x0) / h), 0, nx - 1).astype(jnp.int32)
    iy = jnp.clip(jnp.floor((oy + t_in * dy - lattice.y0) / h), 0, ny - 1).astype(jnp.int32)
    step_x = jnp.where(dx > 0, 1, -1).astype(jnp.int32)
    step_y = jnp.where(dy > 0, 1, -1).astype(jnp.int32)
    # ray parameter of the next column / row line crossed, and between two of them
    t_x = (lattice.x0 + (ix + (dx > 0)).astype(jnp.float32) * h - ox) * inv_x
    t_y = (lattice.y0 + (iy + (dy > 0)).astype(jnp.float32) * h - oy) * inv_y
    dt_x, dt_y = h * jnp.abs(inv_x), h * jnp.abs(inv_y)
    best = jnp.full(ox.shape, max_range, jnp.float32)
    active = t_in < t_out
    r2 = radius * radius

    def cell(carry):  # test the current cell's cylinder, then step into the next cell
        ix, iy, t_x, t_y, best, active = carry
        word = row_word(jnp.clip(iy, 0, ny - 1))
        occupied = (jax.lax.shift_right_logical(word, jnp.clip(ix, 0, nx - 1)) & 1) == 1
        fx = lattice.x0 + (ix.astype(jnp.float32) + 0.5) * h - ox
        fy = lattice.y0 + (iy.astype(jnp.float32) + 0.5) * h - oy
        along = fx * dx + fy * dy
        perp = fx * dy - fy * dx
        disc = r2 - perp * perp
        root = jnp.sqrt(jnp.maximum(disc, 0.0))
        t = jnp.where(along - root >= 0.0, along - root, along + root)
        hit = active & occupied & (disc >= 0.0) & (t >= 0.0)
        best = jnp.where(hit, jnp.minimum(t, best), best)
        go_x = t_x < t_y
        t_exit = jnp.minimum(t_x, t_y)
        ix = jnp.where(go_x, ix + step_x, ix)
        iy = jnp.where(go_x, iy, iy + step_y)
        t_x = jnp.where(go_x, t_x + dt_x, t_x)
        t_y = jnp.where(go_x, t_y, t_y + dt_y)
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)  # rounding may leave t_exit just short of t_out
        return ix, iy, t_x, t_y, best, active & ~hit & inside & (t_exit < t_out)

    def body(carry):
        state, count = carry
        for _ in range(cells_per_check):
            state = cell(state)
        return state, count + 1

    max_checks = -(-(nx + ny + 1) // cells_per_check)
    state, _ = jax.lax.while_loop(lambda c: any_active(c[0][-1]) & (c[1] < max_checks), body,
                                  ((ix, iy, t_x, t_y, best, active), jnp.int32(0)))
    return state[4]


def beam_directions(cos_yaw, sin_yaw, cos_a, sin_a):
    """World beam directions of lasers at headings ``(cos_yaw, sin_yaw) [E, 1]``, beams ``[1, BB]``."""
    return cos_yaw * cos_a - sin_yaw * sin_a, sin_yaw * cos_a + cos_yaw * sin_a


def _kernel(ox_ref, oy_ref, cy_ref, sy_ref, words_ref, cos_ref, sin_ref, out_ref, *, lattice, radius, max_range,
            cells_per_check):
    """One ``[E, BB]`` block: per env ``[E]`` laser pose and ``words_ref [E, ny_pad]``, per beam ``[BB]``."""
    e, bb = out_ref.shape
    ox = jnp.broadcast_to(ox_ref[...][:, None], (e, bb))
    oy = jnp.broadcast_to(oy_ref[...][:, None], (e, bb))
    dx, dy = beam_directions(cy_ref[...][:, None], sy_ref[...][:, None], cos_ref[...][None, :], sin_ref[...][None, :])
    env = jax.lax.broadcasted_iota(jnp.int32, (e, bb), 0)

    def row_word(iy):
        return words_ref[env, iy]

    def any_active(active):
        return jnp.max(active.astype(jnp.int32)) > 0

    out_ref[...] = march(ox, oy, dx, dy, row_word, lattice, radius, max_range, any_active, cells_per_check)


def _next_pow2(n: int) -> int:
    return 1 << max(0, int(n) - 1).bit_length()


@partial(jax.jit, static_argnames=("lattice", "radius", "max_range", "interpret", "block_envs", "block_beams",
                                   "num_warps", "cells_per_check"))
def lattice_ranges(origin, yaw, words, angles, *, lattice: Lattice, radius: float, max_range: float,
                   interpret: bool = False, block_envs: int = BLOCK_ENVS, block_beams: int = BLOCK_BEAMS,
                   num_warps: int = NUM_WARPS, cells_per_check: int = CELLS_PER_CHECK):
    """Lidar ranges ``[N, B]`` float32 (m) by marching the lattice, one Pallas kernel.

    Args:
        origin: ``[N, 2]`` laser positions (world, m).
        yaw: ``[N]`` laser headings (rad).
        words: ``[N, ny]`` int32 occupancy of each env (:func:`occupancy`).
        angles: ``[B]`` beam directions in the laser frame (rad, counter-clockwise).
        lattice, radius, max_range: the lattice, cylinder radius and range cap (m).
        interpret: run the kernel in Pallas' interpreter (any backend; CPU tests).
        block_envs, block_beams, num_warps: program block ``E x BB`` (powers of two) and warps.
        cells_per_check: cells each beam advances between two checks of whether any beam of the
            program still marches (the check is a reduction over the block).
    """
    from jax.experimental import pallas as pl

    n, b = origin.shape[0], angles.shape[0]
    e, bb = block_envs, block_beams
    n_pad, b_pad, ny_pad = -(-n // e) * e, -(-b // bb) * bb, _next_pow2(lattice.ny)
    per_env = [jnp.pad(a.astype(jnp.float32), (0, n_pad - n))
               for a in (origin[:, 0], origin[:, 1], jnp.cos(yaw), jnp.sin(yaw))]
    words = jnp.pad(words.astype(jnp.int32), ((0, n_pad - n), (0, ny_pad - lattice.ny)))
    beams = [jnp.pad(f(angles).astype(jnp.float32), (0, b_pad - b)) for f in (jnp.cos, jnp.sin)]
    params = {}
    if not interpret:
        from jax.experimental.pallas import triton as plgpu

        params = dict(compiler_params=plgpu.CompilerParams(num_warps=num_warps, num_stages=1))
    env_spec = pl.BlockSpec((e,), lambda i, j: (i,))
    beam_spec = pl.BlockSpec((bb,), lambda i, j: (j,))
    ranges = pl.pallas_call(
        partial(_kernel, lattice=lattice, radius=float(radius), max_range=float(max_range),
                cells_per_check=cells_per_check),
        out_shape=jax.ShapeDtypeStruct((n_pad, b_pad), jnp.float32),
        grid=(n_pad // e, b_pad // bb),
        in_specs=[env_spec] * 4 + [pl.BlockSpec((e, ny_pad), lambda i, j: (i, 0)), beam_spec, beam_spec],
        out_specs=pl.BlockSpec((e, bb), lambda i, j: (i, j)),
        interpret=interpret,
        name="lidar_lattice_march",
        **params,
    )(*per_env, words, *beams)
    return ranges[:n, :b]
