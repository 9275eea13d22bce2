"""Scene pictures, rollout animations and the ``gcl render`` command."""

from __future__ import annotations

import importlib.util

import imageio.v3 as iio
import matplotlib.pyplot as plt
import numpy as np
import pytest

from barn_nav import geometry as geo
from barn_nav import render
from barn_nav.maps import TaskSet
from barn_nav.sim.config import SimConfig
from gcl.cli import main as gcl_main

SIM = SimConfig()
START = np.array([*geo.START_XY, geo.START_YAW])


def wall_across() -> np.ndarray:
    grid = geo.open_field()
    grid[:, 10] = True
    return grid


@pytest.fixture(scope="module")
def task_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("tasks") / "two.npz"
    ts = TaskSet.from_grids(np.stack([geo.open_field(), wall_across()]), names=["open", "blocked"])
    ts = ts.with_paths([np.array([[-2.25, 3.0], [-2.25, 13.0]]), np.zeros((0, 2))])
    ts.save(path)
    return path


def test_ray_segments_start_at_the_laser_and_have_the_ranges():
    ranges = np.linspace(0.5, 3.0, SIM.num_beams)
    seg = render.ray_segments(START, ranges, SIM)
    assert seg.shape == (SIM.num_beams, 2, 2)
    # robot faces +y: the laser's forward offset moves it up in y
    np.testing.assert_allclose(seg[:, 0], np.broadcast_to([geo.START_XY[0], geo.START_XY[1] + SIM.laser_offset[0]],
                                                          (SIM.num_beams, 2)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1), ranges)
    # beam 0 points -135 deg from the heading (down-right of a robot facing +y), counter-clockwise after
    first = seg[0, 1] - seg[0, 0]
    assert first[0] > 0 and first[1] < 0
    last = seg[-1, 1] - seg[-1, 0]
    assert last[0] < 0 and last[1] < 0
    with pytest.raises(ValueError, match="shape"):
        render.ray_segments(START, ranges[:10], SIM)


def test_footprint_corners_match_the_robot_size():
    corners = render.footprint_corners(START)
    xs, ys = corners[:, 0], corners[:, 1]
    assert xs.max() - xs.min() == pytest.approx(geo.ROBOT_WIDTH)  # facing +y: width along x
    assert ys.max() - ys.min() == pytest.approx(geo.ROBOT_LENGTH)


def test_draw_scene_draws_every_cylinder_and_the_robot():
    grid = wall_across()
    ranges = np.full(SIM.num_beams, 2.0)
    ax = render.draw_scene(grid, pose=START, lidar=ranges, sim=SIM, path=np.array([[-2.25, 3.0], [-2.25, 6.0]]))
    circles = sum(len(c.get_paths()) for c in ax.collections if c.__class__.__name__ == "PatchCollection")
    assert circles == len(geo.scene_cylinders(grid))
    rays = [c for c in ax.collections if c.__class__.__name__ == "LineCollection"]
    assert len(rays) == 1 and len(rays[0].get_segments()) == SIM.num_beams
    assert ax.get_aspect() == 1.0
    plt.close(ax.figure)
    with pytest.raises(ValueError, match="pose"):
        render.draw_scene(grid, lidar=ranges)
    plt.close("all")


def test_save_scene_writes_a_png(tmp_path):
    out = render.save_scene(tmp_path / "scene.png", wall_across(), pose=START)
    image = iio.imread(out)
    assert image.ndim == 3 and image.shape[0] > image.shape[1] > 300  # portrait: the world is tall


def test_animate_rollout_writes_one_frame_per_pose(tmp_path):
    t = 4
    poses = np.stack([START + [0.0, 0.3 * k, 0.0] for k in range(t)])
    lidars = np.full((t, SIM.num_beams), 3.0)
    out = render.animate_rollout(geo.open_field(), poses, lidars, tmp_path / "roll.gif", fps=5, sim=SIM)
    frames = iio.imread(out, index=None)
    assert frames.shape[0] == t
    assert not np.array_equal(frames[0], frames[-1])  # the robot moved
    with pytest.raises(ValueError, match="scans"):
        render.animate_rollout(geo.open_field(), poses, lidars[:2], tmp_path / "bad.gif")
    with pytest.raises(ValueError, match=".gif or .mp4"):
        render.animate_rollout(geo.open_field(), poses, None, tmp_path / "roll.avi")


@pytest.mark.skipif(importlib.util.find_spec("imageio_ffmpeg") is not None, reason="imageio-ffmpeg is installed")
def test_mp4_without_ffmpeg_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="imageio-ffmpeg"):
        render.animate_rollout(geo.open_field(), START[None], None, tmp_path / "roll.mp4")


def test_cli_render_scene(task_file, tmp_path, capsys):
    out = tmp_path / "scene.png"
    assert gcl_main(["render", "scene", str(task_file), "--index", "1", "--out", str(out)]) == 0
    assert iio.imread(out).ndim == 3
    assert "wrote" in capsys.readouterr().out


def test_cli_render_rollout_forward_collides_with_the_wall(task_file, tmp_path, capsys):
    out = tmp_path / "roll.gif"
    rc = gcl_main(["render", "rollout", str(task_file), "--index", "1", "--steps", "30",
                   "--policy", "forward", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "collision at step" in text
    frames = iio.imread(out, index=None)
    assert 2 <= frames.shape[0] <= 31


def test_cli_render_errors_exit_2(task_file, tmp_path, capsys):
    assert gcl_main(["render", "scene", str(task_file), "--index", "5", "--out", str(tmp_path / "x.png")]) == 2
    assert "out of range" in capsys.readouterr().err
    assert gcl_main(["render", "scene", str(tmp_path / "missing.npz")]) == 2
    assert "no such task file" in capsys.readouterr().err
    assert gcl_main(["render", "rollout", str(task_file), "--out", str(tmp_path / "x.avi")]) == 2
    assert ".gif or .mp4" in capsys.readouterr().err
    assert gcl_main(["render", "rollout", str(task_file), "--policy", "student", "--out", str(tmp_path / "x.gif")]) == 2
    assert "needs a run directory or checkpoint" in capsys.readouterr().err
    assert gcl_main(["render", "rollout", str(task_file), "--steps", "0", "--out", str(tmp_path / "x.gif")]) == 2
    assert "--steps" in capsys.readouterr().err
    assert not (tmp_path / "x.gif").exists()
