"""The project's default estimator: one EKF in which every module's encoders are measurements.

The paper (Ohara, Lee, Okamoto, eqs. (3)-(13)) turns the encoders into one least-squares twist
and compares the dead-reckoned pose with the external sensor; the redundancy between the casters
is lost. Here every module's own three encoders measure the object's motion through that
module's unknown position (DESIGN.md section 3), fused once per interval (``fusion_interval``,
and always when a pose sample arrives). Over an interval, module i's increment
(:func:`~estimation.kinematics.module_increments`) obeys exactly, for a rigid object,

    D_i = (Ux - Uw b_i, Uy + Uw a_i, Uw) = A(a_i, b_i) U,   U = integral of the object twist

and its error is the quantisation of the interval's first and last readings (the intermediate
ones cancel) plus a slip allowance (:func:`~estimation.intervals.interval_covariance`, the model
the batch reference and the CRLB share; consecutive intervals are taken as independent here).
``U`` is a nuisance without a process model: ``u_i = A_i^-1 D_i = U + Uw (-db_i, da_i, 0) + n_i``
(``da, db``: position errors) makes every module a direct measurement of ``U``, so the
differences ``u_i - u_ref`` measure the positions relative to each other (3N - 3 equations,
exact elimination of ``U``), and the weighted mean of the ``u_i`` is ``U``, whose error
``-Gamma e_p - L n`` carries the positions into the pose integrated over the interval (eq. (4),
midpoint heading), where the pose sensor sees their common offset. State
``x = (X, Y, Phi, a_0, b_0, ..., a_{N-1}, b_{N-1})`` at the last fusion.

Per fusion:

1. the module differences ``y = u_i - u_ref``, ``H = d y / d x``, ``R = Q_i + Q_ref``, iterated
   EKF update; their NIS is the slip check: mutually inconsistent encoders (wheel slip, tyre
   creep at hard acceleration, casters fighting) fail the chi-square gate (``gate_probability``,
   3N - 3 dof). Then the one module whose removal makes the others consistent is left out of
   the interval (counted in :attr:`~CoupledEstimator.slipped`); if none does, no position is
   updated, and ``U`` comes from the pivot displacements alone with the noise of their scatter
   (:func:`_slipping_motion`), so the pose is still dead-reckoned with honest uncertainty and
   tracked by the pose sensor (counted in :attr:`~CoupledEstimator.inconsistent`). Modules left
   out ``restart_after`` intervals in a row get their prior variance back if that makes all
   modules agree (they were misplaced by an undetected slip, not slipping), so the filter
   recovers (:meth:`~CoupledEstimator._replace`);
2. ``U = sum L_i u_i`` with ``L_i = (sum W)^-1 W_i``, ``W_i = Q_i^-1`` over the modules used;
3. the pose step ``x = f(x, U)``, ``P = T P T^T + B cov(L n) B^T`` with
   ``T = [[F, -B Gamma], [0, I]]`` (``Gamma = 0`` and the scatter's noise when no modules
   agreed); the positions drift by ``position_drift_std``.

Per pose sample: ``H = [I 0]``, heading residual wrapped, chi-square gate.

Consecutive intervals share a reading (a moving average of order 1, which the batch reference
models exactly); taking them as independent overstates the slowly varying part of the encoder
noise (NEES 0.36 per dof on the bench's logs, batch 0.68). Carrying the boundary readings'
errors as states reached the batch optimum on kinematic logs (largest error 2.99 against
3.18 mm, on the bench's earlier logs, which turned less) but
trusted the telescoped dead reckoning so far that in the physics world a common under-count of
the yaw by tyre creep (0.2-0.6 %, the same for all modules, so no slip check sees it) made it
overconfident (NEES 5-27 per dof over 8 turning episodes, against 0.4-4.7 here): not done.

Between fusions each sample's module increments are summed on Python floats and its readings
stored; :attr:`pose` and :attr:`twist` dead-reckon the sum with the last fusion's positions and
weights.
Hand-written numpy (filterpy's class methods deep-copy ``z`` and cost more than the whole step
here); the vocabulary is filterpy's and each equation is written above the line computing it.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg.lapack import dposv
from scipy.stats import chi2

from estimation.base import CasterEstimator, NoiseModel, innovation_nis, pose_residual
from estimation.faults import INCONSISTENT
from estimation.intervals import FUSION_INTERVAL, interval_from_samples
from estimation.kinematics import (
    CasterGeometry,
    FloatArray,
    integrate_pose_step,
    module_increment_step,
    wrap_angle,
)

_POSE = slice(0, 3)
_TURN = np.array([[0.0, -1.0], [1.0, 0.0]])  # J, rotation by +90 deg
_MAX_ITERATIONS = 5  # Gauss-Newton steps of one interval's position update
_CONVERGED = 1e-3  # [m] position change below which relinearising changes nothing that matters:
# the neglected second-order term, a module's yaw noise (~7e-4 rad) times the change, stays under
# 5 % of the ~1.6e-5 m noise of a pivot displacement difference


class CoupledEstimator(CasterEstimator):
    """EKF over the pose and all caster positions, fusing every module's encoders per interval.

    Args:
        geometry: caster dimensions.
        nominal: ``(N, 2)`` nominal caster positions [m], the prior mean.
        noise: sensor and prior assumptions.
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
        self.fusion_interval = float(fusion_interval)
        self._reach = self.fusion_interval * (1 - 1e-9)  # rounding in summed sample times
        self.slip_check = bool(slip_check)
        self.slipped: int = 0  # module-intervals left out by the slip check
        self.inconsistent: int = 0  # intervals whose modules updated no position
        self.fusions: int = 0  # intervals fused
        self.position_restarts: int = 0  # module positions set back to the prior variance
        self._failures = np.zeros(n, dtype=int)  # intervals in a row each was left out
        self.x: FloatArray = np.concatenate([np.zeros(3), self.nominal.ravel()])
        self.P: FloatArray = np.diag([0.0] * 3 + [self.noise.position_prior_std**2] * 2 * n)
        self.R_pose = self.noise.pose_covariance
        self._started = False
        if self.initial_pose is not None:
            self._restart_pose(self.initial_pose)
        self._I = np.eye(self.dim_x)
        self._drift_index = np.arange(3, self.dim_x) * (self.dim_x + 1)
        # readings since the last fusion (row 0: the one fused last), the time between them, the
        # time they span; per sample (module_increment_step) joint increments and link angles
        self._readings, self._increments = np.empty((16, 3 * n)), np.empty((16, 3 * n))  # [rad]
        self._steps, self._phi = np.empty(16), np.empty((16, n))  # [s], [rad]
        self._last_reading: list[float] = []
        self._moved = [0.0] * (3 * n)  # module_increments of the readings since the last fusion
        self._rows, self._span = 0, 0.0  # [s]
        # the last fusion's U, its duration [s] and its map G_i (for dead reckoning after it)
        self._increment, self._increment_span = np.zeros(3), 0.0
        # U = sum G_i D_i; before the first fusion, the rigid fit of the pivots (the yaw of a
        # module swinging into line at start-up is what slips most)
        self._motion_map = (_slipping_motion(np.zeros((n, 3)), self.nominal, self.P[3:, 3:])[0]
                            if n >= 2 else _reference_maps(self.nominal))
        self._current: tuple[FloatArray, FloatArray] | None = None  # cached (pose, twist)
        self._difference_maps: dict[tuple[int, ...], FloatArray] = {}  # see _difference_map
        self._no_innovation = np.full(3, np.nan)  # y after update(None), shared (read-only)
        self._no_innovation.flags.writeable = False
        p = self.noise.gate_probability
        self._gates = {m: math.inf if p >= 1.0 else float(chi2.ppf(p, 3 * (m - 1)))
                       for m in range(2, n + 1)}

    # ---- filter steps ---------------------------------------------------------------------

    def predict(self, encoders: ArrayLike, dt: float) -> None:
        """Store one encoder reading; fuse the interval when it spans ``fusion_interval``."""
        reading = self.check_encoders(encoders)
        floats = reading.tolist()
        if self._rows == 0:  # the first reading only starts the first interval
            self._readings[0], self._last_reading, self._rows = reading, floats, 1
            return
        dt = self.check_dt(dt)
        self.advance_clock(dt)
        if self._rows == self._readings.shape[0]:
            self._readings, self._steps, self._increments, self._phi = (
                np.concatenate([a, np.empty_like(a)])
                for a in (self._readings, self._steps, self._increments, self._phi))
        moved, increments, phi = module_increment_step(
            self.geometry, self._last_reading, floats, self.noise.steering_offset)
        self._last_reading = floats
        self._moved = [a + b for a, b in zip(self._moved, moved, strict=True)]
        k = self._rows - 1  # the new sample
        self._readings[k + 1], self._steps[k] = reading, dt
        self._increments[k], self._phi[k] = increments, phi
        self._rows, self._span, self._current = k + 2, self._span + dt, None
        # the cut of estimation.intervals.interval_boundaries (batch and CRLB cut the same)
        if self._span >= self._reach:
            self._fuse()

    def update(self, pose: ArrayLike | None) -> bool:
        """Fuse the encoders up to now, then one external pose sample (``H = [I 0]``);
        ``None`` is a skip."""
        if pose is None:
            self.y, self.nis = self._no_innovation, math.nan
            return False
        z = self.check_pose(pose)
        if self._rows > 1:
            self._fuse()
        self._current = None
        if not self._started:
            self._restart_pose(z)
            self.y, self.nis = np.zeros(3), math.nan
            return True
        x, P, R = self.x, self.P, self.R_pose
        # y = z - H x  (heading wrapped)
        y = pose_residual(z, x[_POSE])
        # S = H P H^T + R
        S = P[_POSE, _POSE] + R
        self.y, self.nis = y, innovation_nis(y, S)
        decision = self.gate_pose(self.nis)
        if decision == "reject":
            return False
        if decision == "restart":
            self._restart_pose(z)
            return True
        # K = P H^T S^-1
        K = np.linalg.solve(S, P[_POSE, :]).T
        # x = x + K y
        self.x = x + K @ y
        I_KH = self._I.copy()
        I_KH[:, _POSE] -= K
        # P = (I - K H) P (I - K H)^T + K R K^T
        self.P = I_KH @ P @ I_KH.T + K @ R @ K.T
        return True

    def _fuse(self) -> None:
        """Fuse the stored interval: module differences, slip check, pose step (module doc)."""
        n, k, span = self.n_casters, self._rows - 1, self._span  # k: samples
        readings = self._readings[: k + 1]
        # interval_measurement of the readings, from their samples
        D, noise = interval_from_samples(self.geometry, self._increments[:k], self._phi[:k],
                                         self._steps[:k], readings[:, 2::3], self.noise)
        prior = _linearisation(self.x[3:].reshape(n, 2), D, noise.covariance)
        used, fit = np.arange(n), None
        if n >= 2:
            gate = self._gates[n] if self.slip_check else math.inf
            if _yaw_nis(prior, np.ones((1, n), bool))[0] <= gate:  # else it cannot pass
                _, fit = self._fit(used, D, prior, gate)
            if fit is None:
                used, fit = self._isolate_slip(D, prior)
        if self._count_failures(used, fit is not None) and n >= 2:
            used, fit = self._replace(D, prior, used, fit)
        if n >= 2 and (fit is None or used.size < n):  # recorded for the report
            for i in np.setdiff1d(np.arange(n), used if fit is not None else []):
                self.reject_encoders(int(i), self.clock - span, self.clock, INCONSISTENT)
        if fit is not None:
            self.x, self.P, W = fit
        positions = self.x[3:].reshape(n, 2)
        if n >= 2 and fit is None:
            # encoders that disagree: U from the pivots alone, noise from their scatter
            G, U, cov_u = _slipping_motion(D, positions, self.P[3:, 3:])
            gamma = np.zeros((3, 2 * n))
        else:
            if fit is None:
                W = prior[2]
            # U = sum L_i u_i = sum L_i A_i^-1 D_i, L_i = (sum W)^-1 W_i over the modules used
            cov_u = np.linalg.inv(W[used].sum(axis=0))
            L = np.zeros((n, 3, 3))
            L[used] = cov_u @ W[used]
            G = L @ _reference_maps(positions)
            U = np.einsum("nij,nj->i", G, D)
            # Gamma = d U / d positions: L_i d u_i / d(a_i, b_i) = L_i Uw [[0, -1], [1, 0], [0, 0]]
            gamma = np.empty((3, n, 2))
            gamma[:, :, 0], gamma[:, :, 1] = U[2] * L[:, :, 1].T, -U[2] * L[:, :, 0].T
            gamma = gamma.reshape(3, -1)
        if self._started:
            pose, F, B = integrate_pose_step(self.x[_POSE], U, 1.0)
            T = self._I.copy()
            T[_POSE, _POSE], T[_POSE, 3:] = F, -B @ gamma
            # x = f(x, U);  P = T P T^T + B cov(U) B^T
            self.x[_POSE] = pose
            P = T @ self.P @ T.T
            P[_POSE, _POSE] += B @ cov_u @ B.T
            self.P = P
        self.P.flat[self._drift_index] += self.noise.position_drift_std**2 * span
        self._increment, self._increment_span, self._motion_map = U, span, G
        self._readings[0] = readings[-1]
        self._rows, self._span, self._current, self._moved = 1, 0.0, None, [0.0] * (3 * n)
        self.fusions += 1

    def _fit(
        self,
        used: np.ndarray,
        D: FloatArray,
        prior: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
        gate: float,
    ) -> tuple[float, tuple[FloatArray, FloatArray, FloatArray] | None]:
        """Iterated EKF update with the differences of the modules ``used`` (``D``: the
        increments, ``prior``: :func:`_linearisation` at the current state), if their NIS at
        the current state (chi-square, ``3 (m - 1)`` dof for ``m`` consistent modules) passes
        ``gate``. Returns ``(nis, (x, P, W) or None)``.

        The model is bilinear in ``U`` and the positions, and the first intervals move the
        positions by up to the prior spread: one linearisation at the prior leaves a misfit
        that later intervals see as slip, so an accepted update is relinearised at its own
        result (Gauss-Newton) until the positions move by less than ``_CONVERGED``.
        """
        x_hat, P, R = self.x, self.P, prior[3]
        ref, others = used[-1], used[:-1]
        m = others.size
        # H = Uw E: d(u_i - u_ref)/d(a, b) = Uw [[0, -1], [1, 0], [0, 0]] (+ for i, - for ref)
        E = self._difference_map(used)
        PE = P[:, 3:] @ E.T
        EPE = E @ PE[3:]
        x_lin, (u, Q, W, _) = x_hat, prior
        for iteration in range(_MAX_ITERATIONS):
            if iteration:
                u, Q, W, _ = _linearisation(x_lin[3:].reshape(-1, 2), D, R)
            # linearisation point of Uw: the weighted mean of these modules
            w = dposv(W[used].sum(axis=0), np.einsum("nij,nj->i", W[used], u[used]))[1][2]
            # y = z - h(x_hat) to first order about x_lin: (u_i - u_ref) - H (x_hat - x_lin)
            y = (u[others] - u[ref]).ravel() - w * (E @ (x_hat[3:] - x_lin[3:]))
            # R = blockdiag(Q_i) + Q_ref in every block (u_ref is common to all differences)
            Rd = np.empty((m, 3, m, 3))
            Rd[...] = Q[ref][:, None, :]  # np.tile(Q[ref], (m, m)), cheaper
            Rd[np.arange(m), :, np.arange(m), :] += Q[others]
            # S = H P H^T + R;  [K^T, S^-1 y] = S^-1 [H P, y]  (Cholesky: S is SPD while P is)
            PHT = w * PE
            rhs = np.empty((3 * m, self.dim_x + 1))
            rhs[:, :-1], rhs[:, -1] = PHT.T, y
            _, solution, info = dposv(w * w * EPE + Rd.reshape(3 * m, -1), rhs, overwrite_b=True)
            if info != 0:
                raise np.linalg.LinAlgError(f"innovation covariance S not positive definite "
                                            f"({info})")
            if not iteration:
                # NIS = y^T S^-1 y at the current state: the slip check
                nis = float(y @ solution[:, -1])
                if nis > gate:
                    return nis, None
            # x = x_hat + K y
            x_next = x_hat + PHT @ solution[:, -1]
            moved = np.abs(x_next[3:] - x_lin[3:]).max()
            x_lin = x_next
            if moved < _CONVERGED:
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
            ref, others = used[-1], used[:-1]
            rows = 3 * np.arange(others.size)
            E = np.zeros((3 * others.size, 2 * self.n_casters))
            E[rows, 1 + 2 * others], E[rows + 1, 2 * others] = -1.0, 1.0
            E[rows, 1 + 2 * ref], E[rows + 1, 2 * ref] = 1.0, -1.0
            self._difference_maps[key] = E
        return E

    def _isolate_slip(
        self, D: FloatArray, prior: tuple[FloatArray, FloatArray, FloatArray, FloatArray]
    ) -> tuple[np.ndarray, tuple[FloatArray, FloatArray, FloatArray] | None]:
        """The modules to use and their update (``None``: none) after all of them failed the
        slip check.

        Leave-one-out: the module whose removal gives the smallest NIS is dropped if the others
        then pass the gate (N >= 3); otherwise no module is used for the positions.
        """
        n = self.n_casters
        if n >= 3:
            everyone, gate = np.arange(n), self._gates[n - 1]
            trials = {j: self._fit(np.delete(everyone, j), D, prior, gate)
                      for j in np.flatnonzero(_yaw_nis(prior, ~np.eye(n, dtype=bool)) <= gate)}
            passed = [j for j, trial in trials.items() if trial[1] is not None]
            if passed:
                best = min(passed, key=lambda j: trials[j][0])
                self.slipped += 1
                return np.delete(everyone, best), trials[best][1]
        self.inconsistent += 1
        return np.arange(n), None

    def _count_failures(self, used: np.ndarray, updated: bool) -> bool:
        """Count the intervals in a row each module was left out (all of them when no modules
        agreed); ``True`` when some module reached :attr:`restart_after`."""
        self._failures += 1
        if updated:
            self._failures[used] = 0
        return bool(self._failures.max() >= self.restart_after)

    def _replace(
        self,
        D: FloatArray,
        prior: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
        used: np.ndarray,
        fit: tuple[FloatArray, FloatArray, FloatArray] | None,
    ) -> tuple[np.ndarray, tuple[FloatArray, FloatArray, FloatArray] | None]:
        """Misplaced rather than slipping? Modules left out :attr:`restart_after` intervals in
        a row get their prior variance back if that makes all modules agree on this interval
        (an undetected slip or a start-up swing can leave a module placed wrongly with too
        small a variance; raising it is a PSD addition, so ``P`` stays an honest bound; a module
        that really slips still fails, and keeps what was learnt). Counted in
        :attr:`position_restarts`. Returns the modules and the update for this interval."""
        n = self.n_casters
        if _yaw_nis(prior, np.ones((1, n), bool))[0] > self._gates[n]:
            return used, fit  # all modules cannot agree whatever their positions' variance
        stale = np.flatnonzero(self._failures >= self.restart_after)
        index = self._drift_index[np.concatenate([2 * stale, 2 * stale + 1])]
        saved, self.P = self.P, self.P.copy()
        self.P.flat[index] = np.maximum(self.P.flat[index], self.noise.position_prior_std**2)
        everyone = np.arange(n)
        _, placed = self._fit(everyone, D, prior, self._gates[n])
        if placed is None:
            self.P = saved
            return used, fit
        self.position_restarts += stale.size
        self._failures[:] = 0
        if used.size < n:
            self.slipped -= 1
        elif fit is None:
            self.inconsistent -= 1
        return everyone, placed

    def _restart_pose(self, z: FloatArray) -> None:
        """Take the pose from the sample: uncertainty R, uncorrelated with the rest."""
        self.x[_POSE] = z
        self.P[_POSE, :] = self.P[:, _POSE] = 0.0
        self.P[_POSE, _POSE] = self.R_pose
        self._started = True

    def _dead_reckoned(self) -> tuple[FloatArray, FloatArray]:
        """``(pose, twist)`` now: the last fusion's pose moved by the readings since, through
        the last fusion's map from module increments to ``U`` (its positions and weights)."""
        if self._current is None:
            U, span, pose = self._increment, self._increment_span, self.x[_POSE].copy()
            if self._rows >= 2:
                D = np.array(self._moved).reshape(-1, 3)  # module_increments since the fusion
                U, span = np.einsum("nij,nj->i", self._motion_map, D), self._span
                pose = integrate_pose_step(pose, U, 1.0)[0]
            if not self._started:
                pose[:] = np.nan
            pose[2] = wrap_angle(pose[2])
            self._current = pose, (U / span if span > 0 else np.zeros(3))
        return self._current

    # ---- views ----------------------------------------------------------------------------

    @property
    def positions(self) -> FloatArray:
        return self.x[3:].reshape(self.n_casters, 2).copy()

    @property
    def position_std(self) -> FloatArray:
        return np.sqrt(np.diag(self.P)[3:]).reshape(self.n_casters, 2)

    @property
    def position_covariance(self) -> FloatArray:
        """``(2N, 2N)`` full covariance of ``positions.ravel()`` [m^2]."""
        return self.P[3:, 3:].copy()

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


