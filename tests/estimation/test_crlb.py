"""The Cramer-Rao bound: consistent with the batch optimum's Monte-Carlo spread, shrinking with
excitation and log length, and unbounded without turning."""

import functools
import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from estimation.base import DrivenWheels, NoiseModel
from estimation.batch import batch_estimate
from estimation.batch_model import interval_displacement
from estimation.crlb import (
    crlb,
    crlb_for_run,
    efficient_errors,
    episode_bound,
    position_information,
)
from estimation.kinematics import CasterGeometry
from estimation.simulate import displaced_positions, simulate_log

GEOMETRY = CasterGeometry()
NOMINAL = np.array([[0.5, 0.3], [-0.5, 0.3], [-0.5, -0.3], [0.5, -0.3]])
PLACEMENT_ERROR = 0.07  # [m]


def _turning(amplitude):
    """Forward at 0.2 m/s with a sinusoidal yaw rate of the given amplitude [rad/s], period 5 s."""
    def profile(t):
        return np.array([0.2, 0.0, amplitude * math.sin(2 * math.pi * t / 5.0)])
    return profile


def _true(seed):
    return displaced_positions(NOMINAL, PLACEMENT_ERROR, np.random.default_rng(seed))


def _information(run, **options):
    log = run.log
    return position_information(GEOMETRY, run.true_positions, run.true_pose, log.encoders, log.t,
                                np.flatnonzero(log.has_pose), **options)


def test_twist_form_and_run_form_agree():
    run = simulate_log(GEOMETRY, _true(0), duration=3.0, seed=0)
    dt = np.diff(run.log.t)
    # per-sample twists that carry the true poses along (to ~1e-7 m: midpoint vs exact arc)
    twists = interval_displacement(run.true_pose[:-1], run.true_pose[1:]) / dt[:, None]
    bound = crlb(GEOMETRY, run.true_positions, twists, run.log.encoders, dt,
                 np.flatnonzero(run.log.has_pose))
    assert bound == pytest.approx(crlb_for_run(run, GEOMETRY), rel=1e-4)


def test_bound_shrinks_with_more_turning_and_a_longer_log():
    gentle = crlb_for_run(simulate_log(GEOMETRY, _true(1), duration=10.0,
                                       trajectory=_turning(0.2), seed=1), GEOMETRY)
    brisk = crlb_for_run(simulate_log(GEOMETRY, _true(1), duration=10.0,
                                      trajectory=_turning(0.6), seed=1), GEOMETRY)
    assert np.all(np.diag(brisk) < np.diag(gentle))
    longer = crlb_for_run(simulate_log(GEOMETRY, _true(1), duration=20.0,
                                       trajectory=_turning(0.2), seed=1), GEOMETRY)
    # The 20 s log holds the 10 s log plus more data: its bound is smaller in the matrix sense.
    assert np.linalg.eigvalsh(gentle - longer).min() > -1e-12 * np.abs(gentle).max()
    assert np.all(np.diag(longer) < 0.8 * np.diag(gentle))


def test_pure_translation_carries_no_information():
    translation = simulate_log(GEOMETRY, _true(2), duration=5.0, trajectory="translation", seed=2)
    turning = simulate_log(GEOMETRY, _true(2), duration=5.0, seed=2)
    prior = NoiseModel().position_prior_std
    bound = crlb_for_run(translation, GEOMETRY)
    # Only the prior is left: the bound is the prior's variance (0.1 m std, "unobservable").
    assert np.sqrt(np.diag(bound)) == pytest.approx(np.full(NOMINAL.size, prior), rel=1e-6)
    with pytest.raises(ValueError, match="unobservable"):
        crlb_for_run(translation, GEOMETRY, include_prior=False)
    none = _information(translation, include_prior=False)
    some = _information(turning, include_prior=False)
    assert np.abs(none).max() < 1e-9 * np.abs(some).max()


def test_an_episode_bound_is_the_prior_without_turning_and_sharper_if_wheels_roll():
    """Driven wheels (each rate within a slip allowance) tell less than rolling ones, so the
    model's bound is the larger; none of the three goes beyond the prior, which a translation
    keeps (the positions show only through the turn)."""
    driven = NoiseModel(wheel_rate_std=2.0, position_prior_std=0.03, driven=DrivenWheels())
    prior = math.sqrt(2.0) * driven.position_prior_std  # [m] a caster's two coordinates

    def bound(run):
        log = run.log
        return episode_bound(GEOMETRY, run.true_positions, run.true_pose, log.encoders, log.t,
                             np.flatnonzero(log.has_pose), driven)

    model, rolling, steering, covariance = bound(
        simulate_log(GEOMETRY, _true(3), duration=5.0, seed=3))
    assert rolling < model < prior and steering < prior
    assert steering == pytest.approx(math.sqrt(np.diag(covariance).reshape(-1, 2).sum(1).max()))
    assert rolling == pytest.approx(
        math.sqrt(np.diag(crlb_for_run(simulate_log(GEOMETRY, _true(3), duration=5.0, seed=3),
                                       GEOMETRY, replace(driven, wheel_rate_std=0.02)))
                  .reshape(-1, 2).sum(axis=1).max()), rel=1e-9)
    still = bound(simulate_log(GEOMETRY, _true(3), duration=5.0, trajectory="translation", seed=3))
    assert still[:3] == pytest.approx([prior, prior, prior], rel=1e-6)


