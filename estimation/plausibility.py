"""Is the log what the geometry says it is? The unit and wiring mistakes a calibration cannot
survive, told apart before any estimator runs.

Every module's own encoders tell, with no knowledge of where it sits, its pivot's displacement in
the object frame and the object's turn (:func:`~estimation.kinematics.module_increments`,
docs/design.md section 3); the pose sensor tells the reference point's displacement ``U`` and the
turn ``U_w`` over the same window (:func:`~estimation.batch_model.interval_displacement`). For a
rigid object and the right geometry, per module ``i`` and window::

    yaw_i = k_w U_w,    (dx_P, dy_P)_i = k_t ((U_x, U_y) + U_w J p_i)

with ``k_w = k_t = 1`` and ``p_i`` the caster's position; :func:`module_fit` finds
``k_w, k_t, p_i`` for each module by robust least squares (``q = k_t p`` makes it linear), the
position being free so that no placement error can move the scales. What breaks them:

* angles in degrees read as radians (or the reverse), raw counts read as radians, a pose sensor in
  millimetres: the log read that other way fits (:data:`READINGS`);
* a wrong ``wheel_radius``: the wheels travel ``k_t`` times what the sensor sees on every module;
* swapped ``theta_L``/``theta_R`` columns: the module's encoders turn the other way (``k_w < 0``);
* a wrong half track (``link_length``, ``link_angle``): ``k_w`` off;
* caster columns in another order than the geometry's nominal list: each ``p_i`` lands on another
  caster's nominal position; nominal positions in millimetres: the layout is 1000 times the one
  the log shows;
* ``t`` in milliseconds: rows a hundredth of a second apart read as 10 s (:data:`MAX_SAMPLE`).

:func:`check_plausible` raises :class:`ImplausibleLog`, one line naming the likely cause and the
figure that shows it. A placement error alone never trips it: the positions are fitted.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from estimation.base import NoiseModel
from estimation.batch_model import interval_displacement
from estimation.faults import inconsistent_yaw
from estimation.intervals import log_interval_noise, log_measurements
from estimation.kinematics import CasterGeometry, FloatArray
from estimation.logio import CalibrationLog

MAX_SAMPLE = 0.5  # [s]
"""Longest median time between encoder rows of a calibration log (2 Hz): beyond it ``t`` is not
in seconds, or the encoders are too slow to dead-reckon a pushed object."""
WINDOW = 0.5  # [s]
"""Length of the windows between pose samples over which encoders and sensor are compared: long
enough that the sensor's noise is small against the motion, short enough that the twist is
nearly constant within one."""
SCALE_TOLERANCE = 0.1
"""Largest ``|k - 1|`` of a plausible log: tyre creep and a worn tyre are a few per cent."""
SIGNIFICANCE = 5.0
"""A scale is off only if it is off by this many of its standard deviations as well."""
FAR = 4.0
"""A caster farther than this many prior standard deviations (``position_prior_std`` per
coordinate) from a nominal position is not placed there."""
MIN_WINDOWS = 8
"""Fewer usable windows than this: too little motion to judge, no check."""
MAX_FAULTY = 0.25
"""Largest share of a module's windows left out as encoder faults (its yaw disagreeing with the
other modules'); beyond it the disagreement is the module's wiring or the geometry, and judged."""
MAX_INFLATION = 25.0
"""Largest variance inflation of a fitted scale by its correlation with the positions (5x in
standard deviation) at which it is still judged."""
RESIDUAL_FACTOR = 5.0
"""A module fits when its pivot displacements are explained to within this many times what the
pose sensor's noise leaves (``2 pose_position_std`` per window: two samples, two axes)."""


class ImplausibleLog(ValueError):
    """The log and the geometry disagree by far more than a placement error: one line naming
    the likely cause and the figure that shows it."""


