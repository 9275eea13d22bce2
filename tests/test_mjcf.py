"""MJCF scenes: structure, robot pose convention, real BARN worlds, native lidar vs exact caster."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from barn_nav import geometry as G
from barn_nav import mjcf
from barn_nav.maps import TaskError
from barn_nav.sim.config import RewardConfig, SettingError, SimConfig
from barn_nav.sim.lidar import footprint_collides_np, ray_circle_ranges_np

BARN = Path(__file__).resolve().parents[2] / "shared" / "barn"


def random_task(seed: int, p: float = 0.15) -> np.ndarray:
    grid = np.random.default_rng(seed).random((30, 30)) < p
    grid[list(G.WALL_ROWS)] = True
    return grid


def cylinders_of(model: mujoco.MjModel) -> np.ndarray:
    ids = [i for i in range(model.ngeom) if model.geom_type[i] == mujoco.mjtGeom.mjGEOM_CYLINDER
           and model.geom_bodyid[i] == 0]
    return model.geom_pos[ids, :2]


def as_set(xy: np.ndarray) -> set[tuple[float, float]]:
    return {(round(float(x), 4), round(float(y), 4)) for x, y in xy}


def test_exact_scene_structure_and_start_pose():
    grid = random_task(0)
    model = mujoco.MjModel.from_xml_string(mjcf.compile_mjcf(grid))
    assert model.nmat >= 1 and model.nsensor == 720 and model.nq == 3
    assert as_set(cylinders_of(model)) == as_set(G.scene_cylinders(grid))
    slot = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "fixed_000")
    np.testing.assert_allclose(model.geom_size[slot, :2], [G.CYLINDER_RADIUS, G.CYLINDER_HEIGHT / 2])
    np.testing.assert_allclose(model.geom_pos[slot, 2], G.CYLINDER_HEIGHT / 2)  # standing on the floor
    chassis = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, mjcf.CHASSIS_GEOM)
    np.testing.assert_allclose(model.geom_size[chassis, :2], [G.ROBOT_LENGTH / 2, G.ROBOT_WIDTH / 2])
    # wheels are visual: only the chassis can collide on the robot body
    robot_geoms = np.flatnonzero(model.geom_bodyid == 1)
    assert [int(g) for g in robot_geoms if model.geom_contype[g] or model.geom_conaffinity[g]] == [chassis]

    data = mujoco.MjData(model)
    np.testing.assert_allclose(data.qpos, [*G.START_XY, G.START_YAW])
    mujoco.mj_forward(model, data)
    assert data.ncon == 0
    np.testing.assert_allclose(data.xpos[1, :2], G.START_XY, atol=1e-12)
    np.testing.assert_allclose(data.xmat[1].reshape(3, 3)[:2, 0], [0.0, 1.0], atol=1e-8)  # heading +y


def test_qpos_is_world_pose():
    model = mujoco.MjModel.from_xml_string(mjcf.compile_mjcf(G.open_field()))
    data = mujoco.MjData(model)
    for x, y, yaw in [(-1.0, 2.0, 0.3), (-3.5, 7.25, -2.9), (0.0, 0.0, 0.0)]:
        data.qpos[:] = (x, y, yaw)
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(data.xpos[1, :2], (x, y), atol=1e-12)
        np.testing.assert_allclose(data.xmat[1].reshape(3, 3)[:2, 0], (np.cos(yaw), np.sin(yaw)), atol=1e-8)
        laser = data.site_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, mjcf.LASER_SITE)]
        ox, oy, oz = SimConfig().laser_offset
        np.testing.assert_allclose(laser, (x + ox * np.cos(yaw) - oy * np.sin(yaw),
                                           y + ox * np.sin(yaw) + oy * np.cos(yaw), oz), atol=1e-12)


def test_beam_sites_follow_sim_config():
    sim = SimConfig(num_beams=9, fov_deg=180.0, max_range=6.0, laser_offset=(0.1, 0.02, 0.25))
    model = mujoco.MjModel.from_xml_string(mjcf.compile_mjcf(G.open_field(), sim))
    assert model.nsensor == 9
    np.testing.assert_allclose(model.sensor_cutoff, 6.0)
    data = mujoco.MjData(model)
    data.qpos[2] = 0.0
    mujoco.mj_kinematics(model, data)
    beams = model.sensor_objid
    z = data.site_xmat[beams].reshape(-1, 3, 3)[:, :, 2]
    np.testing.assert_allclose(np.arctan2(z[:, 1], z[:, 0]), np.linspace(-np.pi / 2, np.pi / 2, 9), atol=1e-8)
    np.testing.assert_allclose(z[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(data.site_xpos[beams], np.tile([G.START_XY[0] + 0.1, G.START_XY[1] + 0.02, 0.25], (9, 1)),
                               atol=1e-12)


def test_native_rangefinders_equal_exact_ray_caster():
    sim = SimConfig()
    grid = random_task(1, p=0.25)
    model = mujoco.MjModel.from_xml_string(mjcf.compile_mjcf(grid, sim))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(2)
    for pose in [np.array([*G.START_XY, G.START_YAW]), np.array([-2.0, 4.6, 1.2]),
                 np.array([rng.uniform(-4, -0.5), rng.uniform(0.5, 4.5), rng.uniform(-np.pi, np.pi)])]:
        data.qpos[:] = pose
        mujoco.mj_forward(model, data)
        native = np.where(data.sensordata < 0, sim.max_range, data.sensordata)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        ox, oy, _ = sim.laser_offset
        origin = pose[:2] + [c * ox - s * oy, s * ox + c * oy]
        exact = ray_circle_ranges_np(origin[None], pose[2:3], G.scene_cylinders(grid), sim.beam_angles(),
                                     G.CYLINDER_RADIUS, sim.max_range)[0]
        np.testing.assert_allclose(native, exact, atol=1e-6)


def test_footprint_test_matches_mujoco_contacts():
    grid = random_task(3, p=0.3)
    model = mujoco.MjModel.from_xml_string(mjcf.compile_mjcf(grid))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(4)
    poses = np.stack([rng.uniform(-4.4, -0.1, 300), rng.uniform(4.6, 9.6, 300), rng.uniform(-np.pi, np.pi, 300)], -1)
    ours = footprint_collides_np(poses, G.scene_cylinders(grid), (G.ROBOT_LENGTH / 2, G.ROBOT_WIDTH / 2),
                                 G.CYLINDER_RADIUS)
    theirs = []
    for pose in poses:
        data.qpos[:] = pose
        mujoco.mj_forward(model, data)
        theirs.append(bool(np.any(data.contact.dist[: data.ncon] < 0)))
    assert 0.2 < ours.mean() < 0.95  # both outcomes are exercised
    np.testing.assert_array_equal(ours, theirs)


def test_slot_scene_layout():
    sim = SimConfig(max_interior_obstacles=12)
    model = mujoco.MjModel.from_xml_string(mjcf.compile_slot_scene(sim=sim))
    names = [model.geom(i).name for i in range(model.ngeom)]
    slots = [i for i, n in enumerate(names) if n.startswith(mjcf.SLOT_PREFIX)]
    fixed = [i for i, n in enumerate(names) if n.startswith(mjcf.FIXED_PREFIX)]
    assert len(slots) == 12 and len(fixed) == 96 + 60
    np.testing.assert_allclose(model.geom_pos[fixed, :2], mjcf.slot_scene_fixed(), atol=1e-9)
    np.testing.assert_allclose(model.geom_pos[slots, :2], mjcf.parked_slots(12))
    assert model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_MIDPHASE
    # parked slots are out of reach of every beam
    assert np.linalg.norm(mjcf.parked_slots(1)[0] - np.array(G.GOAL_XY)) > 10 * sim.max_range


def test_slot_positions_fill_in_row_major_order():
    grid = G.open_field()
    grid[3, 7] = grid[1, 2] = grid[28, 29] = True
    out = mjcf.slot_positions(grid, 5)
    centres = G.cell_centers()
    np.testing.assert_allclose(out[0, :3], [centres[1, 2], centres[3, 7], centres[28, 29]])
    np.testing.assert_allclose(out[0, 3:], mjcf.parked_slots(5)[3:])
    # slot scene with these slots == exact scene of the task
    assert as_set(np.concatenate([mjcf.slot_scene_fixed(), out[0, :3]])) == as_set(G.scene_cylinders(grid))


def test_slot_task_errors():
    grid = G.open_field()
    grid[1:5] = True  # 120 interior cells
    with pytest.raises(TaskError, match=r"120 occupied interior cells.*100 obstacle slots.*sim.max_interior_obstacles"):
        mjcf.slot_positions(grid, 100)
    no_wall = G.open_field()
    no_wall[29, 4] = False
    with pytest.raises(TaskError, match="side-wall"):
        mjcf.slot_positions(no_wall, 10)


def test_bad_grids_raise_task_error():
    with pytest.raises(TaskError, match="shape"):
        mjcf.compile_mjcf(np.zeros((30, 29), bool))
    with pytest.raises(TaskError, match="one task grid"):
        mjcf.compile_mjcf(np.zeros((2, 30, 30), bool))
    with pytest.raises(TaskError, match="0 or 1"):
        mjcf.compile_mjcf(np.full((30, 30), 0.5))


def test_configs():
    sim = SimConfig()
    assert sim.max_steps == 666 and sim.substep_dt == pytest.approx(0.05)
    np.testing.assert_allclose(sim.beam_angles()[[0, -1]], np.deg2rad([-135, 135]))
    assert SimConfig.from_dict({"num_beams": 8, "laser_offset": [0.1, 0, 0.3]}).laser_offset == (0.1, 0.0, 0.3)
    assert RewardConfig.from_dict({"success": 5}).success == 5
    with pytest.raises(SettingError, match="unknown key 'beams'"):
        SimConfig.from_dict({"beams": 3})
    with pytest.raises(SettingError, match="unknown key 'bonus'"):
        RewardConfig.from_dict({"bonus": 3})
    with pytest.raises(SettingError, match="invalid max_range"):
        SimConfig(max_range=-1.0)


def test_real_barn_worlds_compile_to_their_cylinders():
    path = BARN / "barn300.npz"
    if not path.is_file():
        pytest.skip(f"BARN reference data not found at {BARN} (needs ../shared/barn next to the checkout)")
    with np.load(path) as z:
        for i in (0, 150, 299):
            cylinders = z[f"cylinders_{i}"]
            field = cylinders[cylinders[:, 1] > 5.1]
            grid = np.zeros((30, 30), bool)
            r, c = G.world_to_cell(field).T
            grid[r, c] = True
            model = mujoco.MjModel.from_xml_string(mjcf.compile_mjcf(grid))
            assert as_set(cylinders_of(model)) == as_set(cylinders), f"world {i}"
