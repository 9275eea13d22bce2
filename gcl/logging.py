"""Metrics logging: a CSV file always, W&B (offline by default) through TorchRL's logger.

``metrics.csv`` has one row per training iteration with the columns
``iteration``, ``frames`` and then every scalar logged at that iteration
(a column first seen later rewrites the header; missing values are empty).
It is resume-aware: :meth:`MetricsCSV.truncate` drops rows past the
checkpoint's iteration, so a resumed run's file equals an uninterrupted one's.

W&B goes through :class:`torchrl.record.loggers.WandbLogger`. ``wandb`` is
imported only when the wandb logger is selected; if it is not installed the
run continues with CSV only and a warning. Each :class:`RunLogger` is its own
W&B run (``reinit="create_new"``), so several can be alive in one process (the
seeds of a batched run); the runs of one experiment share a ``group``, with the
method as ``job_type`` and ``tags`` naming method and seed (``gcl experiment``).
Final evaluation results go to the W&B run's summary (:meth:`RunLogger.log_summary`);
the CSV side needs nothing for them (``eval/<split>.json`` holds them).
"""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import math
import os
import warnings
from pathlib import Path
from typing import Any, Mapping, Sequence

from barn_nav.sim.config import check_fields, setting
from gcl.runs import write_text_atomic


@dataclasses.dataclass(frozen=True)
class LoggerConfig:
    """Where a run's metrics go: the ``logger`` config (``configs/logger/{csv,wandb}.yaml`` choose it).

    Attributes:
        backend: ``csv`` (``metrics.csv`` only) or ``wandb`` (``metrics.csv`` plus W&B through
            :class:`torchrl.record.loggers.WandbLogger`; without the wandb package: CSV only, with a warning).
        mode: W&B ``offline`` (written under ``<run_dir>/wandb``; ``wandb sync`` uploads it) or ``online``.
        project, entity, group: the W&B project, entity (``None``: the account's default) and run group
            (``gcl experiment`` sets it to the experiment directory's name).
        job_type: the W&B job type; ``None``: the one the code gives (the trainer's: the method's name).
        tags: W&B tags of the run (``None``: none; the trainer adds the method's name and ``seed=<s>``).
    """

    backend: str = setting("csv", choices=("csv", "wandb"))
    mode: str = setting("offline", choices=("offline", "online"))
    project: str = "gcl"
    entity: str | None = None
    group: str | None = None
    job_type: str | None = None
    tags: tuple[str, ...] | None = None

    def __post_init__(self):
        check_fields(self)


class MetricsCSV:
    """A wide CSV of per-iteration scalars, keyed by ``iteration``."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.rows: list[dict[str, Any]] = []
        self.columns: list[str] = ["iteration", "frames"]
        if self.path.is_file():
            with self.path.open(newline="") as fh:
                reader = csv.DictReader(fh)
                self.columns = list(reader.fieldnames or self.columns)
                self.rows = [dict(r) for r in reader]

    def truncate(self, iteration: int) -> None:
        """Forget every row with ``iteration`` greater than ``iteration`` (and rewrite the file)."""
        self.rows = [r for r in self.rows if int(r["iteration"]) <= iteration]
        self._rewrite()

    def log(self, iteration: int, frames: int, scalars: Mapping[str, float]) -> None:
        row = {"iteration": int(iteration), "frames": int(frames)}
        row.update({k: _fmt(v) for k, v in scalars.items()})
        new = [k for k in row if k not in self.columns]
        self.rows.append(row)
        if new:
            self.columns += new
            self._rewrite()
        else:
            with self.path.open("a", newline="") as fh:
                csv.DictWriter(fh, self.columns).writerow(row)

    def _rewrite(self) -> None:
        from io import StringIO

        buf = StringIO()
        writer = csv.DictWriter(buf, self.columns)
        writer.writeheader()
        writer.writerows(self.rows)
        write_text_atomic(self.path, buf.getvalue())


def _fmt(value) -> str:
    value = float(value)
    return "nan" if math.isnan(value) else repr(value)


class RunLogger:
    """CSV + optional W&B for one run (one W&B run; several may be alive in one process).

    Args:
        run_root: the run directory (``metrics.csv`` and ``wandb/`` go there).
        cfg: the logger settings.
        exp_name: the run's name (its directory name).
        wandb_id: the W&B run id to continue (resume), or ``None`` for a new run.
        job_type: the W&B job type unless ``cfg.job_type`` is set.
        tags: W&B tags added to ``cfg.tags`` (duplicates dropped, order kept).
    """

    def __init__(self, run_root: str | os.PathLike, cfg: LoggerConfig, exp_name: str,
                 wandb_id: str | None = None, *, job_type: str | None = None, tags: Sequence[str] = ()):
        self.root = Path(run_root)
        self.csv = MetricsCSV(self.root / "metrics.csv")
        self.wandb = None
        if cfg.backend == "wandb":
            self.wandb = _make_wandb(self.root, cfg, exp_name, wandb_id, cfg.job_type or job_type,
                                     tuple(dict.fromkeys((*(cfg.tags or ()), *tags))))

    @property
    def wandb_id(self) -> str | None:
        return None if self.wandb is None else self.wandb.experiment.id

    def log(self, iteration: int, frames: int, scalars: Mapping[str, float]) -> None:
        """One row of scalars for ``iteration``; W&B gets them at step ``frames``."""
        self.csv.log(iteration, frames, scalars)
        if self.wandb is not None:
            self.wandb.experiment.log({**scalars, "iteration": iteration}, step=int(frames))

    def log_image(self, name: str, path: str | os.PathLike, frames: int) -> None:
        """A picture already written to ``path`` (PNG); W&B gets it as an image."""
        if self.wandb is not None:
            import wandb

            self.wandb.experiment.log({name: wandb.Image(str(path))}, step=int(frames))

    def log_summary(self, values: Mapping[str, float]) -> None:
        """Final results (``{"test/success_rate": 81.2, ...}``) into the W&B run's summary (NaN: ``null``).

        CSV-only runs keep them in ``eval/<split>.json``, so nothing is written for the CSV."""
        if self.wandb is not None:
            self.wandb.experiment.summary.update({k: float(v) for k, v in values.items()})

    def close(self) -> None:
        if self.wandb is not None:
            self.wandb.experiment.finish()
            self.wandb = None


def _make_wandb(root: Path, cfg: LoggerConfig, exp_name: str, wandb_id: str | None, job_type: str | None,
                tags: tuple[str, ...]):
    if importlib.util.find_spec("wandb") is None:
        warnings.warn("logger=wandb but the wandb package is not installed; logging to metrics.csv only",
                      stacklevel=3)
        return None
    from torchrl.record.loggers import WandbLogger

    save_dir = root / "wandb"
    save_dir.mkdir(parents=True, exist_ok=True)
    kwargs = {k: v for k, v in (("entity", cfg.entity), ("group", cfg.group), ("job_type", job_type))
              if v is not None}
    return WandbLogger(
        exp_name=exp_name, offline=cfg.mode == "offline", save_dir=str(save_dir), id=wandb_id,
        project=cfg.project, log_env_packages=False, tags=list(tags),
        resume="allow" if wandb_id else None,
        reinit="create_new",  # a run of its own beside any other alive in this process (wandb>=0.19.10)
        **kwargs,
    )
