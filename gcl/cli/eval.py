"""``gcl eval``: evaluate a trained student, or the random policy, on every map of a split.

Usage::

    gcl eval RUN [--split test|train|val|all] [--episodes-per-map K] [--json] [--actions sampled]
    gcl eval RUN --tasks FILE [--split all|train|test]
    gcl eval [RUN] --policy random [--tasks FILE] [--split ...]
    gcl eval RUN|DIR [RUN|DIR ...] [same options]

``RUN`` is a run directory or a checkpoint file. Without ``--tasks`` the maps are a split of
the run's own task set (``val`` is the share of its train split held out during training).
With ``--tasks FILE`` they are a split of any task file (``gcl maps import`` writes one), by
default its test split when it has one, else the whole file. The env settings are the run's.
The result names the task set and split. It is printed as a markdown table (or JSON), and for
a run directory also written to ``RUN/eval/<split>[_random][_sampled].{json,md}``, or with
``--tasks`` to ``RUN/eval/<file stem>/<split>[_random][_sampled].{json,md}``.

Several targets, or a directory of runs, evaluate every run as above (each result written into
its run) and print one row per run and the mean +- std (sample standard deviation) across runs
of each group: an experiment directory (``gcl experiment``; ``experiment.json``) groups its runs
by method, another directory of runs (a batched run's ``DIR/s<seed>``, or ``DIR/<group>/<run>``)
by the folder under it, and runs given one by one form one group, ``runs``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gcl.errors import OneLineArgumentParser, UserError

DESCRIPTION = (
    "Evaluate a trained student (its deterministic actions, or actions sampled from its distribution "
    "as in training with --actions sampled) or the random reference policy on every map of a split. "
    "Without --tasks the maps are a split of the run's own task set; with --tasks FILE any task file "
    "(e.g. one written by gcl maps import), by default its test split when it has one, else the whole "
    "file. Prints a markdown table (or JSON with --json); for a run directory the result is also "
    "written to RUN/eval/<split>[_random][_sampled].{json,md}, or with --tasks to "
    "RUN/eval/<file stem>/<split>[_random][_sampled].{json,md}. --policy random needs no run: without "
    "one it uses the default config. Several runs, or a directory of runs (an experiment directory: "
    "grouped by method), print one row per run and the mean +- std across the runs of each group."
)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineArgumentParser(prog="gcl eval", description=DESCRIPTION)
    p.add_argument("targets", nargs="*", metavar="RUN",
                   help="run directories, checkpoint files (.pt), or directories of runs (an experiment)")
    p.add_argument("--tasks", metavar="FILE",
                   help="evaluate on this task file (.npz, or 'default') instead of the run's own task set")
    p.add_argument("--split", choices=("test", "train", "val", "all"), default=None,
                   help="the maps to evaluate on (default: test; with --tasks, test when the file has a "
                        "test split, else all); val exists only in the run's own task set")
    p.add_argument("--episodes-per-map", type=int, default=1, metavar="K")
    p.add_argument("--policy", choices=("student", "random"), default="student")
    p.add_argument("--actions", choices=("deterministic", "sampled"), default="deterministic",
                   help="the student's deterministic action (default) or actions sampled from its "
                        "distribution, as in training")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--seed", type=int, default=0, help="env seed (and the random policy's)")
    return p


def run_config(target: str | None, with_student: bool):
    """``(config, checkpoint state or None, RunDir or None)`` of a run directory or checkpoint.

    ``target=None`` gives the default config (``with_student`` must then be false). The
    checkpoint is read only when ``with_student`` or when no ``config.yaml`` sits beside it.
    Missing or foreign files raise :class:`UserError`.
    """
    from omegaconf import OmegaConf

    from gcl.runs import load_checkpoint, resolve_checkpoint

    if target is None:
        if with_student:
            raise UserError("give a run directory or checkpoint (only --policy random runs without one)")
        from gcl.config import compose

        return compose(), None, None
    ckpt_path, run = resolve_checkpoint(target)
    state = load_checkpoint(ckpt_path) if with_student else None
    if run is not None:
        cfg = OmegaConf.load(run.config)
    else:
        cfg = OmegaConf.create((state or load_checkpoint(ckpt_path))["config"])
    return cfg, state, run


def file_split(tasks, split: str | None, source: str):
    """``(split name, maps)`` of a task file for ``gcl eval --tasks``.

    ``split=None`` picks ``test`` when the file has test maps, else ``all``. An empty split
    raises :class:`UserError` naming the file and its split counts.
    """
    if split == "val":
        raise UserError("eval: --split val is the run's own held-out share of its train split; "
                        "with --tasks use all, train or test")
    if split is None:
        split = "test" if (tasks.split == 1).any() else "all"
    sub = tasks.subset(split)
    if len(sub) == 0:
        counts = {name: int((tasks.split == code).sum()) for name, code in (("train", 0), ("test", 1), ("none", -1))}
        raise UserError(f"{source}: the task set has no {split} split ({counts['train']} train, {counts['test']} "
                        f"test, {counts['none']} unassigned maps); use --split all, or give the file a split "
                        f"with gcl maps import --split")
    return split, sub


def run_groups(targets: list[str]) -> list[tuple[str, list[str]]]:
    """``[(group, [run directory or checkpoint, ...]), ...]`` of ``gcl eval``'s targets, in order.

    A run directory (``config.yaml``) or a checkpoint file is one run of the group ``runs``; an
    experiment directory gives its runs by method (:func:`gcl.experiment.experiment_runs`); another
    directory its runs ``DIR/<run>`` (group: the directory's name) and ``DIR/<group>/<run>``.
    A directory without runs raises :class:`UserError`.
    """
    from gcl.experiment import EXPERIMENT_FILE, experiment_runs, run_order

    groups: dict[str, list[str]] = {}
    for target in targets:
        path = Path(target)
        if not path.is_dir() or (path / "config.yaml").is_file():
            groups.setdefault("runs", []).append(target)
        elif (path / EXPERIMENT_FILE).is_file():
            for method, runs in experiment_runs(path).items():
                groups.setdefault(method, []).extend(str(r.root) for r in runs)
        else:
            direct = sorted((p.parent for p in path.glob("*/config.yaml")), key=run_order)
            nested = sorted((p.parent for p in path.glob("*/*/config.yaml")), key=lambda p: (p.parent.name, run_order(p)))
            if not direct and not nested:
                raise UserError(f"{path}: not a run directory (no config.yaml) and no run directories under it")
            if direct:
                groups.setdefault(path.resolve().name, []).extend(str(p) for p in direct)
            for run in nested:
                groups.setdefault(run.parent.name, []).append(str(run))
    return [(group, list(dict.fromkeys(runs))) for group, runs in groups.items()]


def evaluate_target(target: str | None, args: argparse.Namespace):
    """``(EvalResult, RunDir or None)``: one run (or the random policy) evaluated as ``args`` say; the result
    is written into the run directory (``eval/...``) when there is one."""
    import torch
    from torchrl.collectors import RandomPolicy

    from gcl.env_factory import load_taskset, make_base_env, task_splits
    from gcl.evaluate import evaluate, load_actor

    cfg, state, run = run_config(target, with_student=args.policy == "student")
    if args.tasks is not None:
        from barn_nav.maps.dataset import resolve_taskset

        split, tasks = file_split(resolve_taskset(args.tasks), args.split, args.tasks)
        source = args.tasks
    else:
        split = args.split or "test"
        own = load_taskset(cfg.env.get("taskset"))
        tasks = own if split == "all" else task_splits(own, float(cfg.env.val_fraction), int(cfg.env.val_seed))[split]
        source = cfg.env.get("taskset") or "default"
    env = make_base_env(cfg.env, len(tasks) * args.episodes_per_map, tasks.grids, args.seed)
    try:
        if args.policy == "random":
            torch.manual_seed(args.seed)
            policy = RandomPolicy(env.action_spec)
        else:
            policy = load_actor(cfg.model, state["student"]["actor"], env)
        sampled = args.actions == "sampled" and args.policy == "student"
        if sampled:
            torch.manual_seed(args.seed)
        result = evaluate(policy, env, tasks, args.episodes_per_map, split,
                          f"{args.policy} (sampled actions)" if sampled else args.policy,
                          deterministic=not sampled, tasks_name=str(source))
    finally:
        env.close()
    if run is not None:
        stem = split if args.policy == "student" else f"{split}_{args.policy}"
        out_dir = run.eval_dir if args.tasks is None else run.eval_dir / Path(args.tasks).stem
        result.save(out_dir, f"{stem}_sampled" if sampled else stem)
    return result, run


def _mean_std(stats) -> str:
    from gcl.evaluate import _cell

    if stats["n"] < 2:
        return _cell(stats["mean"])
    return f"{_cell(stats['mean'])} ± {_cell(stats['std'])}"


def runs_markdown(rows: list[tuple[str, str, object]], groups: dict[str, dict]) -> str:
    """The table of several runs: ``rows`` ``(group, run, EvalResult)``, then each group's mean ± std."""
    from gcl.evaluate import METRIC_NAMES, _cell

    first = rows[0][2]
    sources = ", ".join(f"`{t}`" for t in dict.fromkeys(r.tasks for _, _, r in rows))
    head = (f"Evaluation of {len(rows)} runs on {sources} split `{first.split}` (episodes per map: "
            f"{first.episodes_per_map}), policy `{first.policy}`; mean ± std (n - 1) across the runs of each group\n\n")
    lines = ["| Group | Run | Episodes | " + " | ".join(METRIC_NAMES.values()) + " |",
             "|---|---|---:|" + "---:|" * len(METRIC_NAMES)]
    for group, stats in groups.items():
        for g, run, result in rows:
            if g == group:
                lines.append(f"| {g} | {run} | {result.summary['episodes']} | "
                             + " | ".join(_cell(result.summary[k]) for k in METRIC_NAMES) + " |")
        n = sum(g == group for g, _, _ in rows)
        lines.append(f"| **{group}** | mean ± std of {n} runs | | "
                     + " | ".join(_mean_std(stats[k]) for k in METRIC_NAMES) + " |")
    return head + "\n".join(lines) + "\n"


def runs_json(rows: list[tuple[str, str, object]], groups: dict[str, dict]) -> str:
    """The JSON of several runs: each run's summary (its per-episode outcomes are in its ``eval/``) and each
    group's ``{metric: {mean, std, n}}`` (undefined values: ``null``)."""
    import json

    from gcl.evaluate import _finite_or_none

    first = rows[0][2]
    return json.dumps({
        "split": first.split, "policy": first.policy, "episodes_per_map": first.episodes_per_map,
        "runs": [{"group": g, "run": run, "tasks": r.tasks, "summary": _finite_or_none(r.summary)}
                 for g, run, r in rows],
        "groups": {g: {k: _finite_or_none(st) for k, st in stats.items()} for g, stats in groups.items()},
    }, indent=2)


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    if args.episodes_per_map < 1:
        raise UserError(f"eval: --episodes-per-map must be >= 1, got {args.episodes_per_map}")
    groups = run_groups(args.targets)
    if len(args.targets) <= 1 and [g for g, _ in groups] in ([], ["runs"]):  # one run, or the random policy alone
        result, _ = evaluate_target(args.targets[0] if args.targets else None, args)
        print(result.to_json() if args.json else result.to_markdown(), end="" if not args.json else "\n")
        return 0
    from gcl.experiment import aggregate
    from gcl.runs import resolve_checkpoint

    for _, runs in groups:  # every target is a run with a checkpoint, before any is evaluated
        for run in runs:
            resolve_checkpoint(run)
    rows = [(group, run, evaluate_target(run, args)[0]) for group, runs in groups for run in runs]
    stats = {group: aggregate([r.summary for g, _, r in rows if g == group]) for group, _ in groups}
    print(runs_json(rows, stats) if args.json else runs_markdown(rows, stats), end="\n" if args.json else "")
    return 0
