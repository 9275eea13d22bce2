"""Simulation and reward settings: the single source of every tunable of the BARN simulator.

Both are frozen dataclasses (hashable, so JAX can treat them as static arguments). Every field
states the values it takes where it is declared, ``setting(default, gt=0)`` (:func:`setting`), and
``__post_init__`` checks them (:func:`check_fields`), so a bad value raises :class:`SettingError`
naming the field however the settings were built. ``from_dict`` builds one from a plain mapping
(barn_nav's own way from a YAML or command-line dict; unknown keys raise). gcl's configs
(:mod:`gcl.config`) declare and check their fields the same way.

Units: metres, seconds, radians unless a name says otherwise (``fov_deg``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import operator
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

#: the bounds a field may declare in :func:`setting`: ``name: (test, text)``
BOUNDS = {"gt": (operator.gt, ">"), "ge": (operator.ge, ">="), "lt": (operator.lt, "<"), "le": (operator.le, "<=")}


class SettingError(ValueError):
    """A setting is wrong: a field got a value it does not take, or a key names no field.

    Attributes:
        key: the field's name (or the unknown key).
        value: the value given.
        rule: what the field takes (``"must be > 0"``).
    """

    def __init__(self, key: str, value: Any, rule: str, message: str | None = None):
        self.key, self.value, self.rule = key, value, rule
        super().__init__(message or f"invalid {key}={value!r}: {rule}")


class DeviceError(RuntimeError):
    """The device asked for is not there, or a backend does not run on it (``env.device``)."""


def setting(default: Any, **rule: Any) -> Any:
    """A dataclass field with an immutable ``default`` and the values it takes.

    ``rule`` keys: ``gt``, ``ge``, ``lt``, ``le`` (bounds of a number, or of every entry of a
    sequence), ``choices`` (the allowed values), ``length`` (a sequence's exact length). Every
    string and sequence must also be non-empty, and a field typed ``int`` holds integers.
    ``None`` (an optional field left unset) is always taken.
    """
    unknown = set(rule) - {*BOUNDS, "choices", "length"}
    if unknown:
        raise TypeError(f"setting: unknown rules {sorted(unknown)}")
    return dataclasses.field(default=default, metadata=rule)


@functools.cache
def _integer_fields(cls: type) -> frozenset[str]:
    """Names of the fields of dataclass ``cls`` typed ``int``, ``int | None`` or ``tuple[int, ...]``."""
    def scalars(hint) -> set:
        if typing.get_origin(hint) in (typing.Union, types.UnionType, tuple):
            return set().union(*(scalars(arg) for arg in typing.get_args(hint) if arg is not Ellipsis))
        return {hint}

    hints = typing.get_type_hints(cls)
    return frozenset(f.name for f in dataclasses.fields(cls) if scalars(hints[f.name]) - {type(None)} == {int})


def _problem(value: Any, rule: Mapping[str, Any], integer: bool) -> str | None:
    """What is wrong with ``value`` under ``rule`` (see :func:`setting`), or ``None``."""
    if value is None:
        return None
    if isinstance(value, (str, tuple, list)) and len(value) == 0:
        return "must not be empty"
    if "choices" in rule and value not in rule["choices"]:
        return f"must be one of {', '.join(str(c) for c in rule['choices'])}"
    if isinstance(value, (tuple, list)):
        if "length" in rule and len(value) != rule["length"]:
            return f"must have {rule['length']} entries"
        for item in value:
            problem = _problem(item, {k: v for k, v in rule.items() if k in BOUNDS}, integer)
            if problem:
                return f"every entry {problem}"
        return None
    if isinstance(value, bool) or isinstance(value, str):
        return None
    if integer and not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
        return "must be an integer"
    for name, (test, text) in BOUNDS.items():
        if name in rule and not test(value, rule[name]):  # `not`: NaN fails every bound
            return f"must be {text} {rule[name]}"
    return None


def check_fields(settings: Any) -> None:
    """Check every field of a settings dataclass against its :func:`setting` rule; raise :class:`SettingError`."""
    integers = _integer_fields(type(settings))
    for f in dataclasses.fields(settings):
        value = getattr(settings, f.name)
        problem = _problem(value, f.metadata, f.name in integers)
        if problem:
            raise SettingError(f.name, value, problem)


def _from_mapping(cls, data: Mapping[str, Any] | None):
    """``cls`` from a mapping of its fields (sequences become tuples); unknown keys raise :class:`SettingError`."""
    if data is None:
        return cls()
    if isinstance(data, cls):
        return data
    if not hasattr(data, "items"):
        raise SettingError(cls.__name__, data, "expected a mapping of settings",
                           f"{cls.__name__}: expected a mapping of settings, got {type(data).__name__}")
    known = {f.name for f in dataclasses.fields(cls)}
    values = dict(data.items())
    for key in values:
        if key not in known:
            raise SettingError(key, values[key], "unknown key",
                               f"{cls.__name__}: unknown key {key!r} (known: {', '.join(sorted(known))})")
    return cls(**{k: tuple(v) if isinstance(v, Sequence) and not isinstance(v, str) else v for k, v in values.items()})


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

    control_dt: float = setting(0.15, gt=0)
    substeps: int = setting(3, ge=1)
    v_min: float = setting(-1.0, le=0)
    v_max: float = setting(2.0, ge=0)
    w_max: float = setting(3.14, gt=0)
    lin_accel: float = setting(4.0, gt=0)
    ang_accel: float = setting(10.0, gt=0)
    num_beams: int = setting(720, ge=2)
    fov_deg: float = setting(270.0, gt=0, le=360)
    max_range: float = setting(10.0, gt=0)
    laser_offset: tuple[float, float, float] = setting((0.12, 0.0, 0.32), length=3)
    max_interior_obstacles: int = setting(340, ge=1, le=28 * 30)
    time_limit_s: float = setting(100.0, gt=0)

    def __post_init__(self):
        check_fields(self)
        if self.time_limit_s < self.control_dt:
            raise SettingError("time_limit_s", self.time_limit_s, f"must be >= control_dt ({self.control_dt})")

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
        """Build from a mapping of fields (``None``: the defaults); unknown keys raise :class:`SettingError`."""
        return _from_mapping(cls, data)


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
    progress_distance: str = setting("route", choices=PROGRESS_DISTANCES)

    def __post_init__(self):
        check_fields(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> "RewardConfig":
        """Build from a mapping of fields (``None``: the defaults); unknown keys raise :class:`SettingError`."""
        return _from_mapping(cls, data)
