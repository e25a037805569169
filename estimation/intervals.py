"""The encoders as interval measurements: the one model shared by the online filter, the batch
reference (:mod:`estimation.batch`) and the Cramer-Rao bound (:mod:`estimation.crlb`).

A log is cut into intervals at every pose-sensor row and at least every ``fusion_interval``
seconds (:func:`interval_boundaries`). Over one interval each module's own three encoders tell
its object-frame pivot displacement and the object's yaw increment
(:func:`~estimation.kinematics.module_increments`, docs/design.md section 3):

    z_i = (dx_P, dy_P, dPhi)_i = (Ux - Uw b_i, Uy + Uw a_i, Uw),    U = integral of (vx, vy, w) dt

exactly for a rigid object, ``(vx, vy, w)`` being the object-frame twist.

Noise (:func:`interval_covariance`). ``z = sum_k M(phi_k+1/2) (theta_k+1 - theta_k)`` over the
interval's samples (``M``: :func:`~estimation.kinematics.module_motion_matrix`) is linear in the
readings ``theta_j`` but for the link angles inside ``M``. Each reading carries its quantisation
error, zero mean once floored steering readings are centred (:attr:`NoiseModel.steering_offset`),
variance ``sigma_q^2 = q^2 / 12`` per joint (:attr:`NoiseModel.encoder_angle_std`):

* through the linear part, reading j counts with ``M(phi_j-1/2) - M(phi_j+1/2)``: inside the
  interval the terms telescope to the swivel of one sample (left out: summed over the readings
  of 0.1 s, ~1 % of the rest even for a link swivelling at 5 rad/s), and the first and the last
  reading's errors remain, through ``G_first = -M(phi_1/2)`` and ``G_last = M(phi_K-1/2)``: this
  part of the interval's error is one increment's, however many samples the interval holds;
* through the link angle inside ``M``, a steering error ``e`` turns the pivot displacement of the
  samples it bounds by ``e / 2`` each. Quantisation errors are not independent draws: readings
  that stay in one count share (nearly) one error. So the readings of each run of equal steering
  readings inside the interval count as one error turning the run's share of the displacement
  ``D_run`` (all of it for a link that does not swivel, one sample's for a fast one), variance
  ``sigma_q^2 (J D_run)(J D_run)^T`` with ``J`` the +90 deg rotation (a run is cut at the
  interval's ends, and counted independent of the rest: a few um against ~11 um per interval at
  the default sensors);
* the slip allowance: white noise of standard deviation :attr:`NoiseModel.wheel_rate_std` on each
  wheel rate of each sample, variance ``sum_k dt_k^2 wheel_rate_std^2`` per wheel (it grows with
  the interval's length).

Correlation. The reading at a boundary ends one interval and starts the next, so consecutive
intervals of one module are correlated (a moving average of order 1):
``Cov(z_l, z_l+1) = sigma_q^2 G_last(l) G_first(l+1)^T`` (:meth:`IntervalNoise.cross`), negative
and about half the quantisation part of each interval's variance. The batch reference models it
exactly (the boundary readings' errors as unknowns, :mod:`estimation.batch_model`); a filter that
fuses each interval with :attr:`IntervalNoise.covariance` alone treats intervals as independent,
which overstates the slowly varying part of the encoder noise (where the quantisation of a sum of
intervals telescopes to its two end readings).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from estimation.base import NoiseModel
from estimation.kinematics import (
    CasterGeometry,
    FloatArray,
    encoder_rates,
    module_increments,
    module_motion_matrix,
)

FUSION_INTERVAL = 0.1  # [s]
"""Default longest interval between two fusions of the encoders: the pose sensor's period."""


