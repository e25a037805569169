"""Calibrate a recorded run: replay a log through an estimator and judge the result.

The one home of log-level odometry (:func:`dead_reckon`, :func:`odometry_rmse`,
:func:`noise_floor`) and of the excitation verdict (:func:`excitation` and the Cramer-Rao bound
turned into advice): the paper's check of Figs. 10 and 11 (odometry with un-estimated vs
estimated parameters against the external sensor), and docs/design.md section 3's warning that
positions are only identifiable when the object turns.

The odometry check is judged fairly: the dead reckoning starts from the pose that best aligns it
with the whole sensor track (not from the first, noisy, sample), and it is reported beside the
noise floor, the RMSE a perfect dead reckoning would still show against this sensor.

:func:`calibrate_file` is the command line's whole pipeline: read, unwrap, check, compensate the
pose latency, calibrate, in one call.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar

from estimation.base import CasterEstimator, EncoderRejection, NoiseModel
from estimation.crlb import information_bound
from estimation.factory import DEFAULT_ESTIMATOR, estimator_names, make_estimator
from estimation.faults import gaps, screen_log
from estimation.kinematics import (
    CasterGeometry,
    FloatArray,
    encoder_rates,
    inverse_jacobian,
    module_headings,
    rotation,
    wrap_angle,
)
from estimation.latency import check_latency, resolve_latency
from estimation.logio import (
    MIN_SENSOR_ROWS,
    CalibrationLog,
    check_log,
    read_geometry,
    read_log,
    unwrap_angles,
)
from estimation.plausibility import check_plausible, far_from_nominal

MIN_EXCITATION = 0.5  # [rad]
"""Accumulated turning below which the positions are flagged as not identifiable.

