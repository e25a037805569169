"""The batch (offline maximum-likelihood) estimator on kinematic logs with known truth."""

import math
from dataclasses import replace

import numpy as np
import pytest

from estimation.base import NoiseModel
from estimation.batch import BatchEstimator, batch_estimate
from estimation.batch_model import (
    full_nuisance,
    interval_displacement,
    problem_from_log,
    whitened_system,
)
from estimation.factory import make_estimator
from estimation.kinematics import CasterGeometry, integrate_pose
from estimation.simulate import SensorSpec, displaced_positions, simulate_log

GEOMETRY = CasterGeometry()
NOMINAL = np.array([[0.5, 0.3], [-0.5, 0.3], [-0.5, -0.3], [0.5, -0.3]])
PLACEMENT_ERROR = 0.07  # [m]


def _run(seed, duration=10.0, trajectory="push-turning", sensors=None):
    true = displaced_positions(NOMINAL, PLACEMENT_ERROR, np.random.default_rng(seed))
    return simulate_log(GEOMETRY, true, duration=duration, trajectory=trajectory,
                        sensors=sensors, seed=seed)


@pytest.fixture(scope="module")
def clean_run():
    return _run(11)


@pytest.fixture(scope="module")
def clean_result(clean_run):
    return batch_estimate(clean_run.log, GEOMETRY, NOMINAL)


def _tolerance(result):
    """Per-coordinate error bound [m]: 4 standard deviations of the estimate (floored steering
    readings are centred, so no systematic error is left to allow for)."""
    return 4 * result.position_std


def test_interval_displacement_is_exact_for_a_constant_twist():
    rng = np.random.default_rng(0)
    pose = rng.normal(size=(50, 3))
    twist = rng.normal(size=(50, 3)) * [0.3, 0.3, 2.0]
    duration = rng.uniform(0.01, 0.5, size=50)
    end = pose
    for _ in range(10000):  # fine midpoint steps: relative error ~ (w dt)^2 / 24, < 1e-9 here
        end = integrate_pose(end, twist, duration / 10000)
    assert interval_displacement(pose, end) == pytest.approx(twist * duration[:, None], abs=1e-9)


def test_whitened_jacobians_match_finite_differences():
    run = _run(3, duration=1.0)
    problem = problem_from_log(run.log, GEOMETRY, NOMINAL)
    rng = np.random.default_rng(1)
    poses = run.true_pose[problem.rows] + rng.normal(scale=[0.01, 0.01, 0.05],
                                                     size=(problem.n_boundaries, 3))
    nuisance = full_nuisance(problem, poses)
    nuisance[:, 3:] = rng.normal(size=nuisance[:, 3:].shape)  # boundary readings' errors
    positions = run.true_positions
    system = whitened_system(problem, positions, nuisance)
    jn = system.jn.toarray()
    step = 1e-7
    for column in rng.choice(nuisance.size, size=40, replace=False):
        # the residuals are linear in the readings' errors: a large step is exact and keeps
        # rounding (residuals ~1e4 here) out of the difference
        h = step if column % problem.block < 3 else 1e-2
        moved = nuisance.ravel().copy()
        moved[column] += h
        numeric = (whitened_system(problem, positions, moved.reshape(nuisance.shape)).residual
                   - system.residual) / h
        # Forward differences: error ~ step * curvature, far below 1e-5 of the column's scale.
        assert np.abs(numeric - jn[:, column]).max() <= 1e-5 * np.abs(jn[:, column]).max()
    for column in range(positions.size):
        moved = positions.ravel().copy()
        moved[column] += step
        numeric = (whitened_system(problem, moved.reshape(-1, 2), nuisance).residual
                   - system.residual) / step
        scale = np.abs(system.jp[:, column]).max()
        assert np.abs(numeric - system.jp[:, column]).max() <= 1e-5 * scale


def test_batch_finds_displaced_casters_within_its_uncertainty(clean_run, clean_result):
    error = clean_result.positions - clean_run.true_positions
    assert np.all(np.abs(error) <= _tolerance(clean_result))
    # Far better than the nominal guess (casters were misplaced by up to 7 cm).
    assert np.abs(error).max() < 0.1 * np.abs(NOMINAL - clean_run.true_positions).max()
    assert clean_result.rejected_rows.size == 0