@dataclass(frozen=True)
class IntervalNoise:
    """Noise of the interval measurements of every module, for one or many intervals.

    Arrays have a leading ``(...)`` of interval axes (none for a single interval), then
    ``(N, 3, 3)``: one ``3 x 3`` block per module over ``(dx_P, dy_P, dPhi)`` [m, m, rad];
    modules are independent.

    Attributes:
        independent: covariance of the part not shared with the neighbouring intervals: the
            link-angle errors turning the displacement and the slip allowance.
        first: ``G_first``, sensitivity of ``z`` to the error of the interval's first reading
            ``(theta_L, theta_R, phi)`` [m/rad, m/rad, rad/rad] (through the linear part).
        last: ``G_last``, the same for the last reading.
        reading_variance: ``sigma_q^2`` [rad^2], variance of one reading's quantisation error.
    """

    independent: FloatArray
    first: FloatArray
    last: FloatArray
    reading_variance: float

    @property
    def covariance(self) -> FloatArray:
        """``R`` of each module's interval measurement on its own:
        ``independent + sigma_q^2 (G_first G_first^T + G_last G_last^T)``."""
        return self.independent + self.reading_variance * (_outer(self.first) + _outer(self.last))

    def __getitem__(self, index: int | slice) -> IntervalNoise:
        """The noise of some intervals: ``noise[l]``, ``noise[1:]`` (along the first axis)."""
        return IntervalNoise(self.independent[index], self.first[index], self.last[index],
                             self.reading_variance)

    def cross(self, following: IntervalNoise) -> FloatArray:
        """``Cov(z_this, z_following)`` per module, ``sigma_q^2 G_last G_first(following)^T``:
        non-zero only when ``following`` starts at the reading this interval ends with."""
        return self.reading_variance * np.einsum("...ij,...kj->...ik", self.last, following.first)


def interval_boundaries(
    t: ArrayLike, has_pose: ArrayLike, fusion_interval: float = FUSION_INTERVAL
) -> NDArray[np.int64]:
    """Rows that end one interval and start the next: the first and last row, every row with a
    pose sample, and every row at which ``fusion_interval`` has elapsed since the previous boundary
    (so an online filter, which cannot see the next pose coming, cuts the same intervals).

    Args:
        t: ``(T,)`` increasing sample times [s].
        has_pose: ``(T,)`` bool, rows holding a pose sample.
        fusion_interval: longest interval [s], positive; ``inf`` cuts at pose rows only.

    Returns:
        ``(L + 1,)`` increasing rows, from 0 to ``T - 1``.
    """
    t = np.asarray(t, float)
    has_pose = np.asarray(has_pose, bool)
    if t.ndim != 1 or t.size < 2 or has_pose.shape != t.shape:
        raise ValueError(f"t and has_pose must be (T,) arrays with T >= 2, got {t.shape} and "
                         f"{has_pose.shape}")
    if not (fusion_interval > 0):
        raise ValueError(f"fusion_interval must be positive, got {fusion_interval!r}")
    pose_rows = np.flatnonzero(has_pose[1:-1]) + 1
    if not math.isfinite(fusion_interval):
        return np.unique(np.concatenate([[0], pose_rows, [t.size - 1]])).astype(np.int64)
    # Scale-aware tolerance: 0.1 s of 100 Hz samples is 10 of them despite rounding in t.
    reach = fusion_interval * (1 - 1e-9)
    rows, last = [0], t[0]
    next_pose = iter(pose_rows.tolist() + [t.size - 1])
    upcoming = next(next_pose)
    k = 0
    while rows[-1] < t.size - 1:
        # the first row where the interval is long enough, unless a pose row comes before it
        k = int(np.searchsorted(t, last + reach, side="left"))
        k = min(max(k, rows[-1] + 1), upcoming)
        rows.append(k)
        last = t[k]
        if k == upcoming and k < t.size - 1:
            upcoming = next(next_pose)
    return np.array(rows, dtype=np.int64)