The joint rates depend on ``(a_i, b_i)`` only through ``w (a_i, b_i)`` (docs/design.md sec. 3), so
a position error ``e`` displaces the dead-reckoned track by about ``e * integral |w| dt``. At
0.5 rad, a 2 cm placement error moves the track by 1 cm, twice the default 5 mm pose-sensor noise:
below that the external sensor cannot tell the positions from the prior.
"""

ACCURACY = 0.002  # [m]
"""Default accuracy asked of a log: the largest standard deviation of a coordinate that the
Cramer-Rao bound of the log's motion may leave. A log that cannot reach it is poorly excited,
and the report says how much turning would."""

EXCITATION_WINDOW = 0.5  # [s]
"""Yaw increments are summed over windows this long before taking ``|.|``: encoder quantisation
then adds a bounded error per window instead of ``|noise|`` per row (which would make a pure
translation look like turning)."""

POORLY_EXCITED = "poorly excited: positions not identifiable, the object must turn"

HISTORY_SAMPLES = 200
"""Default number of estimate snapshots kept over a log (see ``history_every``)."""

OFFLINE_SNAPSHOTS = 6
"""Default snapshots of an offline estimator (``online = False``, each query solves the data so
far): at 1/32, 1/16, ..., 1/2 and all of the log, about twice the cost of the final solve."""

REJECTED_POSE_WARNING = 0.1
"""Share of the pose samples rejected above which the result warns about the sensor."""


@dataclass(frozen=True)
class EstimateHistory:
    """Snapshots of the estimate while the log was replayed.

    Attributes:
        t: ``(H,)`` log time of each snapshot [s].
        positions: ``(H, N, 2)`` estimated positions [m].
        std: ``(H, N, 2)`` their standard deviations [m].
    """

    t: FloatArray
    positions: FloatArray
    std: FloatArray


@dataclass(frozen=True)
class CalibrationResult:
    """What :func:`calibrate` found, and how far to trust it.

    Attributes:
        estimator: name of the estimator used.
        nominal: ``(N, 2)`` nominal positions ``(a_i*, b_i*)`` [m].
        positions: ``(N, 2)`` estimated positions ``(a_i, b_i)`` [m].
        position_std: ``(N, 2)`` their standard deviations [m].
        delta: ``(N, 2)`` the paper's scale factors ``a_i / a_i*``, ``b_i / b_i*`` (eqs. (5), (6));
            NaN where the nominal coordinate is 0.
        odometry_rmse_nominal: RMS distance between odometry with the nominal positions and the
            sensor, over the sensor rows used [m] (the paper's Fig. 10; start fitted).
        odometry_rmse_estimated: the same with the estimated positions [m] (Fig. 11).
        odometry_floor: what a perfect dead reckoning would still show against this sensor [m]
            (:func:`noise_floor`).
        excitation: accumulated turning ``integral |w| dt`` seen by the encoders [rad].
        position_bound: ``(N, 2)`` Cramer-Rao bound of the log's motion on each coordinate's
            standard deviation, prior included [m] (NaN when it could not be computed).
        turning_needed: turning like this log's that would bring the bound to ``accuracy``
            [rad] (``inf`` when the log does not turn at all).
        accuracy: the accuracy asked [m] (:data:`ACCURACY`).
        history: estimate snapshots over time.
        track_nominal: ``(T, 3)`` dead-reckoned pose with the nominal positions.
        track_estimated: ``(T, 3)`` dead-reckoned pose with the estimated positions.
        rejected_poses: pose samples refused by the estimator's outlier gate.
        rejected_pose_times: their log times [s].
        rejected_encoders: the encoder spans the estimator left out, per caster, in log time.
        missing_rows: ``(start, end)`` log times of the gaps in the log [s].
        unwrapped: wraps undone per log column (:func:`~estimation.logio.unwrap_angles`).
        pose_latency: the pose latency compensated [s].
        pose_latency_std: its standard deviation when estimated from the log [s], else None.
        duration: length of the log [s].
        pose_samples: pose samples in the log.
        warnings: one line per reason to distrust the result.
    """

    estimator: str
    nominal: FloatArray
    positions: FloatArray
    position_std: FloatArray
    delta: FloatArray
    odometry_rmse_nominal: float
    odometry_rmse_estimated: float
    odometry_floor: float
    excitation: float
    position_bound: FloatArray
    turning_needed: float
    accuracy: float
    history: EstimateHistory
    track_nominal: FloatArray
    track_estimated: FloatArray
    rejected_poses: int
    rejected_pose_times: tuple[float, ...]
    rejected_encoders: tuple[EncoderRejection, ...]
    missing_rows: tuple[tuple[float, float], ...]
    duration: float
    pose_samples: int
    warnings: tuple[str, ...]
    unwrapped: dict[str, int] = field(default_factory=dict)
    pose_latency: float = 0.0
    pose_latency_std: float | None = None

    @property
    def well_excited(self) -> bool:
        """Whether the log turned enough to identify the positions: at least
        :data:`MIN_EXCITATION`, and a Cramer-Rao bound within :attr:`accuracy`."""
        bound = float(np.nanmax(self.position_bound)) if np.any(
            np.isfinite(self.position_bound)) else math.inf
        return self.excitation >= MIN_EXCITATION and bound <= self.accuracy

    def to_json(self) -> dict[str, object]:
        """The result as a JSON-ready dict; non-finite numbers become ``None``.

        Keys, in order: ``estimator``, ``positions``, ``position_std``, ``delta``,
        ``odometry_rmse`` (``nominal``, ``estimated``, ``noise_floor``), ``excitation``, then
        ``well_excited``, ``position_bound``, ``turning_needed``, ``accuracy``, ``rejected``
        (``encoders``: caster, start, end, reason; ``poses``: times), ``rejected_poses`` (their
        count), ``missing_rows``, ``unwrapped`` (column: wraps), ``pose_latency``,
        ``pose_latency_std``, ``warnings``, ``nominal``.
        """
        return {
            "estimator": self.estimator,
            "positions": _jsonable(self.positions),
            "position_std": _jsonable(self.position_std),
            "delta": _jsonable(self.delta),
            "odometry_rmse": {
                "nominal": _jsonable(self.odometry_rmse_nominal),
                "estimated": _jsonable(self.odometry_rmse_estimated),
                "noise_floor": _jsonable(self.odometry_floor),
            },
            "excitation": _jsonable(self.excitation),
            "well_excited": self.well_excited,
            "position_bound": _jsonable(self.position_bound),
            "turning_needed": _jsonable(self.turning_needed),
            "accuracy": self.accuracy,
            "rejected": {
                "encoders": [{"caster": r.caster, "start": r.start, "end": r.end,
                              "reason": r.reason} for r in self.rejected_encoders],
                "poses": list(self.rejected_pose_times),
            },
            "rejected_poses": self.rejected_poses,
            "missing_rows": [list(span) for span in self.missing_rows],
            "unwrapped": dict(self.unwrapped),
            "pose_latency": self.pose_latency,
            "pose_latency_std": self.pose_latency_std,
            "warnings": list(self.warnings),
            "nominal": _jsonable(self.nominal),
        }

    def report(self, source: str | os.PathLike[str]) -> str:
        """The human-readable report: an aligned table per caster, the odometry check beside
        the sensor's floor, the excitation verdict and advice, and what was left out.

        Args:
            source: the log the result came from (named in the title).
        """
        header = ["caster", "nominal a [m]", "nominal b [m]", "estimated a [m]",
                  "estimated b [m]", "delta a", "delta b"]
        rows = []
        for i, (nom, pos, std, delta) in enumerate(zip(self.nominal, self.positions,
                                                        self.position_std, self.delta,
                                                        strict=True)):
            rows.append([str(i), *(f"{v:.4f}" for v in nom),
                         *(f"{p:.4f} +- {s * 1000:.2f} mm" for p, s in zip(pos, std, strict=True)),
                         *("-" if math.isnan(d) else f"{d:.4f}" for d in delta)])
        widths = [max(len(line[j]) for line in [header, *rows]) for j in range(len(header))]
        table = ["  ".join(cell.rjust(w) for cell, w in zip(line, widths, strict=True))
                 for line in [header, *rows]]
        bound = np.nanmax(self.position_bound) if np.any(np.isfinite(self.position_bound)) \
            else math.nan
        verdict = "well excited" if self.well_excited else "poorly excited"
        lines = [
            f"calibration of {source} with the {self.estimator} estimator "
            f"({self.nominal.shape[0]} casters, {self.duration:.1f} s, {self.pose_samples} pose "
            "samples)",
            "",
            *table,
            "",
            "odometry RMSE against the pose sensor (start fitted to its track): nominal "
            f"{_millimetres(self.odometry_rmse_nominal)}, estimated "
            f"{_millimetres(self.odometry_rmse_estimated)}; the sensor's noise floor "
            f"{_millimetres(self.odometry_floor)}",
            f"excitation: {self.excitation:.2f} rad of turning (at least {MIN_EXCITATION} rad "
            f"needed), positions bound to {_millimetres(bound, 2)} at best (Cramer-Rao): "
            f"{verdict}",
        ]
        if self.pose_latency_std is not None:
            lines.append(f"pose latency: {1e3 * self.pose_latency:.1f} +- "
                         f"{1e3 * self.pose_latency_std:.1f} ms, estimated from the log's headings")
        elif self.pose_latency:
            lines.append(f"pose latency: {1e3 * self.pose_latency:g} ms, as given")
        if self.unwrapped:
            lines.append("wrapped angles unwrapped: " + ", ".join(
                f"{name} ({count}x)" for name, count in self.unwrapped.items()))
        for start, end in self.missing_rows:
            lines.append(f"rows missing from t = {start:.2f} s to {end:.2f} s")
        for r in self.rejected_encoders:
            lines.append(f"left out: caster {r.caster}'s encoders from t = {r.start:.2f} s to "
                         f"{r.end:.2f} s ({r.reason})")
        if self.rejected_poses:
            times = ", ".join(f"{t:.2f}" for t in self.rejected_pose_times[:8])
            more = ", ..." if self.rejected_poses > 8 else ""
            lines.append(f"pose samples rejected as outliers: {self.rejected_poses} (t = "
                         f"{times}{more} s)")
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def calibrate(
    log: CalibrationLog,
    geometry: CasterGeometry,
    nominal: ArrayLike,
    estimator: str | CasterEstimator = DEFAULT_ESTIMATOR,
    noise: NoiseModel | None = None,
    history_every: float | None = None,
    *,
    accuracy: float = ACCURACY,
    check: bool = True,
) -> CalibrationResult:
    """Replay a log through an estimator and evaluate the positions it finds.

    Per row ``k``: ``predict(encoders_k, dt_k)`` then ``update(pose_k or None)``; the estimator
    initialises its pose from the first sensor sample.

    Args:
        log: the recorded run (checked with :func:`estimation.logio.check_log`).
        geometry: caster dimensions.
        nominal: ``(N, 2)`` nominal positions [m], the estimator's prior.
        estimator: a name from :func:`estimation.estimator_names`, or a fresh estimator
            instance (built for this ``geometry`` and ``nominal``).
        noise: sensor assumptions (defaults of :class:`NoiseModel`); the estimator's when an
            instance is given.
        history_every: time between estimate snapshots [s]; ``None`` keeps about
            :data:`HISTORY_SAMPLES` over the log, or :data:`OFFLINE_SNAPSHOTS` at doubling
            times for an offline estimator.
        accuracy: the accuracy the excitation verdict asks for [m] (:data:`ACCURACY`).
        check: refuse a log that cannot be what the geometry says
            (:func:`estimation.plausibility.check_plausible`), and warn of casters far from
            their nominal positions (:func:`estimation.plausibility.far_from_nominal`).

    Returns:
        The positions, their uncertainty, the odometry check and the excitation verdict.

    Raises:
        ValueError: bad arguments; an implausible log
            (:class:`~estimation.plausibility.ImplausibleLog`); encoder faults given to an
            estimator that cannot leave them out
            (:attr:`~estimation.base.CasterEstimator.leaves_out_faults`), naming the caster
            and the time.
    """
    check_log(log)
    nominal = np.array(nominal, dtype=float)
    if nominal.ndim != 2 or nominal.shape != (log.n_casters, 2):
        raise ValueError(f"nominal must have shape ({log.n_casters}, 2) to match the log's "
                         f"{log.n_casters} casters, got {nominal.shape}")
    if history_every is not None and not (math.isfinite(history_every) and history_every >= 0):
        raise ValueError(f"history_every must be a non-negative number of seconds, got "
                         f"{history_every!r}")
    if not (math.isfinite(accuracy) and accuracy > 0):
        raise ValueError(f"accuracy must be a positive length [m], got {accuracy!r}")
    est = (estimator if isinstance(estimator, CasterEstimator)
           else make_estimator(estimator, geometry, nominal, noise=noise))
    noise = est.noise
    if est.n_casters != log.n_casters:
        raise ValueError(f"the estimator has {est.n_casters} casters, the log {log.n_casters}")
    layout = far_from_nominal(check_plausible(log, geometry, nominal, noise), nominal,
                              noise) if check else []
    if not est.leaves_out_faults:
        _refuse_faults(log, geometry, noise, est.name)
    history = _replay(est, log, _snapshot_rows(log, est.online, history_every))
    positions, std = est.positions.copy(), est.position_std.copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        delta = np.where(nominal != 0, positions / np.where(nominal != 0, nominal, 1.0), np.nan)
    t0 = float(log.t[0])
    rejected_encoders = tuple(r._replace(start=r.start + t0, end=r.end + t0)
                              for r in est.rejected_encoders)
    rejected_times = tuple(t0 + t for t in est.rejected_pose_times)
    left_out = left_out_samples(log, rejected_encoders)
    rows = _sensor_rows(log, rejected_times)
    track_nominal = dead_reckon(log, geometry, nominal, noise, left_out=left_out, rows=rows)
    track_estimated = dead_reckon(log, geometry, positions, noise, left_out=left_out, rows=rows)
    turning = excitation(log, geometry)
    bound, needed = _excitation_advice(log, geometry, positions, track_estimated, rows, noise,
                                       accuracy, turning)
    missing = tuple((float(log.t[k]), float(log.t[k + 1])) for k in np.flatnonzero(gaps(log.t)))
    result = CalibrationResult(
        estimator=est.name,
        nominal=nominal,
        positions=positions,
        position_std=std,
        delta=delta,
        odometry_rmse_nominal=_track_rmse(log, track_nominal, rows),
        odometry_rmse_estimated=_track_rmse(log, track_estimated, rows),
        odometry_floor=noise_floor(log, track_estimated, rows),
        excitation=turning,
        position_bound=bound,
        turning_needed=needed,
        accuracy=float(accuracy),
        history=history,
        track_nominal=track_nominal,
        track_estimated=track_estimated,
        rejected_poses=int(est.rejected),
        rejected_pose_times=rejected_times,
        rejected_encoders=rejected_encoders,
        missing_rows=missing,
        duration=log.duration,
        pose_samples=int(log.has_pose.sum()),
        warnings=(),
    )
    return replace(result, warnings=(*layout, *_warnings(result)))


def calibrate_file(
    log_path: str | os.PathLike[str],
    geometry_path: str | os.PathLike[str],
    *,
    estimator: str = DEFAULT_ESTIMATOR,
    pose_latency: float | None = 0.0,
    angle_unit: str = "rad",
    counts_per_rev: float | None = None,
    wrap_range: float | None = None,
    accuracy: float = ACCURACY,
) -> tuple[CalibrationResult, CalibrationLog]:
    """Calibrate a log file: read the geometry and the log (in its units), unwrap its wrapped
    angles, compensate the pose latency (given, or ``None`` to estimate it from the log), check
    it and calibrate, with numpy's warnings kept from the user (what they would warn of is
    checked, and a result that is not finite is an error).

    Args:
        log_path: the log (CSV).
        geometry_path: the geometry (TOML).
        estimator: a name from :func:`estimation.estimator_names`.
        pose_latency: age of each pose sample when logged [s]; ``None``: estimate it
            (:func:`estimation.latency.resolve_latency`).
        angle_unit, counts_per_rev: how the log's angles are written
            (:func:`estimation.logio.read_log`); ``counts_per_rev`` also sets the encoders'
            resolution in the noise model.
        wrap_range: a period the joint readings wrap over besides one turn, in the log's joint
            unit (counts with ``counts_per_rev``, else ``angle_unit``).
        accuracy: the accuracy the excitation verdict asks for [m].

    Returns:
        The result (with the unwrapping and the latency recorded) and the log it was computed
        from (angles in radians, samples at their capture times).

    Raises:
        ValueError: one line naming what is wrong (:class:`estimation.logio.LogFormatError`,
            :class:`estimation.plausibility.ImplausibleLog`, ...).
    """
    if estimator not in estimator_names():
        raise ValueError(f"estimator must be one of {', '.join(estimator_names())}, got "
                         f"{estimator!r}")
    if pose_latency is not None:
        check_latency(pose_latency)
    noise = NoiseModel() if counts_per_rev is None else NoiseModel(
        counts_per_rev=max(1, round(counts_per_rev)))
    geometry, nominal = read_geometry(geometry_path)
    log = read_log(log_path, n_casters=nominal.shape[0], angle_unit=angle_unit,
                   counts_per_rev=counts_per_rev)
    if wrap_range is not None:
        unit = (2 * math.pi / counts_per_rev if counts_per_rev is not None
                else math.pi / 180 if angle_unit == "deg" else 1.0)
        wrap_range = wrap_range * unit
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        log, unwrapped = unwrap_angles(log, wrap_range)
        latency, latency_std = ((pose_latency, None) if pose_latency is not None
                                else resolve_latency(log, geometry))
        log, dropped = at_capture_times(log, latency)
        if log.has_pose.sum() < MIN_SENSOR_ROWS:
            raise ValueError(f"a pose latency of {latency:g} s puts {dropped} of the "
                             f"{dropped + int(log.has_pose.sum())} pose samples before the first "
                             f"encoder row: at least {MIN_SENSOR_ROWS} must remain")
        result = calibrate(log, geometry, nominal, estimator=estimator, noise=noise,
                           accuracy=accuracy)
    for name, value in (("positions", result.positions), ("position std", result.position_std)):
        if not np.all(np.isfinite(value)):
            raise ValueError(f"the {estimator} estimator's {name} are not finite on {log_path}: "
                             "its numbers are beyond what the model can use")
    notes = result.warnings
    if dropped:
        notes += (f"{dropped} pose sample(s) captured before the first encoder row (pose "
                  f"latency {1e3 * latency:.1f} ms) left out",)
    return replace(result, unwrapped=unwrapped, pose_latency=float(latency),
                   pose_latency_std=latency_std, warnings=notes), log


def left_out_samples(log: CalibrationLog, rejected: tuple[EncoderRejection, ...] | list
                     ) -> NDArray[np.bool_]:
    """``(T - 1, N)`` bool: the samples (row ``k`` to ``k + 1``) of each caster inside a span
    left out (log times)."""
    mask = np.zeros((log.t.size - 1, log.n_casters), bool)
    start_t, end_t = log.t[:-1], log.t[1:]
    for r in rejected:
        mask[(start_t >= r.start - 1e-9) & (end_t <= r.end + 1e-9), r.caster] = True
    return mask


def dead_reckon(
    log: CalibrationLog,
    geometry: CasterGeometry,
    positions: ArrayLike,
    noise: NoiseModel | None = None,
    *,
    start: ArrayLike | None = None,
    left_out: NDArray[np.bool_] | None = None,
    rows: NDArray[np.int64] | None = None,
) -> FloatArray:
    """Odometry over a log, believing the casters at ``positions``, placed where it best fits
    the sensor track.

    Each sample's twist is the least-squares fit of eq. (1) to the encoder rates (as
    :func:`estimation.kinematics.twist_from_joint_rates`, leaving out the casters ``left_out``
    in that sample), integrated with eq. (4) (midpoint heading). The track is then placed by
    the rigid motion that best aligns it with the sensor samples of ``rows`` (positions and
    headings, weighted by the sensor's noise), or so that it passes through ``start`` at the
    first of them. A log with gaps (:func:`estimation.faults.gaps`) is dead-reckoned and placed
    segment by segment: nothing is known of the motion across a gap.

    Args:
        log: the recorded run.
        geometry: caster dimensions.
        positions: ``(N, 2)`` caster positions [m].
        noise: encoder and sensor description (defaults of :class:`NoiseModel`).
        start: ``(3,)`` pose at the first sensor row of ``rows`` instead of the fitted one.
        left_out: ``(T - 1, N)`` bool, casters to leave out of each sample's twist
            (:func:`left_out_samples`).
        rows: the sensor rows to align with (all rows holding a sample by default).

    Returns:
        ``(T, 3)`` world pose ``(x, y, Phi)`` [m, m, rad], heading continuous; NaN in segments
        without a sensor row.
    """
    noise = noise if noise is not None else NoiseModel()
    positions = np.asarray(positions, dtype=float)
    rows = np.flatnonzero(log.has_pose) if rows is None else np.asarray(rows, dtype=np.int64)
    if rows.size == 0:
        raise ValueError("the log has no sensor rows to place the odometry with")
    relative = _relative_track(log, geometry, positions, noise.steering_offset, left_out)
    track = np.full((log.t.size, 3), np.nan)
    cuts = np.concatenate([[0], np.flatnonzero(gaps(log.t)) + 1, [log.t.size]])
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        inside = rows[(rows >= a) & (rows < b)]
        if inside.size == 0:
            continue
        segment = relative[a:b].copy()
        origin = segment[0].copy()  # re-expressed from the segment's start
        segment[:, :2] = (segment[:, :2] - origin[:2]) @ rotation(origin[2])
        segment[:, 2] -= origin[2]
        if start is not None and a == 0:
            angle, shift = _through(segment[inside[0] - a], np.asarray(start, float))
        else:
            angle, shift = _alignment(segment[inside - a], log.pose[inside], noise)
        track[a:b, :2] = segment[:, :2] @ rotation(angle).T + shift
        track[a:b, 2] = segment[:, 2] + angle
    return track


def odometry_rmse(
    log: CalibrationLog,
    geometry: CasterGeometry,
    positions: ArrayLike,
    noise: NoiseModel | None = None,
) -> float:
    """RMS distance [m] between :func:`dead_reckon` (start fitted) and the sensor positions over
    the sensor rows."""
    rows = np.flatnonzero(log.has_pose)
    return _track_rmse(log, dead_reckon(log, geometry, positions, noise, rows=rows), rows)


def noise_floor(log: CalibrationLog, track: FloatArray, rows: NDArray[np.int64] | None = None
                ) -> float:
    """The odometry RMSE a perfect dead reckoning would still show against this sensor [m].

    The sensor's noise is measured from the log itself: between consecutive sensor samples the
    dead reckoning ``track`` moves with errors far below the sensor's (a tenth of a second of
    encoder increments), so their differences against the sensor's are the sensor's noise, twice.
    With ``sigma`` per axis (a robust spread, outliers aside) and ``M`` samples, a perfect track
    placed by a fitted rigid motion (3 of the ``2M`` coordinates) leaves an RMS distance of
    ``sigma sqrt((2M - 3) / M)``. A sensor whose noise is correlated from sample to sample
    (filtered tracking) shows a lower floor than its real one.

    Args:
        log: the recorded run.
        track: ``(T, 3)`` a dead reckoning of it (:func:`dead_reckon`).
        rows: the sensor rows to use (all by default).

    Returns:
        The floor [m]; NaN with fewer than 3 consecutive pairs.
    """
    rows = np.flatnonzero(log.has_pose) if rows is None else np.asarray(rows, dtype=np.int64)
    finite = rows[np.all(np.isfinite(track[rows]), axis=1)]
    if finite.size < 4:
        return math.nan
    pairs = np.flatnonzero(np.diff(log.t[finite]) <= 2.0 * np.median(np.diff(log.t[finite])))
    if pairs.size < 3:
        return math.nan
    first, second = finite[pairs], finite[pairs + 1]
    difference = ((log.pose[second, :2] - log.pose[first, :2])
                  - (track[second, :2] - track[first, :2]))
    sigma = 1.4826 * float(np.median(np.abs(difference))) / math.sqrt(2.0)
    m = finite.size
    return sigma * math.sqrt(max(2 * m - 3, 1) / m)


def at_capture_times(log: CalibrationLog, latency: float) -> tuple[CalibrationLog, int]:
    """The log with every pose sample moved back to the instant it was captured.

    A pose sensor's sample reaches the log ``latency`` seconds after its capture, in a later row
    than the motion it shows. Each sample is put at ``t - latency``: in the row at that time, or
    in a new row there whose encoder readings are interpolated linearly between the two around
    it (steering angles along the shorter arc). Offline, every sample is then fused at its own
    time by any estimator, and the odometry check compares like with like. (Online, where the
    next rows are not known yet, :class:`estimation.latency.DelayedPose` does the same.)

    Args:
        log: the recorded run.
        latency: age of every pose sample when it was logged [s], finite and >= 0.

    Returns:
        The new log, and how many samples were left out because they were captured before the
        first row.

    Raises:
        ValueError: no sample would remain.
    """
    if check_latency(latency) == 0:
        return log, 0
    eps = 1e-9  # [s]
    t = log.t
    rows = np.flatnonzero(log.has_pose)
    captured = t[rows] - latency
    keep = captured >= t[0] - eps
    dropped = int(np.count_nonzero(~keep))
    if not keep.any():
        raise ValueError(f"a pose latency of {latency:g} s puts every pose sample before the "
                         f"first encoder row (the log spans {log.duration:.4g} s)")
    rows, captured = rows[keep], captured[keep]
    at = np.clip(np.searchsorted(t, captured - eps), 0, t.size - 1)  # first row at or after
    on_row = np.abs(t[at] - captured) <= eps
    new_t = captured[~on_row]
    after = np.searchsorted(t, new_t)  # t[after - 1] < new_t < t[after]
    fraction = (new_t - t[after - 1]) / (t[after] - t[after - 1])
    start, step = log.encoders[after - 1], log.encoders[after] - log.encoders[after - 1]
    step[:, 2::3] = wrap_angle(step[:, 2::3])
    inserted = start + fraction[:, None] * step
    inserted[:, 2::3] = wrap_angle(inserted[:, 2::3])
    t_all = np.concatenate([t, new_t])
    pose = np.full((t_all.size, 3), np.nan)
    target = at.copy()
    target[~on_row] = t.size + np.arange(new_t.size)
    pose[target] = log.pose[rows]
    order = np.argsort(t_all, kind="stable")
    shifted = CalibrationLog(t=t_all[order], encoders=np.vstack([log.encoders, inserted])[order],
                             pose=pose[order])
    return shifted, dropped


def excitation(log: CalibrationLog, geometry: CasterGeometry) -> float:
    """Accumulated turning ``integral |w| dt`` [rad] told by the encoders alone.

    ``w`` of each interval is the median over the modules of their own yaw rates
    (:func:`estimation.kinematics.module_headings`, docs/design.md sec. 3), so one slipping module
    does not fake or hide a turn; yaw increments are summed over :data:`EXCITATION_WINDOW` before
    ``|.|`` so that encoder quantisation does not accumulate.
    """
    heading = module_headings(geometry, log.encoders)
    window = np.floor((log.t - log.t[0]) / EXCITATION_WINDOW)
    edges = np.flatnonzero(np.diff(window)) + 1
    edges = np.unique(np.concatenate([[0], edges, [log.t.shape[0] - 1]]))
    turns = np.median(np.diff(heading[edges], axis=0), axis=1)
    return float(np.abs(turns).sum())


def plot(result: CalibrationResult, log: CalibrationLog, path: str | os.PathLike[str],
         format: str | None = None) -> None:
    """Figure of a calibration: estimates over time and the odometry check of Figs. 10 / 11.

    Top: ``a_i`` and ``b_i`` over time, relative to nominal [mm], with +-std bands. Bottom: the
    sensor track against odometry with the nominal positions (left, Fig. 10) and with the
    estimated ones (right, Fig. 11), each titled with its RMSE and the sensor's noise floor.

    Args:
        result: from :func:`calibrate`.
        log: the log it was computed from.
        path: output image file.
        format: image format (``png``, ``pdf``, ``svg``...); ``None`` takes it from ``path``.
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 9), layout="constrained")
    axes = fig.subplots(2, 2)
    hist = result.history
    colors = [f"C{i % 10}" for i in range(result.nominal.shape[0])]
    offsets = (hist.positions - result.nominal) * 1000  # [mm]
    for j, name in enumerate("ab"):
        ax = axes[0, j]
        for i, color in enumerate(colors):
            mean, std = offsets[:, i, j], hist.std[:, i, j] * 1000
            ax.fill_between(hist.t, mean - std, mean + std, color=color, alpha=0.25, linewidth=0)
            ax.plot(hist.t, mean, color=color, label=f"caster {i}")
        ax.axhline(0.0, color="k", linestyle="--", linewidth=0.8, label="nominal")
        # Frame the estimates, not the wide prior bands of the first seconds.
        low, high = min(offsets[..., j].min(), 0.0), max(offsets[..., j].max(), 0.0)
        pad = max(0.3 * (high - low), 2.0)
        ax.set(xlabel="t [s]", ylabel=f"{name}_i - {name}_i* [mm]", ylim=(low - pad, high + pad),
               title=f"estimated {name}_i - nominal, +- std ({result.estimator})")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize="small")
    sensor = log.pose[log.has_pose]
    tracks = [("nominal positions (Fig. 10)", result.track_nominal, result.odometry_rmse_nominal),
              ("estimated positions (Fig. 11)", result.track_estimated,
               result.odometry_rmse_estimated)]
    floor = _millimetres(result.odometry_floor)
    for ax, (label, track, rmse) in zip(axes[1], tracks, strict=True):
        ax.plot(sensor[:, 0], sensor[:, 1], ".", color="0.5", markersize=3, label="pose sensor")
        ax.plot(track[:, 0], track[:, 1], color="C3", label="odometry (start fitted)")
        ax.plot(*sensor[0, :2], "k^", label="first sample")
        ax.set(xlabel="x [m]", ylabel="y [m]", aspect="equal",
               title=f"odometry with {label}:\nRMSE {_millimetres(rmse)}, sensor floor {floor}")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    verdict = "well excited" if result.well_excited else POORLY_EXCITED
    fig.suptitle(f"calibration: {result.excitation:.2f} rad of turning, {verdict}")
    fig.savefig(path, format=format, dpi=100)


