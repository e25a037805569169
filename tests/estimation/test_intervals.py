"""The interval measurement model: where a log is cut, and the noise of each interval."""

import math

import numpy as np
import pytest

from estimation.base import NoiseModel
from estimation.intervals import (
    FUSION_INTERVAL,
    interval_boundaries,
    interval_covariance,
    interval_from_samples,
    interval_measurement,
    log_interval_noise,
    log_measurements,
)
from estimation.kinematics import CasterGeometry, encoder_rates, module_increments
from estimation.simulate import displaced_positions, simulate_log

GEOMETRY = CasterGeometry()
NOMINAL = np.array([[0.5, 0.3], [-0.5, 0.3], [-0.5, -0.3], [0.5, -0.3]])


@pytest.fixture(scope="module")
def run():
    true = displaced_positions(NOMINAL, 0.07, np.random.default_rng(4))
    return simulate_log(GEOMETRY, true, duration=20.0, seed=4)


def test_boundaries_cut_at_every_pose_row_and_at_least_every_fusion_interval():
    t = np.arange(301) * 0.01
    has_pose = np.zeros(t.size, bool)
    has_pose[[0, 10, 20, 23, 90, 200]] = True  # a late sample at 23, then a long dropout
    rows = interval_boundaries(t, has_pose)
    assert rows[0] == 0 and rows[-1] == t.size - 1
    assert set(np.flatnonzero(has_pose)) <= set(rows)
    # no interval longer than 0.1 s (10 samples), and a cut is only where one is due
    assert np.diff(rows).max() == 10
    assert list(rows[:6]) == [0, 10, 20, 23, 33, 43]
    only_poses = interval_boundaries(t, has_pose, fusion_interval=math.inf)
    assert list(only_poses) == [0, 10, 20, 23, 90, 200, 300]
    with pytest.raises(ValueError, match="fusion_interval must be positive"):
        interval_boundaries(t, has_pose, fusion_interval=0.0)
    with pytest.raises(ValueError, match="t and has_pose"):
        interval_boundaries(t, has_pose[:-1])


def test_a_regular_log_is_cut_at_its_pose_rows(run):
    rows = interval_boundaries(run.log.t, run.log.has_pose)
    # 100 Hz encoders, 10 Hz pose sensor: the intervals are the sensor periods.
    assert np.array_equal(rows, np.flatnonzero(run.log.has_pose))
    assert FUSION_INTERVAL == pytest.approx(0.1)


def test_measurement_matches_the_rigid_body_model_within_its_noise(run):
    """Floored simulated encoders against the model at the truth: whitened residuals of unit RMS
    when the model's noise is the simulator's (quantisation only, no slip)."""
    noise = NoiseModel(wheel_rate_std=0.0)
    log = run.log
    rows = interval_boundaries(log.t, log.has_pose)
    z = log_measurements(GEOMETRY, log.encoders, rows, noise.steering_offset)
    # U: the true object-frame twist integrated (trapezoid at 100 Hz, error ~1e-9 m)
    twist = run.true_twist
    steps = 0.5 * (twist[:-1] + twist[1:]) * np.diff(log.t)[:, None]
    total = np.vstack([np.zeros(3), np.cumsum(steps, axis=0)])
    u = total[rows[1:]] - total[rows[:-1]]
    p = run.true_positions
    h = np.stack([u[:, None, 0] - u[:, None, 2] * p[:, 1], u[:, None, 1] + u[:, None, 2] * p[:, 0],
                  np.broadcast_to(u[:, None, 2], (u.shape[0], p.shape[0]))], -1)
    cov = log_interval_noise(GEOMETRY, log.encoders, np.diff(log.t), rows, noise).covariance
    lower = np.linalg.cholesky(cov)
    white = np.linalg.solve(lower, (z - h)[..., None])[..., 0]
    # 200 intervals x 4 modules: the three values of one module share its readings, so about
    # 800 independent ones; their RMS is 1 within 1/sqrt(2 x 800) = 2.5 % (1 sigma). 4 sigma.
    assert np.sqrt(np.mean(white**2)) == pytest.approx(1.0, abs=0.1)
    # without centring the floored steering readings the residuals grow: q/2 turns every
    # displacement (a bias the model does not have)
    biased = log_measurements(GEOMETRY, log.encoders, rows, 0.0)
    white_biased = np.linalg.solve(lower, (biased - h)[..., None])[..., 0]
    assert np.mean(white_biased**2) > 1.2 * np.mean(white**2)
    # Consecutive intervals share a reading: their whitened errors are correlated by about -1/2
    # (the shared reading is half of each one's quantisation). Empirical lag-one correlation
    # over the log within 0.15 of the model's (4 sigma of an estimate from 800 pairs).
    model = log_interval_noise(GEOMETRY, log.encoders, np.diff(log.t), rows, noise)
    cross = model[:-1].cross(model[1:])  # the pairs (l, l + 1)
    cross = np.linalg.solve(lower[:-1], np.swapaxes(
        np.linalg.solve(lower[1:], np.swapaxes(cross, -1, -2)), -1, -2))
    predicted = np.diagonal(cross.mean(axis=(0, 1)))
    empirical = np.einsum("lni,lni->i", white[:-1], white[1:]) / white[1:, :, 0].size
    assert predicted.max() < -0.4
    assert empirical == pytest.approx(predicted, abs=0.15)


