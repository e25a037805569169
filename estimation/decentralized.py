"""One small filter per caster module: the modules of the paper's title as independent units.

Ohara, Lee, Okamoto, "Parameter Estimation Experiment and Development of Decentralized Caster
Modules". Module i knows only its own three encoders and the shared external pose sensor. Its
encoders give its pivot velocity in the object frame and the object's yaw rate
(:func:`~estimation.kinematics.module_motion`, docs/design.md section 3), independent of where it is
mounted; so module i dead-reckons its own pivot and learns its mounting position from the pose
sensor:

* state ``(p_x, p_y, Phi, a_i, b_i)``: pivot in the world [m], object heading [rad], mounting
  position in the object frame [m];
* predict: the pivot moves like a point of the object, eq. (4) with the pivot "twist"
  ``(v_Px, v_Py, w)``; ``Q`` carries the encoder noise through it;
* update: ``h = (p - R(Phi) (a_i, b_i), Phi)``, the object reference pose, heading residual wrapped.

The estimator's :attr:`pose` and :attr:`twist` fuse the modules' views (covariance-weighted mean
for the pose, plain mean for the twist). A pose sample is gated on the median of the modules'
NIS, so one diverged module cannot veto or admit it alone; a module whose own NIS fails while the
others agree does not fuse the sample but restarts its pivot from it (its encoders slipped, jumped
or froze since the previous sample); after rows missing from the log (a gap), every pivot restarts
from the next sample. Each module is a filterpy EKF.

Driven wheels (``NoiseModel.driven``, :class:`~estimation.base.DrivenWheels`) report their
commands, not the ground, and a module alone cannot compare its wheels with the others'. What it
can check without knowing where it sits is its own account of the object's turn since the last
pose sample against the sensor's: a module whose yaw disagrees is sliding, and one module
sliding or the object turning slower than ``min_turn_rate`` is no evidence about a mounting
position. Such a module does not fuse the sample but restarts its pivot from it, keeping its
mounting estimate and its variance (a sliding module stays out for ``slip_hold``), and a caster
is reported at its prior until its std falls below ``module_report_after`` of the prior. A driven
wheel's slip follows its command, so it persists between pose samples: the slip allowance on
the wheel rates is taken constant over that span (its dead-reckoning variance grows with the
square of the time since the last sample), not white.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import block_diag
from scipy.stats import chi2

from estimation.base import CasterEstimator, NoiseModel, innovation_nis, pose_residual
from estimation.coupled import pivot_fit
from estimation.faults import MISSING_ROWS
from estimation.kinematics import (
    CasterGeometry,
    FloatArray,
    integrate_pose_step,
    module_motion_matrix,
    rotation,
    wrap_angle,
)
from estimation.paper import OdometryEKF

_DISAGREES = "disagrees with the pose sensor"
_SLIDING = "its turn disagrees with the pose sensor's"


def reference_pose_jacobian(state: FloatArray) -> FloatArray:
    """``H = d h / d state`` of ``h = (p - R(Phi) c, Phi)`` at a module state, ``3 x 5``."""
    heading, a, b = state[2], state[3], state[4]
    c, s = math.cos(heading), math.sin(heading)
    return np.array(
        [
            [1.0, 0.0, s * a + c * b, -c, s],
            [0.0, 1.0, s * b - c * a, -s, -c],
            [0.0, 0.0, 1.0, 0.0, 0.0],
        ]
    )


def reference_pose(state: FloatArray) -> FloatArray:
    """``h(state) = (p - R(Phi) (a, b), Phi)``: the object reference pose a module believes."""
    out = state[:3].copy()
    out[:2] -= rotation(state[2]) @ state[3:5]
    return out


class DecentralizedEstimator(CasterEstimator):
    """N independent module filters sharing the pose sensor.

    Args:
        geometry: caster dimensions.
        nominal: ``(N, 2)`` nominal caster positions [m], each module's prior mean.
        noise: sensor and prior assumptions.
        initial_pose: ``(3,)`` known starting pose; ``None`` takes the first pose sample.
    """

    name = "decentralized"
    leaves_out_faults = True

    def __init__(
        self,
        geometry: CasterGeometry,
        nominal: ArrayLike,
        noise: NoiseModel | None = None,
        initial_pose: ArrayLike | None = None,
    ) -> None:
        super().__init__(geometry, nominal, noise, initial_pose)
        self.R_pose = self.noise.pose_covariance
        self.modules: list[OdometryEKF] = []
        for a, b in self.nominal:
            kf = OdometryEKF(dim_x=5, dim_z=3)
            kf.x = np.array([0.0, 0.0, 0.0, a, b])
            kf.P = np.diag([0.0, 0.0, 0.0] + [self.noise.position_prior_std**2] * 2)
            kf.R = self.R_pose
            self.modules.append(kf)
        self.module_nis = np.full(self.n_casters, np.nan)
        self._yaw_gate = float(chi2.ppf(
            self.noise.driven.check_probability, 1)) if self.noise.driven else math.inf
        self._module_twist = np.zeros((self.n_casters, 3))
        self._module_motion = np.zeros((self.n_casters, 3))  # (v_Px, v_Py, w) per module
        self._last_sample_time = 0.0  # [s] clock of the previous pose sample
        # driven wheels: each module's yaw since the previous sample [rad] and its variance
        # when rolling [rad^2], the previous sample's heading, the end of each module's hold
        self._yaw_since = np.zeros(self.n_casters)
        self._yaw_variance = 0.0
        self._last_heading: float | None = None
        self._held_until = np.zeros(self.n_casters)
        if self.initial_pose is not None:
            self._restart_pose(self.initial_pose)
            self._started = True

    def predict(self, encoders: ArrayLike, dt: float) -> None:
        """Each module dead-reckons its pivot with its own encoders, eq. (4)."""
        step = self.encoder_step(encoders, dt)
        if step is None:
            return
        rates, phi = step
        dt = float(dt)
        if self.gap and self._started:
            # rows missing: the motion across the gap is not measured; every pivot restarts
            # from the next pose sample (the shared pose step's first-sample start)
            for i in range(self.n_casters):
                self.reject_encoders(i, self.clock - dt, self.clock, MISSING_ROWS)
            self._started = False
        M = module_motion_matrix(self.geometry, phi)
        # (v_Px, v_Py, w)_i = M(phi_i) rates_i, covariance sigma^2 M M^T
        motion = (M @ rates[:, :, None])[:, :, 0]
        self._module_motion = motion
        cov = self.noise.joint_rate_std(dt) ** 2 * M @ M.transpose(0, 2, 1)
        drift = self.noise.position_drift_std**2 * dt
        driven = self.noise.driven
        if driven is not None:
            # a driven wheel's slip persists (it follows the command): its error since the last
            # pose sample grows as (sigma t)^2, not sigma^2 t, so each step adds
            # sigma^2 (t_k+1^2 - t_k^2) = sigma^2 dt (2 t_k + dt)
            since = self.clock - dt - self._last_sample_time
            cov = cov * (2.0 * since / dt + 1.0)
            self._yaw_since += motion[:, 2] * dt
            g = self.geometry
            # quantisation of the yaw increment, and rolling wheels' creep on the two wheels
            self._yaw_variance += 2.0 * (g.wheel_radius / (2.0 * g.half_track)) ** 2 * (
                driven.rolling_wheel_std * dt) ** 2
        for i, kf in enumerate(self.modules):
            a, b = kf.x[3:5]
            vx, vy, w = motion[i]
            self._module_twist[i] = (vx + w * b, vy - w * a, w)
            if not self._started:
                continue
            pose_next, F3, B3 = integrate_pose_step(kf.x[:3], motion[i], dt)
            kf.F = np.eye(5)
            kf.F[:3, :3] = F3
            # Q = B Cov(v_P, w) B^T on the pivot pose, drift on (a, b)
            kf.Q = np.zeros((5, 5))
            kf.Q[:3, :3] = B3 @ cov[i] @ B3.T
            kf.Q[3, 3] = kf.Q[4, 4] = drift
            # P = F P F^T + Q
            kf.predict(u=pose_next)

    def _pose_innovation(self, z: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``y`` against the fused pose; ``S`` per module, ``(N, 3, 3)``: ``H_i P_i H_i^T + R``."""
        S = np.empty((self.n_casters, 3, 3))
        for i, kf in enumerate(self.modules):
            H = reference_pose_jacobian(kf.x)
            S[i] = H @ kf.P @ H.T + self.R_pose
            self.module_nis[i] = innovation_nis(pose_residual(z, reference_pose(kf.x)), S[i])
        return pose_residual(z, self.pose), S

    def _pose_nis(self, y: FloatArray, S: FloatArray) -> tuple[float, float]:
        """The modules' mean NIS, and their median for the gate: one diverged module can
        neither veto a sample nor admit it alone."""
        return float(np.mean(self.module_nis)), float(np.median(self.module_nis))

    def _fuse_pose(self, z: FloatArray, y: FloatArray, S: FloatArray) -> None:
        """Every module whose own NIS passes the gate fuses the sample. A module that fails it
        while the others agree with the sensor has moved in a way the sample denies (its
        encoders slipped, jumped or froze since the previous sample): its pivot restarts from
        the sample, keeping its mounting estimate, and the readings since the previous sample
        are recorded in :attr:`rejected_encoders`."""
        gate = self.noise.gate
        learning = self._learning(z)
        for i, kf in enumerate(self.modules):
            if self.module_nis[i] > gate:
                self.reject_encoders(i, self._last_sample_time, self.clock, _DISAGREES)
                self._restart_module(kf, z)
            elif not learning[i]:
                self._restart_module(kf, z)
            else:
                kf.update(z, reference_pose_jacobian, reference_pose, residual=pose_residual)
        self._last_sample_time = self.clock
        self._start_turn(z)

    def _learning(self, z: FloatArray) -> np.ndarray:
        """``(N,)`` the modules whose wheels may teach their mounting position with the sample
        ``z``: all of them for wheels that are pushed; for driven wheels those whose own turn
        since the previous sample matches the sensor's (chi-square, 1 dof), out of a hold, while
        the object turns at least ``min_turn_rate`` (module docstring)."""
        driven = self.noise.driven
        n = self.n_casters
        if driven is None:
            return np.ones(n, bool)
        if self._last_heading is None:
            return np.zeros(n, bool)
        span = self.clock - self._last_sample_time
        turned = math.remainder(float(z[2]) - self._last_heading, 2.0 * math.pi)
        variance = self._yaw_variance + 2.0 * self.R_pose[2, 2] + (
            driven.motion_lag_yaw_std * span) ** 2
        sliding = (self._yaw_since - turned) ** 2 > self._yaw_gate * variance
        for i in np.flatnonzero(sliding):
            self.reject_encoders(int(i), self._last_sample_time, self.clock, _SLIDING)
        self._held_until[sliding] = self.clock + driven.slip_hold
        free = self._held_until <= self.clock + 1e-12
        return free & (abs(turned) >= driven.min_turn_rate * span)

    def _start_turn(self, z: FloatArray) -> None:
        """The sample ``z`` starts the next span of each module's turn."""
        self._last_heading = float(z[2])
        self._yaw_since[:] = 0.0
        self._yaw_variance = 0.0

    def _restart_pose(self, z: FloatArray) -> None:
        """Put every module's pivot where the sample and its mounting estimate say."""
        for kf in self.modules:
            self._restart_module(kf, z)
        self._last_sample_time = self.clock
        self._start_turn(z)

    def _restart_module(self, kf: OdometryEKF, z: FloatArray) -> None:
        """``p = z_xy + R(z_Phi) c``: the covariance follows from ``R`` and the mounting
        covariance."""
        c, P_cc = kf.x[3:5].copy(), kf.P[3:5, 3:5].copy()
        rot = rotation(z[2])
        J = np.zeros((5, 5))  # d(p, Phi, c) / d(z, c)
        J[:2, :2], J[:2, 2], J[:2, 3:] = np.eye(2), rot @ np.array([-c[1], c[0]]), rot
        J[2, 2] = 1.0
        J[3:, 3:] = np.eye(2)
        kf.x = np.concatenate([z[:2] + rot @ c, [z[2]], c])
        kf.P = J @ block_diag(self.R_pose, P_cc) @ J.T

    @property
    def x(self) -> FloatArray:
        """``(5N,)`` the module states side by side."""
        return np.concatenate([kf.x for kf in self.modules])

    @property
    def P(self) -> FloatArray:
        """``(5N, 5N)`` block-diagonal: the modules never exchange information."""
        return block_diag(*[kf.P for kf in self.modules])

    def _held_at_prior(self) -> np.ndarray:
        """``(N,)`` the casters reported at their prior
        (:attr:`DrivenWheels.module_report_after`)."""
        driven = self.noise.driven
        std = np.sqrt(np.array([np.diag(kf.P)[3:5] for kf in self.modules]))
        if driven is None:
            return np.zeros(self.n_casters, bool)
        return std.max(axis=1) > driven.module_report_after * self.noise.position_prior_std

    @property
    def positions(self) -> FloatArray:
        out = np.array([kf.x[3:5] for kf in self.modules])
        held = self._held_at_prior()
        out[held] = self.nominal[held]
        return out

    @property
    def position_std(self) -> FloatArray:
        std = np.sqrt(np.array([np.diag(kf.P)[3:5] for kf in self.modules]))
        std[self._held_at_prior()] = self.noise.position_prior_std
        return std

    @property
    def position_covariance(self) -> FloatArray:
        """``(2N, 2N)`` block-diagonal covariance of ``positions.ravel()`` [m^2]."""
        return block_diag(*[kf.P[3:5, 3:5] for kf in self.modules])

    @property
    def pose(self) -> FloatArray:
        """Covariance-weighted mean of the modules' reference poses; NaN before the first sample.

        The modules share the pose sensor, so their errors are correlated: the mean is sound,
        but the modules' information does not add up; no fused covariance is claimed.
        """
        if not self._started:
            return np.full(3, np.nan)
        means, infos = [], []
        for kf in self.modules:
            H = reference_pose_jacobian(kf.x)
            means.append(reference_pose(kf.x))
            infos.append(np.linalg.inv(H @ kf.P @ H.T))
        anchor = means[0][2]
        offsets = [pose_residual(m, np.array([0.0, 0.0, anchor])) for m in means]
        weighted = sum(info @ o for info, o in zip(infos, offsets, strict=True))
        fused = np.linalg.solve(np.sum(infos, axis=0), weighted)
        fused[2] = wrap_angle(anchor + fused[2])
        return fused

    @property
    def twist(self) -> FloatArray:
        """Mean of the modules' object twists ``(v_Px + w b_i, v_Py - w a_i, w)``; for driven
        wheels and three modules or more, the compromise of their pivot velocities at their
        estimated positions (:func:`~estimation.coupled.pivot_fit`): a sliding module's own
        yaw rate, which its lever arm multiplies, is what slides most."""
        if self.noise.driven is None or self.n_casters < 3:
            return self._module_twist.mean(axis=0)
        positions = np.array([kf.x[3:5] for kf in self.modules])
        return pivot_fit(self._module_motion, positions)[1]
