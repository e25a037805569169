"""The default hardware and task: one home for every default shared across the project, and the
limits of the simulators.

The caster module and the sensors are those of the paper's prototype (double-wheel casters with
4096-count encoders, an external pose sensor such as a ceiling camera or a laser scanner with
ICP); the object is a 1.2 m x 0.8 m table-sized rectangle. The kinematic model
(:class:`~estimation.kinematics.CasterGeometry`), the sensor model
(:class:`~estimation.sensor_model.SensorSpec`), the simulators (:mod:`estimation.simulate`,
``caster_env``), the env config (``caster_env.config.EnvConfig``) and the command line read
their defaults here, so changing one value here changes it everywhere. It imports nothing but
:mod:`math`, so reading it costs the command line's ``--help`` nothing.
"""

from __future__ import annotations

import math

# ---- the caster module -----------------------------------------------------------------------
WHEEL_RADIUS = 0.025  # r [m]
LINK_LENGTH = 0.0566  # l [m], steering axis to each wheel contact
LINK_ANGLE = math.pi / 4  # alpha [rad], half-angle between the two contacts

# ---- the sensors -----------------------------------------------------------------------------
ENCODER_RATE = 100.0  # [Hz], one log row per encoder sample
COUNTS_PER_REV = 4096  # [counts/rev] of every joint encoder
POSE_RATE = 10.0  # [Hz] of the external pose sensor
POSE_POSITION_STD = 0.005  # [m], its Gaussian noise on x and y
POSE_HEADING_STD = math.radians(0.3)  # [rad], its Gaussian noise on Phi
POSE_OUTLIER_SCALE = 0.3  # [m], size of a gross pose error (when outliers are asked for)

# ---- the object and its world ----------------------------------------------------------------
OBJECT_SIZE = (1.2, 0.8)  # [m], bounding box (length x, width y) of the named outlines
OBJECT_MASS = 30.0  # [kg]
LINK_MASS = 0.5  # [kg], each caster link with its wheels
N_CASTERS = 4
MAX_CASTERS = 8  # the most casters the world, the env and the command line take
FRICTION = 0.8  # wheel-ground friction coefficient mu
MAX_WHEEL_SPEED = 40.0  # [rad/s], motor speed limit
MAX_WHEEL_TORQUE = 2.0  # [N m], motor torque limit
PHYSICS_RATE = 500.0  # [Hz], physics substeps

# ---- placement, estimation and the task ------------------------------------------------------
PLACEMENT_ERROR = 0.06  # [m], largest offset of a true caster from its nominal position
POSITION_PRIOR_STD = 0.1  # [m], the estimators' prior std of each caster coordinate
LOG_DURATION = 30.0  # [s], length of a simulated calibration log
MAX_LOG_DURATION = 3600.0
"""Longest simulated log [s]: a log is simulated and held in memory whole (an hour is 360 000
rows at 100 Hz); a longer session is better recorded as several logs."""
SUCCESS_DISTANCE = 0.02  # [m], goal tolerance on the true position
SUCCESS_ANGLE = math.radians(2.0)  # [rad], goal tolerance on the true heading
