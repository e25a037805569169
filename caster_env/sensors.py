"""The physics world's sensors: quantised joint encoders and an external pose sensor (no pymunk).

Both follow the one sensor model of :mod:`estimation.sensor_model` (its reading, its noise, its
gross errors and the defaults of :data:`~estimation.sensor_model.SensorSpec`); here they are
sampled step by step from the world, the pose sensor optionally late, missing or grossly wrong.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from caster_env.scalar import all_finite
from estimation.base import finite_array
from estimation.kinematics import FloatArray, wrap_angle, wrap_angle_float
from estimation.sensor_model import (
    SensorSpec,
    encoder_quantum,
    gross_error,
    read_encoder_floats,
    read_encoders,
)

_SPEC = SensorSpec()  # the defaults


class Encoders:
    """Wheel and steering encoders of all casters.

    Args:
        counts_per_rev: resolution of every joint [counts/rev]; a reading is floored to a count.
    """

    def __init__(self, counts_per_rev: int = _SPEC.counts_per_rev) -> None:
        if isinstance(counts_per_rev, bool) or not isinstance(counts_per_rev, (int, np.integer)):
            raise ValueError(f"counts_per_rev must be an integer, got {counts_per_rev!r}")
        if counts_per_rev <= 0:
            raise ValueError(f"counts_per_rev must be positive, got {counts_per_rev!r}")
        self.counts_per_rev = int(counts_per_rev)
        self.quantum = encoder_quantum(self.counts_per_rev)  # [rad] one count

    def read(self, joint_angles: ArrayLike) -> FloatArray:
        """Readings of the true joint angles.

        Args:
            joint_angles: ``(N, 3)`` true ``(theta_L, theta_R, phi)`` [rad], wheel angles
                accumulated.

        Returns:
            ``(3N,)`` readings in log column order ``(theta_L_0, theta_R_0, phi_0, ...)`` [rad],
            each floored to a count, ``phi`` wrapped to (-pi, pi].
        """
        angles = np.asarray(joint_angles, dtype=float)
        if angles.ndim != 2 or angles.shape[1] != 3:
            raise ValueError(f"joint_angles must have shape (N, 3), got {angles.shape}")
        if not np.isfinite(angles).all():
            raise ValueError("joint_angles must be finite")
        return read_encoders(angles.ravel(), self.counts_per_rev)

    def read_floats(self, joint_angles: Sequence[float]) -> FloatArray:
        """:meth:`read` of the true joint angles given flat, as ``3N`` floats in log column order
        ``(theta_L_0, theta_R_0, phi_0, ...)`` [rad] (no array round trip on the per-step path)."""
        if len(joint_angles) % 3:
            raise ValueError(f"joint_angles must be 3 per caster, got {len(joint_angles)}")
        if not all_finite(joint_angles):
            raise ValueError("joint_angles must be finite")
        return np.array(read_encoder_floats(joint_angles, self.quantum))


class PoseSensor:
    """External pose sensor sampled at a fixed rate, with noise, latency, dropouts and outliers.

    A sample is due at ``t = 0, 1/rate, 2/rate, ...``; :meth:`sample` called at a due time returns
    the pose of time ``t - latency`` (linearly interpolated between the true poses it was given)
    plus Gaussian noise, unless it drops out. An outlier replaces the noise by a gross error of
    ``0.5 .. 1.5 x outlier_scale`` on x and y (the same number of radians per metre on Phi).

    Args:
        rate: sampling rate [Hz].
        position_std: noise on x, y [m].
        heading_std: noise on Phi [rad].
        latency: age of each sample [s].
        dropout_probability: chance that a due sample is missing.
        outlier_probability: chance that a sample is a gross error.
        outlier_scale: size of a gross error [m].
        rng: source of all randomness (seed it for repeatable runs); default a fresh generator.
    """

    def __init__(
        self,
        rate: float = _SPEC.pose_rate,
        position_std: float = _SPEC.pose_position_std,
        heading_std: float = _SPEC.pose_heading_std,
        latency: float = 0.0,
        dropout_probability: float = _SPEC.dropout_probability,
        outlier_probability: float = _SPEC.outlier_probability,
        outlier_scale: float = _SPEC.outlier_scale,
        rng: np.random.Generator | None = None,
    ) -> None:
        for name, value, positive in (("rate", rate, True), ("position_std", position_std, False),
                                      ("heading_std", heading_std, False),
                                      ("latency", latency, False),
                                      ("outlier_scale", outlier_scale, False)):
            if not _is_number(value) or (value <= 0 if positive else value < 0):
                need = "positive" if positive else "non-negative"
                raise ValueError(f"{name} must be a {need} finite number, got {value!r}")
        for name, value in (("dropout_probability", dropout_probability),
                            ("outlier_probability", outlier_probability)):
            if not _is_number(value) or not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {value!r}")
        if rng is not None and not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self.rate = float(rate)
        self.position_std = float(position_std)
        self.heading_std = float(heading_std)
        self.latency = float(latency)
        self.dropout_probability = float(dropout_probability)
        self.outlier_probability = float(outlier_probability)
        self.outlier_scale = float(outlier_scale)
        self.rng = rng if rng is not None else np.random.default_rng()
        self._period = 1.0 / self.rate  # [s]
        self._noise_std = np.array([self.position_std, self.position_std, self.heading_std])
        self._count = 0  # samples due so far
        self._history: deque[tuple[float, list[float]]] = deque()  # (t, true pose), latency

    def sample(self, t: float, true_pose: ArrayLike) -> FloatArray | None:
        """Give the sensor the true pose at time ``t``; get a measurement when one is due.

        Call it at every simulation step with increasing ``t`` [s].

        Args:
            t: current time [s].
            true_pose: ``(3,)`` true world pose ``(x, y, Phi)`` at ``t`` [m, m, rad].

        Returns:
            ``(3,)`` measured pose (Phi wrapped to (-pi, pi]) when a sample is due at ``t`` and
            neither dropped nor older than the first pose given; ``None`` otherwise.
        """
        pose = np.asarray(true_pose, dtype=float)
        values = pose.tolist()
        if pose.shape != (3,) or not all_finite(values):
            raise ValueError(f"true_pose must be 3 finite numbers, got {true_pose!r}")
        if not _is_number(t):
            raise ValueError(f"t must be a finite time [s], got {t!r}")
        history = self._history
        if history and t < history[-1][0]:
            raise ValueError(f"t must not decrease: {t} after {history[-1][0]}")
        history.append((float(t), values))
        while len(history) > 2 and history[1][0] <= t - self.latency:
            history.popleft()  # keep one pose at or before t - latency
        if not self._take_due(t):
            return None
        return self._measure(self._pose_at(t - self.latency))

    def _take_due(self, t: float) -> bool:
        """Whether a sample is due at ``t`` [s] (then the next one is counted from it)."""
        if t < self._count * self._period - 1e-9 * self._period:
            return False
        self._count = int(math.floor(t / self._period + 1e-9)) + 1
        return True

    def _measure(self, seen: FloatArray | None) -> FloatArray | None:
        """The due sample of the true pose ``seen`` (``None``: older than the first pose)."""
        # draw every random number of a due sample, so a seed gives the same noise whatever drops
        dropped = self.rng.random() < self.dropout_probability
        outlier = self.rng.random() < self.outlier_probability
        noise = self.rng.normal(size=3) * self._noise_std
        gross = self.rng.uniform(-1.0, 1.0, size=3)
        if dropped or seen is None:
            return None
        if outlier:
            noise = gross_error(gross, self.outlier_scale)
        measured = seen + noise
        measured[2] = wrap_angle_float(measured[2])
        return measured

    def _pose_at(self, when: float) -> FloatArray | None:
        """True pose at ``when`` from the history (linear, heading along the shorter way)."""
        history = self._history
        if when < history[0][0] - 1e-12:
            return None
        if len(history) == 1 or when >= history[-1][0]:
            return np.array(history[-1][1])
        for (t0, p0), (t1, p1) in zip(list(history)[:-1], list(history)[1:], strict=True):
            if when <= t1:
                u = 0.0 if t1 == t0 else (when - t0) / (t1 - t0)
                start = np.array(p0)
                delta = np.subtract(p1, start)
                delta[2] = wrap_angle_float(delta[2])
                return start + max(u, 0.0) * delta
        return np.array(history[-1][1])


def _is_number(value: object) -> bool:
    return (isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
            and math.isfinite(value))


class PoseSensors:
    """The pose sensors of K envs with one spec, each drawing from its own env's random stream.

    Each behaves exactly as a :class:`PoseSensor` given the same stream: without latency the due
    times of all of them are checked at once, each due sensor draws its numbers in its order from
    its own stream, and their arithmetic is done for all at once (the same operations, the same
    bits); with latency each is a :class:`PoseSensor`, with its own history, sampled in turn.

    Args:
        n_envs: K.
        **spec: :class:`PoseSensor`'s arguments but ``rng`` (checked there).
    """

    def __init__(self, n_envs: int, **spec: float) -> None:
        self._spec = spec
        self._sensors = [PoseSensor(**spec) for _ in range(n_envs)]  # checks the spec
        first = self._sensors[0]
        self._period, self._latency = first._period, first.latency  # [s]
        self._count = np.zeros(n_envs)  # samples due so far, per env
        self._due_at = self._next_due(self._count)  # [s] when the next one is due, per env
        self._every = np.arange(n_envs)

    def restart(self, envs: Sequence[int], rngs: Sequence[np.random.Generator]) -> None:
        """New sensors for a new episode of the envs ``envs``, drawing from ``rngs``."""
        for env, rng in zip(envs, rngs, strict=True):
            self._sensors[env] = PoseSensor(**self._spec, rng=rng)
        self._count[list(envs)] = 0.0
        self._due_at[list(envs)] = self._next_due(self._count[list(envs)])

    def _next_due(self, count: FloatArray) -> FloatArray:
        """The time [s] from which the next sample is due after ``count`` samples
        (:meth:`PoseSensor._take_due`'s test, ``t < count period - 1e-9 period``)."""
        return count * self._period - 1e-9 * self._period

    def sample(self, t: FloatArray, true_pose: FloatArray,
               envs: np.ndarray | slice = slice(None)) -> tuple[FloatArray, np.ndarray]:
        """:meth:`PoseSensor.sample` of the envs ``envs`` (all by default) at their times ``t``
        ``(m,)`` [s] and true poses ``(m, 3)``: the measured poses ``(m, 3)`` (NaN rows where no
        sample arrived) and whether one arrived ``(m,)``."""
        ids = self._every[envs]
        out = np.full((ids.size, 3), np.nan)
        arrived = np.zeros(ids.size, bool)
        if self._latency > 0:
            for row, env in enumerate(ids.tolist()):
                measured = self._sensors[env].sample(float(t[row]), true_pose[row])
                if measured is not None:
                    out[row], arrived[row] = measured, True
            return out, arrived
        if not (finite_array(true_pose) and finite_array(t)):
            raise ValueError("true_pose and t must be finite")
        # PoseSensor._take_due of each env, at once (t is finite: not t < due_at is t >= due_at)
        due = t >= self._due_at[envs]
        if not due.any():
            return out, arrived
        due = np.flatnonzero(due)
        count = np.floor(t[due] / self._period + 1e-9) + 1
        self._count[ids[due]] = count
        self._due_at[ids[due]] = self._next_due(count)
        # PoseSensor._measure of each due env: its draws in its order from its own stream, the
        # arithmetic for all of them at once (uniform(-1, 1) is -1 + 2 u, normal is 0 + 1 z)
        parts: list[FloatArray] = []
        for env in ids[due].tolist():
            rng = self._sensors[env].rng
            parts += (rng.random(2), rng.standard_normal(3), rng.random(3))
        draws = np.concatenate(parts).reshape(due.size, 8)
        first = self._sensors[ids[0]]
        noise = draws[:, 2:5] * first._noise_std
        outlier = draws[:, 1] < first.outlier_probability
        if outlier.any():
            gross = gross_error(-1.0 + 2.0 * draws[outlier, 5:], first.outlier_scale)
            noise[outlier] = gross
        measured = true_pose[due] + noise
        measured[:, 2] = wrap_angle(measured[:, 2])
        kept = ~(draws[:, 0] < first.dropout_probability)
        out[due[kept]], arrived[due[kept]] = measured[kept], True
        return out, arrived
