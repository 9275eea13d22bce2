"""Top-down pictures of BARN scenes and animations of rollouts (matplotlib, Agg).

The scene (field, cylinders, start, goal, shortest path) is
:func:`barn_nav.maps.render.draw_task`; this module adds the robot and its lidar.
World frame, metres: x to the right, y up (the robot starts at the bottom of the
corridor facing +y and drives up through the obstacle field to the goal).

* :func:`draw_scene`: one picture of a task with the robot footprint, its lidar
  rays and a reference path.
* :func:`animate_rollout`: a GIF (or MP4 when ``imageio-ffmpeg`` is installed)
  of a sequence of robot poses and scans over one task.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from barn_nav import geometry as geo  # noqa: E402
from barn_nav.maps import validate_grids  # noqa: E402
from barn_nav.maps.render import RenderStyle, draw_task  # noqa: E402


@dataclasses.dataclass(frozen=True)
class RobotStyle:
    """Colours and sizes of the robot and its lidar (the scene itself is :func:`draw_task`'s)."""

    robot_color: str = "#f28c28"
    robot_edge_color: str = "#8a4200"
    ray_color: str = "#7b3fa0"
    ray_alpha: float = 0.14
    ray_width: float = 0.5
    hit_size: float = 1.6
    trail_color: str = "#f28c28"


STYLE = RobotStyle()
FIGURE = RenderStyle()


def footprint_corners(pose: np.ndarray) -> np.ndarray:
    """World corners of the robot rectangle at ``pose`` (x, y, yaw), ``[4, 2]`` metres."""
    x, y, yaw = (float(v) for v in pose)
    hl, hw = geo.ROBOT_LENGTH / 2, geo.ROBOT_WIDTH / 2
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    return local @ rot.T + np.array([x, y])


def _sim_or_default(sim):
    if sim is None:
        from barn_nav.sim.config import SimConfig

        return SimConfig()
    return sim


def ray_segments(pose: np.ndarray, ranges: np.ndarray, sim=None) -> np.ndarray:
    """Lidar rays from the laser mount to each return, ``[B, 2, 2]`` world segments (m).

    Beam directions and the mount offset come from ``sim`` (a SimConfig; defaults if ``None``).
    """
    sim = _sim_or_default(sim)
    x, y, yaw = (float(v) for v in pose)
    ranges = np.asarray(ranges, dtype=np.float64)
    if ranges.shape != (sim.num_beams,):
        raise ValueError(f"lidar scan must have shape [{sim.num_beams}], got {list(ranges.shape)}")
    ox, oy = sim.laser_offset[0], sim.laser_offset[1]
    lx = x + ox * np.cos(yaw) - oy * np.sin(yaw)
    ly = y + ox * np.sin(yaw) + oy * np.cos(yaw)
    angles = yaw + sim.beam_angles()
    ends = np.stack([lx + ranges * np.cos(angles), ly + ranges * np.sin(angles)], axis=-1)
    starts = np.broadcast_to(np.array([lx, ly]), ends.shape)
    return np.stack([starts, ends], axis=1)


class _RobotArtist:
    """The moving part of a scene (footprint, heading, rays, returns), updated in place per frame."""

    def __init__(self, ax, sim=None, style: RobotStyle = STYLE):
        self.sim = _sim_or_default(sim)
        self.rays = LineCollection([], colors=style.ray_color, linewidths=style.ray_width,
                                   alpha=style.ray_alpha, zorder=4)
        ax.add_collection(self.rays)
        (self.hits,) = ax.plot([], [], linestyle="none", marker="o", markersize=style.hit_size,
                               color=style.ray_color, zorder=5)
        self.body = Polygon(np.zeros((4, 2)), closed=True, facecolor=style.robot_color,
                            edgecolor=style.robot_edge_color, linewidth=1.0, zorder=7)
        ax.add_patch(self.body)
        (self.heading,) = ax.plot([], [], color=style.robot_edge_color, linewidth=1.2, zorder=8)

    def update(self, pose: np.ndarray, lidar: np.ndarray | None) -> None:
        x, y, yaw = (float(v) for v in pose)
        self.body.set_xy(footprint_corners(pose))
        tip = geo.ROBOT_LENGTH / 2
        self.heading.set_data([x, x + tip * np.cos(yaw)], [y, y + tip * np.sin(yaw)])
        if lidar is None:
            self.rays.set_segments([])
            self.hits.set_data([], [])
            return
        segments = ray_segments(pose, lidar, self.sim)
        self.rays.set_segments(segments)
        hit = np.asarray(lidar) < self.sim.max_range - 1e-3
        self.hits.set_data(segments[hit, 1, 0], segments[hit, 1, 1])


def draw_scene(grid, pose=None, lidar=None, sim=None, path=None, ax=None, title: str | None = None):
    """Draw one scene top-down and return the matplotlib ``Axes``.

    Args:
        grid: the task, ``[30, 30]`` bool.
        pose: robot pose (x m, y m, yaw rad), ``[3]``; ``None`` draws no robot.
        lidar: ranges of one scan, ``[B]`` metres (needs ``pose``); beams span the
            ``sim`` field of view counter-clockwise from its right edge.
        sim: the :class:`~barn_nav.sim.config.SimConfig` of the scan (default settings if ``None``).
        path: a reference path, ``[n, 2]`` world (x, y) metres.
        ax: axes to draw into; a new figure is made if ``None``.
        title: axes title.
    """
    grid = validate_grids(grid)[0]
    ax = draw_task(grid, ax=ax, path=path, title=title, style=FIGURE)
    if pose is not None:
        _RobotArtist(ax, sim).update(np.asarray(pose), None if lidar is None else np.asarray(lidar))
    elif lidar is not None:
        raise ValueError("draw_scene: lidar rays need the robot pose")
    return ax


def save_scene(out_path, grid, **kwargs) -> Path:
    """:func:`draw_scene` into a new figure and write it to ``out_path`` (PNG, SVG, PDF ...)."""
    fig, ax = plt.subplots(figsize=FIGURE.figsize, dpi=FIGURE.dpi)
    draw_scene(grid, ax=ax, **kwargs)
    fig.tight_layout()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path)
    plt.close(fig)
    return out_path


