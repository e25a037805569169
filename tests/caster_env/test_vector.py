"""gym.make_vec("ActiveCaster-v0"): the native vector env is the single env, K at a time."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import caster_env
from agents.resolved_rate import ResolvedRateAgent
from caster_env.config import FIXED_ESTIMATORS, EnvConfig
from caster_env.vector import ActiveCasterVectorEnv
from estimation.batched import LoopedEstimators, batched_form
from estimation.factory import DEFAULT_ESTIMATOR, estimator_names

ENV_ID = caster_env.ENV_ID
# The physics and the float twins give the same bits; the batched estimator and the twist
# mode's Jacobian product add in another order (rounding, ~1e-13), and an observation is
# float32, whose last bit at the largest entries (5 m) is 4.8e-7: 1e-6 leaves no room for a
# branch taken differently anywhere in an episode, which moves an estimate by millimetres.
TOLERANCE = 1e-6
ESTIMATORS = [*estimator_names(online=True), *FIXED_ESTIMATORS]
TRUTH = ("true_positions", "nominal_positions", "pose", "goal", "slip", "internal_force", "time",
         "wheel_commands", "encoders")
ESTIMATES = ("estimated_positions", "position_std", "estimated_pose", "estimated_twist")


def _pair(k: int, config: dict, max_steps: int):
    """The native vector env and Gymnasium's SAME_STEP vector env of single envs."""
    native = gym.make_vec(ENV_ID, num_envs=k, config=config, max_episode_steps=max_steps)
    single = gym.make_vec(ENV_ID, num_envs=k, config=config, max_episode_steps=max_steps,
                          vectorization_mode="sync",
                          vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP})
    return native, single


def _compare(native, single, steps: int, seed: int, config: dict) -> int:
    """Step both with the same actions (the controller's, half the envs with noise) and check
    every step; returns the number of episodes that ended."""
    agent = ResolvedRateAgent.from_config(EnvConfig.from_mapping(config))
    rng = np.random.default_rng(seed)
    obs, info = native.reset(seed=seed)
    expected, expected_info = single.reset(seed=seed)
    np.testing.assert_allclose(obs, expected, rtol=0, atol=TOLERANCE)
    ended = 0
    for _ in range(steps):
        action, _ = agent.predict(expected)
        noisy = rng.random((native.num_envs, 1)) < 0.5
        action = np.clip(action + noisy * rng.normal(0.0, 0.4, action.shape), -1, 1)
        got = native.step(action.astype(np.float32))
        want = single.step(action.astype(np.float32))
        np.testing.assert_allclose(got[0], want[0], rtol=0, atol=TOLERANCE)
        np.testing.assert_allclose(got[1], want[1], rtol=0, atol=TOLERANCE)
        assert np.array_equal(got[2], want[2]) and np.array_equal(got[3], want[3])
        for key in (*TRUTH, *ESTIMATES):
            np.testing.assert_allclose(got[4][key], want[4][key], rtol=0, atol=TOLERANCE,
                                       err_msg=key)
        assert np.array_equal(got[4]["is_success"], want[4]["is_success"])
        if "final_obs" in want[4]:
            done = want[4]["_final_obs"]
            assert np.array_equal(got[4]["_final_obs"], done)
            for env in np.flatnonzero(done):
                np.testing.assert_allclose(got[4]["final_obs"][env], want[4]["final_obs"][env],
                                           rtol=0, atol=TOLERANCE)
                for key in ESTIMATES:
                    np.testing.assert_allclose(got[4]["final_info"][key][env],
                                               want[4]["final_info"][key][env], rtol=0,
                                               atol=TOLERANCE)
            ended += int(done.sum())
        expected = want[0]
    return ended


