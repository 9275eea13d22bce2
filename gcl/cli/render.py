"""``gcl render``: draw a scene or animate a rollout.

    gcl render scene FILE --index I --out scene.png
    gcl render rollout FILE --index I --steps T --policy forward|random --out rollout.gif

``FILE`` is a task file (``.npz``) or ``default`` (the default 300-map set). The
scene picture shows the robot at the start with its first lidar scan and the
task's shortest path when the file has one. The rollout drives
:class:`barn_nav.env.BarnNavEnv` on the ``mujoco`` backend with a simple policy
until the episode ends or ``--steps`` steps have passed.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from gcl.errors import UserError

POLICIES = ("forward", "random")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gcl render", description="draw a scene or animate a rollout")
    sub = parser.add_subparsers(dest="what", required=True)
    for name, help_text, default_out in (
        ("scene", "top-down picture of one task (PNG/SVG/PDF)", "scene.png"),
        ("rollout", "animation of a rollout over one task (GIF, or MP4 with imageio-ffmpeg)", "rollout.gif"),
    ):
        cmd = sub.add_parser(name, help=help_text)
        cmd.add_argument("file", help="task file (.npz) or 'default'")
        cmd.add_argument("--index", type=int, default=0, help="task index in the file")
        cmd.add_argument("--out", default=default_out, help=f"output file (default {default_out})")
    rollout = sub.choices["rollout"]
    rollout.add_argument("--steps", type=int, default=200, help="most control steps to run")
    rollout.add_argument("--policy", choices=POLICIES, default="forward",
                         help="forward: full speed straight ahead; random: uniform actions")
    rollout.add_argument("--fps", type=float, default=10.0)
    rollout.add_argument("--seed", type=int, default=0, help="seed of the random policy")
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


def rollout(grid: np.ndarray, steps: int, policy: str, seed: int = 0) -> tuple[np.ndarray, np.ndarray, str]:
    """Drive one episode on ``grid`` (mujoco backend): ``(poses [T+1, 3], lidars [T+1, B], outcome)``."""
    import torch

    from barn_nav.env import BarnNavEnv
    from tensordict import TensorDict

    env = BarnNavEnv(num_envs=1, backend="mujoco", tasks=grid[None], seed=seed)
    td = env.reset(TensorDict({"task": torch.as_tensor(grid[None])}, batch_size=[1])).exclude("task")
    low, high = env.action_spec.space.low, env.action_spec.space.high
    gen = torch.Generator().manual_seed(seed)
    poses, lidars = [td["pose"][0].numpy().copy()], [td["lidar"][0].numpy().copy()]
    outcome = f"time out after {steps} steps"
    for t in range(steps):
        if policy == "forward":
            action = torch.tensor([[env.sim.v_max, 0.0]])
        else:
            action = low + (high - low) * torch.rand(1, 2, generator=gen)
        td["action"] = action
        nxt = env.step(td)["next"]
        poses.append(nxt["pose"][0].numpy().copy())
        lidars.append(nxt["lidar"][0].numpy().copy())
        if nxt["done"].any():
            what = "success" if nxt["success"].any() else "collision" if nxt["collision"].any() else "time limit"
            outcome = f"{what} at step {t + 1}"
            break
        td = nxt.exclude("reward", "done", "terminated", "truncated")
    env.close()
    return np.stack(poses), np.stack(lidars), outcome


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    from barn_nav import render
    from barn_nav.sim.config import SimConfig

    grid, path, name = load_task(args.file, args.index)
    out = Path(args.out)
    sim = SimConfig()
    if args.what == "scene":
        pose, lidar = start_scan(grid, sim)
        render.save_scene(out, grid, pose=pose, lidar=lidar, sim=sim, path=path, title=f"{name} (#{args.index})")
        print(f"wrote {out}")
        return 0
    if args.steps < 1:
        raise UserError(f"--steps must be at least 1, got {args.steps}")
    if args.fps <= 0:
        raise UserError(f"--fps must be positive, got {args.fps}")
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise UserError(f"{out}: rollouts are written as .gif or .mp4")
    poses, lidars, outcome = rollout(grid, args.steps, args.policy, args.seed)
    try:
        render.animate_rollout(grid, poses, lidars, out, fps=args.fps, sim=sim, path=path,
                               title=f"{name} {args.policy}")
    except ValueError as exc:  # e.g. MP4 without imageio-ffmpeg
        raise UserError(str(exc)) from None
    print(f"wrote {out} ({len(poses)} frames, {outcome})")
    return 0
