"""ActiveCaster-v0: Gymnasium API, determinism, no leak of the truth, bad input, vector envs.

dm_control-style checks (suite_test.py): same-seed rollouts identical, observations share no
memory, no constant observation element, initial states randomised, the truth never observed.
"""

import copy
import math
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.vec_env import SubprocVecEnv

import caster_env
from caster_env import env as env_module
from caster_env.config import EnvConfig
from caster_env.env import ActiveCasterEnv
from caster_env.rewards import StepOutcome, goal_error, reward_terms, total_reward
from estimation.base import NoiseModel
from estimation.factory import estimator_names
from estimation.fixed import FixedPositionFilter
from estimation.kinematics import (
    CasterGeometry,
    encoder_rates,
    inverse_jacobian,
    twist_from_joint_rates,
)
from estimation.simulate import SensorSpec, simulate_log

ENV_ID = caster_env.ENV_ID


def make(**config):
    return gym.make(ENV_ID, config=config)


def rollout(env, seed, steps, options=None):
    """Observations, rewards and infos of a seeded rollout with seeded random actions."""
    obs, info = env.reset(seed=seed, options=options)
    env.action_space.seed(seed)
    out = [(obs, 0.0, info)]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        out.append((obs, reward, info))
        if terminated or truncated:
            break
    return out


def test_registered_with_time_limit_and_config():
    env = make(n_casters=3, action_mode="twist")
    assert env.spec.max_episode_steps == caster_env.MAX_EPISODE_STEPS
    assert env.action_space.shape == (3,)
    assert env.observation_space.shape == (7 + 6 * 3 + 3,)
    assert env.unwrapped.config.n_casters == 3
    assert make().observation_space.shape == (7 + 6 * 4 + 8,)
    with pytest.raises(ValueError, match="unknown config key 'casters'"):
        make(casters=3)
    with pytest.raises(ValueError, match="render_mode must be None, human or rgb_array"):
        ActiveCasterEnv(render_mode="ansi")


@pytest.mark.parametrize(
    "config", [{}, {"action_mode": "twist", "estimator": "oracle"}, {"shape": "random"}]
)
def test_check_env_passes_without_warnings(config):
    env = gym.make(ENV_ID, config=config)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


def test_same_seed_rollouts_are_identical_and_seeds_differ():
    a = rollout(make(), 3, 40)
    b = rollout(make(), 3, 40)
    assert len(a) == len(b)
    for (oa, ra, ia), (ob, rb, ib) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb
        for key in ("pose", "estimated_positions", "position_std", "slip"):
            np.testing.assert_array_equal(ia[key], ib[key])
    c = rollout(make(), 4, 0)
    assert not np.array_equal(a[0][0], c[0][0])


def test_initial_states_are_randomised_across_seeds():
    env = make()
    starts = [env.reset(seed=seed)[1] for seed in range(6)]
    for key in ("true_positions", "goal", "pose"):
        values = np.array([info[key] for info in starts])
        assert len({v.tobytes() for v in values}) == len(starts), key
    # true positions stay within placement_error (0.06 m) of the nominal ones
    for info in starts:
        offset = np.hypot(*(info["true_positions"] - info["nominal_positions"]).T)
        assert offset.max() <= 0.06 + 1e-12


def test_observations_and_infos_share_no_memory():
    steps = rollout(make(), 0, 5)
    for (o1, _, i1), (o2, _, i2) in zip(steps[:-1], steps[1:], strict=True):
        assert not np.shares_memory(o1, o2)
        for key, value in i1.items():
            if isinstance(value, np.ndarray):
                assert not np.shares_memory(value, i2[key]), key


def test_info_arrays_are_read_only_unless_copies_are_asked_for():
    env = make()
    env.reset(seed=0)
    info = env.step(np.zeros(8, np.float32))[4]
    for key in ("pose", "slip", "wheel_commands", "encoders", "estimated_positions",
                "estimated_pose"):
        with pytest.raises(ValueError, match="read-only"):
            info[key][0] = 1.0
    info["true_positions"][0] = 9.0  # the episode's constants come as copies
    assert env.step(np.zeros(8, np.float32))[4]["true_positions"][0, 0] != 9.0
    copied = gym.make(ENV_ID, copy_info=True)
    copied.reset(seed=0)
    info = copied.step(np.zeros(8, np.float32))[4]
    for value in info.values():
        if isinstance(value, np.ndarray):
            value[...] = 0.0  # writable, and the env's own arrays are untouched
    obs, reward, *_ = copied.step(np.zeros(8, np.float32))
    assert np.isfinite(obs).all() and np.isfinite(reward)
    with pytest.raises(ValueError, match="copy_info"):
        ActiveCasterEnv(copy_info="yes")


