"""The passive world's scripted human pusher: follows a reference path by pushing the object.

The pusher is the person in the paper's experiment (section 5.3) who moves the object by hand, a
part of the world's passive scenarios (:mod:`caster_env.recording`): it sees the object's TRUE
pose and twist (as a person does), never where the casters are, and applies a wrench at the
object frame's origin from a PD law on the pose error with force and torque limits. Paths:

* ``semicircle``: the paper's Fig. 8 run: forward along a half circle of ``radius`` (turning
  left, the object's x-axis along the path) at ``speed``, with smooth start and stop, then hold.
* ``random``: smooth random turns, speed changes and a slowly changing crab angle between the
  object's heading and its direction of travel (so it also moves sideways), seeded.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from estimation import defaults
from estimation.kinematics import FloatArray, wrap_angle

PATHS = ("semicircle", "random")
_GRID = 0.01  # [s] spacing of the tabulated reference


class ScriptedPusher:
    """Push the object along a reference path (passive mode).

    Args:
        path: one of :data:`PATHS`.
        duration: length of the reference [s]; after it the pusher holds the last pose.
        speed: travel speed [m/s].
        radius: ``semicircle`` radius [m].
        initial_pose: world pose ``(x, y, Phi)`` where the path starts [m, m, rad].
        ramp: time to speed up from rest and to stop [s].
        mass: the mass the pusher expects to move [kg].
        inertia: the moment of inertia the pusher expects about the object frame's origin
            [kg m^2].
        frequency: natural frequency of the PD law [Hz].
        damping_ratio: damping ratio of the PD law.
        max_force: largest push [N].
        max_torque: largest twist of the hands [N m].
        rng: randomness of the ``random`` path (unused for ``semicircle``).
    """

    def __init__(
        self,
        path: str = "semicircle",
        *,
        duration: float = defaults.LOG_DURATION,
        speed: float = 0.2,
        radius: float = 1.0,
        initial_pose: ArrayLike = (0.0, 0.0, 0.0),
        ramp: float = 1.0,
        mass: float = defaults.OBJECT_MASS,
        inertia: float = 5.2,
        frequency: float = 0.5,
        damping_ratio: float = 1.0,
        max_force: float = 80.0,
        max_torque: float = 20.0,
        rng: np.random.Generator | None = None,
    ) -> None:
        if path not in PATHS:
            raise ValueError(f"path must be one of {', '.join(PATHS)}, got {path!r}")
        for name, value in (("duration", duration), ("speed", speed), ("radius", radius),
                            ("ramp", ramp), ("mass", mass), ("inertia", inertia),
                            ("frequency", frequency), ("damping_ratio", damping_ratio),
                            ("max_force", max_force), ("max_torque", max_torque)):
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) or not (
                    math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        start = np.asarray(initial_pose, dtype=float)
        if start.shape != (3,) or not np.isfinite(start).all():
            raise ValueError(f"initial_pose must be 3 finite numbers, got {initial_pose!r}")
        self.path = path
        self.mass, self.inertia = float(mass), float(inertia)
        self.max_force, self.max_torque = float(max_force), float(max_torque)
        omega = 2.0 * math.pi * frequency  # [rad/s]
        self._kp, self._kd = omega**2, 2.0 * damping_ratio * omega
        times = np.arange(int(math.ceil(duration / _GRID)) + 1) * _GRID
        if path == "semicircle":
            pose, velocity = _semicircle(times, start, speed, radius, ramp)
        else:
            rng = rng if rng is not None else np.random.default_rng()
            pose, velocity = _random_path(times, start, speed, ramp, duration, rng)
        self._times, self._pose, self._velocity = times, pose, velocity
        self._acceleration = np.gradient(velocity, _GRID, axis=0)

    def reference(self, time: float) -> tuple[FloatArray, FloatArray]:
        """Where the pusher wants the object at ``time``: world pose ``(x, y, Phi)`` and world
        velocity ``(vx, vy, w)`` [m, m, rad; m/s, m/s, rad/s]."""
        pose, velocity, _ = self._lookup(time)
        return pose, velocity

    def wrench(self, time: float, pose: ArrayLike, twist: ArrayLike) -> FloatArray:
        """The push at ``time`` for the object's true ``pose`` (world) and ``twist`` (object frame).

        ``F = m (a_ref + kd (v_ref - v) + kp (p_ref - p))`` clipped to ``max_force`` in length,
        ``tau = I (alpha_ref + kd (w_ref - w) + kp (Phi_ref - Phi))`` clipped to ``max_torque``.

        Returns:
            ``(3,)`` ``(fx, fy)`` [N] in the world frame at the object frame's origin and the
            torque [N m]: the ``wrench`` of :meth:`caster_env.physics.CasterWorld.step`.
        """
        pose = np.asarray(pose, dtype=float)
        twist = np.asarray(twist, dtype=float)
        ref, ref_velocity, ref_acceleration = self._lookup(time)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        velocity = np.array([c * twist[0] - s * twist[1], s * twist[0] + c * twist[1], twist[2]])
        error = ref - pose
        error[2] = wrap_angle(error[2])
        demand = ref_acceleration + self._kd * (ref_velocity - velocity) + self._kp * error
        force = self.mass * demand[:2]
        size = math.hypot(*force)
        if size > self.max_force:
            force *= self.max_force / size
        torque = min(max(self.inertia * demand[2], -self.max_torque), self.max_torque)
        return np.array([force[0], force[1], torque])

    def _lookup(self, time: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Reference pose, velocity and acceleration at ``time`` (linear in the table)."""
        if time >= self._times[-1]:
            return self._pose[-1].copy(), np.zeros(3), np.zeros(3)
        u = max(time, 0.0) / _GRID
        k = int(u)
        f = u - k
        step = self._pose[k + 1] - self._pose[k]
        step[2] = wrap_angle(step[2])
        blend = [(1 - f) * table[k] + f * table[k + 1]
                 for table in (self._velocity, self._acceleration)]
        return self._pose[k] + f * step, blend[0], blend[1]


