"""Simulation of BARN worlds: configs, episode rules, the JAX lidar and the two backends.

* ``"mjx"`` (:class:`~barn_nav.sim.mjx_backend.MjxBackend`): pure JAX over a batched state
  pytree, constants from the MJX model of the slot scene, torch in and out through DLPack.
* ``"mujoco"`` (:class:`~barn_nav.sim.mujoco_backend.MujocoBackend`): the MuJoCo C engine,
  one model and data per environment, native rangefinders and contacts.

Importing this package sets two JAX/XLA defaults before JAX loads (set them yourself before
the first import to override):

* JAX does not preallocate most of the GPU (torch shares it): ``XLA_PYTHON_CLIENT_PREALLOCATE``
  is ``false`` unless ``XLA_PYTHON_CLIENT_PREALLOCATE`` or ``XLA_PYTHON_CLIENT_MEM_FRACTION``
  is set;
* XLA's fusion autotuner (which, above some batch size, times a Triton variant of every large
  fusion against the native emitter) is off: ``--xla_gpu_experimental_enable_fusion_autotuner=false``
  is appended to ``XLA_FLAGS`` unless that flag is already there. It made the first compile of
  the 16384-env step take minutes on an H100 (``docs/benchmarks.md``).

The backends load lazily (they pull in JAX or MuJoCo).
"""

from __future__ import annotations

import os

if "XLA_PYTHON_CLIENT_MEM_FRACTION" not in os.environ:
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

_FUSION_AUTOTUNER = "--xla_gpu_experimental_enable_fusion_autotuner"
if _FUSION_AUTOTUNER not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_FUSION_AUTOTUNER}=false".strip()

from barn_nav.sim.config import RewardConfig, SimConfig  # noqa: E402

BACKENDS = {"mjx": "barn_nav.sim.mjx_backend:MjxBackend", "mujoco": "barn_nav.sim.mujoco_backend:MujocoBackend"}

__all__ = ["BACKENDS", "STATE_KEYS", "RewardConfig", "SimConfig", "check_action", "check_reset_args", "check_state_keys",
           "make_backend"]


def make_backend(name: str, num_envs: int, sim: SimConfig | None = None, reward: RewardConfig | None = None,
                 device: str = "cpu", seed: int = 0):
    """Instantiate backend ``name`` (``"mjx"`` or ``"mujoco"``); unknown names raise
    :class:`~barn_nav.sim.config.SettingError`, a device the backend cannot use
    :class:`~barn_nav.sim.config.DeviceError`."""
    import importlib

    from barn_nav.sim.config import SettingError

    if name not in BACKENDS:
        raise SettingError("backend", name, f"must be one of {', '.join(BACKENDS)}",
                           f"unknown simulation backend {name!r}; expected one of {', '.join(BACKENDS)}")
    module, cls = BACKENDS[name].split(":")
    return getattr(importlib.import_module(module), cls)(num_envs, sim=sim, reward=reward, device=device, seed=seed)


#: keys of a backend's ``get_state()`` dict
STATE_KEYS = ("pose", "velocity", "obstacles", "grids", "step_count", "path_length", "start_distance",
              "success", "collision", "lidar", "pool_row", "start_lidar")


def _describe(x) -> str:
    return f"{getattr(x, 'dtype', type(x).__name__)} {list(getattr(x, 'shape', []))}"


def check_reset_args(mask, grids, num_envs: int, num_slots: int, name: str, check_tasks: bool = True) -> None:
    """Raise ``ValueError`` unless ``mask [N]`` and ``grids [N, 30, 30]`` are bool tensors, ``TaskError``
    unless the selected grids fit the scene.

    ``check_tasks=False`` checks types and shapes only, not that the selected tasks fit the slot
    scene (that check reads the grids: one host sync on a GPU); for callers that validated them.
    """
    import torch

    from barn_nav import geometry as G
    from barn_nav.mjcf import check_slot_tasks

    if not isinstance(mask, torch.Tensor) or mask.dtype != torch.bool or tuple(mask.shape) != (num_envs,):
        raise ValueError(f"{name}.reset: mask must be a bool tensor of shape [{num_envs}], got {_describe(mask)}")
    want = (num_envs, G.GRID_SIZE, G.GRID_SIZE)
    if not isinstance(grids, torch.Tensor) or grids.dtype != torch.bool or tuple(grids.shape) != want:
        raise ValueError(f"{name}.reset: grids must be a bool tensor of shape {list(want)}, got {_describe(grids)}")
    if check_tasks:
        check_slot_tasks(mask.to(grids.device), grids, num_slots, source=f"{name}.reset")


def check_state_keys(state, name: str) -> None:
    """Raise ``ValueError`` unless a ``set_state`` dict holds every key of :data:`STATE_KEYS`."""
    missing = [k for k in STATE_KEYS if k not in state]
    if missing:
        raise ValueError(f"{name}.set_state: missing keys {', '.join(missing)}")


def check_action(action, num_envs: int, name: str) -> None:
    """Raise ``ValueError`` unless ``action`` is a float tensor ``[N, 2]``."""
    import torch

    if not isinstance(action, torch.Tensor) or tuple(action.shape) != (num_envs, 2) or not action.is_floating_point():
        raise ValueError(f"{name}.step: action must be a float tensor of shape [{num_envs}, 2], got {_describe(action)}")
