"""The paper's augmented Kalman filter (eqs. (3)-(13)) and the odometry derivatives it rests on."""

from __future__ import annotations

import numpy as np
import pytest

from estimation.base import NoiseModel
from estimation.kinematics import (
    CasterGeometry,
    integrate_pose,
    integrate_pose_jacobian,
    integrate_pose_step,
    stacked_inverse_jacobian,
    twist_from_joint_rates,
)
from estimation.paper import PaperEstimator

GEOMETRY = CasterGeometry()
# The paper's case needs casters whose centroid is off the reference point: a common scale
# (delta_a, delta_b) of a layout symmetric about it leaves the least-squares twist unchanged
# (eq. (1) inverted), so the paper's filter can hardly see delta there.
ASYMMETRIC = ((0.6, 0.4), (-0.3, 0.3), (0.4, -0.3))


def test_pose_step_matches_integrate_pose_and_its_jacobians_match_finite_differences():
    rng = np.random.default_rng(0)
    for _ in range(20):
        pose, twist, dt = rng.normal(size=3), rng.normal(size=3), 0.05
        pose_next, F, B = integrate_pose_step(pose, twist, dt)
        np.testing.assert_array_equal(pose_next, integrate_pose(pose, twist, dt))
        np.testing.assert_array_equal(np.stack(integrate_pose_jacobian(pose, twist, dt)), [F, B])
        eps = 1e-6
        for j, unit in enumerate(np.eye(3) * eps):
            dF = integrate_pose(pose + unit, twist, dt) - integrate_pose(pose - unit, twist, dt)
            dB = integrate_pose(pose, twist + unit, dt) - integrate_pose(pose, twist - unit, dt)
            np.testing.assert_allclose(F[:, j], dF / (2 * eps), atol=1e-8)
            np.testing.assert_allclose(B[:, j], dB / (2 * eps), atol=1e-8)


def test_odometry_twist_sensitivity_matches_finite_differences():
    # A = B dV/dp (eq. (13)) needs the derivative of the least-squares twist, residual included
    rng = np.random.default_rng(1)
    nominal = np.array([[0.5, 0.3], [-0.5, 0.3], [-0.5, -0.3], [0.5, -0.3]])
    est = PaperEstimator(GEOMETRY, nominal)
    phi, rates = rng.uniform(-3, 3, 4), rng.normal(size=(4, 3)) * 5
    p = nominal + rng.normal(size=(4, 2)) * 0.05
    G = stacked_inverse_jacobian(GEOMETRY, p, phi)
    twist = twist_from_joint_rates(GEOMETRY, p, phi, rates)
    residual = rates.ravel() - G @ twist
    analytic = est._twist_sensitivity(G, np.linalg.inv(G.T @ G), residual, twist[2])
    eps = 1e-6
    for j in range(8):
        dp = (np.eye(8)[j] * eps).reshape(4, 2)
        numeric = (
            twist_from_joint_rates(GEOMETRY, p + dp, phi, rates)
            - twist_from_joint_rates(GEOMETRY, p - dp, phi, rates)
        ) / (2 * eps)
        np.testing.assert_allclose(analytic[:, j], numeric, atol=1e-7)


def test_unknown_parameterisation_is_refused():
    with pytest.raises(ValueError, match="parameterisation"):
        PaperEstimator(GEOMETRY, ASYMMETRIC, parameterisation="scale")


@pytest.mark.parametrize("form", ["delta", "delta-per-caster"])
def test_delta_forms_refuse_a_zero_nominal_coordinate_naming_the_caster(form):
    with pytest.raises(ValueError, match=r"caster 2 has b\* = 0"):
        PaperEstimator(GEOMETRY, [[0.5, 0.3], [-0.5, 0.3], [0.2, 0.0]], parameterisation=form)


