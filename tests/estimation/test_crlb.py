"""The Cramer-Rao bound: consistent with the batch optimum's Monte-Carlo spread, shrinking with
excitation and log length, and unbounded without turning."""

import math

import numpy as np
import pytest
from scipy.stats import chi2

from estimation.base import NoiseModel
from estimation.batch import batch_estimate
from estimation.batch_model import log_intervals, twist_between
from estimation.crlb import crlb, crlb_for_run, position_information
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


def test_twist_form_and_run_form_agree():
    run = simulate_log(GEOMETRY, _true(0), duration=3.0, seed=0)
    dt, _, phis = log_intervals(run.log)
    twists = twist_between(run.true_pose[:-1], run.true_pose[1:], dt)
    bound = crlb(GEOMETRY, run.true_positions, twists, phis, dt, np.flatnonzero(run.log.has_pose))
    assert bound == pytest.approx(crlb_for_run(run, GEOMETRY), rel=1e-6)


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
    dt, _, phis = log_intervals(translation.log)
    rows = np.flatnonzero(translation.log.has_pose)
    none = position_information(GEOMETRY, translation.true_positions, translation.true_pose, phis,
                                dt, rows, include_prior=False)
    dt, _, phis = log_intervals(turning.log)
    some = position_information(GEOMETRY, turning.true_positions, turning.true_pose, phis, dt,
                                np.flatnonzero(turning.log.has_pose), include_prior=False)
    assert np.abs(none).max() < 1e-9 * np.abs(some).max()


@pytest.mark.slow
def test_batch_error_spread_matches_the_bound_over_seeds():
    seeds = range(8)
    ratios, std_ratio = [], []
    for seed in seeds:
        run = simulate_log(GEOMETRY, _true(seed), duration=10.0, seed=100 + seed)
        result = batch_estimate(run.log, GEOMETRY, NOMINAL)
        bound = np.diag(crlb_for_run(run, GEOMETRY))
        ratios.append((result.positions - run.true_positions).ravel() ** 2 / bound)
        std_ratio.append(result.position_std.ravel() / np.sqrt(bound))
    # The batch's own covariance is the bound evaluated at its estimate instead of the truth
    # (millimetres apart on a metre-sized layout, so the Jacobians differ by parts per thousand).
    assert np.array(std_ratio) == pytest.approx(1.0, abs=0.03)
    # err^2 / bound of one coordinate averaged over S seeds is chi2(S) / S for an efficient
    # estimator; the coordinates of one seed are strongly correlated (the common offset
    # dominates), so the average over coordinates gets no narrower than that. Two-sided 99.8 %
    # interval, widened by 2 for what the white-noise model leaves out: quantised (not white)
    # encoder noise and the q/2 bias of floored steering readings (about 0.5 mm next to the
    # ~1-2 mm bound).
    s = len(seeds)
    mean = np.mean(ratios)
    assert chi2.ppf(0.001, s) / s / 2 < mean < 2 * chi2.ppf(0.999, s) / s
