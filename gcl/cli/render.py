"""``gcl render``: draw a scene or animate a rollout.

    gcl render scene FILE --index I --out scene.png
    gcl render rollout FILE --index I [--steps T] --policy forward|random --out rollout.gif
    gcl render rollout RUN [--tasks FILE] --index I [--steps T] --out rollout.gif

``FILE`` is a task file (``.npz``) or ``default`` (the default 300-map set); ``RUN`` is a
run directory or checkpoint file, whose trained student drives (deterministic actions, as
in ``gcl eval``) on task ``I`` of ``--tasks FILE`` (default: the run's own task set), with
the run's env settings. The scene picture shows the robot at the start with its first
lidar scan and the task's shortest path when the file has one. A rollout drives
:class:`barn_nav.env.BarnNavEnv` on the ``mujoco`` backend until the episode ends or
``--steps`` steps have passed (default: the episode's time limit for the student, 200
steps for the simple policies).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from gcl.errors import OneLineArgumentParser, UserError

POLICIES = ("forward", "random", "student")
#: most steps of a ``forward``/``random`` rollout without ``--steps``
SIMPLE_POLICY_STEPS = 200


def _parser() -> argparse.ArgumentParser:
    parser = OneLineArgumentParser(prog="gcl render", description="draw a scene or animate a rollout")
    sub = parser.add_subparsers(dest="what", required=True, parser_class=OneLineArgumentParser)
    scene = sub.add_parser("scene", help="top-down picture of one task (PNG/SVG/PDF)")
    scene.add_argument("file", help="task file (.npz) or 'default'")
    rollout = sub.add_parser("rollout", help="animation of a rollout over one task (GIF, or MP4 with imageio-ffmpeg)")
    rollout.add_argument("target", help="task file (.npz) or 'default' for the forward/random policies; "
                                        "a run directory or checkpoint (.pt) for its trained student")
    rollout.add_argument("--tasks", metavar="FILE",
                         help="with a run: the task file (.npz or 'default') holding task --index "
                              "(default: the run's own task set)")
    for cmd, default_out in ((scene, "scene.png"), (rollout, "rollout.gif")):
        cmd.add_argument("--index", type=int, default=0, help="task index in the file")
        cmd.add_argument("--out", default=default_out, help=f"output file (default {default_out})")
    rollout.add_argument("--steps", type=int, default=None,
                         help=f"most control steps to run (default: the episode's time limit for the student, "
                              f"{SIMPLE_POLICY_STEPS} for forward/random)")
    rollout.add_argument("--policy", choices=POLICIES, default=None,
                         help="forward: full speed straight ahead; random: uniform actions; student: the "
                              "run's trained student (the default, and the only choice, with a run)")
    rollout.add_argument("--fps", type=float, default=10.0)
    rollout.add_argument("--seed", type=int, default=0, help="seed of the env and the random policy")
    return parser


def load_task(file: str, index: int):
    """``(grid [30, 30] bool, path [n, 2], name)`` of task ``index`` of ``file`` or the default set."""
    from barn_nav.maps.dataset import resolve_taskset

    tasks = resolve_taskset(file)
    source = "the default task set" if file == "default" else file
    if not 0 <= index < len(tasks):
        raise UserError(f"{source}: task index {index} out of range (it has {len(tasks)} tasks)")
    return tasks.grids[index], tasks.path(index), str(tasks.names[index])


def start_scan(grid: np.ndarray, sim) -> tuple[np.ndarray, np.ndarray]:
    """Robot pose at the start ``[3]`` and its exact lidar scan ``[B]`` (m) in ``grid``'s world."""
    from barn_nav import geometry as geo
    from barn_nav.sim.lidar import ray_circle_ranges_np

    pose = np.array([*geo.START_XY, geo.START_YAW])
    ox, oy = sim.laser_offset[0], sim.laser_offset[1]
    c, s = np.cos(pose[2]), np.sin(pose[2])
    origin = pose[None, :2] + np.array([[c * ox - s * oy, s * ox + c * oy]])
    ranges = ray_circle_ranges_np(origin, pose[None, 2], geo.scene_cylinders(grid), sim.beam_angles(),
                                  geo.CYLINDER_RADIUS, sim.max_range)
    return pose, ranges[0]


def simple_policy(name: str, env, seed: int = 0):
    """``td -> action [1, 2]`` of the ``forward`` (full speed ahead) or ``random`` (uniform) policy."""
    import torch

    low, high = env.action_spec.space.low, env.action_spec.space.high
    gen = torch.Generator().manual_seed(seed)
    if name == "forward":
        return lambda td: torch.tensor([[env.sim.v_max, 0.0]])
    return lambda td: low + (high - low) * torch.rand(1, 2, generator=gen)


