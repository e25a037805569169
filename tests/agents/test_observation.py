"""ObservationLayout reads back what ActiveCaster-v0 puts in its observation (docstring table)."""

import math

import gymnasium as gym
import numpy as np
import pytest

import caster_env
from agents.observation import ObservationLayout
from caster_env.config import EnvConfig

# The observation is float32: 2^-24 relative, i.e. < 1e-6 m on positions of a few metres at most.
F32 = 1e-6


@pytest.mark.parametrize("config", [{}, {"n_casters": 3, "action_mode": "twist"}])
def test_every_field_matches_the_env(config: dict) -> None:
    cfg = EnvConfig.from_mapping({**config, "estimator": "coupled"})
    env = gym.make(caster_env.ENV_ID, config=cfg)
    layout = ObservationLayout.from_config(cfg)
    assert env.observation_space.shape == (layout.size,)
    space = env.observation_space  # values beyond its bounds are clipped to them (docstring)
    low, high = (layout.batch(bound)[0] for bound in (space.low, space.high))
    obs, info = env.reset(seed=4)
    rng = np.random.default_rng(4)
    for _ in range(12):
        action = rng.uniform(-1.2, 1.2, env.action_space.shape)
        obs, _, _, _, info = env.step(action)
        batch, single = layout.batch(obs)
        assert single and batch.shape == (1, layout.size)
        est, goal = info["estimated_pose"], info["goal"]
        c, s = math.cos(est[2]), math.sin(est[2])
        dx, dy = goal[0] - est[0], goal[1] - est[1]
        np.testing.assert_allclose(layout.goal_error(batch)[0], [c * dx + s * dy, c * dy - s * dx],
                                   atol=F32 * 10)
        heading = math.remainder(goal[2] - est[2], 2 * math.pi)
        assert layout.heading_error(batch)[0] == pytest.approx(heading, abs=1e-6)
        np.testing.assert_allclose(layout.twist(batch)[0], info["estimated_twist"], atol=F32)
        positions = np.clip(info["estimated_positions"], layout.positions(low)[0],
                            layout.positions(high)[0])
        np.testing.assert_allclose(layout.positions(batch)[0], positions, atol=F32)
        std = np.minimum(info["position_std"], layout.position_std(high)[0])
        np.testing.assert_allclose(layout.position_std(batch)[0], std, atol=F32)
        np.testing.assert_allclose(layout.previous_action(batch)[0], np.clip(action, -1, 1),
                                   atol=F32)
        # measured steering angles: the true ones to within one encoder count (plus float32)
        true_phi = env.unwrapped.world.joint_angles[:, 2]
        count = 2 * math.pi / cfg.counts_per_rev
        diff = np.remainder(layout.steering_angles(batch)[0] - true_phi + math.pi, 2 * math.pi)
        assert np.all(np.abs(diff - math.pi) <= count + 1e-6)


def test_batches_pass_through_and_bad_shapes_raise() -> None:
    layout = ObservationLayout(4, 8)
    obs = np.arange(3 * layout.size, dtype=float).reshape(3, layout.size)
    batch, single = layout.batch(obs)
    assert not single and batch.shape == (3, 39)
    assert layout.positions(batch).shape == (3, 4, 2)
    assert layout.steering_angles(batch).shape == (3, 4)
    for bad in (np.zeros(38), np.zeros((2, 40)), np.zeros((1, 1, 39))):
        with pytest.raises(ValueError, match="observation must have shape"):
            layout.batch(bad)