def test_shared_readings_sharpen_the_relative_layout():
    """Consecutive intervals share a reading (negatively correlated errors), so a sum of
    intervals is as precise as its two end readings: treating the intervals as independent (a
    filter fusing one at a time) overstates the slowly varying encoder noise, which is what the
    casters' layout relative to each other depends on. The common offset comes from the pose
    sensor and barely changes."""
    run = simulate_log(GEOMETRY, _true(3), duration=10.0, seed=3)
    exact = crlb_for_run(run, GEOMETRY)
    independent = crlb_for_run(run, GEOMETRY, shared_readings=False)
    n = NOMINAL.shape[0]
    relative = np.kron(np.eye(n) - np.ones((n, n)) / n, np.eye(2))  # removes the common offset
    std_exact = np.sqrt(np.diag(relative @ exact @ relative))
    std_independent = np.sqrt(np.diag(relative @ independent @ relative))
    assert np.all(std_exact < 0.8 * std_independent)
    assert np.sqrt(np.diag(exact)) == pytest.approx(np.sqrt(np.diag(independent)), rel=0.1)


@functools.cache
def _spread_run(seed: int):
    """The spread test's log of ``seed``, made once for both noise settings (its arrays are
    copied, never changed, by :func:`_with_slip`)."""
    return simulate_log(GEOMETRY, _true(seed), duration=10.0, seed=100 + seed)


def _with_slip(run, std, seed):
    """The log read by wheels slipping as the noise model allows: white rate noise of ``std``
    [rad/s] on every wheel at every sample."""
    log = run.log
    rng = np.random.default_rng(seed)
    dt = np.diff(log.t)
    encoders = log.encoders.copy()
    wheels = [c for c in range(encoders.shape[1]) if c % 3 != 2]
    encoders[1:, wheels] += np.cumsum(rng.normal(size=(dt.size, len(wheels))) * std
                                      * dt[:, None], axis=0)
    return replace(run, log=replace(log, encoders=encoders))


@pytest.mark.parametrize("slip", [0.0, NoiseModel().wheel_rate_std])
def test_batch_error_spread_matches_the_bound_over_seeds(slip):
    """Logs whose noise is the model's (quantised encoders, plus slip when the model allows it):
    the batch optimum is efficient, so its errors over seeds follow the bound."""
    noise = NoiseModel(wheel_rate_std=slip)
    seeds = range(16)
    n = NOMINAL.shape[0]
    relative = np.kron(np.eye(n) - np.ones((n, n)) / n, np.eye(2))
    ratios, relative_ratios, std_ratio = [], [], []
    for seed in seeds:
        run = _with_slip(_spread_run(seed), slip, 500 + seed)
        result = batch_estimate(run.log, GEOMETRY, NOMINAL, noise)
        bound = crlb_for_run(run, GEOMETRY, noise)
        error = (result.positions - run.true_positions).ravel()
        ratios.append(error**2 / np.diag(bound))
        relative_ratios.append((relative @ error) ** 2 / np.diag(relative @ bound @ relative))
        std_ratio.append(result.position_std.ravel() / np.sqrt(np.diag(bound)))
    # The batch's own covariance is the bound evaluated at its estimate instead of the truth
    # (millimetres apart on a metre-sized layout, so the Jacobians differ by parts per thousand).
    assert np.array(std_ratio) == pytest.approx(1.0, abs=0.03)
    # err^2 / bound of one coordinate averaged over S seeds is chi2(S) / S for an efficient
    # estimator; the coordinates of one seed are correlated, and an average of correlated
    # chi2(1) / 1 variables spreads no wider than one of them: the two-sided 99.8 % interval of
    # chi2(S) / S holds for the average over coordinates too. Checked for the positions (mostly
    # their common offset, which the pose sensor fixes) and for the layout relative to each other
    # (which the encoders fix, through the interval model).
    s = len(seeds)
    for values in (ratios, relative_ratios):
        assert chi2.ppf(0.001, s) / s < np.mean(values) < chi2.ppf(0.999, s) / s


def test_an_efficient_estimators_largest_caster_error_follows_the_bounds_covariance():
    """Draws of the largest caster error of an estimator attaining the bound: for one caster
    with a 2 x 2 covariance ``s^2 I`` the error norm is Rayleigh (median ``s sqrt(2 ln 2)``);
    the largest of four such casters has ``(1 - exp(-x^2 / 2 s^2))^4 = 1/2`` at its median;
    a direction the data pinned draws no error."""
    rng = np.random.default_rng(0)
    s = 0.01
    one = efficient_errors(np.eye(2)[None] * s**2, 20000, rng)
    assert one.shape == (20000, 1)
    assert np.median(one) == pytest.approx(s * math.sqrt(2 * math.log(2)), rel=0.02)
    four = efficient_errors(np.stack([np.eye(8) * s**2] * 3), 20000, rng)
    assert four.shape == (20000, 3)
    median = s * math.sqrt(-2 * math.log(1 - 0.5**0.25))
    assert np.median(four, axis=0) == pytest.approx([median] * 3, rel=0.02)
    pinned = np.diag([s**2, 0.0, 0.0, 0.0])  # caster 0 free along x only
    x = efficient_errors(pinned[None], 20000, rng)[:, 0]
    assert np.percentile(x, 50) == pytest.approx(s * 0.6745, rel=0.03)  # |N(0, s^2)|
