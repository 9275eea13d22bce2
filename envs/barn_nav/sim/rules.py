"""Robot motion and episode rules shared by every backend, written once for numpy and JAX.

Each function takes the array namespace ``xp`` (``numpy`` or ``jax.numpy``) as an argument,
so the ``mujoco`` backend (numpy float64) and the ``mjx`` backend (JAX float32, jitted) run
the same code. Shapes: ``N`` environments; poses ``[N, 3]`` = (x, y, yaw) world frame (m, rad);
velocities ``[N, 2]`` = (v, w) body frame (m/s, rad/s).

Physical model (and its simplifications):

* The base is a planar rigid body driven kinematically: the commanded body velocity, clipped
  to ``[v_min, v_max] x [-w_max, w_max]``, is tracked under the acceleration limits (the
  velocity moves toward the command by at most ``accel * dt`` per substep). No wheel slip,
  skid-steer or contact dynamics are modelled: in BARN a collision ends the episode.
* Within a substep the velocity is constant (updated at the substep's start) and the pose
  follows the exact unicycle arc ``x' = v cos(yaw), y' = v sin(yaw), yaw' = w``:
  ``dx = v dt cos(yaw + w dt / 2) sinc(w dt / 2)`` (likewise ``dy`` with ``sin``), which is the
  closed-form arc and well defined at ``w = 0``. Yaw is wrapped to ``[-pi, pi)``.
* Collision is tested at every substep; the control step ends at the first colliding substep
  (pose, velocity and odometer stay there). Success is tested once per control step, on the
  final pose: the robot centre within ``GOAL_RADIUS`` of the goal and no collision.
* An env whose episode has ended (goal, collision or time limit, :func:`episode_over`) and is
  stepped again without a reset does not move: its pose, velocity, odometer, step count,
  outcomes and scan stay where the episode ended, and its reward is 0. (Evaluation steps a
  batch until every env has finished once; the CPU backend then skips the finished envs' work.)
* Progress (the episode outcome, BARN's navigation progress) is the fraction of the start-goal
  Euclidean distance covered, ``clip(1 - d_goal / d_start, 0, 1)``, on the current pose (not
  forced to 1 on success). The progress *reward* differentiates the route distance by default
  (:class:`~barn_nav.sim.config.RewardConfig`, :mod:`barn_nav.sim.route`).
"""

from __future__ import annotations

import math

from barn_nav import geometry as G
from barn_nav.sim.config import RewardConfig, SimConfig

#: Euclidean distance from the start to the goal (m)
START_GOAL_DISTANCE: float = math.dist(G.START_XY, G.GOAL_XY)


def wrap_angle(angle, xp):
    """Angles wrapped to ``[-pi, pi)``."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def clip_command(action, sim: SimConfig, xp):
    """Commanded (v, w) clipped to the velocity limits, ``[N, 2] -> [N, 2]``."""
    v = xp.clip(action[:, 0], sim.v_min, sim.v_max)
    w = xp.clip(action[:, 1], -sim.w_max, sim.w_max)
    return xp.stack([v, w], axis=-1)


def track_velocity(velocity, command, sim: SimConfig, xp):
    """One substep of acceleration-limited tracking of ``command`` (both ``[N, 2]``)."""
    dt = sim.substep_dt
    dv = xp.clip(command[:, 0] - velocity[:, 0], -sim.lin_accel * dt, sim.lin_accel * dt)
    dw = xp.clip(command[:, 1] - velocity[:, 1], -sim.ang_accel * dt, sim.ang_accel * dt)
    return xp.stack([velocity[:, 0] + dv, velocity[:, 1] + dw], axis=-1)


def integrate_pose(pose, velocity, dt: float, xp):
    """Exact unicycle arc over ``dt`` seconds at constant ``velocity``: ``[N, 3] -> [N, 3]``."""
    v, w = velocity[:, 0], velocity[:, 1]
    half = 0.5 * w * dt
    heading = pose[:, 2] + half
    chord = v * dt * xp.sinc(half / math.pi)  # numpy/jax sinc(x) = sin(pi x) / (pi x)
    return xp.stack(
        [pose[:, 0] + chord * xp.cos(heading), pose[:, 1] + chord * xp.sin(heading),
         wrap_angle(pose[:, 2] + w * dt, xp)],
        axis=-1,
    )


def substep(pose, velocity, odometer, command, sim: SimConfig, xp):
    """Advance one substep: track the command, then integrate. Returns ``(pose, velocity, odometer)``."""
    velocity = track_velocity(velocity, command, sim, xp)
    pose = integrate_pose(pose, velocity, sim.substep_dt, xp)
    return pose, velocity, odometer + xp.abs(velocity[:, 0]) * sim.substep_dt


def goal_observation(pose, xp):
    """Goal in the robot frame: ``[N, 2]`` = (distance m, bearing rad in ``[-pi, pi)``)."""
    dx = G.GOAL_XY[0] - pose[:, 0]
    dy = G.GOAL_XY[1] - pose[:, 1]
    distance = xp.sqrt(dx * dx + dy * dy)
    bearing = wrap_angle(xp.arctan2(dy, dx) - pose[:, 2], xp)
    return xp.stack([distance, bearing], axis=-1)


def episode_over(success, collision, step_count, sim: SimConfig, xp):
    """``[N]`` bool: the episode has ended (goal, collision or time limit) and waits for a reset."""
    return success | collision | (step_count >= sim.max_steps)


def episode_step(prev_pose, pose, collided, step_count, start_distance,
                 sim: SimConfig, reward: RewardConfig, xp, prev_route=None, route=None) -> dict:
    """Reward and episode flags of one control step.

    Args:
        prev_pose, pose: ``[N, 3]`` poses before and after the step.
        collided: ``[N]`` bool, the footprint touched an obstacle during the step.
        step_count: ``[N]`` int, control steps taken in the episode including this one.
        start_distance: ``[N]`` start-goal distance of each episode (m).
        prev_route, route: ``[N]`` route distances to the goal before and after the step (m,
            :func:`barn_nav.sim.route.route_distance`); required when
            ``reward.progress_distance == "route"``.

    Returns:
        dict of ``[N]`` arrays: ``reward``, ``terminated`` (success or collision), ``truncated``
        (time limit reached without terminating), ``success``, ``collision``, ``progress``;
        and ``goal`` ``[N, 2]`` (see :func:`goal_observation`).
    """
    goal = goal_observation(pose, xp)
    distance = goal[:, 0]
    prev_distance = goal_observation(prev_pose, xp)[:, 0]
    success = (distance < G.GOAL_RADIUS) & ~collided
    terminated = success | collided
    truncated = (step_count >= sim.max_steps) & ~terminated
    if reward.progress_distance == "route":
        limit = 2.0 * sim.v_max * sim.control_dt
        drop = xp.clip(prev_route - route, -limit, limit)
    else:
        drop = prev_distance - distance
    r = (reward.progress * drop + reward.time
         + xp.where(collided, reward.collision, 0.0) + xp.where(success, reward.success, 0.0))
    progress = xp.clip(1.0 - distance / start_distance, 0.0, 1.0)
    return dict(reward=r, terminated=terminated, truncated=truncated, success=success,
                collision=collided, progress=progress, goal=goal)
