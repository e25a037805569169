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

The pose update is the same for every filter and lives here (:meth:`CasterEstimator.update`):
skip on ``None``, check the sample, start the pose from the first one, innovation with the
heading wrapped, chi-square gate, restart after a run of gated samples. A filter implements only
the fusion itself (:meth:`~CasterEstimator._fuse_pose`, :meth:`~CasterEstimator._restart_pose`)
and, where its state is not ``(pose, ...)`` with covariance ``P``, the prediction of the pose.

What an estimator leaves out is recorded with times on its own clock (seconds since its first
reading, :attr:`CasterEstimator.clock`): pose samples refused by the gate
(:attr:`~CasterEstimator.rejected_pose_times`) and encoder intervals of a caster it did not use
(:attr:`~CasterEstimator.rejected_encoders`, through :meth:`~CasterEstimator.reject_encoders`).
"""

from __future__ import annotations

import functools
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np
from numpy.typing import ArrayLike
from scipy.stats import chi2

from estimation.kinematics import (
    CasterGeometry,
    FloatArray,
    encoder_rates,
    wrap_angle_float,
)

GAP_FACTOR = 3.0
"""A sample longer than this many times the typical one is a gap (rows missing from the log): a
jittery clock stretches a sample by far less, one dropped row doubles it."""


def check_finite_fields(settings: object, names: tuple[str, ...], *, positive: bool) -> None:
    """Raise ``ValueError`` naming the first field of ``names`` on ``settings`` that is not a
    finite number (a bool is not one) above 0 (``positive``) or at least 0."""
    for name in names:
        value = getattr(settings, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                math.isfinite(value) and (value > 0 if positive else value >= 0)):
            kind = "positive" if positive else "non-negative"
            raise ValueError(f"{name} must be {kind} and finite, got {value!r}")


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
        module_report_after: the same for a module filter alone (``decentralized``). A module
            cannot check its wheels against the others', so a slide its own turn check misses
            moves its estimate unseen; its shift is reported only once the data hold at least
            three times the prior's information (variance a quarter of the prior's).
    """

    rolling_wheel_std: float = 0.5  # [rad/s]
    lateral_slip_std: float = 5e-4  # [m/s]
    motion_lag_std: float = 0.01  # [m/s]
    motion_lag_yaw_std: float = 0.02  # [rad/s]
    slip_hold: float = 1.0  # [s]
    min_turn_rate: float = 0.12  # [rad/s]
    check_probability: float = 0.999
    report_after: float = 0.7
    module_report_after: float = 0.5

    def __post_init__(self) -> None:
        check_finite_fields(self, ("rolling_wheel_std", "lateral_slip_std", "motion_lag_std",
                                   "motion_lag_yaw_std", "slip_hold", "min_turn_rate"),
                            positive=False)
        for name, top, closed in (("check_probability", 1.0, False),
                                  ("report_after", 1.0, True),
                                  ("module_report_after", 1.0, True)):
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


class EncoderRejection(NamedTuple):
    """Encoder readings of one caster that an estimator left out.

    Attributes:
        caster: index of the caster (log column order).
        start, end: the span left out, on the estimator's :attr:`~CasterEstimator.clock` [s].
        reason: why, in a few words (``"inconsistent with the other casters"``...).
    """

    caster: int
    start: float
    end: float
    reason: str


