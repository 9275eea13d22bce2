"""Run directories: one per training run, never overwritten, with atomic checkpoints.

Layout of ``runs/<date>_<time>_<method>_s<seed>/``::

    config.yaml          the resolved configuration the run was started with
    meta.json            gcl version, git commit and dirty flag (from a checkout), start time, host, versions
    metrics.csv          one row per training iteration (see gcl.logging)
    checkpoints/last.pt  the latest iteration-boundary checkpoint (atomic replace)
    eval/<split>.json    final evaluation results; eval/<split>.md the same as a table
    media/               pictures of the tasks being trained on
    wandb/               the offline W&B run, when the wandb logger is on

Every error here is a :class:`~gcl.errors.UserError` naming the path.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
import platform
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import torch

from gcl import __version__
from gcl.errors import UserError

CHECKPOINT_NAME = "last.pt"


class RunDir:
    """Paths inside one run directory (nothing is created by constructing it)."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    config = property(lambda self: self.root / "config.yaml")
    meta = property(lambda self: self.root / "meta.json")
    metrics = property(lambda self: self.root / "metrics.csv")
    checkpoints = property(lambda self: self.root / "checkpoints")
    checkpoint = property(lambda self: self.root / "checkpoints" / CHECKPOINT_NAME)
    eval_dir = property(lambda self: self.root / "eval")
    media = property(lambda self: self.root / "media")

    def __repr__(self) -> str:
        return f"RunDir({str(self.root)!r})"


def default_run_name(method: str, seed: int, now: _dt.datetime | None = None) -> str:
    """``<YYYYmmdd>_<HHMMSS>_<method>_s<seed>``."""
    now = now or _dt.datetime.now()
    return f"{now:%Y%m%d_%H%M%S}_{method}_s{seed}"


def create_run_dir(run_dir: str | os.PathLike | None, root: str | os.PathLike, method: str, seed: int) -> RunDir:
    """Create a fresh run directory.

    Args:
        run_dir: an explicit directory; it must not exist yet (:class:`UserError` if it does).
        root: parent of default-named runs (used when ``run_dir`` is ``None``).
        method, seed: parts of the default name. Two default-named runs started in
            the same second get ``_2``, ``_3`` ... suffixes rather than sharing a directory.
    """
    if run_dir is not None:
        path = Path(run_dir)
        if path.exists():
            raise UserError(f"{path}: run directory already exists (runs are never overwritten; "
                            f"pick another run_dir=, or resume it with resume={path})")
        path.mkdir(parents=True)
        return RunDir(path)
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    base = default_run_name(method, seed)
    for k in range(1, 1000):
        path = root / (base if k == 1 else f"{base}_{k}")
        try:
            path.mkdir()
            return RunDir(path)
        except FileExistsError:
            continue
    raise UserError(f"{root}: cannot find a free run directory name for {base}")


def open_run_dir(path: str | os.PathLike) -> RunDir:
    """An existing run directory holding a config and a checkpoint (for resume / eval)."""
    run = RunDir(path)
    if not run.root.is_dir():
        raise UserError(f"{run.root}: no such run directory")
    if not run.config.is_file():
        raise UserError(f"{run.root}: not a run directory (no config.yaml)")
    if not run.checkpoint.is_file():
        raise UserError(f"{run.root}: run has no checkpoint ({run.checkpoint.relative_to(run.root)} is missing)")
    return run


def git_info(repo: str | os.PathLike | None) -> dict[str, Any]:
    """``{"commit": sha or None, "dirty": bool or None}`` of the git checkout at ``repo``.

    A copy of the tree made elsewhere (a remote machine's) has no commit of its own, or a ``.git``
    that is not the tree's; where ``GCL_GIT_COMMIT`` is set it names the commit the copy was made
    from and is recorded, with ``dirty`` unknown, whatever ``repo`` holds.
    """
    def git(*args):
        return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=10)

    fallback = {"commit": os.environ.get("GCL_GIT_COMMIT") or None, "dirty": None}
    if repo is None or fallback["commit"]:
        return fallback
    try:
        head = git("rev-parse", "HEAD")
        if head.returncode != 0:
            return fallback
        status = git("status", "--porcelain", "--untracked-files=no")
        return {"commit": head.stdout.strip(), "dirty": bool(status.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        return fallback


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb"):
    """Open a temporary file beside ``path``; on success fsync it and ``os.replace`` it into place.

    A reader (or a crash) never sees a half-written file: ``path`` is either the previous
    complete file or the new one. On an error the temporary file is removed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (:func:`atomic_open`)."""
    with atomic_open(path, "w") as fh:
        fh.write(text)
    return Path(path)


def write_meta(run: RunDir, repo: str | os.PathLike | None, extra: dict[str, Any] | None = None) -> None:
    """Record the gcl version, git commit, start time, host and library versions in ``meta.json``.

    ``repo`` is the git checkout gcl runs from (:func:`gcl.resources.checkout_root`), or
    ``None`` for an installed package or a copy without ``.git``; the ``git`` entry is
    :func:`git_info`'s (``GCL_GIT_COMMIT`` where it is set).
    """
    import tensordict
    import torchrl

    meta = {
        "gcl": __version__,
        "git": git_info(repo),
        "started": _dt.datetime.now().isoformat(timespec="seconds"),
        "host": platform.node(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torchrl": torchrl.__version__,
        "tensordict": tensordict.__version__,
        **(extra or {}),
    }
    write_text_atomic(run.meta, json.dumps(meta, indent=2, sort_keys=True) + "\n")


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any]) -> Path:
    """``torch.save`` ``state`` to ``path`` atomically (:func:`atomic_open`)."""
    with atomic_open(path, "wb") as fh:
        torch.save(state, fh)
    return Path(path)


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint` (CPU tensors)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such checkpoint")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # pickle/zip errors of a corrupt or foreign file
        raise UserError(f"{path}: not a gcl checkpoint ({exc.__class__.__name__}: {exc})") from None
    if not isinstance(state, dict) or "iteration" not in state or "student" not in state:
        raise UserError(f"{path}: not a gcl checkpoint (missing iteration/student state)")
    return state


def resolve_checkpoint(target: str | os.PathLike) -> tuple[Path, RunDir | None]:
    """A run directory or a checkpoint file -> ``(checkpoint path, run dir or None)``."""
    target = Path(target)
    if target.is_dir():
        run = open_run_dir(target)
        return run.checkpoint, run
    if target.is_file():
        parent = target.parent.parent if target.parent.name == "checkpoints" else target.parent
        return target, RunDir(parent) if (parent / "config.yaml").is_file() else None
    raise UserError(f"{target}: no such run directory or checkpoint")
