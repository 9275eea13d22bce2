"""MJCF scenes of BARN worlds: the exact scene of one task and the batched slot scene.

Both scenes are the robot of ``assets/jackal.xml`` (filled in from :class:`SimConfig`: laser
mount pose, one rangefinder site and sensor per lidar beam with ``cutoff = max_range``) placed
at ``START_XY``/``START_YAW``, a floor, and vertical cylinders (radius ``CYLINDER_RADIUS``,
height ``CYLINDER_HEIGHT``, standing on the floor) as static world geoms:

* :func:`compile_mjcf` -- the exact world of one task: the 96 corridor cylinders
  (``fixed_000`` ..) and one cylinder per occupied cell (``cell_RR_CC``).
* :func:`compile_slot_scene` -- the scene the batched backends simulate: 156 fixed cylinders
  (the 96 corridor cylinders, then the 60 side-wall cells of rows 0 and 29, present in every
  valid task) and ``num_slots`` obstacle geoms ``slot_000`` .. whose positions are data: a
  task's occupied interior cells fill the first slots (row-major cell order) and unused slots
  are parked at ``(100 + i, 100)``, far outside the lidar range and the robot's reach.
  Moving static geoms after compilation would leave the world body's bounding-volume tree
  stale, so the slot scene disables MuJoCo's collision midphase.

The base body is placed and rotated at the start pose, the slide axes are rotated back onto
world x and y and the joint refs are the start pose, so ``qpos = (x, y, yaw)`` is the world
pose of the base and ``qpos0`` is the start. Obstacles collide with the chassis box only (``contype=0,
conaffinity=1``; the chassis has both bits); the floor collides with nothing.
"""

from __future__ import annotations

import copy
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from barn_nav import geometry as G
from barn_nav.maps.taskset import TaskError, validate_grids
from barn_nav.resources import asset_path
from barn_nav.sim.config import SimConfig

#: the robot template (repository ``assets/``, installed as ``barn_nav.assets``)
ROBOT_XML: Path = asset_path("jackal.xml")

ROBOT_BODY = "base"
CHASSIS_GEOM = "chassis"
LASER_SITE = "laser"
BEAM_PREFIX = "beam_"
FIXED_PREFIX = "fixed_"
SLOT_PREFIX = "slot_"
#: x of parked slot i is ``PARK_X0 + i``, y is ``PARK_Y``
PARK_X0, PARK_Y = 100.0, 100.0
#: the lattice rows ``1 .. 28`` whose cells go into slots; rows 0 and 29 are fixed walls
INTERIOR_ROWS = slice(1, G.GRID_SIZE - 1)
NUM_INTERIOR_CELLS = (G.GRID_SIZE - 2) * G.GRID_SIZE


def _fmt(*values: float) -> str:
    """Numbers as MJCF text, shortest exact round trip (so the scene reproduces the config)."""
    return " ".join(repr(float(v)) for v in values)


def wall_cells() -> np.ndarray:
    """Centres of the 60 side-wall cells (rows 0 then 29, by column), ``[60, 2]`` metres."""
    centres = G.cell_centers()
    return np.concatenate([centres[G.WALL_ROWS[0]], centres[G.WALL_ROWS[1]]])


def slot_scene_fixed() -> np.ndarray:
    """Fixed cylinders of the slot scene in geom order: corridor then walls, ``[156, 2]``."""
    return np.concatenate([G.FIXED_CYLINDERS, wall_cells()])


def interior_cell_centres() -> np.ndarray:
    """Centres of the interior cells in slot-fill (row-major) order, ``[840, 2]`` metres."""
    return G.cell_centers()[INTERIOR_ROWS].reshape(-1, 2)


def parked_slots(num_slots: int) -> np.ndarray:
    """Positions of unused slots, ``[num_slots, 2]``: ``(100 + i, 100)``."""
    i = np.arange(num_slots, dtype=np.float64)
    return np.stack([PARK_X0 + i, np.full_like(i, PARK_Y)], axis=-1)