def test_residuals_have_the_scale_of_the_noise_model(clean_run, clean_result):
    # Pose noise is simulated exactly as modelled: whitened residuals have unit RMS, up to the
    # ~sqrt(1/(3M)) sampling spread (M ~ 100 samples) and the few degrees of freedom fitted.
    assert clean_result.pose_rms == pytest.approx(1.0, abs=0.15)
    # Encoder residuals: the poses absorb 3 of the 3N values of each interval, so
    # sqrt(1 - 1/N) when the model's noise is the simulator's (quantisation only: no slip),
    # within 4 x 1/sqrt(2 x 1200 values) ~ 0.08; the default slip allowance exceeds the
    # simulated noise, so less.
    exact = batch_estimate(clean_run.log, GEOMETRY, NOMINAL, NoiseModel(wheel_rate_std=0.0))
    expected = math.sqrt(1 - 1 / NOMINAL.shape[0])
    assert exact.encoder_rms == pytest.approx(expected, abs=0.08)
    assert 0.3 < clean_result.encoder_rms < expected


def test_floored_and_centred_steering_readings_give_the_same_answer(clean_run, clean_result):
    """A floored steering reading is centred with NoiseModel.steering_offset: the same log read
    by encoders that round gives the same positions, and forgetting the offset does not."""
    log = clean_run.log
    q = 2 * math.pi / NoiseModel().counts_per_rev
    rounded = log.encoders.copy()
    rounded[:, 2::3] += q / 2
    centred = batch_estimate(replace(log, encoders=rounded), GEOMETRY, NOMINAL,
                             NoiseModel(encoder_reading="round"))
    assert centred.positions == pytest.approx(clean_result.positions, abs=1e-9)
    ignored = batch_estimate(log, GEOMETRY, NOMINAL, NoiseModel(encoder_reading="round"))
    # q/2 = 0.77 mrad turns every pivot velocity: ~ q/2 x 0.6 m ~ 0.45 mm on the casters
    shift = np.abs(ignored.positions - clean_result.positions).max()
    assert 0.5 * q / 2 * 0.5 < shift < 2 * q / 2 * 0.8


def test_covariance_is_symmetric_positive_definite(clean_result):
    state = clean_result.state_covariance
    assert np.allclose(state, state.T)
    assert np.linalg.eigvalsh(state).min() > 0
    assert np.allclose(state[3:, 3:], clean_result.covariance)
    assert np.allclose(np.sqrt(np.diag(clean_result.covariance)), clean_result.position_std.ravel())


def test_outliers_are_rejected_and_missing_poses_tolerated():
    sensors = SensorSpec(outlier_probability=0.05, dropout_probability=0.3)
    run = _run(5, sensors=sensors)
    assert run.outliers.size > 0
    result = batch_estimate(run.log, GEOMETRY, NOMINAL)
    # Outliers are >= 0.15 m (30 sigma) off: every one is caught; a good sample exceeds the
    # 0.9999 gate with probability 1e-4 each, so at most a stray one in ~70 samples.
    assert set(run.outliers) <= set(result.rejected_rows)
    assert len(set(result.rejected_rows) - set(run.outliers)) <= 1
    assert np.all(np.abs(result.positions - run.true_positions) <= _tolerance(result))


def test_pure_translation_is_reported_unobservable():
    run = _run(2, duration=5.0, trajectory="translation")
    result = batch_estimate(run.log, GEOMETRY, NOMINAL)
    prior = NoiseModel().position_prior_std
    # No turning, no information: the estimate stays at the prior with the prior's spread.
    assert np.all(result.position_std > 0.99 * prior)
    assert np.abs(result.positions - NOMINAL).max() < 0.01 * prior


def test_estimator_interface_solves_lazily_and_matches_batch_estimate(clean_run, clean_result):
    log = clean_run.log
    est = make_estimator("batch", GEOMETRY, NOMINAL)
    assert isinstance(est, BatchEstimator)
    assert np.array_equal(est.positions, NOMINAL)
    assert np.all(est.position_std == NoiseModel().position_prior_std)
    for k in range(log.t.size):
        est.predict(log.encoders[k], float(log.t[k] - log.t[k - 1]) if k else 0.01)
        used = est.update(log.pose[k] if log.has_pose[k] else None)
        assert used == bool(log.has_pose[k])
    assert est.positions == pytest.approx(clean_result.positions, abs=1e-9)
    assert est.position_covariance == pytest.approx(clean_result.covariance, rel=1e-6)
    assert est.result is est.result  # cached until new data arrives
    assert est.x.shape == (3 + NOMINAL.size,)
    assert est.P.shape == (3 + NOMINAL.size, 3 + NOMINAL.size)
    assert est.pose == pytest.approx(clean_run.true_pose[-1], abs=0.01)
    # the mean twist of the last interval (0.1 s) as the object comes to rest
    assert est.twist == pytest.approx(clean_run.true_twist[-1], abs=0.01)
    before = est.result
    est.predict(log.encoders[-1], 0.01)
    assert est.result is not before


