"""The whitened least-squares model of a whole calibration log: one home for the batch estimator
(:mod:`estimation.batch`) and the Cramer-Rao bound (:mod:`estimation.crlb`).

The measurements are the filters' interval measurements (:mod:`estimation.intervals`): over each
interval between two boundary rows (every pose row, at least every ``fusion_interval``), each
module's increments ``z_i = (dx_P, dy_P, dPhi)`` against ``h_i = (Ux - Uw b_i, Uy + Uw a_i, Uw)``.

* Unknowns: the caster positions ``p = (a_0, b_0, ...)`` (2N) and, as nuisance, one block per
  boundary row ``b``: the object pose ``X_b`` and (``shared_readings``, the default) the
  quantisation errors of that row's readings, ``u_b,i = eps_b,i / sigma_q`` (3 per module). The
  poses re-parameterise "initial pose + one displacement ``U`` per interval" one to one
  (:func:`interval_displacement`, exact for a twist constant over the interval; the change of the
  twist within an interval makes it err at second order in the interval's length).
* Interval residuals per module: ``e = W (z - h - sigma_q (G_first u_l + G_last u_l+1))`` with
  ``W^T W = independent^-1`` (:class:`~estimation.intervals.IntervalNoise`), and prior rows
  ``e = u``. Eliminating the ``u`` gives exactly the likelihood of the banded (MA(1)) covariance of
  the intervals: a boundary reading's error is shared by the two intervals it separates. So that
  ``W`` stays finite when ``wheel_rate_std = 0`` and the link does not turn (nothing else is
  independent then), ``independent`` is floored at :data:`INDEPENDENT_FLOOR` times the boundary
  readings' part.
* ``shared_readings=False``: intervals independent, ``W^T W = covariance^-1`` and no ``u``: what a
  filter fusing one interval at a time assumes (for comparison).
* Pose residuals at sensor rows (heading wrapped), whitened with ``NoiseModel.pose_covariance``.
* A weak prior ``N(nominal, position_prior_std^2)`` on every caster coordinate.
* Module-intervals left out (:meth:`BatchProblem.leaving_out`: an encoder fault, rows missing)
  keep :data:`LEFT_OUT_WEIGHT` of their whitening: the chain of poses stays connected where no
  pose sample anchors a boundary, and they tell the positions nothing.

Every residual touches two neighbouring blocks, so the normal matrix of the nuisance is banded
(half bandwidth ``2 m - 1`` for blocks of ``m`` unknowns) and eliminating it (Schur complement,
:func:`marginalise`) costs O(L).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.linalg import SuperLU, splu

from estimation.base import NoiseModel
from estimation.faults import gaps
from estimation.intervals import (
    FUSION_INTERVAL,
    interval_boundaries,
    log_interval_noise,
    log_measurements,
)
from estimation.kinematics import CasterGeometry, FloatArray, rotation, wrap_angle
from estimation.logio import CalibrationLog

LEFT_OUT_WEIGHT = 1e-6
"""Factor on the whitening of a module-interval left out (its information: the square)."""

INDEPENDENT_FLOOR = 1e-4
"""Least independent interval variance, as a fraction of the boundary readings' part (1 % in
standard deviation): keeps the whitening finite; negligible next to any real slip allowance."""


@dataclass(frozen=True)
class BatchProblem:
    """The data of the whitened least-squares problem (everything but the unknowns).

    Attributes:
        rows: ``(L + 1,)`` log rows of the interval boundaries (the pose unknowns).
        duration: ``(L,)`` interval lengths [s].
        measured: ``(L, N, 3)`` module increments ``(dx_P, dy_P, dPhi)`` [m, m, rad].
        whitening: ``(L, N, 3, 3)`` ``W`` of each interval measurement.
        first, last: ``(L, N, 3, 3)`` ``W sigma_q G_first`` and ``W sigma_q G_last``: whitened
            sensitivity to the boundary readings' normalised errors (zero without
            ``shared_readings``).
        shared_readings: whether the boundary readings' errors are unknowns (exact model).
        pose_index: ``(M,)`` boundary index (into ``rows``) of each pose sample.
        pose: ``(M, 3)`` pose samples ``(x, y, Phi)`` [m, m, rad].
        pose_weight: ``(3,)`` inverse standard deviations of a pose sample [1/m, 1/m, 1/rad].
        nominal: ``(N, 2)`` prior mean of the positions [m].
        prior_weight: inverse prior standard deviation of a coordinate [1/m].
        yaw_variance: ``(L, N)`` variance of each module's yaw increment [rad^2] (for the
            module consistency check, :func:`estimation.faults.inconsistent_yaw`).
        gap: ``(L,)`` intervals that hold rows missing from the log
            (:func:`estimation.faults.gaps`).
        used: ``(L, N)`` module-intervals that count (the others are left out).
    """

    rows: NDArray[np.int64]
    duration: FloatArray
    measured: FloatArray
    whitening: FloatArray
    first: FloatArray
    last: FloatArray
    shared_readings: bool
    pose_index: NDArray[np.int64]
    pose: FloatArray
    pose_weight: FloatArray
    nominal: FloatArray
    prior_weight: float
    yaw_variance: FloatArray
    gap: NDArray[np.bool_]
    used: NDArray[np.bool_]

    def leaving_out(self, used: NDArray[np.bool_]) -> BatchProblem:
        """The same data with only the module-intervals ``used`` (``(L, N)`` bool) counting: the
        others keep :data:`LEFT_OUT_WEIGHT` of their whitening (from this problem's, which must
        count every module-interval)."""
        if not self.used.all():
            raise ValueError("leaving_out() starts from a problem that uses every interval")
        used = np.asarray(used, bool)
        scale = np.where(used, 1.0, LEFT_OUT_WEIGHT)[..., None, None]
        return replace(self, whitening=self.whitening * scale, first=self.first * scale,
                       last=self.last * scale, used=used.copy())

    @property
    def n_boundaries(self) -> int:
        """L + 1, the number of nuisance blocks."""
        return self.rows.size

    @property
    def n_casters(self) -> int:
        return self.nominal.shape[0]

    @property
    def block(self) -> int:
        """Unknowns per nuisance block: the pose, and the readings' errors when shared."""
        return 3 + (3 * self.n_casters if self.shared_readings else 0)