@dataclass(frozen=True)
class ModuleFit:
    """What each module's encoders say against the pose sensor (:func:`module_fit`).

    Attributes:
        travel: ``(N,)`` ``k_t``, the encoders' pivot travel over what the sensor's motion
            implies.
        yaw: ``(N,)`` ``k_w``, the encoders' turn over the sensor's (``nan`` when the log turns
            too little to tell).
        positions: ``(N, 2)`` the positions that fit best [m].
        travel_std, yaw_std: ``(N,)`` standard deviations of the scales.
        position_std: ``(N,)`` largest standard deviation of each position [m].
        residual: ``(N,)`` RMS residual of the sensor's displacements explained by the module
            over the windows kept [m].
        yaw_residual: ``(N,)`` RMS residual of the sensor's turns explained likewise [rad]
            (``nan`` when the log turns too little).
        path_ratio: ``(N,)`` the length of the pivot's path (:func:`_pivot_path`) over the
            reference point's displacement, summed over the windows: a figure that needs no
            angle but the wheels' (1 within the lever arms' effect).
        windows: number of windows.
        first_misfit: ``(N,)`` log time of each module's first window beyond
            ``residual_limit`` [s] (``nan``: none).
        residual_limit: the largest ``residual`` of a module that fits [m]
            (:data:`RESIDUAL_FACTOR`).
        yaw_residual_limit: the largest ``yaw_residual`` of a module that fits [rad]
            (:data:`RESIDUAL_FACTOR` times the ``sqrt(2) pose_heading_std`` of two samples).
    """

    travel: FloatArray
    yaw: FloatArray
    positions: FloatArray
    travel_std: FloatArray
    yaw_std: FloatArray
    position_std: FloatArray
    residual: FloatArray
    yaw_residual: FloatArray
    path_ratio: FloatArray
    first_misfit: FloatArray
    windows: int
    residual_limit: float
    yaw_residual_limit: float

    def off(self) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """``(travel_off, yaw_off)`` per module: beyond :data:`SCALE_TOLERANCE` and
        :data:`SIGNIFICANCE` standard deviations."""

        def beyond(k: FloatArray, std: FloatArray) -> NDArray[np.bool_]:
            # judged on 1 / k, the coefficient fitted (its error is Gaussian, k's is not)
            inverse = 1.0 / k
            gap = np.abs(inverse - 1.0)
            return (gap > SCALE_TOLERANCE) & (gap > SIGNIFICANCE * std * inverse**2)

        with np.errstate(invalid="ignore", divide="ignore"):
            return beyond(self.travel, self.travel_std), beyond(self.yaw, self.yaw_std)

    @property
    def unexplained(self) -> NDArray[np.bool_]:
        """``(N,)`` modules whose displacements the fit does not explain (residual; a module that
        could not be fitted is not judged)."""
        return (self.residual > self.residual_limit) | (
            self.yaw_residual > self.yaw_residual_limit)

    @property
    def fits(self) -> NDArray[np.bool_]:
        """``(N,)`` modules whose encoders agree with the pose sensor."""
        travel, yaw = self.off()
        return ~(travel | yaw | self.unexplained)

    @property
    def plausible(self) -> bool:
        return bool(self.fits.all())


@dataclass(frozen=True)
class Reading:
    """Another way to read the log's numbers."""

    describe: str
    transform: Callable[[CalibrationLog], CalibrationLog]


def _scaled(log: CalibrationLog, joints: float = 1.0, heading: float = 1.0,
            position: float = 1.0) -> CalibrationLog:
    pose = log.pose.copy()
    pose[:, :2] *= position
    pose[:, 2] *= heading
    return replace(log, encoders=log.encoders * joints, pose=pose)