def interval_covariance(
    geometry: CasterGeometry,
    readings: ArrayLike,
    dt: ArrayLike,
    noise: NoiseModel | None = None,
) -> IntervalNoise:
    """Noise of one interval's measurement :func:`interval_measurement` (see the module text).

    Args:
        geometry: caster dimensions.
        readings: ``(K + 1, 3N)`` the interval's encoder readings, first and last included [rad].
        dt: ``(K,)`` or scalar time between consecutive readings [s].
        noise: encoder resolution, reading convention and slip allowance (defaults when ``None``).

    Returns:
        :class:`IntervalNoise` without an interval axis: blocks of shape ``(N, 3, 3)``.
    """
    readings = np.asarray(readings, float)
    k = readings.shape[0] - 1 if readings.ndim == 2 else 0
    dt = np.asarray(dt, float)
    steps = np.full(k, float(dt)) if dt.ndim == 0 else dt
    return log_interval_noise(geometry, readings, steps, np.array([0, k]), noise)[0]


def interval_measurement(
    geometry: CasterGeometry,
    readings: ArrayLike,
    dt: ArrayLike,
    noise: NoiseModel | None = None,
) -> tuple[FloatArray, IntervalNoise]:
    """One interval's measurement ``z`` and its noise.

    Args:
        geometry, readings, dt, noise: as for :func:`interval_covariance`.

    Returns:
        ``(z, noise)``: ``(N, 3)`` module increments ``(dx_P, dy_P, dPhi)`` [m, m, rad]
        (:func:`~estimation.kinematics.module_increments` with the steering readings centred) and
        their :class:`IntervalNoise`.
    """
    noise = noise if noise is not None else NoiseModel()
    z = module_increments(geometry, readings, noise.steering_offset)
    return z, interval_covariance(geometry, readings, dt, noise)


def log_interval_noise(
    geometry: CasterGeometry,
    readings: ArrayLike,
    dt: ArrayLike,
    boundaries: ArrayLike,
    noise: NoiseModel | None = None,
) -> IntervalNoise:
    """:class:`IntervalNoise` of every interval of a log at once.

    Args:
        geometry: caster dimensions.
        readings: ``(T, 3N)`` encoder readings [rad].
        dt: ``(T - 1,)`` time between consecutive readings [s].
        boundaries: ``(L + 1,)`` increasing rows (:func:`interval_boundaries`); interval ``l``
            runs from row ``boundaries[l]`` to row ``boundaries[l + 1]``.
        noise: encoder resolution, reading convention and slip allowance.

    Returns:
        :class:`IntervalNoise` with blocks of shape ``(L, N, 3, 3)``.
    """
    noise = noise if noise is not None else NoiseModel()
    readings = np.asarray(readings, float)
    if readings.ndim != 2 or readings.shape[0] < 2 or readings.shape[1] % 3:
        raise ValueError(f"readings must have shape (K + 1, 3N) with K >= 1, got {readings.shape}")
    n = readings.shape[1] // 3
    dt = np.asarray(dt, float)
    rows = np.asarray(boundaries, dtype=np.int64)
    if dt.shape != (readings.shape[0] - 1,):
        raise ValueError(f"dt must have shape ({readings.shape[0] - 1},), got {dt.shape}")
    if rows.ndim != 1 or rows.size < 2 or rows[0] < 0 or rows[-1] >= readings.shape[0] or np.any(
            np.diff(rows) <= 0):
        raise ValueError("boundaries must be increasing rows of the readings, at least two")
    increments, phi = encoder_rates(readings[:-1], readings[1:], 1.0, noise.steering_offset)
    m = module_motion_matrix(geometry, phi).reshape(-1, n, 3, 3)  # (K, N, 3, 3) per sample
    return _sample_noise(m, increments.reshape(-1, n, 3), dt, readings[:, 2::3], rows, noise)


