"""Encoder faults: the position-free check that finds them in a log, and the faults themselves.

Whatever the casters' positions, every module's own encoders tell the same yaw increment of the
object over an interval (:func:`~estimation.kinematics.module_increments`, docs/design.md sec. 3):
``dPhi_i = r (dtheta_L - dtheta_R) / (2 d) - dphi`` is the object's turn for every ``i``, with
the quantisation of the interval's two end readings as its only error
(:func:`~estimation.intervals.log_interval_noise`). A wheel that slips, jumps, spikes or freezes,
or a steering encoder that freezes while its link swivels, breaks that agreement at once, long
before it shows against the pose sensor: :func:`inconsistent_yaw` finds the modules that
disagree, by chi-square on the spread of the yaw increments and leave-one-out (the module whose
removal makes the others agree is the one at fault). Rows missing from a log (a gap in ``t``)
leave one long sample whose link angles are not known in between: :func:`gaps` finds them.

:func:`screen_log` applies both to a log cut into the filters' intervals; an estimator that
cannot leave a module out on its own (:attr:`~estimation.base.CasterEstimator.leaves_out_faults`)
is refused such a log by :func:`estimation.calibrate.calibrate`, naming the caster and the time.

:func:`inject_fault` writes the faults into a log, for the tests and ``active-caster bench
faults``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from estimation.base import GAP_FACTOR, NoiseModel
from estimation.intervals import (
    FUSION_INTERVAL,
    interval_boundaries,
    log_interval_noise,
    log_measurements,
)
from estimation.kinematics import CasterGeometry, FloatArray
from estimation.logio import CalibrationLog

INCONSISTENT = "inconsistent with the other casters"
MISSING_ROWS = "missing rows"
NOT_FOLLOWED = "the object did not move as they report"
FAULTS = ("step", "spike", "slip", "frozen", "missing-rows")
"""What :func:`inject_fault` can write into a log."""


@dataclass(frozen=True)
class EncoderFault:
    """A span of one caster's readings that the other casters (or the clock) contradict.

    Attributes:
        caster: index of the caster; -1 for every caster (missing rows).
        start, end: log times of the span [s].
        reason: :data:`INCONSISTENT` or :data:`MISSING_ROWS`.
        sigma: largest disagreement of its yaw increments with the others', in standard
            deviations (``nan`` for missing rows).
    """

    caster: int
    start: float
    end: float
    reason: str
    sigma: float = math.nan

    def describe(self) -> str:
        """One phrase for a message, e.g. ``caster 1 from t = 12.00 s to 15.00 s (...)``."""
        what = (f"the log has no rows from t = {self.start:.2f} s to {self.end:.2f} s"
                if self.reason == MISSING_ROWS else
                f"caster {self.caster}'s encoders disagree with the other casters from t = "
                f"{self.start:.2f} s to {self.end:.2f} s (yaw increments {self.sigma:.0f} std "
                f"off)")
        return what


def gaps(t: FloatArray) -> NDArray[np.bool_]:
    """``(T - 1,)`` bool: the samples longer than :data:`~estimation.base.GAP_FACTOR` times the
    median one."""
    steps = np.diff(np.asarray(t, float))
    return steps > GAP_FACTOR * np.median(steps)


def inconsistent_yaw(
    yaw: FloatArray, variance: FloatArray, gate_probability: float = 0.9999
) -> tuple[NDArray[np.bool_], FloatArray]:
    """Modules whose yaw increments disagree with the others', interval by interval.

    Per interval: if the weighted spread ``sum w_i (yaw_i - mean)^2`` (``w = 1 / variance``)
    exceeds the chi-square quantile at ``gate_probability`` with ``m - 1`` dof for ``m``
    modules, the module whose removal lowers it most is left out, and so on while the rest
    still disagree. When no two modules agree (two left that disagree), all are left out: the
    interval's turn is unknown.

    Args:
        yaw: ``(L, N)`` yaw increment of every interval told by every module [rad].
        variance: ``(L, N)`` its variance [rad^2].
        gate_probability: the gate (1.0 disables it).

    Returns:
        ``(rejected, sigma)``: ``(L, N)`` bool, and each module's disagreement with the mean
        of the modules kept (or of all, when none is) in standard deviations.
    """
    yaw, variance = np.asarray(yaw, float), np.asarray(variance, float)
    count, n = yaw.shape
    rejected = np.zeros((count, n), bool)
    weight = 1.0 / variance
    mean = np.sum(weight * yaw, axis=1) / np.sum(weight, axis=1)
    if n < 2 or gate_probability >= 1.0:
        return rejected, np.abs(yaw - mean[:, None]) * np.sqrt(weight)
    gates = {m: float(chi2.ppf(gate_probability, m - 1)) for m in range(2, n + 1)}
    spread = np.sum(weight * (yaw - mean[:, None]) ** 2, axis=1)
    for row in np.flatnonzero(spread > gates[n]):
        kept = np.ones(n, bool)
        while True:
            candidates = np.flatnonzero(kept)
            if candidates.size <= 2:
                kept[:] = False
                break
            trials = []
            for j in candidates:
                rest = kept.copy()
                rest[j] = False
                w, y = weight[row, rest], yaw[row, rest]
                m = np.sum(w * y) / np.sum(w)
                trials.append(float(np.sum(w * (y - m) ** 2)))
            best = int(np.argmin(trials))
            kept[candidates[best]] = False
            if trials[best] <= gates[candidates.size - 1]:
                break
        rejected[row] = ~kept
        if kept.any():
            mean[row] = np.sum(weight[row, kept] * yaw[row, kept]) / np.sum(weight[row, kept])
    return rejected, np.abs(yaw - mean[:, None]) * np.sqrt(weight)


def screen_log(
    log: CalibrationLog,
    geometry: CasterGeometry,
    noise: NoiseModel | None = None,
    fusion_interval: float = FUSION_INTERVAL,
) -> list[EncoderFault]:
    """The encoder faults of a log: modules whose yaw increments disagree with the others'
    (:func:`inconsistent_yaw`, over the filters' intervals) and gaps (:func:`gaps`), merged into
    spans per caster, in time order. A log of one caster has nothing to compare with: only its
    gaps are found.
    """
    noise = noise if noise is not None else NoiseModel()
    faults = [EncoderFault(-1, float(log.t[k]), float(log.t[k + 1]), MISSING_ROWS)
              for k in np.flatnonzero(gaps(log.t))]
    rejected, sigma, rows = screen_intervals(log, geometry, noise, fusion_interval)
    faults += merge_intervals(rejected, log.t[rows], sigma)
    return sorted(faults, key=lambda f: (f.start, f.caster))


def screen_intervals(
    log: CalibrationLog,
    geometry: CasterGeometry,
    noise: NoiseModel,
    fusion_interval: float = FUSION_INTERVAL,
) -> tuple[NDArray[np.bool_], FloatArray, NDArray[np.int64]]:
    """:func:`inconsistent_yaw` on the intervals of a log.

    Returns:
        ``(rejected, sigma, rows)``: ``(L, N)`` as :func:`inconsistent_yaw`, and the ``(L + 1,)``
        boundary rows (:func:`~estimation.intervals.interval_boundaries`).
    """
    rows = interval_boundaries(log.t, log.has_pose, fusion_interval)
    yaw = log_measurements(geometry, log.encoders, rows, noise.steering_offset)[..., 2]
    variance = log_interval_noise(geometry, log.encoders, np.diff(log.t), rows,
                                  noise).covariance[..., 2, 2]
    rejected, sigma = inconsistent_yaw(yaw, variance, noise.gate_probability)
    return rejected, sigma, rows


def merge_intervals(
    rejected: NDArray[np.bool_], times: FloatArray, sigma: FloatArray | None = None,
    reason: str = INCONSISTENT,
) -> list[EncoderFault]:
    """Spans of consecutive rejected intervals per caster.

    Args:
        rejected: ``(L, N)`` bool per interval and caster.
        times: ``(L + 1,)`` times of the interval boundaries [s].
        sigma: ``(L, N)`` disagreement per interval, the largest of a span is kept.
        reason: the reason of every span.
    """
    out = []
    for caster in range(rejected.shape[1]):
        flags = np.concatenate([[False], rejected[:, caster], [False]]).astype(np.int8)
        starts = np.flatnonzero(np.diff(flags) == 1)
        ends = np.flatnonzero(np.diff(flags) == -1)
        for a, b in zip(starts, ends, strict=True):
            worst = math.nan if sigma is None else float(np.max(sigma[a:b, caster]))
            out.append(EncoderFault(caster, float(times[a]), float(times[b]), reason, worst))
    return out


def inject_fault(
    log: CalibrationLog,
    kind: str,
    *,
    caster: int = 0,
    joint: int = 0,
    start: float = 10.0,
    duration: float = 3.0,
    size: float = 100.0,
    slip: float = 0.5,
) -> CalibrationLog:
    """A copy of ``log`` with one encoder fault written into it.

    Args:
        log: the clean log.
        kind: one of :data:`FAULTS`:

            * ``step``: the reading of ``joint`` jumps by ``size`` at ``start`` and stays there
              (a counter that skipped, a bus glitch);
            * ``spike``: the one reading at ``start`` is off by ``size``;
            * ``slip``: from ``start`` for ``duration`` the reading advances ``slip`` times the
              wheel's rolling (a wheel skidding, 0.5: it turns half as fast as it rolls), and
              keeps the lost angle afterwards;
            * ``frozen``: the reading holds its value from ``start`` for ``duration``, then
              reports the true angle again;
            * ``missing-rows``: the rows from ``start`` for ``duration`` are left out (encoders
              and pose sensor alike).
        caster: the faulty caster.
        joint: 0 (``theta_L``), 1 (``theta_R``) or 2 (``phi``).
        start: when the fault begins [s, log time].
        duration: how long it lasts [s] (slip, frozen, missing rows).
        size: the jump [rad] (step, spike).
        slip: the reading's rate over the wheel's (slip).

    Returns:
        The faulty log.
    """
    if kind not in FAULTS:
        raise ValueError(f"kind must be one of {', '.join(FAULTS)}, got {kind!r}")
    if not 0 <= caster < log.n_casters or joint not in (0, 1, 2):
        raise ValueError(f"caster must lie in 0..{log.n_casters - 1} and joint in 0..2, got "
                         f"{caster}, {joint}")
    t, enc, pose = log.t, log.encoders.copy(), log.pose.copy()
    column = 3 * caster + joint
    during = (t >= start) & (t < start + duration)
    first = int(np.searchsorted(t, start))
    if kind == "step":
        enc[first:, column] += size
    elif kind == "spike":
        enc[first, column] += size
    elif kind == "slip":
        steps = np.diff(enc[:, column])
        steps[during[1:]] *= slip
        enc[1:, column] = enc[0, column] + np.cumsum(steps)
    elif kind == "frozen":
        enc[during, column] = enc[first, column]
    else:
        keep = ~during
        return CalibrationLog(t=t[keep], encoders=enc[keep], pose=pose[keep])
    return CalibrationLog(t=t.copy(), encoders=enc, pose=pose)
