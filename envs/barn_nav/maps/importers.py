"""Import BARN tasks from Gazebo worlds, ROS occupancy maps and triangle meshes.

Every importer returns a :class:`~barn_nav.maps.taskset.TaskSet` of ``[N, 30, 30]``
grids on the BARN lattice (see :mod:`barn_nav.geometry`), one task per input file,
named after the file's stem. Each source is read in the BARN world frame (metres,
z up); only the 30 x 30 obstacle field is kept, and the wall rows ``r = 0`` and
``r = 29`` are forced filled, because every BARN scene (corridor, start, goal)
assumes them.

Routes. A task's ``path_length`` and path come from the BARN challenge's published
path when one sits beside a world file (``path_N.npy`` next to ``world_N.world``);
otherwise from :func:`barn_nav.maps.paths.shortest_paths`. A map without a
collision-free route is handled by ``on_no_route``:

* ``"skip"``: dropped, with a :func:`warnings.warn` line, and listed in
  ``taskset.attrs["skipped"]`` as ``{"file": ..., "reason": ...}``;
* ``"error"``: :class:`TaskError` naming the file;
* ``"keep"``: kept with ``path_length = inf`` and an empty path.

An import that keeps no map at all raises :class:`TaskError`. Bad input (unreadable,
truncated or garbled files, missing keys, wrong shapes) raises :class:`TaskError`
with one line naming the file and the problem. Importers write nothing.

The rules that turn a source into lattice cells are spelled out per importer and
their tunables live in the frozen configs :data:`WORLD_RULES`, :data:`ROSMAP_RULES`
and :data:`MESH_RULES`.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Sequence, Union

import numpy as np

from barn_nav import geometry as geo
from barn_nav.maps.taskset import TaskError, TaskSet

PathLike = Union[str, "os.PathLike[str]"]

NO_ROUTE_POLICIES: tuple[str, ...] = ("skip", "error", "keep")


# ---------------------------------------------------------------------- rules
@dataclasses.dataclass(frozen=True)
class WorldRules:
    """How a Gazebo world's cylinders map onto the lattice.

    Attributes:
        field_min_y: cylinders with ``y`` above this (metres) belong to the obstacle
            field; the rest form the corridor (midway between the corridor's last
            row, y = 5.025, and the field's first, y = 5.175).
        lattice_tolerance: largest distance (metres) from a field cylinder to its
            lattice cell centre; farther ones are an error (the grid cannot hold them).
        radius_tolerance: largest difference (metres) between a cylinder's radius and
            ``geometry.CYLINDER_RADIUS``.
        model_prefix: the model-name prefix of BARN obstacle cylinders.
    """

    field_min_y: float = geo.FIELD_Y0 - geo.CELL / 2
    lattice_tolerance: float = 1e-3
    radius_tolerance: float = 1e-3
    model_prefix: str = "unit_cylinder"


@dataclasses.dataclass(frozen=True)
class RosmapRules:
    """How a ROS ``map_server`` map is resampled onto the lattice.

    Attributes:
        occupied_fraction: a cell is occupied when occupied pixels cover more than
            this fraction of its 0.15 m x 0.15 m square (at 0.05 m a one-pixel wall
            across the cell covers 1/3, a single speckle pixel 1/9).
        min_samples: the cell square is measured on a ``k x k`` grid of sample points,
            ``k = max(min_samples, ceil(2 * CELL / resolution))`` (at least two samples
            per pixel along each axis) and at most ``max_samples``.
        max_samples: upper bound of ``k``.
    """

    occupied_fraction: float = 0.25
    min_samples: int = 4
    max_samples: int = 64


@dataclasses.dataclass(frozen=True)
class MeshRules:
    """How a mesh cross-section is rasterised onto the lattice.

    A cell is occupied when its centre lies inside a closed (watertight) body's
    cross-section, or when the section boundary of any body comes closer to the
    centre than ``CYLINDER_RADIUS - contact_tolerance``, i.e. the cell's own
    cylinder would overlap the obstacle by more than ``contact_tolerance``
    (tangent neighbours, as in a BARN grid, do not count).

    Attributes:
        contact_tolerance: metres of overlap below which a touch is not an obstacle.
        segment_chunk: section segments processed at once (bounds memory use).
    """

    contact_tolerance: float = 1e-3
    segment_chunk: int = 4096


WORLD_RULES = WorldRules()
ROSMAP_RULES = RosmapRules()
MESH_RULES = MeshRules()


# ------------------------------------------------------------ Gazebo worlds
def import_barn_worlds(paths: Sequence[PathLike], *, on_no_route: str = "skip") -> TaskSet:
    """Import BARN Gazebo ``.world`` (SDF) files.

    Every model named ``unit_cylinder*`` that is a direct child of ``<world>`` is an
    obstacle at its ``<pose>`` (x, y); the ``<state>`` section, which repeats every
    pose, is not read. Field cylinders (``y > WORLD_RULES.field_min_y``) become lattice
    cells through :func:`geometry.world_to_cell` and must sit on the lattice, inside the
    30 x 30 field, with radius ``CYLINDER_RADIUS``. Corridor cylinders are compared with
    ``geometry.FIXED_CYLINDERS``: missing or extra ones give a warning and are ignored,
    since every scene built from a task uses the fixed corridor.

    When ``path_N.npy`` (BARN grid ``(row, col)`` points) sits beside ``world_N.world``
    it is the task's path, converted by :func:`geometry.barn_path_to_world` and stored
    as the polyline ``START_XY -> points -> GOAL_XY`` (the shape of a planned path);
    its length is ``path_length`` (the challenge's T_opt convention). Such a world is
    known to have a route. Otherwise the route is computed by
    :func:`barn_nav.maps.paths.shortest_paths`.

    Args:
        paths: ``.world`` files; tasks are named after the stems (``world_N``).
        on_no_route: ``"skip"``, ``"error"`` or ``"keep"`` (see the module docstring).

    Returns:
        TaskSet with ``attrs = {"source": "barn_world", "files": [...], "skipped": [...]}``.
    """
    _check_policy(on_no_route)
    files = _existing_files(paths, "world")
    grids, published = [], []
    for path in files:
        grids.append(_read_world(path))
        published.append(_read_published_path(path))
    return _assemble(files, grids, published, on_no_route, source="barn_world")


def _read_world(path: Path, rules: WorldRules = WORLD_RULES) -> np.ndarray:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise TaskError(f"{path}: not a valid world file (XML error: {exc})") from None
    except (OSError, ValueError) as exc:
        raise TaskError(f"{path}: cannot read world file ({exc})") from None
    world = root if root.tag == "world" else root.find("world")
    if world is None:
        raise TaskError(f"{path}: not a Gazebo world file (no <world> element)")
    centres = []
    for model in world.findall("model"):
        name = model.get("name", "")
        if not name.startswith(rules.model_prefix):
            continue
        centres.append(_model_xy(path, model, name, rules))
    if not centres:
        raise TaskError(f"{path}: no {rules.model_prefix}* models in the world")
    xy = np.array(centres, dtype=np.float64)
    field = xy[:, 1] > rules.field_min_y
    grid = _field_grid(path, xy[field], rules)
    _check_corridor(path, xy[~field], rules)
    return grid


def _model_xy(path: Path, model: ET.Element, name: str, rules: WorldRules) -> tuple[float, float]:
    pose = model.find("pose")
    try:
        values = [float(v) for v in (pose.text or "").split()] if pose is not None else [0.0, 0.0]
    except ValueError:
        raise TaskError(f"{path}: model {name} has a malformed <pose> {pose.text!r}") from None
    if len(values) < 2 or not all(math.isfinite(v) for v in values):
        raise TaskError(f"{path}: model {name} has a malformed <pose> {pose.text!r}")
    for radius in model.iter("radius"):
        try:
            r = float(radius.text or "")
        except ValueError:
            raise TaskError(f"{path}: model {name} has a malformed <radius> {radius.text!r}") from None
        if abs(r - geo.CYLINDER_RADIUS) > rules.radius_tolerance:
            raise TaskError(
                f"{path}: model {name} has radius {r:g} m; BARN cylinders have {geo.CYLINDER_RADIUS:g} m"
            )
    return values[0], values[1]


def _check_corridor(path: Path, xy: np.ndarray, rules: WorldRules) -> None:
    fixed = geo.FIXED_CYLINDERS
    if len(xy):
        dist = np.linalg.norm(xy[:, None, :] - fixed[None, :, :], axis=-1)
        extra = int((dist.min(1) > rules.lattice_tolerance).sum())
        missing = int((dist.min(0) > rules.lattice_tolerance).sum())
    else:
        extra, missing = 0, len(fixed)
    if extra or missing:
        warnings.warn(
            f"{path}: corridor differs from the fixed BARN corridor ({extra} extra, {missing} missing "
            f"cylinders); the fixed corridor is used",
            stacklevel=4,
        )


def _field_grid(path: Path, xy: np.ndarray, rules: WorldRules) -> np.ndarray:
    grid = np.zeros((geo.GRID_SIZE, geo.GRID_SIZE), dtype=bool)
    if not len(xy):
        return geo.with_walls(grid)
    rc = geo.world_to_cell(xy)
    inside = ((rc >= 0) & (rc < geo.GRID_SIZE)).all(1)
    if not inside.all():
        x, y = xy[np.flatnonzero(~inside)[0]]
        raise TaskError(f"{path}: cylinder at ({x:.3f}, {y:.3f}) lies outside the 30 x 30 obstacle field")
    err = np.linalg.norm(geo.cell_centers()[rc[:, 0], rc[:, 1]] - xy, axis=-1)
    if (err > rules.lattice_tolerance).any():
        x, y = xy[int(err.argmax())]
        raise TaskError(f"{path}: cylinder at ({x:.3f}, {y:.3f}) is off the {geo.CELL} m lattice")
    grid[rc[:, 0], rc[:, 1]] = True
    if not grid[list(geo.WALL_ROWS)].all():
        warnings.warn(f"{path}: the wall rows r = 0 and r = 29 are incomplete; they are filled", stacklevel=4)
    return geo.with_walls(grid)


def _read_published_path(world: Path) -> np.ndarray | None:
    """BARN grid points of ``path_N.npy`` beside ``world_N.world`` (``[n, 2]`` int), or None."""
    match = re.fullmatch(r"world_(\d+)", world.stem)
    if match is None:
        return None
    path = world.with_name(f"path_{match.group(1)}.npy")
    if not path.is_file():
        return None
    try:
        points = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise TaskError(f"{path}: not a BARN path file ({exc})") from None
    if points.ndim != 2 or points.shape[1] != 2 or len(points) == 0:
        raise TaskError(f"{path}: a BARN path must have shape [n, 2] with n > 0, got {list(points.shape)}")
    if not np.issubdtype(points.dtype, np.integer):
        raise TaskError(f"{path}: a BARN path holds integer (row, col) points, got dtype {points.dtype}")
    return points


def published_path_length(path_xy: np.ndarray) -> float:
    """Length (metres) of ``START_XY -> path_xy[0] -> ... -> path_xy[-1] -> GOAL_XY``.

    The BARN challenge's reference length for T_opt; ``path_xy`` is ``[n, 2]`` world points.
    """
    chain = np.concatenate([[geo.START_XY], np.asarray(path_xy, np.float64), [geo.GOAL_XY]])
    return float(np.linalg.norm(np.diff(chain, axis=0), axis=-1).sum())


# ------------------------------------------------------------ ROS map_server
_ROSMAP_KEYS: tuple[str, ...] = ("image", "resolution", "origin", "occupied_thresh", "free_thresh", "negate")
ROSMAP_MODES: tuple[str, ...] = ("trinary", "scale", "raw")


def import_rosmaps(paths: Sequence[PathLike], *, on_no_route: str = "skip") -> TaskSet:
    """Import ROS ``map_server`` maps (a YAML file naming an image).

    The YAML needs ``image`` (relative to the YAML's folder), ``resolution`` (metres
    per pixel), ``origin`` ``[x, y, yaw]``, ``occupied_thresh``, ``free_thresh`` and
    ``negate``; ``mode`` (``trinary``, ``scale`` or ``raw``) is optional (trinary).
    PGM images (P5 binary, P2 ASCII, 8 or 16 bit) are read by :func:`read_pgm`, other
    formats by Pillow (colour channels averaged, alpha ignored).

    Pixel classification (map_server's rule): with ``v`` the pixel value and ``m`` the
    image's maximum value, occupancy ``p = (m - v) / m`` (``v / m`` when ``negate``);
    a pixel is occupied when ``p > occupied_thresh``. In ``raw`` mode ``v`` is the
    occupancy in percent (0..100, larger values are unknown) and the pixel is occupied
    when ``v / 100 > occupied_thresh``. Free and unknown pixels are not obstacles.

    Placement: the map frame is the BARN world frame. ``origin`` is the world pose of
    the lower-left corner of the lower-left pixel: image column ``j`` and row ``i``
    (row 0 at the top, ``H`` rows) cover the map-frame square with corner
    ``((j, H - 1 - i) * resolution)``, rotated by ``yaw`` about ``(x, y)`` and shifted by
    it. The 30 x 30 field window is read: a cell is occupied when occupied pixels
    cover more than ``ROSMAP_RULES.occupied_fraction`` of its square (parts of the
    square outside the image count as free). Wall rows are then forced filled.

    Args:
        paths: map YAML files; tasks are named after the YAML stems.
        on_no_route: ``"skip"``, ``"error"`` or ``"keep"`` (see the module docstring).
    """
    _check_policy(on_no_route)
    files = _existing_files(paths, "map YAML")
    grids = [_read_rosmap(path) for path in files]
    return _assemble(files, grids, [None] * len(files), on_no_route, source="rosmap")


def _read_rosmap(path: Path, rules: RosmapRules = ROSMAP_RULES) -> np.ndarray:
    meta = _read_rosmap_yaml(path)
    image = path.parent / meta["image"]
    if not image.is_file():
        raise TaskError(f"{path}: image {meta['image']!r} not found (looked for {image})")
    values, maxval = read_pgm(image) if image.suffix.lower() == ".pgm" else _read_pillow(image)
    if meta["mode"] == "raw":
        occupied = (values <= 100) & (values / 100.0 > meta["occupied_thresh"])
    else:
        p = values / maxval if meta["negate"] else (maxval - values) / maxval
        occupied = p > meta["occupied_thresh"]
    grid = _resample_to_lattice(occupied, meta["resolution"], meta["origin"], rules)
    return geo.with_walls(grid)


def _read_rosmap_yaml(path: Path) -> dict:
    import yaml

    try:
        meta = yaml.safe_load(path.read_bytes())
    except yaml.YAMLError as exc:
        raise TaskError(f"{path}: not a YAML file ({_one_line(exc)})") from None
    except OSError as exc:
        raise TaskError(f"{path}: cannot read ({exc})") from None
    if not isinstance(meta, dict):
        raise TaskError(f"{path}: not a map_server YAML (expected a mapping of {', '.join(_ROSMAP_KEYS)})")
    missing = [k for k in _ROSMAP_KEYS if k not in meta]
    if missing:
        raise TaskError(f"{path}: map YAML is missing keys: {', '.join(missing)}")

    def number(key, low=-math.inf, high=math.inf, low_open=False):
        value = meta[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise TaskError(f"{path}: {key} must be a number, got {value!r}")
        if value < low or value > high or (low_open and value == low):
            raise TaskError(f"{path}: {key} = {value!r} is out of range")
        return float(value)

    origin = meta["origin"]
    if not (isinstance(origin, list) and len(origin) == 3
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in origin)):
        raise TaskError(f"{path}: origin must be [x, y, yaw] numbers, got {origin!r}")
    mode = meta.get("mode", "trinary")
    if mode not in ROSMAP_MODES:
        raise TaskError(f"{path}: mode must be one of {', '.join(ROSMAP_MODES)}, got {mode!r}")
    negate = meta["negate"]
    if negate not in (0, 1):  # True/False compare equal to 1/0
        raise TaskError(f"{path}: negate must be 0 or 1, got {negate!r}")
    if not isinstance(meta["image"], str) or not meta["image"]:
        raise TaskError(f"{path}: image must be a file name, got {meta['image']!r}")
    out = dict(
        image=meta["image"],
        resolution=number("resolution", 0.0, low_open=True),
        origin=tuple(float(v) for v in origin),
        occupied_thresh=number("occupied_thresh", 0.0, 1.0),
        free_thresh=number("free_thresh", 0.0, 1.0),
        negate=bool(negate),
        mode=mode,
    )
    if out["free_thresh"] > out["occupied_thresh"]:
        raise TaskError(f"{path}: free_thresh {out['free_thresh']} exceeds occupied_thresh {out['occupied_thresh']}")
    return out


_PGM_SPACE = b" \t\n\r\v\f"


def read_pgm(path: PathLike) -> tuple[np.ndarray, int]:
    """Read a PGM image: P5 (binary) or P2 (ASCII), 8-bit or 16-bit samples.

    Returns:
        ``(values, maxval)``: ``values`` is ``[H, W]`` uint16, row 0 at the top;
        ``maxval`` is the header's maximum sample value (1..65535).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise TaskError(f"{path}: cannot read ({exc})") from None
    magic = data[:2]
    if magic not in (b"P5", b"P2"):
        raise TaskError(f"{path}: not a PGM image (magic {magic!r}, expected b'P5' or b'P2')")
    header, pos = _pgm_header(path, data)
    width, height, maxval = header
    if width < 1 or height < 1 or not 1 <= maxval <= 65535:
        raise TaskError(f"{path}: bad PGM header (width {width}, height {height}, maxval {maxval})")
    count = width * height
    if magic == b"P5":
        pos += 1  # exactly one whitespace byte separates maxval from the raster
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype(np.uint8)
        need = count * dtype.itemsize
        if len(data) - pos < need:
            raise TaskError(f"{path}: truncated PGM raster ({len(data) - pos} of {need} bytes)")
        values = np.frombuffer(data, dtype=dtype, count=count, offset=pos).astype(np.uint16)
    else:
        body = re.sub(rb"#[^\n]*", b" ", data[pos:])
        tokens = body.split()
        if len(tokens) < count:
            raise TaskError(f"{path}: truncated PGM raster ({len(tokens)} of {count} samples)")
        if not all(t.isdigit() for t in tokens[:count]):
            raise TaskError(f"{path}: bad PGM raster (non-numeric sample)")
        numbers = np.array([int(t) for t in tokens[:count]], dtype=np.int64)
        if (numbers > 65535).any():
            raise TaskError(f"{path}: bad PGM raster (sample above maxval {maxval})")
        values = numbers.astype(np.uint16)
    if int(values.max()) > maxval:
        raise TaskError(f"{path}: bad PGM raster (sample {int(values.max())} above maxval {maxval})")
    return values.reshape(height, width), maxval


def _pgm_header(path: Path, data: bytes) -> tuple[tuple[int, int, int], int]:
    """Parse width, height, maxval after the magic; return them and the offset after maxval."""
    pos, numbers = 2, []
    while len(numbers) < 3:
        start = pos
        while pos < len(data) and (data[pos] in _PGM_SPACE or data[pos] == ord("#")):
            if data[pos] == ord("#"):
                end = data.find(b"\n", pos)
                pos = len(data) if end < 0 else end
            pos += 1
        if pos == start or pos >= len(data):
            raise TaskError(f"{path}: bad PGM header (expected whitespace then width, height, maxval)")
        end = pos
        while end < len(data) and data[end] in b"0123456789":
            end += 1
        if end == pos or end - pos > 9:
            raise TaskError(f"{path}: bad PGM header (expected a number at byte {pos})")
        numbers.append(int(data[pos:end]))
        pos = end
    if pos >= len(data) or data[pos] not in _PGM_SPACE:
        raise TaskError(f"{path}: bad PGM header (no whitespace after maxval)")
    return (numbers[0], numbers[1], numbers[2]), pos


def _read_pillow(path: Path) -> tuple[np.ndarray, int]:
    """Any image Pillow reads -> (``[H, W]`` values, maxval); colour channels averaged, alpha dropped."""
    from PIL import Image

    try:
        with Image.open(path) as img:
            img.load()
            if img.mode in ("I;16", "I;16B", "I;16L", "I"):
                values, maxval = np.asarray(img, dtype=np.int64), 65535
            else:
                rgb = img.convert("RGB") if img.mode not in ("L", "1") else img.convert("L")
                values, maxval = np.asarray(rgb, dtype=np.float64), 255
    except Exception as exc:  # Pillow raises many types (UnidentifiedImageError, OSError, SyntaxError ...)
        raise TaskError(f"{path}: not a readable image ({exc.__class__.__name__}: {_one_line(exc)})") from None
    if values.ndim == 3:
        values = values.mean(-1)
    return np.clip(values, 0, maxval), maxval


def _resample_to_lattice(occupied: np.ndarray, resolution: float, origin: tuple[float, float, float],
                         rules: RosmapRules) -> np.ndarray:
    """``occupied [H, W]`` pixels -> ``[30, 30]`` cells by the area rule of :func:`import_rosmaps`."""
    height, width = occupied.shape
    k = int(np.clip(math.ceil(2 * geo.CELL / resolution), rules.min_samples, rules.max_samples))
    offsets = ((np.arange(k) + 0.5) / k - 0.5) * geo.CELL
    du, dv = np.meshgrid(offsets, offsets, indexing="ij")
    samples = geo.cell_centers()[:, :, None, :] + np.stack([du.ravel(), dv.ravel()], -1)  # [30, 30, k*k, 2]
    ox, oy, yaw = origin
    dx, dy = samples[..., 0] - ox, samples[..., 1] - oy
    cos, sin = math.cos(yaw), math.sin(yaw)
    mx, my = cos * dx + sin * dy, -sin * dx + cos * dy  # world -> map frame
    col = np.floor(mx / resolution).astype(np.int64)
    row = height - 1 - np.floor(my / resolution).astype(np.int64)
    inside = (col >= 0) & (col < width) & (row >= 0) & (row < height)
    hit = np.zeros(samples.shape[:-1], dtype=bool)
    hit[inside] = occupied[row[inside], col[inside]]
    return hit.mean(-1) > rules.occupied_fraction


# -------------------------------------------------------------------- meshes
def import_meshes(paths: Sequence[PathLike], *, on_no_route: str = "skip", height: float = 0.3) -> TaskSet:
    """Import triangle meshes (any format trimesh reads: obj, stl, ply, glb, ...).

    The mesh frame is the BARN world frame (metres, z up). Each mesh is cut by the
    plane ``z = height`` (the laser height) and the cross-section rasterised onto
    the lattice: a cell is occupied when its centre lies inside the section of a
    closed (watertight) body, or when any body's section boundary comes within
    ``CYLINDER_RADIUS - MESH_RULES.contact_tolerance`` of the centre (the cell's
    cylinder would overlap the obstacle; open surfaces such as thin walls count this
    way). Wall rows are then forced filled. A mesh with no cross-section at all at
    ``height`` is an error (usually a mesh in another frame, e.g. y up).

    Args:
        paths: mesh files; tasks are named after the stems.
        on_no_route: ``"skip"``, ``"error"`` or ``"keep"`` (see the module docstring).
        height: world z of the slicing plane (metres).
    """
    _check_policy(on_no_route)
    if not math.isfinite(height):
        raise TaskError(f"slicing height must be a finite number of metres, got {height!r}")
    files = _existing_files(paths, "mesh")
    grids = [_read_mesh(path, float(height)) for path in files]
    return _assemble(files, grids, [None] * len(files), on_no_route, source="mesh")


def _load_mesh(path: Path):
    """All triangles of a mesh file as one ``trimesh.Trimesh`` (scene transforms applied: world frame)."""
    import trimesh

    try:
        scene = trimesh.load_scene(path, file_type=path.suffix.lstrip(".").lower() or None)
        geometries = scene.dump(concatenate=False)
    except Exception as exc:  # trimesh's loaders raise many types on foreign bytes
        raise TaskError(f"{path}: not a readable mesh ({exc.__class__.__name__}: {_one_line(exc)})") from None
    meshes = [g for g in geometries if isinstance(g, trimesh.Trimesh) and len(g.faces)]
    if not meshes:
        raise TaskError(f"{path}: no triangle mesh in the file")
    mesh = meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)
    if not np.isfinite(mesh.vertices).all():
        raise TaskError(f"{path}: mesh has non-finite vertex coordinates")
    return mesh


def _bodies(mesh) -> tuple[np.ndarray, np.ndarray]:
    """Edge-connected bodies of a mesh: ``(label [F] per face, closed [B] bool per body)``.

    A body is closed (watertight) when each of its edges is shared by exactly two faces.
    """
    import trimesh

    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    edges = mesh.edges_sorted.astype(np.int64)
    _, inverse, counts = np.unique(edges[:, 0] * len(mesh.vertices) + edges[:, 1],
                                   return_inverse=True, return_counts=True)
    open_edges = counts[inverse] != 2
    closed = np.ones(int(labels.max()) + 1, dtype=bool)
    closed[labels[mesh.edges_face[open_edges]]] = False
    return labels, closed


def _read_mesh(path: Path, height: float, rules: MeshRules = MESH_RULES) -> np.ndarray:
    import trimesh

    mesh = _load_mesh(path)
    segments, faces = trimesh.intersections.mesh_plane(
        mesh, [0.0, 0.0, 1.0], [0.0, 0.0, height], return_faces=True
    )
    if not len(segments):
        lo, hi = mesh.bounds[:, 2]
        raise TaskError(
            f"{path}: no cross-section at z = {height:g} m (mesh z range {lo:g} .. {hi:g}); "
            f"meshes must be z-up in the BARN world frame"
        )
    labels, closed = _bodies(mesh)
    body = labels[faces]
    order = np.argsort(body, kind="stable")
    ids, first = np.unique(body[order], return_index=True)
    grid = np.zeros((geo.GRID_SIZE, geo.GRID_SIZE), dtype=bool)
    for b, idx in zip(ids, np.split(order, first[1:])):
        grid |= _rasterize_section(np.asarray(segments)[idx, :, :2], solid=bool(closed[b]), rules=rules)
    return geo.with_walls(grid)


def _rasterize_section(segments: np.ndarray, solid: bool, rules: MeshRules) -> np.ndarray:
    """Cells hit by one body's cross-section ``segments [m, 2, 2]`` (xy) by the rule of :class:`MeshRules`."""
    centres = geo.cell_centers().reshape(-1, 2)
    reach = geo.CYLINDER_RADIUS - rules.contact_tolerance
    lo, hi = segments.reshape(-1, 2).min(0) - reach, segments.reshape(-1, 2).max(0) + reach
    near = np.flatnonzero(((centres >= lo) & (centres <= hi)).all(1))
    hit = np.zeros(len(centres), dtype=bool)
    if not len(near):
        return hit.reshape(geo.GRID_SIZE, geo.GRID_SIZE)
    p = centres[near][:, None, :]  # [n, 1, 2]
    crossings = np.zeros(len(near), dtype=np.int64)
    close = np.zeros(len(near), dtype=bool)
    for start in range(0, len(segments), rules.segment_chunk):
        a, b = segments[start:start + rules.segment_chunk, 0], segments[start:start + rules.segment_chunk, 1]
        ab = b - a  # [m, 2]
        t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-18), 0.0, 1.0)
        dist = np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)  # [n, m]
        close |= (dist < reach).any(1)
        if solid:  # even-odd rule, ray towards +x
            py, px = p[..., 1], p[..., 0]
            spans = (a[:, 1] > py) != (b[:, 1] > py)
            with np.errstate(divide="ignore", invalid="ignore"):
                x_cross = a[:, 0] + (py - a[:, 1]) * ab[:, 0] / ab[:, 1]
            crossings += (spans & (px < x_cross)).sum(1)
    hit[near] = close | (crossings % 2 == 1)
    return hit.reshape(geo.GRID_SIZE, geo.GRID_SIZE)


