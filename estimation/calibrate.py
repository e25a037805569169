"""Calibrate a recorded run: replay a log through an estimator and judge the result.

The one home of log-level odometry (:func:`dead_reckon`, :func:`odometry_rmse`) and of the
excitation figure (:func:`excitation`): the paper's check of Figs. 10 and 11 (odometry with
un-estimated vs estimated parameters against the external sensor), and docs/design.md section 3's
warning that positions are only identifiable when the object turns.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from estimation.base import CasterEstimator, NoiseModel
from estimation.factory import DEFAULT_ESTIMATOR, make_estimator
from estimation.kinematics import (
    CasterGeometry,
    FloatArray,
    encoder_rates,
    integrate_pose,
    module_headings,
    twist_from_joint_rates,
    wrap_angle,
)
from estimation.latency import check_latency
from estimation.logio import CalibrationLog, check_log

MIN_EXCITATION = 0.5  # [rad]
"""Accumulated turning below which the positions are flagged as not identifiable.

The joint rates depend on ``(a_i, b_i)`` only through ``w (a_i, b_i)`` (docs/design.md sec. 3), so
a position error ``e`` displaces the dead-reckoned track by about ``e * integral |w| dt``. At
0.5 rad, a 2 cm placement error moves the track by 1 cm, twice the default 5 mm pose-sensor noise:
below that the external sensor cannot tell the positions from the prior.
"""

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
            sensor, over the sensor rows [m] (the paper's Fig. 10).
        odometry_rmse_estimated: the same with the estimated positions [m] (Fig. 11).
        excitation: accumulated turning ``integral |w| dt`` seen by the encoders [rad].
        history: estimate snapshots over time.
        track_nominal: ``(T, 3)`` dead-reckoned pose with the nominal positions.
        track_estimated: ``(T, 3)`` dead-reckoned pose with the estimated positions.
        rejected_poses: pose samples refused by the estimator's outlier gate.
        warnings: one line per reason to distrust the result.
    """

    estimator: str
    nominal: FloatArray
    positions: FloatArray
    position_std: FloatArray
    delta: FloatArray
    odometry_rmse_nominal: float
    odometry_rmse_estimated: float
    excitation: float
    history: EstimateHistory
    track_nominal: FloatArray
    track_estimated: FloatArray
    rejected_poses: int
    warnings: tuple[str, ...]

    @property
    def well_excited(self) -> bool:
        """Whether the log turned enough to identify the positions (:data:`MIN_EXCITATION`)."""
        return self.excitation >= MIN_EXCITATION

    def to_json(self) -> dict[str, object]:
        """The result as a JSON-ready dict; non-finite numbers become ``None``.

        Keys, in order: ``estimator``, ``positions``, ``position_std``, ``delta``,
        ``odometry_rmse`` (``nominal``, ``estimated``), ``excitation``, then ``well_excited``,
        ``rejected_poses``, ``warnings``, ``nominal``.
        """
        return {
            "estimator": self.estimator,
            "positions": _jsonable(self.positions),
            "position_std": _jsonable(self.position_std),
            "delta": _jsonable(self.delta),
            "odometry_rmse": {
                "nominal": _jsonable(self.odometry_rmse_nominal),
                "estimated": _jsonable(self.odometry_rmse_estimated),
            },
            "excitation": _jsonable(self.excitation),
            "well_excited": self.well_excited,
            "rejected_poses": self.rejected_poses,
            "warnings": list(self.warnings),
            "nominal": _jsonable(self.nominal),
        }


