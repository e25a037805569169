"""Resolved-rate control: the twist law, the eq. (2) mapping with common-ratio scaling, the action
formats, and in the physics world: goals reached from random and adverse link angles."""

import math

import gymnasium as gym
import numpy as np
import pytest

import caster_env
from agents.evaluation import episode_seeds, run_episode
from agents.observation import ObservationLayout
from agents.resolved_rate import ResolvedRateAgent
from caster_env.config import EnvConfig
from estimation.kinematics import CasterGeometry, pivot_velocities, stacked_inverse_jacobian

GEOMETRY = CasterGeometry()
POSITIONS = np.array([[0.5, 0.3], [-0.5, 0.3], [-0.5, -0.3], [0.5, -0.3]])


def agent(**kwargs) -> ResolvedRateAgent:
    settings = {"max_wheel_speed": 40.0, "control_dt": 0.02, **kwargs}
    return ResolvedRateAgent(GEOMETRY, 4, **settings)


def test_twist_points_at_the_goal_and_respects_every_limit() -> None:
    ctrl = agent(max_speed=0.4, max_yaw_rate=1.0, max_acceleration=2.0,
                 max_angular_acceleration=4.0, position_gain=3.0, heading_gain=3.0)
    rng = np.random.default_rng(0)
    error = rng.uniform(-1.0, 1.0, (200, 2)) * rng.uniform(0.0, 1.0, (200, 1)) ** 3
    heading = rng.uniform(-math.pi, math.pi, 200)
    current = rng.uniform(-0.5, 0.5, (200, 3))
    twist = ctrl.desired_twist(error, heading, current)
    step = 0.02 * np.array([2.0, 4.0])  # largest change per control step [m/s, rad/s]
    assert np.all(np.hypot(*(twist[:, :2] - current[:, :2]).T) <= step[0] + 1e-12)
    assert np.all(np.abs(twist[:, 2] - current[:, 2]) <= step[1] + 1e-12)
    # without the acceleration limit: towards the goal, saturated, proportional near the goal
    ctrl_free = agent(max_acceleration=1e9, max_angular_acceleration=1e9)
    free = ctrl_free.desired_twist(error, heading, current)
    speed, distance = np.hypot(*free[:, :2].T), np.hypot(*error.T)
    cosine = np.sum(free[:, :2] * error, axis=1) / np.maximum(speed * distance, 1e-300)
    assert np.all(cosine[distance > 1e-9] > 1 - 1e-12)
    assert np.all(speed <= 0.4 + 1e-12) and np.all(np.abs(free[:, 2]) <= 1.0 + 1e-12)
    assert np.all(speed <= 3.0 * distance + 1e-12)
    assert np.all(np.abs(free[:, 2]) <= 3.0 * np.abs(heading) + 1e-12)
    assert np.all(np.sign(free[:, 2]) == np.sign(heading))
    far = distance > 0.5  # beyond the braking distance v^2 / (2 braking) = 0.08 m: full speed
    assert np.allclose(speed[far], 0.4)


def test_wheel_rates_realise_the_twist_with_eq2() -> None:
    # With a vanishing control step the mid-step link angle is the measured one (it moves by
    # phi_dot dt / 2 < 1e-11 rad here, far below rtol), so the rates
    # must be eq. (2)'s wheel rows exactly while no wheel reaches its limit.
    ctrl = agent(control_dt=1e-12, max_swivel_rate=1e9)
    phi = np.array([0.3, -2.0, 1.2, 3.0])
    twist = np.array([0.05, -0.02, 0.1])
    rates, scale = ctrl.wheel_rates(twist, POSITIONS, phi)
    expected = (stacked_inverse_jacobian(GEOMETRY, POSITIONS, phi) @ twist).reshape(4, 3)[:, :2]
    assert scale == 1.0
    np.testing.assert_allclose(rates, expected, rtol=1e-9)


def test_common_ratio_scaling_keeps_the_twist_direction() -> None:
    ctrl = agent(control_dt=1e-12, max_swivel_rate=1e9, wheel_speed_fraction=0.9)
    phi = np.array([0.3, -2.0, 1.2, 3.0])
    twist = np.array([1.5, -0.8, 3.0])  # far beyond what 40 rad/s wheels can roll
    rates, scale = ctrl.wheel_rates(twist, POSITIONS, phi)
    assert 0 < scale < 1
    assert np.abs(rates).max() == pytest.approx(0.9 * 40.0)
    # the wheel rows of eq. (2) determine the twist (2N = 8 equations, 3 unknowns)
    jinv = stacked_inverse_jacobian(GEOMETRY, POSITIONS, phi)
    wheels = np.delete(jinv, np.s_[2::3], axis=0)
    realised, *_ = np.linalg.lstsq(wheels, rates.ravel(), rcond=None)
    np.testing.assert_allclose(realised, scale * twist, rtol=1e-9)


