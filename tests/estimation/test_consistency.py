"""NEES / NIS and their chi-square tests on synthetic Gaussian errors with known covariance."""

import numpy as np
import pytest
from scipy.stats import chi2

from estimation.consistency import (
    average_interval,
    monte_carlo_nees,
    monte_carlo_nis,
    nees,
    nis,
)


def _random_covariance(rng, n):
    a = rng.normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


def _draws(rng, cov, runs):
    return rng.multivariate_normal(np.zeros(cov.shape[0]), cov, size=runs)


def test_nees_of_gaussian_errors_is_chi_square():
    rng = np.random.default_rng(1)
    n, runs = 5, 4000
    cov = _random_covariance(rng, n)
    values = nees(_draws(rng, cov, runs), cov)
    assert values.shape == (runs,)
    # mean of chi2(n) is n with standard error sqrt(2 n / runs) ~ 0.05; allow 4 of them.
    assert abs(values.mean() - n) < 4 * np.sqrt(2 * n / runs)
    # The 95 % quantile of the sample matches chi2's within sampling error (binomial, 4 sigma).
    frac = np.mean(values > chi2.ppf(0.95, n))
    assert abs(frac - 0.05) < 4 * np.sqrt(0.05 * 0.95 / runs)


def test_nees_single_vector_matches_the_formula_and_per_run_covariances_broadcast():
    rng = np.random.default_rng(2)
    cov = _random_covariance(rng, 3)
    e = rng.normal(size=3)
    assert isinstance(nees(e, cov), float)
    assert nees(e, cov) == pytest.approx(e @ np.linalg.inv(cov) @ e, rel=1e-12)
    covs = np.stack([cov, 2 * cov])
    both = nees(np.stack([e, e]), covs)
    assert both == pytest.approx([nees(e, cov), nees(e, cov) / 2], rel=1e-12)


def test_nis_is_the_innovation_form():
    s = np.diag([4.0, 9.0])
    assert nis(np.array([2.0, 3.0]), s) == pytest.approx(2.0)


def test_average_interval_contains_the_average_of_a_consistent_filter_at_its_confidence():
    rng = np.random.default_rng(3)
    n, runs, trials, confidence = 3, 20, 400, 0.95
    cov = _random_covariance(rng, n)
    low, high = average_interval(n, runs, confidence)
    assert low < n < high
    hits = sum(low <= nees(_draws(rng, cov, runs), cov).mean() <= high for _ in range(trials))
    # Coverage is the confidence up to binomial sampling error (4 sigma).
    assert abs(hits / trials - confidence) < 4 * np.sqrt(confidence * (1 - confidence) / trials)


def test_monte_carlo_nees_flags_overconfident_and_pessimistic_covariances():
    rng = np.random.default_rng(4)
    n, runs = 4, 50
    cov = _random_covariance(rng, n)
    errors = _draws(rng, cov, runs)
    assert monte_carlo_nees(errors, cov).verdict == "consistent"
    # Claiming half the true covariance doubles the expected NEES (8 vs the interval ~[3.5, 4.6]).
    assert monte_carlo_nees(errors, 0.5 * cov).verdict == "overconfident"
    assert monte_carlo_nees(errors, 2.0 * cov).verdict == "pessimistic"
    test = monte_carlo_nis(errors, cov, confidence=0.99)
    assert (test.dof, test.runs, test.confidence) == (n, runs, 0.99)
    assert test.low < monte_carlo_nees(errors, cov).low


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: nees(np.zeros(3), np.eye(2)), "covariance must have shape"),
        (lambda: nis(np.zeros(2), np.zeros((2, 2))), "S is singular"),
        (lambda: nees(np.array([np.nan, 0.0]), np.eye(2)), "must be finite"),
        (lambda: average_interval(0, 10), "dof"),
        (lambda: average_interval(2, 0), "runs"),
        (lambda: average_interval(2, 10, 1.0), "confidence"),
        (lambda: monte_carlo_nees(np.zeros(3), np.eye(3)), "errors must have shape"),
    ],
)
def test_bad_input_names_the_problem(call, match):
    with pytest.raises(ValueError, match=match):
        call()
