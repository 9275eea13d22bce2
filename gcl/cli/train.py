"""``gcl train [-m] [key=value ...]``: the Hydra training app.

The configs are the repository's ``configs/`` directory (found from this
package's location). Before Hydra runs, the overrides are checked by composing
the config once, so a bad override prints one line ``gcl: error: ...`` and
exits with status 2 (Hydra's own error path prints a page and exits 1).

* ``preset=auto`` (the default) becomes ``preset=fast`` when CUDA is available,
  else ``preset=smoke``.
* ``resume=RUN_DIR`` continues an interrupted run with its saved config; it
  takes no other overrides.
* ``-m`` / ``--multirun`` sweeps, e.g. ``gcl train -m seed=0,1,2`` (Hydra's basic
  launcher; ``hydra/launcher=slurm`` with hydra-submitit-launcher installed).

Exit status: 0 done, 2 bad input, ``128 + signal`` after SIGINT/SIGTERM (the
checkpoint is saved; ``gcl train resume=RUN_DIR`` continues).
"""

from __future__ import annotations

import sys
from pathlib import Path

from gcl.errors import UserError
from gcl.resources import config_path

CONFIG_DIR = config_path()
MULTIRUN_FLAGS = ("-m", "--multirun")

USAGE = """usage: gcl train [-m] [key=value ...]

  method=base_rl|gcl|manual_cl|clutr|...   preset=auto|smoke|fast|paper
  env.backend=mujoco|mjx  env.num_envs=N  seed=S  logger=csv|wandb
  run_dir=DIR  resume=RUN_DIR  trainer.iterations=N ...
  -m / --multirun   sweep comma-separated values (e.g. -m seed=0,1,2)
  --cfg             print the composed config and exit

See docs/training.md."""


def auto_preset() -> str:
    """``fast`` when a CUDA device is available, else ``smoke``."""
    import torch

    return "fast" if torch.cuda.is_available() else "smoke"


def resolve_auto_preset(overrides: list[str]) -> list[str]:
    """Replace ``preset=auto`` (explicit or by default) with :func:`auto_preset`'s choice."""
    out, given = [], False
    for item in overrides:
        if item.split("=", 1)[0] == "preset":
            given = True
            if item == "preset=auto":
                item = f"preset={auto_preset()}"
        out.append(item)
    if not given:
        out.append(f"preset={auto_preset()}")
    return out


def _first_job(overrides: list[str]) -> list[str]:
    """The overrides of the first job of a sweep (a plain list for a single run)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(overrides)
    batches = BasicSweeper.split_arguments(parsed, max_batch_size=None)
    return list(batches[0][0]) if batches and batches[0] else []


def register_simulator_defaults() -> None:
    """Store ``SimConfig()``/``RewardConfig()`` as the configs ``env/sim/default`` and ``env/reward/default``.

    The simulator's dataclasses stay the one source of its defaults; ``configs/env/barn.yaml``
    pulls them in through its defaults list.
    """
    import dataclasses

    from hydra.core.config_store import ConfigStore

    from barn_nav.sim.config import RewardConfig, SimConfig

    def plain(cfg) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(cfg).items()}

    store = ConfigStore.instance()
    store.store(group="env/sim", name="default", node=plain(SimConfig()))
    store.store(group="env/reward", name="default", node=plain(RewardConfig()))


def compose_config(overrides: list[str]):
    """Compose ``configs/config.yaml`` with ``overrides`` (a single run's); errors -> :class:`UserError`."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    if not CONFIG_DIR.is_dir():
        raise UserError(f"{CONFIG_DIR}: config directory not found (is gcl installed from a checkout?)")
    register_simulator_defaults()
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
            cfg = compose(config_name="config", overrides=overrides)
            from omegaconf import OmegaConf

            OmegaConf.resolve(cfg)
            return cfg
    except (HydraException, OmegaConfBaseException) as exc:
        message = " ".join(str(exc).split())
        raise UserError(f"bad override: {message}") from None
    finally:
        GlobalHydra.instance().clear()


def check_overrides(overrides: list[str]) -> None:
    """Validate before Hydra runs: the overrides compose, and ``resume=`` stands alone."""
    from hydra.errors import HydraException

    try:
        first = _first_job(overrides)
    except HydraException as exc:
        raise UserError(f"bad override: {' '.join(str(exc).split())}") from None
    resume = [o for o in first if o.split("=", 1)[0] == "resume"]
    if resume and resume[0].split("=", 1)[1] not in ("", "null"):
        others = [o for o in overrides if o.split("=", 1)[0] not in ("resume", "preset")]
        if others:
            raise UserError(f"resume= continues a run with its saved config; drop the other overrides "
                            f"({', '.join(others)})")
        from gcl.runs import open_run_dir

        open_run_dir(resume[0].split("=", 1)[1])
    compose_config(first)


def run_training(cfg) -> int:
    """Train one run from a composed config; print where its results are. Returns the exit status."""
    from gcl.trainer import Trainer

    trainer = Trainer(cfg)
    try:
        scalars = trainer.train()
    finally:
        trainer.close()
    run = trainer.run
    print(f"\nrun directory: {run.root}")
    print(f"  metrics:    {run.metrics}")
    print(f"  checkpoint: {run.checkpoint}")
    if (run.eval_dir / "test.md").is_file():
        print(f"  test eval:  {run.eval_dir / 'test.md'} (.json)")
        print(f"    success {scalars['test/success_rate']:.1f}%  progress {scalars['test/progress']:.1f}%  "
              f"BARN score {scalars['test/barn_score']:.3f}")
    if run.media.is_dir():
        print(f"  pictures:   {run.media}/")
    if trainer._stop_signal is not None:
        print(f"interrupted at iteration {trainer.iteration}; continue with: gcl train resume={run.root}")
        return 128 + int(trainer._stop_signal)
    return 0


def main(argv: list[str]) -> int:
    argv = list(argv)
    if any(a in ("-h", "--help") for a in argv):
        print(USAGE)
        return 0
    multirun = any(a in MULTIRUN_FLAGS for a in argv)
    print_cfg = "--cfg" in argv
    overrides = resolve_auto_preset([a for a in argv if a not in (*MULTIRUN_FLAGS, "--cfg")])
    flags = [a for a in overrides if a.startswith("-")]
    if flags:
        raise UserError(f"unknown option {flags[0]} (see gcl train --help)")
    check_overrides(overrides)
    if print_cfg:
        from omegaconf import OmegaConf

        print(OmegaConf.to_yaml(compose_config(_first_job(overrides))))
        return 0
    if not multirun:
        return run_training(compose_config(overrides))
    return _hydra_multirun(overrides)


def _hydra_multirun(overrides: list[str]) -> int:
    """Run a sweep through Hydra's launcher; each job's input errors are reported and skipped."""
    import hydra

    failures: list[str] = []
    register_simulator_defaults()

    @hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="config")
    def app(cfg) -> int:
        try:
            return run_training(cfg)
        except UserError as exc:
            failures.append(str(exc))
            print(f"gcl: error: {exc}", file=sys.stderr)
            return 2

    saved = sys.argv
    sys.argv = ["gcl train", "--multirun", *overrides]
    try:
        app()
    finally:
        sys.argv = saved
    return 2 if failures else 0