def _smooth_ramp(times: FloatArray, start: float, stop: float, ramp: float) -> FloatArray:
    """0 before ``start``, rising smoothly to 1 over ``ramp``, falling to 0 at ``stop``."""
    up = np.clip((times - start) / ramp, 0.0, 1.0)
    down = np.clip((stop - times) / ramp, 0.0, 1.0)
    return (0.5 - 0.5 * np.cos(np.pi * up)) * (0.5 - 0.5 * np.cos(np.pi * down))


def _integrate(times: FloatArray, start: FloatArray, heading: FloatArray, speed: FloatArray,
               crab: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Pose and world velocity of an object travelling at ``speed`` along ``heading`` (the path
    tangent angle) with its x-axis at ``heading + crab`` (midpoint rule)."""
    vx, vy = speed * np.cos(heading), speed * np.sin(heading)
    dx = 0.5 * (vx[1:] + vx[:-1]) * np.diff(times)
    dy = 0.5 * (vy[1:] + vy[:-1]) * np.diff(times)
    x = start[0] + np.concatenate([[0.0], np.cumsum(dx)])
    y = start[1] + np.concatenate([[0.0], np.cumsum(dy)])
    phi = heading + crab
    w = np.gradient(phi, times)
    return np.column_stack([x, y, wrap_angle(phi)]), np.column_stack([vx, vy, w])


def _semicircle(times: FloatArray, start: FloatArray, speed: float, radius: float,
                ramp: float) -> tuple[FloatArray, FloatArray]:
    travel = math.pi * radius / speed + ramp  # [s]: the two cosine ramps cost half a ramp each
    v = speed * _smooth_ramp(times, 0.0, travel, ramp)
    arc = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(times))])
    arc = np.minimum(arc, math.pi * radius)
    heading = start[2] + arc / radius
    centre = start[:2] + radius * np.array([-math.sin(start[2]), math.cos(start[2])])
    x = centre[0] + radius * np.sin(heading)
    y = centre[1] - radius * np.cos(heading)
    w = v / radius * (arc < math.pi * radius)
    velocity = np.column_stack([v * np.cos(heading), v * np.sin(heading), w])
    return np.column_stack([x, y, wrap_angle(heading)]), velocity


def _random_path(times: FloatArray, start: FloatArray, speed: float, ramp: float,
                 duration: float, rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    def waves(amplitudes: tuple[float, ...]) -> FloatArray:
        freq = rng.uniform(0.03, 0.15, size=len(amplitudes))  # [Hz]
        phase = rng.uniform(0.0, 2 * math.pi, size=len(amplitudes))
        return sum(a * np.sin(2 * math.pi * f * times + p)
                   for a, f, p in zip(amplitudes, freq, phase, strict=True))

    shape = _smooth_ramp(times, 0.0, duration, ramp)
    v = speed * (1.0 + waves((0.25, 0.15))) * shape  # [m/s]
    turn = waves((0.4, 0.25, 0.15)) * shape  # [rad/s] turning of the path
    heading = start[2] + np.concatenate([[0.0], np.cumsum(0.5 * (turn[1:] + turn[:-1])
                                                           * np.diff(times))])
    crab = waves((0.35, 0.2))  # [rad] object heading relative to the direction of travel
    crab -= crab[0]  # start travelling along the object's x-axis
    return _integrate(times, start, heading, v, crab)
