"""Fixtures shared by the test modules."""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import io
import shutil
from pathlib import Path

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

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def load_script():
    """``load_script("benchmarks/x.py")``: a script outside the package (``benchmarks/``, ``examples/``
    are not packages) imported as a module, from its path relative to the repository root."""

    def load(relative_path: str):
        path = REPO_ROOT / relative_path
        spec = importlib.util.spec_from_file_location(path.stem, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load


@pytest.fixture(scope="session")
def taskset_path(tmp_path_factory):
    """24 generated routable maps (16 train, 8 test) with path lengths, as a task file."""
    ts = generate_taskset(seed=0, n_per_pair=2, with_metrics=False)
    lengths, paths = shortest_paths(ts.grids)
    ts = ts.with_paths(paths)
    ts.path_length = lengths.astype(np.float32)
    ts.split = np.where(np.arange(len(ts)) % 3 == 2, 1, 0).astype(np.int8)
    return ts.save(tmp_path_factory.mktemp("tasks") / "tasks.npz")


@dataclasses.dataclass(frozen=True)
class PaperExperiment:
    """A tiny paper experiment trained by two ``gcl experiment`` commands (:func:`paper_experiment`).

    Attributes:
        root: the experiment directory after both commands: 7 methods x seeds 0, 1, finished.
        interrupted: a copy of it made after the first command (GCL stopped with a checkpoint).
        argv: the second command's arguments (after ``gcl``); the first added ``--time-limit-s 0``.
        overrides: the ``key=value`` overrides in ``argv``.
        outputs: the two commands' stdout.
    """

    root: Path
    interrupted: Path
    argv: list[str]
    overrides: list[str]
    outputs: tuple[str, str]


@pytest.fixture(scope="session")
def paper_experiment(taskset_path, tmp_path_factory) -> PaperExperiment:
    """``gcl experiment paper --preset smoke --seeds 2`` with tiny sizes (validation every iteration), trained
    once per session on the CPU: the first command stops at its (past) deadline inside the first method, the
    second resumes it and trains the rest. Tests only read it; a test that changes it works on a copy."""
    from gcl.cli import main
    from test_experiment import tiny

    base = tmp_path_factory.mktemp("paper")
    root = base / "exp"
    overrides = tiny(taskset_path, "trainer.eval_interval=1", "trainer.eval_max_maps=2", "trainer.snapshot_tasks=2")
    argv = ["experiment", "paper", "--preset", "smoke", "--seeds", "2", "--out", str(root), *overrides]

    def command(args: list[str]) -> str:
        with contextlib.redirect_stdout(io.StringIO()) as out:
            assert main(args) == 0, out.getvalue()
        return out.getvalue()

    first = command([*argv, "--time-limit-s", "0"])
    interrupted = shutil.copytree(root, base / "interrupted")
    second = command(argv)
    return PaperExperiment(root, interrupted, argv, overrides, (first, second))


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
