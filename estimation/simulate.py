"""Kinematic log generator: the true model integrated finely, sampled by quantised encoders and a
noisy pose sensor. For tests, benchmarks and the bundled example log.

This is NOT the physics world (``caster_env`` is): it assumes the model holds exactly, which is what
an estimator test needs to separate estimator error from model error.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from estimation import defaults
from estimation.kinematics import (
    CasterGeometry,
    FloatArray,
    integrate_pose,
    inverse_jacobian,
    pivot_velocities,
    steering_rate_floats,
    wrap_angle,
)
from estimation.logio import CalibrationLog
from estimation.sensor_model import SensorSpec, gross_error, read_encoders

__all__ = ["TRAJECTORIES", "SensorSpec", "SimulatedRun", "displaced_positions", "simulate_log",
           "twist_profile"]

TwistProfile = Callable[[float], FloatArray]
"""Object-frame twist ``(vx, vy, w)`` [m/s, m/s, rad/s] as a function of time [s]."""

TRAJECTORIES = ("push-turning", "swerving", "semicircle", "paper", "translation")


@dataclass(frozen=True)
class SimulatedRun:
    """A generated log and the truth behind it."""

    log: CalibrationLog
    true_positions: FloatArray  # (N, 2) [m]
    true_pose: FloatArray  # (T, 3) world pose at each log row
    true_twist: FloatArray  # (T, 3) object-frame twist at each log row
    outliers: FloatArray = field(
        default_factory=lambda: np.zeros(0, dtype=int)
    )  # rows of gross errors


def twist_profile(name: str, duration: float, rng: np.random.Generator) -> TwistProfile:
    """A named object-frame twist profile.

    * ``push-turning``: an operator pushing the object round a room: a steady turn of random sign
      and rate 0.08-0.16 rad/s (2.3-4.6 rad over 30 s, a loop or a few corners) with smooth
      random swerves on top (three random sinusoids per component, yaw rate up to about
      0.6 rad/s more), speed about 0.2-0.3 m/s. The headings it sweeps are what identifies the
      casters' common offset from the pose sensor's point.
    * ``swerving``: the same swerves without the steady turn (the heading wanders and comes
      back, which identifies that offset less).
    * ``semicircle``: the paper's experiment (Fig. 8): forward at 0.2 m/s on a half circle over the
      whole duration.
    * ``paper``: the paper's simulation (Fig. 2): forward with sideways drift and an S-shaped turn.
    * ``translation``: straight sideways-and-forward motion, no turning (positions unobservable).

    All start and end at rest with a smooth 1 s ramp. The profile takes one time [s] and returns
    ``(3,)``, or an array of ``M`` times and returns ``(M, 3)``, the same numbers either way.
    """
    ramp_time = min(1.0, duration / 4)

    def ramp(t: FloatArray) -> FloatArray:
        up = np.minimum(1.0, t / ramp_time)
        down = np.minimum(1.0, np.maximum(0.0, (duration - t) / ramp_time))
        return (0.5 - 0.5 * np.cos(math.pi * up)) * (0.5 - 0.5 * np.cos(math.pi * down))

    if name in ("push-turning", "swerving"):
        freq = rng.uniform(0.05, 0.25, size=(3, 3))  # [Hz]
        phase = rng.uniform(0, 2 * math.pi, size=(3, 3))
        amp = np.array([[0.08, 0.05, 0.03], [0.06, 0.04, 0.02], [0.35, 0.2, 0.1]])
        turn = 0.0
        if name == "push-turning":
            turn = rng.choice([-1.0, 1.0]) * rng.uniform(0.08, 0.16)  # [rad/s]
        mean = np.array([0.2, 0.0, turn])

        def shape(t: FloatArray) -> FloatArray:
            wave = (amp * np.sin(2 * math.pi * freq * t[..., None, None] + phase)).sum(axis=-1)
            return mean + wave

    elif name == "semicircle":
        speed = 0.2  # [m/s]
        # half a turn (pi rad) over the duration, the ramps included (mean ramp factor ~ 1 - ramp/T)
        rate = math.pi / (duration - ramp_time)

        def shape(t: FloatArray) -> FloatArray:
            return np.broadcast_to(np.array([speed, 0.0, rate]), t.shape + (3,))

    elif name == "paper":

        def shape(t: FloatArray) -> FloatArray:
            u = t / duration
            return np.stack([np.full_like(u, 0.25), 0.08 * np.sin(2 * math.pi * u),
                             0.5 * np.sin(2 * math.pi * u)], axis=-1)

    elif name == "translation":

        def shape(t: FloatArray) -> FloatArray:
            return np.broadcast_to(np.array([0.2, 0.1, 0.0]), t.shape + (3,))

    else:
        raise ValueError(f"trajectory must be one of {', '.join(TRAJECTORIES)}, got {name!r}")

    def profile(t: float | FloatArray) -> FloatArray:
        t = np.asarray(t, float)
        return shape(t) * ramp(t)[..., None]

    return profile


BLOCK_ROWS = 500
"""Log rows integrated at a time by :func:`simulate_log` (bounds its memory on long logs)."""


def simulate_log(
    geometry: CasterGeometry,
    true_positions: ArrayLike,
    *,
    duration: float = defaults.LOG_DURATION,
    trajectory: str | TwistProfile = "push-turning",
    sensors: SensorSpec | None = None,
    seed: int | None = 0,
    substeps: int = 10,
    initial_pose: ArrayLike = (0.0, 0.0, 0.0),
) -> SimulatedRun:
    """Integrate the true kinematics and sample the sensors.

    Each encoder interval is split into ``substeps`` steps of the twist profile, each at the
    twist of its midpoint time: the steering angles integrate the third row of eq. (2) with the
    TRUE positions by the midpoint rule, the wheel angles the first two rows at the midpoint
    steering angles, and the pose integrates eq. (4). Casters start trailing their initial
    direction of motion, as free casters do.

    Args:
        geometry: caster dimensions.
        true_positions: ``(N, 2)`` where the casters really are [m].
        duration: length of the log [s], at most :data:`estimation.defaults.MAX_LOG_DURATION`.
        trajectory: a name from :data:`TRAJECTORIES` or a twist profile function.
        sensors: sampling and noise of the sensors.
        seed: seed of the trajectory and all sensor noise.
        substeps: integration steps per encoder sample.
        initial_pose: world pose at t = 0.

    Returns:
        The log and the truth.
    """
    if not (math.isfinite(duration) and 0 < duration <= defaults.MAX_LOG_DURATION):
        raise ValueError(f"duration must lie in (0, {defaults.MAX_LOG_DURATION:g}] s, "
                         f"got {duration!r}")
    sensors = sensors if sensors is not None else SensorSpec()
    rng = np.random.default_rng(seed)
    positions = np.asarray(true_positions, float)
    n = positions.shape[0]
    if callable(trajectory):
        profile = trajectory

        def twists(times: FloatArray) -> FloatArray:
            return np.array([profile(t) for t in times], float).reshape(-1, 3)
    else:
        profile = twists = twist_profile(trajectory, duration, rng)
    rows = int(round(duration * sensors.encoder_rate)) + 1
    dt = 1.0 / sensors.encoder_rate
    h = dt / substeps

    # Casters trail the pivot velocity at the start of motion (link points against it).
    v_start = pivot_velocities(positions, profile(min(0.5, duration / 4)))
    phi = np.arctan2(-v_start[:, 1], -v_start[:, 0])
    wheels = np.zeros((1, n, 2))
    pose = np.asarray(initial_pose, float).reshape(1, 3)
    t_all = np.arange(rows) * dt
    true_pose = np.empty((rows, 3))
    true_twist = twists(t_all)
    joints = np.empty((rows, n, 3))
    a, b = positions[:, 0], positions[:, 1]
    a_floats, b_floats, phi_floats, half = a.tolist(), b.tolist(), phi.tolist(), 0.5 * h
    for start in range(0, rows, BLOCK_ROWS):
        block = slice(start, min(rows, start + BLOCK_ROWS))
        t_mid = (t_all[block, None] + (np.arange(substeps) + 0.5) * h).ravel()
        twist = twists(t_mid)  # (M, 3), one per substep
        phi_mid = []
        for m, step_twist in enumerate(twist):
            if m % substeps == 0:
                joints[start + m // substeps, :, 2] = phi_floats
            # midpoint in phi: the rates evaluated at phi advanced half a step
            rates = steering_rate_floats(geometry, a_floats, b_floats, phi_floats, step_twist)
            mid = [p + half * q for p, q in zip(phi_floats, rates, strict=True)]
            rates = steering_rate_floats(geometry, a_floats, b_floats, mid, step_twist)
            phi_floats = [p + h * q for p, q in zip(phi_floats, rates, strict=True)]
            phi_mid.append(mid)
        rates = (inverse_jacobian(geometry, a, b, np.array(phi_mid).reshape(len(phi_mid), n))
                 @ twist[:, None, :, None])[..., 0]
        wheels = np.add.accumulate(np.concatenate([wheels[-1:], h * rates[..., :2]]))
        joints[block, :, :2] = wheels[:-1:substeps]
        # eq. (4) substep by substep: the headings first, then the positions at the midpoint ones
        headings = np.add.accumulate(np.append(pose[-1, 2], twist[:, 2] * h))
        moves = integrate_pose(np.column_stack([np.zeros((t_mid.size, 2)), headings[:-1]]),
                               twist, h)
        pose = np.column_stack([np.add.accumulate(np.concatenate([pose[-1:, :2], moves[:, :2]])),
                                headings])
        true_pose[block] = pose[:-1:substeps]

    encoders = read_encoders(joints.reshape(rows, 3 * n), sensors.counts_per_rev)

    pose_meas = np.full((rows, 3), np.nan)
    every = max(1, int(round(sensors.encoder_rate / sensors.pose_rate)))
    due = np.arange(0, rows, every)
    keep = due[rng.random(due.size) >= sensors.dropout_probability]
    pose_meas[keep] = true_pose[keep] + rng.normal(size=(keep.size, 3)) * sensors.pose_std
    is_outlier = rng.random(keep.size) < sensors.outlier_probability
    outliers = keep[is_outlier]
    gross = gross_error(rng.uniform(-1, 1, size=(outliers.size, 3)), sensors.outlier_scale)
    pose_meas[outliers] = true_pose[outliers] + gross
    pose_meas[:, 2] = wrap_angle(pose_meas[:, 2])
    log = CalibrationLog(t=t_all, encoders=encoders, pose=pose_meas)
    return SimulatedRun(
        log=log,
        true_positions=positions.copy(),
        true_pose=true_pose,
        true_twist=true_twist,
        outliers=outliers,
    )


def displaced_positions(
    nominal: ArrayLike, max_offset: float, rng: np.random.Generator
) -> FloatArray:
    """True positions: nominal plus a uniform random offset of at most ``max_offset`` [m] per caster
    (uniform over the disc)."""
    nominal = np.asarray(nominal, float)
    radius = max_offset * np.sqrt(rng.random(nominal.shape[0]))
    angle = rng.uniform(0, 2 * math.pi, nominal.shape[0])
    return nominal + np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])
