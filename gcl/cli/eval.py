"""``gcl eval [RUN_DIR_OR_CHECKPOINT] [--split test|train|val] [--episodes-per-map K] [--json] [--policy random] [--actions sampled]``.

Evaluates a trained student (deterministic actions, or with ``--actions sampled``
actions drawn from its distribution as in training) or the random reference
policy on every map of a split, with the run's own env settings and task set.
Prints a markdown table (or JSON with ``--json``); when the target is a run
directory the result is also written to ``<run>/eval/<split>[_random][_sampled].{json,md}``.
``--policy random`` needs no run: without a target it uses the default config.
"""

from __future__ import annotations

import argparse

from gcl.errors import UserError


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2 (through run_guarded)
        raise UserError(f"eval: {message}")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="gcl eval", description=__doc__.split("\n\n")[1])
    p.add_argument("target", nargs="?", help="a run directory or a checkpoint file (.pt)")
    p.add_argument("--split", choices=("test", "train", "val"), default="test")
    p.add_argument("--episodes-per-map", type=int, default=1, metavar="K")
    p.add_argument("--policy", choices=("student", "random"), default="student")
    p.add_argument("--actions", choices=("deterministic", "sampled"), default="deterministic",
                   help="the student's deterministic action (default) or actions sampled from its "
                        "distribution, as in training")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--seed", type=int, default=0, help="env seed (and the random policy's)")
    return p


def _config_of(args):
    from omegaconf import OmegaConf

    from gcl.runs import load_checkpoint, resolve_checkpoint

    if args.target is None:
        if args.policy != "random":
            raise UserError("eval: give a run directory or checkpoint (only --policy random runs without one)")
        from gcl.cli.train import compose_config, resolve_auto_preset

        return compose_config(resolve_auto_preset([])), None, None
    ckpt_path, run = resolve_checkpoint(args.target)
    state = load_checkpoint(ckpt_path) if args.policy == "student" else None
    if run is not None:
        cfg = OmegaConf.load(run.config)
    elif state is not None:
        cfg = OmegaConf.create(state["config"])
    else:
        cfg = OmegaConf.create(load_checkpoint(ckpt_path)["config"])
    return cfg, state, run


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    if args.episodes_per_map < 1:
        raise UserError(f"eval: --episodes-per-map must be >= 1, got {args.episodes_per_map}")
    import torch
    from torchrl.collectors import RandomPolicy

    from gcl.evaluate import evaluate, load_taskset, make_base_env, task_splits
    from gcl.models import make_agent_modules

    cfg, state, run = _config_of(args)
    tasks = task_splits(load_taskset(cfg.env.get("taskset")), float(cfg.env.val_fraction),
                        int(cfg.env.val_seed))[args.split]
    env = make_base_env(cfg.env, len(tasks) * args.episodes_per_map, tasks.grids, args.seed)
    if args.policy == "random":
        torch.manual_seed(args.seed)
        policy = RandomPolicy(env.action_spec)
    else:
        policy, _ = make_agent_modules(cfg.model, env)
        policy.load_state_dict(state["student"]["actor"])
        policy = policy.to(env.device)
    try:
        sampled = args.actions == "sampled" and args.policy == "student"
        if sampled:
            torch.manual_seed(args.seed)
        result = evaluate(policy, env, tasks, args.episodes_per_map, args.split,
                          f"{args.policy} (sampled actions)" if sampled else args.policy, deterministic=not sampled)
    finally:
        env.close()
    if run is not None:
        stem = args.split if args.policy == "student" else f"{args.split}_{args.policy}"
        result.save(run.eval_dir, f"{stem}_sampled" if sampled else stem)
    print(result.to_json() if args.json else result.to_markdown(), end="" if not args.json else "\n")
    return 0
