"""Planar lidar and footprint collision against vertical cylinders, exact and batched.

Every obstacle of a BARN world is a vertical cylinder standing on the floor and taller than
the laser (1 m vs 0.32 m), and every beam is horizontal, so a beam's first hit in 3D is the
first hit of the 2D ray against the cylinder's circle: the ranges are exact, not sampled.
Likewise the chassis box spans z 0.03 .. 0.30 inside every cylinder's height, so the box
touches a cylinder exactly when its footprint rectangle is closer than the radius to the
cylinder's centre.

The functions are written once against an array namespace ``xp`` (``numpy`` or
``jax.numpy``). :func:`ray_circle_ranges` is the ``mjx`` backend's lidar off the GPU (on a GPU it
marches the obstacle lattice instead, :mod:`barn_nav.sim.lidar_lattice`) and
:func:`footprint_collides` its collision test; the ``*_np`` float64 numpy twins are the
reference that tests check every lidar against. Other ways to cast the same beams (layouts,
chunk sizes, a Pallas kernel) are timed by ``benchmarks/lidar_variants.py``, outside the package.

Ray-circle first hit for a ray from ``o`` along unit ``u`` and a circle ``(c, r)``, with
``f = c - o``: ``b = f . u`` (along-beam), ``p = f x u`` (perpendicular offset); the ray meets
the circle iff ``|p| <= r``, at ``t = b -/+ sqrt(r^2 - p^2)``; the first hit is the smaller
root that is ``>= 0`` (a laser inside a cylinder reads its far wall, as MuJoCo's ray caster
does). Computing ``p`` directly (rather than ``|f|^2 - b^2``) keeps float32 grazing hits
accurate to well under a micrometre.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

#: circles per step of :func:`ray_circle_ranges`' loop (``[N, B, CHUNK]`` terms live at a time): on the CPU at
#: 64 envs, 7-10 ms per scan against 8-12 ms for chunks of 64 and ~100 ms for one broadcast over every circle
#: (``benchmarks/lidar_variants.py``)
CHUNK = 32
#: coordinate used to pad obstacle chunks; a circle there is never hit
_FAR = 1.0e6


def laser_frame(xp, origin, yaw, centres):
    """Obstacle centres ``[K, 2]`` or ``[N, K, 2]`` in each laser's frame: ``(lx, ly)`` each ``[N, K]``."""
    if centres.ndim == 2:
        centres = centres[None]
    rx = centres[..., 0] - origin[:, None, 0]
    ry = centres[..., 1] - origin[:, None, 1]
    c, s = xp.cos(yaw)[:, None], xp.sin(yaw)[:, None]
    return c * rx + s * ry, c * ry - s * rx


def first_hits(xp, x, y, cos_a, sin_a, radius, max_range, axis: int = -1, near_only: bool = False):
    """Nearest hit per beam of circles at laser-frame ``(x, y)``, reduced over the obstacle ``axis`` (m, <= max_range).

    ``x, y`` and ``cos_a, sin_a`` broadcast against each other to the beam-obstacle terms, e.g.
    ``[N, 1, K]`` and ``[1, B, 1]`` to ``[N, B, K]`` reduced over ``axis=-1`` -> ``[N, B]``.
    ``near_only`` counts only entry points (the near root), i.e. ignores the circles that contain
    the laser (exact for disjoint circles with :func:`with_inside_walls`).
    """
    along = x * cos_a + y * sin_a
    perp = x * sin_a - y * cos_a
    disc = radius * radius - perp * perp
    root = xp.sqrt(xp.maximum(disc, 0.0))
    near = along - root
    t = near if near_only else xp.where(near >= 0, near, along + root)
    t = xp.where((disc >= 0) & (t >= 0), t, max_range)
    return xp.minimum(t.min(axis=axis), max_range)


def _beam_hits(xp, lx, ly, cos_a, sin_a, radius, max_range, near_only=False):
    """:func:`first_hits` of centres ``lx, ly [N, K]`` and beams ``cos_a, sin_a [B]`` -> ``[N, B]``."""
    return first_hits(xp, lx[:, None, :], ly[:, None, :], cos_a[None, :, None], sin_a[None, :, None], radius,
                      max_range, near_only=near_only)


def ray_circle_ranges_np(origin, yaw, centres, angles, radius, max_range):
    """Numpy float64 reference of :func:`ray_circle_ranges` (same arguments and result; any circles).

    Every beam against every circle in one broadcast, both roots: a laser inside a circle reads
    its far wall.
    """
    origin, yaw, centres, angles = (np.asarray(a, np.float64) for a in (origin, yaw, centres, angles))
    lx, ly = laser_frame(np, origin, yaw, centres)
    return _beam_hits(np, lx, ly, np.cos(angles), np.sin(angles), radius, max_range)