DEG = math.pi / 180.0
READINGS = (
    Reading("the log's angles look like degrees (read it with --angle-unit deg)",
            lambda log: _scaled(log, joints=DEG, heading=DEG)),
    Reading("the joint angles look like degrees while Phi is in radians (convert the joint "
            "columns to radians)", lambda log: _scaled(log, joints=DEG)),
    Reading("Phi looks like degrees while the joint angles are in radians (convert Phi to "
            "radians)", lambda log: _scaled(log, heading=DEG)),
    Reading("the log's angles look like radians, not degrees (drop --angle-unit deg)",
            lambda log: _scaled(log, joints=1 / DEG, heading=1 / DEG)),
    Reading("x and y look like millimetres (give the pose sensor in metres)",
            lambda log: _scaled(log, position=1e-3)),
)
"""Readings tried when the log as read does not fit, in this order."""


def check_plausible(
    log: CalibrationLog,
    geometry: CasterGeometry,
    nominal: ArrayLike,
    noise: NoiseModel | None = None,
) -> ModuleFit | None:
    """Refuse a log that cannot be what the geometry says (module docstring).

    Args:
        log: the log, in seconds, metres and radians as read.
        geometry: caster dimensions.
        nominal: ``(N, 2)`` nominal positions [m].
        noise: the prior on the positions (:attr:`NoiseModel.position_prior_std`) and the pose
            sensor's noise.

    Returns:
        The module fit, or ``None`` when the log moves too little to judge.

    Raises:
        ImplausibleLog: naming the likely cause and its figure.
    """
    noise = noise if noise is not None else NoiseModel()
    nominal = np.asarray(nominal, float)
    step = float(np.median(np.diff(log.t)))
    if step > MAX_SAMPLE:
        raise ImplausibleLog(f"t looks like milliseconds: the encoder rows are a median {step:g} "
                             f"apart ({1 / step:.3g} Hz encoders, {log.duration:.4g} s of log); "
                             f"give t in seconds")
    fit = module_fit(log, geometry, noise)
    if fit is None:
        return None
    if not fit.plausible:
        raise ImplausibleLog(_explain(log, geometry, noise, fit))
    _check_layout(fit, nominal, noise)
    return fit