def _snapshot_rows(log: CalibrationLog, online: bool, every: float | None) -> NDArray[np.bool_]:
    """``(T,)`` bool: the rows after which the estimate is recorded. From the first sensor row
    on, one row per ``every`` seconds (default: :data:`HISTORY_SAMPLES` over the log; for an
    offline estimator :data:`OFFLINE_SNAPSHOTS` at doubling times), and always the last row."""
    t = log.t
    first = int(np.flatnonzero(log.has_pose)[0])
    if every is None and not online:
        span = t[-1] - t[first]
        targets = t[first] + span * 2.0 ** -np.arange(OFFLINE_SNAPSHOTS - 1, -1, -1.0)
        rows = np.searchsorted(t, targets - 1e-9 * span)
    else:
        step = log.duration / HISTORY_SAMPLES if every is None else every
        rows, next_t = [], -math.inf
        for k in range(first, t.shape[0]):
            if t[k] >= next_t:
                rows.append(k)
                next_t = t[k] + step
    mask = np.zeros(t.shape[0], dtype=bool)
    mask[rows] = True
    mask[-1] = True
    return mask


def _replay(
    est: CasterEstimator, log: CalibrationLog, snapshot: NDArray[np.bool_]
) -> EstimateHistory:
    """Feed the log to ``est`` row by row, recording the estimate after the ``snapshot`` rows.

    An offline estimator solves the log so far at each snapshot; a prefix it cannot solve (say,
    too few pose samples left after outlier rejection) only leaves a gap in the history. The
    answer at the last row is never skipped.
    """
    has_pose = log.has_pose
    first_dt = float(log.t[1] - log.t[0])
    last = log.t.shape[0] - 1
    snap_t, snap_pos, snap_std = [], [], []
    for k in range(log.t.shape[0]):
        est.predict(log.encoders[k], float(log.t[k] - log.t[k - 1]) if k else first_dt)
        est.update(log.pose[k] if has_pose[k] else None)
        if k == last:
            est.finish()
        if not snapshot[k]:
            continue
        try:
            positions, std = est.positions.copy(), est.position_std.copy()
        except ValueError:
            if est.online or k == last:
                raise
            continue
        snap_t.append(float(log.t[k]))
        snap_pos.append(positions)
        snap_std.append(std)
    return EstimateHistory(t=np.array(snap_t), positions=np.array(snap_pos),
                           std=np.array(snap_std))




