"""The default (coupled) estimator inside ActiveCaster-v0, where the world is not the model.

The casters start at random link angles and slip while they swing into line; random wheel
commands make the modules fight and slip all the time; tyres creep under load. The estimator
must never diverge then (its encoders disagree: no position is learnt from them, the pose
follows the pose sensor, the uncertainty stays honest) and must converge once the motion is
clean. The truth is read from ``info`` here, in the test, never by the estimator.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import caster_env
from estimation.kinematics import stacked_inverse_jacobian, wrap_angle

CONFIG = caster_env.EnvConfig()  # the defaults the env runs with
N = CONFIG.n_casters
POSE_STD, HEADING_STD = CONFIG.pose_position_std, CONFIG.pose_heading_std  # [m], [rad]


def _run(seed: int, steps: int, action_of, **config) -> list[dict]:
    """``info`` of every step of one episode, the action computed from (obs, info, rng)."""
    env = gym.make(caster_env.ENV_ID, config={"estimator": "coupled", **config})
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    infos = []
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(action_of(obs, info, rng))
        infos.append(info)
        if terminated or truncated:
            break
    env.close()
    return infos


def _true_kinematics(twist: np.ndarray):
    """Wheel commands of eq. (2) with the TRUE positions (from info) and the measured steering
    angles (from the observation): what the casters can follow without slipping."""

    def action(obs, info, rng):
        phi = np.arctan2(obs[7 : 7 + 2 * N : 2], obs[8 : 8 + 2 * N : 2]).astype(float)
        jinv = stacked_inverse_jacobian(CONFIG.geometry, info["true_positions"], phi)
        return (jinv @ twist).reshape(-1, 3)[:, :2].ravel() / CONFIG.max_wheel_speed

    return action


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_wheel_commands_never_make_the_estimate_diverge(seed):
    # 3 s of uniformly random wheel commands: the modules fight and slip in every interval
    infos = _run(seed, 150, lambda obs, info, rng: rng.uniform(-1.0, 1.0, 2 * N))
    prior = CONFIG.prior_std
    for info in infos:
        error = info["estimated_positions"] - info["true_positions"]
        # nothing is learnt from encoders that disagree: the estimate stays within the prior
        # spread of the placement error (up to 6 cm) and its std says so
        assert np.abs(error).max() <= 3 * prior
        assert np.all(np.abs(error) <= 4.5 * info["position_std"])
        if info["pose_sample"]:
            # the pose follows the pose sensor: within a few sensor std right after a sample
            pose_error = info["estimated_pose"] - info["pose"]
            assert np.hypot(*pose_error[:2]) <= 5 * POSE_STD
            assert abs(wrap_angle(pose_error[2])) <= 5 * HEADING_STD


@pytest.mark.parametrize(
    ("seed", "twist"),
    [(0, (0.15, 0.05, 0.5)), (1, (0.15, 0.05, -0.5)), (2, (0.1, -0.1, 0.4)), (3, (0.2, 0.0, -0.3))],
)
def test_clean_turning_motion_converges_to_millimetres(seed, twist):
    # commanded from rest at full twist: the casters swing into line and slip for ~0.5 s,
    # then roll cleanly. Over the remaining ~9 s the relative layout follows from the encoders
    # (sub-mm) and the common offset from ~90 pose samples over a heading sweep of > 2 rad:
    # 5 mm / sqrt(90) ~ 0.5 mm per coordinate, so 3 mm is a bound with a wide margin for the
    # tyre creep of the world (the encoders under-count the yaw by up to ~0.5 %). The env's
    # default slip allowance (1 rad/s, for closed-loop driving with fighting casters) is
    # replaced by the kinematic-log default, which is what clean rolling warrants.
    infos = _run(seed, 500, _true_kinematics(np.array(twist)), slip_allowance=0.02)
    final = infos[-1]
    error = final["estimated_positions"] - final["true_positions"]
    assert final["time"] >= 9.9
    assert np.abs(error).max() <= 0.003
    assert np.all(np.abs(error) <= 4.5 * final["position_std"])


def test_a_late_pose_sensor_is_fused_at_its_capture_time():
    # 100 ms of sensor latency is 20 mm of motion at 0.2 m/s. Fused as current, the pose would
    # trail the object by those 20 mm (measured here: 21 mm at worst), and under a changing
    # twist the positions with it. The env tells the estimator its sensor's latency, so the same
    # clean motion converges as without it and the reported pose is that of now (3.0 mm)
    twist = np.array((0.2, 0.0, -0.3))
    infos = _run(3, 500, _true_kinematics(twist), slip_allowance=0.02, pose_latency=0.1)
    final = infos[-1]
    error = final["estimated_positions"] - final["true_positions"]
    assert np.abs(error).max() <= 0.003
    assert np.all(np.abs(error) <= 4.5 * final["position_std"])
    poses = np.array([i["pose"] for i in infos])
    lag = np.hypot(*(poses[5:, :2] - poses[:-5, :2]).T)  # 5 control steps: 100 ms
    pose_error = [np.hypot(*(i["estimated_pose"] - i["pose"])[:2]) for i in infos[250:]]
    assert min(lag[250:]) > 0.019 and max(pose_error) <= 3 * POSE_STD


def test_driving_with_the_estimate_ends_closer_to_the_truth_and_honest():
    """Closed loop: resolved-rate/estimated drives with the online estimate while its casters
    swing from random start angles and fight over the still-wrong positions; its wheel readings
    follow commands computed from that estimate. Over a few episodes (~2 s each) the estimate
    must end closer to the true positions than the nominal layout it started from, and its std
    must be honest: the pooled NEES of the 8 coordinates of 6 episodes within its chi-square
    99 % band."""
    from agents.registry import make_agent
    from estimation.consistency import average_interval

    agent, config = make_agent("resolved-rate/estimated", {})
    env = gym.make(caster_env.ENV_ID, config=config)
    estimated, nominal, squares = [], [], []
    for seed in range(6):
        obs, info = env.reset(seed=seed)
        agent.reset()
        done = False
        while not done:
            action, _ = agent.predict(obs)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        truth = info["true_positions"]
        estimated.append(np.linalg.norm(info["estimated_positions"] - truth, axis=1).max())
        nominal.append(np.linalg.norm(info["nominal_positions"] - truth, axis=1).max())
        squares.append((((info["estimated_positions"] - truth) / info["position_std"]) ** 2).sum())
    env.close()
    assert np.mean(estimated) < np.mean(nominal)
    low, high = average_interval(2 * N, len(squares), 0.99)
    assert low <= np.mean(squares) <= high