@dataclass(frozen=True)
class WhitenedSystem:
    """Whitened residuals ``e`` and their Jacobians at one point (rows: interval, reading prior,
    pose, position prior).

    Attributes:
        residual: ``(m,)`` whitened residuals (``~ N(0, I)`` at the truth).
        jn: ``(m, block (L + 1))`` sparse Jacobian with respect to the nuisance.
        jp: ``(m, 2N)`` dense Jacobian with respect to the positions.
        block: nuisance unknowns per boundary.
        n_encoder: number of encoder rows (interval and reading prior rows; they come first).
        n_pose: number of pose residual rows (next; the prior rows, if any, are last).
    """

    residual: FloatArray
    jn: sp.csr_matrix
    jp: FloatArray
    block: int
    n_encoder: int
    n_pose: int


@dataclass(frozen=True)
class Marginal:
    """The nuisance eliminated from the normal equations by a Schur complement.

    Attributes:
        information: ``(2N, 2N)`` ``S = Jp^T Jp - Jp^T Jn (Jn^T Jn)^-1 Jn^T Jp``, the information
            about the positions with the nuisance unknown.
        coupling: ``(n, 2N)`` ``Y = (Jn^T Jn)^-1 Jn^T Jp``.
        factor: sparse factorisation of ``Jn^T Jn``.
    """

    information: FloatArray
    coupling: FloatArray
    factor: SuperLU

    def solve(self, rhs: FloatArray) -> FloatArray:
        """``(Jn^T Jn)^-1 rhs``."""
        return self.factor.solve(rhs)


