"""Encoders quantise as docs/design.md says; the pose sensor keeps rate, noise, latency and
dropouts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from caster_env.sensors import Encoders, PoseSensor, PoseSensors


def test_encoders_floor_to_a_count_in_log_order():
    encoders = Encoders(counts_per_rev=4096)
    q = 2 * math.pi / 4096
    angles = np.array([[10.0001, -3.3, 0.4], [0.0, 7 * q + 1e-9, -3.0]])
    reading = encoders.read(angles)
    assert reading.shape == (6,)
    flat = angles.reshape(-1)
    assert np.all(reading <= flat) and np.all(flat - reading < q)
    assert np.allclose(reading / q, np.round(reading / q))  # whole counts
    assert reading[4] == pytest.approx(7 * q)


def test_encoders_wrap_the_link_angle():
    reading = Encoders().read(np.array([[0.0, 0.0, 3 * math.pi / 2]]))
    assert -math.pi < reading[2] <= math.pi
    assert reading[2] == pytest.approx(-math.pi / 2, abs=2 * math.pi / 4096)


def test_encoders_read_floats_is_read_of_the_flat_angles():
    rng = np.random.default_rng(3)
    angles = rng.uniform(-20.0, 20.0, (5, 3))
    encoders = Encoders(counts_per_rev=1000)
    assert np.array_equal(encoders.read_floats(angles.ravel().tolist()), encoders.read(angles))
    with pytest.raises(ValueError, match="3 per caster"):
        encoders.read_floats([0.0, 1.0])
    with pytest.raises(ValueError, match="finite"):
        encoders.read_floats([0.0, math.nan, 1.0])


@pytest.mark.parametrize("bad", [0, -5, 2.5, True])
def test_encoders_reject_bad_resolution(bad):
    with pytest.raises(ValueError, match="counts_per_rev"):
        Encoders(counts_per_rev=bad)


def _run(sensor: PoseSensor, seconds: float, pose_of_t, step: float = 0.01):
    out = []
    for k in range(int(round(seconds / step)) + 1):
        t = k * step
        out.append((t, pose_of_t(t), sensor.sample(t, pose_of_t(t))))
    return out


def test_pose_sensor_rate_and_noise():
    sensor = PoseSensor(rng=np.random.default_rng(1))
    still = np.array([0.3, -0.2, 3.1])
    samples = [(t, true, z) for t, true, z in _run(sensor, 200.0, lambda t: still) if z is not None]
    assert len(samples) == 2001  # t = 0, 0.1, ..., 200 at 10 Hz
    error = np.array([z - true for _, true, z in samples])
    error[:, 2] = np.angle(np.exp(1j * error[:, 2]))
    # sample standard deviation of n normal draws: relative standard error 1/sqrt(2n); 4 of those
    slack = 4 / math.sqrt(2 * len(samples))
    assert error[:, 0].std() == pytest.approx(0.005, rel=slack)
    assert error[:, 1].std() == pytest.approx(0.005, rel=slack)
    assert error[:, 2].std() == pytest.approx(math.radians(0.3), rel=slack)
    assert np.all(np.abs([z[2] for _, _, z in samples]) <= math.pi)


def test_pose_sensor_latency_reports_an_older_pose():
    speed, latency = 0.4, 0.25  # [m/s], [s]
    sensor = PoseSensor(position_std=0.0, heading_std=0.0, latency=latency,
                        rng=np.random.default_rng(2))
    samples = _run(sensor, 3.0, lambda t: np.array([speed * t, 0.0, 0.0]))
    measured = [(t, z) for t, _, z in samples if z is not None]
    assert measured[0][0] == pytest.approx(latency, abs=0.1)  # nothing older than the first pose
    for t, z in measured:
        assert z[0] == pytest.approx(speed * (t - latency), abs=1e-12)


def test_pose_sensor_dropouts_and_outliers():
    p_drop, p_out, scale = 0.3, 0.2, 0.3
    sensor = PoseSensor(dropout_probability=p_drop, outlier_probability=p_out, outlier_scale=scale,
                        position_std=0.001, rng=np.random.default_rng(3))
    samples = _run(sensor, 300.0, lambda t: np.zeros(3))
    due = 3001
    got = np.array([z for _, _, z in samples if z is not None])
    # binomial counts within 4 standard deviations
    assert abs(len(got) - due * (1 - p_drop)) < 4 * math.sqrt(due * p_drop * (1 - p_drop))
    gross = np.abs(got[:, 0]) > 0.1
    n = len(got)
    assert abs(gross.sum() - n * p_out) < 4 * math.sqrt(n * p_out * (1 - p_out))
    assert np.all(np.abs(got[gross, 0]) >= 0.5 * scale)


def test_pose_sensor_same_seed_same_samples():
    def run(seed: int) -> list:
        sensor = PoseSensor(dropout_probability=0.2, rng=np.random.default_rng(seed))
        return [z for _, _, z in _run(sensor, 5.0, lambda t: np.array([t, 0.0, 0.1 * t]))]

    a, b = run(7), run(7)
    assert [z is None for z in a] == [z is None for z in b]
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True) if x is not None)
    assert not all(np.array_equal(x, y) for x, y in zip(a, run(8), strict=True)
                   if x is not None and y is not None)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"rate": 0.0}, "rate"),
        ({"position_std": -1.0}, "position_std"),
        ({"heading_std": float("nan")}, "heading_std"),
        ({"latency": -0.1}, "latency"),
        ({"dropout_probability": 1.5}, "dropout_probability"),
        ({"outlier_probability": -0.1}, "outlier_probability"),
        ({"outlier_scale": -1.0}, "outlier_scale"),
        ({"rng": 42}, "rng"),
    ],
)
def test_pose_sensor_bad_values_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        PoseSensor(**kwargs)


def test_pose_sensor_rejects_time_going_back():
    sensor = PoseSensor(rng=np.random.default_rng(0))
    sensor.sample(1.0, np.zeros(3))
    with pytest.raises(ValueError, match="t must not decrease"):
        sensor.sample(0.5, np.zeros(3))


@pytest.mark.parametrize("latency", [0.0, 0.05])
def test_pose_sensors_of_many_envs_are_each_envs_pose_sensor(latency):
    """The batched sensors draw each env's numbers from its stream in its order: the samples,
    drops and outliers of each env's PoseSensor, bit for bit, envs started at different times."""
    spec = {"dropout_probability": 0.2, "outlier_probability": 0.3, "latency": latency}
    rng = np.random.default_rng(1)
    poses = rng.normal(size=(150, 3, 3))
    singles = [PoseSensor(**spec, rng=np.random.default_rng(10 + j)) for j in range(3)]
    batch = PoseSensors(3, **spec)
    batch.restart([0, 1, 2], [np.random.default_rng(10 + j) for j in range(3)])
    t = np.zeros(3)
    for step in range(150):
        if step == 40:  # env 1 starts a new episode
            singles[1] = PoseSensor(**spec, rng=np.random.default_rng(99))
            batch.restart([1], [np.random.default_rng(99)])
            t[1] = 0.0
        measured, arrived = batch.sample(t, poses[step])
        for j, sensor in enumerate(singles):
            expected = sensor.sample(float(t[j]), poses[step, j])
            assert arrived[j] == (expected is not None)
            if expected is not None:
                assert np.array_equal(measured[j], expected)
        t += 0.02
    assert arrived.dtype == bool
