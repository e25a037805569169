"""Every default shared across the project comes from its one home, estimation/defaults.py: the
env config, the simulators, the sensors, the world and the estimators' noise model agree."""

from __future__ import annotations

import inspect
import math

import numpy as np

from caster_env.config import EnvConfig
from caster_env.operator import ScriptedPusher
from caster_env.recording import record
from caster_env.sensors import Encoders, PoseSensor
from caster_env.shapes import named_shape
from caster_env.world_spec import WorldSpec
from estimation import defaults
from estimation.base import NoiseModel
from estimation.kinematics import CasterGeometry
from estimation.sensor_model import SensorSpec
from estimation.simulate import simulate_log


def default(callable_, name: str) -> object:
    return inspect.signature(callable_).parameters[name].default


def test_the_env_config_takes_the_shared_defaults() -> None:
    config = EnvConfig()
    assert (config.wheel_radius, config.link_length, config.link_angle) == (
        defaults.WHEEL_RADIUS, defaults.LINK_LENGTH, defaults.LINK_ANGLE)
    assert (config.counts_per_rev, config.pose_rate, config.pose_position_std,
            config.pose_heading_std, config.pose_outlier_scale) == (
        defaults.COUNTS_PER_REV, defaults.POSE_RATE, defaults.POSE_POSITION_STD,
        defaults.POSE_HEADING_STD, defaults.POSE_OUTLIER_SCALE)
    assert (config.shape_size, config.mass, config.link_mass, config.n_casters) == (
        defaults.OBJECT_SIZE, defaults.OBJECT_MASS, defaults.LINK_MASS, defaults.N_CASTERS)
    assert (config.mu, config.max_wheel_speed, config.max_wheel_torque, config.physics_rate) == (
        defaults.FRICTION, defaults.MAX_WHEEL_SPEED, defaults.MAX_WHEEL_TORQUE,
        defaults.PHYSICS_RATE)
    assert (config.placement_error, config.success_distance, config.success_angle) == (
        defaults.PLACEMENT_ERROR, defaults.SUCCESS_DISTANCE, defaults.SUCCESS_ANGLE)
    # the env's prior is the placement's own spread: a uniform offset in a disc of radius R has
    # R / 2 per coordinate
    assert config.position_prior_std is None
    assert config.prior_std == defaults.PLACEMENT_ERROR / 2


def test_the_sensors_the_world_and_the_simulators_take_them_too() -> None:
    spec = SensorSpec()
    assert (spec.encoder_rate, spec.counts_per_rev, spec.pose_rate, spec.pose_position_std,
            spec.pose_heading_std, spec.outlier_scale) == (
        defaults.ENCODER_RATE, defaults.COUNTS_PER_REV, defaults.POSE_RATE,
        defaults.POSE_POSITION_STD, defaults.POSE_HEADING_STD, defaults.POSE_OUTLIER_SCALE)
    assert Encoders().counts_per_rev == defaults.COUNTS_PER_REV
    sensor = PoseSensor()
    assert (sensor.rate, sensor.position_std, sensor.heading_std, sensor.outlier_scale) == (
        defaults.POSE_RATE, defaults.POSE_POSITION_STD, defaults.POSE_HEADING_STD,
        defaults.POSE_OUTLIER_SCALE)
    geometry = CasterGeometry()
    assert (geometry.wheel_radius, geometry.link_length, geometry.link_angle) == (
        defaults.WHEEL_RADIUS, defaults.LINK_LENGTH, defaults.LINK_ANGLE)
    world = WorldSpec(named_shape("rectangle"), [[0.4, 0.2], [-0.4, 0.2], [0.0, -0.25]])
    assert (world.mass, world.link_mass, world.mu, world.max_wheel_speed,
            world.max_wheel_torque) == (defaults.OBJECT_MASS, defaults.LINK_MASS,
                                        defaults.FRICTION, defaults.MAX_WHEEL_SPEED,
                                        defaults.MAX_WHEEL_TORQUE)
    assert math.isclose(1 / world.physics_dt, defaults.PHYSICS_RATE)
    assert np.ptp(named_shape("rectangle"), axis=0).tolist() == list(defaults.OBJECT_SIZE)
    assert default(ScriptedPusher, "mass") == defaults.OBJECT_MASS
    assert default(ScriptedPusher, "duration") == defaults.LOG_DURATION
    assert default(simulate_log, "duration") == defaults.LOG_DURATION
    assert (default(record, "duration"), default(record, "n_casters"),
            default(record, "placement_error")) == (
        defaults.LOG_DURATION, defaults.N_CASTERS, defaults.PLACEMENT_ERROR)


def test_the_estimators_noise_model_agrees() -> None:
    # NoiseModel (estimation/base.py) still writes its own numbers: this keeps them the same
    noise = NoiseModel()
    assert (noise.counts_per_rev, noise.pose_position_std, noise.pose_heading_std,
            noise.position_prior_std) == (defaults.COUNTS_PER_REV, defaults.POSE_POSITION_STD,
                                          defaults.POSE_HEADING_STD, defaults.POSITION_PRIOR_STD)