def test_the_replay_log_is_bounded(monkeypatch):
    """An episode without a time limit keeps at most REPLAY_LIMIT actions for pickling (its
    memory stops growing there); pickling it past that is an error, after a reset it works."""
    monkeypatch.setattr(env_module, "REPLAY_LIMIT", 40)
    env = ActiveCasterEnv()
    env.reset(seed=3)
    for _ in range(40):
        env.step(np.full(8, 0.1))
    clone = pickle.loads(pickle.dumps(env))
    np.testing.assert_array_equal(clone.step(np.zeros(8))[0], env.step(np.zeros(8))[0])
    size = env._replay._actions.nbytes
    for _ in range(100):
        env.step(np.full(8, 0.1))
    assert env._replay._actions.nbytes == size
    with pytest.raises(ValueError, match="REPLAY_LIMIT"):
        pickle.dumps(env)
    env.reset(seed=3)
    assert pickle.loads(pickle.dumps(env)).reset(seed=1)[0].shape == (7 + 6 * 4 + 8,)


def test_no_observation_element_is_constant_over_a_rollout():
    # A rollout whose motion carries information: a turning twist realised through eq. (2) with
    # the TRUE positions at the world's link angles (as a perfect controller would). Random
    # full-scale wheel actions every 20 ms ask for accelerations far beyond mu g; the wheels
    # then slip, and a slip-robust estimator rightly learns nothing from them. A caster is
    # reported once the data pin it (DrivenWheels.report_after), which this motion does for
    # every caster within 2 s.
    env = make()
    obs, info = env.reset(seed=1)
    world, config, true = env.unwrapped.world, env.unwrapped.config, info["true_positions"]
    observations = [obs]
    for k in range(100):
        t = k / config.control_rate
        twist = np.array([0.15 * math.cos(0.5 * t), 0.1 * math.sin(0.7 * t),
                          0.6 * math.sin(0.9 * t + 0.5)]) * min(1.0, t / 0.5)
        jinv = inverse_jacobian(config.geometry, true[:, 0], true[:, 1], world.joint_angles[:, 2])
        action = (jinv @ twist)[:, :2].ravel() / config.max_wheel_speed
        observations.append(env.step(action.astype(np.float32))[0])
    constant = np.flatnonzero(np.ptp(np.array(observations), axis=0) == 0)
    assert constant.size == 0, f"constant observation elements: {constant}"


@pytest.mark.parametrize("estimator", [*estimator_names(online=True), "none"])
def test_observation_never_contains_the_true_positions(estimator):
    env = make(estimator=estimator)
    obs, info = env.reset(seed=11)
    moved = info["true_positions"] + [[0.03, -0.02], [-0.04, 0.0], [0.0, 0.05], [0.02, 0.02]]
    obs2, info2 = env.reset(seed=11, options={"true_positions": moved})
    np.testing.assert_array_equal(info2["true_positions"], moved)
    np.testing.assert_array_equal(obs, obs2)
    np.testing.assert_array_equal(info["goal"], info2["goal"])  # other draws did not move


def test_oracle_and_none_believe_fixed_positions():
    oracle = make(estimator="oracle")
    _, info = oracle.reset(seed=2)
    for _ in range(10):
        *_, info = oracle.step(np.full(8, 0.3, dtype=np.float32))
    np.testing.assert_array_equal(info["estimated_positions"], info["true_positions"])
    np.testing.assert_array_equal(info["position_std"], 0.0)
    none = make(estimator="none")
    _, info = none.reset(seed=2)
    np.testing.assert_array_equal(info["estimated_positions"], info["nominal_positions"])


def test_fixed_position_filter_tracks_the_pose_of_a_kinematic_log():
    geometry = CasterGeometry()
    true = np.array([(0.5, 0.3), (-0.5, 0.3), (-0.5, -0.3), (0.5, -0.3)])
    run = simulate_log(geometry, true, duration=10.0, sensors=SensorSpec(), seed=4)
    noise = NoiseModel()
    est = FixedPositionFilter(geometry, true, noise, initial_pose=run.true_pose[0])
    errors = []
    for k, t in enumerate(run.log.t):
        est.predict(run.log.encoders[k], t - run.log.t[k - 1] if k else 0.0)
        pose = run.log.pose[k]
        est.update(None if np.isnan(pose[0]) else pose)
        errors.append(est.pose - run.true_pose[k])
        if k:  # the odometry twist is eq. (1)'s least squares through the fixed positions
            rates, phi = encoder_rates(run.log.encoders[k - 1], run.log.encoders[k], 0.01,
                                       noise.steering_offset)
            expected = twist_from_joint_rates(geometry, true, phi, rates)
            np.testing.assert_allclose(est.twist, expected, rtol=1e-9, atol=1e-12)
    errors = np.abs(np.array(errors))
    errors[:, 2] = np.abs(np.remainder(errors[:, 2] + np.pi, 2 * np.pi) - np.pi)
    # filtered pose: within 4 sigma of the 5 mm / 0.3 deg pose sensor (it averages, odometry
    # with the true positions only adds quantisation noise)
    assert errors[:, :2].max() < 4 * noise.pose_position_std
    assert errors[:, 2].max() < 4 * noise.pose_heading_std
    assert est.rejected == 0