def calibrate(
    log: CalibrationLog,
    geometry: CasterGeometry,
    nominal: ArrayLike,
    estimator: str | CasterEstimator = DEFAULT_ESTIMATOR,
    noise: NoiseModel | None = None,
    history_every: float | None = None,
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
        noise: sensor assumptions for a named estimator (defaults of :class:`NoiseModel`).
        history_every: time between estimate snapshots [s]; ``None`` keeps about
            :data:`HISTORY_SAMPLES` over the log, or :data:`OFFLINE_SNAPSHOTS` at doubling
            times for an offline estimator.

    Returns:
        The positions, their uncertainty, the odometry check and the excitation verdict.
    """
    check_log(log)
    nominal = np.array(nominal, dtype=float)
    if nominal.ndim != 2 or nominal.shape != (log.n_casters, 2):
        raise ValueError(f"nominal must have shape ({log.n_casters}, 2) to match the log's "
                         f"{log.n_casters} casters, got {nominal.shape}")
    if history_every is not None and not (math.isfinite(history_every) and history_every >= 0):
        raise ValueError(f"history_every must be a non-negative number of seconds, got "
                         f"{history_every!r}")
    est = (estimator if isinstance(estimator, CasterEstimator)
           else make_estimator(estimator, geometry, nominal, noise=noise))
    if est.n_casters != log.n_casters:
        raise ValueError(f"the estimator has {est.n_casters} casters, the log {log.n_casters}")
    history = _replay(est, log, _snapshot_rows(log, est.online, history_every))
    positions, std = est.positions.copy(), est.position_std.copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        delta = np.where(nominal != 0, positions / np.where(nominal != 0, nominal, 1.0), np.nan)
    track_nominal = dead_reckon(log, geometry, nominal, noise)
    track_estimated = dead_reckon(log, geometry, positions, noise)
    turning = excitation(log, geometry)
    warnings = []
    if turning < MIN_EXCITATION:
        warnings.append(f"{POORLY_EXCITED} ({turning:.2f} rad of turning, at least "
                        f"{MIN_EXCITATION} rad needed)")
    n_sensor = int(log.has_pose.sum())
    if est.rejected > 0.1 * n_sensor:
        warnings.append(f"{est.rejected} of {n_sensor} pose samples rejected as outliers: check "
                        "the sensor and the noise model")
    return CalibrationResult(
        estimator=est.name,
        nominal=nominal,
        positions=positions,
        position_std=std,
        delta=delta,
        odometry_rmse_nominal=_track_rmse(log, track_nominal),
        odometry_rmse_estimated=_track_rmse(log, track_estimated),
        excitation=turning,
        history=history,
        track_nominal=track_nominal,
        track_estimated=track_estimated,
        rejected_poses=int(est.rejected),
        warnings=tuple(warnings),
    )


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
    """
    if check_latency(latency) == 0:
        return log, 0
    eps = 1e-9  # [s]
    t = log.t
    rows = np.flatnonzero(log.has_pose)
    captured = t[rows] - latency
    keep = captured >= t[0] - eps
    dropped = int(np.count_nonzero(~keep))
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


def dead_reckon(
    log: CalibrationLog,
    geometry: CasterGeometry,
    positions: ArrayLike,
    noise: NoiseModel | None = None,
) -> FloatArray:
    """Odometry over a log from its first sensor pose, believing the casters at ``positions``.

    Each interval's twist is the least-squares fit of eq. (1) to the encoder rates
    (:func:`estimation.kinematics.twist_from_joint_rates`), integrated with eq. (4).

    Args:
        log: the recorded run.
        geometry: caster dimensions.
        positions: ``(N, 2)`` caster positions [m].
        noise: encoder description (for the steering-reading offset; defaults of
            :class:`NoiseModel`).

    Returns:
        ``(T, 3)`` world pose ``(x, y, Phi)`` [m, m, rad], NaN before the first sensor row.
    """
    positions = np.asarray(positions, dtype=float)
    offset = (noise if noise is not None else NoiseModel()).steering_offset
    track = np.full((log.t.shape[0], 3), np.nan)
    rows = np.flatnonzero(log.has_pose)
    if rows.size == 0:
        raise ValueError("the log has no sensor rows to start odometry from")
    start = int(rows[0])
    track[start] = log.pose[start]
    for k in range(start + 1, log.t.shape[0]):
        dt = float(log.t[k] - log.t[k - 1])
        rates, phi = encoder_rates(log.encoders[k - 1], log.encoders[k], dt, offset)
        twist = twist_from_joint_rates(geometry, positions, phi, rates)
        track[k] = integrate_pose(track[k - 1], twist, dt)
    return track


def odometry_rmse(
    log: CalibrationLog,
    geometry: CasterGeometry,
    positions: ArrayLike,
    noise: NoiseModel | None = None,
) -> float:
    """RMS distance [m] between :func:`dead_reckon` and the sensor positions over the sensor rows
    after the first (where the track starts)."""
    return _track_rmse(log, dead_reckon(log, geometry, positions, noise))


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
    estimated ones (right, Fig. 11).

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
    for ax, (label, track, rmse) in zip(axes[1], tracks, strict=True):
        ax.plot(sensor[:, 0], sensor[:, 1], ".", color="0.5", markersize=3, label="pose sensor")
        ax.plot(track[:, 0], track[:, 1], color="C3", label="odometry")
        ax.plot(*sensor[0, :2], "k^", label="start")
        ax.set(xlabel="x [m]", ylabel="y [m]", aspect="equal",
               title=f"odometry with {label}: RMSE {rmse * 1000:.1f} mm")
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


def _track_rmse(log: CalibrationLog, track: FloatArray) -> float:
    rows = np.flatnonzero(log.has_pose)[1:]
    gap = track[rows, :2] - log.pose[rows, :2]
    return float(np.sqrt(np.mean(np.sum(gap**2, axis=1))))


def _jsonable(value: ArrayLike) -> object:
    """Nested lists of floats, with non-finite numbers as ``None``."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return float(arr) if math.isfinite(arr) else None
    return [_jsonable(item) for item in arr]