def module_fit(
    log: CalibrationLog, geometry: CasterGeometry, noise: NoiseModel | None = None
) -> ModuleFit | None:
    """Scales and positions of every module against the pose sensor (module docstring), over
    windows of at least :data:`WINDOW` between pose samples.

    The sensor is regressed on the encoders (``U_w = yaw_i / k_w``, ``(U_x, U_y) = (dx_P, dy_P)_i
    / k_t - U_w J p_i`` with the sensor's own ``U_w``, which a wrong geometry does not scale): the
    encoders are precise, so an outlier or the noise of the sensor is in the residual, where it is
    seen, rather than in the regressor, where it would shrink the scales. Windows where a module's
    turn disagrees with the other modules' (an encoder fault,
    :func:`estimation.faults.inconsistent_yaw`) are left out of its fit, unless they are more
    than :data:`MAX_FAULTY` of them. Windows whose residual is beyond 4 robust
    standard deviations (and twice the sensor's noise) are left out, twice. A scale the motion
    cannot separate from a position (a steady arc) gets an infinite standard deviation.

    Returns:
        The fit, or ``None`` when fewer than :data:`MIN_WINDOWS` windows move.
    """
    noise = noise if noise is not None else NoiseModel()
    rows = _window_rows(log)
    if rows.size < MIN_WINDOWS + 1:
        return None
    pose = log.pose[rows].copy()
    pose[:, 2] = np.unwrap(pose[:, 2])
    with np.errstate(all="ignore"):
        sensed = interval_displacement(pose[:-1], pose[1:])  # (W, 3) reference point
        measured = log_measurements(geometry, log.encoders, rows, noise.steering_offset)
    if not (np.all(np.isfinite(sensed)) and np.all(np.isfinite(measured))):
        return None
    path = _pivot_path(log, geometry, rows)
    n = log.n_casters
    moving = np.hypot(sensed[:, 0], sensed[:, 1]) > 4 * noise.pose_position_std
    if moving.sum() < MIN_WINDOWS:
        return None
    # A module whose yaw disagrees with the others' over a few windows has a faulty encoder there
    # (its readings would be outliers of the regressor, which a residual does not show). One
    # that disagrees over many is what this check is for (a wiring or geometry mistake): kept.
    variance = log_interval_noise(geometry, log.encoders, np.diff(log.t), rows,
                                  noise).covariance[..., 2, 2]
    faulty, _ = inconsistent_yaw(measured[..., 2], variance, noise.gate_probability)
    faulty[:, faulty[moving].mean(axis=0) > MAX_FAULTY] = False
    out = {key: np.full(n, np.nan) for key in ("travel", "yaw", "travel_std", "yaw_std",
                                               "position_std", "residual", "yaw_residual",
                                               "path_ratio", "first_misfit")}
    positions = np.full((n, 2), np.nan)
    floor, heading_floor = 2 * noise.pose_position_std, math.sqrt(2) * noise.pose_heading_std
    turning = float(np.sum(sensed[:, 2] ** 2)) > 25 * moving.size * heading_floor**2
    for i in range(n):
        d = measured[:, i]
        # (Ux, Uy) = a (dx, dy) - Uw J p:  rows [dx, 0, Uw], [dy, -Uw, 0] for (a, px, py),
        # a = 1 / k_t (the sensor's turn, not the module's, which a wrong geometry scales too)
        design = np.zeros((2 * d.shape[0], 3))
        design[0::2, 0], design[0::2, 2] = d[:, 0], sensed[:, 2]
        design[1::2, 0], design[1::2, 1] = d[:, 1], -sensed[:, 2]
        usable = moving & ~faulty[:, i]
        if usable.sum() < MIN_WINDOWS // 2:
            continue
        coef, per_window, cov, keep = _robust_fit(design, sensed[:, :2].ravel(), usable, 2,
                                                  floor)
        out["residual"][i] = float(np.sqrt(np.mean(per_window[keep] ** 2)))
        misfit = np.flatnonzero(usable & (per_window > RESIDUAL_FACTOR * floor))
        if misfit.size:
            out["first_misfit"][i] = float(log.t[rows[misfit[0]]])
        out["path_ratio"][i] = (np.sum(path[usable, i])
                                / np.sum(np.hypot(sensed[usable, 0], sensed[usable, 1])))
        if turning:
            beta, yaw_residual, beta_cov, yaw_keep = _robust_fit(d[:, 2:], sensed[:, 2], usable, 1,
                                                                 heading_floor)
            if beta[0] != 0:
                k_w = 1.0 / beta[0]
                out["yaw"][i], out["yaw_std"][i] = k_w, math.sqrt(beta_cov[0, 0]) * k_w**2
            out["yaw_residual"][i] = float(np.sqrt(np.mean(yaw_residual[yaw_keep] ** 2)))
        if coef[0] != 0:
            k_t = 1.0 / coef[0]
            out["travel"][i], out["travel_std"][i] = k_t, math.sqrt(cov[0, 0]) * k_t**2
        positions[i] = coef[1:]
        out["position_std"][i] = math.sqrt(max(cov[1, 1], cov[2, 2]))
    return ModuleFit(positions=positions, windows=int(moving.sum()), residual_limit=RESIDUAL_FACTOR
                     * floor, yaw_residual_limit=RESIDUAL_FACTOR * heading_floor, **out)


