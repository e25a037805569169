"""The whitened least-squares model of a whole calibration log: one home for the batch estimator
(:mod:`estimation.batch`) and the Cramer-Rao bound (:mod:`estimation.crlb`).

The noise model is the one every filter assumes (:class:`~estimation.base.NoiseModel`), so the
optimum of this problem IS the reference the online estimators are measured against:

* Unknowns: the caster positions ``p = (a_0, b_0, ...)`` (2N) and, as nuisance, the object pose
  ``X_k`` at every log row (3T). The pose chain is a one-to-one re-parameterisation of "initial
  pose + one twist per encoder interval": the twist of interval k is the one that carries
  ``X_k`` to ``X_{k+1}`` by :func:`~estimation.kinematics.integrate_pose` (eq. (4)), see
  :func:`twist_between`. With poses as unknowns every residual touches two neighbouring rows, so
  the normal matrix of the nuisance is banded (bandwidth 5) instead of dense, and eliminating it
  (Schur complement, :func:`marginalise`) costs O(T).
* Encoder residuals, per caster and interval, in pivot-velocity space (DESIGN.md section 3):
  ``z = module_motion(rates, phi_mid)`` against ``h = (vx - w b, vy + w a, w)``, whitened with
  ``R = sigma^2 M(phi) M(phi)^T`` (``M``: :func:`~estimation.kinematics.module_motion_matrix`,
  ``sigma``: :meth:`NoiseModel.joint_rate_std`), i.e. eq. (1) per caster with white joint-rate
  noise.
* Pose residuals at sensor rows (heading wrapped), whitened with ``NoiseModel.pose_covariance``.
* A weak prior ``N(nominal, position_prior_std^2)`` on every caster coordinate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import cho_solve_banded, cholesky_banded

from estimation.base import NoiseModel
from estimation.kinematics import (
    CasterGeometry,
    FloatArray,
    encoder_rates,
    module_motion,
    module_motion_matrix,
    rotation,
    wrap_angle,
)
from estimation.logio import CalibrationLog

BANDWIDTH = 5
"""Upper bandwidth of the pose normal matrix: rows k and k+1 hold indices 3k .. 3k + 5."""
@dataclass(frozen=True)
class BatchProblem:
    """The data of the whitened least-squares problem (everything but the unknowns).

    Attributes:
        dt: ``(K,)`` encoder intervals [s], ``K = T - 1``.
        measured: ``(K, N, 3)`` what each module's encoders say, ``(v_Px, v_Py, w)``
            [m/s, m/s, rad/s] (:func:`~estimation.kinematics.module_motion`).
        whitening: ``(K, N, 3, 3)`` ``W`` with ``W^T W = R^-1`` for each of them.
        pose_rows: ``(M,)`` log rows of the pose samples.
        pose: ``(M, 3)`` pose samples ``(x, y, Phi)`` [m, m, rad].
        pose_weight: ``(3,)`` inverse standard deviations of a pose sample [1/m, 1/m, 1/rad].
        nominal: ``(N, 2)`` prior mean of the positions [m].
        prior_weight: inverse prior standard deviation of a coordinate [1/m].
    """

    dt: FloatArray
    measured: FloatArray
    whitening: FloatArray
    pose_rows: NDArray[np.int64]
    pose: FloatArray
    pose_weight: FloatArray
    nominal: FloatArray
    prior_weight: float

    @property
    def n_rows(self) -> int:
        """T, the number of log rows (pose unknowns)."""
        return self.dt.size + 1

    @property
    def n_casters(self) -> int:
        return self.nominal.shape[0]


@dataclass(frozen=True)
class WhitenedSystem:
    """Whitened residuals ``e`` and their Jacobians at one point (rows: encoder, pose, prior).

    Attributes:
        residual: ``(m,)`` whitened residuals (``~ N(0, I)`` at the truth).
        jn: ``(m, 3T)`` sparse Jacobian with respect to the poses (nuisance).
        jp: ``(m, 2N)`` dense Jacobian with respect to the positions.
        n_encoder: number of encoder residual rows (they come first).
        n_pose: number of pose residual rows (next; the prior rows, if any, are last).
    """

    residual: FloatArray
    jn: sp.csr_matrix
    jp: FloatArray
    n_encoder: int
    n_pose: int


@dataclass(frozen=True)
class Marginal:
    """The nuisance (poses) eliminated from the normal equations by a Schur complement.

    Attributes:
        information: ``(2N, 2N)`` ``S = Jp^T Jp - Jp^T Jn (Jn^T Jn)^-1 Jn^T Jp``, the information
            about the positions with the poses unknown.
        coupling: ``(3T, 2N)`` ``Y = (Jn^T Jn)^-1 Jn^T Jp``.
        factor: upper banded Cholesky factor of ``Jn^T Jn``.
    """

    information: FloatArray
    coupling: FloatArray
    factor: FloatArray

    def solve(self, rhs: FloatArray) -> FloatArray:
        """``(Jn^T Jn)^-1 rhs``."""
        return cho_solve_banded((self.factor, False), rhs)

def build_problem(
    geometry: CasterGeometry,
    nominal: ArrayLike,
    phis: ArrayLike,
    dt: ArrayLike,
    pose_rows: ArrayLike,
    noise: NoiseModel | None = None,
    rates: ArrayLike | None = None,
    pose: ArrayLike | None = None,
) -> BatchProblem:
    """Assemble the problem from mid-interval link angles and (optionally) measurements.

    Args:
        geometry: caster dimensions.
        nominal: ``(N, 2)`` prior mean of the positions [m].
        phis: ``(K, N)`` link angles at the middle of every interval [rad].
        dt: ``(K,)`` or scalar interval lengths [s].
        pose_rows: ``(M,)`` rows (0..K) that hold a pose sample.
        noise: the noise model (defaults when ``None``).
        rates: ``(K, N, 3)`` measured joint rates [rad/s]; ``None`` for zeros (Fisher
            information needs the Jacobian only).
        pose: ``(M, 3)`` pose samples; ``None`` for zeros.
    """
    noise = noise if noise is not None else NoiseModel()
    nominal = np.asarray(nominal, float)
    phis = np.asarray(phis, float)
    k, n = phis.shape
    if n != nominal.shape[0]:
        raise ValueError(f"phis hold {n} casters but nominal has {nominal.shape[0]}")
    dt = np.broadcast_to(np.asarray(dt, float), (k,)).copy()
    if not np.all(np.isfinite(dt) & (dt > 0)):
        raise ValueError("dt must be positive and finite in every interval")
    pose_rows = np.asarray(pose_rows, dtype=np.int64)
    if pose_rows.size == 0 or pose_rows.min() < 0 or pose_rows.max() > k:
        raise ValueError(f"pose_rows must be a non-empty set of rows in 0..{k}")
    sigma = np.array([noise.joint_rate_std(float(h)) for h in np.unique(dt)])
    sigma = sigma[np.searchsorted(np.unique(dt), dt)]
    # R = sigma^2 M M^T  ->  W = (sigma M)^-1.
    whitening = np.linalg.inv(module_motion_matrix(geometry, phis)) / sigma[:, None, None, None]
    measured = np.zeros((k, n, 3))
    if rates is not None:
        pivot, yaw = module_motion(geometry, np.asarray(rates, float).reshape(k, n, 3), phis)
        measured[..., :2], measured[..., 2] = pivot, yaw
    pose = np.zeros((pose_rows.size, 3)) if pose is None else np.asarray(pose, float)
    return BatchProblem(
        dt=dt, measured=measured, whitening=whitening, pose_rows=pose_rows, pose=pose,
        pose_weight=1.0 / np.sqrt(np.diag(noise.pose_covariance)), nominal=nominal,
        prior_weight=1.0 / noise.position_prior_std,
    )


def problem_from_log(
    log: CalibrationLog,
    geometry: CasterGeometry,
    nominal: ArrayLike,
    noise: NoiseModel | None = None,
    initial_pose: ArrayLike | None = None,
) -> BatchProblem:
    """The batch problem of a calibration log; a known ``initial_pose`` counts as one more pose
    sample of row 0 (with the sensor's noise)."""
    nominal = np.asarray(nominal, float)
    if log.n_casters != nominal.shape[0]:
        raise ValueError(f"log has {log.n_casters} casters but nominal has {nominal.shape[0]}")
    if log.t.size < 2:
        raise ValueError(f"log needs at least two rows, got {log.t.size}")
    bad = np.flatnonzero(np.diff(log.t) <= 0)
    if bad.size:
        raise ValueError(f"log row {bad[0] + 1}: t must increase, got {log.t[bad[0] + 1]!r} after "
                         f"{log.t[bad[0]]!r}")
    bad_rows, bad_cols = np.nonzero(~np.isfinite(log.encoders))
    if bad_rows.size:
        raise ValueError(f"log row {bad_rows[0]}: encoder column {bad_cols[0]} is not finite")
    rows = np.flatnonzero(log.has_pose)
    pose = log.pose[rows]
    if initial_pose is not None:
        rows, pose = np.concatenate([[0], rows]), np.vstack([initial_pose, pose])
    if rows.size == 0:
        raise ValueError("log has no sensor rows (x, y, Phi empty everywhere)")
    dt, rates, phis = log_intervals(log)
    return build_problem(geometry, nominal, phis, dt, rows, noise, rates=rates, pose=pose)


def log_intervals(log: CalibrationLog) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Every encoder interval of a log at once (:func:`~estimation.kinematics.encoder_rates`).

    Returns:
        ``(dt, rates, phi_mid)``: ``(K,)`` intervals [s], ``(K, N, 3)`` joint rates [rad/s] and
        ``(K, N)`` mid-interval link angles [rad].
    """
    dt = np.diff(log.t)
    n = log.n_casters
    rates, phis = encoder_rates(log.encoders[:-1].ravel(), log.encoders[1:].ravel(),
                                np.repeat(dt, n)[:, None])
    return dt, rates.reshape(-1, n, 3), phis.reshape(-1, n)


def twist_between(pose0: ArrayLike, pose1: ArrayLike, dt: ArrayLike) -> FloatArray:
    """The twist that :func:`~estimation.kinematics.integrate_pose` needs to carry ``pose0`` to
    ``pose1`` in ``dt`` (its exact inverse; headings not wrapped).

    Returns:
        ``(..., 3)`` object-frame twists ``(vx, vy, w)``.
    """
    return _twists_and_jacobians(np.asarray(pose0, float), np.asarray(pose1, float),
                                 np.asarray(dt, float))[0]


def _twists_and_jacobians(
    pose0: FloatArray, pose1: FloatArray, dt: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`twist_between` and its Jacobians with respect to ``pose0`` and ``pose1``."""
    dt = dt[..., None]
    heading = 0.5 * (pose0[..., 2] + pose1[..., 2])
    back = np.swapaxes(rotation(heading), -1, -2)  # R(-heading)
    twist = np.empty(pose0.shape)
    twist[..., :2] = np.einsum("...ij,...j->...i", back, pose1[..., :2] - pose0[..., :2]) / dt
    twist[..., 2] = (pose1[..., 2] - pose0[..., 2]) / dt[..., 0]
    d1 = np.zeros(pose0.shape + (3,))
    d1[..., :2, :2] = back / dt[..., None]
    # d/dheading R(-h) d = (vy, -vx) dt; heading = (Phi0 + Phi1) / 2.
    d1[..., 0, 2], d1[..., 1, 2] = 0.5 * twist[..., 1], -0.5 * twist[..., 0]
    d1[..., 2, 2] = 1.0 / dt[..., 0]
    d0 = -d1
    d0[..., :2, 2] = d1[..., :2, 2]
    return twist, d0, d1


def whitened_system(
    problem: BatchProblem,
    positions: ArrayLike,
    poses: ArrayLike,
    keep: NDArray[np.bool_] | None = None,
    prior: bool = True,
) -> WhitenedSystem:
    """Whitened residuals and Jacobians at ``(positions, poses)``: the one home of the model's
    derivatives, used by the solver, the covariance and the Cramer-Rao bound.

    Args:
        problem: the data.
        positions: ``(N, 2)`` caster positions [m].
        poses: ``(T, 3)`` pose at every row.
        keep: ``(M,)`` which pose samples take part (all when ``None``).
        prior: include the prior rows on the positions.
    """
    p = np.asarray(positions, float).reshape(-1, 2)
    poses = np.asarray(poses, float)
    n = problem.n_casters
    e_enc, (enc_row, enc_col, enc_val), jp_enc = _encoder_rows(problem, p, poses)
    keep = np.ones(problem.pose_rows.size, bool) if keep is None else keep
    rows = problem.pose_rows[keep]
    diff = problem.pose[keep] - poses[rows]
    diff[:, 2] = wrap_angle(diff[:, 2])
    e_pose = (diff * problem.pose_weight).ravel()  # e = W (z - X): de/dX = -W
    n_enc, n_pose, n_prior = e_enc.size, e_pose.size, 2 * n if prior else 0
    m = n_enc + n_pose + n_prior
    jn = sp.csr_matrix(
        (np.concatenate([enc_val, -np.tile(problem.pose_weight, rows.size)]),
         (np.concatenate([enc_row, n_enc + np.arange(n_pose)]),
          np.concatenate([enc_col, (3 * rows[:, None] + np.arange(3)).ravel()]))),
        shape=(m, 3 * problem.n_rows),
    )
    jp = np.zeros((m, 2 * n))
    jp[:n_enc] = jp_enc
    residual = [e_enc, e_pose]
    if prior:
        jp[n_enc + n_pose:] = problem.prior_weight * np.eye(2 * n)
        residual.append(problem.prior_weight * (p - problem.nominal).ravel())
    return WhitenedSystem(np.concatenate(residual), jn, jp, n_enc, n_pose)


def _encoder_rows(
    problem: BatchProblem, p: FloatArray, poses: FloatArray
) -> tuple[FloatArray, tuple[NDArray[np.int64], NDArray[np.int64], FloatArray], FloatArray]:
    """Encoder residuals ``e = W (z - h)`` (row ``3 (k N + i) + r``), their pose Jacobian as
    sparse triplets ``(row, col, value)`` and their dense ``(3KN, 2N)`` position Jacobian."""
    k, n = problem.dt.size, problem.n_casters
    twist, d0, d1 = _twists_and_jacobians(poses[:-1], poses[1:], problem.dt)
    w = problem.whitening
    vx, vy, om = twist[:, None, 0], twist[:, None, 1], twist[:, None, 2]
    # h = (vx - w b, vy + w a, w) of each caster and dh/dV = [[1, 0, -b], [0, 1, a], [0, 0, 1]].
    h = np.stack([vx - om * p[:, 1], vy + om * p[:, 0], np.broadcast_to(om, (k, n))], -1)
    e = np.einsum("knrs,kns->knr", w, problem.measured - h)
    dh_dv = np.zeros((n, 3, 3))
    dh_dv[:, 0, 0] = dh_dv[:, 1, 1] = dh_dv[:, 2, 2] = 1.0
    dh_dv[:, 0, 2], dh_dv[:, 1, 2] = -p[:, 1], p[:, 0]
    de_dv = -np.einsum("knrs,nsc->knrc", w, dh_dv)
    # blocks[k, i, j, r, c] = de_{k,i,r} / dX_{k+j, c}
    blocks = np.stack([np.einsum("knrc,kcd->knrd", de_dv, d) for d in (d0, d1)], 2)
    block_row = 3 * (np.arange(k)[:, None] * n + np.arange(n))
    row = block_row[:, :, None, None, None] + np.arange(3)[:, None]
    col = 3 * (np.arange(k)[:, None, None, None, None] + np.arange(2)[:, None, None]) + np.arange(3)
    row, col = np.broadcast_arrays(row, col)
    jp = np.zeros((k, n, 3, 2 * n))
    for i in range(n):
        # dh_i/d(a_i, b_i) = w [[0, -1], [1, 0], [0, 0]]: de/da = -w W[:, 1], de/db = w W[:, 0].
        jp[:, i, :, 2 * i] = -om * w[:, i, :, 1]
        jp[:, i, :, 2 * i + 1] = om * w[:, i, :, 0]
    return e.ravel(), (row.ravel(), col.ravel(), blocks.ravel()), jp.reshape(3 * k * n, 2 * n)


def marginalise(system: WhitenedSystem) -> Marginal:
    """Eliminate the poses: banded Cholesky of ``Jn^T Jn`` and the Schur complement onto the
    positions (the normal matrix of the poses is banded, so this costs O(T))."""
    hnn = (system.jn.T @ system.jn).tocsr()
    band = np.zeros((BANDWIDTH + 1, hnn.shape[0]))
    for offset in range(BANDWIDTH + 1):
        band[BANDWIDTH - offset, offset:] = hnn.diagonal(offset)
    factor = cholesky_banded(band, lower=False)
    hnp = system.jn.T @ system.jp
    coupling = cho_solve_banded((factor, False), hnp)
    information = system.jp.T @ system.jp - hnp.T @ coupling
    return Marginal(0.5 * (information + information.T), coupling, factor)