def _warnings(result: CalibrationResult) -> tuple[str, ...]:
    """One line per reason to distrust a result."""
    out = []
    bound = (float(np.nanmax(result.position_bound)) if np.any(np.isfinite(result.position_bound))
             else math.nan)
    if result.excitation < MIN_EXCITATION or not math.isfinite(result.turning_needed):
        advice = (f"; about {result.turning_needed:.3g} rad of turning like this log's would pin "
                  f"them to {_millimetres(result.accuracy, 2)}"
                  if math.isfinite(result.turning_needed) else "")
        out.append(f"{POORLY_EXCITED} ({result.excitation:.2f} rad of turning, at least "
                   f"{MIN_EXCITATION} rad needed; the log pins the positions to "
                   f"{_millimetres(bound, 2)} at best{advice})")
    elif not result.well_excited:
        out.append(f"poorly excited for {_millimetres(result.accuracy, 2)}: the log's "
                   f"{result.excitation:.2f} rad of turning pins the positions to "
                   f"{_millimetres(bound, 2)} at best (Cramer-Rao); about "
                   f"{result.turning_needed:.3g} rad of turning like this log's would pin them to "
                   f"{_millimetres(result.accuracy, 2)}")
    if result.rejected_poses > REJECTED_POSE_WARNING * result.pose_samples:
        out.append(f"{result.rejected_poses} of {result.pose_samples} pose samples rejected as "
                   "outliers: check the sensor and the noise model")
    casters = sorted({r.caster for r in result.rejected_encoders})
    if casters:
        spans = sum(r.end - r.start for r in result.rejected_encoders)
        out.append(f"encoders left out on caster {', '.join(map(str, casters))} "
                   f"({spans:.2f} s in all): check the wheels and the encoders")
    return tuple(out)


