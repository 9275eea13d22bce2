"""The Pallas lidar kernel (run by Pallas' interpreter here) against the XLA ray caster and numpy."""

from __future__ import annotations

from functools import partial

import jax.numpy as jnp
import numpy as np
import pytest
import torch

from barn_nav import geometry as G
from barn_nav.maps import TaskError
from barn_nav.sim import lidar, lidar_kernel
from barn_nav.sim.config import LIDAR_KERNEL_BY_PLATFORM, SimConfig
from barn_nav.sim.mjx_backend import MjxBackend


def f32(a):
    return jnp.asarray(a, jnp.float32)


def test_near_ranges_equal_the_xla_near_roots_with_per_row_counts():
    """Rows and beams that do not fill a block, circles past each row's count ignored."""
    rng = np.random.default_rng(0)
    n, k, b = 37, 60, 300  # 37 rows: 10 blocks of 4 (one partial); 300 beams: 2 blocks of 256 (one partial)
    lx, ly = f32(rng.uniform(-3, 3, (n, k))), f32(rng.uniform(-3, 3, (n, k)))
    angles = jnp.linspace(-2.356, 2.356, b)
    counts = jnp.asarray(rng.integers(0, k + 1, n))
    counts = counts.at[0].set(0).at[1].set(k)
    counted = jnp.arange(k)[None] < counts[:, None]
    want = lidar._first_hits(jnp, jnp.where(counted, lx, 1e6), jnp.where(counted, ly, 1e6), jnp.cos(angles),
                             jnp.sin(angles), 0.1, 10.0, near_only=True)
    got = lidar_kernel.near_ranges(lx, ly, jnp.cos(angles), jnp.sin(angles), counts, radius=0.1, max_range=10.0,
                                   interpret=True)
    assert got.shape == (n, b)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), atol=2e-6)
    assert (np.asarray(got)[0] == 10.0).all() and (np.asarray(got) < 10.0).mean() > 0.3


def test_kernel_ranges_equal_the_numpy_twin_on_disjoint_circles_and_inside_one():
    rng = np.random.default_rng(5)
    lattice = np.stack(np.meshgrid(np.arange(-3, 4) * 0.6, np.arange(-3, 4) * 0.6), -1).reshape(-1, 2)
    keep = rng.random((3, len(lattice))) < 0.5
    keep[:, 24] = True
    order = np.argsort(~keep, axis=1, kind="stable")  # kept circles first, as the slot layout does
    centres = np.where(keep[..., None], lattice[None], 100.0 + np.arange(len(lattice))[:, None])
    centres = np.take_along_axis(centres, order[..., None], axis=1)
    origin = rng.uniform(-1, 1, (3, 2))
    origin[0] = lattice[24] + [0.05, -0.1]  # laser 0 inside the circle at lattice point 24: its far wall
    yaw = rng.uniform(-np.pi, np.pi, 3)
    angles = np.linspace(-2.0, 2.0, 33)
    want = lidar.ray_circle_ranges_np(origin, yaw, centres, angles, 0.3, 5.0)
    got = lidar.ray_circle_ranges_kernel(f32(origin), f32(yaw), f32(centres), f32(angles), jnp.asarray(keep.sum(1)),
                                         0.3, 5.0, interpret=True)
    np.testing.assert_allclose(np.asarray(got), want, atol=2e-5)
    assert (want[0] < 0.3 + 0.12).all()


def test_mjx_backend_with_the_kernel_reads_what_it_reads_with_xla():
    """Same tasks and actions: the kernel's lidar equals the XLA caster's, and so does everything else."""
    from barn_nav.maps.dataset import default_taskset

    grids = torch.as_tensor(np.concatenate([default_taskset().grids[:3], G.open_field()[None]]))
    rng = np.random.default_rng(2)
    actions = torch.as_tensor(rng.uniform((-0.5, -2.0), (2.0, 2.0), (8, 4, 2)), dtype=torch.float32)
    runs = {}
    for kernel in ("xla", "pallas"):
        backend = MjxBackend(4, sim=SimConfig(lidar_kernel=kernel), device="cpu")
        assert backend.core.lidar_kernel == kernel
        outs = [backend.reset(torch.ones(4, dtype=torch.bool), grids)]
        outs += [backend.step(a) for a in actions]
        runs[kernel] = outs
    for a, b in zip(runs["xla"], runs["pallas"]):
        torch.testing.assert_close(b["lidar"], a["lidar"], atol=1e-5, rtol=0)
        for key in a:
            if key != "lidar":
                torch.testing.assert_close(b[key], a[key], atol=1e-6, rtol=0)
    assert (runs["pallas"][-1]["lidar"] < 10.0).any()


def test_lidar_kernel_default_is_the_kernel_on_a_gpu_and_xla_on_the_cpu():
    assert SimConfig().lidar_kernel_on("cpu") == LIDAR_KERNEL_BY_PLATFORM["default"] == "xla"
    assert SimConfig().lidar_kernel_on("gpu") == SimConfig().lidar_kernel_on("cuda") == "pallas"
    assert MjxBackend(2, device="cpu").core.lidar_kernel == "xla"
    assert SimConfig(lidar_kernel="pallas").lidar_kernel_on("cpu") == "pallas"
    assert SimConfig(lidar_kernel="xla").lidar_kernel_on("gpu") == "xla"
    with pytest.raises(TaskError, match="invalid lidar_kernel"):
        SimConfig(lidar_kernel="triton")


def test_the_kernel_lowers_to_one_triton_call_for_a_cuda_gpu():
    """Lowered for CUDA here (no GPU needed): Pallas' Triton lowering accepts the kernel."""
    import jax
    from jax import export

    args = [jax.ShapeDtypeStruct(shape, dtype) for shape, dtype in
            [((64, 496), jnp.float32)] * 2 + [((720,), jnp.float32)] * 2 + [((64,), jnp.int32)]]
    scan = jax.jit(partial(lidar_kernel.near_ranges, radius=0.075, max_range=10.0))
    exported = export.export(scan, platforms=["cuda"],
                             disabled_checks=[export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")])(*args)
    module = exported.mlir_module()
    assert module.count("xla.gpu.triton") == 1 and "lidar_near_ranges" in module
