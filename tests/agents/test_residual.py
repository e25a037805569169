"""agents.residual: a zero correction is the resolved-rate controller exactly, corrections add at
their scale and stay in the action box, and a residual training run is saved, reloaded and
replayed as the policy on top of the controller it was trained with."""

import csv
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import caster_env
from agents.base import Agent
from agents.evaluation import episode_seeds, run_episode
from agents.registry import load_policy, make_agent, resolve
from agents.residual import (
    MAX_RESIDUAL_SCALE,
    ResidualAgent,
    ResidualWrapper,
    check_residual_scale,
    residual_action,
)
from agents.resolved_rate import ResolvedRateAgent
from agents.run_folder import RunConfig
from agents.training import train
from caster_env.config import EnvConfig

# SB3's evaluation sums an episode's rewards in float32 (VecMonitor): each of at most
# MAX_EPISODE_STEPS additions rounds by 2**-24 of the running sum
FLOAT32_SUM = caster_env.MAX_EPISODE_STEPS * 2.0**-24


class Constant(Agent):
    def __init__(self, action: np.ndarray) -> None:
        self.action = np.asarray(action, np.float32)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        batch = np.ndim(observation) == 2
        action = np.tile(self.action, (len(observation), 1)) if batch else self.action
        return action, state


def test_the_combination_adds_the_scaled_correction_inside_the_box() -> None:
    base = np.array([0.5, -0.9, 0.0, 1.0])
    out = residual_action(base, np.array([0.5, -1.0, 3.0, 1.0]), 0.2)
    np.testing.assert_allclose(out, [0.6, -1.0, 0.2, 1.0], atol=1e-7)
    assert out.dtype == np.float32
    batch = residual_action(np.zeros((2, 3)), np.ones((2, 3)), 0.5)
    np.testing.assert_allclose(batch, 0.5)


@pytest.mark.parametrize("bad", [-0.1, MAX_RESIDUAL_SCALE + 0.1, float("nan"), True, "0.3"])
def test_a_bad_scale_is_refused_by_name(bad: object) -> None:
    with pytest.raises(ValueError, match="^residual must be a number"):
        check_residual_scale(bad)


def test_a_zero_correction_drives_exactly_as_the_controller() -> None:
    config = EnvConfig()
    plain = gym.make(caster_env.ENV_ID, config=config)
    wrapped = ResidualWrapper(gym.make(caster_env.ENV_ID, config=config), 0.3)
    controller = ResolvedRateAgent.from_config(config)
    agent = ResidualAgent(controller, Constant(np.zeros(8)), 0.3)
    observation, _ = plain.reset(seed=3)
    wrapped_observation, _ = wrapped.reset(seed=3)
    for _ in range(60):
        action, _ = controller.predict(observation)
        np.testing.assert_array_equal(agent.predict(observation)[0], action)
        observation, *_ = plain.step(action)
        wrapped_observation, _, _, _, info = wrapped.step(np.zeros(8))
        np.testing.assert_array_equal(info["base_action"], action)
        np.testing.assert_array_equal(wrapped_observation, observation)


def test_the_wrapper_applies_the_correction_and_refuses_bad_actions() -> None:
    env = ResidualWrapper(gym.make(caster_env.ENV_ID), 0.25)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(8))
    env.reset(seed=1)
    _, _, _, _, info = env.step(np.ones(8))
    applied = info["wheel_commands"].ravel() / env.unwrapped.config.max_wheel_speed
    np.testing.assert_allclose(applied, np.clip(info["base_action"] + 0.25, -1, 1), atol=1e-6)
    with pytest.raises(ValueError, match="non-finite value nan at index 2"):
        env.step(np.array([0, 0, np.nan, 0, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))


@pytest.fixture(scope="module")
def residual_run(tmp_path_factory: pytest.TempPathFactory, tiny_hyperparameters) -> Path:
    folder = tmp_path_factory.mktemp("residual")
    hyper = tiny_hyperparameters(folder, episodes=2)
    train(algo="ppo", timesteps=512, hyperparameters=hyper, seed=0,
          out=folder / "run", residual=0.2, log=lambda _: None)
    return folder / "run"


def test_a_residual_run_reloads_as_the_policy_on_the_controller(residual_run: Path) -> None:
    run = RunConfig.read(residual_run)
    assert run.hyperparameters["residual"] == 0.2
    agent = load_policy(residual_run / "model.zip", run.env_config)
    assert isinstance(agent, ResidualAgent) and agent.scale == 0.2
    # replaying the held-out episodes gives the last evaluation's returns (to SB3's float32
    # sums), so evaluation ran the same residual agent
    env = gym.wrappers.RecordEpisodeStatistics(gym.make(caster_env.ENV_ID,
                                                        config=run.env_config))
    returns = []
    for seed in episode_seeds(run.seed, 2):
        run_episode(agent, env, seed)
        returns.append(env.return_queue[-1])
    with (residual_run / "eval.csv").open(newline="") as file:
        last = list(csv.DictReader(file))[-1]
    assert float(last["mean_reward"]) == pytest.approx(np.mean(returns), rel=FLOAT32_SUM)


def test_a_saved_policy_runs_in_its_own_action_mode(residual_run: Path) -> None:
    name = str(residual_run / "model.zip")
    assert resolve(name).fixed == {"action_mode": "wheels"}
    agent, config = make_agent(name, {"n_casters": 4})
    assert config.action_mode == "wheels" and isinstance(agent, ResidualAgent)
    with pytest.raises(ValueError, match="runs with action_mode=wheels, not 'twist'"):
        make_agent(name, {"action_mode": "twist"})


def test_a_resume_with_another_scale_is_refused(residual_run: Path) -> None:
    with pytest.raises(ValueError, match=r"--residual 0\.5 \(the run's is 0\.2\)"):
        train(resume=residual_run, timesteps=1024, residual=0.5, log=lambda _: None)