def misfit_slot_tasks(grids, num_slots: int):
    """``[N]`` bool: the tasks of ``grids [N, 30, 30]`` that do not fit the slot scene.

    A task fits when its side-wall rows are full and it has at most ``num_slots`` occupied
    interior cells. Numpy arrays or torch tensors (computed where they live, no host sync).
    """
    n = grids.shape[0]
    walls = grids[:, list(G.WALL_ROWS)].reshape(n, -1).all(-1)
    count = grids[:, INTERIOR_ROWS].reshape(n, -1).sum(-1)
    return ~walls | (count > num_slots)


def check_slot_tasks(mask, grids, num_slots: int, source: str = "reset") -> None:
    """Raise :class:`TaskError` if a selected task does not fit the slot scene.

    Works on numpy arrays and torch tensors alike (one host sync for torch on GPU).

    Args:
        mask: ``[N]`` bool, the rows to check.
        grids: ``[N, 30, 30]`` bool task grids.
        num_slots: obstacle slots of the scene (``SimConfig.max_interior_obstacles``).
        source: names the caller in the message.
    """
    if bool((mask & misfit_slot_tasks(grids, num_slots)).any()):
        raise_slot_misfit(mask, grids, num_slots, source)


def raise_slot_misfit(mask, grids, num_slots: int, source: str = "reset") -> None:
    """Raise the :class:`TaskError` for the first selected task that does not fit the slot scene."""
    bad = mask & misfit_slot_tasks(grids, num_slots)
    i = int(np.flatnonzero(np.asarray(bad.cpu() if hasattr(bad, "cpu") else bad))[0])
    if not bool(grids[i][list(G.WALL_ROWS)].all()):
        raise TaskError(f"{source}: task {i} is not a valid BARN task: side-wall rows 0 and 29 must be fully occupied")
    count = int(grids[i][INTERIOR_ROWS].sum())
    raise TaskError(
        f"{source}: task {i} has {count} occupied interior cells but the scene has {num_slots} "
        f"obstacle slots; raise sim.max_interior_obstacles"
    )


def slot_positions(grids: np.ndarray, num_slots: int) -> np.ndarray:
    """Slot obstacle positions of tasks, ``grids [N, 30, 30] -> [N, num_slots, 2]`` float64.

    Occupied interior cells fill the first slots in row-major cell order; the rest are parked.
    """
    grids = validate_grids(grids)
    check_slot_tasks(np.ones(len(grids), bool), grids, num_slots, source="slot positions")
    out = np.broadcast_to(parked_slots(num_slots), (len(grids), num_slots, 2)).copy()
    cells = interior_cell_centres()
    for i, grid in enumerate(grids[:, INTERIOR_ROWS].reshape(len(grids), -1)):
        occupied = cells[grid]
        out[i, : len(occupied)] = occupied
    return out


def _robot(sim: SimConfig) -> tuple[ET.Element, ET.Element, ET.Element]:
    """The robot template's (asset, default, base body), filled in from ``sim``."""
    root = ET.parse(ROBOT_XML).getroot()
    body = root.find(f"./worldbody/body[@name='{ROBOT_BODY}']")
    x0, y0 = G.START_XY
    body.set("pos", _fmt(x0, y0, 0.0))
    body.set("euler", _fmt(0.0, 0.0, G.START_YAW))
    # joint axes live in the (start-rotated) body frame: turn the slides back onto world x and y
    c, s = math.cos(G.START_YAW), math.sin(G.START_YAW)
    axes = ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))
    for joint, ref, axis in zip(body.findall("joint"), (x0, y0, G.START_YAW), axes):
        joint.set("ref", _fmt(ref))
        joint.set("axis", _fmt(*axis))
    laser = body.find(f"./site[@name='{LASER_SITE}']")
    laser.set("pos", _fmt(*sim.laser_offset))
    for i, angle in enumerate(sim.beam_angles()):
        ET.SubElement(
            body, "site", name=f"{BEAM_PREFIX}{i:03d}", type="sphere", size="0.005", group="4",
            pos=_fmt(*sim.laser_offset), zaxis=_fmt(math.cos(angle), math.sin(angle), 0.0), rgba="1 0 0 0",
        )
    return root.find("asset"), root.find("default"), body


