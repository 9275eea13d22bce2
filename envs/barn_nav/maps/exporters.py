"""Export one BARN task to files other tools read: ROS maps, meshes, MJCF.

Formats (``export_task(..., fmt, ...)``):

* ``"rosmap"``: a ROS ``map_server`` map, ``<stem>.pgm`` (8-bit P5) and ``<stem>.yaml``,
  covering exactly the 30 x 30 field at ``ROSMAP_EXPORT.resolution`` (0.05 m, 3 x 3
  pixels per cell). A pixel is occupied (value 0) when its centre lies inside a
  cylinder, free (254) otherwise; ``origin`` is the field's lower-left corner
  ``(FIELD_X0 - CELL/2, FIELD_Y0 - CELL/2, 0)``, so the map frame is the world frame.
* ``"glb"`` / ``"obj"``: a trimesh scene in the BARN world frame (metres, z up, not
  glTF's y-up): every field and corridor cylinder as a closed ``MESH_EXPORT.sections``-gon
  prism of radius ``CYLINDER_RADIUS`` standing on the floor (z from 0 to
  ``CYLINDER_HEIGHT``), and a floor slab whose top face is z = 0. The prisms are
  inscribed in the true cylinders and turned half a facet so that no two of them share
  a vertex; :func:`barn_nav.maps.importers.import_meshes` reads them back to the same grid.
* ``"mjcf"``: the task's exact MuJoCo scene from :func:`barn_nav.mjcf.compile_mjcf` (``.xml``).

Files are written atomically (temporary files, then renames); a failure leaves no new
file behind. Bad arguments and unwritable targets raise :class:`TaskError`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import tempfile
from pathlib import Path
from typing import Union

import numpy as np

from barn_nav import geometry as geo
from barn_nav.maps.taskset import TaskError, TaskSet, validate_grids

PathLike = Union[str, "os.PathLike[str]"]

#: file suffixes written per format; the first one names the main file
FORMATS: dict[str, tuple[str, ...]] = {
    "rosmap": (".yaml", ".pgm"),
    "glb": (".glb",),
    "obj": (".obj",),
    "mjcf": (".xml",),
}


@dataclasses.dataclass(frozen=True)
class RosmapExport:
    """The written ROS map: pixel size, pixel values and the thresholds stated in its YAML.

    ``resolution`` must divide ``CELL``, so that pixels tile every cell exactly.
    """

    resolution: float = 0.05
    occupied_value: int = 0
    free_value: int = 254
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196


@dataclasses.dataclass(frozen=True)
class MeshExport:
    """The written mesh scene.

    Attributes:
        sections: facets of each cylinder prism.
        floor_thickness: metres, the floor slab spans ``-floor_thickness .. 0`` in z.
        floor_margin: metres the floor extends beyond the outermost cylinders, start and goal.
    """

    sections: int = 32
    floor_thickness: float = 0.05
    floor_margin: float = 0.5


ROSMAP_EXPORT = RosmapExport()
MESH_EXPORT = MeshExport()


def export_task(taskset: TaskSet, index: int, fmt: str, out: PathLike) -> list[Path]:
    """Write task ``index`` of ``taskset`` as ``fmt`` and return the written files.

    Args:
        taskset: the tasks.
        index: which task (negative counts from the end).
        fmt: one of ``FORMATS`` (``"rosmap"``, ``"glb"``, ``"obj"``, ``"mjcf"``).
        out: an existing directory (files are named after the task, e.g. ``world_0.yaml``)
            or a file path; a path without a suffix gains the format's suffix, and for
            ``"rosmap"`` it names the YAML, the PGM getting the same stem.

    Returns:
        The written paths, main file first (``[yaml, pgm]`` for ``"rosmap"``).
    """
    if fmt not in FORMATS:
        raise TaskError(f"unknown export format {fmt!r}; expected one of {', '.join(FORMATS)}")
    n = len(taskset)
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not -n <= index < n:
        raise TaskError(f"task index {index!r} out of range for a task set of {n} tasks")
    index = int(index) % n
    name = str(taskset.names[index])
    try:
        grid = validate_grids(taskset.grids[index])[0]
    except TaskError as exc:
        raise TaskError(f"task {name!r}: {exc}") from None
    targets = _targets(Path(out), name, FORMATS[fmt])
    if fmt == "rosmap":
        yaml_text, pgm = rosmap_files(grid, image_name=targets[1].name, comment=name)
        contents = [yaml_text.encode(), pgm]
    elif fmt in ("glb", "obj"):
        data = task_scene(grid).export(file_type=fmt)
        contents = [data.encode() if isinstance(data, str) else data]
    else:
        from barn_nav.mjcf import compile_mjcf

        contents = [compile_mjcf(grid).encode()]
    _write_atomic(dict(zip(targets, contents)))
    return targets


def _targets(out: Path, name: str, suffixes: tuple[str, ...]) -> list[Path]:
    if out.is_dir():
        main = out / f"{name}{suffixes[0]}"
    elif not out.suffix:
        main = out.with_name(out.name + suffixes[0])
    elif out.suffix.lower() == suffixes[0] or (suffixes[0] == ".yaml" and out.suffix.lower() == ".yml"):
        main = out
    else:
        raise TaskError(f"{out}: suffix {out.suffix!r} does not fit this format (expected {suffixes[0]!r})")
    return [main] + [main.with_suffix(s) for s in suffixes[1:]]


def _write_atomic(files: dict[Path, bytes]) -> None:
    """Write every file to a temporary sibling, then rename them all into place.

    Files are renamed last to first (a ROS map's image before the YAML naming it). If any
    step fails, the temporaries and the files this call newly created are removed, and an
    ``OSError`` becomes a :class:`TaskError` naming the file.
    """
    temps: list[tuple[str, Path]] = []
    placed: list[Path] = []
    current = next(iter(files))
    try:
        for path, data in files.items():
            current = path
            if path.is_dir():
                raise IsADirectoryError(f"{path} is a directory")
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
            temps.append((tmp, path))
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
        for tmp, path in reversed(temps):
            current = path
            existed = path.exists()
            os.replace(tmp, path)
            if not existed:
                placed.append(path)
    except BaseException as exc:
        for tmp, _ in temps:
            if os.path.exists(tmp):
                os.unlink(tmp)
        for path in placed:
            path.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise TaskError(f"{current}: cannot write ({exc.strerror or exc})") from None
        raise


# --------------------------------------------------------------------- rosmap
def rosmap_files(grid: np.ndarray, image_name: str, comment: str = "",
                 config: RosmapExport = ROSMAP_EXPORT) -> tuple[str, bytes]:
    """The YAML text and P5 PGM bytes of one task's ROS map (see the module docstring).

    Args:
        grid: ``[30, 30]`` bool task.
        image_name: the PGM's file name as the YAML refers to it.
        comment: text for the PGM header comment (e.g. the task name).
    """
    per_cell = geo.CELL / config.resolution
    if abs(per_cell - round(per_cell)) > 1e-9:
        raise TaskError(f"ROS map resolution {config.resolution} m does not divide the {geo.CELL} m cell")
    image = rosmap_image(grid, config)
    height, width = image.shape
    header = f"P5\n# BARN task {' '.join(comment.split())}\n{width} {height}\n255\n".encode()
    ox, oy = geo.FIELD_X0 - geo.CELL / 2, geo.FIELD_Y0 - geo.CELL / 2
    image_field = image_name if re.fullmatch(r"[\w.\-]+", image_name) else json.dumps(image_name)
    yaml_text = (
        f"image: {image_field}\n"
        f"mode: trinary\n"
        f"resolution: {config.resolution!r}\n"
        f"origin: [{round(ox, 9)!r}, {round(oy, 9)!r}, 0.0]\n"
        f"negate: 0\n"
        f"occupied_thresh: {config.occupied_thresh!r}\n"
        f"free_thresh: {config.free_thresh!r}\n"
    )
    return yaml_text, header + image.tobytes()


def rosmap_image(grid: np.ndarray, config: RosmapExport = ROSMAP_EXPORT) -> np.ndarray:
    """The field as an image, ``[H, W]`` uint8 (row 0 at the top, i.e. the largest y).

    Pixel ``(i, j)`` has its centre at ``x = x0 + (j + 0.5) res``, ``y = y0 + (H - 1 - i + 0.5) res``
    with ``(x0, y0)`` the field's lower-left corner; it is occupied when that centre lies
    strictly inside the cylinder of the nearest lattice cell (cylinders of radius CELL / 2
    tile the lattice, so no other cylinder can contain it).
    """
    grid = validate_grids(grid)[0]
    size = int(round(geo.GRID_SIZE * geo.CELL / config.resolution))
    centres = (np.arange(size) + 0.5) * config.resolution
    x = geo.FIELD_X0 - geo.CELL / 2 + centres  # by column j
    y = geo.FIELD_Y0 - geo.CELL / 2 + centres[::-1]  # by row i
    xy = np.stack(np.meshgrid(x, y, indexing="xy"), -1)  # [H, W, 2]
    rc = np.clip(geo.world_to_cell(xy), 0, geo.GRID_SIZE - 1)
    offset = np.linalg.norm(xy - geo.cell_centers()[rc[..., 0], rc[..., 1]], axis=-1)
    occupied = grid[rc[..., 0], rc[..., 1]] & (offset < geo.CYLINDER_RADIUS)
    return np.where(occupied, config.occupied_value, config.free_value).astype(np.uint8)


# ---------------------------------------------------------------------- mesh
def task_scene(grid: np.ndarray, config: MeshExport = MESH_EXPORT):
    """A ``trimesh.Scene`` of one task's world: floor, corridor and field cylinders.

    Nodes are ``floor``, ``fixed_NNN`` (corridor, ``FIXED_CYLINDERS`` order) and
    ``cell_RR_CC`` (field), all instances of one cylinder geometry.
    """
    import trimesh

    grid = validate_grids(grid)[0]
    cylinder = trimesh.creation.cylinder(
        radius=geo.CYLINDER_RADIUS, height=geo.CYLINDER_HEIGHT, sections=config.sections
    )
    cylinder.apply_transform(trimesh.transformations.rotation_matrix(math.pi / config.sections, [0, 0, 1]))
    cylinder.apply_translation([0.0, 0.0, geo.CYLINDER_HEIGHT / 2])
    scene = trimesh.Scene()
    placed = [(f"fixed_{i:03d}", xy) for i, xy in enumerate(geo.FIXED_CYLINDERS)]
    centres = geo.cell_centers()
    placed += [(f"cell_{r:02d}_{c:02d}", centres[r, c]) for r, c in zip(*np.nonzero(grid))]
    for node, (x, y) in placed:
        transform = trimesh.transformations.translation_matrix([x, y, 0.0])
        scene.add_geometry(cylinder, geom_name="cylinder", node_name=node, transform=transform)
    every = np.concatenate([geo.scene_cylinders(grid), [geo.START_XY, geo.GOAL_XY]])
    lo = every.min(0) - config.floor_margin
    hi = every.max(0) + config.floor_margin
    floor = trimesh.creation.box(extents=[*(hi - lo), config.floor_thickness])
    centre = [*((lo + hi) / 2), -config.floor_thickness / 2]
    scene.add_geometry(floor, geom_name="floor", node_name="floor",
                       transform=trimesh.transformations.translation_matrix(centre))
    return scene
