"""The seeded experiments that the benchmarks and the demo share: the paper's simulated case and
the times at which estimation errors are reported."""

from __future__ import annotations

import numpy as np

from estimation.base import CasterEstimator, NoiseModel
from estimation.factory import make_estimator
from estimation.kinematics import CasterGeometry
from estimation.simulate import SimulatedRun, simulate_log

CHECK_TIMES = (5.0, 10.0, 20.0, 30.0)  # [s] where errors against time are reported
DELTA_TRUE = (0.3, 0.4)
"""The paper's simulated case: the true positions are ``(0.3 a*, 0.4 b*)``."""
PAPER_NOMINAL = ((0.6, 0.4), (-0.3, 0.3), (0.4, -0.3))  # [m]
"""Nominal layout of the paper's case (the paper does not give its own). Its centroid is off the
reference point: a common scale (delta_a, delta_b) of a layout symmetric about the reference point
leaves the least-squares twist of eq. (1) unchanged, so the paper's filter cannot see delta
there."""
PAPER_DRIFT = 1e-3  # [m/sqrt(s)]
"""The paper's fictitious parameter noise S, added "to ensure convergence" (eqs. (12), (13))."""


def paper_case_run(duration: float, seed: int) -> SimulatedRun:
    """A kinematic log of the paper's case: its trajectory, the true positions ``DELTA_TRUE``
    times :data:`PAPER_NOMINAL`, the default geometry and sensors."""
    true = np.array(PAPER_NOMINAL) * DELTA_TRUE
    return simulate_log(CasterGeometry(), true, duration=duration, trajectory="paper", seed=seed)


def paper_filter(geometry: CasterGeometry | None = None) -> CasterEstimator:
    """The paper's own filter for its case: the ``delta`` parameterisation with its fictitious
    noise S (:data:`PAPER_DRIFT`), around :data:`PAPER_NOMINAL`."""
    return make_estimator("paper", geometry or CasterGeometry(), np.array(PAPER_NOMINAL),
                          noise=NoiseModel(position_drift_std=PAPER_DRIFT),
                          parameterisation="delta")