def _linearisation(
    positions: FloatArray, D: FloatArray, R: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """What the modules say about ``U`` if they sit at ``positions``: ``(u, Q, W, R)`` with
    ``u_i = A_i^-1 D_i`` ``(N, 3)``, its noise ``Q_i = A_i^-1 R_i A_i^-T`` and weight
    ``W_i = Q_i^-1`` ``(N, 3, 3)``, and the increments' own noise ``R``."""
    a_inv = _reference_maps(positions)
    Q = a_inv @ R @ a_inv.transpose(0, 2, 1)
    return np.einsum("nij,nj->ni", a_inv, D), Q, np.linalg.inv(Q), R


def _yaw_nis(prior: tuple[FloatArray, ...], sets: np.ndarray) -> FloatArray:
    """NIS of the yaw parts of the differences of each set of modules (``(S, N)`` bool). ``H``
    is 0 there and a part never has a larger NIS than the whole: a set failing here fails."""
    yaw, weight = prior[0][:, 2], sets / prior[1][:, 2, 2]
    mean = (weight @ yaw) / weight.sum(axis=1)
    return np.sum(weight * (yaw - mean[:, None]) ** 2, axis=1)


def _slipping_motion(
    D: FloatArray, positions: FloatArray, P_positions: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``U`` of an interval whose modules disagree, from the pivot displacements alone.

    A slipping module's own yaw increment is what slips most (its wheels' difference over the
    half track), and ``u_i`` carries it times the lever arm, so here ``D_i = (Ux, Uy) +
    Uw J p_i`` is fitted by least squares over the pivots: ``Uw = sum (J q_i) . D_i / sum |q_i|^2``
    with ``q_i = p_i - mean p``, ``(Ux, Uy) = mean D - Uw J mean p``. Its noise: the residual
    scatter, as if the modules' slips were fully correlated (N times the independent figure;
    modules fighting each other err together), plus the scatter of the modules' own yaw
    increments about ``Uw`` (slipping wheels can move the pivots consistently with a wrong
    turn, which the fit cannot see), plus the mean position's uncertainty through ``Uw``. The
    positions are not coupled to the pose through this interval.

    Returns ``(G, U, cov_U)`` with ``U = sum G_i D_i`` (``G``: ``(N, 3, 3)``) for ``(N, 3)``
    increments ``D`` (N >= 2), ``(N, 2)`` positions [m] and their ``(2N, 2N)`` covariance.
    """
    n = positions.shape[0]
    centre = positions.mean(axis=0)
    turned = (positions - centre) @ _TURN.T  # J q_i
    spread = float(np.sum(turned**2))
    G = np.zeros((n, 3, 3))
    G[:, 2, :2] = turned / spread
    G[:, :2, :2] = np.eye(2) / n - (_TURN @ centre)[None, :, None] * G[:, None, 2, :2]
    U = np.einsum("nij,nj->i", G, D)
    residual = D[:, :2] - U[:2] - U[2] * (positions @ _TURN.T)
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

    ``A(a, b) U = (Ux - Uw b, Uy + Uw a, Uw)`` (the rigid-body lever arm of DESIGN.md section 3,
    integrated over the interval), so ``A^-1 D = (Dx + Dw b, Dy - Dw a, Dw)``.
    """
    out = np.zeros((positions.shape[0], 3, 3))
    out[:, 0, 0] = out[:, 1, 1] = out[:, 2, 2] = 1.0
    out[:, 0, 2], out[:, 1, 2] = positions[:, 1], -positions[:, 0]
    return out
