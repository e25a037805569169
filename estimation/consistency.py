"""Filter consistency statistics: NEES and NIS, and their Monte-Carlo chi-square tests.

Bar-Shalom, Li, Kirubarajan, "Estimation with Applications to Tracking and Navigation", section
5.4: for a consistent estimator the normalised estimation error squared ``e^T P^-1 e`` of an
``n``-dimensional state is chi-square with ``n`` degrees of freedom, so the average over ``R``
independent runs times ``R`` is chi-square with ``R n`` degrees of freedom. The same holds for
the normalised innovation squared ``y^T S^-1 y``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.stats import chi2

from estimation.kinematics import FloatArray


def nees(error: ArrayLike, covariance: ArrayLike) -> FloatArray | float:
    """Normalised estimation error squared ``e^T P^-1 e``.

    Args:
        error: ``(..., n)`` estimate minus truth.
        covariance: ``(..., n, n)`` covariance the estimator reports (broadcast with ``error``).

    Returns:
        ``(...)`` NEES values (a float for a single error vector).
    """
    return _normalised_square(error, covariance, "error", "covariance")


def nis(innovation: ArrayLike, S: ArrayLike) -> FloatArray | float:  # noqa: N803 - filterpy's S
    """Normalised innovation squared ``y^T S^-1 y``.

    Args:
        innovation: ``(..., m)`` innovations ``y = z - H x``.
        S: ``(..., m, m)`` innovation covariances.

    Returns:
        ``(...)`` NIS values (a float for a single innovation).
    """
    return _normalised_square(innovation, S, "innovation", "S")


def average_interval(dof: int, runs: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided acceptance interval of the average of ``runs`` independent chi-square(``dof``)
    statistics (average NEES or NIS of a consistent estimator).

    Args:
        dof: dimension of the error (or innovation).
        runs: number of independent Monte-Carlo runs averaged.
        confidence: probability of the interval, in (0, 1).

    Returns:
        ``(low, high)`` bounds on the average; its expectation is ``dof``.
    """
    if isinstance(dof, bool) or not isinstance(dof, (int, np.integer)) or dof < 1:
        raise ValueError(f"dof must be a positive integer, got {dof!r}")
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
        raise ValueError(f"runs must be a positive integer, got {runs!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    tail = 0.5 * (1.0 - confidence)
    total = dof * runs
    return float(chi2.ppf(tail, total) / runs), float(chi2.ppf(1.0 - tail, total) / runs)


@dataclass(frozen=True)
class ConsistencyTest:
    """Average NEES (or NIS) over Monte-Carlo runs against its chi-square interval.

    Attributes:
        mean: the average statistic.
        low, high: the acceptance interval at ``confidence``.
        dof: dimension of the error.
        runs: number of runs averaged.
        confidence: probability of the interval.
    """

    mean: float
    low: float
    high: float
    dof: int
    runs: int
    confidence: float

    @property
    def consistent(self) -> bool:
        """The average lies in the interval."""
        return self.low <= self.mean <= self.high

    @property
    def verdict(self) -> str:
        """``consistent``, ``overconfident`` (errors larger than claimed) or ``pessimistic``."""
        if self.mean > self.high:
            return "overconfident"
        return "pessimistic" if self.mean < self.low else "consistent"


def monte_carlo_nees(
    errors: ArrayLike, covariances: ArrayLike, confidence: float = 0.95
) -> ConsistencyTest:
    """Average NEES of independent runs with its chi-square acceptance interval.

    Args:
        errors: ``(R, n)`` estimate minus truth, one row per run.
        covariances: ``(R, n, n)`` (or one shared ``(n, n)``) reported covariances.
        confidence: probability of the interval.
    """
    errors = np.asarray(errors, float)
    if errors.ndim != 2 or errors.shape[0] < 1:
        raise ValueError(f"errors must have shape (runs, n), got {errors.shape}")
    values = np.atleast_1d(nees(errors, covariances))
    low, high = average_interval(errors.shape[1], errors.shape[0], confidence)
    return ConsistencyTest(float(values.mean()), low, high, errors.shape[1], errors.shape[0],
                           confidence)


def monte_carlo_nis(
    innovations: ArrayLike, S: ArrayLike, confidence: float = 0.95  # noqa: N803
) -> ConsistencyTest:
    """Average NIS of independent innovations (``(R, m)`` and ``(R, m, m)``), as
    :func:`monte_carlo_nees`."""
    return monte_carlo_nees(innovations, S, confidence)


def _normalised_square(
    vector: ArrayLike, matrix: ArrayLike, vector_name: str, matrix_name: str
) -> FloatArray | float:
    v = np.asarray(vector, float)
    m = np.asarray(matrix, float)
    if v.ndim < 1 or m.ndim < 2 or m.shape[-2:] != (v.shape[-1], v.shape[-1]):
        raise ValueError(f"{matrix_name} must have shape (..., {v.shape[-1] if v.ndim else 'n'}, "
                         f"{v.shape[-1] if v.ndim else 'n'}) to match {vector_name} of shape "
                         f"{v.shape}, got {m.shape}")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(m))):
        raise ValueError(f"{vector_name} and {matrix_name} must be finite")
    try:
        solved = np.linalg.solve(m, v[..., None])[..., 0]
    except np.linalg.LinAlgError as exc:
        raise ValueError(f"{matrix_name} is singular") from exc
    value = np.einsum("...i,...i->...", v, solved)
    return float(value) if value.ndim == 0 else value
