"""The lidar variants of ``benchmarks/lidar_variants.py`` (outside the package) still read the package's ranges.

Pallas kernels run in Pallas' interpreter here, and are lowered for CUDA without a GPU.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from barn_nav import mjcf
from barn_nav.maps.dataset import default_taskset
from barn_nav.sim import lidar
from barn_nav.sim.config import RewardConfig, SimConfig
from barn_nav.sim.mjx_backend import MjxSim


@pytest.fixture(scope="module")
def variants(load_script):
    """The script as a module."""
    return load_script("benchmarks/lidar_variants.py")


def f32(a):
    return jnp.asarray(a, jnp.float32)


def test_the_brute_force_xla_layouts_equal_the_numpy_reference_on_overlapping_circles(variants):
    """Both roots: any circles, a laser inside one, a parked tail; broadcast and chunks, both layouts."""
    rng = np.random.default_rng(5)
    origin = rng.uniform(-1, 1, (3, 2))
    yaw = rng.uniform(-np.pi, np.pi, 3)
    centres = rng.uniform(-4, 4, (3, 70, 2))
    centres[:, 50:] = 100.0 + np.arange(20)[:, None]  # parked tail
    centres[0, 0] = origin[0] + [0.01, 0.0]  # laser inside a cylinder reads its far wall
    angles = np.linspace(-2.0, 2.0, 33)
    want = lidar.ray_circle_ranges_np(origin, yaw, centres, angles, 0.3, 5.0)
    assert np.isclose(want[0], 0.3 + 0.01 * np.cos(yaw[0] + angles), atol=0.011).all()
    for chunk, num_valid, first in [(0, None, False), (0, None, True), (16, 50, False), (7, 50, True)]:
        got = variants.brute_force_xla_ranges(f32(origin), f32(yaw), f32(centres), f32(angles), 0.3, 5.0, chunk=chunk,
                                              num_valid=num_valid, obstacles_first=first)
        np.testing.assert_allclose(np.asarray(got), want, atol=2e-5)


def test_the_brute_force_kernel_equals_the_numpy_reference_with_per_row_counts(variants):
    """Pallas' interpreter; disjoint circles, counted ones first, a laser inside one; 37 rows and 300 beams
    (partial blocks of both), one row counting none."""
    rng = np.random.default_rng(0)
    lattice = np.stack(np.meshgrid(np.arange(-3, 4) * 0.6, np.arange(-3, 4) * 0.6), -1).reshape(-1, 2)  # 49
    n = 37
    keep = rng.random((n, len(lattice))) < 0.5
    keep[0], keep[1, 24] = False, True
    order = np.argsort(~keep, axis=1, kind="stable")
    centres = np.take_along_axis(np.broadcast_to(lattice, (n, *lattice.shape)), order[..., None], axis=1)
    counts = keep.sum(1)
    origin = rng.uniform(-1, 1, (n, 2))
    origin[1] = lattice[24] + [0.05, -0.1]  # inside the circle at lattice point 24: its far wall
    yaw = rng.uniform(-np.pi, np.pi, n)
    angles = np.linspace(-2.356, 2.356, 300)
    counted = np.where((np.arange(len(lattice)) < counts[:, None])[..., None], centres, 100.0)
    want = lidar.ray_circle_ranges_np(origin, yaw, counted, angles, 0.3, 5.0)
    got = variants.brute_force_kernel_ranges(f32(origin), f32(yaw), f32(centres), f32(angles), jnp.asarray(counts),
                                             0.3, 5.0, interpret=True)
    assert got.shape == (n, 300)
    np.testing.assert_allclose(np.asarray(got), want, atol=2e-5)
    assert (want[0] == 5.0).all() and (want[1] < 0.3 + 0.12).all() and (want < 5.0).mean() > 0.3


def test_the_variants_read_the_package_lidar_on_default_tasks(variants):
    """One variant of each code path (layouts, loops, roots, the XLA march, the kernel) against ``MjxSim.scan``."""
    core = MjxSim(SimConfig(), RewardConfig(), mujoco.MjModel.from_xml_string(mjcf.compile_slot_scene()))
    grids = default_taskset().grids[:6]
    obstacles = core.slots_from_grids(jnp.asarray(grids))
    rng = np.random.default_rng(2)
    pose = f32(np.stack([rng.uniform(-4.4, -0.1, 6), rng.uniform(0.5, 12.0, 6), rng.uniform(-np.pi, np.pi, 6)], -1))
    names = ["brute force, XLA, [N, B, K], one broadcast, both roots",
             "brute force, XLA, [K, N, B], one broadcast, near root",
             "brute force, XLA, [K, N, B], chunks of 32, all slots, both roots",
             "brute force, XLA, [N, B, K], chunks of 64, to the fullest, near root",
             "lattice march, XLA while loop"]
    assert set(names) <= set(variants.variants(core)) and len(variants.variants(core)) == 21  # 20 + the march
    rows = variants.compare(core, pose, obstacles, reps=1, names=names)
    assert [r["variant"] for r in rows[1:]] == names
    assert all(r["ms"] > 0 and r["differing"] <= 2 and r["beams"] == 6 * 720 for r in rows)  # 2: tangents
    kernel = jax.jit(partial(variants.scan_brute_force_kernel, core, interpret=True))(pose, obstacles)
    np.testing.assert_allclose(np.asarray(kernel), np.asarray(jax.jit(core.scan)(pose, obstacles)), atol=1e-5)


def test_the_brute_force_kernel_lowers_to_one_triton_call_for_a_cuda_gpu(variants):
    """Lowered for CUDA here (no GPU needed): Pallas' Triton lowering accepts the kernel."""
    from jax import export

    args = [jax.ShapeDtypeStruct(shape, dtype) for shape, dtype in
            [((64, 496), jnp.float32)] * 2 + [((720,), jnp.float32)] * 2 + [((64,), jnp.int32)]]
    scan = jax.jit(partial(variants.brute_force_kernel_near_ranges, radius=0.075, max_range=10.0))
    exported = export.export(scan, platforms=["cuda"],
                             disabled_checks=[export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")])(*args)
    module = exported.mlir_module()
    assert module.count("xla.gpu.triton") == 1 and "lidar_brute_force" in module