def test_known_initial_pose_anchors_a_log_without_sensor_rows(clean_run):
    log = clean_run.log
    blind = replace(log, pose=np.full_like(log.pose, np.nan))
    start = clean_run.true_pose[0]
    result = batch_estimate(blind, GEOMETRY, NOMINAL, initial_pose=start)
    # The only pose information is the known start, which the optimum then reproduces exactly.
    assert result.initial_pose == pytest.approx(start, abs=1e-9)


def test_bad_input_is_a_clear_value_error(clean_run):
    log = clean_run.log
    with pytest.raises(ValueError, match="no sensor rows"):
        batch_estimate(replace(log, pose=np.full_like(log.pose, np.nan)), GEOMETRY, NOMINAL)
    with pytest.raises(ValueError, match="log has 4 casters but nominal has 3"):
        batch_estimate(log, GEOMETRY, NOMINAL[:3])
    t = log.t.copy()
    t[7] = t[6]
    with pytest.raises(ValueError, match="row 7: t must increase"):
        batch_estimate(replace(log, t=t), GEOMETRY, NOMINAL)
    encoders = log.encoders.copy()
    encoders[3, 5] = np.nan
    with pytest.raises(ValueError, match="row 3: encoder column 5 is not finite"):
        batch_estimate(replace(log, encoders=encoders), GEOMETRY, NOMINAL)
    est = BatchEstimator(GEOMETRY, NOMINAL)
    with pytest.raises(ValueError, match="before the first predict"):
        est.update(np.zeros(3))
    est.predict(log.encoders[0], 0.01)
    with pytest.raises(ValueError, match="dt must be positive"):
        est.predict(log.encoders[1], 0.0)
    with pytest.raises(ValueError, match="encoders must have shape"):
        est.predict(log.encoders[1][:-1], 0.01)


def test_the_solution_is_a_stationary_point_of_the_projected_cost(clean_run, clean_result):
    from estimation.batch import _interpolated_poses, _Solver

    problem = problem_from_log(clean_run.log, GEOMETRY, NOMINAL)
    solver = _Solver(problem.leaving_out(problem.used), _interpolated_poses(clean_run.log.t,
                                                                            problem))
    keep = np.ones(problem.pose_index.size, bool)
    p = clean_result.positions.ravel()
    residual, jac = solver.residual(p, keep), solver.jacobian(p, keep)
    # the gradient J^T e, in units of the positions' information: a step of 1e-6 std at most
    step = np.linalg.solve(jac.T @ jac, jac.T @ residual)
    assert np.all(np.abs(step) <= 1e-6 * clean_result.position_std.ravel())


def test_a_faulty_wheel_is_left_out_and_reported():
    from estimation.faults import inject_fault

    run = _run(5, duration=10.0)
    log = inject_fault(run.log, "frozen", caster=3, start=4.0, duration=2.0)
    result = batch_estimate(log, GEOMETRY, NOMINAL)
    assert result.left_out[:, :3].sum() == 0 and result.left_out[:, 3].sum() >= 19
    assert np.all(np.abs(result.positions - run.true_positions) <= _tolerance(result))
    assert result.rejected_rows.size == 0  # the pose samples are not blamed
    est = BatchEstimator(GEOMETRY, NOMINAL)
    for k in range(log.t.size):
        est.predict(log.encoders[k], float(log.t[k] - log.t[k - 1]) if k else 0.0)
        est.update(log.pose[k] if log.has_pose[k] else None)
    assert est.positions.tolist() == result.positions.tolist()
    spans = est.rejected_encoders
    assert {r.caster for r in spans} == {3} and spans[0].start <= 4.0 <= spans[0].end
