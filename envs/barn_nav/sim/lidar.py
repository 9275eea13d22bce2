"""Planar lidar and footprint collision against vertical cylinders, exact and batched.

Every obstacle of a BARN world is a vertical cylinder standing on the floor and taller than
the laser (1 m vs 0.32 m), and every beam is horizontal, so a beam's first hit in 3D is the
first hit of the 2D ray against the cylinder's circle: the ranges are exact, not sampled.
Likewise the chassis box spans z 0.03 .. 0.30 inside every cylinder's height, so the box
touches a cylinder exactly when its footprint rectangle is closer than the radius to the
cylinder's centre.

The functions are written once against an array namespace ``xp`` (``numpy`` or
``jax.numpy``); :func:`ray_circle_ranges` and :func:`footprint_collides` are the JAX entry
points, ``*_np`` the float64 numpy twins used by tests.

Ray-circle first hit for a ray from ``o`` along unit ``u`` and a circle ``(c, r)``, with
``f = c - o``: ``b = f . u`` (along-beam), ``p = f x u`` (perpendicular offset); the ray meets
the circle iff ``|p| <= r``, at ``t = b -/+ sqrt(r^2 - p^2)``; the first hit is the smaller
root that is ``>= 0`` (a laser inside a cylinder reads its far wall, as MuJoCo's ray caster
does). Computing ``p`` directly (rather than ``|f|^2 - b^2``) keeps float32 grazing hits
accurate to well under a micrometre.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

#: coordinate used to pad obstacle chunks; a circle there is never hit
_FAR = 1.0e6


def _laser_frame(xp, origin, yaw, centres):
    """Obstacle centres in each laser's frame: ``(lx, ly)`` each ``[N, K]``."""
    if centres.ndim == 2:
        centres = centres[None]
    rx = centres[..., 0] - origin[:, None, 0]
    ry = centres[..., 1] - origin[:, None, 1]
    c, s = xp.cos(yaw)[:, None], xp.sin(yaw)[:, None]
    return c * rx + s * ry, c * ry - s * rx


def _first_hits(xp, lx, ly, cos_a, sin_a, radius, max_range, obstacles_first=False, near_only=False):
    """Nearest hit per beam -> ``[N, B]`` (<= max_range), with ``cos_a, sin_a [B]``.

    ``lx, ly`` are ``[N, K]``: the ``[N, B, K]`` terms are reduced over their trailing obstacle
    axis. With ``obstacles_first`` they are ``[K, N]``: the terms are ``[K, N, B]``, reduced over
    the leading axis (each output's running minimum walks the obstacles; on XLA GPU a column
    reduction instead of a row reduction). Both give the same numbers. ``near_only`` counts
    only entry points (the near root), i.e. ignores the circles that contain the laser.
    """
    if obstacles_first:
        lx, ly = lx[:, :, None], ly[:, :, None]
        ca, sa = cos_a[None, None, :], sin_a[None, None, :]
    else:
        lx, ly = lx[:, None, :], ly[:, None, :]
        ca, sa = cos_a[None, :, None], sin_a[None, :, None]
    along = lx * ca + ly * sa
    perp = lx * sa - ly * ca
    disc = radius * radius - perp * perp
    root = xp.sqrt(xp.maximum(disc, 0.0))
    near = along - root
    t = near if near_only else xp.where(near >= 0, near, along + root)
    t = xp.where((disc >= 0) & (t >= 0), t, max_range)
    return xp.minimum(t.min(axis=0 if obstacles_first else -1), max_range)


def ray_circle_ranges_np(origin, yaw, centres, angles, radius, max_range):
    """Numpy float64 twin of :func:`ray_circle_ranges` (same arguments and result)."""
    origin, yaw, centres, angles = (np.asarray(a, np.float64) for a in (origin, yaw, centres, angles))
    lx, ly = _laser_frame(np, origin, yaw, centres)
    return _first_hits(np, lx, ly, np.cos(angles), np.sin(angles), radius, max_range)


@partial(jax.jit, static_argnames=("chunk", "obstacles_first", "disjoint"))
def ray_circle_ranges(origin, yaw, centres, angles, radius, max_range, chunk: int = 0, num_valid=None,
                      obstacles_first: bool = False, disjoint: bool = False):
    """Exact 2D lidar: range of each beam to the first circle it hits.

    Args:
        origin: ``[N, 2]`` laser positions (world, m).
        yaw: ``[N]`` laser headings (rad).
        centres: ``[K, 2]`` (shared) or ``[N, K, 2]`` (per environment) circle centres (m).
        angles: ``[B]`` beam directions in the laser frame (rad, counter-clockwise).
        radius: circle radius (m).
        max_range: range of a beam that hits nothing, and the cap of every range (m).
        chunk: 0 -> one broadcast over all ``K`` (XLA fuses the ``[N, B, K]`` terms into the
            min-reduction); ``k > 0`` -> ``lax.scan`` over obstacle chunks of ``k`` carrying the
            running minimum (``[N, B, k]`` live at a time).
        num_valid: with ``chunk > 0``, optional int scalar (may be traced): only the first
            ``num_valid`` centres of every row can be hit (the rest are parked far away), so
            chunks past it are skipped (a ``while`` loop with a data-dependent trip count).
        obstacles_first: lay the beam-obstacle terms out as ``[K, N, B]`` and reduce over the
            leading axis instead of ``[N, B, K]`` over the trailing one (same ranges; which is
            faster depends on the device: ``gcl bench parts`` times both).
        disjoint: the circles do not overlap (BARN's cylinders: centres at least ``2 * radius``
            apart), so a laser inside one reads that one's far wall on every beam and no other
            circle; the terms then skip the far root (same ranges, fewer operations).

    Returns:
        ``[N, B]`` ranges (m), dtype of ``origin``.
    """
    lx, ly = _laser_frame(jnp, origin, yaw, centres)
    cos_a, sin_a = jnp.cos(angles), jnp.sin(angles)
    if disjoint:
        near = _cast(lx, ly, cos_a, sin_a, radius, max_range, chunk, num_valid, obstacles_first, True, origin.dtype)
        return _with_inside_walls(near, lx, ly, cos_a, sin_a, radius, max_range)
    return _cast(lx, ly, cos_a, sin_a, radius, max_range, chunk, num_valid, obstacles_first, False,
                 origin.dtype)


