"""The steering estimator (and the decentralized one) in the physics world, while agents drive
the casters.

Each episode places the casters up to 6 cm off their nominal layout. A consistent estimate ends no
worse than the nominal layout but in a rare episode, and its errors are of the size of its std:
the pooled NEES per degree of freedom stays under the chi-square 99.9 % quantile of its count.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from agents.evaluation import evaluate


@pytest.fixture(scope="module")
def episodes():
    """The controller (whose commands follow the reported estimate) over 12 episodes, random
    wheel rates (the harshest driving, 10 s each) over the first 6 of them and random twists
    over the first 4."""
    runs = {}
    for agent, count in (("resolved-rate/estimated", 12), ("random", 6)):
        runs.update(evaluate([agent], episodes=count, seed=11,
                             env_config={"estimator": "steering"}))
    # random twists: more acceleration than the grip gives, the object lags every module
    runs["random/twist"] = evaluate(["random"], episodes=4, seed=11, env_config={
        "estimator": "steering", "action_mode": "twist"})["random"]
    # one filter per module, the controller following its estimate
    runs["decentralized"] = evaluate(["resolved-rate/estimated"], episodes=12, seed=11,
                                     env_config={"estimator": "decentralized"})[
        "resolved-rate/estimated"]
    return runs


@pytest.mark.parametrize("agent", ["resolved-rate/estimated", "random", "random/twist",
                                   "decentralized"])
def test_driven_episodes_with_misplaced_casters_stay_honest(episodes, agent):
    results = episodes[agent]
    z = np.concatenate([r.final_estimator_z for r in results])
    assert np.mean(z**2) <= chi2.ppf(0.999, z.size) / z.size
    assert np.all(np.abs(z) <= 4.5)
    worse = sum(r.final_estimator_error > r.nominal_error for r in results)
    assert worse <= 1


def test_the_controller_learns_the_positions_while_it_drives(episodes):
    # the controller turns the object on its way to most goals: the steering rows see the
    # positions, and the median episode ends well inside the nominal layout's error
    results = episodes["resolved-rate/estimated"]
    error = np.median([r.final_estimator_error for r in results])
    nominal = np.median([r.nominal_error for r in results])
    assert error < 0.7 * nominal
    assert all(r.success for r in results)