def rollout(env, grid: np.ndarray, steps: int, act) -> tuple[np.ndarray, np.ndarray, str]:
    """Drive one episode of a one-env ``env`` on ``grid``: ``(poses [T+1, 3], lidars [T+1, B], outcome)``.

    Args:
        env: a :class:`barn_nav.env.BarnNavEnv` with ``num_envs == 1``.
        grid: ``[30, 30]`` bool, the task.
        steps: most control steps.
        act: ``td -> action [1, 2]`` (e.g. :func:`simple_policy`, or a student actor's ``action``).
    """
    import torch
    from tensordict import TensorDict

    td = env.reset(TensorDict({"task": torch.as_tensor(grid[None])}, batch_size=[1], device=env.device))
    td = td.exclude("task")
    poses, lidars = [td["pose"][0].cpu().numpy().copy()], [td["lidar"][0].cpu().numpy().copy()]
    outcome = f"time out after {steps} steps"
    for t in range(steps):
        td["action"] = act(td).to(env.device)
        nxt = env.step(td)["next"]
        poses.append(nxt["pose"][0].cpu().numpy().copy())
        lidars.append(nxt["lidar"][0].cpu().numpy().copy())
        if nxt["done"].any():
            what = "success" if nxt["success"].any() else "collision" if nxt["collision"].any() else "time limit"
            outcome = f"{what} at step {t + 1}"
            break
        td = nxt.exclude("reward", "done", "terminated", "truncated")
    return np.stack(poses), np.stack(lidars), outcome


def _is_run(target: str) -> bool:
    """Whether a rollout's target is a run (directory or ``.pt`` checkpoint) rather than a task file."""
    path = Path(target)
    if target != "default" and not path.exists():
        raise UserError(f"{target}: no such task file, run directory or checkpoint")
    return path.is_dir() or path.suffix == ".pt"


def _rollout_setup(args):
    """``(env config, actor state or None, task file, policy name)`` of a rollout command."""
    if not _is_run(args.target):
        if args.tasks is not None:
            raise UserError(f"render: --tasks goes with a run directory or checkpoint, not the task file {args.target}")
        if args.policy == "student":
            raise UserError("render: --policy student needs a run directory or checkpoint in place of the task file")
        return {"backend": "mujoco"}, None, args.target, args.policy or "forward"
    if args.policy not in (None, "student"):
        raise UserError(f"render: --policy {args.policy} drives on a task file (gcl render rollout FILE ...); "
                        f"a run's rollout is its student's")
    from gcl.cli.eval import run_config

    cfg, state, _ = run_config(args.target, with_student=True)
    tasks = args.tasks if args.tasks is not None else cfg.env.get("taskset") or "default"
    env_cfg = {**cfg.env, "backend": "mujoco", "device": None}  # one env: the CPU reference simulator
    return env_cfg, (cfg.model, state["student"]["actor"]), str(tasks), "student"


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    from barn_nav import render
    from barn_nav.sim.config import SimConfig

    out = Path(args.out)
    if args.what == "scene":
        grid, path, name = load_task(args.file, args.index)
        sim = SimConfig()
        pose, lidar = start_scan(grid, sim)
        render.save_scene(out, grid, pose=pose, lidar=lidar, sim=sim, path=path, title=f"{name} (#{args.index})")
        print(f"wrote {out}")
        return 0
    if args.steps is not None and args.steps < 1:
        raise UserError(f"--steps must be at least 1, got {args.steps}")
    if args.fps <= 0:
        raise UserError(f"--fps must be positive, got {args.fps}")
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise UserError(f"{out}: rollouts are written as .gif or .mp4")
    env_cfg, student, task_file, policy = _rollout_setup(args)
    grid, path, name = load_task(task_file, args.index)

    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from gcl.env_factory import make_base_env
    from gcl.evaluate import load_actor

    env = make_base_env(env_cfg, 1, grid[None], args.seed)
    try:
        if student is None:
            act = simple_policy(policy, env, args.seed)
            steps = args.steps or SIMPLE_POLICY_STEPS
        else:
            actor = load_actor(*student, env)
            act = lambda td: actor(td)["action"]  # noqa: E731
            steps = args.steps or env.sim.max_steps
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            poses, lidars, outcome = rollout(env, grid, steps, act)
    finally:
        env.close()
    try:
        render.animate_rollout(grid, poses, lidars, out, fps=args.fps, sim=env.sim, path=path,
                               title=f"{name} {policy}")
    except ValueError as exc:  # e.g. MP4 without imageio-ffmpeg
        raise UserError(str(exc)) from None
    print(f"wrote {out} ({len(poses)} frames, {outcome})")
    return 0
