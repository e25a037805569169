"""The batched form of the default estimator: K :class:`~estimation.coupled.CoupledEstimator`
stepped together in numpy arrays with an env axis.

Env ``k`` follows the steps of :mod:`estimation.coupled` (eqs. (1)-(4) of its docstring) on its
own data, and gives the numbers its single estimator gives to within rounding (the batched sums
and solves may add in another order; ``tests/estimation/test_coupled_batch.py`` drives both
through the same encoder and pose streams). Per encoder sample every env's module increments
are summed at once; per fusion the envs whose interval closed are fused together:

1. **measure**: the interval's increments ``D`` and noise ``R`` of all of them at once (those
   whose intervals hold the same number of samples, in practice all);
2. **check consistency**: the yaw consensus over the modules of every env at once, dropping the
   worst module of each env that disagrees until its rest agree; the check against the pose
   sensor's turn; eq. (2)'s NIS gate over the envs grouped by their set of agreeing modules, with
   the leave-one-out trials of the envs that fail it (a group per set again); the slip hold;
   the rare misplacement restart env by env (:func:`estimation.coupled._place`);
3. **update positions**: the iterated EKF update of each group, the envs that have converged
   leaving the Gauss-Newton iterations;
4. **propagate the pose**: eq. (3) with each env's modules masked to those used, or the rigid
   fit of the pivots (:func:`_slipping_motion`) for the envs whose modules disagree; eq. (4).

Then the pose samples of all the envs that have one, through the chi-square gate. It reuses the
single estimator's linearisation, reference maps and constants, so a change there is a change
here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from scipy.stats import chi2

from estimation import base
from estimation.base import NoiseModel, finite_array
from estimation.batched import BatchedEstimator, Envs
from estimation.coupled import (
    _CONVERGED,
    _MAX_ITERATIONS,
    _TURN_SAMPLES,
    RESTART_SCALE,
    CoupledEstimator,
    _place,
    _reference_maps,
    difference_map,
    pivot_fit,
    pivot_maps,
)
from estimation.intervals import FUSION_INTERVAL
from estimation.kinematics import (
    CasterGeometry,
    FloatArray,
    wrap_angle,
)

_TAU = 2.0 * math.pi
_DIAGONAL = np.arange(3)  # the diagonal of a 3 x 3 block
# CasterEstimator's gap rule (a sample this many times the typical one); estimation.base defines
# it from the estimators' clock on, which this form follows
GAP_FACTOR = getattr(base, "GAP_FACTOR", 3.0)


class BatchedCoupledEstimator(BatchedEstimator):
    """K coupled estimators of N casters each, stepped together (module docstring).

    Args:
        geometry: caster dimensions.
        n_envs: K.
        n_casters: N.
        noise: sensor and prior assumptions (``noise.driven`` for driven wheels).
        fusion_interval: as :class:`~estimation.coupled.CoupledEstimator`'s.
        slip_check: as :class:`~estimation.coupled.CoupledEstimator`'s.
    """

    name = "coupled"

    def __init__(self, geometry: CasterGeometry, n_envs: int, n_casters: int,
                 noise: NoiseModel | None = None, *, fusion_interval: float = FUSION_INTERVAL,
                 slip_check: bool = True) -> None:
        # the single estimator checks the options
        CoupledEstimator(geometry, np.arange(2.0 * n_casters).reshape(-1, 2), noise,
                         fusion_interval=fusion_interval, slip_check=slip_check)
        self.n_envs, self.n_casters = k, n = n_envs, n_casters
        self.geometry = geometry
        self.noise = noise = noise if noise is not None else NoiseModel()
        self.driven = noise.driven
        self.dim_x = d = 3 + 2 * n
        self._positions = slice(3, 3 + 2 * n)  # the caster positions in x
        self.fusion_interval = float(fusion_interval)
        self._reach = self.fusion_interval * (1 - 1e-9)
        self.slip_check = bool(slip_check)
        self.R_pose = noise.pose_covariance
        p = self.driven.check_probability if self.driven else noise.gate_probability
        # chi-square gates indexed by the number of modules m
        self._gates = np.array([math.inf if m < 2 or p >= 1.0 else float(chi2.ppf(p, 3 * (m - 1)))
                                for m in range(n + 1)])
        self._yaw_gates = np.array([math.inf if m < 2 or p >= 1.0 else float(chi2.ppf(p, m - 1))
                                    for m in range(n + 1)])
        self._pose_gate = noise.gate
        self._restart_after = CoupledEstimator.restart_after
        self._difference_maps: dict[tuple[int, ...], FloatArray] = {}
        self._all = np.arange(k)
        # per env
        self.nominal = np.zeros((k, n, 2))
        self.x, self.P = np.zeros((k, d)), np.zeros((k, d, d))
        self._prior = np.diag([0.0] * 3 + [noise.position_prior_std**2] * 2 * n)  # P at start
        self._started = np.zeros(k, bool)
        self._all_started = False  # every env's pose known (then no view is NaN)
        self._capacity = 16
        # the readings since the last fusion (row 0: the one fused last) and per sample the joint
        # increments, the time step and the link angles; sample-major, so that the sums over an
        # interval's samples run over the outer axis
        self._readings = np.zeros((self._capacity, k, 3 * n))  # [rad]
        self._increments = np.zeros((self._capacity, k, 3 * n))  # [rad]
        self._steps, self._phi = np.zeros((self._capacity, k)), np.zeros((self._capacity, k, n))
        self._last_reading = np.zeros((k, 3 * n))
        self._moved = np.zeros((k, 3 * n))  # module increments since the last fusion
        self._rows, self._span = np.zeros(k, np.int64), np.zeros(k)
        self._same_rows = 0  # the readings every env holds when that is one number, else -1
        self._due = np.zeros(k, bool)
        # CasterEstimator.clock (time of the newest reading since the first [s]), its typical
        # sample interval and gap (advance_clock), and whether rows are missing in the interval
        self.clock, self._typical_dt = np.zeros(k), np.full(k, np.nan)
        self._steady_dt: float | None = None  # every env's typical interval, when one for all
        self._gap = np.zeros(k, bool)
        self._held_until = np.zeros((k, n))
        self._misplaced: list[list[tuple[FloatArray, FloatArray]]] = [[] for _ in range(k)]
        self._headings = np.zeros((k, _TURN_SAMPLES, 2))  # (time, unwrapped heading), newest last
        self._heading_count = np.zeros(k, np.int64)
        self._increment, self._increment_span = np.zeros((k, 3)), np.zeros(k)
        # the last fusion's map G from module increments to U, as rows: U = G_rows @ moved
        self._motion_rows = np.zeros((k, 3, 3 * n))
        self._gated_in_a_row = np.zeros(k, np.int64)
        self.y, self.nis = np.full((k, 3), np.nan), np.full(k, np.nan)
        self.rejected, self.restarts = np.zeros(k, np.int64), np.zeros(k, np.int64)
        self.slipped, self.inconsistent = np.zeros(k, np.int64), np.zeros(k, np.int64)
        self.fusions, self.position_restarts = np.zeros(k, np.int64), np.zeros(k, np.int64)
        self._views: tuple[FloatArray, ...] | None = None
        self._placed: tuple[FloatArray, FloatArray] | None = None  # positions and std views

    # ---- episodes ------------------------------------------------------------------------

    def start(self, envs: Sequence[int], nominal: FloatArray, initial_pose: FloatArray) -> None:
        """:class:`~estimation.coupled.CoupledEstimator` ``(geometry, nominal[i], noise,
        initial_pose[i])`` in env ``envs[i]``."""
        ids = np.asarray(envs, dtype=np.int64)
        if ids.size == 0:
            return
        n = self.n_casters
        nominal = np.asarray(nominal, float).reshape(ids.size, n, 2)
        self.nominal[ids] = nominal
        self.x[ids] = 0.0
        self.x[ids, self._positions] = nominal.reshape(ids.size, -1)
        self.P[ids] = self._prior
        self._started[ids], self._all_started = False, False
        self._rows[ids], self._span[ids], self._moved[ids] = 0, 0.0, 0.0
        self._same_rows = -1
        self._due[ids], self._held_until[ids] = False, 0.0
        self.clock[ids], self._typical_dt[ids], self._gap[ids] = 0.0, np.nan, False
        self._steady_dt = None
        for env in ids.tolist():
            self._misplaced[env] = []
        self._heading_count[ids] = 0
        if initial_pose is not None:
            self._restart_pose(ids, np.asarray(initial_pose, float).reshape(ids.size, 3))
        self._increment[ids], self._increment_span[ids] = 0.0, 0.0
        self._motion_rows[ids] = _rows(pivot_maps(nominal) if n >= 2 else _reference_maps(
            nominal.reshape(-1, 2)).reshape(-1, n, 3, 3))
        self._gated_in_a_row[ids] = 0
        self.y[ids], self.nis[ids] = np.nan, np.nan
        for counter in (self.rejected, self.restarts, self.slipped, self.inconsistent,
                        self.fusions, self.position_restarts):
            counter[ids] = 0
        self._views = self._placed = None

    # ---- filter steps --------------------------------------------------------------------

    def predict(self, encoders: FloatArray, dt: float, envs: Envs = slice(None)) -> None:
        """Store one encoder reading per env (:meth:`CoupledEstimator.predict`)."""
        every = isinstance(envs, slice) and envs == slice(None)
        ids = self._all if every else self._all[envs]
        reading = np.asarray(encoders, float).reshape(ids.size, 3 * self.n_casters)
        if not finite_array(reading):
            raise ValueError("encoders must be finite")
        self._views = None
        due = self._due[ids]
        if due.any():  # no update() since the interval closed
            self._fuse(ids[due], None)
        if every and self._same_rows >= 0:
            fewest = most = self._same_rows
            rows = None  # self._rows[ids], read below only where an env starts
        else:
            rows = self._rows[ids]
            fewest, most = int(rows.min()), int(rows.max())
        starting = fewest == 0
        if starting:  # the first reading only starts the first interval
            if rows is None:
                rows = self._rows[ids]
            first = rows == 0
            start = ids[first]
            self._readings[0, start] = self._last_reading[start] = reading[first]
            self._rows[start] = 1
            self._same_rows = 1 if every and most == 0 else -1
            if most == 0:
                return
            ids, reading, rows = ids[~first], reading[~first], rows[~first]
        dt = CoupledEstimator.check_dt(dt)
        if most >= self._capacity:
            self._grow()
        every = every and not starting
        sel = slice(None) if every else ids
        # CasterEstimator.advance_clock: a sample GAP_FACTOR times the typical one is a gap
        self.clock[sel] += dt
        if dt != self._steady_dt:  # (a typical interval of dt stays dt and sees no gap)
            typical = self._typical_dt[sel]
            gap = dt > GAP_FACTOR * typical  # False where no typical interval yet (NaN)
            typical = np.where(gap, typical, typical + 0.1 * (dt - typical))
            unknown = np.isnan(typical)
            if unknown.any():
                typical[unknown] = dt
            self._typical_dt[sel] = typical
            self._gap[sel] |= gap
            self._steady_dt = dt if (self._typical_dt == dt).all() else None
        moved, increments, phi = _increment_step(self.geometry, self._last_reading[sel],
                                                 reading, self.noise.steering_offset)
        self._last_reading[sel] = reading
        self._moved[sel] += moved
        if every and fewest == most:  # the new sample is row most - 1 of every env
            self._readings[most] = reading
            self._steps[most - 1] = dt
            self._increments[most - 1], self._phi[most - 1] = increments, phi
            self._rows += 1
            self._same_rows = most + 1
        else:
            k = rows - 1  # the new sample
            self._readings[k + 1, ids] = reading
            self._steps[k, ids] = dt
            self._increments[k, ids], self._phi[k, ids] = increments, phi
            self._rows[sel] = k + 2
            self._same_rows = -1
        span = self._span[sel] + dt
        self._span[sel] = span
        # the cut of estimation.intervals.interval_boundaries (batch and CRLB cut the same)
        self._due[sel] = span >= self._reach

    def update(self, poses: FloatArray, arrived: np.ndarray, envs: Envs = slice(None)) -> None:
        """Fuse each env's encoders, then its pose sample where one arrived
        (:meth:`CoupledEstimator.update`)."""
        every = isinstance(envs, slice) and envs == slice(None)
        ids = self._all if every else self._all[envs]
        poses = np.asarray(poses, float).reshape(ids.size, 3)
        arrived = np.asarray(arrived, bool)
        self._views = None
        if not (arrived.any() or self._due[envs].any()):  # no sample, no interval due: a skip
            self.y[envs], self.nis[envs] = np.nan, np.nan
            return
        self._placed = None
        if every and arrived.all():  # a sample in every env: the envs stay in order
            z = poses
            if not finite_array(z):
                raise ValueError("a pose sample has a non-finite value")
            if self._same_rows > 1:  # every interval ready: fused together, in order
                self._fuse(ids, z)
            elif self._same_rows != 1:
                ready = np.flatnonzero(self._rows > 1)
                if ready.size:
                    self._fuse(ready, z[ready])
        else:
            skip = ids[~arrived]
            fuse = skip[self._due[skip]]
            self.y[skip], self.nis[skip] = np.nan, np.nan
            ids, z = ids[arrived], poses[arrived]
            if ids.size == 0:
                if fuse.size:
                    self._fuse(fuse, None)
                return
            if not finite_array(z):
                raise ValueError("a pose sample has a non-finite value")
            ready = self._rows[ids] > 1
            together = np.concatenate([fuse, ids[ready]])
            if together.size:
                pose_of = np.full((together.size, 3), np.nan)
                pose_of[fuse.size:] = z[ready]
                self._fuse(together, pose_of)
        if not self._all_started:
            new = ~self._started[ids]
            if new.any():
                self._restart_pose(ids[new], z[new])
                self.y[ids[new]], self.nis[ids[new]] = 0.0, np.nan
                ids, z = ids[~new], z[~new]
                if ids.size == 0:
                    return
        sel = self._select(ids)
        x, P, R = self.x[sel], self.P[sel], self.R_pose
        # y = z - H x  (heading wrapped)
        y = z - x[:, :3]
        y[:, 2] = wrap_angle(y[:, 2])
        # S = H P H^T + R
        S = P[:, :3, :3] + R
        S_inv = _inverse3(S)
        nis = (y * (S_inv @ y[..., None])[..., 0]).sum(axis=1)
        self.y[sel], self.nis[sel] = y, nis
        # the shared chi-square gate, with recovery from a lost lock (CasterEstimator.gate_pose)
        accept = nis <= self._pose_gate
        if accept.all():  # every sample accepted
            self._gated_in_a_row[sel] = 0
            self._record_heading(ids, z[:, 2])
        else:
            self._gated_in_a_row[ids[accept]] = 0
            gated = ids[~accept]
            self._gated_in_a_row[gated] += 1
            restart = self._gated_in_a_row[ids] >= self._restart_after
            restart &= ~accept
            self._gated_in_a_row[ids[restart]] = 0
            self.restarts[ids[restart]] += 1
            self.rejected[ids[~accept & ~restart]] += 1
            self._record_heading(ids[accept], z[accept, 2])
            if restart.any():
                self._restart_pose(ids[restart], z[restart])
            if not accept.any():
                return
            ids, x, P, y, S_inv = ids[accept], x[accept], P[accept], y[accept], S_inv[accept]
            sel = ids
        # K = P H^T S^-1
        K = (S_inv @ P[:, :3, :]).transpose(0, 2, 1)
        # x = x + K y
        x = x + (K @ y[..., None])[..., 0]
        # P = (I - K H) P (I - K H)^T + K R K^T, with (I - K H) A = A - K A[:3] (H = [I, 0])
        KT = K.transpose(0, 2, 1)
        M = P - K @ P[:, :3, :]
        P = M - M[:, :, :3] @ KT + K @ R @ KT
        if isinstance(sel, slice):  # every env: the new arrays themselves
            self.x, self.P = x, P
        else:
            self.x[ids], self.P[ids] = x, P

    def _fuse(self, ids: np.ndarray, poses: FloatArray | None) -> None:
        """Fuse the stored intervals of the envs ``ids`` in the four steps; ``poses``: the
        samples that end them (NaN rows: none), which driven wheels check their yaw against."""
        poses = np.full((ids.size, 3), np.nan) if poses is None else poses
        for count, group in self._groups(ids):
            envs, pose = ids[group], poses[group]
            interval = self._measure(envs, count)
            used, fitted, W = self._check_consistency(envs, interval, pose)
            self._propagate_pose(envs, interval, used, W, fitted)
            self._next_interval(envs, interval.span)

    # ---- 1. measure ----------------------------------------------------------------------

    def _measure(self, ids: np.ndarray, k: int) -> _Interval:
        """:meth:`CoupledEstimator._measure` of the envs ``ids``, whose intervals hold ``k``
        samples, written out entry by entry over the envs (numpy's small-matrix products and
        inverses cost a call per matrix)."""
        e, n, noise = ids.size, self.n_casters, self.noise
        samples = self._samples(ids, k)
        r00, r01, r02, r11, r12, r22 = self._encoder_noise(samples)
        # D: the samples' M(phi_mid) increments summed, which the per-sample sums already are
        D = self._moved[ids].reshape(e, n, 3)
        yaw_variance = r22.copy()
        driven = self.driven
        if driven is not None:
            steps, c, sn, kw = samples.steps, samples.c, samples.sn, samples.kw
            # the axle's side slip moves the pivot along the link normal n = (-sin, cos)
            dt2 = ((driven.lateral_slip_std * steps) ** 2)[..., None]
            r00 = r00 + (dt2 * sn * sn).sum(axis=0)
            r01 = r01 - (dt2 * sn * c).sum(axis=0)
            r11 = r11 + (dt2 * c * c).sum(axis=0)
            # rolling wheels: the yaw row (r / 2d, -r / 2d) at rolling_wheel_std
            per_rate = 2.0 * kw**2 * np.sum(steps**2, axis=0)  # [rad^2 per (rad/s)^2]
            yaw_variance += ((driven.rolling_wheel_std**2 - noise.wheel_rate_std**2)
                             * per_rate)[:, None]
        R = _symmetric(r00, r01, r02, r11, r12, r22)
        return _Interval(D, R, self.x[ids, 3:].reshape(e, n, 2), yaw_variance, self._span[ids])

    def _samples(self, ids: np.ndarray, k: int) -> _Samples:
        """The samples of the envs ``ids``, whose intervals hold ``k`` samples."""
        g = self.geometry
        envs = self._select(ids)
        phi, steps = self._phi[:k, envs], self._steps[:k, envs]  # (k, E, N), (k, E)
        inc = self._increments[:k, envs]
        left, right = inc[..., 0::3], inc[..., 1::3]
        # module_motion_matrix M(phi) = [[ma, mb, 0], [mc, md, 0], [kw, -kw, -1]]
        r = g.wheel_radius
        ka, kn, kw = 0.5 * r, -g.offset * r / (2.0 * g.half_track), r / (2.0 * g.half_track)
        c, sn = np.cos(phi), np.sin(phi)
        ma, mb, mc, md = c * ka - sn * kn, c * ka + sn * kn, sn * ka + c * kn, sn * ka - c * kn
        return _Samples(envs, steps, inc, c, sn, ma, mb, mc, md, kw, ma * left + mb * right,
                        mc * left + md * right)

    def _encoder_noise(self, samples: _Samples) -> tuple[FloatArray, ...]:
        """The entries ``(r00, r01, r02, r11, r12, r22)`` ``(E, N)`` of the intervals' encoder
        noise :attr:`~estimation.intervals.IntervalNoise.covariance`: the slip allowance, the
        steering readings turning the pivot displacements, the first and last readings'
        quantisation."""
        noise, steps, kw, c, sn = self.noise, samples.steps, samples.kw, samples.c, samples.sn
        k = steps.shape[0]
        variance = noise.encoder_angle_std**2
        # the slip allowance sum_k (wheel_rate_std dt_k)^2 M[:, :2] M[:, :2]^T and the first and
        # last readings' quantisation sigma_q^2 (M_first M_first^T + M_last M_last^T) as one
        # weighted sum (M's last column adds sigma_q^2 twice to the yaw entry), with M's pivot
        # rows [[c ka - s kn, c ka + s kn], [s ka + c kn, s ka - c kn]] and yaw row [kw, -kw, -1]
        weight = (noise.wheel_rate_std * steps) ** 2  # (k, E)
        weight[0] += variance
        weight[k - 1] += variance
        weight = weight[..., None]
        total = weight.sum(axis=0)
        cc, cs = (weight * (c * c)).sum(axis=0), (weight * (c * sn)).sum(axis=0)
        wc, ws = (weight * c).sum(axis=0), (weight * sn).sum(axis=0)
        g = self.geometry
        ka2, kn = (0.5 * g.wheel_radius) ** 2, -g.offset * g.wheel_radius / (2.0 * g.half_track)
        kn2 = kn * kn
        r00 = 2.0 * kn2 * total + 2.0 * (ka2 - kn2) * cc  # sum w (ma^2 + mb^2)
        r11 = 2.0 * ka2 * total - 2.0 * (ka2 - kn2) * cc  # sum w (mc^2 + md^2)
        r01 = 2.0 * (ka2 - kn2) * cs
        r02, r12 = -2.0 * kw * kn * ws, 2.0 * kw * kn * wc
        r22 = np.broadcast_to(2.0 * kw * kw * total + 2.0 * variance, r00.shape)
        # the runs of equal steering readings turning the pivot displacements
        txx, txy, tyy = _turning(samples.shift_x, samples.shift_y,
                                 self._readings[:k + 1, samples.envs, 2::3])
        return (r00 + variance * txx, r01 + variance * txy, r02, r11 + variance * tyy, r12,
                r22)

    # ---- 2. check consistency ------------------------------------------------------------

    def _check_consistency(self, ids: np.ndarray, interval: _Interval,
                           pose: FloatArray) -> tuple[np.ndarray, np.ndarray, FloatArray]:
        """The modules each env uses ``(E, N)``, whether its positions were updated ``(E,)``
        (then ``x`` and ``P`` hold the update) and the updated envs' weights of eq. (3)."""
        n, e = self.n_casters, ids.size
        fitted, W = np.zeros(e, bool), np.zeros((e, n, 3, 3))
        if n < 2:
            return np.ones((e, n), bool), fitted, W
        if not self.slip_check:
            used = np.ones((e, n), bool)
            fitted, x, P, W_fit = self._fit(ids, interval, tuple(range(n)), math.inf)[1:]
            self.x[ids[fitted]], self.P[ids[fitted]], W[fitted] = x, P, W_fit
            return used, fitted, W
        now = self.clock[ids]
        measured = ~self._gap[ids]  # the motion across missing rows was not measured
        candidates = (self._held_until[ids] <= now[:, None] + 1e-12) & measured[:, None]
        agree = self._agreeing_yaws(interval, candidates)
        verified = (np.ones(e, bool) if self.driven is None
                    else self._yaw_matches_pose(ids, interval, agree, pose))
        agree[~verified] = False
        slipping = candidates & ~agree  # no module slips in a gap: none is used
        used = agree.copy()
        go = np.flatnonzero((used.sum(axis=1) >= 2) & verified)
        if self.driven is not None and go.size:
            # the object's turn over the interval at the rate the pose sensor confirmed
            turn = self._turn_rate(ids[go]) * interval.span[go]
            go = go[turn >= self.driven.min_turn_rate * interval.span[go]]
        if go.size:
            used_go, fitted_go, left_out, x, P, W_fit = self._consistent_positions(
                ids[go], interval.subset(go), used[go])
            # every yaw agrees, so nothing slips, yet the positions do not: misplaced
            misplaced = (candidates[go].all(axis=1) & ~slipping[go].any(axis=1)
                         & (~fitted_go | left_out.any(axis=1)))
            for row, env in enumerate(ids[go].tolist()):
                if not misplaced[row]:
                    self._misplaced[env].clear()
                    continue
                i = go[row]
                self._misplaced[env].append((interval.D[i].copy(), interval.R[i].copy()))
                if len(self._misplaced[env]) >= self._restart_after:
                    self._restart_positions(env)
                    used_go[row], fitted_go[row], left_out[row] = True, False, False
            for row in np.flatnonzero(fitted_go).tolist():  # the updates, after any restart
                env = ids[go[row]]
                self.x[env], self.P[env], W[go[row]] = x[row], P[row], W_fit[row]
            used[go], fitted[go] = used_go, fitted_go
            slipping[go] |= left_out
        if self.driven is not None:
            held = np.where(slipping, (now + self.driven.slip_hold)[:, None], self._held_until[ids])
            self._held_until[ids] = held
        self.slipped[ids] += slipping.sum(axis=1)
        self.inconsistent[ids] += ~fitted & (used.sum(axis=1) < 2) | ~measured
        return used, fitted, W

    def _agreeing_yaws(self, interval: _Interval, candidates: np.ndarray) -> np.ndarray:
        """:meth:`CoupledEstimator._agreeing_yaws` of every env at once."""
        yaw, variance = interval.D[..., 2], interval.yaw_variance
        agree = candidates.copy()
        rows = np.arange(agree.shape[0])
        while True:
            active = rows[agree[rows].sum(axis=1) >= 2]
            if active.size == 0:
                break
            count = agree[active].sum(axis=1)
            weight = agree[active] / variance[active]
            mean = np.einsum("ei,ei->e", weight, yaw[active]) / weight.sum(axis=1)
            share = weight * (yaw[active] - mean[:, None]) ** 2
            drop = share.sum(axis=1) > self._yaw_gates[count]
            if not drop.any():
                break
            worst = np.argmax(share[drop], axis=1)
            agree[active[drop], worst] = False
            # the envs that agree now are done; the next round sees their count unchanged
            rows = np.setdiff1d(rows, active[~drop], assume_unique=True)
        agree[2 * agree.sum(axis=1) <= self.n_casters] = False
        return agree

    def _yaw_matches_pose(self, ids: np.ndarray, interval: _Interval, agree: np.ndarray,
                          pose: FloatArray) -> np.ndarray:
        """:meth:`CoupledEstimator._yaw_matches_pose` of every env at once."""
        out = np.zeros(ids.size, bool)
        check = np.flatnonzero(np.isfinite(pose[:, 0]) & self._started[ids] & agree.any(axis=1))
        if check.size == 0:
            return out
        weight = agree[check] / interval.yaw_variance[check]
        total = weight.sum(axis=1)
        yaw = np.einsum("ei,ei->e", weight, interval.D[check, :, 2]) / total
        lag = self.driven.motion_lag_yaw_std * interval.span[check]
        # S = P_heading + R_heading + var(yaw) + lag^2
        S = self.P[ids[check], 2, 2] + self.R_pose[2, 2] + 1.0 / total + lag**2
        y = np.array([math.remainder(v, _TAU) for v in
                      (pose[check, 2] - self.x[ids[check], 2] - yaw).tolist()])
        out[check] = y * y <= S * self._yaw_gates[2]
        return out

    def _record_heading(self, ids: np.ndarray, heading: FloatArray) -> None:
        """Keep an accepted pose sample's heading, unwrapped against the previous one."""
        if ids.size == 0:
            return
        count = self._heading_count[ids]
        previous = self._headings[ids, -1, 1]
        unwrapped = np.where(count > 0, previous + np.array(
            [math.remainder(v, _TAU) for v in (heading - previous).tolist()]), heading)
        self._headings[ids, :-1] = self._headings[ids, 1:]
        self._headings[ids, -1, 0], self._headings[ids, -1, 1] = self.clock[ids], unwrapped
        self._heading_count[ids] = np.minimum(count + 1, _TURN_SAMPLES)

    def _turn_rate(self, ids: np.ndarray) -> FloatArray:
        """:meth:`CoupledEstimator._turn_rate` of every env at once [rad/s]."""
        count = self._heading_count[ids]
        out = np.zeros(ids.size)
        for c in np.unique(count[count >= 2]).tolist():  # envs with as many headings
            rows = np.flatnonzero(count == c)
            t, h = self._headings[ids[rows], -c:, 0], self._headings[ids[rows], -c:, 1]
            t = t - t.mean(axis=1, keepdims=True)
            spread = np.einsum("ei,ei->e", t, t)
            ok = spread > 0.0
            slope = np.einsum("ei,ei->e", t, h - h.mean(axis=1, keepdims=True)) / np.where(
                ok, spread, 1.0)
            rate = np.abs(slope) + 2.0 * self.noise.pose_heading_std / np.sqrt(
                np.where(ok, spread, 1.0))
            out[rows] = np.where(ok, rate, 0.0)
        return out

    def _consistent_positions(
        self, ids: np.ndarray, interval: _Interval, used: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, FloatArray, FloatArray, FloatArray]:
        """:meth:`CoupledEstimator._consistent_positions` of every env: eq. (2)'s gate over its
        modules ``used`` ``(E, N)``, leaving out the module whose removal gives the smallest NIS
        while more than two remain. Returns the modules used, whether each env was updated, the
        modules left out and the updates ``(x, P, W)`` (rows of the updated envs meaningful)."""
        e, n, d = ids.size, self.n_casters, self.dim_x
        used = used.copy()
        fitted, left_out = np.zeros(e, bool), np.zeros((e, n), bool)
        x, P, W = np.zeros((e, d)), np.zeros((e, d, d)), np.zeros((e, n, 3, 3))
        pending = np.arange(e)
        while pending.size:
            keys = [tuple(np.flatnonzero(row).tolist()) for row in used[pending]]
            undecided = []
            for key in sorted(set(keys)):  # envs sharing their set of modules
                rows = pending[[i for i, other in enumerate(keys) if other == key]]
                part = interval.subset(rows)
                _, ok, x_fit, P_fit, W_fit = self._fit(ids[rows], part, key, self._gates[len(key)])
                fitted[rows[ok]] = True
                x[rows[ok]], P[rows[ok]], W[rows[ok]] = x_fit, P_fit, W_fit
                if len(key) <= 2:
                    continue
                failed = rows[~ok]
                if failed.size == 0:
                    continue
                trials = np.stack([
                    self._fit(ids[failed], interval.subset(failed), key[:i] + key[i + 1:],
                              math.inf, nis_only=True)[0] for i in range(len(key))], axis=1)
                worst = np.array(key)[np.argmin(trials, axis=1)]
                used[failed, worst] = False
                left_out[failed, worst] = True
                undecided.append(failed)
            pending = np.concatenate(undecided) if undecided else np.zeros(0, np.int64)
        return used, fitted, left_out, x, P, W

    def _restart_positions(self, env: int) -> None:
        """:meth:`CoupledEstimator._restart_positions` of one env."""
        positions, covariance = _place(self._misplaced[env], self.x[env, 3:],
                                       self.nominal[env].ravel(),
                                       RESTART_SCALE * self.noise.position_prior_std)
        self.x[env, 3:] = positions
        self.P[env, 3:, :] = self.P[env, :, 3:] = 0.0
        self.P[env, 3:, 3:] = covariance
        self.position_restarts[env] += 1
        self._misplaced[env].clear()

    # ---- 3. update positions -------------------------------------------------------------

    def _fit(self, ids: np.ndarray, interval: _Interval, used: tuple[int, ...], gate: float,
             nis_only: bool = False) -> tuple[FloatArray, np.ndarray, FloatArray, FloatArray,
                                              FloatArray]:
        """:meth:`CoupledEstimator._fit` of the envs ``ids``, all with the modules ``used``:
        the NIS at the current state ``(E,)``, whether it passed ``gate`` and the iterated
        update ``(x, P, W)`` of those that did (``nis_only``: the NIS alone)."""
        e, d = ids.size, self.dim_x
        D, (u, Q, W, R) = interval.D, interval.prior
        x_hat, P = self.x[ids], self.P[ids]
        ref, others = used[-1], list(used[:-1])
        m = len(others)
        sel = list(used)
        # H = Uw E: d(u_i - u_ref)/d(a, b) = Uw [[0, -1], [1, 0], [0, 0]] (+ for i, - for ref)
        E = self._difference_map(used)
        PE = P[:, :, 3:] @ E.T  # (e, d, 3m)
        EPE = E @ PE[:, 3:]
        nis = np.zeros(e)
        ok = np.ones(e, bool)
        x_lin, W_out = x_hat.copy(), W.copy()
        PHT_out, sol_out = np.zeros((e, d, 3 * m)), np.zeros((e, 3 * m, d + 1))
        active = np.arange(e)
        diagonal = np.arange(m)
        for iteration in range(_MAX_ITERATIONS):
            if iteration:
                u_a, Q_a, W_a, _ = _linearisations(x_lin[active, 3:].reshape(active.size, -1, 2),
                                                   D[active], R[active])
                W_out[active] = W_a
            else:
                u_a, Q_a, W_a = u, Q, W
            # linearisation point of Uw: the weighted mean of these modules
            Ws = W_a[:, sel]
            b = (Ws @ u_a[:, sel, :, None]).sum(axis=1)[..., 0]
            w = (_inverse3(Ws.sum(axis=1))[:, 2] * b).sum(axis=1)
            # y = z - h(x_hat) to first order about x_lin: (u_i - u_ref) - H (x_hat - x_lin)
            y = ((u_a[:, others] - u_a[:, [ref]]).reshape(active.size, -1)
                 - w[:, None] * ((x_hat[active, 3:] - x_lin[active, 3:]) @ E.T))
            # R = blockdiag(Q_i) + Q_ref in every block (u_ref is common to all differences)
            Rd = np.empty((active.size, m, 3, m, 3))
            Rd[...] = Q_a[:, ref][:, None, :, None, :]
            Rd[:, diagonal, :, diagonal, :] += Q_a[:, others].transpose(1, 0, 2, 3)
            # S = H P H^T + R;  [K^T, S^-1 y] = S^-1 [H P, y]
            PHT = w[:, None, None] * PE[active]
            rhs = np.concatenate([PHT.transpose(0, 2, 1), y[..., None]], axis=2)
            S = (w * w)[:, None, None] * EPE[active] + Rd.reshape(active.size, 3 * m, 3 * m)
            solution = np.linalg.solve(S, rhs)
            if not iteration:
                # NIS = y^T S^-1 y at the current state: the consistency check
                nis = np.einsum("ei,ei->e", y, solution[..., -1])
                if nis_only:
                    return nis, ok, x_lin, P, W_out
                ok = nis <= gate
                if not ok.any():
                    break
                active, y, PHT, solution = active[ok], y[ok], PHT[ok], solution[ok]
            # x = x_hat + K y
            x_next = x_hat[active] + (PHT @ solution[..., -1:])[..., 0]
            moved = np.abs(x_next[:, 3:] - x_lin[active, 3:]).max(axis=1)
            x_lin[active] = x_next
            PHT_out[active], sol_out[active] = PHT, solution
            active = active[moved >= _CONVERGED]
            if active.size == 0:
                break
        # P = P - K S K^T = P - P H^T S^-1 H P, symmetrised
        P_new = P[ok] - PHT_out[ok] @ sol_out[ok, :, :-1]
        return nis, ok, x_lin[ok], 0.5 * (P_new + P_new.transpose(0, 2, 1)), W_out[ok]

    def _difference_map(self, used: tuple[int, ...]) -> FloatArray:
        """:meth:`CoupledEstimator._difference_map` of the modules ``used``."""
        E = self._difference_maps.get(used)
        if E is None:
            E = self._difference_maps[used] = difference_map(used, self.n_casters)
        return E

    # ---- 4. propagate the pose -----------------------------------------------------------

    def _propagate_pose(self, ids: np.ndarray, interval: _Interval, used: np.ndarray,
                        W: FloatArray, updated: np.ndarray) -> None:
        """:meth:`CoupledEstimator._propagate_pose` of every env, each with its modules
        ``used``, weighted by ``W`` where its positions were ``updated`` (else as linearised at
        the interval's start)."""
        e, n, d = ids.size, self.n_casters, self.dim_x
        D, positions = interval.D, self.x[ids, 3:].reshape(e, n, 2)
        G, U = np.empty((e, 3, 3 * n)), np.empty((e, 3))
        cov_u, gamma = np.empty((e, 3, 3)), np.zeros((e, 3, 2 * n))
        slipping = (used.sum(axis=1) < 2) & ~updated if n >= 2 else np.zeros(e, bool)
        if slipping.any():
            # no two modules agree: U from the pivots alone, noise from their scatter
            G[slipping], U[slipping], cov_u[slipping] = _slipping_motion(
                D[slipping], positions[slipping], self.P[ids[slipping], 3:, 3:])
        rest = ~slipping
        need = rest & ~updated  # modules weighted as linearised at the interval's start
        if need.any():
            W = W.copy()
            W[need] = interval.subset(np.flatnonzero(need)).prior[2]
        if rest.any():
            # U = sum L_i u_i = sum L_i A_i^-1 D_i, L_i = (sum W)^-1 W_i over the modules used
            mask = used[rest][..., None, None]
            cov = _inverse3((W[rest] * mask).sum(axis=1))
            L = (cov[:, None] @ W[rest]) * mask
            # G_i = L_i A_i^-1, A^-1 = [[1, 0, b], [0, 1, -a], [0, 0, 1]]
            a, b = positions[rest][..., 0, None], positions[rest][..., 1, None]
            G_rest = L.copy()
            G_rest[..., 2] = L[..., 0] * b - L[..., 1] * a + L[..., 2]
            G_rest = _rows(G_rest)
            U_rest = (G_rest @ D[rest].reshape(-1, 3 * n, 1))[..., 0]
            # Gamma = d U / d positions: L_i Uw [[0, -1], [1, 0], [0, 0]]
            g = np.empty((U_rest.shape[0], 3, n, 2))
            g[..., 0] = U_rest[:, 2, None, None] * L[:, :, :, 1].transpose(0, 2, 1)
            g[..., 1] = -U_rest[:, 2, None, None] * L[:, :, :, 0].transpose(0, 2, 1)
            G[rest], U[rest], cov_u[rest] = G_rest, U_rest, cov
            gamma[rest] = g.reshape(-1, 3, 2 * n)
        if self.driven is not None:
            lag = np.array([self.driven.motion_lag_std] * 2 + [self.driven.motion_lag_yaw_std])
            cov_u = cov_u + ((lag * interval.span[:, None]) ** 2)[..., None] * np.eye(3)
        started = self._started[ids]
        if started.any():
            s = ids[started]
            pose, F, B = _integrate_pose_steps(self.x[s, :3], U[started])
            T = np.broadcast_to(np.eye(d), (s.size, d, d)).copy()
            T[:, :3, :3], T[:, :3, 3:] = F, -B @ gamma[started]
            # x = f(x, U);  P = T P T^T + B cov(U) B^T
            self.x[s, :3] = pose
            P = T @ self.P[s] @ T.transpose(0, 2, 1)
            P[:, :3, :3] += B @ cov_u[started] @ B.transpose(0, 2, 1)
            self.P[s] = P
        self._drift(ids, interval.span)
        self._increment[ids], self._increment_span[ids], self._motion_rows[ids] = (
            U, interval.span, G)

    def _groups(self, ids: np.ndarray) -> list[tuple[int, slice | np.ndarray]]:
        """The envs ``ids`` by the number of samples their intervals hold (fused together):
        ``(count, which of ids)``, a slice when they are all of ``ids``."""
        if ids is self._all and self._same_rows >= 1:
            return [(self._same_rows - 1, slice(None))]
        samples = self._rows[ids] - 1
        return [(count, samples == count) for count in np.unique(samples).tolist()]

    def _select(self, ids: np.ndarray) -> slice | np.ndarray:
        """``ids`` as an index of the env axis: ``slice(None)`` when they are every env in order
        (a view, where an index array copies)."""
        if ids is self._all:
            return slice(None)
        return slice(None) if ids.size == self.n_envs and (ids == self._all).all() else ids

    def _drift(self, ids: np.ndarray, span: FloatArray) -> None:
        """The positions of the envs ``ids`` drift by ``position_drift_std`` over ``span``."""
        drift = self.noise.position_drift_std**2 * span
        index = np.arange(self._positions.start, self._positions.stop)
        sel = self._select(ids)
        if isinstance(sel, slice):
            self.P[:, index, index] += drift[:, None]
        else:
            self.P[ids, index[:, None], index[:, None]] += drift

    def _next_interval(self, ids: np.ndarray, span: FloatArray) -> None:
        """The last reading starts the next interval."""
        sel = self._select(ids)
        self._readings[0, sel] = self._readings[self._rows[sel] - 1, ids]
        self._rows[sel], self._span[sel], self._moved[sel], self._due[sel] = 1, 0.0, 0.0, False
        self._same_rows = 1 if isinstance(sel, slice) or self._same_rows == 1 else -1
        self._gap[sel] = False
        self.fusions[sel] += 1

    def _restart_pose(self, ids: np.ndarray, z: FloatArray) -> None:
        """Take the pose from the sample: uncertainty R, uncorrelated with the rest; its heading
        is a heading the pose sensor saw."""
        self.x[ids, :3] = z
        self.P[ids, :3, :] = 0.0
        self.P[ids, :, :3] = 0.0
        self.P[ids, :3, :3] = self.R_pose
        self._started[ids] = True
        self._record_heading(ids, z[:, 2])

    def _grow(self) -> None:
        self._capacity *= 2
        for name in ("_readings", "_increments", "_steps", "_phi"):
            old = getattr(self, name)
            setattr(self, name, np.concatenate([old, np.zeros_like(old)]))

    # ---- views ---------------------------------------------------------------------------

    def _computed_views(self) -> tuple[FloatArray, ...]:
        """``(pose, twist, positions, position_std)`` of every env, computed once per step."""
        if self._views is None:
            # CoupledEstimator._dead_reckoned: the last fusion's pose moved by the readings
            # since, through the last fusion's map from module increments to U (U = 0 and the
            # pose unmoved where no reading came since)
            U = (self._motion_rows @ self._moved[..., None])[..., 0]
            pose = _integrate_poses(self.x[:, :3], U)
            if not self._all_started:
                self._all_started = bool(self._started.all())
                pose[~self._started] = np.nan
            pose[:, 2] = wrap_angle(pose[:, 2])
            moving = None if self._same_rows >= 2 else self._rows >= 2
            if moving is None or moving.all():  # a reading in every env since its fusion: a
                twist = U / self._span[:, None]  # positive span
            else:
                span = np.where(moving, self._span, self._increment_span)
                U = np.where(moving[:, None], U, self._increment)
                twist = U / np.where(span > 0, span, np.inf)[:, None]
            self._views = (pose, twist, *self._placements())
        return self._views

    def _placements(self) -> tuple[FloatArray, FloatArray]:
        """The positions and their std as reported (:meth:`CoupledEstimator.positions`), once
        per change of the state."""
        if self._placed is None:
            k, n = self.n_envs, self.n_casters
            std = np.sqrt(np.diagonal(self.P, axis1=1, axis2=2)[:, self._positions]).reshape(
                k, n, 2)
            positions = self.x[:, self._positions].reshape(k, n, 2).copy()
            if self.driven is not None:
                prior = self.noise.position_prior_std
                held = (std.max(axis=2) > self.driven.report_after * prior)[..., None]
                positions, std = np.where(held, self.nominal, positions), np.where(held, prior, std)
            self._placed = positions, std
        return self._placed

    def views(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        return self._computed_views()

    @property
    def pose(self) -> FloatArray:
        return self._computed_views()[0].copy()

    @property
    def twist(self) -> FloatArray:
        return self._computed_views()[1].copy()

    @property
    def positions(self) -> FloatArray:
        return self._computed_views()[2].copy()

    @property
    def position_std(self) -> FloatArray:
        return self._computed_views()[3].copy()


class _Samples(NamedTuple):
    """The samples of E envs' intervals of ``k`` samples each, sample-major (step 1).

    Attributes:
        envs: where the envs sit on the env axis of the stored samples.
        steps: ``(k, E)`` time between the readings [s].
        increments: ``(k, E, 3N)`` joint increments, steering wrapped [rad].
        c, sn: ``(k, E, N)`` cosine and sine of the mid-sample link angles.
        ma, mb, mc, md: ``(k, E, N)`` the pivot rows of
            :func:`~estimation.kinematics.module_motion_matrix` ``[[ma, mb], [mc, md]]``.
        kw: its yaw row's wheel entry ``r / 2d`` (``[kw, -kw, -1]``).
        shift_x, shift_y: ``(k, E, N)`` the samples' pivot displacements [m].
    """

    envs: slice | np.ndarray
    steps: FloatArray
    increments: FloatArray
    c: FloatArray
    sn: FloatArray
    ma: FloatArray
    mb: FloatArray
    mc: FloatArray
    md: FloatArray
    kw: float
    shift_x: FloatArray
    shift_y: FloatArray


class _Interval:
    """The fusion intervals of E envs (:class:`estimation.coupled.Interval` with an env axis):
    ``D``, ``R``, the positions ``(E, N, 2)`` they are linearised at (``prior``, computed when
    first needed), ``yaw_variance`` and ``span``."""

    def __init__(self, D: FloatArray, R: FloatArray, positions: FloatArray,
                 yaw_variance: FloatArray, span: FloatArray,
                 prior: tuple[FloatArray, ...] | None = None) -> None:
        self.D, self.R, self.positions = D, R, positions
        self.yaw_variance, self.span, self._prior = yaw_variance, span, prior

    @property
    def prior(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """:func:`_linearisations` at the interval's positions ``(u, Q, W, R)``."""
        if self._prior is None:
            self._prior = _linearisations(self.positions, self.D, self.R)
        return self._prior

    def subset(self, rows: np.ndarray) -> _Interval:
        prior = None if self._prior is None else tuple(a[rows] for a in self._prior)
        return _Interval(self.D[rows], self.R[rows], self.positions[rows],
                         self.yaw_variance[rows], self.span[rows], prior)


def _linearisations(positions: FloatArray, D: FloatArray,
                    R: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`estimation.coupled._linearisation` of every module of every env, entry by entry:
    ``positions`` ``(E, N, 2)``, ``D`` ``(E, N, 3)``, ``R`` ``(E, N, 3, 3)``; ``(u, Q, W, R)``.

    ``A^-1 = [[1, 0, b], [0, 1, -a], [0, 0, 1]]``, so ``u = (Dx + Dw b, Dy - Dw a, Dw)`` and
    ``Q = A^-1 R A^-T``; ``W = Q^-1`` (:func:`_inverse3`)."""
    a, b = positions[..., 0], positions[..., 1]
    u = np.empty(D.shape)
    u[..., 0] = D[..., 0] + D[..., 2] * b
    u[..., 1] = D[..., 1] - D[..., 2] * a
    u[..., 2] = D[..., 2]
    r00, r01, r02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    r11, r12, r22 = R[..., 1, 1], R[..., 1, 2], R[..., 2, 2]
    q02, q12 = r02 + b * r22, r12 - a * r22
    Q = np.empty(R.shape)
    Q[..., 0, 0] = r00 + b * r02 + b * q02
    Q[..., 1, 1] = r11 - a * r12 - a * q12
    Q[..., 0, 1] = Q[..., 1, 0] = r01 + b * r12 - a * q02
    Q[..., 0, 2] = Q[..., 2, 0] = q02
    Q[..., 1, 2] = Q[..., 2, 1] = q12
    Q[..., 2, 2] = r22
    return u, Q, _inverse3(Q), R


def _symmetric(r00: FloatArray, r01: FloatArray, r02: FloatArray, r11: FloatArray,
               r12: FloatArray, r22: FloatArray) -> FloatArray:
    """Symmetric ``3 x 3`` matrices ``(..., 3, 3)`` from their upper entries ``(...)``."""
    R = np.empty(r00.shape + (3, 3))
    R[..., 0, 0], R[..., 1, 1], R[..., 2, 2] = r00, r11, r22
    R[..., 0, 1] = R[..., 1, 0] = r01
    R[..., 0, 2] = R[..., 2, 0] = r02
    R[..., 1, 2] = R[..., 2, 1] = r12
    return R


def _inverse3(S: FloatArray) -> FloatArray:
    """Inverses of symmetric positive definite ``3 x 3`` matrices ``(..., 3, 3)``, by the
    adjugate."""
    s00, s01, s02 = S[..., 0, 0], S[..., 0, 1], S[..., 0, 2]
    s11, s12, s22 = S[..., 1, 1], S[..., 1, 2], S[..., 2, 2]
    c00, c01, c02 = s11 * s22 - s12 * s12, s02 * s12 - s01 * s22, s01 * s12 - s02 * s11
    c11, c12, c22 = s00 * s22 - s02 * s02, s01 * s02 - s00 * s12, s00 * s11 - s01 * s01
    scale = 1.0 / (s00 * c00 + s01 * c01 + s02 * c02)
    out = np.empty(S.shape)
    out[..., 0, 0], out[..., 1, 1], out[..., 2, 2] = c00 * scale, c11 * scale, c22 * scale
    out[..., 0, 1] = out[..., 1, 0] = c01 * scale
    out[..., 0, 2] = out[..., 2, 0] = c02 * scale
    out[..., 1, 2] = out[..., 2, 1] = c12 * scale
    return out


def _increment_step(geometry: CasterGeometry, previous: FloatArray, current: FloatArray,
                    steering_offset: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`estimation.kinematics.module_increment_step` of every env, ``(E, 3N)`` readings:
    the same operations, the same bits. Returns ``moved (E, 3N)``, ``increments (E, 3N)`` and
    ``phi_mid (E, N)``."""
    r, s, d = geometry.wheel_radius, geometry.offset, geometry.half_track
    ka, kn, kw = 0.5 * r, -s * r / (2.0 * d), r / (2.0 * d)
    increments = current - previous
    left, right = increments[:, 0::3], increments[:, 1::3]
    turn = wrap_angle(increments[:, 2::3])
    increments[:, 2::3] = turn
    phi = previous[:, 2::3] + (0.5 * turn + steering_offset)
    c, sn = np.cos(phi), np.sin(phi)
    c_ka, s_kn, s_ka, c_kn = c * ka, sn * kn, sn * ka, c * kn
    moved = np.empty_like(current)
    moved[:, 0::3] = (c_ka - s_kn) * left + (c_ka + s_kn) * right
    moved[:, 1::3] = (s_ka + c_kn) * left + (s_ka - c_kn) * right
    moved[:, 2::3] = kw * left - kw * right - turn
    return moved, increments, phi


def _integrate_poses(pose: FloatArray, U: FloatArray) -> FloatArray:
    """The end poses of :func:`_integrate_pose_steps` alone (``dt = 1``: its products by
    ``dt`` are exact and left out)."""
    ux, uy, uw = U[:, 0], U[:, 1], U[:, 2]
    heading_mid = pose[:, 2] + 0.5 * uw
    c, s = np.cos(heading_mid), np.sin(heading_mid)
    out = np.empty(pose.shape)
    out[:, 0] = pose[:, 0] + (c * ux - s * uy)
    out[:, 1] = pose[:, 1] + (s * ux + c * uy)
    out[:, 2] = pose[:, 2] + uw
    return out


def _rows(G: FloatArray) -> FloatArray:
    """``(E, N, 3, 3)`` maps ``G_i`` as rows ``(E, 3, 3N)``: ``U = rows @ D.ravel()``."""
    return G.transpose(0, 2, 1, 3).reshape(G.shape[0], 3, -1)


def _integrate_pose_steps(pose: FloatArray,
                          U: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`estimation.kinematics.integrate_pose_step` ``(pose, U, 1)`` of every env: the end
    poses ``(E, 3)`` and the Jacobians ``F``, ``B`` ``(E, 3, 3)``."""
    ux, uy, uw = U[:, 0], U[:, 1], U[:, 2]  # dt = 1: the products by dt are exact, left out
    heading_mid = pose[:, 2] + 0.5 * uw
    c, s = np.cos(heading_mid), np.sin(heading_mid)
    dx, dy = c * ux - s * uy, s * ux + c * uy
    out = np.empty(pose.shape)
    out[:, 0], out[:, 1], out[:, 2] = pose[:, 0] + dx, pose[:, 1] + dy, pose[:, 2] + uw
    e = pose.shape[0]
    F = np.zeros((e, 3, 3))
    F[:, _DIAGONAL, _DIAGONAL] = 1.0
    F[:, 0, 2], F[:, 1, 2] = -dy, dx
    B = np.zeros((e, 3, 3))
    B[:, 0, 0], B[:, 0, 1], B[:, 0, 2] = c, -s, -0.5 * dy
    B[:, 1, 0], B[:, 1, 1], B[:, 1, 2] = s, c, 0.5 * dx
    B[:, 2, 2] = 1.0
    return out, F, B


def _slipping_motion(D: FloatArray, positions: FloatArray,
                     P_positions: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`estimation.coupled._slipping_motion` of every env: ``D`` ``(E, N, 3)``,
    ``positions`` ``(E, N, 2)``, their covariance ``(E, 2N, 2N)``; returns ``(G, U, cov_U)``
    with ``G`` as rows (:func:`_rows`)."""
    e, n = positions.shape[:2]
    G, U, residual = pivot_fit(D, positions)
    rows = _rows(G)
    var = np.sum(residual**2, axis=(1, 2)) / max(2 * n - 3, 1)
    pivots = _rows(G[..., :2])  # (E, 3, 2N)
    cov_u = n * var[:, None, None] * (pivots @ pivots.transpose(0, 2, 1))
    # the modules' own yaw increments bound how wrong a rigid fit of slipping pivots may turn
    cov_u[:, 2, 2] += np.sum((D[..., 2] - U[:, 2, None]) ** 2, axis=1) / (n - 1)
    # the mean position's covariance, turned by Uw J on either side
    mean = P_positions.reshape(e, n, 2, n, 2).sum(axis=(1, 3)) / (n * n)
    w2 = U[:, 2] ** 2
    cov_u[:, 0, 0] += w2 * mean[:, 1, 1]
    cov_u[:, 0, 1] -= w2 * mean[:, 1, 0]
    cov_u[:, 1, 0] -= w2 * mean[:, 0, 1]
    cov_u[:, 1, 1] += w2 * mean[:, 0, 0]
    return rows, U, cov_u


def _turning(shift_x: FloatArray, shift_y: FloatArray,
             steering: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`estimation.intervals._turning` of one interval of every env and module, by the
    float function's sums in its order: the samples' pivot displacements ``(k, E, N)`` each way
    and the steering readings ``(k + 1, E, N)``; the entries ``xx, xy, yy`` ``(E, N)`` of
    ``sum over runs (J D_run)(J D_run)^T`` (``J D = (-dy, dx)``)."""
    half = np.empty((2,) + shift_x.shape)
    np.multiply(0.5, shift_x, out=half[0])
    np.multiply(0.5, shift_y, out=half[1])
    k = shift_x.shape[0]
    outer = np.zeros((2, 2) + steering.shape[1:])  # sum over runs of D D^T
    run = half[:, 0]  # D of the running run: half of each sample its readings bound
    # what reading j adds to the run: half of each sample it bounds (the last one: of one)
    grows = np.empty(half.shape)
    np.add(half[:, :-1], half[:, 1:], out=grows[:, :-1])
    grows[:, -1] = half[:, -1]
    changed = steering[1:] != steering[:-1]  # (k, E, N): reading j starts a new run
    flat = changed.reshape(k, -1)
    some, every = flat.any(axis=1).tolist(), flat.all(axis=1).tolist()
    for j in range(k):
        if not some[j]:  # no run ends: each grows (np.where(False, 0, run) is run)
            run = run + grows[:, j]
        elif every[j]:  # every run ends
            outer = outer + run[:, None] * run[None]
            run = 0.0 + grows[:, j]
        else:
            new = changed[j]
            outer = np.where(new, outer + run[:, None] * run[None], outer)
            run = np.where(new, 0.0, run) + grows[:, j]
    outer += run[:, None] * run[None]
    return outer[1, 1], -outer[1, 0], outer[0, 0]


def _outer(blocks: FloatArray) -> FloatArray:
    """``A A^T`` of every block in ``(..., r, c)``."""
    return blocks @ np.swapaxes(blocks, -1, -2)