def _refuse_faults(log: CalibrationLog, geometry: CasterGeometry, noise: NoiseModel,
                   name: str) -> None:
    """A log with encoder faults cannot go to an estimator that would use them."""
    faults = screen_log(log, geometry, noise)
    if faults:
        others = [n for n in estimator_names() if n != name]
        more = f" (and {len(faults) - 1} more)" if len(faults) > 1 else ""
        raise ValueError(f"{faults[0].describe()}{more}: the {name} estimator cannot leave "
                         f"faulty encoder readings out; calibrate with {', '.join(others)}, or "
                         f"cut the log")


def _sensor_rows(log: CalibrationLog, rejected_times: tuple[float, ...]) -> NDArray[np.int64]:
    """The sensor rows, less those whose sample the estimator rejected."""
    rows = np.flatnonzero(log.has_pose)
    if not rejected_times:
        return rows
    rejected = np.isin(np.round(log.t[rows], 9), np.round(np.array(rejected_times), 9))
    return rows[~rejected] if np.count_nonzero(~rejected) >= MIN_SENSOR_ROWS else rows


def _relative_track(log: CalibrationLog, geometry: CasterGeometry, positions: FloatArray,
                    steering_offset: float, left_out: NDArray[np.bool_] | None) -> FloatArray:
    """``(T, 3)`` dead reckoning from the zero pose at row 0 (eqs. (1) inverted and (4)),
    all samples at once: the normal equations of each sample's least squares."""
    n = log.n_casters
    dt = np.diff(log.t)
    # increments (rates over dt = 1), then each divided by its own dt
    increments, phi = encoder_rates(log.encoders[:-1], log.encoders[1:], 1.0, steering_offset)
    rates = increments.reshape(dt.size, n, 3) / dt[:, None, None]
    phi = phi.reshape(dt.size, n)
    jinv = inverse_jacobian(geometry, positions[:, 0], positions[:, 1], phi)  # (K, N, 3, 3)
    weight = np.ones((dt.size, n))
    if left_out is not None:
        weight[left_out] = 0.0
        weight[~weight.any(axis=1)] = 1.0  # no caster left: all of them, as they are
    # (J^T W J) v = J^T W rates, J the stacked eq. (2) of the sample
    normal = np.einsum("kn,knri,knrj->kij", weight, jinv, jinv)
    rhs = np.einsum("kn,knri,knr->ki", weight, jinv, rates)
    twist = np.linalg.solve(normal, rhs[..., None])[..., 0]
    heading = np.concatenate([[0.0], np.cumsum(twist[:, 2] * dt)])
    mid = heading[:-1] + 0.5 * twist[:, 2] * dt
    c, s = np.cos(mid), np.sin(mid)
    step = np.column_stack([c * twist[:, 0] - s * twist[:, 1],
                            s * twist[:, 0] + c * twist[:, 1]]) * dt[:, None]
    track = np.zeros((log.t.size, 3))
    track[1:, :2] = np.cumsum(step, axis=0)
    track[:, 2] = heading
    return track