@pytest.mark.parametrize("estimator", ESTIMATORS)
@pytest.mark.parametrize("mode", ["wheels", "twist"])
def test_env_k_is_the_single_env_seeded_s_plus_k(estimator, mode):
    """Four envs over two whole 90-step episodes each and into the third: observations,
    rewards, ends and info to 1e-6."""
    config = {"estimator": estimator, "action_mode": mode}
    native, single = _pair(4, config, 90)
    assert _compare(native, single, 200, 3, config) >= 8


@pytest.mark.parametrize("n", [1, 8])
@pytest.mark.parametrize("mode", ["wheels", "twist"])
def test_one_and_eight_casters(n, mode):
    config = {"n_casters": n, "action_mode": mode}
    native, single = _pair(4, config, 90)
    assert _compare(native, single, 200, 5, config) >= 8


@pytest.mark.slow
def test_default_episodes_of_eight_envs_whole():
    """The default env (500-step episodes, the default estimator), eight envs over one whole
    episode each and into the next."""
    native, single = _pair(8, {}, caster_env.MAX_EPISODE_STEPS)
    assert _compare(native, single, caster_env.MAX_EPISODE_STEPS + 20, 11, {}) >= 8


def test_make_vec_builds_it_and_gymnasium_modes_still_work():
    envs = gym.make_vec(ENV_ID, num_envs=3, config={"n_casters": 3})
    assert isinstance(envs, ActiveCasterVectorEnv)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert envs.max_episode_steps == caster_env.MAX_EPISODE_STEPS
    assert envs.observation_space.shape == (3, 7 + 6 * 3 + 6)
    assert envs.single_action_space.shape == (6,)
    assert isinstance(envs.unwrapped._estimators, batched_form(DEFAULT_ESTIMATOR))
    assert isinstance(gym.make_vec(ENV_ID, num_envs=2, config={"estimator": "paper"})
                      .unwrapped._estimators, LoopedEstimators)
    # a pose latency: every estimator runs as its single (DelayedPose) form
    late = gym.make_vec(ENV_ID, num_envs=2, config={"pose_latency": 0.05})
    assert isinstance(late.unwrapped._estimators, LoopedEstimators)
    assert isinstance(gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync"),
                      gym.vector.SyncVectorEnv)
    with pytest.raises(gym.error.Error, match="wrappers"):
        gym.make_vec(ENV_ID, num_envs=2, wrappers=(gym.wrappers.ClipReward,))


def test_info_is_arrays_with_masks_new_every_step():
    envs = gym.make_vec(ENV_ID, num_envs=3)
    _, first = envs.reset(seed=0)
    _, _, _, _, info = envs.step(np.zeros((3, 8), np.float32))
    assert info["true_positions"].shape == (3, 4, 2) and info["_true_positions"].all()
    assert info["reward_terms"]["progress"].shape == (3,) and info["_reward_terms"].all()
    assert info["is_success"].dtype == bool and info["pose_sample"].shape == (3,)
    _, _, _, _, again = envs.step(np.zeros((3, 8), np.float32))
    for key, value in info.items():
        if isinstance(value, np.ndarray):
            assert not np.shares_memory(value, again[key]), key
            assert not np.shares_memory(value, first[key]), key
    assert set(info) >= {f"_{key}" for key in info if not key.startswith("_")}


def test_an_episode_end_gives_final_obs_and_info_and_the_next_episode():
    envs = gym.make_vec(ENV_ID, num_envs=2, max_episode_steps=3)
    envs.reset(seed=4)
    for _ in range(2):
        _, _, _, truncated, info = envs.step(np.zeros((2, 8), np.float32))
        assert not truncated.any() and "final_obs" not in info
    obs, _, terminated, truncated, info = envs.step(np.zeros((2, 8), np.float32))
    assert truncated.all() and not terminated.any()
    assert info["_final_obs"].all() and info["final_obs"][1].shape == (7 + 6 * 4 + 8,)
    assert np.all(info["final_info"]["time"] > 0.05) and np.all(info["time"] == 0.0)
    assert np.all(info["reward_terms"]["progress"] == 0.0)  # the new episode's reset info
    # env 1's next episode: the single env seeded 5 reset again after its 3 steps
    single = gym.make(ENV_ID, max_episode_steps=3)
    single.reset(seed=5)
    for _ in range(3):
        last = single.step(np.zeros(8, np.float32))[0]
    np.testing.assert_array_equal(info["final_obs"][1], last)
    np.testing.assert_array_equal(obs[1], single.reset()[0])


