"""Importers: BARN Gazebo worlds, ROS map_server maps, triangle meshes."""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from barn_nav import geometry as geo
from barn_nav.maps import TaskError
from barn_nav.maps.exporters import export_task, rosmap_image
from barn_nav.maps.importers import (
    import_barn_worlds,
    import_meshes,
    import_rosmaps,
    published_path_length,
    read_pgm,
)
from barn_nav.maps.paths import has_route
from barn_nav.maps.taskset import TaskSet

BARN = Path(__file__).resolve().parents[2] / "shared" / "barn"
FAST = settings(max_examples=25, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


def barn_dir() -> Path:
    if not (BARN / "worlds").is_dir():
        pytest.skip(f"BARN reference data not found at {BARN} (a checkout without ../shared/barn)")
    return BARN


# ------------------------------------------------------------------ fixtures
def open_grid() -> np.ndarray:
    """Walls and a few obstacles, with a route."""
    grid = geo.open_field()
    grid[5:9, 10] = True
    grid[20, 3:7] = True
    grid[14, 22] = True
    return grid


def blocked_grid() -> np.ndarray:
    """Walls and a full line of cylinders across the field: no route."""
    grid = geo.open_field()
    grid[:, 15] = True
    return grid


_MODEL = """
    <model name='unit_cylinder_{i}'>
      <static>1</static>
      <pose frame=''>{x:.6f} {y:.6f} 0.000000 0 0 0</pose>
      <link name='link'>
        <collision name='collision'><geometry>
          <cylinder><radius>{r:.6f}</radius><length>1</length></cylinder>
        </geometry></collision>
        <visual name='visual'><geometry>
          <cylinder><radius>{r:.6f}</radius><length>1</length></cylinder>
        </geometry></visual>
      </link>
    </model>"""
_STATE_MODEL = "<model name='unit_cylinder_{i}'><pose frame=''>{x:.6f} {y:.6f} 0 0 0 0</pose></model>"


def world_text(cylinders, radius: float = geo.CYLINDER_RADIUS, state_only=(), compact=False) -> str:
    """A Gazebo world in BARN's layout; ``<state>`` repeats the poses plus ``state_only``.

    ``compact`` writes the models without their links (pose only), as in ``<state>``.
    """
    model = _STATE_MODEL if compact else _MODEL
    models = "".join(model.format(i=i, x=x, y=y, r=radius) for i, (x, y) in enumerate(cylinders))
    every = list(cylinders) + list(state_only)
    state = "".join(_STATE_MODEL.format(i=i, x=x, y=y) for i, (x, y) in enumerate(every))
    return (
        "<sdf version='1.6'>\n  <world name='default'>\n"
        "    <model name='ground_plane'><static>1</static><pose>0 0 0 0 0 0</pose></model>"
        f"{models}\n    <state world_name='default'>{state}</state>\n  </world>\n</sdf>\n"
    )


def write_world(path: Path, grid: np.ndarray, **kwargs) -> Path:
    path.write_text(world_text(geo.scene_cylinders(grid), **kwargs))
    return path


def write_rosmap(folder: Path, name: str, image: np.ndarray, *, suffix=".pgm", fmt="P5", maxval=255,
                 origin=(-4.5, 5.1, 0.0), resolution=0.05, negate=0, mode=None, extra_yaml="") -> Path:
    """A map_server map: ``image [H, W]`` values (row 0 at the top) and its YAML."""
    image_path = folder / f"{name}{suffix}"
    if suffix == ".pgm":
        height, width = image.shape
        head = f"{fmt}\n# test map\n{width} {height}\n{maxval}\n".encode()
        if fmt == "P5":
            dtype = ">u2" if maxval > 255 else np.uint8
            body = image.astype(dtype).tobytes()
        else:
            body = "\n".join(" ".join(str(int(v)) for v in row) for row in image).encode() + b"\n"
        image_path.write_bytes(head + body)
    else:
        Image.fromarray(image).save(image_path)
    lines = [f"image: {image_path.name}", f"resolution: {resolution}", f"origin: {list(origin)}",
             f"negate: {negate}", "occupied_thresh: 0.65", "free_thresh: 0.196"]
    if mode:
        lines.append(f"mode: {mode}")
    yaml_path = folder / f"{name}.yaml"
    yaml_path.write_text("\n".join(lines) + "\n" + extra_yaml)
    return yaml_path


# ------------------------------------------------------- BARN worlds (real)
def test_barn_worlds_have_one_cell_per_field_cylinder():
    barn = barn_dir()
    worlds = sorted((barn / "worlds").glob("world_*.world"))
    ts = import_barn_worlds(worlds)
    assert list(ts.names) == [w.stem for w in worlds]
    for i, world in enumerate(worlds):
        models = world.read_text().split("<state")[0]  # <state> repeats every pose
        poses = re.findall(r"<model name='unit_cylinder_\d+'>\s*<static>1</static>\s*<pose[^>]*>([^<]+)</pose>",
                           models)
        field = sum(float(pose.split()[1]) > 5.1 for pose in poses)
        assert len(poses) > geo.FIXED_CYLINDERS.shape[0] and field > 0
        assert ts.grids[i].sum() == field, world.name


def test_barn_world_published_paths_lie_in_free_cells():
    barn = barn_dir()
    worlds = sorted((barn / "worlds").glob("world_*.world"))
    ts = import_barn_worlds(worlds)
    for i, world in enumerate(worlds):
        cells = geo.barn_path_to_cells(np.load(world.with_name(world.stem.replace("world", "path") + ".npy")))
        inside = ((cells >= 0) & (cells < geo.GRID_SIZE)).all(1)
        assert inside.any()
        assert not ts.grids[i][cells[inside, 0], cells[inside, 1]].any(), world.name


def test_barn_worlds_match_barn300_cylinders_and_paths():
    barn = barn_dir()
    worlds = sorted((barn / "worlds").glob("world_*.world"))
    ts = import_barn_worlds(worlds)
    with np.load(barn / "barn300.npz") as ref:
        for i, world in enumerate(worlds):
            n = int(world.stem.split("_")[1])
            cylinders = ref[f"cylinders_{n}"]
            expected = np.zeros_like(ts.grids[i])
            rc = geo.world_to_cell(cylinders[cylinders[:, 1] > 5.1])
            expected[rc[:, 0], rc[:, 1]] = True
            np.testing.assert_array_equal(ts.grids[i], expected)
            corridor = np.round(cylinders[cylinders[:, 1] <= 5.1], 6)
            assert {tuple(p) for p in corridor} == {tuple(p) for p in geo.FIXED_CYLINDERS}
            published = geo.barn_path_to_world(ref[f"path_{n}"])
            np.testing.assert_allclose(ts.path(i)[1:-1], published, atol=1e-5)
            np.testing.assert_allclose(ts.path(i)[[0, -1]], [geo.START_XY, geo.GOAL_XY], atol=1e-6)
            assert ts.path_length[i] == pytest.approx(published_path_length(published), rel=1e-6)
    assert ts.attrs["source"] == "barn_world" and ts.attrs["skipped"] == []


def test_all_300_barn_layouts_import_with_free_published_paths(tmp_path):
    """Every layout of barn300.npz, written as a world with its published path beside it."""
    barn = barn_dir()
    with np.load(barn / "barn300.npz") as ref:
        data = {k: ref[k] for k in ref.files}
    worlds = []
    for n in range(len(data) // 2):
        worlds.append(tmp_path / f"world_{n}.world")
        worlds[-1].write_text(world_text(data[f"cylinders_{n}"], compact=True))
        np.save(tmp_path / f"path_{n}.npy", data[f"path_{n}"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # every corridor is the fixed one, every wall complete
        ts = import_barn_worlds(worlds)
    assert len(ts) == 300
    field = np.array([(data[f"cylinders_{n}"][:, 1] > 5.1).sum() for n in range(300)])
    np.testing.assert_array_equal(ts.grids.sum((1, 2)), field)
    assert (field.min(), field.max()) == (85, 269)  # the README's measured range
    for n in range(300):
        cells = geo.barn_path_to_cells(data[f"path_{n}"])
        inside = ((cells >= 0) & (cells < geo.GRID_SIZE)).all(1)
        assert not ts.grids[n][cells[inside, 0], cells[inside, 1]].any(), n
    assert has_route(ts.grids).all()


# -------------------------------------------------------- BARN worlds (made)
def test_world_state_section_is_not_read(tmp_path):
    grid = open_grid()
    ghost = [(geo.FIELD_X0 + 0.15 * 12, geo.FIELD_Y0 + 0.15 * 12)]  # in <state> only
    path = write_world(tmp_path / "world_7.world", grid, state_only=ghost)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ts = import_barn_worlds([path])
    np.testing.assert_array_equal(ts.grids[0], grid)
    assert list(ts.names) == ["world_7"]
    # no path_7.npy beside it: the route is planned, from the start to the goal
    assert np.isfinite(ts.path_length[0]) and ts.path_length[0] > 10.0
    np.testing.assert_allclose(ts.path(0)[[0, -1]], [geo.START_XY, geo.GOAL_XY], atol=1e-6)


def test_world_uses_published_path_beside_it(tmp_path):
    path = write_world(tmp_path / "world_3.world", open_grid())
    points = np.array([[16, 0], [16, 10], [15, 20], [15, 31]])
    np.save(tmp_path / "path_3.npy", points)
    ts = import_barn_worlds([path])
    xy = geo.barn_path_to_world(points)
    np.testing.assert_allclose(ts.path(0), np.concatenate([[geo.START_XY], xy, [geo.GOAL_XY]]), atol=1e-5)
    chain = np.concatenate([[geo.START_XY], xy, [geo.GOAL_XY]])
    assert ts.path_length[0] == pytest.approx(np.linalg.norm(np.diff(chain, axis=0), axis=1).sum(), rel=1e-6)


def test_world_corridor_mismatch_warns_and_is_ignored(tmp_path):
    grid = open_grid()
    cylinders = np.concatenate([geo.FIXED_CYLINDERS[1:], [[-2.25, 1.5]], geo.grid_to_cylinders(grid)])
    path = tmp_path / "world_1.world"
    path.write_text(world_text(cylinders))
    with pytest.warns(UserWarning, match=r"world_1.world: corridor differs .*1 extra, 1 missing"):
        ts = import_barn_worlds([path])
    np.testing.assert_array_equal(ts.grids[0], grid)


def test_world_missing_walls_are_filled_with_a_warning(tmp_path):
    grid = open_grid()
    grid[0, 4] = False
    path = write_world(tmp_path / "world_2.world", grid)
    with pytest.warns(UserWarning, match="wall rows"):
        ts = import_barn_worlds([path])
    assert ts.grids[0][0].all()


@pytest.mark.parametrize(
    "text, problem",
    [
        ("<sdf><world name='w'><model name='unit_cylinder_0'>", "XML error"),
        ("<sdf version='1.6'><world name='w'></world></sdf>", "no unit_cylinder"),
        ("<sdf><model name='unit_cylinder_0'/></sdf>", "no <world>"),
        ("\x00\xff garbage", "XML error"),
        ("<sdf><world><model name='unit_cylinder_0'><pose>1 two 3</pose></model></world></sdf>", "malformed <pose>"),
        (world_text([(-2.25, 7.0)]), "off the 0.15 m lattice"),
        (world_text([(-2.25, 11.0)]), "outside the 30 x 30 obstacle field"),
        (world_text([(-2.325, 7.125)], radius=0.1), "radius 0.1 m"),
    ],
)
def test_bad_world_raises_task_error_naming_the_file(tmp_path, text, problem):
    path = tmp_path / "bad.world"
    path.write_text(text, encoding="latin-1")
    with pytest.raises(TaskError, match=problem) as info:
        import_barn_worlds([path])
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_bad_published_path_raises(tmp_path):
    path = write_world(tmp_path / "world_4.world", open_grid())
    np.save(tmp_path / "path_4.npy", np.zeros((3, 3), np.int64))
    with pytest.raises(TaskError, match=r"path_4.npy: a BARN path must have shape \[n, 2\]"):
        import_barn_worlds([path])


def test_missing_file_and_empty_list_raise(tmp_path):
    with pytest.raises(TaskError, match="no such world file"):
        import_barn_worlds([tmp_path / "nope.world"])
    with pytest.raises(TaskError, match="no world files given"):
        import_barn_worlds([])


@FAST
@given(cut=st.floats(0.0, 0.995))
def test_truncated_world_raises_task_error(tmp_path, cut):
    text = world_text(geo.scene_cylinders(open_grid()))
    path = tmp_path / "trunc.world"
    path.write_text(text[: int(cut * len(text.rstrip()))])
    with pytest.raises(TaskError, match="trunc.world"):
        import_barn_worlds([path])


@FAST
@given(data=st.binary(max_size=2048), suffix=st.sampled_from([".world", ".pgm"]))
def test_garbage_world_and_pgm_raise_task_error(tmp_path, data, suffix):
    path = tmp_path / f"garbage{suffix}"
    path.write_bytes(data)
    with pytest.raises(TaskError, match="garbage"):
        if suffix == ".world":
            import_barn_worlds([path])
        else:
            read_pgm(path)


@FAST
@given(data=st.binary(max_size=2048), suffix=st.sampled_from([".stl", ".obj", ".ply", ".glb", ".off"]))
def test_garbage_mesh_raises_only_task_error(tmp_path, data, suffix):
    path = tmp_path / f"garbage{suffix}"
    path.write_bytes(data)
    try:
        ts = import_meshes([path], on_no_route="keep")
    except TaskError as exc:
        assert str(path) in str(exc)
    else:  # bytes that happen to parse as triangles are a valid (if odd) map
        assert ts.grids.shape == (1, geo.GRID_SIZE, geo.GRID_SIZE)


@FAST
@given(data=st.binary(max_size=512))
def test_garbage_yaml_raises_task_error(tmp_path, data):
    path = tmp_path / "garbage.yaml"
    path.write_bytes(data)
    with pytest.raises(TaskError, match="garbage.yaml"):
        import_rosmaps([path])


# ----------------------------------------------------------------- no route
def test_no_route_policies(tmp_path):
    good = write_world(tmp_path / "world_10.world", open_grid())
    bad = write_world(tmp_path / "world_11.world", blocked_grid())
    assert not has_route(blocked_grid()[None])[0]

    with pytest.warns(UserWarning, match="world_11.world: no collision-free route"):
        ts = import_barn_worlds([good, bad], on_no_route="skip")
    assert list(ts.names) == ["world_10"]
    assert ts.attrs["skipped"] == [{"file": str(bad), "reason": "no collision-free route from start to goal"}]
    assert ts.attrs["files"] == [str(good)]

    with pytest.raises(TaskError, match="world_11.world: no collision-free route"):
        import_barn_worlds([good, bad], on_no_route="error")

    ts = import_barn_worlds([good, bad], on_no_route="keep")
    assert list(ts.names) == ["world_10", "world_11"]
    assert np.isfinite(ts.path_length[0]) and ts.path_length[1] == np.inf and len(ts.path(1)) == 0

    with pytest.warns(UserWarning), pytest.raises(TaskError, match="no maps imported: all 1"):
        import_barn_worlds([bad])
    with pytest.raises(TaskError, match="on_no_route must be one of skip, error, keep"):
        import_barn_worlds([good], on_no_route="drop")


# ------------------------------------------------------------------ rosmaps
def test_rosmap_encodings_give_the_same_grid(tmp_path):
    grid = open_grid()
    image = rosmap_image(grid)  # 0 occupied, 254 free
    maps = [
        write_rosmap(tmp_path, "p5", image),
        write_rosmap(tmp_path, "p2", image, fmt="P2"),
        write_rosmap(tmp_path, "p5_16", image.astype(np.uint16) * 257, maxval=65535),
        write_rosmap(tmp_path, "p2_16", image.astype(np.uint16) * 257, fmt="P2", maxval=65535),
        write_rosmap(tmp_path, "negated", 254 - image, negate=1),
        write_rosmap(tmp_path, "png", image, suffix=".png"),
        write_rosmap(tmp_path, "png16", image.astype(np.uint16) * 257, suffix=".png"),
        write_rosmap(tmp_path, "rgb", np.repeat(image[..., None], 3, -1), suffix=".png"),
        write_rosmap(tmp_path, "raw", np.where(image == 0, 100, 0).astype(np.uint8), mode="raw"),
        write_rosmap(tmp_path, "scale", image, mode="scale"),
    ]
    ts = import_rosmaps(maps)
    assert list(ts.names) == [m.stem for m in maps]
    for i in range(len(maps)):
        np.testing.assert_array_equal(ts.grids[i], grid, err_msg=maps[i].name)
    assert np.isfinite(ts.path_length).all()


def test_rosmap_origin_pose_places_the_map(tmp_path):
    grid = open_grid()
    image = rosmap_image(grid)
    # the same map drawn in a frame turned by 90 degrees about the field's lower-right corner
    turned = image[::-1, :].T
    ts = import_rosmaps([write_rosmap(tmp_path, "turned", turned, origin=(0.0, 5.1, math.pi / 2))])
    np.testing.assert_array_equal(ts.grids[0], grid)
    # shifted one cell (0.15 m) along +x: every obstacle moves one row
    shifted = import_rosmaps([write_rosmap(tmp_path, "shifted", image, origin=(-4.35, 5.1, 0.0))])
    expected = geo.open_field()
    expected[1:] |= grid[:-1]
    expected[list(geo.WALL_ROWS)] = True
    np.testing.assert_array_equal(shifted.grids[0], expected)


def test_rosmap_area_rule_and_partial_cover(tmp_path):
    free = np.full((90, 90), 254, np.uint8)
    line = free.copy()
    line[:, 31] = 0  # a one-pixel wall along y through row r = 10: covers 1/3 of each cell
    speck = free.copy()
    speck[45, 31] = 0  # a single pixel: 1/9 of a cell
    half = np.full((45, 90), 0, np.uint8)  # a fully occupied map covering only y in [5.1, 7.35]
    ts = import_rosmaps([write_rosmap(tmp_path, "line", line), write_rosmap(tmp_path, "speck", speck),
                         write_rosmap(tmp_path, "half", half)], on_no_route="keep")
    expected = geo.open_field()
    expected[10, :] = True
    np.testing.assert_array_equal(ts.grids[0], expected)
    np.testing.assert_array_equal(ts.grids[1], geo.open_field())
    assert ts.grids[2][:, :15].all() and not ts.grids[2][1:-1, 15:].any()
    assert ts.path_length[2] == np.inf


@pytest.mark.parametrize(
    "image_bytes, problem",
    [
        (b"P6\n2 2\n255\n" + bytes(12), "not a PGM image"),
        (b"P5\n2 x\n255\n" + bytes(4), "bad PGM header"),
        (b"P5\n2 2\n0\n" + bytes(4), "bad PGM header"),
        (b"P5 2 2 255", "bad PGM header"),
        (b"P5\n4 4\n255\n" + bytes(5), "truncated PGM raster"),
        (b"P2\n2 2\n255\n1 2 3", "truncated PGM raster"),
        (b"P2\n2 2\n9\n1 2 3 10", "above maxval"),
    ],
)
def test_bad_pgm_raises_task_error(tmp_path, image_bytes, problem):
    yaml_path = write_rosmap(tmp_path, "m", np.zeros((2, 2), np.uint8))
    (tmp_path / "m.pgm").write_bytes(image_bytes)
    with pytest.raises(TaskError, match=problem) as info:
        import_rosmaps([yaml_path])
    assert "m.pgm" in str(info.value)


@pytest.mark.parametrize(
    "yaml_text, problem",
    [
        ("image: m.pgm\nresolution: 0.05\n", "missing keys: origin, occupied_thresh, free_thresh, negate"),
        ("- a\n- b\n", "not a map_server YAML"),
        ("image: m.pgm\nresolution: [1\n", "not a YAML file"),
        ("image: m.pgm\nresolution: -0.05\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.2\n",
         "resolution = -0.05 is out of range"),
        ("image: m.pgm\nresolution: 0.05\norigin: [0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.2\n",
         r"origin must be \[x, y, yaw\]"),
        ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 2\noccupied_thresh: 0.65\nfree_thresh: 0.2\n",
         "negate must be 0 or 1"),
        ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.2\n"
         "mode: fancy\n", "mode must be one of"),
        ("image: gone.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.2\n",
         "image 'gone.pgm' not found"),
    ],
)
def test_bad_map_yaml_raises_task_error(tmp_path, yaml_text, problem):
    write_rosmap(tmp_path, "m", np.zeros((2, 2), np.uint8))
    path = tmp_path / "m.yaml"
    path.write_text(yaml_text)
    with pytest.raises(TaskError, match=problem) as info:
        import_rosmaps([path])
    assert str(path) in str(info.value)


def test_bad_png_raises_task_error(tmp_path):
    yaml_path = write_rosmap(tmp_path, "m", np.zeros((2, 2), np.uint8), suffix=".png")
    (tmp_path / "m.png").write_bytes(b"\x89PNG\r\n\x1a\n not really")
    with pytest.raises(TaskError, match="m.png: not a readable image"):
        import_rosmaps([yaml_path])


# ------------------------------------------------------------------- meshes
def _save(mesh, path: Path) -> Path:
    data = mesh.export(file_type=path.suffix[1:])
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


def test_mesh_solids_and_open_walls(tmp_path):
    centres = geo.cell_centers()
    # a solid box spanning the cell centres of rows 4..6, columns 10..12 (z 0..1)
    lo, hi = centres[4, 10] - 0.05, centres[6, 12] + 0.05
    box = trimesh.creation.box(bounds=[[*lo, 0.0], [*hi, 1.0]])
    # an open, zero-thickness wall along the centres of row 20, columns 5..9
    a, b = centres[20, 5], centres[20, 9]
    wall = trimesh.Trimesh(vertices=[[*a, 0], [*b, 0], [*b, 1], [*a, 1]], faces=[[0, 1, 2], [0, 2, 3]])
    assert box.is_watertight and not wall.is_watertight
    ts = import_meshes([_save(box, tmp_path / "box.stl"), _save(wall, tmp_path / "wall.ply")],
                       on_no_route="keep")
    expected = geo.open_field()
    expected[4:7, 10:13] = True
    np.testing.assert_array_equal(ts.grids[0], expected)
    expected = geo.open_field()
    expected[20, 5:10] = True
    np.testing.assert_array_equal(ts.grids[1], expected)
    assert list(ts.names) == ["box", "wall"]


def test_mesh_height_selects_the_cross_section(tmp_path):
    centre = geo.cell_centers()[12, 12]
    low = trimesh.creation.cylinder(radius=geo.CYLINDER_RADIUS, height=0.2)
    low.apply_translation([*centre, 0.1])
    path = _save(low, tmp_path / "low.obj")
    ts = import_meshes([path], height=0.1)
    assert ts.grids[0][12, 12] and ts.grids[0].sum() == 61
    with pytest.raises(TaskError, match=r"low.obj: no cross-section at z = 0.3 m .*z-up"):
        import_meshes([path])


def test_not_a_mesh_raises_task_error(tmp_path):
    text = tmp_path / "notes.obj"
    text.write_text("this is not a mesh\n")
    with pytest.raises(TaskError, match="notes.obj"):
        import_meshes([text])
    png = tmp_path / "picture.glb"
    png.write_bytes(b"glTF\x02\x00\x00\x00" + bytes(40))
    with pytest.raises(TaskError, match="picture.glb: not a readable mesh"):
        import_meshes([png])


def test_exported_rosmap_and_mesh_round_trip_with_paths(tmp_path):
    ts = TaskSet.from_grids(np.stack([open_grid(), blocked_grid()]), names=["open", "blocked"])
    files = [export_task(ts, i, fmt, tmp_path / f"{n}_{fmt}")[0] for i, n in enumerate(ts.names)
             for fmt in ("rosmap", "obj")]
    back = TaskSet.concatenate([import_rosmaps(files[0::2], on_no_route="keep"),
                                import_meshes(files[1::2], on_no_route="keep")])
    np.testing.assert_array_equal(back.grids, ts.grids[[0, 1, 0, 1]])
    assert np.isfinite(back.path_length[[0, 2]]).all() and np.isinf(back.path_length[[1, 3]]).all()
