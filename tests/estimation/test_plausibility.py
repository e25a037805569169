"""The plausibility check: each unit or wiring mistake named with its figure, and no false alarm
on logs that are what their geometry says (whatever their motion, sensor faults or placement)."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from estimation.base import NoiseModel
from estimation.kinematics import CasterGeometry
from estimation.logio import CalibrationLog
from estimation.plausibility import (
    SCALE_TOLERANCE,
    ImplausibleLog,
    check_plausible,
    far_from_nominal,
    module_fit,
)
from estimation.simulate import SensorSpec, displaced_positions, simulate_log

GEOMETRY = CasterGeometry()
NOMINAL = np.array([[0.5, 0.3], [-0.5, 0.3], [-0.5, -0.3], [0.5, -0.3]])


@functools.cache
def run(seed: int = 0, trajectory: str = "push-turning", n: int = 4, duration: float = 20.0,
        outliers: float = 0.0, dropouts: float = 0.0, scale: float | None = None):
    nominal = _layout(n)
    true = (nominal * scale if scale is not None
            else displaced_positions(nominal, 0.07, np.random.default_rng(seed)))
    sensors = SensorSpec(outlier_probability=outliers, outlier_scale=0.5,
                         dropout_probability=dropouts)
    return simulate_log(GEOMETRY, true, duration=duration, trajectory=trajectory,
                        sensors=sensors, seed=seed), nominal


def _layout(n: int) -> np.ndarray:
    angle = np.linspace(0, 2 * np.pi, n, endpoint=False) + 0.4
    return np.column_stack([0.6 * np.cos(angle), 0.4 * np.sin(angle)])


def refusal(log: CalibrationLog, geometry: CasterGeometry = GEOMETRY,
            nominal: np.ndarray = NOMINAL) -> str:
    with pytest.raises(ImplausibleLog) as info:
        check_plausible(log, geometry, nominal)
    message = str(info.value)
    assert "\n" not in message
    return message


@pytest.mark.parametrize(("case", "options"), [
    ("push-turning, N = 4", {}),
    ("push-turning, N = 1", {"n": 1}),
    ("push-turning, N = 2", {"n": 2}),
    ("push-turning, N = 6", {"n": 6, "seed": 1}),
    ("swerving", {"trajectory": "swerving", "seed": 2}),
    ("a steady half circle", {"trajectory": "semicircle", "seed": 3}),
    ("the paper's S-turn", {"trajectory": "paper"}),
    ("no turning at all", {"trajectory": "translation", "duration": 10.0}),
    ("10 % outliers of 0.5 m, half the samples dropped",
     {"outliers": 0.1, "dropouts": 0.5, "seed": 1}),
    ("casters at (0.3, 0.4) of nominal, 20-40 cm off", {"trajectory": "paper", "scale": 0.35}),
])
def test_no_false_alarm(case: str, options: dict) -> None:
    sim, nominal = run(**options)
    fit = check_plausible(sim.log, GEOMETRY, nominal)
    if fit is not None:
        assert np.all(fit.fits), case


def test_the_module_fit_finds_unit_scales_and_each_caster() -> None:
    sim, nominal = run()
    fit = module_fit(sim.log, GEOMETRY)
    # the scales are 1 but for the noise (a fraction of the tolerance), the positions within
    # 5 of their standard deviations of the truth (each module against the 5 mm sensor)
    assert np.all(np.abs(fit.travel - 1) < SCALE_TOLERANCE / 3)
    assert np.all(np.abs(fit.yaw - 1) < SCALE_TOLERANCE / 3)
    distance = np.linalg.norm(fit.positions - sim.true_positions, axis=1)
    assert np.all(distance < 5 * np.sqrt(2) * fit.position_std)
    # what is left is the sensor's noise: about 2 sigma per window (two samples, two axes)
    noise = NoiseModel()
    assert np.all(fit.residual < 1.5 * 2 * noise.pose_position_std)


def scaled(log: CalibrationLog, joints: float = 1.0, heading: float = 1.0,
           position: float = 1.0) -> CalibrationLog:
    pose = log.pose.copy()
    pose[:, :2] *= position
    pose[:, 2] *= heading
    return CalibrationLog(t=log.t, encoders=log.encoders * joints, pose=pose)


def test_unit_mistakes_are_named_by_the_reading_that_fits() -> None:
    log = run()[0].log
    degree = 180 / math.pi
    assert refusal(scaled(log, degree, degree)).startswith("the log's angles look like degrees")
    assert refusal(scaled(log, joints=degree)).startswith("the joint angles look like degrees")
    assert refusal(scaled(log, heading=degree)).startswith("Phi looks like degrees")
    assert refusal(scaled(log, 1 / degree, 1 / degree)).startswith(
        "the log's angles look like radians")
    message = refusal(scaled(log, position=1000.0))
    assert message.startswith("x and y look like millimetres") and "0.001" in message
    counts = CalibrationLog(t=log.t, encoders=np.floor(log.encoders * 2000 / (2 * math.pi)),
                            pose=log.pose)
    message = refusal(counts)
    assert "raw encoder counts" in message
    found = float(message.split("about ")[1].split(" per")[0])
    assert found == pytest.approx(2000, rel=0.02)


def test_wiring_and_geometry_mistakes_are_named() -> None:
    sim, nominal = run()
    log = sim.log
    enc = log.encoders.copy()
    enc[:, [6, 7]] = log.encoders[:, [7, 6]]
    message = refusal(CalibrationLog(t=log.t, encoders=enc, pose=log.pose), nominal=nominal)
    assert message.startswith("the theta_L and theta_R columns of caster 2 look swapped")
    message = refusal(scaled(log, heading=-1.0), nominal=nominal)
    assert message.startswith("Phi turns the other way")
    radius = CasterGeometry(wheel_radius=0.04)
    message = refusal(log, radius, nominal)
    assert message.startswith("wheel_radius = 0.04 m does not fit")
    assert "about 0.025 m would fit" in message
    half_track = CasterGeometry(link_angle=math.pi / 8)
    assert "the half track l sin(alpha)" in refusal(log, half_track, nominal)
    # the caster columns follow another order than the nominal list
    order = np.array([1, 0, 2, 3])
    message = refusal(log, nominal=nominal[order])
    assert message.startswith("the caster columns do not follow the geometry's nominal order")
    message = refusal(log, nominal=1000 * nominal)
    assert message.startswith("the nominal positions look like millimetres")


def test_t_in_milliseconds() -> None:
    log = run()[0].log
    message = refusal(CalibrationLog(t=1000 * log.t, encoders=log.encoders, pose=log.pose))
    assert message.startswith("t looks like milliseconds") and "median 10 apart" in message


def test_a_caster_far_from_its_nominal_is_a_warning_not_an_error() -> None:
    sim, nominal = run(trajectory="paper", scale=0.2)  # casters 30-50 cm off nominal
    fit = check_plausible(sim.log, GEOMETRY, nominal)
    named = {int(w.split()[1]) for w in far_from_nominal(fit, nominal)}
    distance = np.linalg.norm(sim.true_positions - nominal, axis=1)
    far = 4 * NoiseModel().position_prior_std
    # the log places each caster to millimetres: those clearly beyond are named, not the others
    assert set(np.flatnonzero(distance > far + 0.01)) <= named
    assert named <= set(np.flatnonzero(distance > far - 0.01)) and named
    near, nominal = run()
    assert far_from_nominal(check_plausible(near.log, GEOMETRY, nominal), nominal) == []
