"""Fixtures shared by the test modules."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

try:  # wandb patches sys.stdout/stderr when this module is first imported: let that be the session's
    import wandb.sdk.lib.console_capture  # noqa: F401  streams, not one test's capture, which pytest closes
except ImportError:
    pass

from barn_nav.maps.generator import generate_taskset
from barn_nav.maps.paths import shortest_paths


@pytest.fixture(scope="session")
def taskset_path(tmp_path_factory):
    """24 generated routable maps (16 train, 8 test) with path lengths, as a task file."""
    ts = generate_taskset(seed=0, n_per_pair=2, with_metrics=False)
    lengths, paths = shortest_paths(ts.grids)
    ts = ts.with_paths(paths)
    ts.path_length = lengths.astype(np.float32)
    ts.split = np.where(np.arange(len(ts)) % 3 == 2, 1, 0).astype(np.int8)
    return ts.save(tmp_path_factory.mktemp("tasks") / "tasks.npz")


class HostReads(TorchDispatchMode):
    """Counts the tensor values read on the host (``bool(t)``, ``t.item()``: a device sync each on a GPU)."""

    def __init__(self):
        super().__init__()
        self.count = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.count += func is torch.ops.aten._local_scalar_dense.default
        return func(*args, **(kwargs or {}))


@pytest.fixture
def host_reads():
    """:class:`HostReads`, a context manager counting host reads of tensor values."""
    return HostReads
