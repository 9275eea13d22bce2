"""``gcl report``: the tables, figures and markdown report of a paper experiment.

    gcl report EXPERIMENT_DIR [--out DIR] [--name NAME] [--title TITLE]

``EXPERIMENT_DIR`` is what ``gcl experiment paper`` writes: ``<method>/s<seed>/`` run
directories and ``experiment.json``. The report is ``DIR/NAME.md`` with its figures in
``DIR/NAME/*.png`` (linked by relative paths) and every number in ``DIR/NAME.json``; the
defaults are ``EXPERIMENT_DIR/report`` and ``results``, so ``--out docs`` writes
``docs/results.md`` and ``docs/results/*.png``. ``--title`` is the markdown's heading (say what the
experiment is when it is not the paper's full-budget run). What it holds: :mod:`gcl.report`.
"""

from __future__ import annotations

import argparse

from gcl.errors import OneLineArgumentParser

DESCRIPTION = (
    "Write the report of an experiment directory (gcl experiment paper's <method>/s<seed>/ runs and "
    "experiment.json): Table II and III beside the paper's numbers, which of the paper's orderings hold, "
    "the curriculum-progression, learning-curve, environment and per-difficulty figures, and the hardware, "
    "commit, commands and wall times. Writes DIR/NAME.md, its figures DIR/NAME/*.png (relative links, so DIR "
    "can be copied as it is: --out docs gives docs/results.md and docs/results/*.png) and the numbers "
    "DIR/NAME.json. Methods and seeds not run or unfinished are listed as missing (the tables count finished "
    "runs only); a GCL run without task snapshots (media/tasks_<pct>.npz) leaves the environment figure out."
)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineArgumentParser(prog="gcl report", description=DESCRIPTION)
    p.add_argument("experiment", metavar="EXPERIMENT_DIR", help="the experiment directory")
    p.add_argument("--out", metavar="DIR", default=None, help="where the report goes (default EXPERIMENT_DIR/report)")
    p.add_argument("--name", default="results",
                   help="the report's file name: DIR/NAME.md, DIR/NAME.json, figures in DIR/NAME/ (default results)")
    p.add_argument("--title", default=None,
                   help="the markdown's heading (default: the paper experiment's, gcl.report.REPORT_TITLE)")
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    from gcl.report import load_experiment, write_report

    exp = load_experiment(args.experiment)
    md = write_report(exp, args.out, args.name, args.title)
    missing = exp.missing_methods
    print(f"report: {md} ({len(exp.all_runs())} runs of {len(exp.runs)} methods"
          + (f"; not run: {', '.join(missing)}" if missing else "") + ")")
    return 0