def interval_from_samples(
    geometry: CasterGeometry,
    increments: FloatArray,
    phi: FloatArray,
    dt: FloatArray,
    steering: FloatArray,
    noise: NoiseModel,
    per_sample: bool = False,
) -> tuple[FloatArray, IntervalNoise]:
    """:func:`interval_measurement` of one interval from its samples as an online filter keeps
    them (:func:`~estimation.kinematics.module_increment_step`): the same numbers, without
    differencing the readings again. Inputs are not checked.

    Args:
        geometry: caster dimensions.
        increments: ``(K, 3N)`` each sample's joint increments, steering wrapped [rad]
            (:func:`~estimation.kinematics.encoder_rates` with ``dt = 1``).
        phi: ``(K, N)`` each sample's mid-sample link angles, steering offset included [rad].
        dt: ``(K,)`` time between consecutive readings [s].
        steering: ``(K + 1, N)`` the interval's steering readings [rad].
        noise: encoder resolution, reading convention and slip allowance.
        per_sample: give each sample's module increments ``(K, N, 3)`` in place of their sum
            ``z`` (for a filter that needs both; ``z`` is their sum over the samples).

    Returns:
        ``(z, noise)`` as :func:`interval_measurement`.
    """
    n = phi.shape[1]
    m = module_motion_matrix(geometry, phi)  # (K, N, 3, 3)
    # module_increments: the samples' M(phi_mid) increments, summed
    z = np.einsum("kij,kj->ki", m.reshape(-1, 3, 3), increments.reshape(-1, 3)).reshape(-1, n, 3)
    rows = np.array([0, phi.shape[0]])
    return z if per_sample else z.sum(axis=0), _sample_noise(
        m, increments.reshape(-1, n, 3), dt, steering, rows, noise)[0]


def _sample_noise(
    m: FloatArray,
    increments: FloatArray,
    dt: FloatArray,
    steering: FloatArray,
    rows: NDArray[np.int64],
    noise: NoiseModel,
) -> IntervalNoise:
    """:func:`log_interval_noise` from each sample's :func:`module_motion_matrix` ``m``
    ``(K, N, 3, 3)`` and joint increments ``(K, N, 3)``, the ``(K + 1, N)`` steering readings
    and the boundaries ``rows``."""
    shift = (m[..., :2, :] @ increments[..., None])[..., 0]  # pivot displacements
    start, end = rows[:-1], rows[1:]
    variance = noise.encoder_angle_std**2
    # the slip allowance: sum over each interval's samples of (wheel_rate_std dt)^2 M M^T
    if rows.size == 2:  # one interval (an online filter's): the sum as one product per module
        a, b = int(rows[0]), int(rows[1])
        scaled = m[a:b, ..., :2] * (noise.wheel_rate_std * dt[a:b])[:, None, None, None]
        blocks = scaled.transpose(1, 2, 0, 3).reshape(m.shape[1], 3, -1)  # (N, 3, 2K)
        independent = (blocks @ blocks.transpose(0, 2, 1))[None]
        first, last = m[a:a + 1], m[b - 1:b]
    else:
        slip = (noise.wheel_rate_std * dt)[:, None, None, None] ** 2 * _outer(m[..., :, :2])
        slip_sum = np.concatenate([np.zeros((1,) + m.shape[1:]), np.cumsum(slip, axis=0)])
        independent = slip_sum[end] - slip_sum[start]
        first, last = m[start], m[end - 1]
    independent[..., :2, :2] += variance * _turning(shift, steering, rows)
    return IntervalNoise(independent, -first, last, variance)