def test_delta_is_reported_where_the_nominal_coordinate_is_not_zero():
    est = PaperEstimator(GEOMETRY, [[0.5, 0.3], [0.0, -0.3]])
    delta = est.delta
    assert np.isnan(delta[1, 0])
    np.testing.assert_allclose(delta[[0, 0, 1], [0, 1, 1]], 1.0)


@pytest.mark.parametrize("log_delta", [True, False])
@pytest.mark.parametrize("form", ["delta", "delta-per-caster"])
def test_delta_forms_map_their_parameters_onto_positions(form, log_delta):
    est = PaperEstimator(GEOMETRY, ASYMMETRIC, parameterisation=form, log_delta=log_delta)
    scales = np.linspace(0.5, 0.9, est.dim_params)
    est.kf.x[3:] = np.log(scales) if log_delta else scales
    expected = scales[:2] if form == "delta" else scales.reshape(3, 2)
    np.testing.assert_allclose(est.delta, np.broadcast_to(expected, (3, 2)))
    np.testing.assert_allclose(est.positions, est.delta * np.array(ASYMMETRIC))


@pytest.mark.parametrize("log_delta", [True, False])
def test_position_covariance_is_the_state_covariance_carried_through_the_map(log_delta):
    # first order: positions(x + e) - positions(x) = D e, so Cov(positions) = D P D^T
    est = PaperEstimator(GEOMETRY, ASYMMETRIC, parameterisation="delta-per-caster",
                         log_delta=log_delta)
    rng = np.random.default_rng(3)
    est.kf.x[3:] += rng.normal(scale=0.2, size=est.dim_params)
    L = rng.normal(scale=0.1, size=(est.dim_params, est.dim_params))
    est.kf.P[3:, 3:] = L @ L.T
    base, eps = est.positions.ravel(), 1e-7
    D = np.empty((base.size, est.dim_params))
    for j in range(est.dim_params):
        est.kf.x[3 + j] += eps
        D[:, j] = (est.positions.ravel() - base) / eps
        est.kf.x[3 + j] -= eps
    np.testing.assert_allclose(est.position_covariance, D @ L @ L.T @ D.T, rtol=1e-5, atol=1e-12)


def test_the_papers_case_converges_to_its_delta_on_every_noise_draw(sim, replay_log):
    # Fig. 3 of the paper: true casters at (0.3 a*, 0.4 b*), filter started at delta = 1, with
    # the fictitious noise S (drift 1 mm/sqrt(s)) the paper adds "to ensure convergence". Bound
    # 0.01 on delta = 3-6 mm on these coordinates; measured worst 0.0055 over seeds 0-39.
    noise = NoiseModel(position_drift_std=1e-3)
    for seed in range(6):
        run = sim(seed, nominal=ASYMMETRIC, trajectory="paper", duration=30.0, scale=(0.3, 0.4))
        est = PaperEstimator(GEOMETRY, ASYMMETRIC, noise=noise, parameterisation="delta")
        replay_log(est, run)
        np.testing.assert_allclose(est.delta[0], (0.3, 0.4), atol=0.01, err_msg=f"seed {seed}")
        # the states are ln delta: the reported std is the delta method's, and covers the error
        assert np.all(np.abs(est.delta[0] - (0.3, 0.4)) <= 4 * est.position_std[0]
                      / np.abs(ASYMMETRIC[0]))


def test_linear_delta_states_are_the_papers_eq_7():
    # log_delta=False: the states are delta itself, started at 1 with the prior std given
    est = PaperEstimator(GEOMETRY, ASYMMETRIC, parameterisation="delta", log_delta=False,
                         delta_prior_std=0.5)
    np.testing.assert_array_equal(est.kf.x[3:], [1.0, 1.0])
    np.testing.assert_allclose(np.diag(est.kf.P)[3:], 0.25)
    logged = PaperEstimator(GEOMETRY, ASYMMETRIC, parameterisation="delta")
    np.testing.assert_array_equal(logged.kf.x[3:], [0.0, 0.0])
    np.testing.assert_allclose(logged.delta, 1.0)