def _through(pose: FloatArray, start: FloatArray) -> tuple[float, FloatArray]:
    """The rigid motion ``(angle, shift)`` that carries ``pose`` onto ``start``."""
    angle = float(start[2] - pose[2])
    return angle, start[:2] - rotation(angle) @ pose[:2]


def _alignment(track: FloatArray, sensed: FloatArray, noise: NoiseModel
               ) -> tuple[float, FloatArray]:
    """The rigid motion ``(angle, shift)`` that best carries ``track`` (``(M, 3)``) onto the
    sensor samples ``sensed``: least squares over the positions (weight ``1 / sigma_p^2``) and
    the headings (``1 / sigma_h^2``, wrapped). The shift is eliminated in closed form (the
    centroids), the angle found by a bounded scalar search around the headings' mean."""
    if track.shape[0] == 1:
        return _through(track[0], sensed[0])
    a = track[:, :2] - track[:, :2].mean(axis=0)
    b = sensed[:, :2] - sensed[:, :2].mean(axis=0)
    dot = float(np.sum(a * b))
    cross = float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    offsets = wrap_angle(sensed[:, 2] - track[:, 2])
    centre = math.atan2(float(np.mean(np.sin(offsets))), float(np.mean(np.cos(offsets))))
    wp, wh = noise.pose_position_std ** -2, noise.pose_heading_std ** -2

    def cost(angle: float) -> float:
        return (-2.0 * wp * (dot * math.cos(angle) + cross * math.sin(angle))
                + wh * float(np.sum(wrap_angle(angle - offsets) ** 2)))

    angle = float(minimize_scalar(cost, bounds=(centre - 0.5, centre + 0.5), method="bounded",
                                  options={"xatol": 1e-9}).x)
    shift = sensed[:, :2].mean(axis=0) - rotation(angle) @ track[:, :2].mean(axis=0)
    return angle, shift


