"""The kinematic log generator's twist profiles."""

from __future__ import annotations

import numpy as np
import pytest

from estimation.simulate import TRAJECTORIES, twist_profile

DURATION = 30.0  # [s]
T = np.linspace(0.0, DURATION, 601)


def sampled(name: str, seed: int) -> np.ndarray:
    profile = twist_profile(name, DURATION, np.random.default_rng(seed))
    return np.array([profile(t) for t in T])


@pytest.mark.parametrize("name", TRAJECTORIES)
def test_every_profile_starts_and_ends_at_rest(name):
    twist = sampled(name, 0)
    np.testing.assert_allclose(twist[[0, -1]], 0.0, atol=1e-12)
    assert np.abs(twist).max() > 0.05


@pytest.mark.parametrize("seed", range(6))
def test_push_turning_is_the_swerves_plus_a_steady_turn(seed):
    # same seed, same swerves: the difference is a yaw rate of 0.08-0.16 rad/s (either sign)
    # under the start / stop ramp, and nothing in the translation
    turning, swerving = sampled("push-turning", seed), sampled("swerving", seed)
    np.testing.assert_allclose(turning[:, :2], swerving[:, :2], atol=1e-15)
    extra = turning[:, 2] - swerving[:, 2]
    steady = np.abs(extra[(T >= 1.0) & (T <= DURATION - 1.0)])
    assert np.ptp(steady) <= 1e-12 and 0.08 <= steady[0] <= 0.16
    assert np.all(np.sign(extra[1:-1]) == np.sign(extra[300]))


def test_push_turning_turns_both_ways_over_seeds():
    signs = {np.sign(sampled("push-turning", seed)[300, 2] - sampled("swerving", seed)[300, 2])
             for seed in range(12)}
    assert signs == {-1.0, 1.0}


@pytest.mark.parametrize("name", TRAJECTORIES)
def test_a_profile_takes_an_array_of_times_and_gives_the_same_numbers(name):
    profile = twist_profile(name, DURATION, np.random.default_rng(4))
    assert profile(T).shape == (T.size, 3)
    assert profile(T).tolist() == sampled(name, 4).tolist()


def test_unknown_profile_names_the_choices():
    with pytest.raises(ValueError, match="push-turning, swerving"):
        twist_profile("zigzag", DURATION, np.random.default_rng(0))
