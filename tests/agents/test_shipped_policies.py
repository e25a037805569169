"""The policies shipped in agents/policies: installed, registered by name, trained on the default
task (only the action mode and reward weights may differ), small, and acting in their own action
mode without training."""

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

import caster_env
from agents.evaluation import run_episode
from agents.registry import SHIPPED_POLICIES, agent_names, make_agent, shipped_policy_path
from agents.residual import ResidualAgent
from agents.run_folder import COMMAND_FILE, RunConfig, read_eval
from caster_env.config import REWARD_FIELDS, EnvConfig


@pytest.mark.parametrize("name", list(SHIPPED_POLICIES))
def test_a_shipped_policy_is_registered_and_trained_on_the_default_env(name: str) -> None:
    path = shipped_policy_path(name)
    assert path.is_file() and name in agent_names()
    assert path.stat().st_size < 1_000_000  # the policy network only
    run = RunConfig.read(path.parent)
    default = EnvConfig(action_mode=run.env_config.action_mode)
    task = replace(run.env_config, **{name: getattr(default, name) for name in REWARD_FIELDS})
    assert task == default
    assert "active-caster train" in (path.parent / COMMAND_FILE).read_text()
    rows = read_eval(path.parent)
    assert rows and int(rows[-1]["timesteps"]) >= run.timesteps  # the last rollout may overrun


@pytest.mark.parametrize("name", list(SHIPPED_POLICIES))
def test_a_shipped_policy_acts_in_its_own_action_mode(name: str) -> None:
    agent, config = make_agent(name)
    run = RunConfig.read(shipped_policy_path(name).parent)
    assert config.action_mode == run.env_config.action_mode
    assert isinstance(agent, ResidualAgent) == bool(run.hyperparameters.get("residual"))
    env = gym.make(caster_env.ENV_ID, config=config)
    observation, _ = env.reset(seed=5)
    action, _ = agent.predict(observation)
    assert action.shape == env.action_space.shape and np.all(np.abs(action) <= 1.0)
    again, _ = agent.predict(observation)
    np.testing.assert_array_equal(again, action)  # deterministic
    result = run_episode(agent, env, seed=5)
    assert 1 <= result.steps <= caster_env.MAX_EPISODE_STEPS
