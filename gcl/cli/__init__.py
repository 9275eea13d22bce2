"""The ``gcl`` command line: ``gcl <command> ...``.

Each command lives in its own module ``gcl.cli.<command>`` exposing
``main(argv: list[str]) -> int``. ``train`` is a Hydra app (overrides as
``key=value``); the others use argparse. Errors that come from bad input
(:class:`gcl.errors.UserError`, :class:`barn_nav.TaskError`, barn_nav's
:class:`~barn_nav.sim.config.SettingError` and :class:`~barn_nav.sim.config.DeviceError`) print one line
``gcl: error: ...`` and exit with status 2.
"""

from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "maps": "build, import, export, show and summarise BARN task sets",
    "train": "train a student (Hydra overrides: method=, preset=, env=, seed=, logger= ...)",
    "eval": "evaluate runs, checkpoints or an experiment on a split of the task set",
    "experiment": "train and test every method with several seeds into one directory (resumable)",
    "vae": "train the task VAE",
    "bench": "measure environment throughput",
    "render": "draw a scene or animate a rollout",
    "report": "tables, figures and markdown of an experiment directory (gcl report EXP [--out DIR])",
}


def _usage() -> str:
    lines = ["usage: gcl <command> [args...]", "", "commands:"]
    lines += [f"  {name:<10} {text}" for name, text in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in {"-h", "--help"}:
        print(_usage())
        return 0
    cmd, rest = argv[0], argv[1:]
    if cmd not in COMMANDS:
        print(f"gcl: error: unknown command {cmd!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    from gcl.errors import run_guarded

    module = importlib.import_module(f"gcl.cli.{cmd}")
    return run_guarded(module.main, rest)


if __name__ == "__main__":
    sys.exit(main())
