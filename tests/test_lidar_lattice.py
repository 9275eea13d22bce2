"""The lattice-marching lidar (the GPU's; its Pallas kernel in Pallas' interpreter here) against the exact ranges,
and the collision test against the lattice cells around the footprint."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from barn_nav import geometry as G
from barn_nav import mjcf
from barn_nav.maps.dataset import default_taskset
from barn_nav.sim import lidar
from barn_nav.sim.config import RewardConfig, SimConfig
from barn_nav.sim.lidar_lattice import Lattice, lattice_ranges, occupancy
from barn_nav.sim.mjx_backend import MjxSim

SCENE = Lattice(x0=-4.5, y0=0.0, cell=0.15, nx=30, ny=64)
R, MAX_RANGE = G.CYLINDER_RADIUS, 10.0


def f32(a):
    return jnp.asarray(a, jnp.float32)


def scene_centres(grids):
    """Fixed + slot centres ``[N, 156 + 340, 2]`` of tasks, as the mjx backend holds them."""
    fixed = mjcf.slot_scene_fixed()
    slots = mjcf.slot_positions(grids, 340)
    return np.concatenate([np.broadcast_to(fixed, (len(grids), *fixed.shape)), slots], axis=1)


def lasers(n, seed):
    """Laser poses across the corridor, the field and around it; some on special spots."""
    rng = np.random.default_rng(seed)
    origin = np.stack([rng.uniform(-5.0, 0.5, n), rng.uniform(-0.5, 14.0, n)], axis=-1)
    origin[1] = (-2.25, 3.12)  # the start: on a column line of the lattice
    origin[2] = (-5.5, 12.0)  # outside the lattice, beams pointing away and across it
    yaw = rng.uniform(-np.pi, np.pi, n)
    yaw[2] = -1.1  # facing the field
    return origin, yaw


def grazing(origin, yaw, angle, centres, tol=1e-5):
    """Whether the beam passes within ``tol`` of tangent to some cylinder (float32 may then disagree)."""
    heading = yaw + angle
    rel = centres - origin
    perp = rel[:, 0] * np.sin(heading) - rel[:, 1] * np.cos(heading)
    return bool((np.abs(np.abs(perp) - R) < tol).any())


def test_the_slot_scene_lattice_and_bad_lattices():
    centres = np.concatenate([mjcf.slot_scene_fixed(), mjcf.interior_cell_centres()])
    assert Lattice.around(centres, G.CELL, R) == SCENE
    with pytest.raises(ValueError, match="off the"):
        Lattice.around(np.concatenate([centres, [[-2.0, 3.0]]]), G.CELL, R)
    with pytest.raises(ValueError, match="does not fit"):
        Lattice.around(centres, G.CELL, 0.1)
    with pytest.raises(ValueError, match="at most 31"):
        Lattice.around([[0.075, 0.075], [0.075 + 0.15 * 31, 0.075]], G.CELL, R)


def test_occupancy_sets_one_bit_per_cylinder_in_the_lattice():
    grids = default_taskset().grids[:3]
    centres = f32(scene_centres(grids))
    words = np.asarray(occupancy(SCENE, centres)).view(np.uint32)
    bits = np.unpackbits(words.view(np.uint8), bitorder="little").reshape(3, 64, 32)
    assert (bits[:, :, 30:] == 0).all()
    # the field rows of the lattice are the tasks' grids: column i (x) of row 34 + c (y) is grid[i, c]
    np.testing.assert_array_equal(bits[:, 34:, :30], grids.transpose(0, 2, 1))
    assert bits.sum() == 3 * 156 + grids[:, mjcf.INTERIOR_ROWS].sum()  # parked slots left out


@pytest.fixture(scope="module")
def core():
    """The ``MjxSim`` of the default scene on the CPU (its lidar: every cylinder in XLA; the kernel runs interpreted)."""
    return MjxSim(SimConfig(), RewardConfig(), mujoco.MjModel.from_xml_string(mjcf.compile_slot_scene()))


def assert_exact_but_at_tangents(got, exact, origin, yaw, angles, centres, most: int):
    """``got`` within 0.1 mm of ``exact`` except on at most ``most`` beams, each within 1e-5 m of a tangent."""
    off = np.abs(got - exact) > 1e-4
    for i, j in np.argwhere(off):
        assert grazing(origin[i], yaw[i], angles[j], centres[i]), (i, j, got[i, j], exact[i, j])
    assert off.sum() <= most


def test_the_kernel_gives_the_exact_ranges_but_at_tangents():
    """Pallas' interpreter; 48 envs and 301 beams (a partial block of beams), and another block shape."""
    grids = default_taskset().grids[:48]
    centres = scene_centres(grids)
    origin, yaw = lasers(len(grids), 0)
    origin[0] = centres[0, 200] + (0.02, -0.03)  # inside a cylinder: its far wall on every beam
    angles = np.linspace(-3 * np.pi / 4, 3 * np.pi / 4, 301)
    exact = lidar.ray_circle_ranges_np(origin, yaw, centres, angles, R, MAX_RANGE)
    args = (f32(origin), f32(yaw), occupancy(SCENE, f32(centres)), f32(angles))
    got = np.asarray(lattice_ranges(*args, lattice=SCENE, radius=R, max_range=MAX_RANGE, interpret=True))
    assert_exact_but_at_tangents(got, exact, origin, yaw, angles, centres, most=3)
    assert (exact[0] < 2 * R + 1e-6).all()
    assert (exact[2] < MAX_RANGE).any() and (exact[2] == MAX_RANGE).any()
    assert 0.3 < (exact < MAX_RANGE).mean() < 0.95
    # 2 envs x 64 beams per program, checking every 3 cells, and a short range that caps beams in the middle
    # of the lattice: the same ranges, capped
    short = lattice_ranges(*args, lattice=SCENE, radius=R, max_range=1.0, interpret=True, block_envs=2,
                           block_beams=64, cells_per_check=3)
    np.testing.assert_allclose(np.asarray(short), np.minimum(got, 1.0), atol=2e-6, rtol=0)  # fused differently


