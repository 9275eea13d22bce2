"""Exporters: ROS maps, glb/obj meshes and MJCF of one task, and their round trips."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import trimesh
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from barn_nav import geometry as geo
from barn_nav.maps import TaskError, TaskSet
from barn_nav.maps.exporters import FORMATS, export_task, task_scene
from barn_nav.maps.importers import import_meshes, import_rosmaps, read_pgm

FAST = settings(max_examples=25, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture])
FEW = settings(FAST, max_examples=8)


def random_grid(seed: int, fill: float) -> np.ndarray:
    """A random task: each interior cell occupied with probability ``fill``, walls filled."""
    grid = np.random.default_rng(seed).random((geo.GRID_SIZE, geo.GRID_SIZE)) < fill
    grid[list(geo.WALL_ROWS)] = True
    return grid


def one_task(grid: np.ndarray, name: str = "task") -> TaskSet:
    return TaskSet.from_grids(grid[None], names=[name])


grids = st.builds(random_grid, seed=st.integers(0, 2**32 - 1), fill=st.sampled_from([0.0, 0.1, 0.3, 0.6, 1.0]))


# ------------------------------------------------------------------ rosmap
def test_rosmap_files_hold_the_field_at_5cm(tmp_path):
    grid = random_grid(0, 0.3)
    yaml_path, pgm_path = export_task(one_task(grid, "world_9"), 0, "rosmap", tmp_path)
    assert (yaml_path.name, pgm_path.name) == ("world_9.yaml", "world_9.pgm")
    meta = yaml.safe_load(yaml_path.read_text())
    assert meta == {"image": "world_9.pgm", "mode": "trinary", "resolution": 0.05, "origin": [-4.5, 5.1, 0.0],
                    "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196}
    assert pgm_path.read_bytes().startswith(b"P5\n")
    image, maxval = read_pgm(pgm_path)
    assert image.shape == (90, 90) and maxval == 255
    assert set(np.unique(image)) <= {0, 254}
    # cell (r, c) is the 3 x 3 block of columns 3r.. and rows counted from the bottom 3c..
    blocks = image[::-1].reshape(30, 3, 30, 3).transpose(2, 0, 3, 1)  # [r, c, 3, 3]
    np.testing.assert_array_equal((blocks == 0).all((2, 3)), grid)
    np.testing.assert_array_equal((blocks == 254).all((2, 3)), ~grid)


@FAST
@given(grid=grids)
def test_rosmap_round_trip_gives_the_same_grid(tmp_path, grid):
    files = export_task(one_task(grid), 0, "rosmap", tmp_path / "map.yaml")
    back = import_rosmaps([files[0]], on_no_route="keep")
    np.testing.assert_array_equal(back.grids[0], grid)


def test_exports_are_byte_stable(tmp_path):
    task = one_task(random_grid(1, 0.2))
    for fmt in ("rosmap", "glb", "obj"):
        first = [p.read_bytes() for p in export_task(task, 0, fmt, tmp_path / "a" / fmt)]
        second = [p.read_bytes() for p in export_task(task, 0, fmt, tmp_path / "b" / fmt)]
        assert first == second, fmt


# -------------------------------------------------------------------- mesh
def test_task_scene_holds_floor_corridor_and_field_cylinders():
    grid = random_grid(2, 0.2)
    scene = task_scene(grid)
    nodes = set(scene.graph.nodes_geometry)
    field = {f"cell_{r:02d}_{c:02d}" for r, c in zip(*np.nonzero(grid))}
    assert nodes == {"floor"} | {f"fixed_{i:03d}" for i in range(len(geo.FIXED_CYLINDERS))} | field
    meshes = {name: scene.geometry[scene.graph[name][1]] for name in ("floor", "fixed_000")}
    floor_box = meshes["floor"].bounds + scene.graph["floor"][0][:3, 3]
    assert floor_box[1, 2] == pytest.approx(0.0)
    assert (floor_box[0, :2] < [geo.FIELD_X0, 0.0]).all() and (floor_box[1, :2] > geo.GOAL_XY).all()
    cylinder = meshes["fixed_000"]
    assert cylinder.is_watertight
    np.testing.assert_allclose(cylinder.bounds[:, 2], [0.0, geo.CYLINDER_HEIGHT])
    radii = np.linalg.norm(cylinder.vertices[:, :2], axis=1)
    assert radii.max() == pytest.approx(geo.CYLINDER_RADIUS)


def test_obj_export_keeps_every_cylinder_a_separate_closed_body(tmp_path):
    grid = random_grid(3, 0.5)
    (path,) = export_task(one_task(grid), 0, "obj", tmp_path / "scene")
    assert path.name == "scene.obj"
    mesh = trimesh.load(path, file_type="obj")
    bodies = mesh.split(only_watertight=False)
    assert len(bodies) == len(geo.FIXED_CYLINDERS) + grid.sum() + 1
    assert all(body.is_watertight for body in bodies)


@FEW
@given(grid=grids, fmt=st.sampled_from(["obj", "glb"]))
def test_mesh_round_trip_gives_the_same_grid(tmp_path, grid, fmt):
    (path,) = export_task(one_task(grid), 0, fmt, tmp_path)
    back = import_meshes([path], on_no_route="keep")
    np.testing.assert_array_equal(back.grids[0], grid)


@pytest.mark.parametrize("height", [0.05, 0.3, 0.95])
def test_mesh_round_trip_at_any_laser_height(tmp_path, height):
    grid = random_grid(4, 0.3)
    (path,) = export_task(one_task(grid), 0, "glb", tmp_path)
    np.testing.assert_array_equal(import_meshes([path], on_no_route="keep", height=height).grids[0], grid)


# -------------------------------------------------------------------- mjcf
@pytest.mark.skipif(importlib.util.find_spec("barn_nav.mjcf") is None, reason="barn_nav.mjcf not written yet")
def test_mjcf_export_loads_in_mujoco(tmp_path):
    mujoco = pytest.importorskip("mujoco")
    grid = random_grid(5, 0.2)
    (path,) = export_task(one_task(grid, "w"), 0, "mjcf", tmp_path)
    assert path.name == "w.xml"
    model = mujoco.MjModel.from_xml_path(str(path))
    names = [model.geom(i).name for i in range(model.ngeom)]
    assert sum(n.startswith("cell_") for n in names) == grid.sum()


# ------------------------------------------------------------ out and errors
def test_output_paths(tmp_path):
    task = one_task(random_grid(6, 0.1), "t")
    assert export_task(task, 0, "rosmap", tmp_path / "m.yml") == [tmp_path / "m.yml", tmp_path / "m.pgm"]
    assert yaml.safe_load((tmp_path / "m.yml").read_text())["image"] == "m.pgm"
    assert export_task(task, -1, "glb", tmp_path / "sub" / "x.glb") == [tmp_path / "sub" / "x.glb"]
    assert export_task(task, 0, "obj", tmp_path) == [tmp_path / "t.obj"]
    assert sorted(FORMATS) == ["glb", "mjcf", "obj", "rosmap"]


def _left(folder):
    return sorted(p.name for p in folder.rglob("*"))


def test_bad_export_arguments_raise_and_write_nothing(tmp_path):
    task = one_task(random_grid(7, 0.1), "t")
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(TaskError, match="unknown export format 'png'; expected one of rosmap, glb, obj, mjcf"):
        export_task(task, 0, "png", out)
    with pytest.raises(TaskError, match="task index 1 out of range for a task set of 1 tasks"):
        export_task(task, 1, "obj", out)
    with pytest.raises(TaskError, match=r"m.obj: suffix '.obj' does not fit this format \(expected '.glb'\)"):
        export_task(task, 0, "glb", out / "m.obj")
    wrong = TaskSet.from_grids(np.zeros((1, 30, 30), bool), names=["w"])
    wrong.grids = np.zeros((1, 20, 20), bool)
    with pytest.raises(TaskError, match=r"task 'w': task grid must have shape \[N, 30, 30\], got \[20, 20\]"):
        export_task(wrong, 0, "rosmap", out)
    assert _left(out) == []


def test_failed_write_leaves_no_new_file(tmp_path):
    task = one_task(random_grid(8, 0.1), "t")
    (tmp_path / "t.pgm").mkdir()  # the image target is taken by a folder
    with pytest.raises(TaskError, match=r"t.pgm: cannot write"):
        export_task(task, 0, "rosmap", tmp_path)
    assert _left(tmp_path) == ["t.pgm"]
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(TaskError, match="cannot write"):
        export_task(task, 0, "glb", blocker / "x.glb")
    assert _left(tmp_path) == ["file", "t.pgm"]
