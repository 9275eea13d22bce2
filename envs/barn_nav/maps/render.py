"""Top-down drawing of one BARN task: cylinders to scale, corridor, start, goal and path.

Uses matplotlib's Agg backend (no display needed). World frame, metres: x to the
right, y up (the robot drives up from the corridor through the field to the goal).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.collections import PatchCollection  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

import numpy as np  # noqa: E402

from barn_nav.geometry import (  # noqa: E402
    CELL,
    CYLINDER_RADIUS,
    FIELD_X0,
    FIELD_Y0,
    FIXED_CYLINDERS,
    GOAL_RADIUS,
    GOAL_XY,
    GRID_SIZE,
    START_XY,
    grid_to_cylinders,
)


@dataclasses.dataclass(frozen=True)
class RenderStyle:
    """Colours and sizes of :func:`draw_task` (matplotlib colour specs, inches, dpi)."""

    field_cylinder: str = "#404040"
    corridor_cylinder: str = "#8c8c8c"
    field_background: str = "#f3efe4"
    path: str = "#d62728"
    start: str = "#1f77b4"
    goal: str = "#2ca02c"
    figsize: tuple[float, float] = (4.2, 8.0)
    dpi: int = 120


def draw_task(grid: np.ndarray, ax=None, path: np.ndarray | None = None, title: str | None = None,
              style: RenderStyle = RenderStyle()):
    """Draw one task on ``ax`` (a new figure when None) and return the axes.

    Args:
        grid: ``[30, 30]`` occupancy.
        ax: matplotlib axes to draw on.
        path: optional ``[n, 2]`` world path (metres), drawn as a line.
        title: optional axes title.
    """
    grid = np.asarray(grid, dtype=bool)
    if ax is None:
        _, ax = plt.subplots(figsize=style.figsize, dpi=style.dpi)
    half = CELL / 2
    x_lo, x_hi = FIELD_X0 - half, FIELD_X0 + CELL * (GRID_SIZE - 1) + half
    ax.add_patch(Rectangle((x_lo, FIELD_Y0 - half), x_hi - x_lo, CELL * GRID_SIZE,
                           facecolor=style.field_background, edgecolor="none", zorder=0, label="obstacle field"))
    ax.add_collection(PatchCollection([Circle(tuple(c), CYLINDER_RADIUS) for c in FIXED_CYLINDERS],
                                      facecolor=style.corridor_cylinder, edgecolor="none", zorder=2))
    field = grid_to_cylinders(grid)
    ax.add_collection(PatchCollection([Circle(tuple(c), CYLINDER_RADIUS) for c in field],
                                      facecolor=style.field_cylinder, edgecolor="none", zorder=2))
    ax.add_patch(Circle(GOAL_XY, GOAL_RADIUS, facecolor=style.goal, alpha=0.15, edgecolor=style.goal,
                        linestyle="--", zorder=1))
    if path is not None and len(path):
        path = np.asarray(path)
        ax.plot(path[:, 0], path[:, 1], color=style.path, lw=1.8, zorder=3, label="shortest path")
    ax.plot(*START_XY, marker="^", ms=10, color=style.start, zorder=4, linestyle="none", label="start")
    ax.plot(*GOAL_XY, marker="*", ms=14, color=style.goal, zorder=4, linestyle="none", label="goal")
    ax.set_xlim(x_lo - 0.5, x_hi + 0.5)
    ax.set_ylim(-0.3, GOAL_XY[1] + GOAL_RADIUS + 0.3)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.25, lw=0.5)
    ax.legend(loc="upper left", fontsize=7, framealpha=0.9)
    if title:
        ax.set_title(title, fontsize=9)
    return ax


def save_task_png(grid: np.ndarray, out: str | Path, path: np.ndarray | None = None, title: str | None = None,
                  style: RenderStyle = RenderStyle()) -> Path:
    """Draw one task (see :func:`draw_task`) into a PNG file and return its path."""
    out = Path(out)
    fig, ax = plt.subplots(figsize=style.figsize, dpi=style.dpi)
    try:
        draw_task(grid, ax=ax, path=path, title=title, style=style)
        fig.tight_layout()
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out)
    finally:
        plt.close(fig)
    return out
