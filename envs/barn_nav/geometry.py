"""Fixed geometry of a BARN navigation world (metres, radians, world frame).

Every BARN world shares one layout (facts measured on the 300 published worlds,
see ``docs/maps.md``):

* The obstacle field is a 30 x 30 lattice of 0.15 m cells. A task is a boolean
  grid ``grid[r, c]`` whose first index ``r`` runs along +x and second index
  ``c`` along +y::

      x = FIELD_X0 + CELL * r        (r = 0 .. 29, x = -4.425 .. -0.075)
      y = FIELD_Y0 + CELL * c        (c = 0 .. 29, y =  5.175 ..  9.525)

  Each occupied cell holds one cylinder of radius ``CYLINDER_RADIUS`` centred
  on the cell. Rows ``r = 0`` and ``r = 29`` are the always-filled side walls.
* A fixed containment corridor below the field (``FIXED_CYLINDERS``, 96
  cylinders on the same lattice): two side walls continuing the field's wall
  lines down to y = 0.075, a back wall at y = 0.075, and one extra pair of wall
  cylinders at y = 5.025.
* Start pose ``START_XY``/``START_YAW`` inside the corridor, goal ``GOAL_XY``
  10 m ahead, above the field. Success is reaching within ``GOAL_RADIUS``.

The BARN challenge's published paths use grid points ``(row, col)`` with
``x = 0.15 row - 4.575`` and ``y = 0.15 col + 5.075``; ``barn_path_to_cells``
maps them onto this lattice (``r = row - 1``, ``c = col - 1``).
"""

from __future__ import annotations

import numpy as np

GRID_SIZE: int = 30
CELL: float = 0.15
FIELD_X0: float = -4.425
FIELD_Y0: float = 5.175
CYLINDER_RADIUS: float = 0.075
CYLINDER_HEIGHT: float = 1.0
WALL_ROWS: tuple[int, int] = (0, GRID_SIZE - 1)

START_XY: tuple[float, float] = (-2.25, 3.0)
START_YAW: float = np.pi / 2
GOAL_XY: tuple[float, float] = (-2.25, 13.0)
GOAL_RADIUS: float = 1.0
TIME_LIMIT_S: float = 100.0

# Jackal-like footprint (full extents, metres): length along the heading, width across it.
ROBOT_LENGTH: float = 0.508
ROBOT_WIDTH: float = 0.430
ROBOT_HALF_WIDTH: float = ROBOT_WIDTH / 2
#: obstacle-centre clearance the robot's centre needs (inscribed half-width + cylinder radius)
CSPACE_RADIUS: float = ROBOT_HALF_WIDTH + CYLINDER_RADIUS


def with_walls(grid: np.ndarray) -> np.ndarray:
    """A copy of task grids ``[..., 30, 30]`` bool with the side-wall rows ``WALL_ROWS`` filled."""
    grid = np.array(grid, dtype=bool)
    grid[..., list(WALL_ROWS), :] = True
    return grid


def open_field() -> np.ndarray:
    """The task with nothing but the two side walls, ``[30, 30]`` bool: the straight drive is free."""
    return with_walls(np.zeros((GRID_SIZE, GRID_SIZE), bool))


def cell_centers() -> np.ndarray:
    """World (x, y) of every lattice cell centre, shape ``[30, 30, 2]`` (metres)."""
    r, c = np.meshgrid(np.arange(GRID_SIZE), np.arange(GRID_SIZE), indexing="ij")
    return np.stack([FIELD_X0 + CELL * r, FIELD_Y0 + CELL * c], axis=-1)


def world_to_cell(xy: np.ndarray) -> np.ndarray:
    """Nearest lattice index ``(r, c)`` of world points ``xy[..., 2]`` (may fall outside 0..29)."""
    xy = np.asarray(xy, dtype=np.float64)
    r = np.rint((xy[..., 0] - FIELD_X0) / CELL)
    c = np.rint((xy[..., 1] - FIELD_Y0) / CELL)
    return np.stack([r, c], axis=-1).astype(np.int64)


def _fixed_cylinders() -> np.ndarray:
    ys = 0.075 + CELL * np.arange(34)  # y = 0.075 .. 5.025
    left = np.stack([np.full_like(ys, FIELD_X0), ys], -1)
    right = np.stack([np.full_like(ys, FIELD_X0 + CELL * (GRID_SIZE - 1)), ys], -1)
    xs = FIELD_X0 + CELL * np.arange(1, GRID_SIZE - 1)
    back = np.stack([xs, np.full_like(xs, 0.075)], -1)
    return np.round(np.concatenate([left, right, back]), 6)


#: centres (x, y) of the 96 corridor cylinders common to every BARN world, shape ``[96, 2]``
FIXED_CYLINDERS: np.ndarray = _fixed_cylinders()


def grid_to_cylinders(grid: np.ndarray) -> np.ndarray:
    """Centres of the field cylinders of one task, ``grid[30, 30] -> [n, 2]`` metres."""
    grid = np.asarray(grid, dtype=bool)
    return cell_centers()[grid]


def scene_cylinders(grid: np.ndarray) -> np.ndarray:
    """All cylinder centres of a task's world (corridor first, then field), ``[96 + n, 2]``."""
    return np.concatenate([FIXED_CYLINDERS, grid_to_cylinders(grid)])


def barn_path_to_cells(path: np.ndarray) -> np.ndarray:
    """BARN published path points ``(row, col)`` -> lattice indices ``(r, c)`` (int, ``[n, 2]``)."""
    return np.asarray(path, dtype=np.int64) - 1


def barn_path_to_world(path: np.ndarray) -> np.ndarray:
    """BARN published path points ``(row, col)`` -> world ``(x, y)`` by the challenge's formula."""
    path = np.asarray(path, dtype=np.float64)
    return np.stack([0.15 * path[:, 0] - 4.575, 0.15 * path[:, 1] + 5.075], axis=-1)