def _robust_fit(design: FloatArray, target: FloatArray, windows: NDArray[np.bool_], rows: int,
                floor: float) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]:
    """Least squares of ``target ~ design`` over the ``windows`` (``rows`` rows each), robust to
    outliers: fitted first to the half of the windows it explains best, then, twice, to those
    whose residual norm is within 4 robust standard deviations plus ``floor``.

    Returns:
        The coefficients, every window's residual norm, the coefficients' covariance and the
        windows kept. A coefficient the design cannot separate from the others (its variance
        inflated more than :data:`MAX_INFLATION` times by their correlation: a steady arc ties
        the travel to the position) gets an infinite variance.
    """
    keep = windows.copy()
    for attempt in range(4):
        mask = np.repeat(keep, rows)
        a, b = design[mask], target[mask]
        coef, *_ = np.linalg.lstsq(a, b, rcond=None)
        residual = np.linalg.norm((target - design @ coef).reshape(-1, rows), axis=1)
        if attempt == 0:
            keep = windows & (residual <= np.median(residual[windows]))
        else:
            scale = 1.4826 * float(np.median(residual[windows]))
            keep = windows & (residual <= 4 * scale + floor)
        if keep.sum() < MIN_WINDOWS:
            keep = windows.copy()
    mask = np.repeat(keep, rows)
    a = design[mask]
    coef, *_ = np.linalg.lstsq(a, target[mask], rcond=None)
    residual = np.linalg.norm((target - design @ coef).reshape(-1, rows), axis=1)
    variance = float(np.sum(residual[keep] ** 2)) / max(rows * keep.sum() - design.shape[1], 1)
    normal = a.T @ a
    try:
        inverse = np.linalg.inv(normal)
    except np.linalg.LinAlgError:
        inverse = np.full(normal.shape, np.inf)
    inflation = np.diag(inverse) * np.diag(normal)
    cov = variance * inverse
    cov[inflation > MAX_INFLATION] = np.inf
    cov[:, inflation > MAX_INFLATION] = np.inf
    return coef, residual, cov, keep


def _pivot_path(log: CalibrationLog, geometry: CasterGeometry, rows: NDArray[np.int64]
                ) -> FloatArray:
    """``(W, N)`` length of each pivot's path over each window, sample by sample [m]: the wheels'
    travel ``r (dtheta_L + dtheta_R) / 2`` along the link and ``s r (dtheta_L - dtheta_R) / (2 d)``
    across it, which needs no link angle (so no unit of it)."""
    steps = np.diff(log.encoders, axis=0)
    r, s, d = geometry.wheel_radius, geometry.offset, geometry.half_track
    along = 0.5 * r * (steps[:, 0::3] + steps[:, 1::3])
    across = s * r * (steps[:, 0::3] - steps[:, 1::3]) / (2.0 * d)
    total = np.concatenate([np.zeros((1, log.n_casters)),
                            np.cumsum(np.hypot(along, across), axis=0)])
    return np.diff(total[rows], axis=0)


def _window_rows(log: CalibrationLog) -> NDArray[np.int64]:
    """Pose rows at least :data:`WINDOW` apart, from the first."""
    rows = np.flatnonzero(log.has_pose)
    chosen, last = [], -math.inf
    for k, t in zip(rows.tolist(), log.t[rows].tolist(), strict=True):
        if t >= last + WINDOW * (1 - 1e-9):
            chosen.append(k)
            last = t
    return np.array(chosen, dtype=np.int64)


def _millimetres(values: FloatArray) -> str:
    """The median of per-module lengths [m], in mm."""
    return f"{_figure(1e3 * np.asarray(values, float))} mm"


def _figure(values: FloatArray) -> str:
    """The median of per-module figures, to three significant digits."""
    values = np.asarray(values, float)
    finite = values[np.isfinite(values)]
    return f"{float(np.median(finite)):.3g}" if finite.size else "nan"