# -------------------------------------------------------------------- shared
def _check_policy(on_no_route: str) -> None:
    if on_no_route not in NO_ROUTE_POLICIES:
        raise TaskError(f"on_no_route must be one of {', '.join(NO_ROUTE_POLICIES)}, got {on_no_route!r}")


def _existing_files(paths: Sequence[PathLike], kind: str) -> list[Path]:
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    files = [Path(p) for p in paths]
    if not files:
        raise TaskError(f"no {kind} files given")
    for path in files:
        if not path.is_file():
            raise TaskError(f"{path}: no such {kind} file")
    return files


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _assemble(files: list[Path], grids: list[np.ndarray], published: list[np.ndarray | None],
              on_no_route: str, source: str) -> TaskSet:
    """Attach routes (published or planned), apply ``on_no_route``, build the TaskSet."""
    grids_arr = np.stack(grids)
    lengths = np.full(len(files), np.nan, np.float64)
    routes: list[np.ndarray] = [np.zeros((0, 2), np.float32)] * len(files)
    for i, points in enumerate(published):
        if points is not None:
            xy = geo.barn_path_to_world(points)
            routes[i] = np.concatenate([[geo.START_XY], xy, [geo.GOAL_XY]]).astype(np.float32)
            lengths[i] = published_path_length(xy)
    plan = [i for i, points in enumerate(published) if points is None]
    if plan:
        from barn_nav.maps.paths import shortest_paths

        planned_lengths, planned_paths = shortest_paths(grids_arr[plan])
        for j, i in enumerate(plan):
            lengths[i] = float(planned_lengths[j])
            routes[i] = np.asarray(planned_paths[j], np.float32).reshape(-1, 2)

    keep, skipped = [], []
    for i, path in enumerate(files):
        if np.isfinite(lengths[i]):
            keep.append(i)
            continue
        reason = "no collision-free route from start to goal"
        if on_no_route == "error":
            raise TaskError(f"{path}: {reason}")
        if on_no_route == "keep":
            lengths[i], routes[i] = np.inf, np.zeros((0, 2), np.float32)
            keep.append(i)
        else:
            warnings.warn(f"{path}: {reason}; skipped", stacklevel=3)
            skipped.append({"file": str(path), "reason": reason})
    if not keep:
        first = skipped[0]
        raise TaskError(f"no maps imported: all {len(files)} files were skipped ({first['file']}: {first['reason']})")
    taskset = TaskSet.from_grids(
        grids_arr[keep],
        names=[files[i].stem for i in keep],
        path_length=lengths[keep].astype(np.float32),
    ).with_paths([routes[i] for i in keep])
    taskset.attrs = {"source": source, "files": [str(files[i]) for i in keep], "skipped": skipped}
    return taskset