def _with_inside_walls(near, lx, ly, cos_a, sin_a, radius, max_range, counted=None):
    """Near-root ranges ``near [N, B]`` with the far wall of the circle a laser is inside, if any.

    For disjoint circles (see :func:`ray_circle_ranges`' ``disjoint``), ``lx, ly [N, K]``;
    ``counted [N, K]`` bool, optional: only those circles count.
    """
    inside = lx * lx + ly * ly < radius * radius  # [N, K]: at most one per laser
    if counted is not None:
        inside = inside & counted
    first = jnp.argmax(inside, axis=1)
    rows = jnp.arange(lx.shape[0])
    wall = _first_hits(jnp, lx[rows, first][:, None], ly[rows, first][:, None], cos_a, sin_a, radius, max_range)
    return jnp.where(inside.any(axis=1)[:, None], wall, near)


@partial(jax.jit, static_argnames=("radius", "max_range", "interpret"))
def ray_circle_ranges_kernel(origin, yaw, centres, angles, counts, radius: float, max_range: float,
                             interpret: bool = False):
    """:func:`ray_circle_ranges` with ``disjoint=True``, the beam-obstacle terms in one Pallas kernel.

    Args:
        origin, yaw, angles, radius, max_range: as :func:`ray_circle_ranges`.
        centres: ``[N, K, 2]`` disjoint circle centres per environment (m).
        counts: ``[N]`` int, how many leading centres of each row are cast against (the rest,
            e.g. parked slots, are ignored).
        interpret: run the kernel in Pallas' interpreter (CPU tests; slow).

    Returns:
        ``[N, B]`` ranges (m), float32. See :mod:`barn_nav.sim.lidar_kernel`.
    """
    from barn_nav.sim.lidar_kernel import near_ranges

    lx, ly = _laser_frame(jnp, origin, yaw, centres)
    cos_a, sin_a = jnp.cos(angles), jnp.sin(angles)
    near = near_ranges(lx, ly, cos_a, sin_a, counts, radius=radius, max_range=max_range, interpret=interpret)
    counted = jnp.arange(lx.shape[1])[None, :] < counts[:, None]
    return _with_inside_walls(near, lx, ly, cos_a, sin_a, radius, max_range, counted).astype(jnp.float32)


def _cast(lx, ly, cos_a, sin_a, radius, max_range, chunk, num_valid, obstacles_first, near_only, dtype):
    """The chunked or broadcast reduction of :func:`ray_circle_ranges` over laser-frame centres ``[N, K]``."""
    hits = partial(_first_hits, jnp, cos_a=cos_a, sin_a=sin_a, radius=radius, max_range=max_range,
                   obstacles_first=obstacles_first, near_only=near_only)
    n, k = lx.shape
    if chunk <= 0 or chunk >= k:
        return hits(lx.T, ly.T) if obstacles_first else hits(lx, ly)
    pad = (-k) % chunk
    lx = jnp.pad(lx, ((0, 0), (0, pad)), constant_values=_FAR)
    ly = jnp.pad(ly, ((0, 0), (0, pad)), constant_values=_FAR)
    # [chunks, chunk, N] (obstacles first) or [chunks, N, chunk]
    order = (1, 2, 0) if obstacles_first else (1, 0, 2)
    lx = lx.reshape(n, -1, chunk).transpose(order)
    ly = ly.reshape(n, -1, chunk).transpose(order)

    init = jnp.full((n, cos_a.shape[0]), max_range, dtype=dtype)
    if num_valid is None:
        def body(best, xy):
            return jnp.minimum(best, hits(xy[0], xy[1])), None

        return jax.lax.scan(body, init, (lx, ly))[0]

    def chunk_body(i, best):
        return jnp.minimum(best, hits(lx[i], ly[i]))

    num_chunks = jnp.minimum((jnp.asarray(num_valid, jnp.int32) + chunk - 1) // chunk, lx.shape[0])
    return jax.lax.fori_loop(0, num_chunks, chunk_body, init)


def _footprint(xp, pose, centres, half_extents, radius):
    lx, ly = _laser_frame(xp, pose[:, :2], pose[:, 2], centres)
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
