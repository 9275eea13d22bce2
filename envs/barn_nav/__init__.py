"""barn_nav: BARN navigation worlds for reinforcement learning.

Maps (generator, importers, metrics), MJCF compilation, simulation backends
(batched MJX/JAX on GPU, CPU MuJoCo) and the TorchRL environment. This package
knows nothing of curricula.
"""

from barn_nav import geometry
from barn_nav.maps import TaskError, TaskSet

__all__ = ["geometry", "TaskError", "TaskSet", "compile_mjcf", "BarnNavEnv"]
__version__ = "0.1.0"

_LAZY = {"compile_mjcf": "barn_nav.mjcf", "BarnNavEnv": "barn_nav.env"}


def __getattr__(name):  # heavy parts (mujoco, jax, torchrl) load on first use
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'barn_nav' has no attribute {name!r}")
