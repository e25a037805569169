"""The paper's estimator, honest to eqs. (3)-(13): an augmented Kalman filter on odometry.

Ohara, Lee, Okamoto, "Parameter Estimation Experiment and Development of Decentralized Caster
Modules". State ``(x, y, Phi, params)`` (eqs. (3), (7)). Prediction is odometry: the
least-squares object twist from the measured joint rates (eq. (1) inverted) with the CURRENT
parameter estimate, integrated with eq. (4); the augmented transition
``F_aug = [[F, A], [0, I]]`` with ``A = d pose_{k+1} / d params`` and
``Q_aug = [[Q, 0], [0, S]]`` (eqs. (12), (13)); ``Q`` carries the encoder noise through the
odometry step and ``S`` is the fictitious parameter noise. The pose sensor updates with
``H = [I 0]`` (eqs. (9)-(11), Joseph form), through the shared pose step (heading residual
wrapped, chi-square gate: :meth:`~estimation.base.CasterEstimator.update`).

The encoders serve only as odometry input: the redundancy between the casters (3N joint rates
for 3 twist components) is thrown away, which is why :mod:`estimation.coupled` does far better.

Parameterisations (option ``parameterisation``):

* ``"position"`` (default): the 2N caster coordinates ``(a_0, b_0, ...)`` directly;
* ``"delta"``: eq. (7), ONE shared pair ``(delta_a, delta_b)`` with ``a_i = delta_a a_i*``
  and ``b_i = delta_b b_i*`` (eqs. (5), (6)), prior 1;
* ``"delta-per-caster"``: a scale pair per caster, prior 1.

In the delta forms the filter's states are ``ln delta`` (``log_delta=True``, the default), the one
departure from eq. (7). A scale enters the odometry through the least-squares twist, whose yaw rate
goes roughly as ``1 / delta``; linearised in ``delta`` itself, an update from ``delta ~ 0.9`` that
should bring it to 0.3 overshoots past 0, where the model is singular, and the filter does not come
back. Linearised in ``ln delta`` the same update stays positive (the log also keeps a scale
positive and treats 0.5 and 2 alike). ``log_delta=False`` is eq. (7) to the letter.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import ArrayLike

from estimation.base import CasterEstimator, NoiseModel, pose_residual
from estimation.kinematics import (
    CasterGeometry,
    FloatArray,
    integrate_pose_step,
    stacked_inverse_jacobian,
    wrap_angle,
)

PARAMETERISATIONS = ("position", "delta", "delta-per-caster")
_ZERO = 1e-9  # [m] a nominal coordinate below this cannot carry a scale factor


class OdometryEKF(ExtendedKalmanFilter):
    """filterpy's EKF whose state prediction is dead reckoning.

    The first three states are a pose; :meth:`predict` takes the odometry pose at the end of
    the interval as ``u`` and keeps the other states; ``F`` and ``Q`` are set by the caller.
    State ``x`` is a 1-D array.
    """

    def predict_x(self, u: FloatArray = 0) -> None:  # type: ignore[override]
        """``x_{k+1} = (odometry pose, params_k)``: eq. (4) done by the caller."""
        self.x = np.concatenate([u, self.x[3:]])


class PaperEstimator(CasterEstimator):
    """Augmented Kalman filter of the paper (eqs. (3)-(13)) on filterpy.

    Args:
        geometry: caster dimensions.
        nominal: ``(N, 2)`` nominal caster positions ``(a_i*, b_i*)`` [m], the prior mean.
        noise: sensor and prior assumptions.
        initial_pose: ``(3,)`` known starting pose; ``None`` takes the first pose sample.
        parameterisation: one of :data:`PARAMETERISATIONS`.
        delta_prior_std: prior standard deviation of each scale-factor state (delta forms only):
            of ``ln delta`` with ``log_delta`` (1.0: delta within a factor e^2 of 1 at two
            standard deviations), of ``delta`` without. The paper starts every delta at 1 knowing
            little, and a tight prior on a scale keeps the filter from travelling to, e.g., 0.3.
        log_delta: carry ``ln delta`` rather than ``delta`` as the states (delta forms only).
    """

    name = "paper"

    def __init__(
        self,
        geometry: CasterGeometry,
        nominal: ArrayLike,
        noise: NoiseModel | None = None,
        initial_pose: ArrayLike | None = None,
        *,
        parameterisation: str = "position",
        delta_prior_std: float = 1.0,
        log_delta: bool = True,
    ) -> None:
        super().__init__(geometry, nominal, noise, initial_pose)
        if parameterisation not in PARAMETERISATIONS:
            raise ValueError(
                f"parameterisation must be one of {', '.join(PARAMETERISATIONS)}, "
                f"got {parameterisation!r}"
            )
        if not (math.isfinite(delta_prior_std) and delta_prior_std > 0):
            raise ValueError(f"delta_prior_std must be positive and finite, got {delta_prior_std}")
        self.parameterisation = parameterisation
        self.log_delta = bool(log_delta) and parameterisation != "position"
        n, flat = self.n_casters, self.nominal.ravel()
        prior, drift = self.noise.position_prior_std, self.noise.position_drift_std
        if parameterisation == "position":
            # positions = T params
            self.T = np.eye(2 * n)
            params, scale = flat.copy(), np.ones(2 * n)
        else:
            zero = np.flatnonzero(np.abs(flat) < _ZERO)
            if zero.size:
                i, coord = divmod(int(zero[0]), 2)
                raise ValueError(
                    f"parameterisation {parameterisation!r} needs non-zero nominal coordinates: "
                    f"caster {i} has {'ab'[coord]}* = 0; use parameterisation='position'"
                )
            if parameterisation == "delta":
                self.T = np.zeros((2 * n, 2))
                self.T[0::2, 0], self.T[1::2, 1] = self.nominal[:, 0], self.nominal[:, 1]
                scale = np.abs(self.nominal).max(axis=0)
            else:
                self.T = np.diag(flat)
                scale = np.abs(flat)
            params = np.full(self.T.shape[1], 0.0 if self.log_delta else 1.0)
        param_std = prior if parameterisation == "position" else delta_prior_std
        # fictitious noise S in scale units: the position drift over the coordinate
        self._s_rate = (drift / scale) ** 2  # [1/s]
        self.dim_params = params.size
        self.kf = OdometryEKF(dim_x=3 + params.size, dim_z=3)
        self.kf.x = np.concatenate([np.zeros(3), params])
        self.kf.P = np.diag(np.concatenate([np.zeros(3), np.full(params.size, param_std**2)]))
        self.kf.R = self.noise.pose_covariance
        self._H = np.hstack([np.eye(3), np.zeros((3, params.size))])
        if self.initial_pose is not None:
            self._restart_pose(self.initial_pose)
            self._started = True
        self._twist = np.zeros(3)

    @property
    def x(self) -> FloatArray:
        """State ``(x, y, Phi, params)``; params: the coordinates, or ``ln delta`` (``delta`` with
        ``log_delta=False``)."""
        return self.kf.x

    @property
    def P(self) -> FloatArray:
        """State covariance."""
        return self.kf.P

    def predict(self, encoders: ArrayLike, dt: float) -> None:
        """Odometry step: least-squares twist with the current parameters, eq. (4), eq. (8)."""
        step = self.encoder_step(encoders, dt)
        if step is None:
            return
        rates, phi = step
        dt = float(dt)
        G = stacked_inverse_jacobian(self.geometry, self.positions, phi)
        # V = argmin |J^-1(p, phi) V - rates|  (eq. (1) inverted, twist_from_joint_rates on G)
        twist = np.linalg.lstsq(G, rates.ravel(), rcond=None)[0]
        self._twist = twist
        if not self._started:
            return
        GtG_inv = np.linalg.inv(G.T @ G)
        dtwist = self._twist_sensitivity(G, GtG_inv, rates.ravel() - G @ twist, twist[2])
        pose_next, F, B = integrate_pose_step(self.kf.x[:3], twist, dt)
        n_x = 3 + self.dim_params
        F_aug = np.eye(n_x)
        # F_aug = [[F, A], [0, I]],  A = d pose_{k+1} / d params = B dV/dp T  (eqs. (12), (13))
        F_aug[:3, :3], F_aug[:3, 3:] = F, B @ dtwist @ self._dpositions
        Q_aug = np.zeros((n_x, n_x))
        # Q = B Cov(V) B^T, Cov(V) = sigma^2 (G^T G)^-1 for white joint-rate noise
        Q_aug[:3, :3] = self.noise.joint_rate_std(dt) ** 2 * B @ GtG_inv @ B.T
        # S = drift^2 dt  (fictitious parameter noise; d ln delta = d delta / delta)
        s_rate = self._s_rate / self._scales**2 if self.log_delta else self._s_rate
        Q_aug[3:, 3:] = np.diag(s_rate * dt)
        self.kf.F, self.kf.Q = F_aug, Q_aug
        # P = F_aug P F_aug^T + Q_aug  (eq. (8))
        self.kf.predict(u=pose_next)

    def _twist_sensitivity(
        self, G: FloatArray, GtG_inv: FloatArray, residual: FloatArray, w: float
    ) -> FloatArray:
        """``dV / d(a_0, b_0, ...)`` of the least-squares twist, ``(3, 2N)``.

        With ``V = (G^T G)^-1 G^T z``: ``dV = (G^T G)^-1 (dG^T (z - G V) - G^T dG V)``. Only the
        third column of caster i's rows depends on ``(a_i, b_i)``, through the rigid-body pivot
        velocity ``(vx - w b_i, vy + w a_i)``: ``d/da_i = J_i^-1[:, 1]``,
        ``d/db_i = -J_i^-1[:, 0]`` (eq. (2)).
        """
        n = self.n_casters
        blocks = G.reshape(n, 3, 3)
        dcol = np.empty((n, 2, 3))  # d(third column of J_i^-1) / d(a_i, b_i)
        dcol[:, 0], dcol[:, 1] = blocks[:, :, 1], -blocks[:, :, 0]
        inner = -w * np.einsum("nki,njk->inj", blocks, dcol).reshape(3, 2 * n)
        inner[2] += np.einsum("njk,nk->nj", dcol, residual.reshape(n, 3)).ravel()
        return GtG_inv @ inner

    def _fuse_pose(self, z: FloatArray, y: FloatArray, S: FloatArray) -> None:
        """Pose update, eqs. (9)-(11), with ``H = [I 0]`` (Joseph form, heading wrapped)."""
        self.kf.update(z, lambda _x: self._H, lambda x: x[:3], residual=pose_residual)

    def _restart_pose(self, z: FloatArray) -> None:
        """Take the pose from the sample: uncertainty R, uncorrelated with the parameters."""
        kf = self.kf
        kf.x[:3] = z
        kf.P[:3, :] = kf.P[:, :3] = 0.0
        kf.P[:3, :3] = kf.R

    @property
    def _scales(self) -> FloatArray:
        """The parameters as positions are linear in: coordinates or delta (not ln delta)."""
        params = self.kf.x[3:]
        return np.exp(params) if self.log_delta else params

    @property
    def _dpositions(self) -> FloatArray:
        """``d positions.ravel() / d params``: ``T``, or ``T diag(delta)`` for ln delta states."""
        return self.T * self._scales if self.log_delta else self.T

    @property
    def positions(self) -> FloatArray:
        return (self.T @ self._scales).reshape(self.n_casters, 2)

    @property
    def position_covariance(self) -> FloatArray:
        """``(2N, 2N)`` covariance of ``positions.ravel()``: ``D P_params D^T`` [m^2],
        ``D = d positions / d params``."""
        D = self._dpositions
        return D @ self.kf.P[3:, 3:] @ D.T

    @property
    def position_std(self) -> FloatArray:
        return np.sqrt(np.diag(self.position_covariance)).reshape(self.n_casters, 2)

    @property
    def delta(self) -> FloatArray:
        """``(N, 2)`` scale factors ``(a_i / a_i*, b_i / b_i*)``; NaN where a nominal is 0."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(np.abs(self.nominal) < _ZERO, np.nan, self.positions / self.nominal)

    @property
    def pose(self) -> FloatArray:
        """World pose, heading wrapped to (-pi, pi]; NaN before the first pose sample."""
        if not self._started:
            return np.full(3, np.nan)
        out = self.kf.x[:3].copy()
        out[2] = wrap_angle(out[2])
        return out

    @property
    def twist(self) -> FloatArray:
        """Odometry twist of the last interval (current parameters)."""
        return self._twist.copy()
