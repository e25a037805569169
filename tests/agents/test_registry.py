"""Agent names -> agents and their envs; trained SB3 policies loaded from a .zip (any algorithm)."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO, TD3
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import caster_env
from agents.evaluation import evaluate
from agents.registry import (
    AgentSpec,
    PolicyAgent,
    agent_names,
    make_agent,
    register,
    resolve,
)
from agents.resolved_rate import ResolvedRateAgent
from estimation.factory import DEFAULT_ESTIMATOR, estimator_names

ENV_ID = caster_env.ENV_ID


def test_resolved_rate_names_pick_the_estimator() -> None:
    assert agent_names()[:3] == ("resolved-rate/true", "resolved-rate/estimated",
                                 "resolved-rate/nominal")
    for name, estimator in (("resolved-rate/true", "oracle"), ("resolved-rate/nominal", "none"),
                            ("resolved-rate/estimated", DEFAULT_ESTIMATOR)):
        agent, config = make_agent(name, {"n_casters": 3})
        assert isinstance(agent, ResolvedRateAgent)
        assert config.estimator == estimator and config.n_casters == 3
    _, config = make_agent("resolved-rate/estimated", {"estimator": "paper"})
    assert config.estimator == "paper"


def test_bad_names_and_conflicting_settings_raise_one_line() -> None:
    with pytest.raises(ValueError, match=r"unknown agent 'resolved-rate/ture'; known: ") as err:
        resolve("resolved-rate/ture")
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="runs with estimator oracle, not 'coupled'"):
        make_agent("resolved-rate/true", {"estimator": "coupled"})
    with pytest.raises(ValueError, match=" or ".join(estimator_names(online=True))
                       + ", not 'none'"):
        make_agent("resolved-rate/estimated", {"estimator": "none"})
    with pytest.raises(ValueError, match="no such file"):
        resolve("missing/policy.zip")
    with pytest.raises(ValueError, match="already registered"):
        register(AgentSpec("resolved-rate/true", "again", ResolvedRateAgent.from_config))


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, PPO, VecNormalize]:
    """A PPO policy after one tiny update, saved as a training run would save it."""
    folder = tmp_path_factory.mktemp("ppo")
    venv = VecNormalize(DummyVecEnv([lambda: gym.make(ENV_ID)]))
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(32)
    model.save(folder / "model.zip")
    venv.save(str(folder / "vecnormalize.pkl"))
    venv.training = False
    return folder / "model.zip", model, venv


def test_a_saved_ppo_policy_acts_as_it_did_in_training(ppo_run) -> None:
    path, model, venv = ppo_run
    agent, config = make_agent(str(path))
    assert isinstance(agent, PolicyAgent) and config.estimator == DEFAULT_ESTIMATOR
    obs = np.random.default_rng(0).normal(size=(5, 39)).astype(np.float32)
    expected, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
    actions, state = agent.predict(obs)
    assert state is None and actions.dtype == np.float32
    np.testing.assert_array_equal(actions, expected)
    single, _ = agent.predict(obs[0])  # one observation: the same up to float32 rounding
    np.testing.assert_allclose(single, expected[0], rtol=1e-5, atol=1e-6)
    runs = evaluate([str(path)], episodes=1, env_config={"goal_distance": (0.2, 0.2)})
    assert runs[str(path)][0].steps >= 1


def test_an_off_policy_zip_without_statistics_loads_too(tmp_path: Path) -> None:
    model = TD3("MlpPolicy", gym.make(ENV_ID), learning_starts=0, buffer_size=64, seed=0,
                device="cpu")
    model.save(tmp_path / "td3.zip")
    agent, _ = make_agent(str(tmp_path / "td3.zip"))
    obs = np.random.default_rng(1).normal(size=(3, 39)).astype(np.float32)
    np.testing.assert_array_equal(agent.predict(obs)[0], model.predict(obs, deterministic=True)[0])


def test_a_policy_for_another_env_or_a_non_model_is_refused(ppo_run, tmp_path: Path) -> None:
    path, _, _ = ppo_run
    with pytest.raises(ValueError, match=r"policy for observations \(39,\) and actions \(8,\), "
                                         r"the env has \(31,\) and \(6,\)"):
        make_agent(str(path), {"n_casters": 3})
    fake = tmp_path / "fake.zip"
    fake.write_text("not a zip archive")
    with pytest.raises(ValueError, match="not a Stable-Baselines3 model"):
        make_agent(str(fake))
