"""Recording a calibration log in the physics world: the object pushed by hand on free casters.

The world runs in passive mode (free-rolling casters at displaced positions), pushed by the
scripted operator (:class:`~caster_env.operator.ScriptedPusher`) along a scenario's path, as in
the paper's experiment; the encoders are sampled at the sensor model's encoder rate and the pose
sensor at its own (:class:`~estimation.sensor_model.SensorSpec`). The result is what a real
calibration run writes (:class:`~estimation.logio.CalibrationLog`), with the truth beside it.

Example::

    recording = record(seed=1, scenario="push-random")
    calibrate(recording.log, recording.geometry, recording.nominal)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from caster_env.operator import ScriptedPusher
from caster_env.physics import MAX_CASTERS, CasterWorld, WorldSpec
from caster_env.sensors import Encoders, PoseSensor
from caster_env.shapes import default_nominal, named_shape
from estimation import defaults
from estimation.kinematics import CasterGeometry, FloatArray, pivot_velocities, rotation
from estimation.logio import CalibrationLog
from estimation.sensor_model import SensorSpec
from estimation.simulate import displaced_positions

SCENARIOS = {"push-semicircle": "semicircle", "push-random": "random"}
"""Scenario name -> the operator's path (:data:`caster_env.operator.PATHS`)."""
MIN_DURATION = 1.0  # [s]
OBJECT = "rectangle"  # the outline pushed


@dataclass(frozen=True)
class Recording:
    """A simulated push: the log, the geometry and nominal layout, and the truth.

    Attributes:
        log: encoder rows and pose samples, as a real run writes them.
        geometry: caster dimensions.
        nominal: ``(N, 2)`` nominal positions [m] (what a user would write down).
        true_positions: ``(N, 2)`` where the casters really are [m].
        max_slip: largest true wheel slip seen [m/s].
    """

    log: CalibrationLog
    geometry: CasterGeometry
    nominal: FloatArray
    true_positions: FloatArray
    max_slip: float


def record(
    *,
    seed: int = 0,
    scenario: str = "push-semicircle",
    duration: float = defaults.LOG_DURATION,
    n_casters: int = defaults.N_CASTERS,
    placement_error: float = defaults.PLACEMENT_ERROR,
    pose_latency: float = 0.0,
    sensors: SensorSpec | None = None,
) -> Recording:
    """Run the passive world pushed by the scripted operator and sample the sensors.

    The casters start trailing the operator's first direction of motion, as they would after
    the operator lined the object up. One seed drives the placement, the path and the sensor
    noise (three independent streams).

    Args:
        seed: seed of the placement, the path and the sensor noise.
        scenario: one of :data:`SCENARIOS`.
        duration: length of the log [s], in [:data:`MIN_DURATION`,
            :data:`estimation.defaults.MAX_LOG_DURATION`].
        n_casters: casters under the default object (1 to 8).
        placement_error: largest distance of a true caster from its nominal place [m].
        pose_latency: age of each pose sample when it is logged [s].
        sensors: encoder rate and resolution, pose sensor rate and noise (default
            :class:`SensorSpec`'s).

    Raises:
        ValueError: a bad argument, naming it (a placement that puts a caster off the object
            included).
    """
    sensors = sensors if sensors is not None else SensorSpec()
    if scenario not in SCENARIOS:
        raise ValueError(f"scenario must be one of {', '.join(SCENARIOS)}, got {scenario!r}")
    if not (math.isfinite(duration) and MIN_DURATION <= duration <= defaults.MAX_LOG_DURATION):
        raise ValueError(f"duration must lie in [{MIN_DURATION:g}, {defaults.MAX_LOG_DURATION:g}] "
                         f"s, got {duration!r}")
    if isinstance(n_casters, bool) or not isinstance(n_casters, int) or not (
            1 <= n_casters <= MAX_CASTERS):
        raise ValueError(f"n_casters must be an integer in [1, {MAX_CASTERS}], got {n_casters!r}")
    if not (math.isfinite(placement_error) and placement_error >= 0):
        raise ValueError(f"placement_error must be a length >= 0 [m], got {placement_error!r}")
    placement_rng, path_rng, sensor_rng = np.random.default_rng(seed).spawn(3)
    geometry = CasterGeometry()
    vertices = named_shape(OBJECT)
    nominal = default_nominal(vertices, n_casters)
    true = displaced_positions(nominal, placement_error, placement_rng)
    pusher = ScriptedPusher(SCENARIOS[scenario], duration=duration, mass=defaults.OBJECT_MASS,
                            rng=path_rng)
    pose0, velocity0 = pusher.reference(0.5)  # early motion, after the start of the ramp
    twist0 = np.concatenate([rotation(-pose0[2]) @ velocity0[:2], velocity0[2:]])
    start = pivot_velocities(true, twist0)
    try:
        spec = WorldSpec(vertices, true, geometry, mass=defaults.OBJECT_MASS, passive=True,
                         initial_phi=np.arctan2(-start[:, 1], -start[:, 0]))
    except ValueError as exc:  # a displaced caster off the object or onto another one
        raise ValueError(f"placement_error {placement_error:g} m: {exc}") from None
    world = CasterWorld(spec)
    encoders = Encoders(sensors.counts_per_rev)
    sensor = PoseSensor(rate=sensors.pose_rate, position_std=sensors.pose_position_std,
                        heading_std=sensors.pose_heading_std, latency=pose_latency,
                        dropout_probability=sensors.dropout_probability,
                        outlier_probability=sensors.outlier_probability,
                        outlier_scale=sensors.outlier_scale, rng=sensor_rng)

    rows = int(round(duration * sensors.encoder_rate)) + 1
    dt = 1.0 / sensors.encoder_rate
    substeps = int(round(dt / spec.physics_dt))
    times = np.arange(rows) * dt
    readings = np.empty((rows, 3 * n_casters))
    poses = np.full((rows, 3), np.nan)
    max_slip = 0.0
    for k, t in enumerate(times):
        pose = world.pose
        readings[k] = encoders.read_floats(world.joint_angle_floats())
        measured = sensor.sample(t, pose)
        if measured is not None:
            poses[k] = measured
        if k + 1 < rows:
            world.step(None, substeps, pusher.wrench(t, pose, world.twist))
            max_slip = max(max_slip, float(world.slip.max()))
    log = CalibrationLog(t=times, encoders=readings, pose=poses)
    return Recording(log=log, geometry=geometry, nominal=nominal, true_positions=true,
                     max_slip=max_slip)
