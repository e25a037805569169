"""Online estimator for casters driven by motors: the positions from the steering encoders.

A velocity-servoed wheel turns at its command whether it rolls or slides
(:class:`~estimation.base.DrivenWheels`), so while motors drive the casters the wheel encoders
mostly report what the agent asked for, computed from positions it believed: fused as rolling
(:mod:`estimation.coupled`), they confirm that belief. Two things in an interval do not echo
the command:

* **the object's motion.** The object moves as the compromise of its modules: the rigid motion
  closest, in least squares, to the pivot displacements the modules report, **at the true
  positions**. The pose sensor sees that motion, so it sees the positions through the fit.
* **the steering rows of eq. (2).** The link is passive: it swivels wherever the axle's lateral
  no-slip takes it. Row 3 of the inverse Jacobian (:func:`~estimation.kinematics.
  inverse_jacobian`) involves no wheel:

      (1)  dphi_i = -Uw - nbar_i . (Uxy + Uw J p_i) / s + beta_i T / s + noise

  over an interval of length ``T`` with object motion ``U`` (the twist held constant),
  ``nbar_i`` the mean link normal ``(-sin phi, cos phi)`` over the interval (object frame),
  ``s`` the caster offset and ``J`` the rotation by +90 deg. The twist changes inside an
  interval, so the filter sums (1) over its samples, each sample's motion its own compromise.
  ``beta_i`` is the axle's side slip along ``nbar_i`` [m/s]: a sliding wheel holds less
  sideways, so it persists while the module slides. It is a state, a first-order Gauss-Markov
  process (:class:`SteeringModel`) driven harder the faster the module slides (its residual in
  the compromise fit); the white rest grows with that speed too and carries the steering
  encoder's quantisation.

State ``x = (X, Y, Phi, a_0, b_0, ..., a_{N-1}, b_{N-1}, beta_0, ..., beta_{N-1})``. Per
interval (:meth:`SteeringEstimator._fuse`), four named steps:

1. **measure**: the module increments ``D`` with their noise (eq. (1) of
   :mod:`estimation.coupled`), each module's steering turn ``dphi_i`` and mean link normal.
2. **the compromise** (:func:`compromise_motion`): ``U`` as the rigid least-squares fit of the
   pivot displacements ``D_i[:2] = Uxy + Uw J p_i`` at the estimated positions, its Jacobian
   ``dU/dp`` and its covariance; ``U`` joins the state for this interval, correlated with the
   positions through ``dU/dp``.
   **Checked against the pose**: when a pose sample ends the interval, its innovation against
   the pose carried by ``U`` (eq. (4), with the compromise's covariance) must pass the
   chi-square gate (3 dof at :attr:`DrivenWheels.check_probability`). If it fails, the object
   did not move as its modules' compromise says: they slid together (an agent asking for more
   than the grip gives; the fit's residuals stay small when every module scrubs alike), and
   neither the compromise's dependence on the positions nor the steering rows mean anything.
   A slide lasts: for :attr:`DrivenWheels.slip_hold` the intervals move the pose as an
   interval with missing rows does (below), and teach the positions nothing.
3. **steering rows**: the iterated EKF update of ``(x, U)`` with (1) over the modules whose
   row passes a chi-square gate (1 dof at :attr:`DrivenWheels.check_probability`; the worst is
   left out until the rest pass). The rest must be more than half of the modules: where most
   axles slide sideways (the commands ask for more acceleration than the grip gives, and the
   object lags behind every module), no row is used. A module left out slid, which lasts: it
   stays out for :attr:`DrivenWheels.slip_hold`.
4. **propagate the pose** with ``U`` (eq. (4) of the paper), ``U`` marginalised; the side slips
   decay toward 0, the positions drift by ``position_drift_std``.

The wheel rows enter only through the compromise: how well they roll cannot be told from them.
A caster is reported at its nominal position with the prior std until its own std falls below
:attr:`DrivenWheels.report_after` of the prior (the motion and the steering see some casters
little; a mean moved by weak data must not be reported).

Wheels that are pushed (``noise.driven`` is ``None``) and fewer than three casters (the fit needs
three to have a residual) are fused by :class:`~estimation.coupled.CoupledEstimator`'s steps. An
interval with missing rows moves the pose by the compromise of what was read, uncoupled from the
positions (its motion was not measured).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike
from scipy.stats import chi2

from estimation.base import NoiseModel, check_finite_fields, innovation_nis, pose_residual
from estimation.coupled import CoupledEstimator, pivot_fit
from estimation.faults import INCONSISTENT, MISSING_ROWS, NOT_FOLLOWED
from estimation.intervals import FUSION_INTERVAL, interval_from_samples
from estimation.kinematics import (
    CasterGeometry,
    FloatArray,
    integrate_pose_step,
)

_TURN = np.array([[0.0, -1.0], [1.0, 0.0]])  # J, rotation by +90 deg
_ITERATIONS = 3  # Gauss-Newton steps of the steering update: (1) is bilinear in U and p
_PAIRWISE = 8  # numpy sums this many terms or more pairwise, fewer in order


@dataclass(frozen=True)
class SteeringModel:
    """How the steering rows and the compromise err (eq. (1) of the module docstring).

    Args:
        side_slip_std: white side slip of a rolling axle [m/s].
        side_slip_ratio: white side slip per unit of the module's slip speed, its residual in
            the compromise fit [1] (a wheel sliding along its path grips less across it).
        bias_std: stationary std of the persistent side slip ``beta`` [m/s], of an axle
            whose module rolls; the object sliding past all of its modules together is caught
            against the pose instead (step 2 of the module docstring).
        bias_ratio: its stationary std grows by this much per unit of the module's slip speed
            over the interval [1].
        bias_time: its correlation time [s].
        motion_scale: variance of the compromise motion in units of its fit's own
            (residual scatter plus the encoders' noise, the slips taken independent): the
            modules' slips share causes (the agent's commands, the loads) and persist, which an
            independent error would average away.
    """

    side_slip_std: float = 1e-3  # [m/s]
    side_slip_ratio: float = 0.2
    bias_std: float = 2e-3  # [m/s]
    bias_ratio: float = 0.5
    bias_time: float = 3.0  # [s]
    motion_scale: float = 4.0

    def __post_init__(self) -> None:
        check_finite_fields(self, ("side_slip_std", "side_slip_ratio", "bias_std", "bias_ratio"),
                            positive=False)
        check_finite_fields(self, ("bias_time", "motion_scale"), positive=True)


def compromise_motion(
    D: FloatArray, positions: FloatArray, R: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """The object's motion over an interval as the compromise of its modules (step 2).

    ``U`` minimises ``sum_i |D_i[:2] - M_i U|^2`` with ``M_i = [I, J p_i]``: the rigid motion
    closest to the reported pivot displacements at ``positions``
    (:func:`~estimation.coupled.pivot_fit`). By implicit differentiation
    of the normal equations ``sum M_i^T r_i = 0`` (``r_i``: the residuals),
    ``dU/dp_i = (sum M^T M)^-1 [[-Uw J], [r_i^T J - Uw p_i^T]]``.

    Written entry by entry, since the batched form runs it over many envs at once (numpy's
    small-matrix products cost a call per matrix): ``sum M^T M = [[n, 0, sum jx], [0, n,
    sum jy], [., ., sum |p|^2]]`` with ``J p = (jx, jy)``.

    Args:
        D: ``(N, 3)`` module increments [m, m, rad], N >= 3.
        positions: ``(N, 2)`` caster positions [m].
        R: ``(N, 3, 3)`` the increments' encoder noise.

    Returns:
        ``(U, dU/dp (3, 2N), cov_fit (3, 3), G (N, 3, 3), r (N, 2))`` with ``U = sum G_i D_i``;
        ``cov_fit = (s^2 + e^2) (sum M^T M)^-1``, ``s^2`` the residual variance per coordinate
        and ``e^2`` the encoders' mean variance of a pivot coordinate; ``r`` the residuals [m].
        Leading axes of the arguments (many envs' intervals) lead every result.
    """
    lead, n = positions.shape[:-2], positions.shape[-2]
    G, U, r = pivot_fit(D, positions)
    px, py = positions[..., 0], positions[..., 1]
    jx, jy = -py, px  # J p_i
    rx, ry, Uw = r[..., 0], r[..., 1], U[..., 2:]
    sx, sy = jx.sum(axis=-1), jy.sum(axis=-1)
    # (sum M^T M)^-1 through the Schur complement of its yaw entry, sum |p|^2 - |sum J p|^2 / n
    c = n * (jx * jx + jy * jy).sum(axis=-1) - (sx * sx + sy * sy)  # n times that complement
    ax, ay = sx / c, sy / c
    normal = np.empty(lead + (3, 3))
    normal[..., 0, 0], normal[..., 1, 1] = (1.0 + sx * ax) / n, (1.0 + sy * ay) / n
    normal[..., 0, 1] = normal[..., 1, 0] = sx * ay / n
    normal[..., 0, 2] = normal[..., 2, 0] = -ax
    normal[..., 1, 2] = normal[..., 2, 1] = -ay
    normal[..., 2, 2] = n / c
    # dU/dp_i = (sum M^T M)^-1 [[-Uw J], [r_i^T J - Uw p_i^T]]
    dgx, dgy = ry - Uw * px, -rx - Uw * py
    dU = np.empty(lead + (3, n, 2))
    uw = Uw[..., None]
    dU[..., 0] = normal[..., :, 2, None] * dgx[..., None, :] - normal[..., :, 1, None] * uw
    dU[..., 1] = normal[..., :, 0, None] * uw + normal[..., :, 2, None] * dgy[..., None, :]
    scatter = (rx * rx + ry * ry).sum(axis=-1) / (2 * n - 3)
    encoders = (R[..., 0, 0] + R[..., 1, 1]).sum(axis=-1) / n / 2.0
    cov_fit = (scatter + encoders)[..., None, None] * normal
    return U, dU.reshape(lead + (3, 2 * n)), cov_fit, G, r


def steering_turn(U: FloatArray, positions: FloatArray, normal: FloatArray,
                  offset: float) -> FloatArray:
    """Eq. (1) without the side slip: each module's steering turn over an interval of object
    motion ``U`` (the twist held constant), ``-Uw - nbar_i . (Uxy + Uw J p_i) / s`` [rad].

    Args:
        U: ``(3,)`` object motion over the interval (object frame) [m, m, rad].
        positions: ``(N, 2)`` caster positions [m].
        normal: ``(N, 2)`` mean link normals ``nbar_i`` over the interval (object frame).
        offset: caster offset ``s`` [m].

    Returns:
        ``(N,)``; leading axes broadcast (``U`` ``(K, ..., 3)`` and ``normal``
        ``(K, ..., N, 2)``: every sample's turn, ``(K, ..., N)``).
    """
    pivots = U[..., None, :2] + U[..., None, 2:] * (positions @ _TURN.T)  # Uxy + Uw J p_i
    return -U[..., 2:] - np.sum(normal * pivots, axis=-1) / offset


def carry_slips(x: FloatArray, P: FloatArray, slips: slice, decay: FloatArray | float,
                model: SteeringModel,
                slip_speed: FloatArray | float = 0.0) -> tuple[FloatArray, FloatArray]:
    """``(x, P)`` with the side slips ``x[slips]`` carried over an interval: the first-order
    Gauss-Markov step ``beta_k+1 = a beta_k + w`` of :class:`SteeringModel`, driven harder the
    faster each module slides (``slip_speed`` [m/s], its residual in the compromise fit).

    Args:
        x, P: ``(..., d)`` states and ``(..., d, d)`` covariances.
        slips: where the side slips sit in ``x``.
        decay: ``a = exp(-T / bias_time)``, a float or ``(..., 1)``.
        model: the side slips' process.
        slip_speed: ``(..., N)`` or a float.
    """
    # beta_k+1 = a beta_k + w,  var(w) = (bias_std^2 + (bias_ratio v)^2) (1 - a^2)
    scale = np.ones(x.shape)
    scale[..., slips] = decay
    x, P = x * scale, P * (scale[..., :, None] * scale[..., None, :])
    drive = model.bias_std**2 + (model.bias_ratio * np.asarray(slip_speed)) ** 2
    diagonal = np.arange(slips.start, slips.stop)
    P[..., diagonal, diagonal] += drive * (1.0 - decay**2)
    return x, P


def with_motion(x: FloatArray, P: FloatArray, U: FloatArray, dU: FloatArray,
                cov_u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``(z, Pz)``: the state with the interval's motion ``U`` appended (step 2),
    ``U = U(p_hat) + dU/dp (p - p_hat) + w``, ``cov(w) = cov_u``, the positions at
    ``x[3:3 + 2N]``. Leading axes carry through."""
    dim, positions = x.shape[-1], slice(3, 3 + dU.shape[-1])
    GP = dU @ P[..., positions, :]  # G = [0, dU/dp, 0]:  G P
    Pz = np.empty(x.shape[:-1] + (dim + 3, dim + 3))
    Pz[..., :dim, :dim], Pz[..., dim:, :dim] = P, GP
    Pz[..., :dim, dim:] = np.swapaxes(GP, -1, -2)
    Pz[..., dim:, dim:] = GP[..., positions] @ np.swapaxes(dU, -1, -2) + cov_u
    z = np.empty(x.shape[:-1] + (dim + 3,))
    z[..., :dim], z[..., dim:] = x, U
    return z, Pz


def matched_scale(y: FloatArray, S_rest: FloatArray, S_motion: FloatArray) -> FloatArray:
    """The factor on a motion's covariance that gives a pose innovation its expected size:
    ``y ~ N(0, S_rest + lam S_motion)`` matched in its second moment after whitening by
    ``S_rest = L L^T``, ``lam = (|L^-1 y|^2 - 3) / tr(L^-1 S_motion L^-T)``, at least 1.

    Args:
        y: ``(..., 3)`` pose innovations (heading wrapped).
        S_rest: ``(..., 3, 3)`` their covariance but the motion's (the pose before it, the
            sensor).
        S_motion: ``(..., 3, 3)`` the motion's part at factor 1.

    Returns:
        ``(...)`` the factors (a float for one innovation).
    """
    L = np.linalg.cholesky(S_rest)
    yw = np.linalg.solve(L, y[..., None])[..., 0]
    half = np.linalg.solve(L, S_motion)  # L^-1 S_motion
    M = np.linalg.solve(L, np.swapaxes(half, -1, -2))  # L^-1 S_motion L^-T (S_motion symmetric)
    trace = np.trace(M, axis1=-2, axis2=-1)
    return np.maximum(1.0, ((yw * yw).sum(axis=-1) - 3.0) / np.maximum(trace, 1e-300))


def steering_row_variance(residual: FloatArray, span: FloatArray | float, offset: float,
                          counts_per_rev: int, model: SteeringModel) -> FloatArray:
    """The white noise of (1) per module, ``(..., N)`` [rad^2]: the two steering readings'
    quantisation and the side slip over the interval, growing with the module's slip speed
    (its residual in the compromise fit, ``(..., N, 2)`` [m], over the span ``T`` [s])."""
    q = 2.0 * math.pi / counts_per_rev
    slip_speed = np.sqrt((residual * residual).sum(axis=-1)) / span
    side = model.side_slip_std**2 + (model.side_slip_ratio * slip_speed) ** 2
    return q * q / 6.0 + side * (span / offset) ** 2


@functools.cache
def _position_entries(n: int, width: int) -> np.ndarray:
    """Flat indices of the entries ``[i, 3 + 2 i]`` of ``(n, width)`` rows (row ``i``'s
    derivative by its own caster's ``a_i``)."""
    i = np.arange(n)
    return i * width + 3 + 2 * i


class SteeringRows(NamedTuple):
    """Eq. (1) over an interval's samples, prepared for its iterated update (step 3), with the
    sums over the samples taken once: summed over the samples, (1) is
    ``-W - (A + jx Bx + jy By) / s`` at the positions' ``J p = (jx, jy)``, whatever the
    linearisation point. Each array has an env axis ``E`` first (one for the single
    estimator, K for the batched form); the sums are kept divided by ``s``, as (1) uses them.

    Attributes:
        fitted: ``(E, 3)`` the interval's compromise, the samples' motions summed.
        base: ``(E, N)`` ``-W - A / s``, with ``A = sum_k nbar_k . Uxy_k`` and
            ``W = sum_k Uw_k``.
        bx, by: ``(E, N)`` ``sum_k Uw_k nbar_k / s``, each way.
        nx, ny: ``(E, N)`` the time-weighted mean link normal ``nbar_i``, over ``s``
            [1/m].
        variance: ``(E, N)`` the white noise of (1) [rad^2].
        H: ``(E, N, dim + 3)`` the Jacobian's entries that do not change with the
            linearisation point (the side slips and ``Uxy``).
        slip: ``(E, 1)`` ``T / s``, the side slips' factor in (1) [s/m].
    """

    fitted: FloatArray
    base: FloatArray
    bx: FloatArray
    by: FloatArray
    nx: FloatArray
    ny: FloatArray
    variance: FloatArray
    H: FloatArray
    slip: FloatArray

    @classmethod
    def of(cls, G: FloatArray, shifts: tuple[FloatArray, FloatArray],
           normals: tuple[FloatArray, FloatArray], normal: FloatArray, residual: FloatArray,
           span: FloatArray, offset: float, counts_per_rev: int, model: SteeringModel,
           dim: int) -> SteeringRows:
        """The rows of an interval: its compromise map ``G`` ``(E, N, 3, 3)``, each sample's
        pivot displacements ``(dx, dy)`` and link normals ``(-sin phi, cos phi)`` (object
        frame) as pairs of ``(K, E, N)`` arrays, their time-weighted mean normal ``(E, N, 2)``,
        each module's residual in the compromise fit ``(E, N, 2)`` [m], the span ``(E, 1)``
        [s], the caster offset [m], the steering encoder's resolution [counts/rev], the model
        and the length ``dim`` of ``z``."""
        variance = steering_row_variance(residual, span, offset, counts_per_rev, model)
        # the samples' compromise motions (G's yaw column is zero)
        sx, sy = shifts
        mx = (G[:, :, 0, 0] * sx + G[:, :, 0, 1] * sy).sum(axis=-1)  # (K, E)
        my = (G[:, :, 1, 0] * sx + G[:, :, 1, 1] * sy).sum(axis=-1)
        mw = (G[:, :, 2, 0] * sx + G[:, :, 2, 1] * sy).sum(axis=-1)
        fitted = np.empty(mx.shape[1:] + (3,))
        fitted[:, 0], fitted[:, 1], fitted[:, 2] = mx.sum(axis=0), my.sum(axis=0), mw.sum(axis=0)
        kx, ky = normals
        mw = mw[..., None]
        A = (kx * mx[..., None] + ky * my[..., None]).sum(axis=0)
        Bx, By = (mw * kx).sum(axis=0), (mw * ky).sum(axis=0)
        nx, ny = normal[..., 0] / offset, normal[..., 1] / offset
        e, n = nx.shape
        H = np.zeros((e, n, dim))
        d = dim - 3
        H[..., d], H[..., d + 1] = -nx, -ny
        i = np.arange(n)
        slip = span / offset
        H[:, i, d - n + i] = slip
        return cls(fitted, -mw.sum(axis=0) - A / offset, Bx / offset, By / offset, nx, ny,
                   variance, H, slip)

    def subset(self, envs: np.ndarray) -> SteeringRows:
        """The rows of the envs ``envs`` only."""
        return SteeringRows(*(a[envs] for a in self))

    def linearised(self, z: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(h(z), H = dh/dz)`` of (1) summed over the samples, ``(E, N)`` and
        ``(E, N, dim + 3)``, at ``z = (x, U)`` ``(E, dim + 3)`` (the layout of
        :class:`SteeringEstimator`: the positions at ``3:3 + 2N``, the side slips after them,
        ``U`` last). Each sample's motion is its own compromise plus an equal share of the
        correction to ``U``."""
        nx, ny = self.nx, self.ny
        n = nx.shape[1]
        d = z.shape[-1] - 3
        jx, jy = -z[:, 4:3 + 2 * n:2], z[:, 3:3 + 2 * n:2]  # J p_i
        correction = z[:, d:] - self.fitted  # shared equally by the samples
        cx, cy, cw = correction[:, :1], correction[:, 1:2], correction[:, 2:]
        lever = nx * jx + ny * jy  # nbar . J p / s
        # h(z) = sum_k (1) at U_k = moves_k + correction dt_k / T, + beta T / s
        h = (self.base - (jx * self.bx + jy * self.by) - cw * (1.0 + lever)
             - (nx * cx + ny * cy) + z[:, d - n:d] * self.slip)
        H = self.H.copy()
        H[..., d + 2] = -1.0 - lever
        # dh / dp_i = -(sum_k Uw_k nbar_k^T J + Uw_c nbar^T J) / s, at H[:, i, 3 + 2 i (+ 1)]
        at = _position_entries(n, d + 3)
        flat = H.reshape(H.shape[0], -1)
        flat[:, at] = -(self.by + cw * ny)
        flat[:, at + 1] = self.bx + cw * nx
        return h, H


class SteeringInterval(NamedTuple):
    """One fusion interval of :class:`SteeringEstimator` (step 1).

    Attributes:
        D: ``(N, 3)`` module increments [m, m, rad] (eq. (1) of :mod:`estimation.coupled`).
        R: ``(N, 3, 3)`` their encoder noise.
        samples: ``(K, N, 3)`` the same per sample.
        normals: ``(K, N, 2)`` each sample's link normals ``(-sin phi, cos phi)`` at mid-sample.
        normal: ``(N, 2)`` their time-weighted mean ``nbar_i``.
        turn: ``(N,)`` each module's steering turn [rad].
    """

    D: FloatArray
    R: FloatArray
    samples: FloatArray
    normals: FloatArray
    normal: FloatArray
    turn: FloatArray


class SteeringEstimator(CoupledEstimator):
    """EKF over the pose, the caster positions and each axle's side slip, fusing the steering
    encoders and the object's compromise motion (module docstring).

    Args:
        geometry, nominal, noise, initial_pose, fusion_interval, slip_check: as
            :class:`~estimation.coupled.CoupledEstimator` (whose steps fuse pushed wheels).
        model: how the steering rows and the compromise err.
    """

    name = "steering"

    def __init__(
        self,
        geometry: CasterGeometry,
        nominal: ArrayLike,
        noise: NoiseModel | None = None,
        initial_pose: ArrayLike | None = None,
        *,
        fusion_interval: float = FUSION_INTERVAL,
        slip_check: bool = True,
        model: SteeringModel | None = None,
    ) -> None:
        super().__init__(geometry, nominal, noise, initial_pose,
                         fusion_interval=fusion_interval, slip_check=slip_check)
        if model is not None and not isinstance(model, SteeringModel):
            raise ValueError(f"model must be a SteeringModel, got {type(model).__name__}")
        self.model = model or SteeringModel()
        n = self.n_casters
        self.steers = self.driven is not None and n >= 3
        if self.steers:  # append the side slips beta to the state
            inner = self.dim_x
            self.dim_x = inner + n
            self._slips = slice(inner, inner + n)
            self.x = np.concatenate([self.x, np.zeros(n)])
            P = np.zeros((self.dim_x, self.dim_x))
            P[:inner, :inner] = self.P
            P[self._slips, self._slips] = np.eye(n) * self.model.bias_std**2
            self.P = P
            self._I = np.eye(self.dim_x)
            self._drift_index = np.arange(3, inner) * (self.dim_x + 1)
            p = self.driven.check_probability
            self._row_gate = math.inf if p >= 1.0 else float(chi2.ppf(p, 1))
            self._follow_gate = math.inf if p >= 1.0 else float(chi2.ppf(p, 3))
            self._sliding_until = -math.inf  # [s] on the clock: the modules slid together
            self._carried = np.r_[0:3, self.dim_x:self.dim_x + 3]  # pose and U in (x, U)
            self._carry = np.zeros((self.dim_x, self.dim_x + 3))  # T of _propagate_with
            self._carry[3:, 3:self.dim_x] = np.eye(self.dim_x - 3)
            self._rows_zero = np.zeros((n, self.dim_x + 3))  # H of the steering rows
            self._slip_entries = (np.arange(n), np.arange(inner, inner + n))  # their slips
        self.slid_together = 0  # pose samples the object did not follow its modules to

    def _fuse(self, pose: FloatArray | None = None) -> None:
        if not self.steers:
            super()._fuse(pose)
            return
        if self._gap:
            self._fuse_gap()
            return
        steering = self._measure_steering()
        z, Pz, G, residual = self._with_compromise(steering.D, steering.R)
        under_way = self.clock < self._sliding_until - 1e-12  # a slide began before
        if pose is not None and self._started and not self._follows(z, Pz, pose):
            # the modules slid together, and a slide lasts
            self._sliding_until = self.clock + self.driven.slip_hold
            self.slid_together += 1
        if self.clock < self._sliding_until - 1e-12:
            # under way, a sample shows where the object went; the one that starts a slide
            # may be an outlier instead, for the pose gate to judge
            self._fuse_sliding(steering, pose if under_way else None)
            return
        z, Pz = self._steering_rows(z, Pz, steering, G, residual)
        self._propagate_with(z, Pz, G)

    # ---- 1. measure -----------------------------------------------------------------------

    def _measure_steering(self) -> SteeringInterval:
        """The interval's module increments, in total and per sample, and its steering."""
        k, n, span = self._rows - 1, self.n_casters, self._span
        increments, phi, dt = self._samples()
        samples, noise = interval_from_samples(self.geometry, increments, phi, dt,
                                               self._readings[: k + 1, 2::3], self.noise,
                                               per_sample=True)
        normals = np.empty((k, n, 2))  # (-sin phi, cos phi)
        normals[..., 0], normals[..., 1] = -np.sin(phi), np.cos(phi)
        return SteeringInterval(samples.sum(axis=0), noise.covariance, samples, normals,
                                np.einsum("k,kni->ni", dt, normals) / span,
                                increments[:, 2::3].sum(axis=0))

    # ---- 2. the compromise ----------------------------------------------------------------

    def _decayed(self, slip_speed: FloatArray | float = 0.0) -> tuple[FloatArray, FloatArray]:
        """``(x, P)`` with the side slips carried over the interval (:func:`carry_slips`)."""
        return carry_slips(self.x, self.P, self._slips,
                           math.exp(-self._span / self.model.bias_time), self.model, slip_speed)

    def _with_compromise(
        self, D: FloatArray, R: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """The state carried over the interval with ``U`` appended: ``(z, Pz, G, r)``
        (:func:`compromise_motion`)."""
        n = self.n_casters
        U, dU, cov_fit, G, residual = self._compromise(D, self.x[self._positions].reshape(n, 2),
                                                       R)
        # each module's slip speed: np.linalg.norm(residual, axis=1) by its own operations
        x, P = self._decayed(np.sqrt((residual * residual).sum(axis=1)) / self._span)
        # U = U(p_hat) + dU/dp (p - p_hat) + w,  cov(w) = motion_scale cov_fit
        z, Pz = with_motion(x, P, U, dU, self.model.motion_scale * cov_fit)
        return z, Pz, G, residual

    def _compromise(
        self, D: FloatArray, positions: FloatArray, R: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """:func:`compromise_motion` of the one env, on Python floats below
        :data:`_PAIRWISE` casters: the same operations in the same order (numpy adds fewer
        terms than that in order), where numpy's calls cost more than these few numbers."""
        n = self.n_casters
        if n >= _PAIRWISE:
            return compromise_motion(D, positions, R)
        flat = positions.ravel().tolist()
        px, py, inv_n = flat[0::2], flat[1::2], 1.0 / n
        try:
            # pivot_maps: G_i[2, :2] = (J q_i)^T / sum |q|^2, q_i = p_i - mean p; and the sums
            # of J p = (-py, px) and |J p|^2 for the normal equations
            sum_x = sum_y = sum_jx = norms = 0.0
            for x, y in zip(px, py, strict=True):
                sum_x, sum_y, sum_jx = sum_x + x, sum_y + y, sum_jx + -y
                norms += (-y) * (-y) + x * x
            cx, cy = sum_x / n, sum_y / n
            turned = [(cy - y, x - cx) for x, y in zip(px, py, strict=True)]  # J q_i
            spread = 0.0
            for a, b in turned:
                spread += a * a + b * b
            # pivot_fit: U = sum G_i D_i
            G, ux, uy, uw = [], 0.0, 0.0, 0.0
            for (a, b), (dx, dy, _) in zip(turned, D.tolist(), strict=True):
                g20, g21 = a / spread, b / spread
                g00, g01, g10, g11 = inv_n + cy * g20, cy * g21, -cx * g20, inv_n - cx * g21
                G.append(((g00, g01, 0.0), (g10, g11, 0.0), (g20, g21, 0.0)))
                ux, uy, uw = ux + (g00 * dx + g01 * dy), uy + (g10 * dx + g11 * dy), uw + (
                    g20 * dx + g21 * dy)
            # (sum M^T M)^-1 through the Schur complement of its yaw entry
            c = n * norms - (sum_jx * sum_jx + sum_x * sum_x)
            ax, ay = sum_jx / c, sum_x / c
            off = sum_jx * ay / n
            normal = [[(1.0 + sum_jx * ax) / n, off, -ax], [off, (1.0 + sum_x * ay) / n, -ay],
                      [-ax, -ay, n / c]]
        except ZeroDivisionError:  # casters in one point or on one line: numpy's infinities
            return compromise_motion(D, positions, R)
        # the residuals r_i = D_i[:2] - Uxy - Uw J p_i; dU/dp_i = (sum M^T M)^-1 [[-Uw J],
        # [r_i^T J - Uw p_i^T]]
        residual, lean, scatter = [], [], 0.0
        for (dx, dy, _), x, y in zip(D.tolist(), px, py, strict=True):
            rx, ry = dx - ux + uw * y, dy - uy - uw * x
            residual.append((rx, ry))
            lean.append((ry - uw * x, -rx - uw * y))
            scatter += rx * rx + ry * ry
        dU = []
        for row in normal:
            for gx, gy in lean:
                dU += (row[2] * gx - row[1] * uw, row[0] * uw + row[2] * gy)
        encoders = 0.0
        for v in (R[:, 0, 0] + R[:, 1, 1]).tolist():
            encoders += v
        scale = scatter / (2 * n - 3) + encoders / n / 2.0
        return (np.array([ux, uy, uw]), np.array(dU).reshape(3, 2 * n),
                np.array([[scale * v for v in row] for row in normal]), np.array(G),
                np.array(residual))

    # ---- the compromise against the pose ------------------------------------------------

    def _follows(self, z: FloatArray, Pz: FloatArray, pose: FloatArray) -> bool:
        """Whether the pose sample that ends the interval passes the chi-square gate (3 dof at
        :attr:`DrivenWheels.check_probability`) against the pose carried by the compromise
        ``U`` (eq. (4)), with the compromise's covariance: the object moved as its modules'
        compromise says."""
        dim = self.dim_x
        predicted, F, B = integrate_pose_step(z[:3], z[dim:], 1.0)
        T = np.empty((3, 6))
        T[:, :3], T[:, 3:] = F, B
        carried = Pz.take(self._carried, axis=0).take(self._carried, axis=1)  # pose and U
        S = T @ carried @ T.T + self.R_pose
        return innovation_nis(pose_residual(pose, predicted), S) <= self._follow_gate

    def _fuse_sliding(self, interval: SteeringInterval, pose: FloatArray | None) -> None:
        """The object did not follow its modules (an agent asking for more than the grip
        gives): neither their compromise's dependence on the positions nor their steering rows
        mean anything while they slide together (:meth:`_fuse_uncoupled`, ``pose``: the
        sample that ends the interval, to size the motion's error by)."""
        for i in range(self.n_casters):
            self.reject_encoders(i, self.clock - self._span, self.clock, NOT_FOLLOWED)
        self._fuse_uncoupled(interval, pose)

    # ---- 3. steering rows -----------------------------------------------------------------

    def _steering_rows(self, z_hat: FloatArray, Pz: FloatArray, interval: SteeringInterval,
                       G: FloatArray, residual: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The iterated EKF update of ``(x, U)`` with eq. (1) over the modules whose row passes
        the gate. The twist changes inside an interval, so (1) is summed over its samples: each
        sample's motion is its own compromise (``G`` applied to its module increments) plus an
        equal share of the correction to the interval's ``U``. ``residual``: each module's
        residual in the compromise fit [m]."""
        n = self.n_casters
        # the modules not held out after a slide
        used = np.flatnonzero(self._held_until <= self.clock + 1e-12)
        if 2 * used.size <= n:
            return z_hat, Pz
        variance, H_rows, terms = self._rows_of(interval, G, residual)
        while True:
            z, turn, white = z_hat, interval.turn[used], np.diag(variance[used])
            for iteration in range(_ITERATIONS):
                h, Hu = self._linearised(H_rows, terms, z, used)
                # y = z - h(x_hat) to first order about the linearisation point
                y = turn - h - Hu @ (z_hat - z)
                HP = Hu @ Pz
                S = HP @ Hu.T + white
                # K = Pz H^T S^-1
                K = np.linalg.solve(S, HP).T
                if not iteration:
                    nis = y * y / np.diag(S)
                z = z_hat + K @ y
            worst = int(np.argmax(nis))
            if nis[worst] <= self._row_gate or 2 * (used.size - 1) <= n:
                break
            self._slid(int(used[worst]))
            used = np.delete(used, worst)
        if nis[worst] > self._row_gate:  # no majority of the modules agrees: no update
            for i in used:
                self._slid(int(i))
            self.inconsistent += 1
            return z_hat, Pz
        # Pz = Pz - K S K^T
        Pz = Pz - K @ S @ K.T
        return z, 0.5 * (Pz + Pz.T)

    def _rows_of(self, interval: SteeringInterval, G: FloatArray,
                 residual: FloatArray) -> tuple[FloatArray, FloatArray, list]:
        """:meth:`SteeringRows.of` of the one env: ``(variance (N,), H (N, dim + 3), terms)``,
        ``terms`` its ``base, bx, by, nx, ny`` and ``fitted`` as lists and ``slip``. Below
        :data:`_PAIRWISE` casters and samples on Python floats, by the same operations in the
        same order (:meth:`_compromise`)."""
        n, span, offset, dim = self.n_casters, self._span, self.geometry.offset, self.dim_x
        k = interval.samples.shape[0]
        if n >= _PAIRWISE or k >= _PAIRWISE:
            shifts, normals = interval.samples[:, None], interval.normals[:, None]
            rows = SteeringRows.of(G[None], (shifts[..., 0], shifts[..., 1]),
                                   (normals[..., 0], normals[..., 1]), interval.normal[None],
                                   residual[None], np.full((1, 1), span), offset,
                                   self.noise.counts_per_rev, self.model, dim + 3)
            terms = [a[0].tolist() for a in (rows.base, rows.bx, rows.by, rows.nx, rows.ny)]
            return rows.variance[0], rows.H[0], [*terms, rows.fitted[0].tolist(),
                                                 float(rows.slip[0, 0])]
        # steering_row_variance: the readings' quantisation and the side slip over the
        # interval, growing with the module's slip speed
        white, ratio = self.model.side_slip_std**2, self.model.side_slip_ratio
        q, slip = 2.0 * math.pi / self.noise.counts_per_rev, span / offset
        variance = []
        for rx, ry in residual.tolist():
            speed = ratio * (math.sqrt(rx * rx + ry * ry) / span)
            variance.append(q * q / 6.0 + (white + speed * speed) * (slip * slip))
        # each sample's compromise motion (G's yaw column is zero), their sums, and the sums
        # over the samples of (1)'s terms per module, in numpy's order
        g = [(row[0][:2], row[1][:2], row[2][:2]) for row in G.tolist()]
        fitted, turned = [0.0, 0.0, 0.0], 0.0
        A, Bx, By = [0.0] * n, [0.0] * n, [0.0] * n
        for sample, normals in zip(interval.samples.tolist(), interval.normals.tolist(),
                                   strict=True):
            mx = my = mw = 0.0
            for ((a0, a1), (b0, b1), (c0, c1)), (sx, sy, _) in zip(g, sample, strict=True):
                mx += a0 * sx + a1 * sy
                my += b0 * sx + b1 * sy
                mw += c0 * sx + c1 * sy
            fitted = [fitted[0] + mx, fitted[1] + my, fitted[2] + mw]
            turned += mw
            for i, (kx, ky) in enumerate(normals):
                A[i] += kx * mx + ky * my
                Bx[i] += mw * kx
                By[i] += mw * ky
        base = [-turned - a / offset for a in A]
        bx, by = [b / offset for b in Bx], [b / offset for b in By]
        nx, ny = (interval.normal / offset).T.tolist()
        H = self._rows_zero.copy()
        H[:, dim], H[:, dim + 1] = [-v for v in nx], [-v for v in ny]
        H[self._slip_entries] = slip
        return np.array(variance), H, [base, bx, by, nx, ny, fitted, slip]

    def _linearised(self, H: FloatArray, terms: list, z: FloatArray,
                    used: np.ndarray) -> tuple[FloatArray, FloatArray]:
        """:meth:`SteeringRows.linearised` of the one env, the modules ``used`` only: ``(h,
        H)`` at ``z``, on Python floats (the same operations, the same bits; numpy's calls
        cost more than these few numbers). ``H``: the rows' constant Jacobian ``(N, dim +
        3)``; ``terms``: their ``base, bx, by, nx, ny`` as lists, ``fitted`` and ``slip``."""
        base, bx, by, nx, ny, fitted, slip = terms
        n, d = self.n_casters, self.dim_x
        values = z.tolist()
        cx, cy, cw = (values[d + j] - fitted[j] for j in range(3))  # shared by the samples
        Hu = H[used]
        h = []
        for row, i in enumerate(used.tolist()):
            jx, jy = -values[4 + 2 * i], values[3 + 2 * i]  # J p_i
            lever = nx[i] * jx + ny[i] * jy
            h.append(base[i] - (jx * bx[i] + jy * by[i]) - cw * (1.0 + lever)
                     - (nx[i] * cx + ny[i] * cy) + values[d - n + i] * slip)
            Hu[row, d + 2] = -1.0 - lever
            Hu[row, 3 + 2 * i], Hu[row, 4 + 2 * i] = -(by[i] + cw * ny[i]), bx[i] + cw * nx[i]
        return np.array(h), Hu

    def _slid(self, module: int) -> None:
        """A module whose steering row failed the gate: its axle slid sideways, which lasts;
        it is left out for :attr:`DrivenWheels.slip_hold`."""
        self.reject_encoders(module, self.clock - self._span, self.clock, INCONSISTENT)
        self._held_until[module] = self.clock + self.driven.slip_hold
        self.slipped += 1

    # ---- 4. propagate the pose ------------------------------------------------------------

    def _propagate_with(self, z: FloatArray, Pz: FloatArray, G: FloatArray) -> None:
        """Eq. (4) with the interval's ``U`` (the last three entries of ``z``), then ``U``
        marginalised out."""
        dim, span = self.dim_x, self._span
        x, U = z[:dim].copy(), z[dim:]
        if self._started:
            pose, F, B = integrate_pose_step(x[:3], U, 1.0)
            T = self._carry.copy()
            T[:3, :3], T[:3, dim:] = F, B
            # x = f(x, U);  P = T Pz T^T
            x[:3] = pose
            P = T @ Pz @ T.T
        else:
            P = Pz[:dim, :dim].copy()
        P.flat[self._drift_index] += self.noise.position_drift_std**2 * span
        self.x, self.P = x, P
        self._increment, self._increment_span, self._motion_map = U.copy(), span, G
        self._next_interval(span)

    def _fuse_gap(self) -> None:
        """Rows are missing inside the interval: its motion was not measured
        (:meth:`_fuse_uncoupled`)."""
        for i in range(self.n_casters):
            self.reject_encoders(i, self.clock - self._span, self.clock, MISSING_ROWS)
        self.inconsistent += 1
        self._fuse_uncoupled(self._measure_steering())

    def _fuse_uncoupled(self, interval: SteeringInterval, pose: FloatArray | None = None) -> None:
        """An interval that tells nothing about the positions (rows missing, or the modules
        sliding together): the pose moves by the compromise of what was read, uncoupled from
        the positions, with the noise of its scatter as if the modules' errors were one (N
        times the independent figure), or, given the ``pose`` sample that ends the interval,
        as much more as its innovation shows (:func:`matched_scale`)."""
        n = self.n_casters
        x, P = self._decayed()
        U, dU, cov_fit, G, _ = self._compromise(interval.D, x[self._positions].reshape(n, 2),
                                                interval.R)
        cov = n * self.model.motion_scale * cov_fit
        if pose is not None and self._started:
            predicted, F, B = integrate_pose_step(x[:3], U, 1.0)
            cov = cov * matched_scale(pose_residual(pose, predicted),
                                      F @ P[:3, :3] @ F.T + self.R_pose, B @ cov @ B.T)
        z, Pz = with_motion(x, P, U, np.zeros_like(dU), cov)
        self._propagate_with(z, Pz, G)