def _has_ffmpeg() -> bool:
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return False
    return True


def animate_rollout(grid, poses, lidars, out_path, fps: float = 10.0, sim=None, path=None,
                    title: str | None = None) -> Path:
    """Write an animation of a rollout over one task.

    Args:
        grid: the task, ``[30, 30]`` bool.
        poses: robot poses per frame, ``[T, 3]`` (x m, y m, yaw rad).
        lidars: scans per frame, ``[T, B]`` metres, or ``None`` for no rays.
        out_path: ``.gif`` (imageio + Pillow) or ``.mp4`` (needs ``imageio-ffmpeg``).
        fps: frames per second.
        sim: the :class:`~barn_nav.sim.config.SimConfig` of the scans.
        path: a reference path drawn under the robot, ``[n, 2]``.
        title: figure title; the frame's time is appended.

    Returns the written path.
    """
    import imageio.v3 as iio

    out_path = Path(out_path)
    suffix = out_path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"{out_path}: animations are written as .gif or .mp4")
    if suffix == ".mp4" and not _has_ffmpeg():
        raise ValueError(f"{out_path}: writing MP4 needs the imageio-ffmpeg package; write a .gif instead")
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if lidars is not None:
        lidars = np.asarray(lidars, dtype=np.float64)
        if lidars.shape[0] != poses.shape[0]:
            raise ValueError(f"animate_rollout: {poses.shape[0]} poses but {lidars.shape[0]} scans")
    if fps <= 0:
        raise ValueError(f"animate_rollout: fps must be positive, got {fps}")

    fig, ax = plt.subplots(figsize=FIGURE.figsize, dpi=FIGURE.dpi)
    draw_scene(grid, ax=ax, path=path)
    ax.plot(poses[:, 0], poses[:, 1], color=STYLE.trail_color, linewidth=0.8, alpha=0.6, zorder=4)
    robot = _RobotArtist(ax, sim)
    def caption(t: int) -> str:
        return f"{title + '  ' if title else ''}step {t}"

    label = ax.set_title(caption(poses.shape[0] - 1), fontsize=9)
    fig.tight_layout()
    frames = []
    for t in range(poses.shape[0]):
        robot.update(poses[t], None if lidars is None else lidars[t])
        label.set_text(caption(t))
        fig.canvas.draw()
        frames.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
    plt.close(fig)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        iio.imwrite(out_path, np.stack(frames), extension=".gif", duration=1000.0 / fps, loop=0)
    else:
        iio.imwrite(out_path, np.stack(frames), extension=".mp4", fps=fps)
    return out_path