def _excitation_advice(
    log: CalibrationLog, geometry: CasterGeometry, positions: FloatArray, track: FloatArray,
    rows: NDArray[np.int64], noise: NoiseModel, accuracy: float, turning: float,
) -> tuple[FloatArray, float]:
    """The Cramer-Rao bound of the log's motion (along the dead-reckoned ``track``, at the
    estimated positions) on each coordinate's std, and the turning that would bring it to
    ``accuracy``: the information about the positions grows with the turning (their
    sensitivity is ``w (a_i, b_i)``, docs/design.md section 3), so more of the same motion scales
    it, and ``turning * max (bound without prior / accuracy)^2`` is needed."""
    nan = np.full(positions.shape, np.nan)
    if not np.all(np.isfinite(track)):
        return nan, math.nan
    try:
        with_prior, data_only = information_bound(geometry, positions, track, log.encoders,
                                                  log.t, rows, noise)
    except (ValueError, np.linalg.LinAlgError):
        return nan, math.nan
    worst = float(np.max(data_only))
    needed = turning * (worst / accuracy) ** 2 if math.isfinite(worst) and turning > 0 else math.inf
    return with_prior.reshape(positions.shape), needed


def _track_rmse(log: CalibrationLog, track: FloatArray, rows: NDArray[np.int64]) -> float:
    rows = rows[np.all(np.isfinite(track[rows]), axis=1)]
    if rows.size == 0:
        return math.nan
    gap = track[rows, :2] - log.pose[rows, :2]
    return float(np.sqrt(np.mean(np.sum(gap**2, axis=1))))


def _millimetres(value: float, digits: int = 1) -> str:
    """A length [m] for the report, in mm; a value that is not finite is said so."""
    return f"{1e3 * value:.{digits}f} mm" if math.isfinite(value) else "not finite"


def _jsonable(value: ArrayLike) -> object:
    """Nested lists of floats, with non-finite numbers as ``None``."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return float(arr) if math.isfinite(arr) else None
    return [_jsonable(item) for item in arr]
