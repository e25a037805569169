"""The project's default estimator: one EKF in which every module's encoders are measurements.

The paper (Ohara, Lee, Okamoto, eqs. (3)-(13)) turns the encoders into one least-squares twist
and compares the dead-reckoned pose with the external sensor; the redundancy between the casters
is lost. Here every module's own three encoders measure the object's motion through that
module's unknown position (docs/design.md section 3), fused once per interval
(``fusion_interval``, and always when a pose sample arrives). State
``x = (X, Y, Phi, a_0, b_0, ..., a_{N-1}, b_{N-1})`` at the last fusion.

Over an interval, module i's increment ``D_i`` (:func:`~estimation.kinematics.module_increments`,
eq. (2) integrated) obeys, for a rigid object,

    (1)  D_i = A(a_i, b_i) U + n_i,   A(a, b) U = (Ux - Uw b, Uy + Uw a, Uw)

with ``U`` the integral of the object twist. ``n_i`` is the quantisation of the interval's
first and last readings plus a slip allowance (:func:`~estimation.intervals.interval_covariance`,
the model the batch reference and the Cramer-Rao bound share). ``U`` has no process model: every
module is a direct measurement of it, ``u_i = A_i^-1 D_i = U + Uw J (p_i - p_i_hat) + A_i^-1 n_i``
(``J``: +90 deg rotation), so

    (2)  y = u_i - u_ref = Uw J ((p_i - p_i_hat) - (p_ref - p_ref_hat)) + noise

measures the positions relative to each other (3N - 3 equations, ``U`` eliminated exactly), and

    (3)  U = sum L_i u_i,   L_i = (sum W)^-1 W_i,   W_i = (A_i^-1 R_i A_i^-T)^-1

is the interval's motion, whose error ``-Gamma e_p`` carries the positions into the pose

    (4)  pose = f(pose, U)  (eq. (4) of the paper, midpoint heading),

where the pose sensor sees their common offset.

Per fusion, four named steps (:meth:`CoupledEstimator._fuse`):

1. **measure**: ``D`` and its noise ``R`` per module; for driven wheels
   (:class:`~estimation.base.DrivenWheels`) ``R`` also carries the axle's side slip.
2. **check consistency**: first without the positions, the modules' own yaw increments, which
   must agree (the yaw of a rigid object is one number; a sliding module's wheels give it
   another), more than half of them; for driven wheels their common yaw must also match the
   turn the pose sensor saw (driven wheels can all scrub one way while the object stays put).
   Then eq. (2)'s NIS, the chi-square gate of ``3 (m - 1)`` dof for ``m`` modules, leaving out
   the module whose removal helps most while more than two remain. Driven modules found
   sliding stay out for :attr:`DrivenWheels.slip_hold`. When every module agrees on the yaw
   (nothing slips) but not on the positions for :attr:`~CoupledEstimator.restart_after`
   intervals in a row, the positions are wrong beyond their variance (a prior that does not
   cover the real placement, or an undetected slip that moved them): they are placed again
   from those intervals alone (:meth:`~CoupledEstimator._restart_positions`, counted in
   :attr:`~CoupledEstimator.position_restarts`). An interval with missing rows (a gap, see
   ``CasterEstimator.gap``) uses no module: the motion across the gap was not measured. What
   is left out is recorded in ``rejected_encoders``.
3. **update positions**: the iterated EKF update with eq. (2) over the consistent modules
   (Gauss-Newton on the bilinear model; no update when fewer than two agree, or when a driven
   interval turns slower than :attr:`DrivenWheels.min_turn_rate`).
4. **propagate the pose**: eq. (3) over the modules used, eq. (4) with
   ``P = T P T^T + B cov(U) B^T``, ``T = [[F, -B Gamma], [0, I]]``; with no consistent
   modules ``U`` comes from the pivot displacements alone, with the noise of their scatter
   (:func:`_slipping_motion`); driven wheels add the motion lag to ``cov(U)``; the positions
   drift by ``position_drift_std``.

For driven wheels a caster is reported at its nominal position with the prior std until its
own std falls below :attr:`DrivenWheels.report_after` of the prior.

Per pose sample: ``H = [I 0]``, heading residual wrapped, chi-square gate.

Consecutive intervals share a reading (a moving average of order 1, which the batch reference
models exactly); taking them as independent overstates the slowly varying part of the encoder
noise, which makes the reported std pessimistic on kinematic logs.

Between fusions the readings are stored; each sample's joint increments and module increments
are computed when first needed: all of the interval's at once in numpy when it is fused (the
last one or two on floats), on Python floats (summed) when :attr:`pose` or :attr:`twist` is
read in between, which dead-reckon the sum with the last fusion's positions and weights.
Hand-written numpy (filterpy's class methods deep-copy ``z`` and cost more than the whole step
here); the vocabulary is filterpy's and each equation is written above the line computing it.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg.lapack import dposv
from scipy.stats import chi2

from estimation.base import CasterEstimator, NoiseModel, pose_residual
from estimation.faults import INCONSISTENT, MISSING_ROWS
from estimation.intervals import FUSION_INTERVAL, interval_from_samples
from estimation.kinematics import (
    CasterGeometry,
    FloatArray,
    encoder_rates,
    integrate_pose_floats,
    integrate_pose_step,
    module_increment_step,
    wrap_angle_float,
)

_POSE = slice(0, 3)
_EYE3 = np.eye(3)
_TURN = np.array([[0.0, -1.0], [1.0, 0.0]])  # J, rotation by +90 deg
_MAX_ITERATIONS = 5  # Gauss-Newton steps of one interval's position update
_CONVERGED = 1e-3  # [m] position change below which relinearising changes nothing that matters:
# the neglected second-order term, a module's yaw noise (~7e-4 rad) times the change, stays under
# 5 % of the ~1.6e-5 m noise of a pivot displacement difference
RESTART_SCALE = 10.0
"""A position restart places the positions under a prior this many times as wide as the one they
left: their error was beyond the variance, so that prior no longer bounds it."""

_FLOAT_SAMPLES = 2  # samples a fusion computes on floats rather than numpy (see _samples)
_TURN_SAMPLES = 5  # pose samples in the sensor's own turn-rate estimate (0.4 s at 10 Hz)

Fit = tuple[FloatArray, FloatArray, FloatArray]
"""``(x, P, W)`` after an accepted position update, ``W`` the modules' weights of eq. (3)."""