def build_problem(
    geometry: CasterGeometry,
    nominal: ArrayLike,
    encoders: ArrayLike,
    t: ArrayLike,
    pose_rows: ArrayLike,
    noise: NoiseModel | None = None,
    pose: ArrayLike | None = None,
    fusion_interval: float = FUSION_INTERVAL,
    shared_readings: bool = True,
) -> BatchProblem:
    """Assemble the problem from encoder readings and (optionally) pose samples.

    Args:
        geometry: caster dimensions.
        nominal: ``(N, 2)`` prior mean of the positions [m].
        encoders: ``(T, 3N)`` encoder readings [rad] (log column order).
        t: ``(T,)`` increasing sample times [s].
        pose_rows: ``(M,)`` rows (0..T-1) that hold a pose sample (repeats allowed).
        noise: the noise model (defaults when ``None``).
        pose: ``(M, 3)`` pose samples; ``None`` for zeros (Fisher information needs none).
        fusion_interval: longest interval [s] (:func:`~estimation.intervals.interval_boundaries`).
        shared_readings: model the boundary readings shared by consecutive intervals exactly.
    """
    noise = noise if noise is not None else NoiseModel()
    nominal = np.asarray(nominal, float)
    encoders = np.asarray(encoders, float)
    t = np.asarray(t, float)
    if encoders.shape[1] != 3 * nominal.shape[0]:
        raise ValueError(f"encoders hold {encoders.shape[1] // 3} casters but nominal has "
                         f"{nominal.shape[0]}")
    pose_rows = np.asarray(pose_rows, dtype=np.int64)
    if pose_rows.size == 0 or pose_rows.min() < 0 or pose_rows.max() >= t.size:
        raise ValueError(f"pose_rows must be a non-empty set of rows in 0..{t.size - 1}")
    has_pose = np.zeros(t.size, bool)
    has_pose[pose_rows] = True
    rows = interval_boundaries(t, has_pose, fusion_interval)
    steps = np.diff(t)
    interval_noise = log_interval_noise(geometry, encoders, steps, rows, noise)
    n = nominal.shape[0]
    sigma = noise.encoder_angle_std
    if shared_readings:
        boundary = interval_noise.covariance - interval_noise.independent
        independent = interval_noise.independent + INDEPENDENT_FLOOR * boundary
    else:
        independent = interval_noise.covariance
    # W = L^-1 for independent = L L^T, so that W^T W = independent^-1.
    whitening = np.linalg.inv(np.linalg.cholesky(independent))
    if shared_readings:
        first = sigma * whitening @ interval_noise.first
        last = sigma * whitening @ interval_noise.last
    else:
        first = last = np.zeros_like(whitening)
    pose = np.zeros((pose_rows.size, 3)) if pose is None else np.asarray(pose, float)
    long_sample = np.concatenate([[0], np.cumsum(gaps(t))])  # gaps among samples before row k
    return BatchProblem(
        rows=rows, duration=t[rows[1:]] - t[rows[:-1]],
        measured=log_measurements(geometry, encoders, rows, noise.steering_offset),
        whitening=whitening, first=first, last=last, shared_readings=bool(shared_readings),
        pose_index=np.searchsorted(rows, pose_rows), pose=pose,
        pose_weight=1.0 / np.sqrt(np.diag(noise.pose_covariance)), nominal=nominal.reshape(n, 2),
        prior_weight=1.0 / noise.position_prior_std,
        yaw_variance=interval_noise.covariance[..., 2, 2],
        gap=long_sample[rows[1:]] > long_sample[rows[:-1]],
        used=np.ones((rows.size - 1, n), bool),
    )