@jax.jit
def ray_circle_ranges(origin, yaw, centres, angles, radius, max_range, num_valid=None):
    """Exact 2D lidar among disjoint circles: range of each beam to the first circle it hits.

    Every beam is tested against every circle, :data:`CHUNK` circles per step of a loop that
    carries the running minimum. The circles must not overlap (BARN's cylinders: centres at
    least ``2 * radius`` apart), so a laser inside one reads that one's far wall on every beam
    and no other circle: the terms count only near roots, and that circle is handled apart.

    Args:
        origin: ``[N, 2]`` laser positions (world, m).
        yaw: ``[N]`` laser headings (rad).
        centres: ``[K, 2]`` (shared) or ``[N, K, 2]`` (per environment) circle centres (m).
        angles: ``[B]`` beam directions in the laser frame (rad, counter-clockwise).
        radius: circle radius (m).
        max_range: range of a beam that hits nothing, and the cap of every range (m).
        num_valid: optional int scalar (may be traced): only the first ``num_valid`` centres of
            every row can be hit (the rest are parked far away), so the loop stops after the
            chunk that holds it (a ``while`` loop with a data-dependent trip count).

    Returns:
        ``[N, B]`` ranges (m), dtype of ``origin``.
    """
    lx, ly = laser_frame(jnp, origin, yaw, centres)
    cos_a, sin_a = jnp.cos(angles), jnp.sin(angles)
    near = _chunked_near_hits(lx, ly, cos_a, sin_a, radius, max_range, num_valid, origin.dtype)
    return with_inside_walls(near, lx, ly, cos_a, sin_a, radius, max_range)


def with_inside_walls(near, lx, ly, cos_a, sin_a, radius, max_range):
    """Near-root ranges ``near [N, B]`` with the far wall of the circle a laser is inside, if any.

    For disjoint circles at laser-frame ``lx, ly [N, K]`` (see :func:`ray_circle_ranges`): a laser
    is inside at most one, and reads its far wall on every beam.
    """
    inside = lx * lx + ly * ly < radius * radius  # [N, K]: at most one per laser
    first = jnp.argmax(inside, axis=1)
    rows = jnp.arange(lx.shape[0])
    wall = _beam_hits(jnp, lx[rows, first][:, None], ly[rows, first][:, None], cos_a, sin_a, radius, max_range)
    return jnp.where(inside.any(axis=1)[:, None], wall, near)


def _chunked_near_hits(lx, ly, cos_a, sin_a, radius, max_range, num_valid, dtype):
    """Near-root first hits ``[N, B]`` of laser-frame centres ``[N, K]``, :data:`CHUNK` centres per loop step."""
    n, k = lx.shape
    pad = (-k) % CHUNK
    # [chunks, N, CHUNK]: padding centres are never hit
    lx, ly = (jnp.pad(a, ((0, 0), (0, pad)), constant_values=_FAR).reshape(n, -1, CHUNK).transpose(1, 0, 2)
              for a in (lx, ly))

    def hits(x, y):
        return _beam_hits(jnp, x, y, cos_a, sin_a, radius, max_range, near_only=True)

    init = jnp.full((n, cos_a.shape[0]), max_range, dtype=dtype)
    if num_valid is None:
        return jax.lax.scan(lambda best, xy: (jnp.minimum(best, hits(*xy)), None), init, (lx, ly))[0]
    num_chunks = jnp.minimum((jnp.asarray(num_valid, jnp.int32) + CHUNK - 1) // CHUNK, lx.shape[0])
    return jax.lax.fori_loop(0, num_chunks, lambda i, best: jnp.minimum(best, hits(lx[i], ly[i])), init)


def _footprint(xp, pose, centres, half_extents, radius):
    lx, ly = laser_frame(xp, pose[:, :2], pose[:, 2], centres)
    dx = xp.maximum(xp.abs(lx) - half_extents[0], 0.0)
    dy = xp.maximum(xp.abs(ly) - half_extents[1], 0.0)
    return (dx * dx + dy * dy < radius * radius).any(axis=-1)


def footprint_collides_np(pose, centres, half_extents, radius):
    """Numpy float64 twin of :func:`footprint_collides`."""
    pose, centres = np.asarray(pose, np.float64), np.asarray(centres, np.float64)
    return _footprint(np, pose, centres, np.asarray(half_extents, np.float64), radius)


def footprint_collides(pose, centres, half_extents, radius):
    """Whether each footprint rectangle overlaps any circle.

    Args:
        pose: ``[N, 3]`` rectangle centre (x, y) and heading (rad), world frame.
        centres: ``[K, 2]`` or ``[N, K, 2]`` circle centres (m).
        half_extents: ``[2]`` half length (along the heading) and half width (m).
        radius: circle radius (m).

    Returns:
        ``[N]`` bool, true where the rectangle-to-centre distance is below ``radius``.
    """
    return _footprint(jnp, pose, centres, half_extents, radius)
