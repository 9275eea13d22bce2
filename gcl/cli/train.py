"""``gcl train [-m] [--cfg job|hydra|all] [--info] [key=value ...]``: the Hydra training app.

:func:`app` is a plain ``@hydra.main`` app over the shipped configs (``pkg://gcl.configs``,
:mod:`gcl.resources`), whose root is the typed tree of :mod:`gcl.config`. Hydra's command line
works as in every Hydra app: ``--cfg job`` prints the composed config, ``--info`` Hydra's
information, ``-m`` / ``--multirun`` sweeps (``gcl train -m seed=0,1,2``; Hydra's basic
launcher, or ``hydra/launcher=slurm`` with hydra-submitit-launcher installed), ``--help`` the
usage (``hydra.help`` in ``configs/config.yaml``).

* A bad override (a wrong type, an unknown key, a value out of range, zero, negative or
  empty where the key takes none) prints one line ``gcl: error: ...``, exits with status 2 and
  writes nothing: OmegaConf rejects types and keys while Hydra composes, and
  :class:`~gcl.trainer.Trainer` checks values (:func:`gcl.config.validate`) before it creates
  the run directory. :func:`gcl.config.run_app` explains how the errors reach that line.
* ``preset=auto`` (the default) is ``fast`` when CUDA is available, else ``smoke``
  (:func:`gcl.config.auto_preset`).
* ``resume=RUN_DIR`` continues an interrupted run with its saved config; it takes no other overrides.

Exit status: 0 done, 2 bad input, ``128 + signal`` after SIGINT/SIGTERM (the checkpoint is
saved; ``gcl train resume=RUN_DIR`` continues).
"""

from __future__ import annotations

import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from gcl.config import run_app
from gcl.errors import UserError, guarded
from gcl.resources import HYDRA_CONFIG_PATH

def run_training(cfg: DictConfig) -> int:
    """Train one run from a composed config; print where its results are. Returns the exit status."""
    from gcl.trainer import Trainer

    trainer = Trainer(cfg)
    try:
        scalars = trainer.train()
    finally:
        trainer.close()
    rows = scalars if isinstance(scalars, list) else [scalars]  # a batched run: one row per seed
    for run, row in zip(trainer.runs, rows):
        print(f"\nrun directory: {run.root}")
        print(f"  metrics:    {run.metrics}")
        print(f"  checkpoint: {run.checkpoint}")
        if (run.eval_dir / "test.md").is_file():
            print(f"  test eval:  {run.eval_dir / 'test.md'} (.json)")
            print(f"    success {row['test/success_rate']:.1f}%  progress {row['test/progress']:.1f}%  "
                  f"BARN score {row['test/barn_score']:.3f}")
        if run.media.is_dir():
            print(f"  pictures:   {run.media}/")
    if trainer._stop_signal is not None:
        print(f"interrupted at iteration {trainer.iteration}; continue with: "
              f"gcl train resume={(trainer.batch_dir or trainer.run).root}")
        return 128 + int(trainer._stop_signal)
    return 0


def train_job(cfg: DictConfig) -> int:
    """One training job of :func:`app`: ``resume=`` stands alone, then :func:`run_training`."""
    if cfg.resume:
        others = [o for o in HydraConfig.get().overrides.task if o.split("=", 1)[0].lstrip("+~") != "resume"]
        if others:
            raise UserError(f"resume= continues a run with its saved config; drop the other overrides "
                            f"({', '.join(others)})")
    return run_training(cfg)


@hydra.main(version_base="1.3", config_path=HYDRA_CONFIG_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    """One training job (a run, or one job of a sweep). A nonzero status exits the process (and a
    sweep): bad input after its one line ``gcl: error: ...`` with 2, a signal with ``128 + signal``.
    Reporting here, not by raising, keeps Hydra from adding a line of its own about the job."""
    status = guarded(train_job, cfg)
    if status:
        sys.exit(status)


def main(argv: list[str]) -> int:
    return run_app(app, "gcl train", argv)