def _explain(log: CalibrationLog, geometry: CasterGeometry, noise: NoiseModel,
             fit: ModuleFit) -> str:
    """The likely cause of a log that does not fit: the first other reading of its numbers that
    fits (:data:`READINGS`, raw counts, swapped wheel columns), else what the scales say."""
    as_given = (f"read as given the encoders travel {_figure(fit.path_ratio)}x what the pose "
                f"sensor shows")
    for reading in READINGS:
        other = module_fit(reading.transform(log), geometry, noise)
        if other is not None and other.plausible:
            return f"{reading.describe}: {as_given}, read so {_figure(other.travel)}x"
    counts = _counts_reading(log, geometry, noise, fit)
    if counts is not None:
        return f"{counts}: {as_given}"
    bad = np.flatnonzero(~fit.fits)
    swapped = _swapped(log, bad)
    other = module_fit(swapped, geometry, noise)
    if other is not None and other.plausible:
        yaw = f"x{_figure(fit.yaw[bad])}"
        if bad.size == log.n_casters:
            return (f"every caster's theta_L and theta_R columns look swapped: as given their "
                    f"encoders turn {yaw} the pose sensor's heading, swapped "
                    f"x{_figure(other.yaw)}")
        names = ", ".join(str(i) for i in bad)
        return (f"the theta_L and theta_R columns of caster {names} look swapped: as given "
                f"its encoders turn {yaw} the pose sensor's heading, swapped "
                f"x{_figure(other.yaw[bad])} (the others x{_figure(np.delete(fit.yaw, bad))})")
    mirrored = module_fit(_scaled(log, heading=-1.0), geometry, noise)
    if mirrored is not None and mirrored.plausible:
        return (f"Phi turns the other way from the encoders (clockwise): as given they turn "
                f"x{_figure(fit.yaw)} the pose sensor's heading, with Phi negated "
                f"x{_figure(mirrored.yaw)}")
    r = geometry.wheel_radius
    travel, yaw = _median_off(fit.travel), _median_off(fit.yaw)
    if travel:
        k = float(np.median(fit.travel[np.isfinite(fit.travel)]))
        return (f"wheel_radius = {r:g} m does not fit the log: the wheels travel {k:.3g}x what "
                f"the pose sensor shows (about {r / k:.3g} m would fit)")
    if yaw:
        return (f"the casters' encoders turn {_figure(fit.yaw)}x the pose sensor's heading and "
                f"travel {_figure(fit.travel)}x: check wheel_radius = {r:g} m and the half track "
                f"l sin(alpha) = {geometry.half_track:.4g} m (link_length, link_angle)")
    if bad.size < log.n_casters:
        i = int(bad[0])
        since = fit.first_misfit[i]
        when = f" from t = {since:.2f} s" if math.isfinite(since) else ""
        return (f"caster {i}'s encoders do not follow the pose sensor{when} while the others "
                f"do: its pivot displacements are off by {1e3 * fit.residual[i]:.3g} mm RMS per "
                f"{WINDOW:g} s (the others {_millimetres(np.delete(fit.residual, bad))}), its "
                f"yaw x{fit.yaw[i]:.3g}: check its columns and its encoders")
    return (f"the casters' encoders do not follow the pose sensor: their pivot displacements "
            f"are off by {_millimetres(fit.residual)} RMS per {WINDOW:g} s (the sensor's noise "
            f"leaves {1e3 * 2 * noise.pose_position_std:.3g} mm): check the columns and the "
            f"geometry")


def _median_off(scales: FloatArray) -> bool:
    """Whether the modules' median scale is off by more than :data:`SCALE_TOLERANCE` (judged on
    its inverse, as :meth:`ModuleFit.off`): the geometry, not one module."""
    finite = scales[np.isfinite(scales)]
    return bool(finite.size) and abs(1.0 / float(np.median(finite)) - 1.0) > SCALE_TOLERANCE


def _swapped(log: CalibrationLog, casters: NDArray[np.int64]) -> CalibrationLog:
    """The log with the theta_L and theta_R columns of ``casters`` exchanged."""
    encoders = log.encoders.copy()
    left, right = 3 * casters, 3 * casters + 1
    encoders[:, left], encoders[:, right] = log.encoders[:, right], log.encoders[:, left]
    return replace(log, encoders=encoders)


