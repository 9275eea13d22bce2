"""Simulation and reward settings: the single source of every tunable of the BARN simulator.

Both are frozen dataclasses (hashable, so JAX can treat them as static arguments).
``from_dict`` builds one from a plain or Hydra/OmegaConf mapping and rejects
unknown keys with :class:`barn_nav.maps.TaskError` naming the key.

Units: metres, seconds, radians unless a name says otherwise (``fov_deg``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import numpy as np

from barn_nav.maps.taskset import TaskError


def _from_mapping(cls, data: Mapping[str, Any] | None, source: str):
    if data is None:
        return cls()
    if dataclasses.is_dataclass(data) and isinstance(data, cls):
        return data
    if not hasattr(data, "items"):
        raise TaskError(f"{source}: expected a mapping of settings, got {type(data).__name__}")
    known = {f.name: f for f in dataclasses.fields(cls)}
    values = {}
    for key, value in dict(data).items():
        if key not in known:
            raise TaskError(f"{source}: unknown key {key!r} (known: {', '.join(sorted(known))})")
        if isinstance(known[key].default, tuple):
            value = tuple(float(v) for v in value)
        values[key] = value
    return cls(**values)


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Robot, sensor and episode settings shared by every backend.

    Physics and sensors only: every setting changes what is simulated. How fast a backend computes it
    (which lidar runs on which device) is chosen in code, not here (:class:`barn_nav.sim.mjx_backend.MjxSim`).

    Attributes:
        control_dt: seconds per control step (one policy action). BARN-style RL stacks use 0.15 s.
        substeps: integration/collision substeps per control step (``control_dt / substeps`` each).
        v_min, v_max: commanded linear velocity bounds (m/s), Jackal-style RL action space.
        w_max: commanded angular velocity bound (rad/s), symmetric ``[-w_max, w_max]``.
        lin_accel: linear acceleration limit (m/s^2) of the velocity tracker.
        ang_accel: angular acceleration limit (rad/s^2) of the velocity tracker.
        num_beams: lidar beams, spread evenly (inclusive ends) over ``fov_deg``.
        fov_deg: lidar field of view in degrees, centred on the heading; beam 0 is at
            ``-fov_deg / 2`` and beams go counter-clockwise.
        max_range: lidar range (m); a beam that hits nothing reads ``max_range``.
        laser_offset: laser mount position (x, y, z) in the robot body frame (m).
        max_interior_obstacles: obstacle slots of the batched scene, i.e. the most occupied
            interior cells (rows 1..28) one task may have. The 60 side-wall cells are fixed.
        time_limit_s: episode time limit (s); ``max_steps`` control steps.
    """

    control_dt: float = 0.15
    substeps: int = 3
    v_min: float = -1.0
    v_max: float = 2.0
    w_max: float = 3.14
    lin_accel: float = 4.0
    ang_accel: float = 10.0
    num_beams: int = 720
    fov_deg: float = 270.0
    max_range: float = 10.0
    laser_offset: tuple[float, float, float] = (0.12, 0.0, 0.32)
    max_interior_obstacles: int = 340
    time_limit_s: float = 100.0

    def __post_init__(self):
        checks = {
            "control_dt": self.control_dt > 0,
            "substeps": int(self.substeps) == self.substeps and self.substeps >= 1,
            "v_min": self.v_min <= 0 <= self.v_max,
            "w_max": self.w_max > 0,
            "lin_accel": self.lin_accel > 0,
            "ang_accel": self.ang_accel > 0,
            "num_beams": int(self.num_beams) == self.num_beams and self.num_beams >= 2,
            "fov_deg": 0 < self.fov_deg <= 360,
            "max_range": self.max_range > 0,
            "laser_offset": len(self.laser_offset) == 3,
            "max_interior_obstacles": 1 <= self.max_interior_obstacles <= 28 * 30,
            "time_limit_s": self.time_limit_s >= self.control_dt,
        }
        for key, ok in checks.items():
            if not ok:
                raise TaskError(f"sim config: invalid {key}={getattr(self, key)!r}")

    @property
    def substep_dt(self) -> float:
        """Seconds per integration substep."""
        return self.control_dt / self.substeps

    @property
    def max_steps(self) -> int:
        """Control steps before truncation: the most steps that fit in ``time_limit_s``."""
        return int(math.floor(self.time_limit_s / self.control_dt + 1e-9))

    def beam_angles(self) -> np.ndarray:
        """Beam directions in the laser frame, ``[num_beams]`` float64 rad, counter-clockwise."""
        half = math.radians(self.fov_deg) / 2
        return np.linspace(-half, half, self.num_beams)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> "SimConfig":
        """Build from a (Hydra) mapping; unknown keys raise :class:`TaskError`."""
        return _from_mapping(cls, data, "sim config")


#: goal distances the progress reward can differentiate (see :class:`RewardConfig`)
PROGRESS_DISTANCES = ("route", "euclidean")


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Per-step reward weights (the paper: progress toward the goal, collision and time penalties).

    ``reward = progress * (d_prev - d_new) + time + collision * [collided] + success * [reached]``
    where ``d`` is the robot centre's distance to the goal (m): along the shortest collision-free
    route (``progress_distance="route"``, :mod:`barn_nav.sim.route`; the drop is clipped to
    ``2 * v_max * control_dt`` per step) or in a straight line (``"euclidean"``). With the BARN
    start 10 m from the goal, a perfect episode collects about ``10 * progress + success + 35 * time``
    (35 steps at 2 m/s).

    Attributes:
        progress: reward per metre of goal distance reduced (negative when moving away).
        collision: added on the step the footprint touches an obstacle (episode terminates).
        time: added every control step (the penalty for slowness). -0.1 rather than a token
            -0.01: with gamma 0.99, stopping for good costs about ``time / (1 - gamma)``, and at
            -0.01 that is -1 against -10 for a collision, so a policy learns to stop in front of
            hard gaps (measured: ``docs/training.md``, "Time penalty").
        success: added on the step the robot gets within ``GOAL_RADIUS`` of the goal.
        progress_distance: ``"route"`` (default) or ``"euclidean"``: which goal distance the
            progress term differentiates. The straight line makes every map whose way into the
            field is not straight ahead a trap (sideways moves earn nothing); the route does not.
    """

    progress: float = 1.0
    collision: float = -10.0
    time: float = -0.1
    success: float = 10.0
    progress_distance: str = "route"

    def __post_init__(self):
        if self.progress_distance not in PROGRESS_DISTANCES:
            raise TaskError(f"reward config: progress_distance must be one of {', '.join(PROGRESS_DISTANCES)}, "
                            f"got {self.progress_distance!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> "RewardConfig":
        """Build from a (Hydra) mapping; unknown keys raise :class:`TaskError`."""
        return _from_mapping(cls, data, "reward config")