class CasterEstimator(ABC):
    """Online estimator of the object pose and the caster positions ``(a_i, b_i)``.

    Attributes:
        x: the state vector (filterpy's name). For the filters that use the default pose
            prediction its first three entries are the object pose ``(x, y, Phi)``
            [m, m, rad]; what follows is the estimator's own (the positions, per-module
            states...), documented by each subclass.
        P: the covariance of ``x``.
        y: innovation of the last pose update (``nan`` when the last update had no pose).
        nis: its normalised innovation squared (``nan`` likewise).
        rejected: number of pose samples refused by the gate; their times are
            :attr:`rejected_pose_times`.
        restarts: pose restarts after a run of gated samples.
        rejected_encoders: :class:`EncoderRejection` list, the encoder intervals left out.
        clock: time of the newest reading since the first one [s].
        gap: whether the newest sample was a gap (:data:`GAP_FACTOR` times the typical sample):
            rows missing, the motion across it not measured.

    Subclasses implement :meth:`predict`, the views below, and the fusion of a pose sample
    (:meth:`_fuse_pose`, :meth:`_restart_pose`); :meth:`update` is shared.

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
    leaves_out_faults: ClassVar[bool] = False
    """``True`` for an estimator that finds encoder readings inconsistent with the rest (a wheel
    that slipped, jumped, froze) and leaves them out on its own, recording them in
    :attr:`rejected_encoders`. :func:`estimation.calibrate.calibrate` refuses a log with such
    faults (:func:`estimation.faults.screen_log`) to an estimator that does not."""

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
        self.rejected_pose_times: list[float] = []  # [s] on the clock, one per refused sample
        self.rejected_encoders: list[EncoderRejection] = []
        self.clock: float = 0.0  # [s] since the first reading
        self.gap = False
        self._typical_dt: float | None = None  # [s] running typical sample interval
        self._last_encoders: FloatArray | None = None  # reading of the previous predict()
        self._gated_in_a_row = 0
        self.restarts: int = 0  # pose re-initialisations after a run of gated samples
        self._started = False  # the pose is known (an initial pose or a first sample)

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
            self.advance_clock(dt)
        self._last_encoders = current
        if previous is None:
            return None
        return encoder_rates(previous, current, dt, self.noise.steering_offset)

    def advance_clock(self, dt: float) -> None:
        """Move :attr:`clock` on by a checked sample interval ``dt`` [s] and tell whether the
        sample was a :attr:`gap` (against a running typical interval that gaps do not move)."""
        self.clock += dt
        typical = self._typical_dt
        self.gap = typical is not None and dt > GAP_FACTOR * typical
        if typical is None:
            self._typical_dt = dt
        elif not self.gap:
            self._typical_dt = typical + 0.1 * (dt - typical)

    def reject_encoders(self, caster: int, start: float, end: float, reason: str) -> None:
        """Record that the readings of ``caster`` from ``start`` to ``end`` (on :attr:`clock`)
        were left out, for ``reason``. A span that continues the caster's previous one for the
        same reason extends it."""
        log = self.rejected_encoders
        for k in range(len(log) - 1, -1, -1):
            last = log[k]
            if last.caster != caster:
                continue
            if last.reason == reason and start <= last.end + 1e-9:
                log[k] = last._replace(end=max(last.end, end))
                return
            break
        log.append(EncoderRejection(int(caster), float(start), float(end), reason))

    @staticmethod
    def check_dt(dt: float) -> float:
        """Time since the previous reading as a positive finite float [s], else ``ValueError``."""
        if type(dt) is float and 0.0 < dt < math.inf:  # the common case, checked first
            return dt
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
        self.rejected_pose_times.append(self.clock)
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

    def update(self, pose: ArrayLike | None) -> bool:
        """Fuse one external pose sample ``(x, y, Phi)`` [m, m, rad]; ``None`` is a skip.

        The shared pose step: check the sample; bring the filter up to the sample's time
        (:meth:`_before_pose_update`); start the pose from the first sample; else the innovation
        ``y = z - h(x)`` (heading wrapped) and ``S = H P H^T + R`` (:meth:`_pose_innovation`),
        the chi-square gate on its NIS (:meth:`gate_pose`), and then :meth:`_fuse_pose`, or
        :meth:`_restart_pose` after :attr:`restart_after` gated samples in a row.

        Returns:
            ``True`` when the sample was used, ``False`` when skipped or gated out.
        """
        if pose is None:
            self._before_pose_update(None)
            self.y, self.nis = _NO_INNOVATION, math.nan
            return False
        z = self.check_pose(pose)
        self._before_pose_update(z)
        if not self._started:
            self._restart_pose(z)
            self._started = True
            self.y, self.nis = np.zeros(3), math.nan
            return True
        y, S = self._pose_innovation(z)
        self.y = y
        self.nis, statistic = self._pose_nis(y, S)
        decision = self.gate_pose(statistic)
        if decision == "reject":
            return False
        if decision == "restart":
            self._restart_pose(z)
            return True
        self._fuse_pose(z, y, S)
        return True

    def _before_pose_update(self, z: FloatArray | None) -> None:
        """Called by every :meth:`update`, with its sample ``z`` (``None``: no sample) before
        the sample is used: a filter that holds encoder data back (an interval not fused yet)
        fuses it here, so that the sample meets a state of its own time (and may check the
        interval against it)."""
        return None

    def _pose_innovation(self, z: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(y, S)`` of a pose sample: ``y = z - x[:3]`` (heading wrapped) and
        ``S = P[:3, :3] + R`` (``H = [I 0]``), for a state that starts with the pose."""
        S = self._pose_covariance_block() + self.noise.pose_covariance
        return pose_residual(z, self._predicted_pose()), S

    def _predicted_pose(self) -> FloatArray:
        """``h(x)``, the pose the state predicts: ``x[:3]``."""
        return self.x[:3]

    def _pose_covariance_block(self) -> FloatArray:
        """``H P H^T``, the covariance of :meth:`_predicted_pose`: ``P[:3, :3]``."""
        return self.P[:3, :3]

    def _pose_nis(self, y: FloatArray, S: FloatArray) -> tuple[float, float]:
        """``(nis, statistic)``: the NIS to report and the one the gate tests (the same here)."""
        nis = innovation_nis(y, S)
        return nis, nis

    def _fuse_pose(self, z: FloatArray, y: FloatArray, S: FloatArray) -> None:
        """Fuse an accepted sample ``z`` with innovation ``y`` and its covariance ``S``."""
        raise NotImplementedError(f"{type(self).__name__} does not fuse pose samples")

    def _restart_pose(self, z: FloatArray) -> None:
        """Take the pose from the sample ``z`` (the first one, or after a run of gated ones),
        keeping what is known about the rest of the state."""
        raise NotImplementedError(f"{type(self).__name__} does not restart its pose")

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