def _scene(name: str, cylinders: list[tuple[str, float, float]], sim: SimConfig | None,
           movable_geoms: bool = False) -> str:
    sim = sim or SimConfig()
    asset, default, body = _robot(sim)
    root = ET.Element("mujoco", model=name)
    ET.SubElement(root, "compiler", angle="radian")
    option = ET.SubElement(root, "option", timestep=_fmt(sim.substep_dt))
    if movable_geoms:  # the world body's bounding-volume tree is built at compile time
        ET.SubElement(option, "flag", midphase="disable")
    ET.SubElement(root, "statistic", center=_fmt(-2.25, 6.5, 0.5), extent="8")
    asset = copy.deepcopy(asset)
    ET.SubElement(asset, "texture", name="grid", type="2d", builtin="checker", width="512", height="512",
                  rgb1="0.30 0.33 0.36", rgb2="0.25 0.28 0.31")
    ET.SubElement(asset, "material", name="floor", texture="grid", texrepeat="20 20")
    ET.SubElement(asset, "material", name="obstacle", rgba="0.55 0.55 0.6 1")
    root.append(asset)
    root.append(copy.deepcopy(default))
    world = ET.SubElement(root, "worldbody")
    ET.SubElement(world, "light", name="sun", pos="-2.25 6.5 8", dir="0 0 -1", directional="true")
    ET.SubElement(world, "geom", name="floor", type="plane", pos=_fmt(-2.25, 6.5, 0.0), size="8 10 0.1",
                  material="floor", contype="0", conaffinity="0")
    half = G.CYLINDER_HEIGHT / 2
    for geom_name, x, y in cylinders:
        ET.SubElement(world, "geom", name=geom_name, type="cylinder", size=_fmt(G.CYLINDER_RADIUS, half),
                      pos=_fmt(x, y, half), material="obstacle", contype="0", conaffinity="1")
    world.append(body)
    sensor = ET.SubElement(root, "sensor")
    for i in range(sim.num_beams):
        ET.SubElement(sensor, "rangefinder", name=f"{BEAM_PREFIX}{i:03d}", site=f"{BEAM_PREFIX}{i:03d}",
                      cutoff=_fmt(sim.max_range))
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def compile_mjcf(task_grid, sim: SimConfig | None = None) -> str:
    """The exact MJCF world of one task (``task_grid [30, 30]`` bool), as an XML string.

    Loadable by ``mujoco.MjModel.from_xml_string``: floor, the 96 corridor cylinders
    (``fixed_000`` ..), one cylinder per occupied cell (``cell_RR_CC``), robot at the start.
    """
    grids = validate_grids(task_grid)
    if grids.shape[0] != 1:
        raise TaskError(f"compile_mjcf takes one task grid [30, 30], got {grids.shape[0]} grids")
    cylinders = [(f"{FIXED_PREFIX}{i:03d}", x, y) for i, (x, y) in enumerate(G.FIXED_CYLINDERS)]
    centres = G.cell_centers()
    for r, c in zip(*np.nonzero(grids[0])):
        x, y = centres[r, c]
        cylinders.append((f"cell_{r:02d}_{c:02d}", x, y))
    return _scene("barn_world", cylinders, sim)


def compile_slot_scene(num_slots: int | None = None, sim: SimConfig | None = None) -> str:
    """The batched-backend scene: 156 fixed cylinders then ``num_slots`` parked slot cylinders.

    ``num_slots`` defaults to ``sim.max_interior_obstacles``. Slot ``i`` is geom ``slot_{i:03d}``;
    a backend moves it by writing ``geom_pos`` (see :func:`slot_positions`).
    """
    sim = sim or SimConfig()
    num_slots = sim.max_interior_obstacles if num_slots is None else int(num_slots)
    if num_slots < 1:
        raise TaskError(f"slot scene needs at least one obstacle slot, got {num_slots}")
    cylinders = [(f"{FIXED_PREFIX}{i:03d}", x, y) for i, (x, y) in enumerate(slot_scene_fixed())]
    cylinders += [(f"{SLOT_PREFIX}{i:03d}", x, y) for i, (x, y) in enumerate(parked_slots(num_slots))]
    return _scene("barn_slots", cylinders, sim, movable_geoms=True)
