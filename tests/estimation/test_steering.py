"""The steering estimator: driven casters placed from the steering rows and the compromise motion.

Its model of the object's motion (the least-squares compromise of the modules' reported pivot
displacements) is the physics world's, which these kinematic logs cannot reproduce when the
wheels echo commands; the driven episodes in the world are in
``tests/agents/test_steering_episodes.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from estimation.base import NoiseModel
from estimation.coupled import CoupledEstimator
from estimation.factory import make_estimator
from estimation.faults import NOT_FOLLOWED
from estimation.kinematics import inverse_jacobian
from estimation.logio import CalibrationLog
from estimation.steering import (
    SteeringEstimator,
    SteeringModel,
    SteeringRows,
    compromise_motion,
    matched_scale,
    steering_turn,
)

from .conftest import GEOMETRY, NOMINAL4, replay
from .test_coupled_driven import DRIVEN


def test_pushed_wheels_fuse_exactly_as_coupled(sim):
    run = sim(0)
    noise = NoiseModel(position_prior_std=0.035)
    a, b = SteeringEstimator(GEOMETRY, NOMINAL4, noise), CoupledEstimator(GEOMETRY, NOMINAL4, noise)
    replay(a, run)
    replay(b, run)
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.position_std, b.position_std)
    assert np.array_equal(a.pose, b.pose)
    assert make_estimator("steering", GEOMETRY, NOMINAL4).name == "steering"


def test_the_steering_row_is_row_3_of_the_inverse_jacobian():
    # over a short interval with the link angle held, the steering turn of eq. (1) is the
    # steering rate of eq. (2) times the interval, for any twist, position and link angle
    rng = np.random.default_rng(0)
    span = 1e-3  # [s]
    for _ in range(20):
        positions = rng.uniform(-0.6, 0.6, (4, 2))
        phi = rng.uniform(-np.pi, np.pi, 4)
        twist = rng.normal(0.0, [0.3, 0.3, 0.8])
        rates = inverse_jacobian(GEOMETRY, positions[:, 0], positions[:, 1], phi) @ twist
        normal = np.column_stack([-np.sin(phi), np.cos(phi)])
        turn = steering_turn(twist * span, positions, normal, GEOMETRY.offset)
        np.testing.assert_allclose(turn, rates[:, 2] * span, rtol=1e-9, atol=1e-15)


def test_the_compromise_of_a_rigid_motion_is_that_motion():
    rng = np.random.default_rng(1)
    positions = np.array(NOMINAL4) + rng.normal(0.0, 0.03, (4, 2))
    U = np.array([0.02, -0.01, 0.05])
    rigid = np.column_stack([U[0] - U[2] * positions[:, 1], U[1] + U[2] * positions[:, 0],
                             np.full(4, U[2])])
    R = np.tile(np.eye(3) * 1e-8, (4, 1, 1))
    fit, _, cov, G, residual = compromise_motion(rigid, positions, R)
    np.testing.assert_allclose(fit, U, atol=1e-15)
    np.testing.assert_allclose(np.einsum("nij,nj->i", G, rigid), fit, atol=1e-15)
    assert np.abs(residual).max() < 1e-15
    # with no scatter, the covariance is the encoders' noise through the fit: e^2 (M^T M)^-1
    M = np.zeros((4, 2, 3))
    M[:, 0, 0] = M[:, 1, 1] = 1.0
    M[:, 0, 2], M[:, 1, 2] = -positions[:, 1], positions[:, 0]
    np.testing.assert_allclose(cov, 1e-8 * np.linalg.inv(np.einsum("nki,nkj->ij", M, M)),
                               rtol=1e-9)


def test_the_compromise_jacobian_is_its_derivative():
    rng = np.random.default_rng(2)
    positions = np.array(NOMINAL4) + rng.normal(0.0, 0.03, (4, 2))
    D = rng.normal(0.0, 0.02, (4, 3))  # modules that disagree: a nonzero residual
    R = np.tile(np.eye(3) * 1e-8, (4, 1, 1))
    _, dU, _, _, _ = compromise_motion(D, positions, R)
    step = 1e-7
    numeric = np.empty_like(dU)
    for j in range(8):
        moved = positions.ravel().copy()
        moved[j] += step
        up = compromise_motion(D, moved.reshape(4, 2), R)[0]
        moved[j] -= 2 * step
        down = compromise_motion(D, moved.reshape(4, 2), R)[0]
        numeric[:, j] = (up - down) / (2 * step)
    np.testing.assert_allclose(dU, numeric, rtol=1e-6, atol=1e-9)


def test_the_summed_rows_are_eq_1_over_the_samples_and_their_jacobian():
    # SteeringRows' sums give h = sum_k (1) at each sample's compromise plus an equal share of
    # the correction to U (equal samples), plus beta T / s; H is h's derivative
    rng = np.random.default_rng(3)
    n, k, span, s = 4, 5, 0.1, GEOMETRY.offset
    positions = np.array(NOMINAL4) + rng.normal(0.0, 0.03, (n, 2))
    D = rng.normal(0.0, 0.02, (n, 3))
    samples = rng.normal(0.0, 0.004, (k, n, 3))
    phi = rng.uniform(-np.pi, np.pi, (k, n))
    normals = np.stack([-np.sin(phi), np.cos(phi)], axis=-1)
    _, _, _, G, residual = compromise_motion(D, positions, np.tile(np.eye(3) * 1e-8, (n, 1, 1)))
    dim = 3 + 3 * n + 3  # pose, positions, side slips, U
    rows = SteeringRows.of(G[None], (samples[:, None, :, 0], samples[:, None, :, 1]),
                           (normals[:, None, :, 0], normals[:, None, :, 1]),
                           normals.mean(axis=0)[None], residual[None], np.full((1, 1), span),
                           s, 4096, SteeringModel(), dim)

    def expected(z):
        p, beta, U = z[3:3 + 2 * n].reshape(n, 2), z[3 + 2 * n:3 + 3 * n], z[-3:]
        moves = np.einsum("nij,knj->ki", G, samples)
        share = (U - moves.sum(axis=0)) / k
        return steering_turn(moves + share, p, normals, s).sum(axis=0) + beta * span / s

    z = np.concatenate([rng.normal(0.0, 0.1, 3), positions.ravel(), rng.normal(0.0, 0.01, n),
                        rng.normal(0.0, 0.02, 3)])
    h, H = (a[0] for a in rows.linearised(z[None]))
    np.testing.assert_allclose(h, expected(z), rtol=1e-10, atol=1e-13)
    step = 1e-7
    numeric = np.empty_like(H)
    for j in range(dim):
        moved = z.copy()
        moved[j] += step
        up = expected(moved)
        moved[j] -= 2 * step
        numeric[:, j] = (up - expected(moved)) / (2 * step)
    np.testing.assert_allclose(H, numeric, rtol=1e-6, atol=1e-8)


def test_corrupted_wheel_rows_leave_the_steering_rows_to_place_the_casters(sim):
    # every wheel slides at random (a random walk of up to a few rad/s on top of its motion):
    # the wheels say nothing, but the steering encoders and the pose sensor still see the real
    # motion, and they place the casters, honestly
    for seed in (0, 1, 2):
        run = sim(seed)
        rng = np.random.default_rng(5)
        encoders = run.log.encoders.copy()
        drift = np.cumsum(rng.normal(0.0, 0.05, (len(encoders), 4, 2)), axis=0)
        encoders[:, 0::3] += drift[:, :, 0]
        encoders[:, 1::3] += drift[:, :, 1]
        log = CalibrationLog(t=run.log.t, encoders=encoders, pose=run.log.pose)
        corrupted = type(run)(log=log, true_positions=run.true_positions,
                              true_pose=run.true_pose, true_twist=run.true_twist)
        est = SteeringEstimator(GEOMETRY, NOMINAL4, DRIVEN)
        replay(est, corrupted)
        error = np.abs(est.positions - run.true_positions)
        nominal = np.linalg.norm(np.array(NOMINAL4) - run.true_positions, axis=1).max()
        assert np.linalg.norm(error, axis=1).max() < 0.5 * nominal
        assert np.all(error <= 4.5 * est.position_std)


def test_the_matched_scale_sizes_the_motion_by_its_innovations():
    # a slide: innovations drawn with the motion's covariance 40 times its nominal, the motion
    # dominating them, give back 40 on average (the moment match is unbiased before its floor
    # of 1, which such innovations all but never reach), and an innovation no larger than the
    # rest expects leaves the motion's covariance as it is
    rng = np.random.default_rng(7)
    A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    S_rest, S_motion = 1e-2 * (A @ A.T + np.eye(3)), B @ B.T + np.eye(3)
    y = rng.multivariate_normal(np.zeros(3), S_rest + 40.0 * S_motion, size=20000)
    scale = matched_scale(y, np.broadcast_to(S_rest, (y.shape[0], 3, 3)),
                          np.broadcast_to(S_motion, (y.shape[0], 3, 3)))
    assert abs(scale.mean() - 40.0) < 4.0 * scale.std() / np.sqrt(scale.size)
    assert matched_scale(np.zeros(3), S_rest, S_motion) == 1.0


def test_an_object_left_behind_by_its_modules_teaches_the_positions_nothing(sim):
    # from t = 4 s the object falls behind the motion its modules report, 0.2 m/s along x for
    # half a second (every module scrubs alike, so their fit alone cannot tell): the pose
    # samples flag the slide, whose intervals are left out of the positions for slip_hold
    run = sim(0)
    t, pose = run.log.t, run.log.pose.copy()
    lag = np.clip(t - 4.0, 0.0, 0.5) * 0.2  # [m]
    pose[:, 0] -= lag
    clean, lagged = SteeringEstimator(GEOMETRY, NOMINAL4, DRIVEN), SteeringEstimator(
        GEOMETRY, NOMINAL4, DRIVEN)
    replay(clean, run)
    log = CalibrationLog(t=t, encoders=run.log.encoders, pose=pose)
    replay(lagged, type(run)(log=log, true_positions=run.true_positions,
                             true_pose=run.true_pose, true_twist=run.true_twist))
    assert clean.slid_together == 0  # a log whose object follows its modules: no false alarm
    assert lagged.slid_together >= 1
    spans = [r for r in lagged.rejected_encoders if r.reason == NOT_FOLLOWED]
    assert {r.caster for r in spans} == {0, 1, 2, 3}
    assert all(3.9 <= r.start and r.end <= 4.5 + lagged.driven.slip_hold + 0.2 for r in spans)
    error = np.abs(lagged.positions - run.true_positions)
    assert np.all(error <= 4.5 * lagged.position_std)


def test_a_pose_outlier_that_starts_a_slide_is_still_gated(sim):
    # the sample that starts a slide may be an outlier: the pose gate judges it, and the pose
    # stays with the motion
    run = sim(0)
    pose = run.log.pose.copy()
    pose[1000, :2] += 0.3  # t = 10 s
    est = SteeringEstimator(GEOMETRY, NOMINAL4, DRIVEN)
    log = CalibrationLog(t=run.log.t, encoders=run.log.encoders, pose=pose)
    replay(est, type(run)(log=log, true_positions=run.true_positions, true_pose=run.true_pose,
                          true_twist=run.true_twist))
    assert est.slid_together == 1 and est.rejected == 1 and est.restarts == 0
    assert np.linalg.norm(est.pose[:2] - run.true_pose[-1, :2]) < 0.02


def test_a_log_with_missing_rows_keeps_the_filter_consistent(sim):
    run = sim(0)
    keep = np.ones(len(run.log.t), bool)
    keep[300:340] = False  # 0.4 s of rows lost
    log = CalibrationLog(t=run.log.t[keep], encoders=run.log.encoders[keep],
                         pose=run.log.pose[keep])
    est = SteeringEstimator(GEOMETRY, NOMINAL4, DRIVEN)
    steps = np.diff(log.t, prepend=log.t[0] - 0.01)
    for encoders, pose, dt in zip(log.encoders, log.pose, steps, strict=True):
        est.predict(encoders, dt)
        est.update(None if np.isnan(pose[0]) else pose)
    assert est.inconsistent >= 1
    assert np.all(np.linalg.eigvalsh(est.P) > 0)
    error = np.abs(est.positions - run.true_positions)
    assert np.all(error <= 4.5 * est.position_std)


@pytest.mark.parametrize("field, value", [("side_slip_std", -1.0), ("bias_time", 0.0),
                                          ("motion_scale", float("nan")), ("bias_std", True)])
def test_a_bad_model_names_its_field(field, value):
    with pytest.raises(ValueError, match=field):
        SteeringModel(**{field: value})