def test_bad_actions_raise_and_out_of_range_is_clipped():
    env = make()
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(np.zeros(8))
    env.reset(seed=0)
    bad = np.zeros(8)
    bad[5] = np.nan
    with pytest.raises(ValueError, match="non-finite value nan at index 5"):
        env.step(bad)
    bad[5] = -np.inf
    with pytest.raises(ValueError, match="at index 5"):
        env.step(bad)
    with pytest.raises(ValueError, match=r"action must have shape \(8,\), got \(2, 4\)"):
        env.step(np.zeros((2, 4)))
    big = np.array([3.0, -2.0, 0.5, 1.0, -1.0, 0.0, 7.0, -0.2])
    *_, info = env.step(big)
    np.testing.assert_allclose(info["wheel_commands"].ravel(), np.clip(big, -1, 1) * 40.0)


def test_bad_reset_options_raise_clearly():
    env = make()
    with pytest.raises(ValueError, match="unknown reset option 'goal_pose'; allowed: goal"):
        env.reset(options={"goal_pose": (0, 0, 0)})
    with pytest.raises(ValueError, match=r"reset option goal must have shape \(3,\)"):
        env.reset(options={"goal": (0.0, 0.0)})
    with pytest.raises(ValueError, match="reset option goal has a non-finite value"):
        env.reset(options={"goal": (0.0, np.nan, 0.0)})
    with pytest.raises(ValueError, match="goal must lie within arena_radius"):
        env.reset(options={"goal": (5.0, 0.0, 0.0)})
    nominal = np.array([(0.5, 0.3), (-0.5, 0.3), (-0.5, -0.3), (0.5, -0.3)])
    outside = nominal.copy()
    outside[1] = (-0.65, 0.3)
    with pytest.raises(ValueError, match=r"true caster 1 at \(-0.6500, 0.3000\) m is outside"):
        env.reset(options={"true_positions": outside})
    overlap = nominal.copy()
    overlap[2] = (-0.45, 0.3)
    with pytest.raises(ValueError, match="true casters 1 and 2 overlap"):
        env.reset(options={"true_positions": overlap})
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(8))  # a failed reset leaves no episode to step


def test_success_terminates_with_the_bonus():
    env = make()
    _, info = env.reset(seed=5)
    _, info = env.reset(seed=5, options={"goal": info["pose"]})
    _, reward, terminated, truncated, info = env.step(np.zeros(8, dtype=np.float32))
    assert terminated and not truncated and info["is_success"]
    terms = info["reward_terms"]
    assert terms["success"] == 1.0 and terms["out_of_arena"] == 0.0
    assert reward == pytest.approx(total_reward(terms, env.unwrapped.config.reward_weights))


def test_leaving_the_arena_terminates_with_the_penalty():
    env = make(action_mode="twist", estimator="oracle", arena_radius=0.3, goal_distance=(0.1, 0.2))
    env.reset(seed=0)
    forward = np.array([1.0, 0.0, 0.0], dtype=np.float32)  # 0.5 m/s: out of 0.3 m within 1-2 s
    for _ in range(200):
        _, reward, terminated, truncated, info = env.step(forward)
        if terminated:
            break
    assert terminated and not info["is_success"]
    assert info["reward_terms"]["out_of_arena"] == 1.0 and reward < 0


def test_time_limit_truncates():
    env = gym.make(ENV_ID, max_episode_steps=3)
    env.reset(seed=0)
    flags = [env.step(np.zeros(8, dtype=np.float32))[3] for _ in range(3)]
    assert flags == [False, False, True]


def test_twist_action_realises_the_commanded_twist_with_true_positions():
    env = make(action_mode="twist", estimator="oracle")
    env.reset(seed=3)
    command = np.array([0.4, -0.2, 0.3])  # fractions of (0.5, 0.5, 1.0)
    twists = []
    for _ in range(50):
        env.step(command.astype(np.float32))
        twists.append(env.unwrapped.world.twist)
    achieved = np.mean(twists[25:], axis=0)  # after 0.5 s of casters swinging into line
    # wheel-ground contact is friction-limited and the motors are servos: a few percent of
    # the full-scale twist is what slip and servo lag leave
    np.testing.assert_allclose(achieved, command * [0.5, 0.5, 1.0], atol=0.05)


