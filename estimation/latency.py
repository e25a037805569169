"""Pose samples that arrive late: any estimator run ``latency`` behind, its pose carried to now.

A pose sensor (a camera and its image processing, a laser scanner and its scan matching) reports
the pose of the instant it captured, ``latency`` seconds before the sample reaches the log or the
filter. Fused as the current pose, it drags the estimate back along the motion by speed x latency
(12 mm at 0.25 m/s and 50 ms, against a 5 mm sensor), and the caster positions with it.

:class:`DelayedPose` wraps an estimator and keeps it ``latency`` behind the newest encoder row,
the usual "filter behind, predict ahead" scheme:

* encoder rows wait in a queue until they are ``latency`` old, then go to the inner estimator;
* a sample arriving at ``t`` is the pose of ``t - latency``: it goes to the inner estimator right
  after the first row at or after that instant, carried over the gap (less than one row) with the
  inner estimator's twist (eq. (4)); so every sample is fused at the time it shows;
* positions, their covariance, ``x``, ``P``, NIS and counters are the inner estimator's (the
  casters do not move);
* :attr:`~DelayedPose.pose` is the inner estimator's pose carried to now through the queued rows
  by least-squares odometry with the current positions (eq. (1) inverted, eq. (4)), and
  :attr:`~DelayedPose.twist` the odometry twist of the newest row.

:meth:`~DelayedPose.finish` (called by :func:`estimation.calibrate.calibrate` at a log's last
row) feeds the rows still queued, so an offline calibration uses every sample. Offline, with the
whole log at hand, :func:`estimation.calibrate.at_capture_times` instead moves every sample back
to its capture time before any estimator runs.

An unknown latency is found from the log itself by :func:`estimate_latency`: the sensor's
headings against the encoders' heading, which needs no caster position.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from estimation.base import CasterEstimator
from estimation.kinematics import (
    CasterGeometry,
    FloatArray,
    encoder_rates,
    integrate_pose,
    module_headings,
    twist_from_joint_rates,
    wrap_angle,
)
from estimation.logio import CalibrationLog

_EPS = 1e-9  # [s] rows and samples within this of an instant count as at it


def check_latency(latency: float) -> float:
    """A pose latency as a float [s], else ``ValueError``: finite and >= 0."""
    if isinstance(latency, bool) or not isinstance(latency, (int, float, np.floating)) or \
            not (math.isfinite(latency) and latency >= 0):
        raise ValueError(f"pose latency must be a finite number of seconds >= 0, "
                         f"got {latency!r}")
    return float(latency)


class DelayedPose:
    """An estimator fed ``latency`` late, with its pose and twist brought to the present.

    It has the interface of :class:`~estimation.base.CasterEstimator` (and is registered as one):
    what it does not define is the inner estimator's.

    Args:
        inner: a fresh estimator.
        latency: age of every pose sample when it arrives [s], finite and >= 0.
    """

    def __init__(self, inner: CasterEstimator, latency: float) -> None:
        self.inner = inner
        self.latency = check_latency(latency)
        self._now = 0.0  # [s] time of the newest row, the first row at 0
        self._rows: deque[tuple[float, FloatArray, float]] = deque()  # (t, reading, dt) queued
        self._samples: deque[tuple[float, FloatArray]] = deque()  # (capture time, pose) queued
        self._fed: FloatArray | None = None  # newest reading the inner estimator has
        self._seen_first = False

    def __getattr__(self, name: str) -> Any:
        # only called for what this class does not define: the inner estimator's views
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def predict(self, encoders: ArrayLike, dt: float) -> None:
        """Queue one encoder row (checked now); rows ``latency`` old go to the inner estimator
        in :meth:`update`."""
        reading = self.inner.check_encoders(encoders)
        if self._seen_first:
            self._now += self.inner.check_dt(dt)
        self._seen_first = True
        self._rows.append((self._now, reading, float(dt)))

    def update(self, pose: ArrayLike | None) -> bool:
        """Queue a pose sample (the pose of ``latency`` ago) and feed the inner estimator what is
        old enough. Returns whether a sample was queued (the gate decides later)."""
        if pose is not None:
            self._samples.append((self._now - self.latency, self.inner.check_pose(pose)))
        self._feed(self._now - self.latency)
        return pose is not None

    def finish(self) -> None:
        """No more rows are coming (a log's end): feed the queued rows and the samples they
        cover; a sample captured after the last row is dropped."""
        self._feed(math.inf)
        self._samples.clear()

    def _feed(self, until: float) -> None:
        inner = self.inner
        while self._rows and self._rows[0][0] <= until + _EPS:
            t, reading, dt = self._rows.popleft()
            inner.predict(reading, dt)
            self._fed = reading
            given = False
            while self._samples and self._samples[0][0] <= t + _EPS:
                captured, z = self._samples.popleft()
                gap = t - captured
                if gap > _EPS:
                    twist = inner.twist
                    z = integrate_pose(z, np.where(np.isfinite(twist), twist, 0.0), gap)
                inner.update(z)
                given = True
            if not given:
                inner.update(None)

    @property
    def pose(self) -> FloatArray:
        """World pose now: the inner estimator's, dead-reckoned through the queued rows."""
        pose = self.inner.pose
        if not np.all(np.isfinite(pose)):
            return pose
        previous = self._fed
        positions = self.inner.positions
        for _, reading, dt in self._rows:
            if previous is not None:
                pose = integrate_pose(pose, self._odometry(previous, reading, dt, positions), dt)
            previous = reading
        pose = np.array(pose, dtype=float)
        pose[2] = wrap_angle(pose[2])
        return pose

    @property
    def twist(self) -> FloatArray:
        """Object-frame odometry twist of the newest row with the current positions (the inner
        estimator's own when no row is queued)."""
        if not self._rows:
            return self.inner.twist
        previous = self._rows[-2][1] if len(self._rows) > 1 else self._fed
        if previous is None:
            return np.zeros(3)
        _, reading, dt = self._rows[-1]
        return self._odometry(previous, reading, dt, self.inner.positions)

    def _odometry(self, previous: FloatArray, reading: FloatArray, dt: float,
                  positions: FloatArray) -> FloatArray:
        rates, phi = encoder_rates(previous, reading, dt, self.inner.noise.steering_offset)
        return twist_from_joint_rates(self.inner.geometry, positions, phi, rates)


CasterEstimator.register(DelayedPose)


@dataclass(frozen=True)
class LatencyEstimate:
    """Outcome of :func:`estimate_latency`.

    Attributes:
        latency: the pose sensor's delay behind the encoders [s] (negative: it leads them).
        std: its standard deviation [s]: the fit's, linearised at the estimate (small only
            when the yaw rate changed: see :func:`estimate_latency`).
        yaw_scale: encoder heading / sensor heading - 1 (tyre creep, a wrong wheel radius).
        heading_rms: RMS heading residual of the samples used [rad], about the sensor's noise.
        used: pose samples in the fit; the others were rejected as outliers.
    """

    latency: float
    std: float
    yaw_scale: float
    heading_rms: float
    used: int


LATENCY_STEP = 0.001  # [s] grid step of the search, refined by a parabola
AUTO_LATENCY_MAX_STD = 0.005  # [s] an estimated latency must be at least this certain to be used
RATE_WINDOW = 0.05  # [s] half-width of the central difference giving the yaw rate


def estimate_latency(
    log: CalibrationLog,
    geometry: CasterGeometry,
    max_latency: float = 0.3,
) -> LatencyEstimate:
    """How late the pose samples are, from the log itself: the sensor's heading against the
    encoders' heading, which needs no caster position.

    Each module's own encoders tell the object's heading up to a constant
    (:func:`~estimation.kinematics.module_headings`: no caster position, no accumulated
    quantisation). The median over the modules (a slipping module is
    outvoted) is compared with the sensor's heading samples, ``Phi_s(t_k) = c + (1 + s) Phi(t_k -
    latency) + noise``, fitted by least squares in ``(c, s)`` for every latency on a grid from
    ``-max_latency`` to ``max_latency`` and refined by a parabola. A constant yaw rate cannot tell
    a delay from a heading offset: the information is in the changes of the yaw rate (with
    0.2 rad/s of swerve and 0.3 deg of sensor noise, ~1-2 ms over 300 samples).

    Args:
        log: the recorded run, pose samples in the rows they were logged in.
        geometry: caster dimensions.
        max_latency: largest delay searched either way [s].

    Returns:
        The estimate; ``ValueError`` when the log cannot tell (fewer than 10 pose samples, or
        a yaw rate too steady to separate a delay from an offset).
    """
    if not (math.isfinite(max_latency) and max_latency > 0):
        raise ValueError(f"max_latency must be positive and finite, got {max_latency!r}")
    t = log.t
    rows = np.flatnonzero(log.has_pose)
    if rows.size < 10:
        raise ValueError(f"{rows.size} pose samples: at least 10 are needed to estimate the "
                         f"pose latency")
    # [rad] the encoders' heading up to a constant: a slipping module is outvoted
    heading = np.median(module_headings(geometry, log.encoders), axis=1)
    sensed = np.unwrap(log.pose[rows, 2])

    def fit(latency: float, keep: NDArray[np.bool_]) -> tuple[float, FloatArray, FloatArray]:
        """Sum of squared residuals over ``keep``, all residuals, and ``(c, s)``."""
        at = np.interp(t[rows] - latency, t, heading)
        design = np.column_stack([np.ones(rows.size), at])
        coef, *_ = np.linalg.lstsq(design[keep], sensed[keep] - at[keep], rcond=None)
        residual = sensed - at - design @ coef
        return float(np.sum(residual[keep] ** 2)), residual, coef

    grid = np.arange(-max_latency, max_latency + 0.5 * LATENCY_STEP, LATENCY_STEP)
    keep = np.ones(rows.size, dtype=bool)
    for _ in range(2):  # find the outliers at the best delay, then search again without them
        costs = np.array([fit(latency, keep)[0] for latency in grid])
        best = int(np.argmin(costs))
        _, residual, _ = fit(float(grid[best]), keep)
        spread = 1.4826 * np.median(np.abs(residual[keep] - np.median(residual[keep])))
        keep = np.abs(residual - np.median(residual[keep])) <= 5.0 * max(spread, 1e-12)
    costs = np.array([fit(latency, keep)[0] for latency in grid])
    best = int(np.clip(np.argmin(costs), 1, grid.size - 2))
    c_m, c_0, c_p = costs[best - 1: best + 2]
    curvature = (c_m - 2.0 * c_0 + c_p) / LATENCY_STEP**2  # d^2 cost / d latency^2
    if not curvature > 0:
        raise ValueError("the log's yaw rate is too steady to tell a pose latency from a heading "
                         "offset: turn back and forth while recording")
    shift = 0.5 * LATENCY_STEP * (c_m - c_p) / (c_m - 2.0 * c_0 + c_p)
    latency = float(grid[best] + shift)
    cost, residual, coef = fit(latency, keep)
    used = int(keep.sum())
    variance = cost / max(used - 3, 1)
    # linearised: d Phi_s / d latency = -(1 + s) w(t_k - latency), w over +-RATE_WINDOW; the
    # delay's variance is that of its column once the offset and the scale are fitted too
    before = t[rows][keep] - latency
    rate = (np.interp(before + RATE_WINDOW, t, heading)
            - np.interp(before - RATE_WINDOW, t, heading)) / (2.0 * RATE_WINDOW)
    design = np.column_stack([np.ones(used), np.interp(before, t, heading),
                              -(1.0 + coef[1]) * rate])
    covariance = variance * np.linalg.pinv(design.T @ design)
    return LatencyEstimate(latency=latency, std=math.sqrt(max(covariance[2, 2], 0.0)),
                           yaw_scale=float(coef[1]),
                           heading_rms=math.sqrt(cost / used), used=used)


def resolve_latency(log: CalibrationLog, geometry: CasterGeometry) -> tuple[float, float]:
    """The pose latency to compensate, found from the log (:func:`estimate_latency`).

    Returns:
        ``(latency, std)`` [s]; a latency found below 0 but within 3 std of it is 0.

    Raises:
        ValueError: the log cannot tell its latency (a std above
            :data:`AUTO_LATENCY_MAX_STD`: its yaw rate barely changes), or the sensor leads the
            encoders by more than 3 std (the timestamps are wrong).
    """
    try:
        found = estimate_latency(log, geometry)
    except ValueError as exc:
        raise ValueError(f"pose latency auto: {exc}") from None
    if found.std > AUTO_LATENCY_MAX_STD:
        raise ValueError(f"pose latency auto: this log cannot tell its pose latency "
                         f"({1e3 * found.latency:.0f} +- {1e3 * found.std:.0f} ms): its yaw rate "
                         f"must change while it is recorded; give the latency in seconds")
    if found.latency < -3 * found.std:
        raise ValueError(f"pose latency auto: the pose samples lead the encoders by "
                         f"{-1e3 * found.latency:.1f} +- {1e3 * found.std:.1f} ms: check the "
                         f"log's timestamps, or give a pose latency of 0")
    return max(found.latency, 0.0), found.std