def _turning(shift: FloatArray, steering: FloatArray, rows: NDArray[np.int64]) -> FloatArray:
    """``sum over runs (J D_run)(J D_run)^T`` of every interval and module (module text).

    Args:
        shift: ``(K, N, 2)`` pivot displacement of every sample [m].
        steering: ``(K + 1, N)`` steering readings [rad].
        rows: ``(L + 1,)`` interval boundaries.

    Returns:
        ``(L, N, 2, 2)`` [m^2 / rad^2].
    """
    if rows.size == 2:
        return _turning_one(shift[rows[0]:rows[1]], steering[rows[0]:rows[1] + 1])
    count, n = rows.size - 1, steering.shape[1]
    # One slot per (interval, reading): a boundary reading is in two intervals.
    lengths = rows[1:] - rows[:-1] + 1
    interval = np.repeat(np.arange(count), lengths)
    reading = np.arange(lengths.sum()) - np.repeat(np.cumsum(lengths) - lengths - rows[:-1],
                                                   lengths)
    first, last = reading == rows[:-1][interval], reading == rows[1:][interval]
    weight = np.zeros((reading.size, n, 2))  # half of each of the interval's samples it bounds
    weight[~first] += 0.5 * shift[reading[~first] - 1]
    weight[~last] += 0.5 * shift[reading[~last]]
    # Runs, module by module (module-major order): a new one at each interval's first slot and
    # wherever the steering reading changes.
    values = steering[reading].T  # (N, slots)
    new_run = np.ones(values.shape, bool)
    new_run[:, 1:] = first[None, 1:] | (values[:, 1:] != values[:, :-1])
    run = np.cumsum(new_run.ravel()) - 1
    total = run[-1] + 1
    turned = np.stack([-np.bincount(run, weight[..., 1].T.ravel(), total),
                       np.bincount(run, weight[..., 0].T.ravel(), total)], -1)
    # each run's (J D)(J D)^T, summed per (module, interval)
    owner = (np.arange(n)[:, None] * count + interval[None, :]).ravel()[new_run.ravel()]
    per_run = (turned[:, :, None] * turned[:, None, :]).reshape(total, 4)
    out = np.stack([np.bincount(owner, per_run[:, j], n * count) for j in range(4)], -1)
    return out.reshape(n, count, 2, 2).swapaxes(0, 1)


def _turning_one(shift: FloatArray, steering: FloatArray) -> FloatArray:
    """:func:`_turning` of one interval, on Python floats (the online filter's case, a few
    samples, where numpy's call overhead costs more than the sums): the same sums in the same
    order. ``shift``: ``(K, N, 2)``, ``steering``: ``(K + 1, N)``; returns ``(1, N, 2, 2)``."""
    k = shift.shape[0]
    # each reading's weight: half of each of the (one or two) samples it bounds
    halves = 0.5 * shift
    weight = np.empty((k + 1,) + shift.shape[1:])
    weight[0], weight[k] = halves[0], halves[k - 1]
    weight[1:k] = halves[:-1] + halves[1:]
    out = []
    for values, xs, ys in zip(steering.T.tolist(), weight[..., 0].T.tolist(),
                              weight[..., 1].T.tolist(), strict=True):
        xx = xy = yy = 0.0  # sum over runs of (J D)(J D)^T, J D = (-Dy, Dx)
        dx, dy = xs[0], ys[0]  # D of the running run
        for j in range(1, k + 1):
            if values[j] != values[j - 1]:  # a new run
                xx, xy, yy, dx, dy = xx + dy * dy, xy + -dy * dx, yy + dx * dx, 0.0, 0.0
            dx, dy = dx + xs[j], dy + ys[j]
        xx, xy, yy = xx + dy * dy, xy + -dy * dx, yy + dx * dx
        out.append(((xx, xy), (xy, yy)))
    return np.array([out])


def log_measurements(
    geometry: CasterGeometry,
    readings: ArrayLike,
    boundaries: ArrayLike,
    steering_offset: float = 0.0,
) -> FloatArray:
    """:func:`~estimation.kinematics.module_increments` of every interval of a log.

    Returns:
        ``(L, N, 3)`` module increments ``(dx_P, dy_P, dPhi)`` [m, m, rad].
    """
    readings = np.asarray(readings, float)
    rows = np.asarray(boundaries, dtype=np.int64)
    return np.stack([module_increments(geometry, readings[a:b + 1], steering_offset)
                     for a, b in zip(rows[:-1], rows[1:], strict=True)])


def _outer(blocks: FloatArray) -> FloatArray:
    """``A A^T`` of every block in ``(..., r, c)``."""
    return blocks @ np.swapaxes(blocks, -1, -2)
