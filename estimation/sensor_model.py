"""The sensor model: quantised joint encoders and a noisy external pose sensor.

One model for both simulators: the kinematic log generator (:mod:`estimation.simulate`) and the
physics world's sensors (``caster_env.sensors``). Encoders report each joint angle floored to a
count (the lower edge, as incremental quadrature counters do), the steering angle wrapped to
(-pi, pi]. The pose sensor reports the true pose plus Gaussian noise; a gross error
(:func:`gross_error`) replaces the noise of an outlier sample.

:func:`read_encoders` is the reference (numpy, any leading shape); :func:`read_encoder_floats` is
its per-step twin on Python floats for the env (numpy's call overhead costs more than a few
numbers), which gives the same bits (``tests/estimation/test_fast_twins.py``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from estimation import defaults
from estimation.kinematics import FloatArray, wrap_angle, wrap_angle_float


@dataclass(frozen=True)
class SensorSpec:
    """Sampling and noise of the sensors.

    Args:
        encoder_rate: encoder sampling rate [Hz]; one log row per sample.
        counts_per_rev: encoder resolution [counts/rev]; readings are floored to a count.
        pose_rate: external pose sensor rate [Hz].
        pose_position_std: Gaussian noise on x, y [m].
        pose_heading_std: Gaussian noise on Phi [rad].
        dropout_probability: chance that a due pose sample is missing.
        outlier_probability: chance that a pose sample is replaced by a gross error.
        outlier_scale: size of a gross error on x, y [m] (and scale/1 m on Phi [rad]).
    """

    encoder_rate: float = defaults.ENCODER_RATE  # [Hz]
    counts_per_rev: int = defaults.COUNTS_PER_REV  # [counts/rev]
    pose_rate: float = defaults.POSE_RATE  # [Hz]
    pose_position_std: float = defaults.POSE_POSITION_STD  # [m]
    pose_heading_std: float = defaults.POSE_HEADING_STD  # [rad]
    dropout_probability: float = 0.0
    outlier_probability: float = 0.0
    outlier_scale: float = defaults.POSE_OUTLIER_SCALE  # [m]

    @property
    def pose_std(self) -> FloatArray:
        """``(3,)`` noise std of a pose sample ``(x, y, Phi)`` [m, m, rad]."""
        return np.array([self.pose_position_std, self.pose_position_std, self.pose_heading_std])


def encoder_quantum(counts_per_rev: int) -> float:
    """One encoder count [rad]."""
    return 2.0 * math.pi / counts_per_rev


def read_encoders(joint_angles: ArrayLike, counts_per_rev: int) -> FloatArray:
    """Encoder readings of true joint angles.

    Args:
        joint_angles: ``(..., 3N)`` true angles in log column order ``(theta_L_0, theta_R_0,
            phi_0, ...)`` [rad], wheel angles accumulated.
        counts_per_rev: encoder resolution [counts/rev].

    Returns:
        Readings of the same shape [rad]: each floored to a count, ``phi`` wrapped to (-pi, pi].
    """
    q = encoder_quantum(counts_per_rev)
    readings = np.floor(np.asarray(joint_angles, dtype=float) / q) * q
    readings[..., 2::3] = wrap_angle(readings[..., 2::3])
    return readings


def read_encoder_floats(joint_angles: Sequence[float], quantum: float) -> list[float]:
    """:func:`read_encoders` of ``3N`` angles given as Python floats, with ``quantum`` =
    :func:`encoder_quantum` (the per-step twin: the same operations, the same bits)."""
    readings = [math.floor(angle / quantum) * quantum for angle in joint_angles]
    readings[2::3] = map(wrap_angle_float, readings[2::3])
    return readings


def gross_error(uniform: ArrayLike, scale: float) -> FloatArray:
    """The error of an outlier pose sample from uniform draws in [-1, 1): ``sign(u) (0.5 + |u|)
    scale``, between 0.5 and 1.5 ``scale`` either way [m on x, y; the same number of rad on
    Phi]."""
    u = np.asarray(uniform, dtype=float)
    return np.sign(u) * (0.5 + np.abs(u)) * scale
