"""The batched form of the steering estimator: K :class:`~estimation.steering.SteeringEstimator`
stepped together in numpy arrays with an env axis.

Env ``k`` follows the steps of :mod:`estimation.steering` on its own data and gives the numbers
its single estimator gives to within rounding (the batched sums and solves may add in another
order; ``tests/estimation/test_steering_batch.py`` drives both through the same encoder and pose
streams). The state of every env is the single estimator's, pose, positions and side slips; the
encoder samples, the pose samples and the views are :class:`~estimation.coupled_batch.
BatchedCoupledEstimator`'s. Per fusion, the envs whose intervals hold as many samples are fused
together:

1. **measure**: the module increments, each sample's and the interval's link normals and
   steering turns of all of them at once (the batched coupled form's samples and encoder noise);
2. **the compromise**: :func:`~estimation.steering.compromise_motion` over the env axis, the
   side slips carried over the interval (:func:`~estimation.steering.carry_slips`), ``U``
   appended (:func:`~estimation.steering.with_motion`); checked against the pose sample of
   every env whose interval one ends, the envs whose object did not follow their modules
   starting a slide, and the envs sliding fused as a gap is (the motion's noise sized by the
   innovation, :func:`~estimation.steering.matched_scale`, once a slide is under way);
3. **steering rows**: each row's NIS at the current state does not depend on which other rows
   are used (the single estimator's gate reads it at its first iteration), so the gate runs on
   masks over the env axis: each env leaves out its worst row while it fails the gate and the
   rest stay more than half of the modules; an env whose rest still fail slides as a whole
   (every module held, no update). Then the iterated update (the single estimator's
   ``_ITERATIONS`` Gauss-Newton steps, :class:`~estimation.steering.SteeringRows`) of every env
   at once, a row left out entering as a zero row of ``H``;
4. **propagate the pose** with ``U``, ``U`` marginalised.

An interval with missing rows (a gap) moves the pose by the compromise of what was read, as
:meth:`SteeringEstimator._fuse_gap`. Pushed wheels and fewer than three casters are
:class:`~estimation.coupled_batch.BatchedCoupledEstimator` itself, as the single estimator falls
through to :class:`~estimation.coupled.CoupledEstimator`'s steps. Of the single estimator's
bookkeeping it keeps the counts (``slipped``, ``inconsistent``, ``slid_together``,
``fusions``, the pose gate's), not the list of rejected encoder spans.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from estimation.base import NoiseModel
from estimation.coupled_batch import (
    BatchedCoupledEstimator,
    _integrate_pose_steps,
    _inverse3,
    _rows,
    _symmetric,
)
from estimation.intervals import FUSION_INTERVAL
from estimation.kinematics import CasterGeometry, FloatArray, wrap_angle
from estimation.steering import (
    _ITERATIONS,
    SteeringEstimator,
    SteeringInterval,
    SteeringModel,
    SteeringRows,
    carry_slips,
    compromise_motion,
    matched_scale,
    with_motion,
)


class BatchedSteeringEstimator(BatchedCoupledEstimator):
    """K steering estimators of N casters each, stepped together (module docstring).

    Args:
        geometry, n_envs, n_casters, noise, fusion_interval, slip_check: as
            :class:`~estimation.coupled_batch.BatchedCoupledEstimator` (whose steps fuse pushed
            wheels).
        model: as :class:`~estimation.steering.SteeringEstimator`'s.
    """

    name = "steering"

    def __init__(self, geometry: CasterGeometry, n_envs: int, n_casters: int,
                 noise: NoiseModel | None = None, *, fusion_interval: float = FUSION_INTERVAL,
                 slip_check: bool = True, model: SteeringModel | None = None) -> None:
        super().__init__(geometry, n_envs, n_casters, noise, fusion_interval=fusion_interval,
                         slip_check=slip_check)
        # the single estimator checks the options and holds the prior and the row gate
        single = SteeringEstimator(geometry, np.arange(2.0 * n_casters).reshape(-1, 2),
                                   self.noise, fusion_interval=fusion_interval,
                                   slip_check=slip_check, model=model)
        self.model = single.model
        self.steers = single.steers
        if self.steers:  # the side slips appended to the state
            self.dim_x, self._slips = single.dim_x, single._slips
            self.x, self.P = np.zeros((n_envs, self.dim_x)), np.zeros((n_envs,) + single.P.shape)
            self._prior = single.P.copy()
            self._row_gate, self._follow_gate = single._row_gate, single._follow_gate
            self._carried_entries = single._carried  # the pose and U in z
            self._sliding_until = np.full(n_envs, -np.inf)  # [s] the modules slid together
        self.slid_together = np.zeros(n_envs, np.int64)

    def start(self, envs: Sequence[int], nominal: FloatArray, initial_pose: FloatArray) -> None:
        super().start(envs, nominal, initial_pose)
        ids = np.asarray(envs, dtype=np.int64)
        self.slid_together[ids] = 0
        if self.steers:
            self._sliding_until[ids] = -np.inf

    def _fuse(self, ids: np.ndarray, poses: FloatArray | None) -> None:
        """Fuse the stored intervals of the envs ``ids`` (:meth:`SteeringEstimator._fuse`; the
        pose samples ``poses`` serve pushed wheels' steps only)."""
        if not self.steers:
            super()._fuse(ids, poses)
            return
        for count, group in self._groups(ids):  # envs whose intervals hold as many samples
            envs = ids if isinstance(group, slice) else ids[group]  # (ids itself: in order)
            sampled = None if poses is None else poses[group]
            gap = self._gap[envs]
            if gap.any():
                self._fuse_gap(envs[gap], count)
                envs = envs[~gap]
                if envs.size == 0:
                    continue
                sampled = None if sampled is None else sampled[~gap]
            interval = self._measure_steering(envs, count)
            z, Pz, G, residual = self._with_compromise(envs, interval)
            under_way = self.clock[envs] < self._sliding_until[envs] - 1e-12
            if sampled is not None:
                self._check_following(envs, z, Pz, sampled)
            sliding = self.clock[envs] < self._sliding_until[envs] - 1e-12
            if sliding.any():
                # under way, a sample sizes the motion's error; one that starts a slide may be
                # an outlier, for the pose gate to judge
                sizing = None
                if sampled is not None:
                    sizing = np.where(under_way[:, None], sampled, np.nan)[sliding]
                self._fuse_uncoupled(envs[sliding], _subset(interval, sliding), sizing)
                if sliding.all():
                    continue
                rest = ~sliding
                envs, z, Pz, G, residual = envs[rest], z[rest], Pz[rest], G[rest], residual[rest]
                interval = _subset(interval, rest)
            z, Pz = self._steering_rows(envs, z, Pz, interval, G, residual)
            self._propagate_with(envs, z, Pz, G)

    def _record_heading(self, ids: np.ndarray, heading: FloatArray) -> None:
        """The pose sensor's turn rate gates the coupled steps only: its headings are kept
        where those steps fuse (pushed wheels, fewer than three casters)."""
        if not self.steers:
            super()._record_heading(ids, heading)

    # ---- 1. measure ----------------------------------------------------------------------

    def _measure_steering(self, ids: np.ndarray, k: int) -> SteeringInterval:
        """:meth:`SteeringEstimator._measure_steering` of the envs ``ids``, whose intervals
        hold ``k`` samples: its fields with an env axis after the sample axis (``samples``
        the pivot displacements and yaw increments as the tuple of their ``(k, E, N)``
        entries)."""
        e, n = ids.size, self.n_casters
        samples = self._samples(ids, k)
        R = _symmetric(*self._encoder_noise(samples))
        D = self._moved[ids].reshape(e, n, 3)
        inc, kw = samples.increments, samples.kw
        turns = inc[..., 2::3]
        # each sample's module increments M(phi_mid) dq, M's yaw row [kw, -kw, -1]
        yaws = kw * inc[..., 0::3] - kw * inc[..., 1::3] - turns
        normals = (-samples.sn, samples.c)  # (k, E, N) each
        steps = samples.steps[..., None] / self._span[ids, None]
        normal = np.empty((e, n, 2))
        normal[..., 0], normal[..., 1] = (steps * normals[0]).sum(axis=0), (
            steps * normals[1]).sum(axis=0)
        return SteeringInterval(D, R, (samples.shift_x, samples.shift_y, yaws), normals, normal,
                                turns.sum(axis=0))

    # ---- 2. the compromise ---------------------------------------------------------------

    def _carried(self, ids: np.ndarray,
                 slip_speed: FloatArray | float = 0.0) -> tuple[FloatArray, FloatArray]:
        """:meth:`SteeringEstimator._decayed` of the envs ``ids``."""
        decay = np.exp(-self._span[ids, None] / self.model.bias_time)
        sel = self._select(ids)
        return carry_slips(self.x[sel], self.P[sel], self._slips, decay, self.model, slip_speed)

    def _with_compromise(
        self, ids: np.ndarray, interval: SteeringInterval
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """:meth:`SteeringEstimator._with_compromise` of the envs ``ids``."""
        positions = self.x[self._select(ids), self._positions].reshape(ids.size,
                                                                          self.n_casters, 2)
        U, dU, cov_fit, G, residual = compromise_motion(interval.D, positions, interval.R)
        x, P = self._carried(ids, np.sqrt((residual * residual).sum(axis=-1))
                             / self._span[ids, None])
        # U = U(p_hat) + dU/dp (p - p_hat) + w,  cov(w) = motion_scale cov_fit
        z, Pz = with_motion(x, P, U, dU, self.model.motion_scale * cov_fit)
        return z, Pz, G, residual

    # ---- the compromise against the pose ----------------------------------------------

    def _check_following(self, ids: np.ndarray, z: FloatArray, Pz: FloatArray,
                         poses: FloatArray) -> None:
        """:meth:`SteeringEstimator._follows` of the envs ``ids`` whose interval a pose sample
        ends (``poses`` NaN elsewhere): an env whose object did not follow its modules starts
        a slide of :attr:`DrivenWheels.slip_hold`."""
        checked = np.isfinite(poses[:, 0]) & self._started[ids]
        if checked.all():  # every env: z, Pz and the poses as they are
            check: slice | np.ndarray = slice(None)
            zc, Pc, sampled = z, Pz, poses
        else:
            check = np.flatnonzero(checked)
            if check.size == 0:
                return
            zc, Pc, sampled = z[check], Pz[check], poses[check]
        d = self.dim_x
        y, F, B = _carried_innovations(sampled, zc[:, :3], zc[:, d:])
        T = np.concatenate([F, B], axis=2)  # (E, 3, 6) on (pose, U)
        carried = self._carried_entries
        S = T @ Pc[:, carried[:, None], carried] @ T.transpose(0, 2, 1) + self.R_pose
        nis = (y * (_inverse3(S) @ y[..., None])[..., 0]).sum(axis=1)
        slid = ids[check][nis > self._follow_gate]
        self._sliding_until[slid] = self.clock[slid] + self.driven.slip_hold
        self.slid_together[slid] += 1

    # ---- 3. steering rows ----------------------------------------------------------------

    def _steering_rows(self, ids: np.ndarray, z_hat: FloatArray, Pz: FloatArray,
                       interval: SteeringInterval, G: FloatArray,
                       residual: FloatArray) -> tuple[FloatArray, FloatArray]:
        """:meth:`SteeringEstimator._steering_rows` of the envs ``ids``: the gate on masks,
        then the iterated update of every env that keeps a majority of rows passing it."""
        e, n = ids.size, self.n_casters
        rows = SteeringRows.of(G, interval.samples[:2], interval.normals, interval.normal,
                               residual, self._span[ids, None], self.geometry.offset,
                               self.noise.counts_per_rev, self.model, z_hat.shape[-1])
        now = self.clock[ids]
        used = self._held_until[ids] <= now[:, None] + 1e-12  # not held out after a slide
        count = used.sum(axis=1)
        voting = 2 * count > n
        # each row's NIS at the current state: y^2 / (H_i Pz H_i^T + variance_i)
        h, H = rows.linearised(z_hat)
        y, HP = interval.turn - h, H @ Pz
        nis = y * y / ((HP * H).sum(axis=-1) + rows.variance)
        score = np.where(used, nis, -np.inf)
        if (score.max(axis=1) > self._row_gate).any():  # some env has a row failing the gate
            failed = self._leave_out_rows(ids, used, score, count, voting, now)
            update = np.flatnonzero(voting & ~failed)
        else:
            update = np.flatnonzero(voting) if not voting.all() else None  # None: every env
        if update is not None and update.size == 0:
            return z_hat, Pz
        # the iterated update of the envs that update, a row left out a zero row of H
        z_all = z_hat
        if update is not None and update.size < e:
            rows = rows.subset(update)
            z_hat, Pz_u, h, H, HP = z_hat[update], Pz[update], h[update], H[update], HP[update]
            used, turn = used[update], interval.turn[update]
        else:
            update = None
            Pz_u, turn = Pz, interval.turn
        every_row = bool(used.all())  # no row left out: no zero rows to make
        rows_used = used[..., None]
        # the rows' white noise as a diagonal (a row left out: 1, with its zero row of H)
        noise = np.zeros(used.shape + (n,))
        noise[:, np.arange(n), np.arange(n)] = rows.variance if every_row else np.where(
            used, rows.variance, 1.0)
        z = z_hat
        for iteration in range(_ITERATIONS):
            if iteration:
                h, H = rows.linearised(z)
                if not every_row:
                    H *= rows_used
                HP = H @ Pz_u
            elif not every_row:
                H, HP = H * rows_used, HP * rows_used
            # y = z - h(x_hat) to first order about the linearisation point
            y = turn - h
            if iteration:
                y -= (H @ (z_hat - z)[..., None])[..., 0]
            if not every_row:
                y[~used] = 0.0
            S = HP @ H.transpose(0, 2, 1) + noise
            if iteration < _ITERATIONS - 1:  # K y = (H Pz)^T S^-1 y moves the linearisation
                z = z_hat + (np.linalg.solve(S, y[..., None]).transpose(0, 2, 1) @ HP)[:, 0]
                continue
            # the last K also updates Pz: K^T = S^-1 H Pz
            S_inv = np.linalg.inv(S)
            KT = S_inv @ HP
            z = z_hat + ((S_inv @ y[..., None]).transpose(0, 2, 1) @ HP)[:, 0]
        # Pz = Pz - K S K^T = Pz - (H Pz)^T S^-1 (H Pz)
        updated = Pz_u - HP.transpose(0, 2, 1) @ KT
        updated = 0.5 * (updated + updated.transpose(0, 2, 1))
        if update is None:
            return z, updated
        z_all, Pz = z_all.copy(), Pz.copy()
        z_all[update], Pz[update] = z, updated
        return z_all, Pz

    def _leave_out_rows(self, ids: np.ndarray, used: np.ndarray, score: FloatArray,
                        count: np.ndarray, voting: np.ndarray, now: FloatArray) -> np.ndarray:
        """The row gate of the envs ``ids`` (their rows' NIS ``score``, ``-inf`` where not
        ``used``): each env leaves out its worst row while it fails and the rest stay more than
        half (``used`` and ``count`` updated in place), the rows left out and those of an env
        still failing held for the slip hold. Returns which envs still fail: no majority of
        their modules agrees."""
        n = self.n_casters
        slid = np.zeros(used.shape, bool)
        while True:
            top = score.max(axis=1)
            drop = np.flatnonzero(voting & (top > self._row_gate) & (2 * (count - 1) > n))
            if drop.size == 0:
                break
            out = (drop, np.argmax(score[drop], axis=1))
            used[out], slid[out], score[out] = False, True, -np.inf
            count[drop] -= 1
        failed = voting & (top > self._row_gate)
        slid |= used & failed[:, None]
        if slid.any():
            self._held_until[ids] = np.where(slid, (now + self.driven.slip_hold)[:, None],
                                             self._held_until[ids])
            self.slipped[ids] += slid.sum(axis=1)
        self.inconsistent[ids] += failed
        return failed

    # ---- 4. propagate the pose -----------------------------------------------------------

    def _propagate_with(self, ids: np.ndarray, z: FloatArray, Pz: FloatArray,
                        G: FloatArray) -> None:
        """:meth:`SteeringEstimator._propagate_with` of the envs ``ids``: eq. (4) with each
        env's ``U`` (the last three entries of ``z``), then ``U`` marginalised out."""
        d, span = self.dim_x, self._span[ids]
        x, U = z[:, :d].copy(), z[:, d:]
        P = Pz[:, :d, :d].copy()
        every = bool(self._started[ids].all())
        started = slice(None) if every else np.flatnonzero(self._started[ids])
        if every or started.size:
            Ps = Pz if every else Pz[started]
            pose, F, B = _integrate_pose_steps(x[started, :3], U[started])
            # x = f(x, U);  P = T Pz T^T with T = [[F, 0, B], [0, I, 0]]: rows 0-2 of T Pz
            top = F @ Ps[:, :3] + B @ Ps[:, d:]
            block = P if every else P[started]
            block[:, :3, 3:] = top[:, :, 3:d]
            block[:, 3:, :3] = top[:, :, 3:d].transpose(0, 2, 1)
            block[:, :3, :3] = (top[:, :, :3] @ F.transpose(0, 2, 1)
                                + top[:, :, d:] @ B.transpose(0, 2, 1))
            x[started, :3] = pose
            if not every:
                P[started] = block
        sel = self._select(ids)
        if isinstance(sel, slice):  # every env: the new arrays themselves
            self.x, self.P = x, P
        else:
            self.x[ids], self.P[ids] = x, P
        self._drift(ids, span)
        self._increment[sel], self._increment_span[sel], self._motion_rows[sel] = (
            U, span, _rows(G))
        self._next_interval(ids, span)

    def _fuse_gap(self, ids: np.ndarray, k: int) -> None:
        """:meth:`SteeringEstimator._fuse_gap` of the envs ``ids``, whose intervals hold ``k``
        samples."""
        self.inconsistent[ids] += 1
        self._fuse_uncoupled(ids, self._measure_steering(ids, k))

    def _fuse_uncoupled(self, ids: np.ndarray, interval: SteeringInterval,
                        poses: FloatArray | None = None) -> None:
        """:meth:`SteeringEstimator._fuse_uncoupled` of the envs ``ids``: the pose moves by
        the compromise of what was read, uncoupled from the positions, with the noise of its
        scatter as if the modules' errors were one, or as much more as the innovation of a
        sample in ``poses`` (NaN rows: none) shows."""
        e, n = ids.size, self.n_casters
        x, P = self._carried(ids)
        U, dU, cov_fit, G, _ = compromise_motion(
            interval.D, x[:, self._positions].reshape(e, n, 2), interval.R)
        cov = n * self.model.motion_scale * cov_fit
        if poses is not None:
            sized = np.flatnonzero(np.isfinite(poses[:, 0]) & self._started[ids])
            if sized.size:
                y, F, B = _carried_innovations(poses[sized], x[sized, :3], U[sized])
                Ft = F.transpose(0, 2, 1)
                scale = matched_scale(y, F @ P[sized, :3, :3] @ Ft + self.R_pose,
                                      B @ cov[sized] @ B.transpose(0, 2, 1))
                cov[sized] *= scale[:, None, None]
        z, Pz = with_motion(x, P, U, np.zeros_like(dU), cov)
        self._propagate_with(ids, z, Pz, G)


def _carried_innovations(samples: FloatArray, pose: FloatArray,
                         U: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(y, F, B)``: the pose samples' innovations ``(E, 3)`` (heading wrapped) against the
    poses ``pose`` carried by the motions ``U`` (eq. (4)), and that step's Jacobians."""
    predicted, F, B = _integrate_pose_steps(pose, U)
    y = samples - predicted
    y[:, 2] = wrap_angle(y[:, 2])
    return y, F, B


def _subset(interval: SteeringInterval, envs: np.ndarray) -> SteeringInterval:
    """The batched interval (:meth:`BatchedSteeringEstimator._measure_steering`) of the envs
    ``envs`` only (an index or mask on its env axis)."""
    return SteeringInterval(interval.D[envs], interval.R[envs],
                            tuple(a[:, envs] for a in interval.samples),
                            tuple(a[:, envs] for a in interval.normals), interval.normal[envs],
                            interval.turn[envs])

