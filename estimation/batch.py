"""Offline reference estimator: maximum-likelihood caster positions from a whole log.

The model (unknowns, residuals, noise) is :mod:`estimation.batch_model`, the maximum-likelihood
problem of the noise model the filters assume, so its optimum is the reference.

Solver: variable projection. ``scipy.optimize.least_squares`` runs over the 2N positions only; for
each trial ``p`` the poses are solved by Gauss-Newton with a banded Cholesky factor (O(T)), and
the reduced Jacobian is ``(I - P_n) J_p`` (Kaufman), the same Schur complement that gives the
covariance and the Cramer-Rao bound. Chosen for speed: the outer problem has 2N unknowns and
converges in a handful of iterations, each costing a few banded factorisations; a 30 s, 100 Hz,
N = 4 log solves in 0.7-1.5 s (``active-caster bench estimators``). Handing all 3T + 2N unknowns
to ``least_squares`` instead leaves only its iterative sparse path (``tr_solver="lsmr"``) on a
chain-conditioned system: on the same log it had not converged after 200 evaluations (47 s).

Outlier poses: a first pass with every pose sample, then chi-square rejection of the samples whose
whitened residual exceeds ``NoiseModel.gate`` (3 dof), re-solved until the rejected set is stable
(a rejected sample comes back if the new solution explains it). Missing pose rows simply have no
residual.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from estimation.base import CasterEstimator, NoiseModel
from estimation.batch_model import (
    BatchProblem,
    Marginal,
    WhitenedSystem,
    marginalise,
    problem_from_log,
    twist_between,
    whitened_system,
)
from estimation.kinematics import CasterGeometry, FloatArray, wrap_angle
from estimation.logio import CalibrationLog

MAX_PASSES = 6
"""Solve / reject passes before the rejected pose set must have settled."""


@dataclass(frozen=True)
class BatchResult:
    """Outcome of :func:`batch_estimate`.

    Attributes:
        positions: ``(N, 2)`` estimated caster positions [m].
        position_std: ``(N, 2)`` their standard deviations [m].
        covariance: ``(2N, 2N)`` covariance of ``positions.ravel()`` [m^2].
        initial_pose: ``(3,)`` estimated pose at the first row.
        poses: ``(T, 3)`` estimated pose at every row (heading not wrapped).
        twists: ``(T-1, 3)`` object-frame twist of every interval.
        state_covariance: ``(3 + 2N, 3 + 2N)`` covariance of (last pose, positions).
        encoder_rms: RMS whitened encoder residual (about 1 when the noise model holds).
        pose_rms: RMS whitened residual of the pose samples used (about 1 likewise).
        cost: half the sum of squared whitened residuals.
        rejected_rows: log rows whose pose sample was rejected as an outlier.
        iterations: outer least-squares iterations (Jacobian evaluations) over all passes.
        passes: solve / reject passes.
    """

    positions: FloatArray
    position_std: FloatArray
    covariance: FloatArray
    initial_pose: FloatArray
    poses: FloatArray
    twists: FloatArray
    state_covariance: FloatArray
    encoder_rms: float
    pose_rms: float
    cost: float
    rejected_rows: NDArray[np.int64]
    iterations: int
    passes: int


def batch_estimate(
    log: CalibrationLog,
    geometry: CasterGeometry,
    nominal: ArrayLike,
    noise: NoiseModel | None = None,
    initial_pose: ArrayLike | None = None,
) -> BatchResult:
    """Maximum-likelihood caster positions of a whole log (the reference optimum).

    Args:
        log: the calibration log (at least two rows and one sensor row).
        geometry: caster dimensions.
        nominal: ``(N, 2)`` nominal positions [m], the prior mean and the starting point.
        noise: the noise model (the filters' defaults when ``None``).
        initial_pose: a known pose at row 0, used as one more pose sample.

    Returns:
        The estimate, its covariance and the residual statistics.
    """
    noise = noise if noise is not None else NoiseModel()
    problem = problem_from_log(log, geometry, nominal, noise, initial_pose)
    solver = _Solver(problem, _interpolated_poses(log.t, problem))
    keep = np.ones(problem.pose_rows.size, bool)
    p = problem.nominal.ravel().copy()
    iterations = passes = 0
    while True:
        passes += 1
        fit = least_squares(solver.residual, p, jac=solver.jacobian, args=(keep,), method="trf",
                            x_scale=1.0, xtol=1e-12, ftol=1e-12, gtol=1e-10)
        p = fit.x
        iterations += fit.njev
        solver.residual(p, keep)
        nis = (solver.pose_residuals(p) ** 2).sum(axis=1)
        new_keep = nis <= noise.gate
        if np.array_equal(new_keep, keep) or passes == MAX_PASSES:
            break
        if not new_keep.any():
            raise ValueError("every pose sample was rejected as an outlier; check the log")
        keep = new_keep
    return solver.result(p, keep, iterations, passes)


class _Solver:
    """Variable projection: poses solved by banded Gauss-Newton for each trial position vector."""

    def __init__(self, problem: BatchProblem, poses: FloatArray) -> None:
        self.problem = problem
        self.poses = poses.copy()
        self._key: tuple[bytes, bytes] | None = None
        self._system: WhitenedSystem | None = None
        self._marginal: Marginal | None = None

    def _solve_poses(self, p: FloatArray, keep: NDArray[np.bool_]) -> None:
        key = (p.tobytes(), keep.tobytes())
        if key == self._key:
            return
        poses = self.poses
        system = whitened_system(self.problem, p, poses, keep)
        cost = system.residual @ system.residual
        for _ in range(50):
            marginal = marginalise(system)
            # Gauss-Newton on the poses: (Jn^T Jn) step = -Jn^T e, halved while the cost rises.
            step = -marginal.solve(system.jn.T @ system.residual).reshape(-1, 3)
            for _halving in range(30):
                trial = whitened_system(self.problem, p, poses + step, keep)
                trial_cost = trial.residual @ trial.residual
                if trial_cost <= cost * (1 + 1e-12):
                    break
                step *= 0.5
            poses, system = poses + step, trial
            converged = cost - trial_cost <= 1e-10 * cost or np.abs(step).max() < 1e-12
            cost = trial_cost
            if converged:
                break
        self.poses, self._system, self._marginal = poses, system, marginalise(system)
        self._key = key

    def residual(self, p: FloatArray, keep: NDArray[np.bool_]) -> FloatArray:
        self._solve_poses(p, keep)
        return self._system.residual

    def jacobian(self, p: FloatArray, keep: NDArray[np.bool_]) -> FloatArray:
        """Kaufman's reduced Jacobian ``Jp - Jn (Jn^T Jn)^-1 Jn^T Jp``."""
        self._solve_poses(p, keep)
        return self._system.jp - self._system.jn @ self._marginal.coupling

    def pose_residuals(self, p: FloatArray) -> FloatArray:
        """``(M, 3)`` whitened residuals of ALL pose samples at the current poses."""
        everything = np.ones(self.problem.pose_rows.size, bool)
        system = whitened_system(self.problem, p, self.poses, everything, prior=False)
        return system.residual[system.n_encoder:].reshape(-1, 3)

    def result(
        self, p: FloatArray, keep: NDArray[np.bool_], iterations: int, passes: int
    ) -> BatchResult:
        self._solve_poses(p, keep)
        system, marginal, problem = self._system, self._marginal, self.problem
        covariance = np.linalg.inv(marginal.information)
        covariance = 0.5 * (covariance + covariance.T)
        last = slice(3 * problem.n_rows - 3, 3 * problem.n_rows)
        unit = np.zeros((3 * problem.n_rows, 3))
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
        twists = twist_between(self.poses[:-1], self.poses[1:], problem.dt)
        rejected = np.unique(problem.pose_rows[~keep])
        return BatchResult(
            positions=p.reshape(-1, 2).copy(),
            position_std=np.sqrt(np.diag(covariance)).reshape(-1, 2),
            covariance=covariance,
            initial_pose=self.poses[0].copy(),
            poses=self.poses.copy(),
            twists=twists,
            state_covariance=state,
            encoder_rms=float(np.sqrt(np.mean(e_enc**2))),
            pose_rms=float(np.sqrt(np.mean(e_pose**2))) if e_pose.size else math.nan,
            cost=float(0.5 * e @ e),
            rejected_rows=rejected,
            iterations=iterations,
            passes=passes,
        )


def _interpolated_poses(t: FloatArray, problem: BatchProblem) -> FloatArray:
    """Starting poses: the pose samples interpolated linearly in time (heading unwrapped), held
    constant beyond the first and last sample."""
    order = np.argsort(problem.pose_rows, kind="stable")
    rows, pose = problem.pose_rows[order], problem.pose[order].copy()
    pose[:, 2] = np.unwrap(pose[:, 2])
    return np.column_stack([np.interp(t, t[rows], pose[:, j]) for j in range(3)])


class BatchEstimator(CasterEstimator):
    """The batch optimum behind the online-estimator interface, so every front end treats all
    estimators alike.

    :meth:`predict` and :meth:`update` only store the log; the views solve the whole log with
    :func:`batch_estimate` on first access after new data and cache the solution. Until the log
    holds two rows and a pose sample the views return the prior (nominal positions,
    ``position_prior_std``). There are no innovations: ``y`` and ``nis`` stay NaN, and
    ``rejected`` counts the pose samples the latest solution rejected. The state is
    ``x = (x, y, Phi, a_0, b_0, ..., a_{N-1}, b_{N-1})`` at the last row, ``P`` its covariance.

    Args:
        geometry: caster dimensions.
        nominal: ``(N, 2)`` nominal caster positions [m], the prior mean.
        noise: sensor and prior assumptions.
        initial_pose: a known pose at the first row, used as one more pose sample.
    """

    name = "batch"
    online = False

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
        first = not self._t
        self.encoder_step(encoders, dt)  # checks the reading and dt
        self._t.append(0.0 if first else self._t[-1] + float(dt))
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
            self.rejected = int(self._result.rejected_rows.size)
        return self._result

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
