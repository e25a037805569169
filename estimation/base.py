"""The interface shared by every caster-position estimator, and the noise model they assume.

Vocabulary is filterpy's (``x, P, F, Q, H, R, z, y, K, S``); arrays are 1-D in and out and shapes
are checked at the boundary (docs/design.md section 4).

Life cycle of an estimator fed from a log or from the simulated world::

    est = make_estimator("coupled", geometry, nominal)
    for each encoder sample k:
        est.predict(encoders_k, dt_k)      # first call only stores the reading
        est.update(pose_k or None)         # None: no sensor sample at this instant
    est.positions, est.position_std

The first pose sample initialises the pose when no ``initial_pose`` was given.
"""

from __future__ import annotations

import functools
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike
from scipy.stats import chi2

from estimation.kinematics import CasterGeometry, FloatArray, encoder_rates, wrap_angle


@dataclass(frozen=True)
class DrivenWheels:
    """What the encoders of motor-driven wheels cannot tell, for filters that run while driving.

    A velocity-servoed wheel turns at its command whether it rolls or slides, so its encoder
    reports the command, not the ground. The command comes from positions the agent believes,
    usually the filter's own estimate. Where those differ from the truth the modules cannot all
    roll: the object moves as a compromise between them, some wheels slide, and the sliding
    modules' readings describe rigid motion at the believed positions, so taken at face value
    they confirm the estimate they were computed from. Modules can also fight outright (an agent
    that commands wheel rates no rigid motion fits), or all scrub together while the object
    stays put. What stays true: a rolling module's readings, the steering encoder (passive), the
    axle's lateral no-slip, and the pose sensor. A filter for driven wheels therefore uses a
    module's wheels for the positions only while they roll, and says so through its std.

    Args:
        rolling_wheel_std: wheel-rate noise of a wheel that rolls (tyre creep) [rad/s]: a
            module's own yaw increment must agree with the others' to within it, and their
            common yaw with the pose sensor's turn, or the module is taken to slide. Tighter
            than the allowance ``NoiseModel.wheel_rate_std`` that weights the rows once
            accepted.
        lateral_slip_std: white side slip of each axle [m/s].
        motion_lag_std: how fast the object may fall behind or run ahead of the motion its
            wheels report, added to the dead reckoning ``(x, y)`` [m/s].
        motion_lag_yaw_std: the same for the heading [rad/s].
        slip_hold: a module found sliding is left out of the position updates for this long
            [s] (a slide lasts longer than one fusion interval).
        min_turn_rate: no position update over an interval in which the pose sensor sees the
            object turn slower than this [rad/s]: the information is proportional to the turn,
            and an undetected slip's pull on the positions to its inverse.
        check_probability: chi-square quantile of the consistency checks.
        report_after: a caster's estimate is reported once its std falls below this fraction
            of the prior std; until then its nominal position and prior std are (weak data
            from sliding wheels must not move it at random).
    """

    rolling_wheel_std: float = 0.5  # [rad/s]
    lateral_slip_std: float = 5e-4  # [m/s]
    motion_lag_std: float = 0.01  # [m/s]
    motion_lag_yaw_std: float = 0.02  # [rad/s]
    slip_hold: float = 1.0  # [s]
    min_turn_rate: float = 0.12  # [rad/s]
    check_probability: float = 0.999
    report_after: float = 0.7

    def __post_init__(self) -> None:
        for name in ("rolling_wheel_std", "lateral_slip_std", "motion_lag_std",
                     "motion_lag_yaw_std", "slip_hold", "min_turn_rate"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be non-negative and finite, got {value!r}")
        for name, top, closed in (("check_probability", 1.0, False),
                                  ("report_after", 1.0, True)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    0.0 < value <= top if closed else 0.0 < value < top):
                bracket = "]" if closed else ")"
                raise ValueError(f"{name} must lie in (0, {top:g}{bracket}, got {value!r}")


@dataclass(frozen=True)
class NoiseModel:
    """What the estimators assume about their sensors (defaults: docs/design.md section 5).

    Args:
        counts_per_rev: encoder resolution of every joint [counts/rev].
        encoder_reading: ``"floor"`` when a reading is the lower edge of its count (incremental
            quadrature counters, and the simulated encoders here), ``"round"`` when it is the
            nearest count. Sets :attr:`steering_offset`.
        pose_position_std: external pose sensor noise on x and y [m].
        pose_heading_std: external pose sensor noise on Phi [rad].
        wheel_rate_std: extra white noise on each wheel rate beyond quantisation, standing for
            small slip and ground irregularity [rad/s].
        acceleration_std: random-walk intensity of the object twist, for filters that carry it
            [m/s^2 for vx, vy; the same number in rad/s^2 per metre for w].
        position_prior_std: prior standard deviation of each caster coordinate around its
            nominal value [m].
        position_drift_std: fictitious parameter noise (the paper's S) [m/sqrt(s)].
        gate_probability: chi-square gate on the pose innovation; a pose whose NIS exceeds the
            quantile at this probability is rejected as an outlier (1.0 disables gating).
        driven: how the wheel encoders mislead while motors drive the wheels
            (:class:`DrivenWheels`); ``None`` for wheels that are pushed and roll (a calibration
            push, the paper's experiment).
    """

    counts_per_rev: int = 4096  # [counts/rev]
    encoder_reading: str = "floor"
    pose_position_std: float = 0.005  # [m]
    pose_heading_std: float = math.radians(0.3)  # [rad]
    wheel_rate_std: float = 0.02  # [rad/s]
    acceleration_std: float = 2.0  # [m/s^2]
    position_prior_std: float = 0.1  # [m]
    position_drift_std: float = 1e-5  # [m/sqrt(s)]
    gate_probability: float = 0.9999
    driven: DrivenWheels | None = None

    def __post_init__(self) -> None:
        if isinstance(self.counts_per_rev, bool) or not isinstance(
            self.counts_per_rev, (int, np.integer)
        ):
            raise ValueError(f"counts_per_rev must be an integer, got {self.counts_per_rev!r}")
        if self.counts_per_rev <= 0:
            raise ValueError(f"counts_per_rev must be positive, got {self.counts_per_rev!r}")
        if self.encoder_reading not in ("floor", "round"):
            raise ValueError(
                f"encoder_reading must be 'floor' or 'round', got {self.encoder_reading!r}"
            )
        for name in (
            "pose_position_std",
            "pose_heading_std",
            "acceleration_std",
            "position_prior_std",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        for name in ("wheel_rate_std", "position_drift_std"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be non-negative and finite, got {value!r}")
        if not 0.0 < self.gate_probability <= 1.0:
            raise ValueError(f"gate_probability must lie in (0, 1], got {self.gate_probability!r}")
        if self.driven is not None and not isinstance(self.driven, DrivenWheels):
            raise ValueError(f"driven must be a DrivenWheels or None, got {self.driven!r}")

    @property
    def steering_offset(self) -> float:
        """Correction added to a steering reading to centre it in its count [rad].

        Wheel angles enter only through differences, where a constant reading bias cancels; the
        steering angle is used as it is, so a floored reading would turn every measured pivot
        velocity by half a count (0.77 mrad at 4096 counts/rev), which biases dead reckoning
        and the caster positions by millimetres over a 30 s log.
        """
        return math.pi / self.counts_per_rev if self.encoder_reading == "floor" else 0.0

    @property
    def encoder_angle_std(self) -> float:
        """Quantisation noise of one encoder reading, ``q / sqrt(12)`` [rad]."""
        return 2.0 * math.pi / self.counts_per_rev / math.sqrt(12.0)

    def joint_rate_std(self, dt: float) -> float:
        """Standard deviation of a joint rate differenced over ``dt`` [rad/s] (wheel and steering).

        Two independent quantisation errors give ``q / sqrt(6)`` on the increment; the slip
        allowance ``wheel_rate_std`` adds in quadrature.
        """
        quant = math.sqrt(2.0) * self.encoder_angle_std / dt
        return math.hypot(quant, self.wheel_rate_std)

    @property
    def pose_covariance(self) -> FloatArray:
        """``R`` of the external pose sensor, 3 x 3 [m^2, m^2, rad^2]."""
        p, h = self.pose_position_std**2, self.pose_heading_std**2
        return np.diag([p, p, h])

    @functools.cached_property
    def gate(self) -> float:
        """NIS threshold for a 3-D pose innovation (inf when gating is off); computed once (a
        chi-square quantile costs more than a filter step)."""
        return (
            math.inf if self.gate_probability >= 1.0 else float(chi2.ppf(self.gate_probability, 3))
        )


class CasterEstimator(ABC):
    """Online estimator of the object pose and the caster positions ``(a_i, b_i)``.

    Subclasses set ``x`` and ``P`` (filterpy's names) and implement :meth:`predict`,
    :meth:`update` and the views below. ``y`` / ``nis`` hold the innovation and normalised
    innovation squared of the last pose update (``nan`` when the last update had no pose).

    Args:
        geometry: caster dimensions, shared by all modules.
        nominal: ``(N, 2)`` nominal caster positions ``(a_i*, b_i*)`` [m], the prior mean.
        noise: sensor and prior assumptions.
        initial_pose: ``(3,)`` known starting pose; ``None`` takes the first pose sample.
    """

    name: ClassVar[str]
    restart_after: ClassVar[int] = 10
    """Gated pose samples in a row after which the pose restarts from the sample."""
    online: ClassVar[bool] = True
    """``False`` for an estimator whose views solve all the data so far when first queried after
    new data (``batch``): each query mid-log then costs a whole solve, so query sparingly."""

    def __init__(
        self,
        geometry: CasterGeometry,
        nominal: ArrayLike,
        noise: NoiseModel | None = None,
        initial_pose: ArrayLike | None = None,
    ) -> None:
        nominal = np.array(nominal, dtype=float)
        if nominal.ndim != 2 or nominal.shape[1] != 2 or nominal.shape[0] < 1:
            raise ValueError(f"nominal must have shape (N, 2) with N >= 1, got {nominal.shape}")
        if not np.all(np.isfinite(nominal)):
            raise ValueError("nominal positions must be finite")
        self.geometry = geometry
        self.nominal = nominal
        self.n_casters = nominal.shape[0]
        self.noise = noise if noise is not None else NoiseModel()
        self.initial_pose = (
            None if initial_pose is None else _vector(initial_pose, 3, "initial_pose")
        )
        self.y: FloatArray = np.full(3, np.nan)
        self.nis: float = math.nan
        self.rejected: int = 0  # pose samples refused by the chi-square gate
        self._last_encoders: FloatArray | None = None  # reading of the previous predict()
        self._gated_in_a_row = 0
        self.restarts: int = 0  # pose re-initialisations after a run of gated samples

    def check_encoders(self, encoders: ArrayLike) -> FloatArray:
        """Encoder reading as a ``(3N,)`` float array, with a clear error when it is not one."""
        return _vector(encoders, 3 * self.n_casters, "encoders")

    def encoder_step(
        self, encoders: ArrayLike, dt: float
    ) -> tuple[FloatArray, FloatArray] | None:
        """Check one encoder reading and difference it against the previous one.

        Args:
            encoders: ``(3N,)`` readings [rad].
            dt: time since the previous reading [s]; ignored (not checked) on the first call.

        Returns:
            ``None`` on the first call (the reading is only stored), else
            :func:`~estimation.kinematics.encoder_rates` ``(rates (N, 3) [rad/s], phi_mid (N,))``.
        """
        current = self.check_encoders(encoders)
        previous = self._last_encoders
        if previous is not None:
            dt = self.check_dt(dt)
        self._last_encoders = current
        if previous is None:
            return None
        return encoder_rates(previous, current, dt, self.noise.steering_offset)

    @staticmethod
    def check_dt(dt: float) -> float:
        """Time since the previous reading as a positive finite float [s], else ``ValueError``."""
        if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating, np.integer)):
            raise ValueError(f"dt must be a number of seconds, got {dt!r}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be positive and finite, got {dt!r}")
        return float(dt)

    def gate_pose(self, nis: float) -> str:
        """Chi-square gate on a pose innovation, with recovery from a lost lock.

        An isolated sample beyond :attr:`NoiseModel.gate` is an outlier; :attr:`restart_after`
        of them in a row mean the filter, not the sensor, is wrong (a bad initial pose, a
        divergence), and the caller should restart its pose from the sample.

        Returns:
            ``"accept"``, ``"reject"`` (counted in :attr:`rejected`) or ``"restart"`` (counted
            in :attr:`restarts`).
        """
        if nis <= self.noise.gate:
            self._gated_in_a_row = 0
            return "accept"
        self._gated_in_a_row += 1
        if self._gated_in_a_row >= self.restart_after:
            self._gated_in_a_row = 0
            self.restarts += 1
            return "restart"
        self.rejected += 1
        return "reject"

    def check_pose(self, pose: ArrayLike) -> FloatArray:
        """Pose sample as a ``(3,)`` float array."""
        return _vector(pose, 3, "pose")

    @abstractmethod
    def predict(self, encoders: ArrayLike, dt: float) -> None:
        """Advance by one encoder sample.

        Args:
            encoders: ``(3N,)`` current readings ``(theta_L_i, theta_R_i, phi_i)`` [rad].
            dt: time since the previous reading [s]; ignored on the first call, which only
                stores the reading.
        """

    @abstractmethod
    def update(self, pose: ArrayLike | None) -> bool:
        """Fuse one external pose sample ``(x, y, Phi)`` [m, m, rad]; ``None`` is a skip.

        Returns:
            ``True`` when the sample was used, ``False`` when skipped or gated out.
        """

    def finish(self) -> None:
        """The data have ended (a log's last row has been given). Nothing to do for an estimator
        that is up to date; one that lags (:class:`estimation.latency.DelayedPose`) catches up."""
        return None

    @property
    @abstractmethod
    def positions(self) -> FloatArray:
        """``(N, 2)`` estimated caster positions [m]."""

    @property
    @abstractmethod
    def position_std(self) -> FloatArray:
        """``(N, 2)`` standard deviation of the estimated positions [m]."""

    @property
    @abstractmethod
    def pose(self) -> FloatArray:
        """``(3,)`` estimated world pose ``(x, y, Phi)``."""

    @property
    @abstractmethod
    def twist(self) -> FloatArray:
        """``(3,)`` estimated object-frame twist ``(vx, vy, w)`` over the last interval."""

    @property
    def position_covariance(self) -> FloatArray:
        """``(2N, 2N)`` covariance of ``positions.ravel()`` [m^2] (block-diagonal if unknown)."""
        return np.diag(self.position_std.ravel() ** 2)


def pose_residual(z: FloatArray, predicted: FloatArray) -> FloatArray:
    """Pose innovation ``y = z - h(x)`` with the heading difference wrapped to (-pi, pi] [rad].

    Usable as filterpy's ``residual`` argument.
    """
    y = np.subtract(z, predicted)
    y[2] = wrap_angle(y[2])
    return y


def innovation_nis(y: FloatArray, S: FloatArray) -> float:
    """Normalised innovation squared ``y^T S^-1 y`` (chi-square, ``len(y)`` dof, if consistent)."""
    return float(y @ np.linalg.solve(S, y))


def _vector(value: ArrayLike, size: int, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    if not np.isfinite(arr).all():
        bad = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise ValueError(f"{name} has a non-finite value at index {bad}")
    return arr
