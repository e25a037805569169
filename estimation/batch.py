"""Offline reference estimator: maximum-likelihood caster positions from a whole log.

The model (unknowns, residuals, noise) is :mod:`estimation.batch_model`: the filters' interval
measurements (:mod:`estimation.intervals`) with the boundary readings shared by consecutive
intervals modelled exactly, so its optimum is the reference and its covariance the Cramer-Rao
bound of that model at the estimate.

Solver: variable projection. ``scipy.optimize.least_squares`` (MINPACK's Levenberg-Marquardt)
runs over the 2N positions only; for each trial ``p`` the nuisance (boundary poses and boundary
readings' errors) is solved by Gauss-Newton with a sparse banded factorisation (O(L)), and the
reduced Jacobian is ``(I - P_n) J_p`` (Kaufman), the same Schur complement that gives the
covariance and the Cramer-Rao bound. The outer problem has 2N unknowns and converges in a handful
of iterations, each costing a few banded factorisations; handing all the unknowns to
``least_squares`` would leave only its iterative sparse path on a chain-conditioned system.

What is left out, re-solved until it is stable:

* module-intervals whose yaw increments disagree with the other modules'
  (:func:`estimation.faults.inconsistent_yaw`: a wheel that slipped, jumped or froze; no
  position is needed to see it) and intervals holding rows missing from the log, from the start;
* then module-intervals whose whitened residual exceeds ``NoiseModel.gate`` (3 dof) at the
  solution, and pose samples likewise (a left-out sample or interval comes back if the new
  solution explains it). Missing pose rows simply have no residual.

Left-out module-intervals are reported per caster with times
(:attr:`~estimation.base.CasterEstimator.rejected_encoders`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from estimation.base import CasterEstimator, NoiseModel
from estimation.batch_model import (
    LEFT_OUT_WEIGHT,
    BatchProblem,
    Marginal,
    WhitenedSystem,
    factorise,
    full_nuisance,
    interval_displacement,
    marginalise,
    problem_from_log,
    whitened_system,
)
from estimation.faults import MISSING_ROWS, inconsistent_yaw, merge_intervals
from estimation.intervals import FUSION_INTERVAL
from estimation.kinematics import CasterGeometry, FloatArray, wrap_angle
from estimation.logio import CalibrationLog

MAX_PASSES = 6
"""Solve / reject passes before the rejected pose set must have settled."""
MAX_ITERATIONS = 100
"""Outer (position) residual evaluations per pass."""


@dataclass(frozen=True)
class BatchResult:
    """Outcome of :func:`batch_estimate`.

    Attributes:
        positions: ``(N, 2)`` estimated caster positions [m].
        position_std: ``(N, 2)`` their standard deviations [m].
        covariance: ``(2N, 2N)`` covariance of ``positions.ravel()`` [m^2].
        initial_pose: ``(3,)`` estimated pose at the first row.
        rows: ``(L + 1,)`` log rows of the interval boundaries (the first and the last row, every
            pose row, at least every ``fusion_interval``).
        poses: ``(L + 1, 3)`` estimated pose at those rows (heading not wrapped).
        twists: ``(L, 3)`` mean object-frame twist of every interval, ``U / duration``.
        state_covariance: ``(3 + 2N, 3 + 2N)`` covariance of (last pose, positions).
        encoder_rms: RMS whitened encoder residual per interval measurement value, in the metric
            of their banded covariance (about ``sqrt(1 - 1/N)`` when the noise model holds: the
            poses absorb 3 of the 3N values of each interval).
        pose_rms: RMS whitened residual of the pose samples used (about 1 likewise).
        cost: half the sum of squared whitened residuals.
        rejected_rows: log rows whose pose sample was rejected as an outlier.
        left_out: ``(L, N)`` bool, the module-intervals left out of the solution.
        gap: ``(L,)`` bool, the intervals that hold rows missing from the log (left out).
        iterations: outer least-squares iterations (Jacobian evaluations) over all passes.
        passes: solve / reject passes.
    """

    positions: FloatArray
    position_std: FloatArray
    covariance: FloatArray
    initial_pose: FloatArray
    rows: NDArray[np.int64]
    poses: FloatArray
    twists: FloatArray
    state_covariance: FloatArray
    encoder_rms: float
    pose_rms: float
    cost: float
    rejected_rows: NDArray[np.int64]
    left_out: NDArray[np.bool_]
    gap: NDArray[np.bool_]
    iterations: int
    passes: int


def batch_estimate(
    log: CalibrationLog,
    geometry: CasterGeometry,
    nominal: ArrayLike,
    noise: NoiseModel | None = None,
    initial_pose: ArrayLike | None = None,
    fusion_interval: float = FUSION_INTERVAL,
) -> BatchResult:
    """Maximum-likelihood caster positions of a whole log (the reference optimum).

    Args:
        log: the calibration log (at least two rows and one sensor row).
        geometry: caster dimensions.
        nominal: ``(N, 2)`` nominal positions [m], the prior mean and the starting point.
        noise: the noise model (the filters' defaults when ``None``).
        initial_pose: a known pose at row 0, used as one more pose sample.
        fusion_interval: longest encoder interval [s]
            (:func:`~estimation.intervals.interval_boundaries`).

    Returns:
        The estimate, its covariance and the residual statistics.
    """
    noise = noise if noise is not None else NoiseModel()
    problem = problem_from_log(log, geometry, nominal, noise, initial_pose, fusion_interval)
    faulty, _ = inconsistent_yaw(problem.measured[..., 2], problem.yaw_variance,
                                 noise.gate_probability)
    faulty |= problem.gap[:, None]
    used = ~faulty
    solver = _Solver(problem.leaving_out(used), _interpolated_poses(log.t, problem))
    keep = np.ones(problem.pose_index.size, bool)
    p = problem.nominal.ravel().copy()
    iterations = passes = 0
    while True:
        passes += 1
        p, used_now = _least_squares(solver, p, keep)
        iterations += used_now
        solver.residual(p, keep)
        nis = (solver.pose_residuals(p) ** 2).sum(axis=1)
        new_keep = nis <= noise.gate
        new_used = ~faulty & (solver.interval_nis(p) <= noise.gate)
        stable = np.array_equal(new_keep, keep) and np.array_equal(new_used, used)
        if stable or passes == MAX_PASSES:
            break
        if not new_keep.any():
            raise ValueError("every pose sample disagrees with the encoders (rejected as an "
                             "outlier): check the log's units and the geometry")
        keep, used = new_keep, new_used
        solver.set_problem(problem.leaving_out(used))
    return solver.result(p, keep, iterations, passes)


def _least_squares(
    solver: _Solver, p: FloatArray, keep: NDArray[np.bool_]
) -> tuple[FloatArray, int]:
    """Minimise the projected cost over the positions from ``p`` (MINPACK's Levenberg-Marquardt
    on the reduced residual and Jacobian); returns the optimum and the number of Jacobian
    evaluations. Stops when a step moves the positions by less than 1e-10 of their size
    (sub-nanometre) or lowers the cost by less than 1e-10 of it."""
    found = least_squares(lambda q: solver.residual(q, keep).copy(), p,
                          jac=lambda q: solver.jacobian(q, keep), method="lm", xtol=1e-10,
                          ftol=1e-10, gtol=1e-12, max_nfev=MAX_ITERATIONS)
    solver.residual(found.x, keep)  # leave the solver at the optimum
    return found.x, int(found.njev)


class _Solver:
    """Variable projection: the nuisance (boundary poses and readings' errors) solved by banded
    Gauss-Newton for each trial position vector."""

    def __init__(self, problem: BatchProblem, poses: FloatArray) -> None:
        self.problem = problem
        self.nuisance = full_nuisance(problem, poses)
        self._key: tuple[bytes, bytes] | None = None
        self._system: WhitenedSystem | None = None
        self._marginal: Marginal | None = None

    def _solve_poses(self, p: FloatArray, keep: NDArray[np.bool_]) -> None:
        key = (p.tobytes(), keep.tobytes())
        if key == self._key:
            return
        nuisance = self.nuisance
        system = whitened_system(self.problem, p, nuisance, keep)
        cost = system.residual @ system.residual
        for _ in range(50):
            factor = factorise(system)
            # Gauss-Newton on the nuisance: (Jn^T Jn) step = -Jn^T e, halved while the cost rises.
            step = -factor.solve(system.jn.T @ system.residual).reshape(nuisance.shape)
            for _halving in range(30):
                trial = whitened_system(self.problem, p, nuisance + step, keep)
                trial_cost = trial.residual @ trial.residual
                if trial_cost <= cost * (1 + 1e-12):
                    break
                step *= 0.5
            nuisance, system = nuisance + step, trial
            converged = cost - trial_cost <= 1e-10 * cost or np.abs(step[:, :3]).max() < 1e-12
            cost = trial_cost
            if converged:
                break
        self.nuisance, self._system, self._marginal = nuisance, system, marginalise(system)
        self._key = key

    def set_problem(self, problem: BatchProblem) -> None:
        """Go on from the current nuisance with other module-intervals left out."""
        self.problem, self._key = problem, None

    def residual(self, p: FloatArray, keep: NDArray[np.bool_]) -> FloatArray:
        self._solve_poses(p, keep)
        return self._system.residual

    def interval_nis(self, p: FloatArray) -> FloatArray:
        """``(L, N)`` squared whitened residual of every module-interval at the current
        nuisance, with the full weight of those left out (so they can come back)."""
        problem = self.problem
        scale = np.where(problem.used, 1.0, 1.0 / LEFT_OUT_WEIGHT)
        system = whitened_system(problem, p, self.nuisance, prior=False)
        e = system.residual[:problem.duration.size * problem.n_casters * 3]
        return (e.reshape(-1, problem.n_casters, 3) ** 2).sum(axis=2) * scale**2

    def jacobian(self, p: FloatArray, keep: NDArray[np.bool_]) -> FloatArray:
        """Kaufman's reduced Jacobian ``Jp - Jn (Jn^T Jn)^-1 Jn^T Jp``."""
        self._solve_poses(p, keep)
        return self._system.jp - self._system.jn @ self._marginal.coupling

    def pose_residuals(self, p: FloatArray) -> FloatArray:
        """``(M, 3)`` whitened residuals of ALL pose samples at the current poses."""
        everything = np.ones(self.problem.pose_index.size, bool)
        system = whitened_system(self.problem, p, self.nuisance, everything, prior=False)
        return system.residual[system.n_encoder:].reshape(-1, 3)

    def result(
        self, p: FloatArray, keep: NDArray[np.bool_], iterations: int, passes: int
    ) -> BatchResult:
        self._solve_poses(p, keep)
        system, marginal, problem = self._system, self._marginal, self.problem
        covariance = np.linalg.inv(marginal.information)
        covariance = 0.5 * (covariance + covariance.T)
        start = problem.block * (problem.n_boundaries - 1)
        last = slice(start, start + 3)
        unit = np.zeros((problem.block * problem.n_boundaries, 3))
        unit[last] = np.eye(3)
        # Joint covariance of (last pose, p): [[Hnn^-1 + Y C Y^T, -Y C], [-C Y^T, C]] restricted.
        y = marginal.coupling[last]
        state = np.empty((3 + p.size, 3 + p.size))
        state[:3, :3] = marginal.solve(unit)[last] + y @ covariance @ y.T
        state[:3, 3:] = -y @ covariance
        state[3:, :3] = state[:3, 3:].T
        state[3:, 3:] = covariance
        e = system.residual
        e_enc, e_pose = e[:system.n_encoder], e[system.n_encoder:system.n_encoder + system.n_pose]
        poses = self.nuisance[:, :3]
        twists = interval_displacement(poses[:-1], poses[1:]) / problem.duration[:, None]
        rejected = np.unique(problem.rows[problem.pose_index[~keep]])
        measured = int(problem.used.sum()) * 3
        return BatchResult(
            positions=p.reshape(-1, 2).copy(),
            position_std=np.sqrt(np.diag(covariance)).reshape(-1, 2),
            covariance=covariance,
            initial_pose=poses[0].copy(),
            rows=problem.rows.copy(),
            poses=poses.copy(),
            twists=twists,
            state_covariance=state,
            encoder_rms=float(np.sqrt(np.sum(e_enc**2) / measured)),
            pose_rms=float(np.sqrt(np.mean(e_pose**2))) if e_pose.size else math.nan,
            cost=float(0.5 * e @ e),
            rejected_rows=rejected,
            left_out=~problem.used,
            gap=problem.gap.copy(),
            iterations=iterations,
            passes=passes,
        )


def _interpolated_poses(t: FloatArray, problem: BatchProblem) -> FloatArray:
    """Starting poses at the boundary rows: the pose samples interpolated linearly in time
    (heading unwrapped), held constant beyond the first and last sample."""
    order = np.argsort(problem.pose_index, kind="stable")
    rows, pose = problem.rows[problem.pose_index[order]], problem.pose[order].copy()
    pose[:, 2] = np.unwrap(pose[:, 2])
    return np.column_stack([np.interp(t[problem.rows], t[rows], pose[:, j]) for j in range(3)])


class BatchEstimator(CasterEstimator):
    """The batch optimum behind the online-estimator interface, so every front end treats all
    estimators alike.

    :meth:`predict` and :meth:`update` only store the log; the views solve the whole log with
    :func:`batch_estimate` on first access after new data and cache the solution. Until the log
    holds two rows and a pose sample the views return the prior (nominal positions,
    ``position_prior_std``). There are no innovations: ``y`` and ``nis`` stay NaN, and
    ``rejected`` counts the pose samples the latest solution rejected, and
    ``rejected_pose_times`` / ``rejected_encoders`` say which, with times. The state is
    ``x = (x, y, Phi, a_0, b_0, ..., a_{N-1}, b_{N-1})`` at the last row, ``P`` its covariance.

    Args:
        geometry: caster dimensions.
        nominal: ``(N, 2)`` nominal caster positions [m], the prior mean.
        noise: sensor and prior assumptions.
        initial_pose: a known pose at the first row, used as one more pose sample.
    """

    name = "batch"
    online = False
    leaves_out_faults = True

    def __init__(
        self,
        geometry: CasterGeometry,
        nominal: ArrayLike,
        noise: NoiseModel | None = None,
        initial_pose: ArrayLike | None = None,
    ) -> None:
        super().__init__(geometry, nominal, noise=noise, initial_pose=initial_pose)
        self._t: list[float] = []
        self._encoders: list[FloatArray] = []
        self._poses: list[FloatArray] = []
        self._result: BatchResult | None = None

    def predict(self, encoders: ArrayLike, dt: float) -> None:
        self.encoder_step(encoders, dt)  # checks the reading and dt
        self._t.append(self.clock)
        self._encoders.append(self._last_encoders)
        self._poses.append(np.full(3, np.nan))
        self._result = None

    def update(self, pose: ArrayLike | None) -> bool:
        if pose is None:
            return False
        if not self._t:
            raise ValueError("update() called before the first predict(): no encoder row to "
                             "attach the pose to")
        self._poses[-1] = self.check_pose(pose)
        self._result = None
        return True

    @property
    def log(self) -> CalibrationLog:
        """The data stored so far, as a calibration log."""
        n = 3 * self.n_casters
        return CalibrationLog(t=np.array(self._t), encoders=np.array(self._encoders).reshape(-1, n),
                              pose=np.array(self._poses).reshape(-1, 3))

    @property
    def result(self) -> BatchResult | None:
        """The solution of the data so far (``None`` while there is too little data)."""
        solvable = len(self._t) >= 2 and (self.initial_pose is not None
                                          or any(np.isfinite(p[0]) for p in self._poses))
        if self._result is None and solvable:
            self._result = batch_estimate(self.log, self.geometry, self.nominal, self.noise,
                                          self.initial_pose)
            self._record_rejections(self._result)
        return self._result

    def _record_rejections(self, result: BatchResult) -> None:
        """What the latest solution left out, on the clock (the log time since the first row)."""
        t = np.array(self._t)
        self.rejected = int(result.rejected_rows.size)
        self.rejected_pose_times = t[result.rejected_rows].tolist()
        self.rejected_encoders = []
        times = t[result.rows]
        gap = result.left_out & result.gap[:, None]
        for fault in sorted(merge_intervals(result.left_out & ~gap, times)
                            + merge_intervals(gap, times, reason=MISSING_ROWS),
                            key=lambda f: (f.start, f.caster)):
            self.reject_encoders(fault.caster, fault.start, fault.end, fault.reason)

    @property
    def positions(self) -> FloatArray:
        result = self.result
        return self.nominal.copy() if result is None else result.positions.copy()

    @property
    def position_std(self) -> FloatArray:
        result = self.result
        if result is None:
            return np.full((self.n_casters, 2), self.noise.position_prior_std)
        return result.position_std.copy()

    @property
    def position_covariance(self) -> FloatArray:
        return self.P[3:, 3:].copy()

    @property
    def pose(self) -> FloatArray:
        result = self.result
        if result is not None:
            pose = result.poses[-1].copy()
            pose[2] = wrap_angle(pose[2])
            return pose
        known = [p for p in self._poses if np.isfinite(p[0])]
        return known[-1].copy() if known else (
            np.full(3, np.nan) if self.initial_pose is None else self.initial_pose.copy())

    @property
    def twist(self) -> FloatArray:
        result = self.result
        return np.zeros(3) if result is None else result.twists[-1].copy()

    @property
    def x(self) -> FloatArray:
        """``(3 + 2N,)`` last pose and positions."""
        return np.concatenate([self.pose, self.positions.ravel()])

    @property
    def P(self) -> FloatArray:  # noqa: N802 - filterpy's name
        """``(3 + 2N, 3 + 2N)`` covariance of :attr:`x`."""
        result = self.result
        if result is not None:
            return result.state_covariance.copy()
        prior = np.full(2 * self.n_casters, self.noise.position_prior_std**2)
        return np.diag(np.concatenate([np.diag(self.noise.pose_covariance), prior]))