_NO_INNOVATION = np.full(3, np.nan)
_NO_INNOVATION.flags.writeable = False  # y after update(None), shared (read-only)


def pose_residual(z: FloatArray, predicted: FloatArray) -> FloatArray:
    """Pose innovation ``y = z - h(x)`` with the heading difference wrapped to (-pi, pi] [rad].

    Usable as filterpy's ``residual`` argument.
    """
    y = np.subtract(z, predicted)
    y[2] = wrap_angle_float(float(y[2]))
    return y


def innovation_nis(y: FloatArray, S: FloatArray) -> float:
    """Normalised innovation squared ``y^T S^-1 y`` (chi-square, ``len(y)`` dof, if consistent).

    A pose innovation (3 entries) is whitened by the Cholesky factor of ``S`` on Python floats,
    which costs less than numpy's solve of one small system."""
    if y.shape == (3,):
        (s00, s01, s02), (_, s11, s12), (_, _, s22) = S.tolist()
        y0, y1, y2 = y.tolist()
        if s00 > 0.0:  # S = L L^T;  y^T S^-1 y = |L^-1 y|^2
            l00 = math.sqrt(s00)
            l10, l20 = s01 / l00, s02 / l00
            d11 = s11 - l10 * l10
            if d11 > 0.0:
                l11 = math.sqrt(d11)
                l21 = (s12 - l20 * l10) / l11
                d22 = s22 - l20 * l20 - l21 * l21
                if d22 > 0.0:
                    w0 = y0 / l00
                    w1 = (y1 - l10 * w0) / l11
                    w2 = (y2 - l20 * w0 - l21 * w1) / math.sqrt(d22)
                    return w0 * w0 + w1 * w1 + w2 * w2
    return float(y @ np.linalg.solve(S, y))


def finite_array(values: FloatArray) -> bool:
    """Whether every entry of a float array is finite. A finite sum of squares has only finite
    terms (one product, cheaper than ``np.isfinite(values).all()``); a non-finite one (a
    non-finite entry, or an overflow) is checked entry by entry."""
    flat = values.reshape(-1)
    return math.isfinite(flat @ flat) or bool(np.isfinite(flat).all())


def _vector(value: ArrayLike, size: int, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    if not finite_array(arr):
        bad = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise ValueError(f"{name} has a non-finite value at index {bad}")
    return arr