def test_covariance_propagates_reading_errors_as_modelled(run):
    """Monte Carlo of the model's own assumptions on two consecutive intervals: independent
    errors uniform over a count on every reading, one error for a run of equal steering readings,
    white rate slip on the wheels. The empirical covariance of each interval's error and the cross
    covariance of the two match the propagation."""
    noise = NoiseModel(encoder_reading="round")  # errors drawn centred: no offset to apply
    rng = np.random.default_rng(0)
    truth = run.log.encoders[400:421]  # 0.2 s of readings, taken as the exact joint angles
    q = 2 * math.pi / noise.counts_per_rev
    draws = 4000
    errors = rng.uniform(-q / 2, q / 2, size=(draws,) + truth.shape)
    for column in range(2, truth.shape[1], 3):
        run_id = np.concatenate([[0], np.cumsum(np.diff(truth[:, column]) != 0)])
        errors[:, :, column] = errors[:, run_id, column]
    wheels = np.ones(truth.shape[1], bool)
    wheels[2::3] = False
    slip = rng.normal(size=(draws, 20, wheels.sum())) * noise.wheel_rate_std * 0.01
    errors[:, 1:, wheels] += np.cumsum(slip, axis=1)
    parts = (slice(0, 11), slice(10, 21))  # reading 10 ends the first and starts the second
    exact = [module_increments(GEOMETRY, truth[part]) for part in parts]
    model = [interval_covariance(GEOMETRY, truth[part], 0.01, noise) for part in parts]
    lower = [np.linalg.cholesky(m.covariance) for m in model]
    white = []
    for j, part in enumerate(parts):
        err = np.array([module_increments(GEOMETRY, truth[part] + e[part]) for e in errors])
        white.append(np.linalg.solve(lower[j], (err - exact[j])[..., None])[..., 0])
        empirical = np.einsum("dni,dnk->nik", white[j], white[j]) / draws
        # a whitened covariance estimated from D draws: entries within 5 / sqrt(D) of I
        assert np.abs(empirical - np.eye(3)).max() < 5 / math.sqrt(draws)
    cross = np.linalg.solve(lower[0], np.linalg.solve(lower[1], np.swapaxes(
        model[0].cross(model[1]), -1, -2)).swapaxes(-1, -2))
    empirical_cross = np.einsum("dni,dnk->nik", white[0], white[1]) / draws
    assert np.abs(empirical_cross - cross).max() < 5 / math.sqrt(draws)