class Interval(NamedTuple):
    """One fusion interval's measurement (step 1).

    Attributes:
        D: ``(N, 3)`` module increments ``(dx_P, dy_P, dPhi)`` [m, m, rad], eq. (1).
        R: ``(N, 3, 3)`` their noise.
        prior: :func:`_linearisation` at the current positions ``(u, Q, W, R)``.
        yaw_variance: ``(N,)`` variance of each module's yaw increment when its wheels roll
            (for driven wheels at :attr:`DrivenWheels.rolling_wheel_std`, not the allowance)
            [rad^2].
        span: duration [s].
        turn: the object's turn over an interval this long at the last rate the pose sensor
            confirmed [rad] (the driven wheels' gate; 0 for pushed ones).
    """

    D: FloatArray
    R: FloatArray
    prior: tuple[FloatArray, FloatArray, FloatArray, FloatArray]
    yaw_variance: FloatArray
    span: float
    turn: float


class CoupledEstimator(CasterEstimator):
    """EKF over the pose and all caster positions, fusing every module's encoders per interval.

    Args:
        geometry: caster dimensions.
        nominal: ``(N, 2)`` nominal caster positions [m], the prior mean.
        noise: sensor and prior assumptions; ``noise.driven`` for wheels driven by motors.
        initial_pose: ``(3,)`` known starting pose (given the pose sensor's uncertainty);
            ``None`` takes the first pose sample.
        fusion_interval: the encoders are fused as soon as their readings span this long [s],
            and whenever a pose sample arrives (the intervals of
            :func:`~estimation.intervals.interval_boundaries`); ``inf``: at pose samples only,
            anything below the sample period: every sample. Longer intervals cost less and lose
            nothing to quantisation; they are bounded by the midpoint heading of the pose step
            and by how long a slip spoils a measurement.
        slip_check: test the modules' mutual consistency every fusion (module docstring,
            counts in :attr:`slipped` and :attr:`inconsistent`); ``False`` fuses every module.
    """

    name = "coupled"
    leaves_out_faults = True

    def __init__(
        self,
        geometry: CasterGeometry,
        nominal: ArrayLike,
        noise: NoiseModel | None = None,
        initial_pose: ArrayLike | None = None,
        *,
        fusion_interval: float = FUSION_INTERVAL,
        slip_check: bool = True,
    ) -> None:
        super().__init__(geometry, nominal, noise, initial_pose)
        if isinstance(fusion_interval, bool) or not isinstance(
                fusion_interval, (int, float, np.floating, np.integer)) or not fusion_interval > 0:
            raise ValueError(f"fusion_interval must be a positive number of seconds, got "
                             f"{fusion_interval!r}")
        n = self.n_casters
        self.dim_x = 3 + 2 * n
        self._positions = slice(3, 3 + 2 * n)  # the caster positions in x
        self.fusion_interval = float(fusion_interval)
        self._reach = self.fusion_interval * (1 - 1e-9)  # rounding in summed sample times
        self.slip_check = bool(slip_check)
        self.driven = self.noise.driven
        self.slipped: int = 0  # module-intervals left out by the consistency checks
        self.inconsistent: int = 0  # intervals in which fewer than two modules agreed
        self.fusions: int = 0  # intervals fused
        self.position_restarts: int = 0  # times the positions were placed again (step 2)
        self.x: FloatArray = np.concatenate([np.zeros(3), self.nominal.ravel()])
        self.P: FloatArray = np.diag([0.0] * 3 + [self.noise.position_prior_std**2] * 2 * n)
        self.R_pose = self.noise.pose_covariance
        self._I = np.eye(self.dim_x)
        self._drift_index = np.arange(3, self.dim_x) * (self.dim_x + 1)
        # readings since the last fusion (row 0: the one fused last), the time between them, the
        # time they span; per sample (encoder_rates with dt = 1) joint increments and link
        # angles, of the first _processed samples
        self._readings, self._increments = np.empty((16, 3 * n)), np.empty((16, 3 * n))  # [rad]
        self._steps, self._phi = np.empty(16), np.empty((16, n))  # [s], [rad]
        self._processed = 0
        # module_increments of the first _reckoned samples since the last fusion (the views')
        self._moved, self._reckoned = [0.0] * (3 * n), 0
        self._rows, self._span = 0, 0.0  # [s]
        self._due = False  # the interval spans fusion_interval: fused at the next update
        self._gap = False  # rows are missing inside the interval (base class: gap)
        self._held_until = np.zeros(n)  # [s] modules found slipping are left out until then
        # (D, R) of the intervals in a row whose yaws agreed and positions did not
        self._misplaced_intervals: list[tuple[FloatArray, FloatArray]] = []
        # the pose sensor's recent headings (time [s], unwrapped heading [rad]): the object's
        # turn rate without the wheels (see _turn_rate)
        self._headings: deque[tuple[float, float]] = deque(maxlen=_TURN_SAMPLES)
        if self.initial_pose is not None:
            self._restart_pose(self.initial_pose)
        # the last fusion's U, its duration [s] and its map G_i (for dead reckoning after it)
        self._increment, self._increment_span = np.zeros(3), 0.0
        # U = sum G_i D_i; before the first fusion, the rigid fit of the pivots (the yaw of a
        # module swinging into line at start-up is what slips most)
        self._motion_map = (_slipping_motion(np.zeros((n, 3)), self.nominal, self.P[3:, 3:])[0]
                            if n >= 2 else _reference_maps(self.nominal))
        self._current: tuple[FloatArray, FloatArray] | None = None  # cached (pose, twist)
        self._reported: tuple[FloatArray, FloatArray] | None = None  # cached (positions, std)
        self._difference_maps: dict[tuple[int, ...], FloatArray] = {}  # see _difference_map
        p = self.driven.check_probability if self.driven else self.noise.gate_probability
        self._gates = {m: math.inf if p >= 1.0 else float(chi2.ppf(p, 3 * (m - 1)))
                       for m in range(2, n + 1)}
        self._yaw_gates = {m: math.inf if p >= 1.0 else float(chi2.ppf(p, m - 1))
                           for m in range(2, n + 1)}

    # ---- filter steps ---------------------------------------------------------------------

    def predict(self, encoders: ArrayLike, dt: float) -> None:
        """Store one encoder reading; once the interval spans ``fusion_interval`` it is fused
        by the next :meth:`update` (with the pose sample of this reading, if any)."""
        reading = self.check_encoders(encoders)
        if self._due:  # no update() since the interval closed
            self._fuse()
        if self._rows == 0:  # the first reading only starts the first interval
            self._readings[0], self._rows = reading, 1
            return
        dt = self.check_dt(dt)
        self.advance_clock(dt)
        self._gap = self._gap or self.gap
        if self._rows == self._readings.shape[0]:
            self._readings, self._steps, self._increments, self._phi = (
                np.concatenate([a, np.empty_like(a)])
                for a in (self._readings, self._steps, self._increments, self._phi))
        k = self._rows - 1  # the new sample
        self._readings[k + 1], self._steps[k] = reading, dt
        self._rows, self._span, self._current, self._reported = k + 2, self._span + dt, None, None
        # the cut of estimation.intervals.interval_boundaries (batch and CRLB cut the same)
        self._due = self._span >= self._reach

    def _before_pose_update(self, z: FloatArray | None) -> None:
        """Fuse the encoders up to now: the interval a sample ends, or one that is due."""
        if self._rows > 1 and (z is not None or self._due):
            self._fuse(z)
        self._current = self._reported = None

    def _fuse_pose(self, z: FloatArray, y: FloatArray, S: FloatArray) -> None:
        """One accepted pose sample, ``H = [I 0]``."""
        x, P, R = self.x, self.P, self.R_pose
        # K = P H^T S^-1  (Cholesky: S is SPD while P is)
        K = _spd_solve(S, P[_POSE, :]).T
        # x = x + K y
        self.x = x + K @ y
        # P = (I - K H) P (I - K H)^T + K R K^T, with (I - K H) A = A - K A[:3] (H = [I, 0])
        M = P - K @ P[_POSE, :]
        self.P = M - M[:, _POSE] @ K.T + K @ R @ K.T
        self._reported = None
        self._record_heading(z[2])

    def _pose_innovation(self, z: FloatArray) -> tuple[FloatArray, FloatArray]:
        """:meth:`CasterEstimator._pose_innovation`, on the filter's own copy of ``R``."""
        return pose_residual(z, self.x[_POSE]), self.P[_POSE, _POSE] + self.R_pose

    def finish(self) -> None:
        """The data have ended: fuse an interval still waiting for its :meth:`update`."""
        if self._due:
            self._fuse()

    def _fuse(self, pose: FloatArray | None = None) -> None:
        """Fuse the stored interval in the four steps of the module docstring; ``pose``: the
        sample that ends it, if any (driven wheels check their yaw against it)."""
        interval = self._measure()
        used, fit = self._check_consistency(interval, pose)
        if fit is not None:
            self.x, self.P, W = fit
        else:
            W = interval.prior[2]
        self._propagate_pose(interval, used, W, fit is not None)
        self._next_interval(interval.span)

    # ---- 1. measure -----------------------------------------------------------------------

    def _samples(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The interval's samples ``(increments (K, 3N), phi (K, N), dt (K,))``
        (:func:`~estimation.kinematics.encoder_rates` with ``dt = 1`` of its readings): those
        not computed yet all at once, or the last one or two on floats as the views take them
        (:meth:`_reckon`, the same numbers)."""
        k, done = self._rows - 1, self._processed
        if done < k and self._reckoned == done and k - done <= _FLOAT_SAMPLES:
            self._reckon()
        elif done < k:
            readings = self._readings
            increments, phi = encoder_rates(readings[done:k], readings[done + 1:k + 1], 1.0,
                                            self.noise.steering_offset)
            self._increments[done:k] = increments.reshape(k - done, -1)
            self._phi[done:k] = phi.reshape(k - done, -1)
            self._processed = k
        return self._increments[:k], self._phi[:k], self._steps[:k]

    def _measure(self) -> Interval:
        """The interval's module increments ``D`` and their noise ``R`` (eq. (1))."""
        n, k, span = self.n_casters, self._rows - 1, self._span  # k: samples
        increments, phi, steps = self._samples()
        D, noise = interval_from_samples(self.geometry, increments, phi, steps,
                                         self._readings[: k + 1, 2::3], self.noise)
        R = noise.covariance
        turn = self._turn_rate() * span if self.driven is not None else 0.0  # driven: a gate
        yaw_variance = R[:, 2, 2].copy()
        driven = self.driven
        if driven is not None:
            # the axle's side slip moves the pivot along the link normal n
            normal = np.zeros(phi.shape + (3,))
            normal[..., 0], normal[..., 1] = -np.sin(phi), np.cos(phi)
            dt2 = (driven.lateral_slip_std * self._steps[:k]) ** 2
            R = R + np.einsum("k,kni,knj->nij", dt2, normal, normal)
            # rolling wheels: the yaw row (r / 2d, -r / 2d) at rolling_wheel_std, not the
            # allowance's wheel_rate_std
            g = self.geometry
            per_rate = 2.0 * (g.wheel_radius / (2.0 * g.half_track)) ** 2 * float(
                np.sum(self._steps[:k] ** 2))  # [rad^2 per (rad/s)^2]
            yaw_variance += (driven.rolling_wheel_std**2 - self.noise.wheel_rate_std**2) * per_rate
        prior = _linearisation(self.x[self._positions].reshape(n, 2), D, R)
        return Interval(D, R, prior, yaw_variance, span, turn)

    # ---- 2. check consistency -------------------------------------------------------------

    def _check_consistency(
        self, interval: Interval, pose: FloatArray | None
    ) -> tuple[np.ndarray, Fit | None]:
        """The modules to use and their position update (``None``: no update)."""
        n = self.n_casters
        if n < 2:
            return np.arange(n), None
        if not self.slip_check:
            return np.arange(n), self._fit(np.arange(n), interval, math.inf)[1]
        now = self.clock
        if self._gap:  # the motion across missing rows was not measured: no module is used
            for i in range(n):
                self.reject_encoders(i, now - interval.span, now, MISSING_ROWS)
            self.inconsistent += 1
            return np.arange(0), None
        candidates = self._held_until <= now + 1e-12
        agree = self._agreeing_yaws(interval, candidates)
        verified = self.driven is None or self._yaw_matches_pose(interval, agree, pose)
        if not verified:
            agree[:] = False
        slipping = candidates & ~agree
        used, fit = np.flatnonzero(agree), None
        if used.size >= 2 and verified and self._turns_enough(interval):
            used, fit, left_out = self._consistent_positions(interval, used)
            # every yaw agrees, so nothing slips, yet the positions do not: misplaced
            misplaced = candidates.all() and not slipping.any() and (fit is None or left_out.size)
            if misplaced:
                self._misplaced_intervals.append((interval.D, interval.R))
                if len(self._misplaced_intervals) >= self.restart_after:
                    self._restart_positions()
                    used, fit, left_out = np.arange(n), None, left_out[:0]
            else:
                self._misplaced_intervals.clear()
            slipping[left_out] = True
        if self.driven is not None:
            self._held_until[slipping] = now + self.driven.slip_hold
        left_out = ~candidates | slipping
        if left_out.any():
            self.slipped += int(slipping.sum())
            for i in np.flatnonzero(left_out).tolist():  # recorded for calibrate's report
                self.reject_encoders(i, now - interval.span, now, INCONSISTENT)
        if fit is None and used.size < 2:
            self.inconsistent += 1
        return used, fit

    def _agreeing_yaws(self, interval: Interval, candidates: np.ndarray) -> np.ndarray:
        """The candidates whose own yaw increments agree (chi-square, ``m - 1`` dof): the worst
        is dropped until the rest agree, and the rest must be more than half of all the modules
        (two against two cannot say which pair slips, and two modules agreeing by chance while
        the others are held out say little). No position enters, so a slip cannot pass for a
        misplacement here. On Python floats (a few modules)."""
        yaw, variance = interval.D[:, 2].tolist(), interval.yaw_variance.tolist()
        agree = candidates.tolist()
        while sum(agree) >= 2:
            weight = [a / v for a, v in zip(agree, variance, strict=True)]
            mean = sum(w * y for w, y in zip(weight, yaw, strict=True)) / sum(weight)
            share = [w * (y - mean) ** 2 for w, y in zip(weight, yaw, strict=True)]
            if sum(share) <= self._yaw_gates[sum(agree)]:
                break
            agree[share.index(max(share))] = False
        if 2 * sum(agree) <= self.n_casters:
            return np.zeros(self.n_casters, bool)
        return np.array(agree)

    def _yaw_matches_pose(self, interval: Interval, agree: np.ndarray,
                          pose: FloatArray | None) -> bool:
        """Driven wheels can all report one wrong turn (they scrub together while the object
        stays put), which no comparison between modules sees: their common yaw must match the
        turn the pose sensor saw (the heading innovation of the sample ending the interval,
        chi-square, 1 dof). No sample, no check, no position update."""
        if pose is None or not self._started or agree.sum() == 0:
            return False
        weight = agree / interval.yaw_variance
        yaw = float(weight @ interval.D[:, 2]) / float(weight.sum())
        lag = self.driven.motion_lag_yaw_std * interval.span
        # S = P_heading + R_heading + var(yaw) + lag^2
        S = self.P[2, 2] + self.R_pose[2, 2] + 1.0 / float(weight.sum()) + lag**2
        y = math.remainder(float(pose[2]) - float(self.x[2]) - yaw, 2.0 * math.pi)
        return y * y <= S * self._yaw_gates[2]

    def _record_heading(self, heading: float) -> None:
        """Keep an accepted pose sample's heading, unwrapped against the previous one."""
        if self._headings:
            heading = self._headings[-1][1] + math.remainder(heading - self._headings[-1][1],
                                                             2.0 * math.pi)
        self._headings.append((self.clock, float(heading)))

    def _turn_rate(self) -> float:
        """The object's turn rate from the pose sensor's last headings alone [rad/s]: the
        magnitude of their least-squares slope plus two of its stds (the wheels of a driven
        module can report a turn the object does not make; the sensor cannot). 0 before two
        samples."""
        if len(self._headings) < 2:
            return 0.0
        t, h = np.array(self._headings).T
        t = t - t.mean()
        spread = float(t @ t)
        if spread <= 0.0:
            return 0.0
        slope = float(t @ (h - h.mean())) / spread
        return abs(slope) + 2.0 * self.noise.pose_heading_std / math.sqrt(spread)

    def _turns_enough(self, interval: Interval) -> bool:
        """Whether a driven interval turns enough to update positions (``min_turn_rate``)."""
        driven = self.driven
        return driven is None or interval.turn >= driven.min_turn_rate * interval.span

    def _consistent_positions(
        self, interval: Interval, used: np.ndarray
    ) -> tuple[np.ndarray, Fit | None, np.ndarray]:
        """Eq. (2)'s gate over ``used``, leaving out the module whose removal gives the smallest
        NIS while more than two remain. Returns ``(used, fit or None, left out)``."""
        left_out: list[int] = []
        while True:
            nis, fit = self._fit(used, interval, self._gates[used.size])
            if fit is not None or used.size <= 2:
                return used, fit, np.array(left_out, dtype=int)
            trials = [self._fit(np.delete(used, i), interval, math.inf)[0]
                      for i in range(used.size)]
            worst = int(np.argmin(trials))
            left_out.append(int(used[worst]))
            used = np.delete(used, worst)

    def _restart_positions(self) -> None:
        """Every module agreed on the yaw but not on the positions for :attr:`restart_after`
        intervals in a row: the positions left their variance (a prior that does not cover the
        real placement, or an undetected slip that moved them). Place them again from those
        intervals alone, by least squares of eq. (1) with each interval's ``U`` eliminated,
        under a prior ``RESTART_SCALE`` times as wide as the one that failed (:func:`_place`),
        and forget their correlation with the pose (the pose sensor places their common offset
        again). Counted in :attr:`position_restarts`."""
        positions, covariance = _place(self._misplaced_intervals, self.x[self._positions],
                                       self.nominal.ravel(),
                                       RESTART_SCALE * self.noise.position_prior_std)
        self.x[self._positions] = positions
        self.P[self._positions, :] = self.P[:, self._positions] = 0.0
        self.P[self._positions, self._positions] = covariance
        self.position_restarts += 1
        self._misplaced_intervals.clear()

    # ---- 3. update positions --------------------------------------------------------------

    def _fit(self, used: np.ndarray, interval: Interval, gate: float) -> tuple[float, Fit | None]:
        """Iterated EKF update with eq. (2) over the modules ``used``, if their NIS at the
        current state (chi-square, ``3 (m - 1)`` dof for ``m`` modules) passes ``gate``.
        Returns ``(nis, (x, P, W) or None)``.

        The model is bilinear in ``U`` and the positions, and the first intervals move the
        positions by up to the prior spread: one linearisation at the prior leaves a misfit
        that later intervals see as slip, so an accepted update is relinearised at its own
        result (Gauss-Newton) until the positions move by less than ``_CONVERGED``.
        """
        D, prior = interval.D, interval.prior
        x_hat, P, R = self.x, self.P, prior[3]
        ref, others = used[-1], used[:-1]
        m = others.size
        # H = Uw E: d(u_i - u_ref)/d(a, b) = Uw [[0, -1], [1, 0], [0, 0]] (+ for i, - for ref)
        E = self._difference_map(used)
        PE = P[:, self._positions] @ E.T
        EPE = E @ PE[self._positions]
        x_lin, (u, Q, W, _) = x_hat, prior
        for iteration in range(_MAX_ITERATIONS):
            if iteration:
                u, Q, W, _ = _linearisation(x_lin[self._positions].reshape(-1, 2), D, R)
            # linearisation point of Uw: the weighted mean of these modules
            Wu = W[used]
            w = dposv(Wu.sum(axis=0), np.einsum("nij,nj->i", Wu, u[used]))[1][2]
            # y = z - h(x_hat) to first order about x_lin: (u_i - u_ref) - H (x_hat - x_lin)
            y = (u[others] - u[ref]).ravel()
            if iteration:
                y -= w * (E @ (x_hat[self._positions] - x_lin[self._positions]))
            # R = blockdiag(Q_i) + Q_ref in every block (u_ref is common to all differences)
            Rd = np.empty((m, 3, m, 3))
            Rd[...] = Q[ref][:, None, :]  # np.tile(Q[ref], (m, m)), cheaper
            Rd.reshape(-1)[_block_diagonal(m)] += Q[others].ravel()
            # S = H P H^T + R;  [K^T, S^-1 y] = S^-1 [H P, y]  (Cholesky: S is SPD while P is)
            PHT = w * PE
            rhs = np.empty((3 * m, self.dim_x + 1))
            rhs[:, :-1], rhs[:, -1] = PHT.T, y
            _, solution, info = dposv(w * w * EPE + Rd.reshape(3 * m, -1), rhs, overwrite_b=True)
            if info != 0:
                raise np.linalg.LinAlgError(f"innovation covariance S not positive definite "
                                            f"({info})")
            if not iteration:
                # NIS = y^T S^-1 y at the current state: the consistency check
                nis = float(y @ solution[:, -1])
                if nis > gate:
                    return nis, None
            # x = x_hat + K y
            x_next = x_hat + PHT @ solution[:, -1]
            step = np.abs(x_next[self._positions] - x_lin[self._positions]).max()
            x_lin = x_next
            if step < _CONVERGED:
                break
        # P = P - K S K^T = P - P H^T S^-1 H P, symmetrised
        P = P - PHT @ solution[:, :-1]
        return nis, (x_lin, 0.5 * (P + P.T), W)

    def _difference_map(self, used: np.ndarray) -> FloatArray:
        """``E`` with ``H = Uw E`` for the differences of the modules ``used`` (``(3 (m - 1),
        2N)``, entries +-1), built once per set."""
        key = tuple(used.tolist())
        E = self._difference_maps.get(key)
        if E is None:
            E = self._difference_maps[key] = difference_map(key, self.n_casters)
        return E

    # ---- 4. propagate the pose ------------------------------------------------------------

    def _propagate_pose(self, interval: Interval, used: np.ndarray, W: FloatArray,
                        updated: bool) -> None:
        """Eqs. (3), (4): the interval's motion from the modules used, the pose moved by it."""
        n, D = self.n_casters, interval.D
        positions = self.x[self._positions].reshape(n, 2)
        if n >= 2 and used.size < 2 and not updated:
            # no two modules agree: U from the pivots alone, noise from their scatter
            G, U, cov_u = _slipping_motion(D, positions, self.P[self._positions, self._positions])
            gamma = np.zeros((3, 2 * n))
        else:
            # U = sum L_i u_i = sum L_i A_i^-1 D_i, L_i = (sum W)^-1 W_i over the modules used;
            # cov(U) = (sum W)^-1: one Cholesky solve for both
            m, weights = used.size, W[used]
            rhs = np.empty((3, 3 * (m + 1)))
            rhs[:, :3] = _EYE3
            rhs[:, 3:] = weights.transpose(1, 0, 2).reshape(3, -1)
            solved = _spd_solve(weights.sum(axis=0), rhs)
            cov_u, L_used = solved[:, :3], solved[:, 3:].reshape(3, m, 3).transpose(1, 0, 2)
            if m == n:
                L = L_used
            else:
                L = np.zeros((n, 3, 3))
                L[used] = L_used
            G = L @ _reference_maps(positions)
            U = np.einsum("nij,nj->i", G, D)
            # Gamma = d U / d positions: L_i d u_i / d(a_i, b_i) = L_i Uw [[0, -1], [1, 0], [0, 0]]
            gamma = np.empty((3, n, 2))
            gamma[:, :, 0], gamma[:, :, 1] = U[2] * L[:, :, 1].T, -U[2] * L[:, :, 0].T
            gamma = gamma.reshape(3, -1)
        if self.driven is not None:
            lag = np.array([self.driven.motion_lag_std] * 2 + [self.driven.motion_lag_yaw_std])
            cov_u = cov_u + np.diag((lag * interval.span) ** 2)
        if self._started:
            pose, F, B = integrate_pose_step(self.x[_POSE], U, 1.0)
            T = self._I.copy()
            T[_POSE, _POSE], T[_POSE, 3:] = F, -B @ gamma
            # x = f(x, U);  P = T P T^T + B cov(U) B^T
            self.x[_POSE] = pose
            P = T @ self.P @ T.T
            P[_POSE, _POSE] += B @ cov_u @ B.T
            self.P = P
        self.P.flat[self._drift_index] += self.noise.position_drift_std**2 * interval.span
        self._increment, self._increment_span, self._motion_map = U, interval.span, G

    def _next_interval(self, span: float) -> None:
        """The last reading starts the next interval."""
        n = self.n_casters
        self._readings[0] = self._readings[self._rows - 1]
        self._rows, self._span, self._moved = 1, 0.0, [0.0] * (3 * n)
        self._current = self._reported = None
        self._processed = self._reckoned = 0
        self._due = self._gap = False
        self.fusions += 1

    def _restart_pose(self, z: FloatArray) -> None:
        """Take the pose from the sample: uncertainty R, uncorrelated with the rest."""
        self.x[_POSE] = z
        self.P[_POSE, :] = self.P[:, _POSE] = 0.0
        self.P[_POSE, _POSE] = self.R_pose
        self._started = True
        self._reported = None
        self._record_heading(z[2])

    def _reckon(self) -> None:
        """Add the samples not yet summed to :attr:`_moved`, on Python floats
        (:func:`~estimation.kinematics.module_increment_step`; cheaper than numpy for one or
        two samples between two reads of the views)."""
        k, offset = self._rows - 1, self.noise.steering_offset
        previous = self._readings[self._reckoned].tolist()
        for j in range(self._reckoned, k):
            current = self._readings[j + 1].tolist()
            moved, increments, phi = module_increment_step(self.geometry, previous, current,
                                                           offset)
            self._moved = [a + b for a, b in zip(self._moved, moved, strict=True)]
            if j >= self._processed:
                self._increments[j], self._phi[j] = increments, phi
            previous = current
        self._reckoned = self._processed = k

    def _dead_reckoned(self) -> tuple[FloatArray, FloatArray]:
        """``(pose, twist)`` now: the last fusion's pose moved by the readings since, through
        the last fusion's map from module increments to ``U`` (its positions and weights)."""
        if self._current is None:
            U, span, pose = self._increment, self._increment_span, self.x[_POSE].tolist()
            if self._rows >= 2:
                self._reckon()
                D = np.array(self._moved).reshape(-1, 3)  # module_increments since the fusion
                U, span = np.einsum("nij,nj->i", self._motion_map, D), self._span
                pose = integrate_pose_floats(pose, U.tolist(), 1.0)
            if self._started:
                pose[2] = wrap_angle_float(pose[2])
                pose = np.array(pose)
            else:
                pose = np.full(3, np.nan)
            self._current = pose, (U / span if span > 0 else np.zeros(3))
        return self._current

    # ---- views ----------------------------------------------------------------------------

    def _reported_positions(self) -> tuple[FloatArray, FloatArray]:
        """``(positions, std)``, each ``(N, 2)``, as reported: a caster whose std exceeds
        :attr:`DrivenWheels.report_after` of the prior in either coordinate is reported at its
        nominal position with the prior std. Computed once between two filter steps (both views
        read it), on Python floats (a few casters)."""
        if self._reported is None:
            n, prior = self.n_casters, self.noise.position_prior_std
            positions = self.x[self._positions].tolist()
            # math.sqrt is numpy's correctly rounded sqrt; numpy's own for what it refuses
            std = [math.sqrt(v) if v >= 0.0 else float(np.sqrt(v))
                   for v in self.P.diagonal()[self._positions].tolist()]
            driven = self.driven
            if driven is not None:
                limit, nominal = driven.report_after * prior, self.nominal.ravel().tolist()
                for i in range(0, 2 * n, 2):
                    a, b = std[i], std[i + 1]
                    # numpy's max of the pair above the limit (a NaN max is not)
                    if (a > limit or b > limit) and a == a and b == b:
                        positions[i], positions[i + 1] = nominal[i], nominal[i + 1]
                        std[i] = std[i + 1] = prior
            self._reported = (np.array(positions).reshape(n, 2), np.array(std).reshape(n, 2))
        return self._reported

    @property
    def positions(self) -> FloatArray:
        return self._reported_positions()[0].copy()

    @property
    def position_std(self) -> FloatArray:
        return self._reported_positions()[1].copy()

    @property
    def position_covariance(self) -> FloatArray:
        """``(2N, 2N)`` full covariance of ``positions.ravel()`` [m^2]."""
        return self.P[self._positions, self._positions].copy()

    @property
    def pose(self) -> FloatArray:
        """World pose now (dead-reckoned since the last fusion), heading wrapped to (-pi, pi];
        NaN before the first pose sample."""
        return self._dead_reckoned()[0].copy()

    @property
    def twist(self) -> FloatArray:
        """Mean object-frame twist since the last fusion (of the last fused interval just after
        one) [m/s, m/s, rad/s]."""
        return self._dead_reckoned()[1].copy()


def _spd_solve(A: FloatArray, B: FloatArray) -> FloatArray:
    """``A^-1 B`` for a symmetric positive definite ``A``, by Cholesky (LAPACK's ``dposv``,
    cheaper than numpy's general solve on small systems); numpy's solve where the factorisation
    fails."""
    _, solution, info = dposv(A, B)
    return solution if info == 0 else np.linalg.solve(A, B)


@functools.cache
def _block_diagonal(m: int) -> np.ndarray:
    """Flat indices of the diagonal blocks ``[i, :, i, :]`` of an ``(m, 3, m, 3)`` array."""
    return np.ravel_multi_index(np.ix_(range(m), range(3), range(m), range(3)),
                                (m, 3, m, 3))[np.arange(m), :, np.arange(m), :].ravel()


def difference_map(used: Sequence[int], n_casters: int) -> FloatArray:
    """``E`` with ``H = Uw E``: the position derivative of the differences ``u_i - u_ref`` of
    the modules ``used`` (the last is the reference), ``(3 (m - 1), 2N)``, entries +-1."""
    ref, others = used[-1], np.array(used[:-1], dtype=np.int64)
    rows = 3 * np.arange(others.size)
    E = np.zeros((3 * others.size, 2 * n_casters))
    E[rows, 1 + 2 * others], E[rows + 1, 2 * others] = -1.0, 1.0
    E[rows, 1 + 2 * ref], E[rows + 1, 2 * ref] = 1.0, -1.0
    return E


def _linearisation(
    positions: FloatArray, D: FloatArray, R: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """What the modules say about ``U`` if they sit at ``positions``: ``(u, Q, W, R)`` with
    ``u_i = A_i^-1 D_i`` ``(N, 3)``, its noise ``Q_i = A_i^-1 R_i A_i^-T`` and weight
    ``W_i = Q_i^-1`` ``(N, 3, 3)``, and the increments' own noise ``R``."""
    a_inv = _reference_maps(positions)
    Q = a_inv @ R @ a_inv.transpose(0, 2, 1)
    return np.einsum("nij,nj->ni", a_inv, D), Q, np.linalg.inv(Q), R


def _place(
    intervals: list[tuple[FloatArray, FloatArray]],
    start: FloatArray,
    nominal: FloatArray,
    prior_std: float,
    iterations: int = 3,
) -> tuple[FloatArray, FloatArray]:
    """Positions from a few intervals alone, under the prior: ``(positions (2N,), covariance
    (2N, 2N))``.

    ``u_i = A_i^-1 D_i = D_i + M p_i`` with ``M = [[0, Uw], [-Uw, 0], [0, 0]]`` is linear in
    the positions, and every module measures the same ``U`` (eq. (1)). With ``U`` eliminated by
    its weighted mean, each interval adds ``M^T Pi^T W Pi M`` to the information (``W``: the
    modules' weights, ``Pi = I - 1 L``, ``L_j = (sum W)^-1 W_j``); the weights depend on the
    positions through the lever arms, so the solve is repeated at its own result.
    """
    n = nominal.size // 2
    positions = np.array(start, dtype=float)
    for _ in range(iterations):
        information = np.eye(2 * n) / prior_std**2
        vector = nominal / prior_std**2
        for D, R in intervals:
            _, _, W, _ = _linearisation(positions.reshape(n, 2), D, R)
            L = np.linalg.solve(W.sum(axis=0), W)  # (N, 3, 3): (sum W)^-1 W_j
            Pi = np.eye(3 * n) - np.tile(L.transpose(1, 0, 2).reshape(3, 3 * n), (n, 1))
            weight = np.zeros((3 * n, 3 * n))
            for i in range(n):
                weight[3 * i:3 * i + 3, 3 * i:3 * i + 3] = W[i]
            # the lever arm turns with the interval's one yaw, not each module's noisy reading
            # of it (that noise is in W; in M it would make the common offset look observed)
            yaw = float(np.sum(D[:, 2] / R[:, 2, 2]) / np.sum(1.0 / R[:, 2, 2]))
            M = np.zeros((3 * n, 2 * n))
            M[0::3, 1::2][np.arange(n), np.arange(n)] = yaw
            M[1::3, 0::2][np.arange(n), np.arange(n)] = -yaw
            projected = Pi.T @ weight @ Pi
            information += M.T @ projected @ M
            vector -= M.T @ projected @ D.ravel()
        covariance = np.linalg.inv(information)
        positions = covariance @ vector
    return positions, 0.5 * (covariance + covariance.T)


def pivot_maps(positions: FloatArray) -> FloatArray:
    """The map ``G`` of :func:`pivot_fit` (it depends on the positions alone): ``(N, 3, 3)``
    for ``(N, 2)`` positions [m], N >= 2, leading axes carried through. With
    ``q_i = p_i - mean p``: ``G_i[2, :2] = (J q_i)^T / sum |q|^2`` and
    ``G_i[:2, :2] = I / n - (J mean p) G_i[2, :2]``; the modules' own yaw increments get no
    weight."""
    n = positions.shape[-2]
    # entry by entry (numpy's small-matrix products cost a call per matrix over many envs)
    px, py = positions[..., 0], positions[..., 1]
    cx, cy = px.sum(axis=-1, keepdims=True) / n, py.sum(axis=-1, keepdims=True) / n
    tx, ty = cy - py, px - cx  # J q_i
    spread = (tx * tx + ty * ty).sum(axis=-1, keepdims=True)
    G = np.zeros(positions.shape[:-1] + (3, 3))
    G[..., 2, 0], G[..., 2, 1] = tx / spread, ty / spread
    G[..., 0, 0], G[..., 0, 1] = 1.0 / n + cy * G[..., 2, 0], cy * G[..., 2, 1]
    G[..., 1, 0], G[..., 1, 1] = -cx * G[..., 2, 0], 1.0 / n - cx * G[..., 2, 1]
    return G


def pivot_fit(D: FloatArray, positions: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The rigid motion closest in least squares to the modules' pivot displacements.

    ``D_i[:2] = (Ux, Uy) + Uw J p_i`` over the pivots, the modules' own yaw increments left
    out: ``Uw = sum (J q_i) . D_i / sum |q_i|^2`` with ``q_i = p_i - mean p``, ``(Ux, Uy) =
    mean D - Uw J mean p``.

    Returns ``(G, U, r)`` with ``U = sum G_i D_i`` (``G``: ``(N, 3, 3)``, :func:`pivot_maps`)
    and the residuals ``r_i = D_i[:2] - (Ux, Uy) - Uw J p_i`` ``(N, 2)`` [m], for ``(N, 3)``
    increments ``D`` and ``(N, 2)`` positions [m], N >= 2. Leading axes (many envs'
    intervals) carry through: ``(..., N, 3)`` and ``(..., N, 2)`` give ``(..., N, 3, 3)``,
    ``(..., 3)``, ``(..., N, 2)``.
    """
    G = pivot_maps(positions)
    Dx, Dy = D[..., 0], D[..., 1]
    U = np.empty(D.shape[:-2] + (3,))
    for j in range(3):
        U[..., j] = (G[..., j, 0] * Dx + G[..., j, 1] * Dy).sum(axis=-1)
    Uw = U[..., 2:]  # r_i = D_i[:2] - Uxy - Uw J p_i,  J p_i = (-py, px)
    r = np.empty(positions.shape)
    r[..., 0] = Dx - U[..., :1] + Uw * positions[..., 1]
    r[..., 1] = Dy - U[..., 1:2] - Uw * positions[..., 0]
    return G, U, r


def _slipping_motion(
    D: FloatArray, positions: FloatArray, P_positions: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``U`` of an interval whose modules disagree, from the pivot displacements alone.

    A slipping module's own yaw increment is what slips most (its wheels' difference over the
    half track), and ``u_i`` carries it times the lever arm, so here ``U`` is the
    :func:`pivot_fit`. Its noise: the residual scatter, as if the modules' slips were fully
    correlated (N times the independent figure; modules fighting each other err together),
    plus the scatter of the modules' own yaw increments about ``Uw`` (slipping wheels can move
    the pivots consistently with a wrong turn, which the fit cannot see), plus the mean
    position's uncertainty through ``Uw``. The positions are not coupled to the pose through
    this interval.

    Returns ``(G, U, cov_U)`` with ``U = sum G_i D_i`` (``G``: ``(N, 3, 3)``) for ``(N, 3)``
    increments ``D`` (N >= 2), ``(N, 2)`` positions [m] and their ``(2N, 2N)`` covariance.
    """
    n = positions.shape[0]
    G, U, residual = pivot_fit(D, positions)
    var = float(np.sum(residual**2)) / max(2 * n - 3, 1)
    cov_u = n * var * np.einsum("nij,nkj->ik", G[:, :, :2], G[:, :, :2])
    # the modules' own yaw increments bound how wrong a rigid fit of slipping pivots may turn
    cov_u[2, 2] += float(np.sum((D[:, 2] - U[2]) ** 2)) / (n - 1)
    mean_map = (np.arange(2 * n) % 2 == np.arange(2)[:, None]) / n  # np.tile(np.eye(2) / n, ..)
    turn_w = U[2] * _TURN
    cov_u[:2, :2] += turn_w @ mean_map @ P_positions @ mean_map.T @ turn_w.T
    return G, U, cov_u


def _reference_maps(positions: FloatArray) -> FloatArray:
    """``A_i^-1`` per module, ``(N, 3, 3)``: module increment -> reference point increment.

    ``A(a, b) U = (Ux - Uw b, Uy + Uw a, Uw)`` (the rigid-body lever arm of eq. (1),
    integrated over the interval), so ``A^-1 D = (Dx + Dw b, Dy - Dw a, Dw)``.
    """
    out = np.zeros((positions.shape[0], 3, 3))
    out[:, 0, 0] = out[:, 1, 1] = out[:, 2, 2] = 1.0
    out[:, 0, 2], out[:, 1, 2] = positions[:, 1], -positions[:, 0]
    return out
