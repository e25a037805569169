"""Evaluation rollouts: the same episodes whatever the estimator, metrics that follow the truth,
nominal kinematics visibly fighting, parallel runs equal to serial ones, SB3's evaluate_policy."""

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

import caster_env
from agents.evaluation import METRICS, episode_seeds, evaluate, run_episode, summarize
from agents.registry import make_agent
from caster_env.config import EnvConfig, env_estimators

ENV_ID = caster_env.ENV_ID


@pytest.mark.parametrize("config", [{}, {"shape": "random", "n_casters": 5}])
def test_episode_parameters_do_not_depend_on_the_estimator(config: dict) -> None:
    # true positions, nominal, start pose, link angles, goal: drawn before the estimator exists
    for seed in episode_seeds(1, 3):
        draws = []
        for estimator in env_estimators():
            env = gym.make(ENV_ID, config={**config, "estimator": estimator})
            _, info = env.reset(seed=seed)
            world = env.unwrapped.world
            draws.append((info["true_positions"], info["nominal_positions"], info["goal"],
                          info["pose"], world.joint_angles[:, 2], world.spec.vertices))
        for other in draws[1:]:
            for a, b in zip(draws[0], other, strict=True):
                np.testing.assert_array_equal(a, b)


def test_episode_seeds_are_reproducible_and_distinct() -> None:
    assert episode_seeds(3, 50) == episode_seeds(3, 50)
    assert episode_seeds(3, 5) == episode_seeds(3, 50)[:5]  # more episodes extend the same list
    assert len(set(episode_seeds(3, 50) + episode_seeds(4, 50))) == 100


def test_metrics_follow_the_truth() -> None:
    cfg = EnvConfig()
    runs = {}
    for name in ("resolved-rate/true", "resolved-rate/nominal"):
        agent, config = make_agent(name)
        env = gym.make(ENV_ID, config=config)
        runs[name] = [run_episode(agent, env, s, name=name, episode=k)
                      for k, s in enumerate(episode_seeds(7, 3))]
        for r in runs[name]:
            assert r.trajectory.shape == (r.steps + 1, 3)
            assert r.trajectory[0, :2].tolist() == [0.0, 0.0]  # every start is at the origin
            end = r.trajectory[-1]
            assert r.final_position_error == pytest.approx(math.hypot(*(r.goal[:2] - end[:2])))
            if r.success:
                assert r.final_position_error <= cfg.success_distance
                assert r.final_heading_error <= cfg.success_angle
                assert r.time_to_goal == pytest.approx(r.steps * cfg.control_dt)
            assert r.mean_slip >= 0 and r.mean_internal_force >= 0 and r.energy > 0
    assert all(r.final_estimator_error == 0.0 for r in runs["resolved-rate/true"])
    # "none" keeps the nominal positions: its error is the episode's largest placement offset
    env = gym.make(ENV_ID, config={"estimator": "none"})
    for r in runs["resolved-rate/nominal"]:
        _, info = env.reset(seed=r.seed)
        offset = np.linalg.norm(info["nominal_positions"] - info["true_positions"], axis=1).max()
        assert r.final_estimator_error == pytest.approx(offset)
        assert 0 < offset <= cfg.placement_error
    summary = summarize(runs["resolved-rate/true"])
    assert list(summary) == list(METRICS)


def test_nominal_kinematics_fight_when_the_casters_sit_far_off() -> None:
    # 15 cm placement error: turning at up to 1 rad/s, eq. (2) with the nominal positions asks the
    # pivots for velocities up to ~15 cm/s off the rigid motion, which the wheels can only take up
    # by slipping against each other; with the true positions only the acceleration and the
    # 50 Hz hold of the commands make the wheels slip (~1 mm/s). Twice the slip and more internal
    # force is a floor far below that contrast.
    results = evaluate(["resolved-rate/true", "resolved-rate/nominal"], episodes=3, seed=5,
                       env_config={"placement_error": 0.15})
    true, nominal = (summarize(results[n]) for n in results)
    assert nominal["mean_slip"] > 2 * true["mean_slip"]
    assert nominal["mean_internal_force"] > true["mean_internal_force"]
    assert nominal["mean_energy"] > true["mean_energy"]


@pytest.mark.slow
def test_parallel_workers_give_the_serial_results() -> None:
    names = ["resolved-rate/true", "resolved-rate/estimated"]
    serial = evaluate(names, episodes=3, seed=2, workers=1)
    parallel = evaluate(names, episodes=3, seed=2, workers=2)
    assert list(parallel) == names
    for name in names:
        for a, b in zip(serial[name], parallel[name], strict=True):
            for field in dataclasses.fields(a):
                np.testing.assert_array_equal(getattr(a, field.name), getattr(b, field.name))


def test_summary_of_episodes_without_success() -> None:
    agent, config = make_agent("resolved-rate/true", {"goal_distance": (1.0, 1.0)})
    env = gym.make(ENV_ID, config=config, max_episode_steps=5)  # far too short to get there
    results = [run_episode(agent, env, s) for s in (0, 1)]
    summary = summarize(results)
    assert summary["success_rate"] == 0.0 and math.isnan(summary["mean_time_to_goal"])
    assert summary["final_position_error"] > 0.9


def test_an_episode_bound_is_sharper_the_more_the_episode_turns() -> None:
    """The Cramer-Rao bound of an episode's own data: below the prior after a few steps, sharper
    after a whole episode, sharper still were the driven wheels rolling; NaN unless asked."""
    agent, config = make_agent("resolved-rate/estimated", {})
    prior = math.sqrt(2.0) * config.prior_std  # [m] a caster's two coordinates
    whole = run_episode(agent, gym.make(ENV_ID, config=config), 3, bound=True)
    brief = run_episode(agent, gym.make(ENV_ID, config=config, max_episode_steps=5), 3,
                        bound=True)
    assert whole.bound[1] < whole.bound[0] < brief.bound[0] <= prior
    assert whole.bound[2] < brief.bound[2] <= prior  # under the steering model too
    assert np.isnan(run_episode(agent, gym.make(ENV_ID, config=config, max_episode_steps=5),
                                3).bound).all()


def test_bad_arguments_raise_before_any_episode() -> None:
    with pytest.raises(ValueError, match="unknown agent 'nope'"):
        evaluate(["resolved-rate/true", "nope"], episodes=2)
    with pytest.raises(ValueError, match="episodes must be an integer >= 1"):
        evaluate(["resolved-rate/true"], episodes=0)
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        evaluate(["resolved-rate/true"], episodes=1, workers=0)
    with pytest.raises(ValueError, match="unknown config key 'n_caster'"):
        evaluate(["resolved-rate/true"], episodes=1, env_config={"n_caster": 3})


def test_sb3_evaluate_policy_runs_the_resolved_rate_agent() -> None:
    agent, config = make_agent("resolved-rate/true")
    env = gym.make(ENV_ID, config=config)
    rewards, lengths = evaluate_policy(agent, env, n_eval_episodes=2, warn=False,
                                       return_episode_rewards=True)
    limit = env.spec.max_episode_steps
    assert all(length < limit for length in lengths)  # both ended by reaching the goal
    assert all(reward > config.success_bonus for reward in rewards)  # the bonus plus progress
    vec = make_vec_env(ENV_ID, n_envs=2, seed=0, env_kwargs={"config": config})
    rewards, lengths = evaluate_policy(agent, vec, n_eval_episodes=4, return_episode_rewards=True)
    assert len(lengths) == 4 and all(length < limit for length in lengths)