def test_the_lattice_scan_reads_what_the_cpu_lidar_reads(core):
    """``MjxSim.scan_lattice`` (the GPU's lidar) against ``MjxSim.scan`` here (every cylinder, XLA) on 16 default
    tasks, lasers across the corridor, the field and around them; with and without the step's occupancy words."""
    assert not core.on_gpu
    grids = default_taskset().grids[:16]
    obstacles = core.slots_from_grids(jnp.asarray(grids))
    origin, yaw = lasers(len(grids), 1)
    offset = np.asarray(core.scene.laser_xy, np.float64)  # the robot pose whose laser is at (origin, yaw)
    xy = origin - np.stack([np.cos(yaw) * offset[0] - np.sin(yaw) * offset[1],
                            np.sin(yaw) * offset[0] + np.cos(yaw) * offset[1]], -1)
    pose = f32(np.concatenate([xy, yaw[:, None]], -1))
    want = np.asarray(jax.jit(core.scan)(pose, obstacles))
    got = np.asarray(jax.jit(core.scan_lattice)(pose, obstacles))
    angles = np.asarray(core.scene.beam_angles, np.float64)
    assert_exact_but_at_tangents(got, want, origin, yaw, angles, scene_centres(grids), most=3)
    words = jax.jit(core.occupancy)(obstacles)
    np.testing.assert_array_equal(np.asarray(jax.jit(core.scan_lattice)(pose, obstacles, words)), got)
    assert 0.3 < (want < MAX_RANGE).mean() < 0.95


def test_the_kernel_lowers_to_one_triton_call_for_cuda():
    from jax import export

    def scan(origin, yaw, words, angles):
        return lattice_ranges(origin, yaw, words, angles, lattice=SCENE, radius=R, max_range=MAX_RANGE)

    shapes = [jax.ShapeDtypeStruct(s, d) for s, d in
              (((64, 2), jnp.float32), ((64,), jnp.float32), ((64, 64), jnp.int32), ((720,), jnp.float32))]
    triton = export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")
    module = export.export(jax.jit(scan), platforms=["cuda"], disabled_checks=[triton])(*shapes).mlir_module()
    assert module.count("xla.gpu.triton") == 1


def test_collision_against_the_near_cells_equals_the_test_against_every_cylinder(core):
    """The footprint against the 7 x 7 cells around it gives what it gives against all ~500 cylinders.

    Footprints scattered over the corridor, the field and beyond it on 32 default tasks, and footprints
    placed just outside and just inside a cylinder of their task (within 2 mm of touching).
    """
    grids = default_taskset().grids[:32]
    obstacles = core.slots_from_grids(jnp.asarray(grids))
    rng = np.random.default_rng(0)
    n = len(grids)
    poses = []
    for k in range(40):  # scattered
        poses.append(np.stack([rng.uniform(-5.0, 0.5, n), rng.uniform(-0.5, 14.0, n), rng.uniform(-np.pi, np.pi, n)], -1))
    centres = np.asarray(obstacles)
    for k in range(40):  # at a cylinder: the footprint's edge within 2 mm of it, either side
        pick = centres[np.arange(n), rng.integers(0, (grids[:, 1:29].reshape(n, -1).sum(1)).clip(1))]
        yaw = rng.uniform(-np.pi, np.pi, n)
        side = rng.choice([-1.0, 1.0], n)
        gap = float(np.asarray(core.scene.half_extents)[1]) + G.CYLINDER_RADIUS + rng.uniform(-2e-3, 2e-3, n)
        xy = pick + gap[:, None] * side[:, None] * np.stack([-np.sin(yaw), np.cos(yaw)], -1)
        poses.append(np.concatenate([xy, yaw[:, None]], -1))
    collides = jax.jit(core.collides)
    words = jax.jit(core.occupancy)(obstacles)
    near = far = 0
    for pose in poses:
        pose = f32(pose)
        exact = np.asarray(collides(pose, obstacles))
        assert np.array_equal(np.asarray(collides(pose, obstacles, words)), exact)
        near, far = near + int(exact.sum()), far + int((~exact).sum())
    assert near > 300 and far > 1000  # both outcomes, many times