def test_quantisation_barely_grows_with_interval_length_but_slip_does(run):
    readings = run.log.encoders[300:401]
    quantised = NoiseModel(wheel_rate_std=0.0)

    def std(samples, noise):
        cov = interval_covariance(GEOMETRY, readings[:samples + 1], 0.01, noise).covariance
        return np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1))

    one = std(1, quantised)
    # Intermediate readings telescope: only the link-angle errors of the intermediate readings
    # remain, each turning one sample's ~2 mm displacement by ~0.4 mrad (~1 um against ~11 um
    # for the end readings; more for a run of readings in one count, which share one error). A
    # 0.1 s interval is within 20 % of one increment (white rate noise would give sqrt(10) =
    # 3.2x).
    assert np.all(std(10, quantised) < 1.2 * one)
    # Over 1 s, at most the whole path turned by one reading's error adds to one increment's
    # variance (the link never leaving its count); white rate noise would multiply it by 100.
    path = sum(np.linalg.norm(module_increments(GEOMETRY, readings[k:k + 2])[:, :2], axis=1)
               for k in range(100))  # [m] per module
    added = std(100, quantised)[:, :2] ** 2 - one[:, :2] ** 2
    assert np.all(added.sum(axis=1) <= quantised.encoder_angle_std**2 * path**2)
    slipping = NoiseModel(counts_per_rev=2**30)  # slip only, quantisation negligible
    # white rate noise: the variance grows in proportion to the length (10x), up to the link
    # turning the pivot-displacement axes over the second
    ratio = np.sum(std(100, slipping) ** 2, axis=1) / np.sum(std(10, slipping) ** 2, axis=1)
    assert ratio == pytest.approx(10.0, rel=0.05)


def test_measurement_is_module_increments_with_centred_steering(run):
    readings = run.log.encoders[:11]
    noise = NoiseModel()
    z, model = interval_measurement(GEOMETRY, readings, 0.01, noise)
    assert np.array_equal(z, module_increments(GEOMETRY, readings, noise.steering_offset))
    assert model.covariance.shape == (NOMINAL.shape[0], 3, 3)
    assert np.linalg.eigvalsh(model.covariance).min() > 0
    with pytest.raises(ValueError, match="readings must have shape"):
        interval_covariance(GEOMETRY, readings[:1], 0.01)
    with pytest.raises(ValueError, match="dt must have shape"):
        interval_covariance(GEOMETRY, readings, np.full(3, 0.01))


def test_interval_from_samples_is_interval_measurement(run):
    """An online filter's stored samples give the very numbers of the readings."""
    readings, noise, n = run.log.encoders[20:27], NoiseModel(), NOMINAL.shape[0]
    dt = np.diff(run.log.t[20:27])
    z, model = interval_measurement(GEOMETRY, readings, dt, noise)
    increments, phi = encoder_rates(readings[:-1], readings[1:], 1.0, noise.steering_offset)
    z_s, model_s = interval_from_samples(GEOMETRY, increments.reshape(-1, 3 * n),
                                         phi.reshape(-1, n), dt, readings[:, 2::3], noise)
    assert np.array_equal(z_s, z)
    for got, want in ((model_s.independent, model.independent), (model_s.first, model.first),
                      (model_s.last, model.last)):
        assert np.array_equal(got, want)


def test_one_interval_noise_is_that_of_the_same_interval_in_a_log(run):
    """The online filter's one-interval noise (a float fast path for the runs of steering
    readings) is the log's (vectorised): equal up to the rounding of the slip sums, which the
    log accumulates from its start (1e-12 of the slip part)."""
    log, noise = run.log, NoiseModel()
    rows = np.arange(0, 301, 7)  # 7 samples an interval, runs of equal steering counts inside
    dt = np.diff(log.t)
    whole = log_interval_noise(GEOMETRY, log.encoders, dt, rows, noise)
    for l, (a, b) in enumerate(zip(rows[:-1], rows[1:], strict=True)):
        one = interval_covariance(GEOMETRY, log.encoders[a:b + 1], dt[a:b], noise)
        np.testing.assert_allclose(one.independent, whole.independent[l], rtol=1e-12,
                                   atol=1e-12 * np.abs(whole.independent[l]).max())
        assert np.array_equal(one.first, whole.first[l])
        assert np.array_equal(one.last, whole.last[l])
