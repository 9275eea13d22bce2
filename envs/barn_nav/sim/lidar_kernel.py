"""The near-root ray-circle first hit as one Pallas kernel (GPU; an interpreter elsewhere).

The XLA ray caster of :mod:`barn_nav.sim.lidar` fuses the ``[N, B, K]`` beam-obstacle terms into
a min-reduction, and XLA's reduction code runs well below the GPU's arithmetic rate. This kernel
computes the same terms with the beams of a block of envs held in registers, walking the
obstacles of those envs one at a time and keeping a running minimum, so each term is a handful
of fused multiply-adds and one square root, and no term is ever written to memory.

Same numbers as :func:`barn_nav.sim.lidar.ray_circle_ranges` with ``disjoint=True`` before its
"laser inside a cylinder" fix-up (near roots only): the first entry point ``t = along - sqrt(r^2
- perp^2) >= 0`` of each beam over the circles that it meets, capped at ``max_range``.

Layout: a grid of ``(N / E) x (B_pad / BB)`` programs, each writing an ``[E, BB]`` block of
ranges; the laser-frame centres go in obstacles first (``[K_pad, N]``) so that one obstacle of
``E`` envs is one contiguous load. Each block of envs stops after its own fullest env
(``counts``): obstacles are laid out with the ones that can be hit first.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

#: coordinate of padding obstacles (never hit: farther than any range)
FAR = 1.0e6
#: envs per program (``E``) and beams per program (``BB``); powers of two, as Triton requires. Timed on
#: an H200 (``docs/benchmarks.md``, tenth session): 4 x 256 was the fastest of nine blocks at 4096 and
#: 16384 envs (0.86 and 3.07 ms per scan; 16 x 128: 0.97 and 3.45 ms)
BLOCK_ENVS = 4
BLOCK_BEAMS = 256
#: warps of 32 threads per program
NUM_WARPS = 4


def _next_pow2(n: int) -> int:
    return 1 << max(0, int(n) - 1).bit_length()


def _kernel(count_ref, lx_ref, ly_ref, cos_ref, sin_ref, out_ref, *, radius: float, max_range: float):
    """One ``[E, BB]`` block: ``count_ref [1]`` obstacles to walk, ``lx/ly_ref [K_pad, E]``, ``cos/sin_ref [BB]``."""
    ca, sa = cos_ref[...][None, :], sin_ref[...][None, :]
    r2 = radius * radius

    def body(k, best):  # one obstacle of the E envs against the BB beams
        x, y = lx_ref[k, :][:, None], ly_ref[k, :][:, None]
        along = x * ca + y * sa
        perp = x * sa - y * ca
        disc = r2 - perp * perp
        near = along - jnp.sqrt(jnp.maximum(disc, 0.0))
        return jnp.where((disc >= 0.0) & (near >= 0.0), jnp.minimum(best, near), best)

    init = jnp.full(out_ref.shape, max_range, jnp.float32)
    out_ref[...] = jax.lax.fori_loop(0, count_ref[0], body, init)


@partial(jax.jit, static_argnames=("radius", "max_range", "interpret", "block_envs", "block_beams", "num_warps"))
def near_ranges(lx, ly, cos_a, sin_a, counts, *, radius: float, max_range: float, interpret: bool = False,
                block_envs: int = BLOCK_ENVS, block_beams: int = BLOCK_BEAMS, num_warps: int = NUM_WARPS):
    """Near-root first hit of every beam, ``[N, B]`` float32 (m, at most ``max_range``).

    Args:
        lx, ly: ``[N, K]`` circle centres in each laser's frame (m, x along the heading).
        cos_a, sin_a: ``[B]`` beam directions in the laser frame.
        counts: ``[N]`` int, how many leading centres of each row count (the rest are ignored,
            e.g. parked slots); a block of envs walks up to its largest count.
        radius, max_range: circle radius and range cap (m).
        interpret: run the kernel in Pallas' interpreter (any backend; for tests on the CPU).
        block_envs, block_beams: program block ``E x BB`` (powers of two).
        num_warps: warps per program (Triton).
    """
    from jax.experimental import pallas as pl

    n, k = lx.shape
    b = cos_a.shape[0]
    e, bb = block_envs, block_beams
    n_pad, b_pad, k_pad = -(-n // e) * e, -(-b // bb) * bb, _next_pow2(k)

    counts = jnp.minimum(counts.astype(jnp.int32), k)
    ignored = jnp.arange(k)[None, :] >= counts[:, None]

    def obstacles_first(a):  # [N, K] -> [K_pad, N_pad]; ignored centres and padding are never hit
        a = jnp.where(ignored, FAR, a.astype(jnp.float32))
        return jnp.pad(a.T, ((0, k_pad - k), (0, n_pad - n)), constant_values=FAR)

    counts = jnp.pad(counts, (0, n_pad - n))
    block_counts = counts.reshape(-1, e).max(axis=1)  # [N_pad / E]
    beams = [jnp.pad(c.astype(jnp.float32), (0, b_pad - b)) for c in (cos_a, sin_a)]
    params = {}
    if not interpret:
        from jax.experimental.pallas import triton as plgpu

        params = dict(compiler_params=plgpu.CompilerParams(num_warps=num_warps, num_stages=1))
    ranges = pl.pallas_call(
        partial(_kernel, radius=float(radius), max_range=float(max_range)),
        out_shape=jax.ShapeDtypeStruct((n_pad, b_pad), jnp.float32),
        grid=(n_pad // e, b_pad // bb),
        in_specs=[
            pl.BlockSpec((1,), lambda i, j: (i,)),
            pl.BlockSpec((k_pad, e), lambda i, j: (0, i)),
            pl.BlockSpec((k_pad, e), lambda i, j: (0, i)),
            pl.BlockSpec((bb,), lambda i, j: (j,)),
            pl.BlockSpec((bb,), lambda i, j: (j,)),
        ],
        out_specs=pl.BlockSpec((e, bb), lambda i, j: (i, j)),
        interpret=interpret,
        name="lidar_near_ranges",
        **params,
    )(block_counts, obstacles_first(lx), obstacles_first(ly), *beams)
    return ranges[:n, :b]