def test_reset_mask_and_seeds():
    envs = gym.make_vec(ENV_ID, num_envs=3)
    obs, _ = envs.reset(seed=[7, None, 9])
    assert np.array_equal(obs[0], gym.make(ENV_ID).reset(seed=7)[0])
    assert np.array_equal(obs[2], gym.make(ENV_ID).reset(seed=9)[0])
    for _ in range(4):
        envs.step(np.full((3, 8), 0.5, np.float32))
    before = envs.unwrapped.worlds.time.copy()
    mask = np.array([False, True, False])
    again, info = envs.reset(seed=[None, 7, None], options={"reset_mask": mask})
    assert np.array_equal(again[1], obs[0])  # env 1 now runs env 0's first episode
    assert np.array_equal(info["_pose"], mask)
    assert np.array_equal(envs.unwrapped.worlds.time, np.where(mask, 0.0, before))
    with pytest.raises(ValueError, match="reset_mask"):
        envs.reset(options={"reset_mask": [True, False]})
    with pytest.raises(ValueError, match="unknown reset option 'goals'"):
        envs.reset(options={"goals": 1})


def test_bad_actions_and_arguments_are_one_clear_error():
    envs = gym.make_vec(ENV_ID, num_envs=2)
    with pytest.raises(RuntimeError, match="reset"):
        envs.step(np.zeros((2, 8)))
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 8\)"):
        envs.step(np.zeros(8))
    bad = np.zeros((2, 8))
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite value nan at env 1, index 3"):
        envs.step(bad)
    for kwargs, match in (({"num_envs": 0}, "num_envs"), ({"max_episode_steps": 0},
                                                          "max_episode_steps"),
                          ({"render_mode": "ascii"}, "render_mode"),
                          ({"render_envs": 5}, "render_envs")):
        with pytest.raises(ValueError, match=match):
            ActiveCasterVectorEnv(**{"num_envs": 2, **kwargs})
    with pytest.raises(TypeError, match="cannot be pickled"):
        pickle.dumps(envs)


def test_no_time_limit_runs_on():
    envs = ActiveCasterVectorEnv(2, max_episode_steps=None)
    envs.reset(seed=0)
    for _ in range(30):
        _, _, terminated, truncated, _ = envs.step(np.zeros((2, 8)))
        assert not truncated.any() and not terminated.any()


def test_rendering_env_zero_or_a_grid():
    envs = gym.make_vec(ENV_ID, num_envs=4, render_mode="rgb_array")
    envs.reset(seed=0)
    frame = envs.render()
    single = gym.make(ENV_ID, render_mode="rgb_array")
    single.reset(seed=0)
    np.testing.assert_array_equal(frame, single.render())  # env 0 is the single env
    grid = ActiveCasterVectorEnv(4, render_mode="rgb_array", render_envs=4)
    grid.reset(seed=0)
    image = grid.render()
    assert image.shape[0] == image.shape[1] == 2 * (image.shape[0] // 2) and image.ndim == 3
    assert envs.unwrapped.render_env(3).shape == frame.shape
    envs.close()
    envs.close()


def test_the_default_estimator_is_batched_and_others_loop():
    assert batched_form(DEFAULT_ESTIMATOR) is not None
    for name in ESTIMATORS:
        envs = ActiveCasterVectorEnv(2, {"estimator": name})
        kind = batched_form(name) or LoopedEstimators
        assert isinstance(envs._estimators, kind), name