def test_swivel_limit_slows_the_twist_while_a_link_turns() -> None:
    # A link across its pivot's motion must swivel at |v_P| / s; the twist is cut to keep
    # phi_dot within max_swivel_rate, in the twist's direction.
    ctrl = agent(max_swivel_rate=2.0, control_dt=1e-12)
    twist = np.array([0.3, 0.0, 0.0])
    across = np.full(4, math.pi / 2)  # every link perpendicular to x
    rates, scale = ctrl.wheel_rates(twist, POSITIONS, across)
    phi_dot = (stacked_inverse_jacobian(GEOMETRY, POSITIONS, across) @ (scale * twist))[2::3]
    assert np.abs(phi_dot).max() == pytest.approx(2.0)
    trailing = np.full(4, math.pi)  # already trailing the motion: no swivel, no cut
    assert ctrl.wheel_rates(twist, POSITIONS, trailing)[1] == 1.0


@pytest.mark.parametrize("mode", ["wheels", "twist"])
def test_actions_single_and_batched(mode: str) -> None:
    cfg = EnvConfig(action_mode=mode, estimator="oracle")
    ctrl = ResolvedRateAgent.from_config(cfg)
    env = gym.make(caster_env.ENV_ID, config=cfg)
    observations = np.stack([env.reset(seed=s)[0] for s in range(3)])
    batch, state = ctrl.predict(observations, state=None, episode_start=np.ones(3, bool))
    assert state is None
    assert batch.shape == (3, cfg.action_size) and batch.dtype == np.float32
    assert np.all(np.abs(batch) <= 1.0)
    for row, obs in zip(batch, observations, strict=True):
        single, _ = ctrl.predict(obs)
        np.testing.assert_array_equal(single, row)


def solve(config: dict, seeds: list[int], options=None) -> list:
    """Episodes of the controller; ``options(obs, info, cfg)`` makes reset options from a first
    reset of the same seed."""
    cfg = EnvConfig.from_mapping(config)
    env = gym.make(caster_env.ENV_ID, config=cfg)
    ctrl = ResolvedRateAgent.from_config(cfg)
    results = []
    for seed in seeds:
        opts = None if options is None else options(*env.reset(seed=seed), cfg)
        results.append(run_episode(ctrl, env, seed, options=opts))
    return results


@pytest.mark.parametrize("mode", ["wheels", "twist"])
def test_true_kinematics_reach_the_goal_from_random_link_angles(mode: str) -> None:
    # The env draws every link angle uniformly, so these start with links at random angles to the
    # motion. "Reliably": the benchmark's 100 episodes all succeed; a test allowing one failure in
    # six keeps room for a rare hard draw without accepting a controller that often fails.
    results = solve({"estimator": "oracle", "action_mode": mode}, episode_seeds(11, 6))
    assert sum(r.success for r in results) >= 5
    assert all(r.time_to_goal < 6.0 for r in results if r.success)  # well inside the 10 s limit


@pytest.mark.parametrize("adverse", ["across", "leading"])
def test_no_stall_when_links_point_the_wrong_way(adverse: str) -> None:
    # Every link starts across (90 deg) or ahead of (180 deg off trailing) the motion its pivot
    # needs first; the casters must swivel on the way (eq. (2)'s phi_dot) and still get there.
    def options(obs, info, cfg):
        layout = ObservationLayout.from_config(cfg)
        batch, _ = layout.batch(obs)
        error = layout.goal_error(batch)[0]
        heading = layout.heading_error(batch)[0]
        pivot = pivot_velocities(info["true_positions"], [*error, 0.3 * heading])
        trailing = np.arctan2(-pivot[:, 1], -pivot[:, 0])
        return {"initial_phi": trailing + (math.pi / 2 if adverse == "across" else math.pi)}

    results = solve({"estimator": "oracle"}, episode_seeds(3, 3), options)
    assert all(r.success for r in results)


@pytest.mark.parametrize("estimator", ["coupled", "decentralized", "steering"])
def test_every_online_estimate_drives_to_the_goal(estimator: str) -> None:
    # The controller's feedback is the estimator's pose and twist while the casters are driven:
    # each estimator's twist must be the object's (a sliding module's own yaw rate, times its
    # lever arm, is not), so the controller reaches its goals with any of them, allowing one
    # hard draw in six as above.
    results = solve({"estimator": estimator}, episode_seeds(11, 6))
    assert sum(r.success for r in results) >= 5