def _counts_reading(log: CalibrationLog, geometry: CasterGeometry, noise: NoiseModel,
                    fit: ModuleFit) -> str | None:
    """What to say of joint columns that hold whole numbers, if reading them as counts makes the
    log fit."""
    joints = log.encoders
    if not np.all(joints == np.round(joints)) or not np.any(joints):
        return None
    # C is about 2 pi times the path ratio (the lever arms make that uncertain by tens of per
    # cent): search around it, then take the travel scale of the best fit off
    guess = 2.0 * math.pi * float(np.median(fit.path_ratio))
    best, best_residual = None, math.inf
    for counts in guess * np.exp(np.linspace(math.log(0.4), math.log(2.5), 80)):
        other = module_fit(replace(log, encoders=joints * (2.0 * math.pi / counts)), geometry,
                           noise)
        if other is not None and other.plausible and np.median(other.residual) < best_residual:
            best, best_residual = counts * float(np.median(other.travel)), np.median(
                other.residual)
    if best is None:
        return None
    counts = best
    return (f"the joint columns look like raw encoder counts, about {counts:.0f} per "
            f"revolution (give --counts-per-rev)")


def _check_layout(fit: ModuleFit, nominal: FloatArray, noise: NoiseModel) -> None:
    """Nominal positions in another unit, or caster columns in another order."""
    far = FAR * noise.position_prior_std
    found = fit.positions
    if not np.all(np.isfinite(found)) or np.nanmax(fit.position_std) > far / 4:
        return  # the log does not place the casters well enough to judge
    spread_nominal = _extent(nominal)
    spread_found = _extent(found)
    if spread_found > 0 and spread_nominal > 10 * max(spread_found, far):
        ratio = spread_nominal / spread_found
        unit = " look like millimetres" if abs(ratio / 1000 - 1) < 0.2 else " are too far apart"
        raise ImplausibleLog(f"the nominal positions{unit}: the log places the casters within "
                             f"{spread_found:.3g} m of each other, the geometry within "
                             f"{spread_nominal:.4g} m ({ratio:.3g}x)")
    distance = np.linalg.norm(found[:, None, :] - nominal[None, :, :], axis=2)
    if np.all(np.diag(distance) <= far):
        return
    rows, cols = linear_sum_assignment(distance)
    if np.any(cols != rows) and np.all(distance[rows, cols] <= far):
        i = int(np.flatnonzero(cols != rows)[0])
        j = int(cols[i])
        raise ImplausibleLog(f"the caster columns do not follow the geometry's nominal order: "
                             f"caster {i}'s encoders move like a caster at "
                             f"({found[i, 0]:.3f}, {found[i, 1]:.3f}) m, "
                             f"{distance[i, j]:.3f} m from caster {j}'s nominal "
                             f"({nominal[j, 0]:g}, {nominal[j, 1]:g}) m and {distance[i, i]:.3f} m "
                             f"from its own ({nominal[i, 0]:g}, {nominal[i, 1]:g}) m")


def far_from_nominal(fit: ModuleFit | None, nominal: ArrayLike,
                     noise: NoiseModel | None = None) -> list[str]:
    """One warning per caster that the log places farther than :data:`FAR` prior standard
    deviations from its nominal position (not an error: the paper's own case puts casters at
    30-40 % of nominal, and an estimator with a wide enough prior finds them; but it is how a
    typo in the nominal list shows)."""
    noise = noise if noise is not None else NoiseModel()
    if fit is None:
        return []
    nominal = np.asarray(nominal, float)
    far = FAR * noise.position_prior_std
    distance = np.linalg.norm(fit.positions - nominal, axis=1)
    sure = fit.position_std < far / 4
    return [f"caster {i} sits {distance[i]:.3f} m from its nominal ({nominal[i, 0]:g}, "
            f"{nominal[i, 1]:g}) m, at ({fit.positions[i, 0]:.3f}, {fit.positions[i, 1]:.3f}) m "
            f"by its own encoders and the pose sensor: beyond the prior "
            f"({noise.position_prior_std:g} m per coordinate); check the nominal positions"
            for i in np.flatnonzero(sure & (distance > far))]


def _extent(points: FloatArray) -> float:
    """Largest distance between two points, or from the origin for one [m]."""
    if points.shape[0] == 1:
        return float(np.linalg.norm(points[0]))
    return float(np.max(np.linalg.norm(points[:, None] - points[None, :], axis=2)))
