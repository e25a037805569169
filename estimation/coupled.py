"""The project's default estimator: one EKF in which the encoder rates are measurements too.

The paper (Ohara, Lee, Okamoto, eqs. (3)-(13)) turns the encoders into one least-squares twist
and compares the dead-reckoned pose with the external sensor; the redundancy between the casters
is lost. Here every module's own three encoders are a measurement of the object twist through
that module's unknown position (DESIGN.md section 3):

    z_i = (v_Px, v_Py, w)_i = h_i(x) = (vx - w b_i, vy + w a_i, w)

so whenever the object turns, the casters' positions relative to each other follow from the
encoders alone, and only their common offset from the object's reference point needs the pose
sensor. State ``x = (X, Y, Phi, vx, vy, w, a_0, b_0, ..., a_{N-1}, b_{N-1})``.

Per encoder interval:

1. twist random walk (``acceleration_std``), positions constant up to ``position_drift_std``;
2. the N module measurements of the interval (``R_i = M(phi) sigma^2 M(phi)^T``), with a
   per-caster residual check against wheel slip;
3. the pose integrated with the interval's twist (eq. (4)), ``P = F P F^T``.

Per pose sample: ``H = [I 0]``, heading residual wrapped, chi-square gate.

Hand-written numpy on preallocated arrays (filterpy's class methods deep-copy ``z`` and cost more
than the whole step here); the vocabulary is filterpy's and each equation is written above the
line computing it.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg.lapack import dposv

from estimation.base import CasterEstimator, NoiseModel, innovation_nis, pose_residual
from estimation.kinematics import (
    CasterGeometry,
    FloatArray,
    integrate_pose_step,
    module_motion_matrix,
    wrap_angle,
)

_POSE, _TWIST = slice(0, 3), slice(3, 6)
_INITIAL_TWIST_STD = 1.0  # [m/s, rad/s] the object may already move at the first reading


class CoupledEstimator(CasterEstimator):
    """EKF over pose, twist and all caster positions, fusing every module's encoders.

    Args:
        geometry: caster dimensions.
        nominal: ``(N, 2)`` nominal caster positions [m], the prior mean.
        noise: sensor and prior assumptions.
        initial_pose: ``(3,)`` known starting pose (given the pose sensor's uncertainty);
            ``None`` takes the first pose sample.
        slip_check: with N >= 3, drop for one interval the measurement of the module whose
            post-fit residual is worst when it is beyond the chi-square gate (wheel slip);
            counted in :attr:`slipped`.
    """

    name = "coupled"

    def __init__(
        self,
        geometry: CasterGeometry,
        nominal: ArrayLike,
        noise: NoiseModel | None = None,
        initial_pose: ArrayLike | None = None,
        *,
        slip_check: bool = True,
    ) -> None:
        super().__init__(geometry, nominal, noise, initial_pose)
        n = self.n_casters
        self.dim_x = 6 + 2 * n
        self.dim_z = 3 * n
        self.slip_check = bool(slip_check)
        self.slipped: int = 0  # module-intervals dropped by the slip check
        self.x: FloatArray = np.zeros(self.dim_x)
        self.x[6:] = self.nominal.ravel()
        self.P: FloatArray = np.diag(
            [0.0] * 3 + [_INITIAL_TWIST_STD**2] * 3 + [self.noise.position_prior_std**2] * 2 * n
        )
        self.R_pose = self.noise.pose_covariance
        self._started = False
        if self.initial_pose is not None:
            self._restart_pose(self.initial_pose)
        self._I = np.eye(self.dim_x)
        self._F = np.eye(self.dim_x)
        self._H = np.zeros((self.dim_z, self.dim_x))
        rows = 3 * np.arange(n)
        self._H[rows, 3] = self._H[rows + 1, 4] = self._H[rows + 2, 5] = 1.0
        # H entries that depend on the state, H.flat[_h_index] = x[_h_source] * _h_sign:
        # H[3i, w] = -b_i, H[3i + 1, w] = a_i, H[3i, b_i] = -w, H[3i + 1, a_i] = w.
        cols_a, cols_b, cols_w = 6 + 2 * np.arange(n), 7 + 2 * np.arange(n), np.full(n, 5)
        self._h_index = np.concatenate(
            [rows * self.dim_x + 5, (rows + 1) * self.dim_x + 5, rows * self.dim_x + cols_b,
             (rows + 1) * self.dim_x + cols_a]
        )
        self._h_source = np.concatenate([cols_b, cols_a, cols_w, cols_w])
        self._h_sign = np.repeat([-1.0, 1.0, -1.0, 1.0], n)
        self._R = np.zeros((self.dim_z, self.dim_z))
        # writable (N, 3, 3) view of the diagonal blocks of R
        item = self._R.itemsize
        self._R_blocks = np.lib.stride_tricks.as_strided(
            self._R, (n, 3, 3), (3 * (self.dim_z + 1) * item, self.dim_z * item, item)
        )
        # [P H^T]^T and y side by side: one solve with S gives K^T and S^-1 y
        self._rhs = np.empty((self.dim_z, self.dim_x + 1))
        # Q: diagonal, twist random walk [m^2/s^3] and parameter drift [m^2/s], per second
        self._q_index = np.arange(3, self.dim_x) * (self.dim_x + 1)
        self._q_rate = np.array(
            [self.noise.acceleration_std**2] * 3 + [self.noise.position_drift_std**2] * 2 * n
        )
        self._per_module = np.repeat(np.eye(n), 3, axis=0)  # (3N, N): sums each module's rows
        self._gate = self.noise.gate

    def predict(self, encoders: ArrayLike, dt: float) -> None:
        """Fuse the encoders of the interval ending now and dead-reckon the pose over it."""
        step = self.encoder_step(encoders, dt)
        if step is None:
            return
        rates, phi_mid = step
        dt = float(dt)
        # (1) twist random walk, positions (nearly) constant: P = P + Q
        self.P.flat[self._q_index] += self._q_rate * dt
        # (2) module measurements z_i = M(phi_i) rates_i, R_i = sigma^2 M M^T
        M = module_motion_matrix(self.geometry, phi_mid)
        z = (M @ rates[:, :, None]).ravel()
        self._R_blocks[...] = self.noise.joint_rate_std(dt) ** 2 * M @ M.transpose(0, 2, 1)
        keep = self._fuse_modules(z, self._R)
        if keep is not None:
            self._fuse_modules(z[keep], self._R[np.ix_(keep, keep)], keep)
        # (3) pose step of eq. (4): x = f(x), P = F P F^T
        if self._started:
            x, F = self.x, self._F
            x[_POSE], F[_POSE, _POSE], F[_POSE, _TWIST] = integrate_pose_step(
                x[_POSE], x[_TWIST], dt
            )
            self.P = F @ self.P @ F.T

    def _fuse_modules(
        self, z: FloatArray, R: FloatArray, rows: np.ndarray | None = None
    ) -> np.ndarray | None:
        """EKF update with the module measurements (all of them, or the given rows).

        Returns the rows to keep when a module fails the slip check (nothing is changed then,
        and the update must be repeated with those rows), else ``None``.
        """
        x, P, H = self.x, self.P, self._H
        # H: d h_i / d(vx, vy, w) = [[1, 0, -b_i], [0, 1, a_i], [0, 0, 1]],
        #    d h_i / d(a_i, b_i) = [[0, -w], [w, 0], [0, 0]]
        H.flat[self._h_index] = x[self._h_source] * self._h_sign
        rhs = self._rhs
        if rows is not None:
            H, rhs = H[rows], rhs[rows]
        # y = z - h(x), h(x) = (vx - w b_i, vy + w a_i, w) = H[:, twist] (vx, vy, w)
        y = z - H[:, _TWIST] @ x[_TWIST]
        PHT = P @ H.T
        # S = H P H^T + R
        S = H @ PHT + R
        rhs[:, :-1], rhs[:, -1] = PHT.T, y
        # K^T = S^-1 H P,  u = S^-1 y  (Cholesky solve; S is SPD while P is)
        _, solution, info = dposv(S, rhs)
        if info != 0:
            raise np.linalg.LinAlgError(f"innovation covariance S not positive definite ({info})")
        KT, u = solution[:, :-1], solution[:, -1]
        if rows is None and self.slip_check:
            keep = self._slip_rows(R @ u, u)
            if keep is not None:
                return keep
        # x = x + K y = x + P H^T S^-1 y
        self.x = x + PHT @ u
        # P = P - K S K^T = P - K H P, symmetrised
        P = P - KT.T @ PHT.T
        self.P = 0.5 * (P + P.T)
        return None

    def _slip_rows(self, e: FloatArray, u: FloatArray) -> np.ndarray | None:
        """Rows without the worst module, if its post-fit residual fails the gate (N >= 3).

        ``e = R S^-1 y`` is the post-fit residual ``z - h(x+)`` of the linearised update; the
        statistic ``e_i^T R_i^-1 e_i = e_i . (S^-1 y)_i`` (R is block-diagonal) uses ``R_i`` for
        the residual covariance, which bounds the true one from above, so good modules are
        rarely dropped.
        """
        stat = (e * u) @ self._per_module
        worst = int(np.argmax(stat))
        if stat[worst] <= self._gate or self.n_casters < 3:
            return None
        # one slipping module drags the fit and inflates the others' residuals: drop the worst
        self.slipped += 1
        return np.delete(np.arange(self.dim_z), np.s_[3 * worst : 3 * worst + 3])

    def update(self, pose: ArrayLike | None) -> bool:
        """Fuse one external pose sample (``H = [I 0]``); ``None`` is a skip."""
        if pose is None:
            self.y = np.full(3, np.nan)
            self.nis = math.nan
            return False
        z = self.check_pose(pose)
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

    def _restart_pose(self, z: FloatArray) -> None:
        """Take the pose from the sample: uncertainty R, uncorrelated with the rest."""
        self.x[_POSE] = z
        self.P[_POSE, :] = self.P[:, _POSE] = 0.0
        self.P[_POSE, _POSE] = self.R_pose
        self._started = True

    @property
    def positions(self) -> FloatArray:
        return self.x[6:].reshape(self.n_casters, 2).copy()

    @property
    def position_std(self) -> FloatArray:
        return np.sqrt(np.diag(self.P)[6:]).reshape(self.n_casters, 2)

    @property
    def position_covariance(self) -> FloatArray:
        """``(2N, 2N)`` full covariance of ``positions.ravel()`` [m^2]."""
        return self.P[6:, 6:].copy()

    @property
    def pose(self) -> FloatArray:
        """World pose, heading wrapped to (-pi, pi]; NaN before the first pose sample."""
        if not self._started:
            return np.full(3, np.nan)
        out = self.x[_POSE].copy()
        out[2] = wrap_angle(out[2])
        return out

    @property
    def twist(self) -> FloatArray:
        return self.x[_TWIST].copy()
