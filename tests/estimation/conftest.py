"""Shared simulated logs (cached per session) and a replay loop for the online estimators."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import pytest

from estimation.base import CasterEstimator
from estimation.factory import estimator_names, make_estimator
from estimation.kinematics import CasterGeometry
from estimation.simulate import SensorSpec, SimulatedRun, displaced_positions, simulate_log

GEOMETRY = CasterGeometry()
NOMINAL4 = ((0.5, 0.3), (-0.5, 0.3), (-0.5, -0.3), (0.5, -0.3))
ONLINE = estimator_names(online=True)
PLACEMENT = 0.07  # [m] casters up to 7 cm off nominal


@functools.cache
def simulated(
    seed: int,
    *,
    nominal: tuple[tuple[float, float], ...] = NOMINAL4,
    trajectory: str = "push-turning",
    duration: float = 20.0,
    sensors: SensorSpec | None = None,
    scale: tuple[float, float] | None = None,
) -> SimulatedRun:
    """A log with casters displaced from ``nominal`` (or scaled by ``scale``), cached."""
    nominal_arr = np.array(nominal)
    if scale is None:
        true = displaced_positions(nominal_arr, PLACEMENT, np.random.default_rng(1000 + seed))
    else:
        true = nominal_arr * np.array(scale)
    return simulate_log(
        GEOMETRY, true, duration=duration, trajectory=trajectory, sensors=sensors, seed=seed
    )


@dataclass
class Replay:
    """What a user watching the filter run would see."""

    nis: np.ndarray  # NIS of the accepted pose updates
    accepted: int
    min_eigenvalue: float  # smallest eigenvalue of the symmetrised P over the run
    max_asymmetry: float  # largest |P - P^T| over the run


def replay(estimator: CasterEstimator, run: SimulatedRun, check_every: int = 0) -> Replay:
    """Feed a log row by row; ``check_every`` > 0 also checks P every that many rows once the
    filter has its first pose (before it, the pose block of P is not yet defined)."""
    log = run.log
    nis, accepted, min_eig, asym = [], 0, np.inf, 0.0
    for k in range(len(log.t)):
        estimator.predict(log.encoders[k], float(log.t[k] - log.t[k - 1]) if k else 0.0)
        pose = log.pose[k]
        if estimator.update(None if np.isnan(pose[0]) else pose):
            accepted += 1
            if np.isfinite(estimator.nis):
                nis.append(estimator.nis)
        if check_every and k % check_every == 0 and np.isfinite(estimator.pose).all():
            P = estimator.P
            asym = max(asym, float(np.abs(P - P.T).max()))
            min_eig = min(min_eig, float(np.linalg.eigvalsh(0.5 * (P + P.T)).min()))
    return Replay(np.array(nis), accepted, min_eig, asym)


@pytest.fixture(params=ONLINE)
def online_name(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture(scope="session")
def sim():
    """:func:`simulated`: cached simulated logs."""
    return simulated


@pytest.fixture(scope="session")
def replay_log():
    """:func:`replay`: feed a log to an estimator."""
    return replay


@pytest.fixture(scope="session")
def make():
    """Build an online estimator by name for the default geometry (nominal: 4 casters)."""

    def build(name: str, nominal=NOMINAL4, **kwargs) -> CasterEstimator:
        return make_estimator(name, GEOMETRY, nominal, **kwargs)

    return build