def problem_from_log(
    log: CalibrationLog,
    geometry: CasterGeometry,
    nominal: ArrayLike,
    noise: NoiseModel | None = None,
    initial_pose: ArrayLike | None = None,
    fusion_interval: float = FUSION_INTERVAL,
    shared_readings: bool = True,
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
    return build_problem(geometry, nominal, log.encoders, log.t, rows, noise, pose,
                         fusion_interval, shared_readings)


def interval_displacement(pose0: ArrayLike, pose1: ArrayLike) -> FloatArray:
    """``U``, the object-frame integral of the twist that carries ``pose0`` to ``pose1`` (headings
    not wrapped), exact for a twist constant over the interval:
    ``Uw = dPhi``, ``(Ux, Uy) = R(-Phi_mid) (dx, dy) / sinc(dPhi / 2)``.

    Returns:
        ``(..., 3)`` displacements ``(Ux, Uy, Uw)`` [m, m, rad].
    """
    return _displacements_and_jacobians(np.asarray(pose0, float), np.asarray(pose1, float))[0]


def _displacements_and_jacobians(
    pose0: FloatArray, pose1: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`interval_displacement` and its Jacobians with respect to ``pose0`` and ``pose1``."""
    turn = pose1[..., 2] - pose0[..., 2]
    half = 0.5 * turn
    back = np.swapaxes(rotation(pose0[..., 2] + half), -1, -2)  # R(-Phi_mid)
    scale = 1.0 / np.sinc(half / np.pi)  # 1 / (sin(x) / x) at x = dPhi / 2
    out = np.empty(pose0.shape)
    out[..., :2] = scale[..., None] * np.einsum("...ij,...j->...i", back,
                                                pose1[..., :2] - pose0[..., :2])
    out[..., 2] = turn
    # d ln(sinc(x))/d dPhi = (cot x - 1/x) / 2, series -x/6 - x^3/90 near 0.
    small = np.abs(half) < 1e-3
    safe = np.where(small, 1.0, half)
    log_slope = np.where(small, -half / 6 - half**3 / 90, 0.5 * (1 / np.tan(safe) - 1 / safe))
    d1 = np.zeros(pose0.shape + (3,))
    d1[..., :2, :2] = scale[..., None, None] * back
    # d/dPhi1: R(-Phi_mid) turns with half the rate, (Uy, -Ux) / 2; 1 / sinc with the full rate.
    rot = 0.5 * np.stack([out[..., 1], -out[..., 0]], -1)
    d1[..., :2, 2] = rot - log_slope[..., None] * out[..., :2]
    d1[..., 2, 2] = 1.0
    d0 = -d1
    d0[..., :2, 2] = rot + log_slope[..., None] * out[..., :2]
    return out, d0, d1


def whitened_system(
    problem: BatchProblem,
    positions: ArrayLike,
    nuisance: ArrayLike,
    keep: NDArray[np.bool_] | None = None,
    prior: bool = True,
) -> WhitenedSystem:
    """Whitened residuals and Jacobians at ``(positions, nuisance)``: the one home of the model's
    derivatives, used by the solver, the covariance and the Cramer-Rao bound.

    Args:
        problem: the data.
        positions: ``(N, 2)`` caster positions [m].
        nuisance: ``(L + 1, block)`` pose and reading errors at every boundary, or ``(L + 1, 3)``
            poses alone (reading errors zero).
        keep: ``(M,)`` which pose samples take part (all when ``None``).
        prior: include the prior rows on the positions.
    """
    p = np.asarray(positions, float).reshape(-1, 2)
    nuisance = full_nuisance(problem, nuisance)
    n, m, blocks = problem.n_casters, problem.block, problem.n_boundaries
    e_int, (int_row, int_col, int_val), jp_int = _interval_rows(problem, p, nuisance)
    parts_e, parts_row, parts_col, parts_val = [e_int], [int_row], [int_col], [int_val]
    offset = e_int.size
    if problem.shared_readings:
        # reading prior rows e = u (unit variance by construction)
        parts_e.append(nuisance[:, 3:].ravel())
        parts_row.append(offset + np.arange(3 * n * blocks))
        parts_col.append((m * np.arange(blocks)[:, None] + 3 + np.arange(3 * n)).ravel())
        parts_val.append(np.ones(3 * n * blocks))
        offset += 3 * n * blocks
    n_encoder = offset
    keep = np.ones(problem.pose_index.size, bool) if keep is None else keep
    index = problem.pose_index[keep]
    diff = problem.pose[keep] - nuisance[index, :3]
    diff[:, 2] = wrap_angle(diff[:, 2])
    e_pose = (diff * problem.pose_weight).ravel()  # e = W (z - X): de/dX = -W
    parts_e.append(e_pose)
    parts_row.append(offset + np.arange(e_pose.size))
    parts_col.append((m * index[:, None] + np.arange(3)).ravel())
    parts_val.append(-np.tile(problem.pose_weight, index.size))
    rows = offset + e_pose.size + (2 * n if prior else 0)
    jn = sp.csr_matrix((np.concatenate(parts_val),
                        (np.concatenate(parts_row), np.concatenate(parts_col))),
                       shape=(rows, m * blocks))
    jp = np.zeros((rows, 2 * n))
    jp[:e_int.size] = jp_int
    if prior:
        jp[offset + e_pose.size:] = problem.prior_weight * np.eye(2 * n)
        parts_e.append(problem.prior_weight * (p - problem.nominal).ravel())
    return WhitenedSystem(np.concatenate(parts_e), jn, jp, m, n_encoder, e_pose.size)


def full_nuisance(problem: BatchProblem, nuisance: ArrayLike) -> FloatArray:
    """``(L + 1, block)`` nuisance from either that or ``(L + 1, 3)`` poses (reading errors 0)."""
    nuisance = np.asarray(nuisance, float)
    if nuisance.shape == (problem.n_boundaries, 3) and problem.block > 3:
        nuisance = np.hstack([nuisance, np.zeros((problem.n_boundaries, problem.block - 3))])
    if nuisance.shape != (problem.n_boundaries, problem.block):
        raise ValueError(f"nuisance must have shape ({problem.n_boundaries}, {problem.block}) or "
                         f"({problem.n_boundaries}, 3), got {nuisance.shape}")
    return nuisance


def _interval_rows(
    problem: BatchProblem, p: FloatArray, nuisance: FloatArray
) -> tuple[FloatArray, tuple[NDArray[np.int64], NDArray[np.int64], FloatArray], FloatArray]:
    """Interval residuals (row ``3 (l N + i) + r``), their nuisance Jacobian as sparse triplets
    ``(row, col, value)`` and their dense ``(3LN, 2N)`` position Jacobian."""
    n, m = problem.n_casters, problem.block
    count = problem.duration.size
    poses = nuisance[:, :3]
    disp, d0, d1 = _displacements_and_jacobians(poses[:-1], poses[1:])
    w = problem.whitening
    ux, uy, uw = disp[:, None, 0], disp[:, None, 1], disp[:, None, 2]
    # h = (Ux - Uw b, Uy + Uw a, Uw) of each caster and dh/dU = [[1, 0, -b], [0, 1, a], [0, 0, 1]].
    h = np.stack([ux - uw * p[:, 1], uy + uw * p[:, 0], np.broadcast_to(uw, (count, n))], -1)
    e = np.einsum("lnrs,lns->lnr", w, problem.measured - h)
    dh_du = np.zeros((n, 3, 3))
    dh_du[:, 0, 0] = dh_du[:, 1, 1] = dh_du[:, 2, 2] = 1.0
    dh_du[:, 0, 2], dh_du[:, 1, 2] = -p[:, 1], p[:, 0]
    de_du = -np.einsum("lnrs,nsc->lnrc", w, dh_du)
    # blocks[l, i, j, r, c]: de_{l,i,r} / d(pose l, pose l+1, u_l,i, u_l+1,i)_c
    parts = [np.einsum("lnrc,lcd->lnrd", de_du, d) for d in (d0, d1)]
    col_start = [m * np.arange(count)[:, None] + np.zeros(n, np.int64),
                 m * np.arange(1, count + 1)[:, None] + np.zeros(n, np.int64)]
    if problem.shared_readings:
        u = nuisance[:, 3:].reshape(-1, n, 3)
        e -= np.einsum("lnrs,lns->lnr", problem.first, u[:-1])
        e -= np.einsum("lnrs,lns->lnr", problem.last, u[1:])
        parts += [-problem.first, -problem.last]
        reading = 3 + 3 * np.arange(n)
        col_start += [m * np.arange(count)[:, None] + reading,
                      m * np.arange(1, count + 1)[:, None] + reading]
    blocks = np.stack(parts, 2)  # (L, N, J, 3, 3)
    starts = np.stack(col_start, 2)  # (L, N, J)
    row = (3 * (np.arange(count)[:, None] * n + np.arange(n)))[:, :, None, None, None] + np.arange(
        3)[:, None]
    col = starts[..., None, None] + np.arange(3)
    row, col = np.broadcast_arrays(row, col)
    jp = np.zeros((count, n, 3, 2 * n))
    for i in range(n):
        # dh_i/d(a_i, b_i) = Uw [[0, -1], [1, 0], [0, 0]]: de/da = -Uw W[:, 1], de/db = Uw W[:, 0].
        jp[:, i, :, 2 * i] = -uw * w[:, i, :, 1]
        jp[:, i, :, 2 * i + 1] = uw * w[:, i, :, 0]
    return e.ravel(), (row.ravel(), col.ravel(), blocks.ravel()), jp.reshape(3 * count * n, 2 * n)


def factorise(system: WhitenedSystem) -> SuperLU:
    """Factorisation of the nuisance normal matrix ``Jn^T Jn``.

    SuperLU's in the natural order without pivoting: a banded Cholesky in effect (no fill outside
    the band), single-threaded. LAPACK's banded Cholesky runs its blocked kernels on OpenBLAS
    threads, which stall on a loaded machine."""
    hnn = (system.jn.T @ system.jn).tocsc()
    return splu(hnn, permc_spec="NATURAL", diag_pivot_thresh=0.0, options={"SymmetricMode": True})


def marginalise(system: WhitenedSystem, factor: SuperLU | None = None) -> Marginal:
    """Eliminate the nuisance: the Schur complement of ``Jn^T Jn`` onto the positions (the normal
    matrix of the nuisance is banded, so this costs O(L)); ``factor``: :func:`factorise` of
    ``system`` if already at hand."""
    factor = factorise(system) if factor is None else factor
    hnp = system.jn.T @ system.jp
    coupling = factor.solve(hnp)
    information = system.jp.T @ system.jp - hnp.T @ coupling
    return Marginal(0.5 * (information + information.T), coupling, factor)
