"""Pose tracking with the caster positions held fixed: the env's ``none`` and ``oracle`` estimators.

``none`` believes the nominal positions, ``oracle`` the true ones; neither learns them, but the
controller still needs a pose estimate. This is a 3-state EKF on ``(x, y, Phi)``: the prediction
dead-reckons with the least-squares odometry twist of eq. (1) inverted (as
:func:`~estimation.kinematics.twist_from_joint_rates`) and eq. (4)
(:func:`~estimation.kinematics.integrate_pose_step`); the external pose sensor corrects it,
through the pose step every filter shares (:meth:`~estimation.base.CasterEstimator.update`:
chi-square gate, restart). It implements :class:`~estimation.base.CasterEstimator`, so the env
runs it exactly like the learning estimators.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg.lapack import dposv

from estimation.base import CasterEstimator, NoiseModel
from estimation.kinematics import (
    CasterGeometry,
    FloatArray,
    integrate_pose_step,
    stacked_inverse_jacobian,
    wrap_angle,
)


class FixedPositionFilter(CasterEstimator):
    """EKF over the pose only, odometry through fixed caster positions: state ``x = (x, y, Phi)``
    [m, m, rad], covariance ``P``.

    Args:
        geometry: caster dimensions.
        nominal: ``(N, 2)`` the positions it believes, never changed [m].
        noise: sensor assumptions (joint-rate noise sets the odometry covariance).
        initial_pose: ``(3,)`` known starting pose (with the pose sensor's uncertainty);
            ``None`` takes the first pose sample.
    """

    name = "fixed"

    def __init__(
        self,
        geometry: CasterGeometry,
        nominal: ArrayLike,
        noise: NoiseModel | None = None,
        initial_pose: ArrayLike | None = None,
    ) -> None:
        super().__init__(geometry, nominal, noise, initial_pose)
        self.R = self.noise.pose_covariance
        self.x: FloatArray = np.zeros(3)
        self.P: FloatArray = self.R.copy()
        self._twist: FloatArray = np.zeros(3)
        if self.initial_pose is not None:
            self._restart_pose(self.initial_pose)
            self._started = True
        self._std = np.zeros_like(self.nominal)
        self._rhs = np.hstack([np.zeros((3, 1)), np.eye(3)])  # [J^T rates, I] of the solve

    def predict(self, encoders: ArrayLike, dt: float) -> None:
        """Dead-reckon over the interval ending with this reading."""
        step = self.encoder_step(encoders, dt)
        if step is None:
            return
        rates, phi_mid = step
        dt = float(dt)
        J = stacked_inverse_jacobian(self.geometry, self.nominal, phi_mid)
        # least-squares twist of eq. (1) (as twist_from_joint_rates, through the normal
        # equations so J is built once): (J^T J) [v, C] = [J^T rates, I] by one Cholesky solve,
        # v the twist, C = (J^T J)^-1 and Qv = sigma^2 C
        self._rhs[:, 0] = J.T @ rates.reshape(-1)
        _, solution, info = dposv(J.T @ J, self._rhs)
        if info != 0:
            raise np.linalg.LinAlgError(f"J^T J not positive definite ({info})")
        twist, JtJ_inv = solution[:, 0], solution[:, 1:]
        self._twist = twist
        if not self._started:
            return
        Qv = self.noise.joint_rate_std(dt) ** 2 * JtJ_inv
        # x = f(x, v) (eq. (4)); P = F P F^T + B Qv B^T
        self.x, F, B = integrate_pose_step(self.x, twist, dt)
        self.P = F @ self.P @ F.T + B @ Qv @ B.T

    def _fuse_pose(self, z: FloatArray, y: FloatArray, S: FloatArray) -> None:
        """EKF update with ``H = I``: ``K = P S^-1``, Joseph form."""
        # K = P H^T S^-1
        K = np.linalg.solve(S, self.P).T
        # x = x + K y; P = (I - K H) P (I - K H)^T + K R K^T (Joseph form)
        self.x = self.x + K @ y
        IKH = np.eye(3) - K
        self.P = IKH @ self.P @ IKH.T + K @ self.R @ K.T

    def _restart_pose(self, z: FloatArray) -> None:
        """The pose is the sample, with the sensor's uncertainty."""
        self.x, self.P = z.copy(), self.R.copy()

    @property
    def positions(self) -> FloatArray:
        """``(N, 2)`` the fixed positions [m]."""
        return self.nominal.copy()

    @property
    def position_std(self) -> FloatArray:
        """``(N, 2)`` zeros: the positions are taken as exact."""
        return self._std.copy()

    @property
    def pose(self) -> FloatArray:
        """``(3,)`` estimated pose, heading wrapped to (-pi, pi]."""
        out = self.x.copy()
        out[2] = wrap_angle(out[2])
        return out

    @property
    def twist(self) -> FloatArray:
        """``(3,)`` odometry twist of the last interval [m/s, m/s, rad/s]."""
        return self._twist.copy()