def test_random_outline_is_seeded_per_episode():
    env = make(shape="random")
    area = []
    for seed in (0, 0, 1):
        env.reset(seed=seed)
        area.append(env.unwrapped._vertices_now.copy())
    np.testing.assert_array_equal(area[0], area[1])
    assert area[0].shape != area[2].shape or not np.array_equal(area[0], area[2])


def test_pickle_and_deepcopy_continue_the_episode_exactly():
    env = make()
    env.reset(seed=8)
    env.action_space.seed(8)
    for _ in range(7):
        env.step(env.action_space.sample())
    clones = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    action = env.action_space.sample()
    expected = env.step(action)
    for clone in clones:
        got = clone.step(action)
        np.testing.assert_array_equal(got[0], expected[0])
        assert got[1] == expected[1]
        np.testing.assert_array_equal(got[4]["pose"], expected[4]["pose"])
    fresh = pickle.loads(pickle.dumps(make()))
    assert fresh.reset(seed=1)[0].shape == env.observation_space.shape


def test_sync_and_async_vector_envs_agree():
    fns = [lambda: gym.make(ENV_ID) for _ in range(2)]
    sync, vec = gym.vector.SyncVectorEnv(fns), gym.vector.AsyncVectorEnv(fns)
    try:
        obs_s, _ = sync.reset(seed=[0, 1])
        obs_a, _ = vec.reset(seed=[0, 1])
        np.testing.assert_array_equal(obs_s, obs_a)
        actions = np.random.default_rng(0).uniform(-1, 1, (5, 2, 8)).astype(np.float32)
        for a in actions:
            step_s, step_a = sync.step(a), vec.step(a)
            np.testing.assert_array_equal(step_s[0], step_a[0])
            np.testing.assert_array_equal(step_s[1], step_a[1])
    finally:
        sync.close()
        vec.close()


def test_sb3_subproc_vec_env_steps():
    # forked workers (training's forkserver ones, which import the registration through the
    # "caster_env:" prefix, are tested in agents/test_training.py)
    vec = SubprocVecEnv([lambda: gym.make(f"caster_env:{ENV_ID}") for _ in range(2)],
                        start_method="fork")
    try:
        vec.seed(0)
        obs = vec.reset()
        assert obs.shape == (2, 39) and obs.dtype == np.float32
        for _ in range(3):
            obs, rewards, dones, infos = vec.step(np.zeros((2, 8), dtype=np.float32))
        assert np.isfinite(rewards).all() and len(infos) == 2
        assert infos[0]["true_positions"].shape == (4, 2)
    finally:
        vec.close()


def test_reward_terms_are_pure_functions_of_the_outcome():
    outcome = StepOutcome(0.5, 0.4, [1.0, -1.0, 0.0, 0.0], [0.01] * 4, False, False)
    terms = reward_terms(outcome)
    assert terms == reward_terms(outcome)
    assert terms["progress"] == pytest.approx(0.1)
    assert terms["effort"] == pytest.approx(0.5)
    assert terms["slip"] == pytest.approx(0.01)
    assert terms["success"] == 0.0 and terms["out_of_arena"] == 0.0
    weights = EnvConfig().reward_weights
    assert total_reward(terms, weights) == pytest.approx(
        10.0 * 0.1 - 0.05 * 0.5 - 1.0 * 0.01)
    with pytest.raises(ValueError, match="unknown term 'speed'"):
        total_reward(terms, {"speed": 1.0})
    distance, heading = goal_error(np.array([0.0, 0.0, 3.0]), np.array([3.0, 4.0, -3.0]))
    assert distance == pytest.approx(5.0) and heading == pytest.approx(2 * math.pi - 6.0)


def test_reward_terms_of_many_envs_are_those_of_each_env_bit_for_bit():
    """The vector env's outcome (arrays with an env axis) gives each env's floats exactly."""
    rng = np.random.default_rng(0)
    rows = [StepOutcome(*rng.normal(size=2), rng.uniform(-1, 1, 8).tolist(),
                        rng.uniform(0, 0.1, 8).tolist(), bool(k % 2), bool(k % 3 == 0))
            for k in range(5)]
    batch = StepOutcome(*(np.array(column) for column in zip(*rows, strict=True)))
    weights = EnvConfig().reward_weights
    terms = reward_terms(batch)
    for k, row in enumerate(rows):
        single = reward_terms(row)
        assert {name: float(value[k]) for name, value in terms.items()} == single
        assert total_reward(terms, weights)[k] == total_reward(single, weights)
