"""``gcl bench``: measure environment and map-generator throughput.

    gcl bench env --backend mjx --num-envs 4096 [8192 ...] --steps 1000 [--json] [--no-reference]
    gcl bench parts --backend mjx --num-envs 4096 [--reps 50] [--json]
    gcl bench maps [--n 3000] [--json]
    gcl bench train [--iterations 5] [--warmup 2] [--profile 30] [--json] [key=value ...]

``env`` times the env stack ``gcl train`` steps (:func:`gcl.bench.training_stack` over a
:class:`barn_nav.env.BarnNavEnv`, through the TorchRL API) and, in the
same run (``--reference``, the default), the naive MJX reference, both benchmarks of
:mod:`barn_nav.bench`, each in a fresh process, for every ``--num-envs`` given; the
table's last column is the env's speed over each row's at the same size. ``parts``
times the pieces of one env step one by one (JAX step and its lidar, collision and
route lookup, DLPack, TensorDicts, partial resets, route-field cache; the other ways to
cast the lidar are timed by ``benchmarks/lidar_variants.py``). ``train``
times whole iterations of a ``gcl train`` config (the same ``key=value``
overrides; :func:`gcl.bench.bench_train`): collection, PPO update, curriculum.
See ``docs/benchmarks.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import json
import sys

from barn_nav.bench import REFERENCE_WARMUP_STEPS, WARMUP_STEPS
from gcl.errors import UserError


def _add_env_arguments(parser: argparse.ArgumentParser, sizes: bool = False) -> None:
    """The arguments that say which env is timed (shared by ``env`` and ``parts``); with ``sizes``,
    ``--num-envs`` takes several batch sizes."""
    parser.add_argument("--backend", choices=("mjx", "mujoco"), default="mjx")
    if sizes:
        parser.add_argument("--num-envs", type=int, nargs="+", default=[1024], help="one row (pair) per size")
    else:
        parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--device", default=None, help="torch device (default: cuda if available for mjx, else cpu)")
    parser.add_argument("--tasks", default="default", help="task file for the env's pool, or 'default'")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sim", action="append", default=[], metavar="KEY=VALUE",
                        help="a SimConfig setting of the env (repeatable), e.g. --sim max_range=5")
    parser.add_argument("--action-check", action=argparse.BooleanOptionalAction, default=True,
                        help="the env checks every action against its spec (BarnNavEnv's check_actions: one "
                             "host read per step)")


#: worlds per jitted call of the naive reference: 4096 x 5.6 MiB fits an 80 GB H100 beside the env
REFERENCE_BATCH = 4096


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gcl bench", description="measure environment throughput")
    sub = parser.add_subparsers(dest="what", required=True)
    env = sub.add_parser("env", help="env-steps/s of BarnNavEnv (and of the naive MJX reference)")
    _add_env_arguments(env, sizes=True)
    env.add_argument("--steps", type=int, default=1000, help="timed control steps (after the compiling first one)")
    env.add_argument("--warmup-steps", type=int, default=WARMUP_STEPS,
                     help=f"untimed steps after the compiling one (default {WARMUP_STEPS})")
    env.add_argument("--reference", action=argparse.BooleanOptionalAction, default=True,
                     help="also time the naive MJX reference (capsules, MJX contacts and rangefinders)")
    env.add_argument("--reference-steps", type=int, default=None,
                     help="timed steps of the naive reference (default: min(--steps, 50); it is slow)")
    env.add_argument("--reference-warmup-steps", type=int, default=REFERENCE_WARMUP_STEPS,
                     help=f"untimed steps of the reference after its compiling one (default {REFERENCE_WARMUP_STEPS})")
    env.add_argument("--reference-substeps", type=int, nargs="+", default=[None], metavar="S",
                     help="mjx.step calls per control step of the reference, one reference row each "
                          "(default: the env's SimConfig.substeps, the same collision-check rate)")
    env.add_argument("--reference-max-envs", type=int, default=None,
                     help="time the reference only up to this many envs")
    env.add_argument("--reference-batch", type=int, default=REFERENCE_BATCH,
                     help="worlds per jitted call of the reference (it needs ~5.6 MiB of GPU memory per world); "
                          f"more worlds are stepped as several calls per control step (default {REFERENCE_BATCH}; "
                          "0: all in one call)")
    env.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parts = sub.add_parser("parts", help="milliseconds per call of each part of one env step")
    _add_env_arguments(parts)
    parts.add_argument("--reps", type=int, default=50, help="timed calls per part")
    parts.add_argument("--json", action="store_true", help="print JSON instead of a table")
    maps = sub.add_parser("maps", help="maps/s of the map generator (with rejection)")
    maps.add_argument("--n", type=int, default=3000)
    maps.add_argument("--seed", type=int, default=0)
    maps.add_argument("--json", action="store_true")
    train = sub.add_parser("train", help="seconds per training iteration of a gcl train config")
    train.add_argument("--iterations", type=int, default=5, help="timed iterations")
    train.add_argument("--warmup", type=int, default=2, help="untimed iterations first (compiles)")
    train.add_argument("--profile", type=int, default=0, metavar="K",
                       help="run the timed iterations under cProfile and print the top K functions")
    train.add_argument("--json", action="store_true")
    train.add_argument("overrides", nargs="*", help="gcl train overrides (key=value), e.g. preset=fast")
    return parser


def _sim_settings(pairs: list[str]) -> dict:
    """``["max_range=5", ...]`` -> a checked ``SimConfig`` mapping (values parsed as YAML scalars)."""
    import yaml

    from barn_nav.sim.config import SettingError, SimConfig

    settings = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise UserError(f"--sim takes KEY=VALUE, got {pair!r}")
        settings[key] = yaml.safe_load(value)
    try:
        SimConfig.from_dict(settings)
    except (SettingError, TypeError, ValueError) as exc:
        raise UserError(f"--sim: {exc}") from None
    return settings


def _load_tasks(spec: str):
    from barn_nav.maps import TaskSet

    if spec == "default":
        return None
    return TaskSet.load(spec).subset("all").grids


def _bench_env(args) -> int:
    from barn_nav.bench import format_table, run_isolated
    from gcl.bench import training_stack

    if args.reference_batch < 0:
        raise UserError(f"--reference-batch must be 0 (all in one call) or positive, got {args.reference_batch}")
    if min(args.num_envs) < 1 or args.steps < 1:
        raise UserError(f"--num-envs and --steps must be at least 1 (got {args.num_envs}, {args.steps})")
    if any(s is not None and s < 1 for s in args.reference_substeps):
        raise UserError(f"--reference-substeps must be at least 1, got {args.reference_substeps}")
    if min(args.warmup_steps, args.reference_warmup_steps) < 0:
        raise UserError("--warmup-steps and --reference-warmup-steps must be at least 0")
    tasks, sim = _load_tasks(args.tasks), _sim_settings(args.sim)
    results, failures = [], []
    for num_envs in args.num_envs:
        common = dict(num_envs=num_envs, seed=args.seed, tasks=tasks)
        results.append(run_isolated("env", backend=args.backend, device=args.device, steps=args.steps, sim=sim,
                                    warmup_steps=args.warmup_steps, check_actions=args.action_check,
                                    stack=functools.partial(training_stack, seed=args.seed), **common))
        if args.reference and (args.reference_max_envs is None or num_envs <= args.reference_max_envs):
            for substeps in args.reference_substeps:
                try:
                    results.append(run_isolated("reference", steps=args.reference_steps or min(args.steps, 50),
                                                batch=args.reference_batch or None, substeps=substeps,
                                                warmup_steps=args.reference_warmup_steps, **common))
                except Exception as exc:  # e.g. out of GPU memory: report it, keep the other rows
                    failures.append({"name": "reference", "num_envs": num_envs, "error": _first_line(exc)})
    if args.json:
        _print_json(args, [dataclasses.asdict(r) for r in results] + failures)
    else:
        print(format_table(results))
        for failure in failures:
            print(f"reference, {failure['num_envs']} envs: failed ({failure['error']})")
    return 0


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"[:300]


def _bench_parts(args) -> int:
    from barn_nav.bench import format_parts, run_isolated
    from gcl.bench import training_stack

    if args.num_envs < 1 or args.reps < 1:
        raise UserError(f"--num-envs and --reps must be at least 1 (got {args.num_envs}, {args.reps})")
    parts = run_isolated("parts", backend=args.backend, num_envs=args.num_envs, reps=args.reps,
                         device=args.device, seed=args.seed, tasks=_load_tasks(args.tasks),
                         sim=_sim_settings(args.sim),
                         check_actions=args.action_check, stack=functools.partial(training_stack, seed=args.seed))
    if args.json:
        _print_json(args, [dataclasses.asdict(p) for p in parts])
    else:
        print(f"{args.backend}, {args.num_envs} envs, {args.reps} calls per part")
        print(format_parts(parts))
    return 0


def _bench_maps(args) -> int:
    try:
        from barn_nav.maps.generator import bench_maps
    except ImportError as exc:
        raise UserError(f"the map generator is not available ({exc})") from None
    if args.n < 1:
        raise UserError(f"--n must be at least 1, got {args.n}")
    result = bench_maps(n=args.n, seed=args.seed)
    if args.json:
        _print_json(args, result)
    else:
        print("\n".join(f"{key:<14} {value:,.3f}" for key, value in result.items()))
    return 0


def _bench_train(args) -> int:
    from gcl.bench import bench_train

    if args.iterations < 1 or args.warmup < 0:
        raise UserError(f"--iterations must be >= 1 and --warmup >= 0 (got {args.iterations}, {args.warmup})")
    bad = [o for o in args.overrides if "=" not in o]
    if bad:
        raise UserError(f"overrides must be key=value, got {' '.join(bad)}")
    result = bench_train(args.overrides, iterations=args.iterations, warmup=args.warmup, profile=args.profile)
    if args.json:
        _print_json(args, dataclasses.asdict(result))
        return 0
    if result.profile:
        print(result.profile)
    r = result
    seeds = f"{r.seeds} seeds, " if r.seeds > 1 else ""
    print(f"{r.method} on {r.backend} ({r.device}), {seeds}{r.num_envs} envs, {r.frames_per_iteration:,} frames/iteration, "
          f"{r.iterations} timed iterations after {r.warmup_s:.1f} s of warm-up")
    print(f"  per iteration: collect {r.collect_s:.3f} s, update {r.update_s:.3f} s, "
          f"curriculum {r.curriculum_s:.3f} s, total {r.iteration_s:.3f} s")
    print(f"  collection {r.collect_steps_per_s:,.0f} env-steps/s; training {r.train_steps_per_s:,.0f} env-steps/s")
    return 0


def _print_json(args, result) -> None:
    print(json.dumps(result, indent=2), file=args.json_out)


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    bench = {"env": _bench_env, "parts": _bench_parts, "maps": _bench_maps, "train": _bench_train}[args.what]
    if not args.json:
        return bench(args)
    # --json: stdout carries the JSON alone. What prints while the benchmark runs in this process goes to
    # stderr (mujoco.mjx prints two lines on import when its optional warp backend is missing: `bench
    # train` with the mjx backend imports it here; `env` and `parts` run their rows in child processes,
    # which redirect the same way)
    args.json_out = sys.stdout
    with contextlib.redirect_stdout(sys.stderr):
        return bench(args)
