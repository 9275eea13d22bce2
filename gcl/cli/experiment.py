"""``gcl experiment``: train and test every method of an experiment with several seeds, in one directory.

Usage::

    gcl experiment paper [--seeds N | --seed-list 0,1,..] [--out DIR] [--preset P] [--methods m1,m2]
                         [--time-limit-s T] [--workers W] [key=value ...]

The work is :func:`gcl.experiment.run_experiment`'s (the layout, ``experiment.json``, the
protocol). Running the same command again on the same ``--out`` skips finished methods, resumes
interrupted ones and starts the rest, so ``--time-limit-s`` can spread an experiment over
several commands of limited length. Exit status: 0 (finished, or stopped at the time limit), 2
bad input, ``128 + signal`` after SIGINT/SIGTERM (checkpoints are saved; the same command
continues).
"""

from __future__ import annotations

import argparse
import shlex
import time

from gcl.errors import OneLineArgumentParser, UserError


def _seed_list(text: str) -> list[int]:
    try:
        return [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of integers: {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    from gcl.experiment import EXPERIMENTS, METHODS, RESERVED_KEYS
    from gcl.resources import config_path

    presets = ", ".join(sorted(p.stem for p in config_path("preset").glob("*.yaml")))
    p = OneLineArgumentParser(prog="gcl experiment", description=(
        "Train every method of an experiment (paper: " + ", ".join(METHODS) + ") with several seeds, each run "
        "ending with its test-split evaluation, into one directory: DIR/experiment.json and "
        "DIR/<method>/s<seed>/ run directories (a method's seeds train together, as one batch). Every method "
        "gets the same config but its method group (same preset, overrides and trainer.iterations, so the same "
        "student env-steps). Running the same command again skips finished methods, resumes interrupted ones "
        "and starts the rest; a later command on the same DIR must give the same seeds, methods, preset and "
        "overrides. gcl report DIR writes the tables and figures."),
        epilog="exit status: 0 finished, or stopped at --time-limit-s (it prints the command that continues); "
               "2 bad input; 128 + signal after SIGINT/SIGTERM (checkpoints saved; the same command continues)")
    p.add_argument("name", choices=sorted(EXPERIMENTS), help="the experiment")
    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument("--seeds", type=int, default=None, metavar="N", help="seeds 0..N-1 (default 5)")
    seeds.add_argument("--seed-list", type=_seed_list, default=None, metavar="S,S,..", help="these seeds")
    p.add_argument("--out", default=None, metavar="DIR", help="the experiment directory (default runs/<name>)")
    p.add_argument("--preset", default="auto",
                   help=f"the preset of every run: {presets}, or auto (fast with CUDA, else smoke; recorded "
                        f"resolved; default auto)")
    p.add_argument("--methods", default=None, metavar="M,M,..",
                   help="the experiment's methods, a subset of its own (default: all)")
    p.add_argument("--time-limit-s", type=float, default=None, metavar="T",
                   help="after T seconds start no method and stop the one training at its next iteration "
                        "boundary with a checkpoint (leave room for building one method's trainer and its "
                        "final test); the first unfinished method trains at least one iteration")
    p.add_argument("--workers", type=int, default=1, metavar="W",
                   help="methods trained at once, each in its own process sharing the device (default 1: one "
                        "after the other in this process); their output goes to DIR/logs/<method>.log")
    p.add_argument("overrides", nargs="*", metavar="key=value",
                   help="Hydra overrides of every run (not " + ", ".join(f"{k}=" for k in RESERVED_KEYS)
                        + ": the experiment sets those)")
    return p


def main(argv: list[str]) -> int:
    from gcl.experiment import make_spec, run_experiment

    start = time.monotonic()
    args = build_parser().parse_intermixed_args(argv)
    if args.seeds is not None and args.seeds < 1:
        raise UserError(f"experiment: --seeds must be >= 1, got {args.seeds}")
    if args.time_limit_s is not None and args.time_limit_s < 0:
        raise UserError(f"experiment: --time-limit-s must be >= 0, got {args.time_limit_s}")
    if args.workers < 1:
        raise UserError(f"experiment: --workers must be >= 1, got {args.workers}")
    seeds = args.seed_list if args.seed_list is not None else list(range(5 if args.seeds is None else args.seeds))
    methods = None if args.methods is None else [m.strip() for m in args.methods.split(",") if m.strip()]
    spec = make_spec(args.name, seeds, methods, args.preset, args.overrides)
    out = args.out or f"runs/{args.name}"
    entry = run_experiment(spec, out, deadline=None if args.time_limit_s is None else start + args.time_limit_s,
                           argv=["gcl", "experiment", *argv], start=start, workers=args.workers)
    if entry["remaining"]:
        print(f"continue with: {shlex.join(entry['argv'])}")
    else:
        print(f"test results: {out}/<method>/s<seed>/eval/test.json (gcl eval {shlex.quote(out)} re-evaluates them)")
    return 128 + entry["signal"] if "signal" in entry else 0
