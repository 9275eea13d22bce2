"""``gcl bench``: measure environment and map-generator throughput.

    gcl bench env --backend mjx --num-envs 4096 --steps 1000 [--json] [--no-reference]
    gcl bench maps [--n 100000] [--json]

``env`` times :class:`barn_nav.env.BarnNavEnv` through the TorchRL API and, in the
same run (``--reference``, the default), the naive MJX reference of
:mod:`gcl.bench`, each in a fresh process; the table's last column is the
speed-up over the env. See ``docs/benchmarks.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

from gcl.errors import UserError


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gcl bench", description="measure environment throughput")
    sub = parser.add_subparsers(dest="what", required=True)
    env = sub.add_parser("env", help="env-steps/s of BarnNavEnv (and of the naive MJX reference)")
    env.add_argument("--backend", choices=("mjx", "mujoco"), default="mjx")
    env.add_argument("--num-envs", type=int, default=1024)
    env.add_argument("--steps", type=int, default=1000, help="timed control steps (after the compiling first one)")
    env.add_argument("--device", default=None, help="torch device (default: cuda if available for mjx, else cpu)")
    env.add_argument("--tasks", default="default", help="task file for the env's pool, or 'default'")
    env.add_argument("--seed", type=int, default=0)
    env.add_argument("--reference", action=argparse.BooleanOptionalAction, default=True,
                     help="also time the naive MJX reference (capsules, MJX contacts and rangefinders)")
    env.add_argument("--reference-steps", type=int, default=None,
                     help="timed steps of the naive reference (default: min(--steps, 50); it is slow)")
    env.add_argument("--json", action="store_true", help="print JSON instead of a table")
    maps = sub.add_parser("maps", help="maps/s of the map generator (with rejection)")
    maps.add_argument("--n", type=int, default=100_000)
    maps.add_argument("--seed", type=int, default=0)
    maps.add_argument("--json", action="store_true")
    return parser


def _load_tasks(spec: str):
    from barn_nav.maps import TaskSet

    if spec == "default":
        return None
    return TaskSet.load(spec).subset("all").grids


def _bench_env(args) -> int:
    from gcl.bench import format_table, run_isolated

    if args.num_envs < 1 or args.steps < 1:
        raise UserError(f"--num-envs and --steps must be at least 1 (got {args.num_envs}, {args.steps})")
    tasks = _load_tasks(args.tasks)
    common = dict(num_envs=args.num_envs, steps=args.steps, seed=args.seed, tasks=tasks)
    results = [run_isolated("env", backend=args.backend, device=args.device, **common)]
    if args.reference:
        ref_steps = args.reference_steps or min(args.steps, 50)
        results.append(run_isolated("reference", **{**common, "steps": ref_steps}))
    if args.json:
        print(json.dumps([dataclasses.asdict(r) for r in results], indent=2))
    else:
        print(format_table(results))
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
        print(json.dumps(result, indent=2))
    else:
        print("\n".join(f"{key:<14} {value:,.3f}" for key, value in result.items()))
    return 0


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    return _bench_env(args) if args.what == "env" else _bench_maps(args)
