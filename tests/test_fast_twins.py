"""Every per-step fast path gives its readable reference's numbers: the angle wrap, the sensor
model, the steering rates of eq. (2) and the contacts' slip here (bit for bit where the twin does
the same operations on Python floats); the pose step and the module increments in
``estimation/test_paper.py`` and ``estimation/test_kinematics.py``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from caster_env import contacts
from caster_env.sensors import Encoders
from estimation.kinematics import (
    CasterGeometry,
    inverse_jacobian,
    steering_rate_floats,
    wrap_angle,
    wrap_angle_float,
)
from estimation.sensor_model import encoder_quantum, read_encoder_floats, read_encoders

RNG = np.random.default_rng(2024)
ANGLES = np.concatenate([
    RNG.uniform(-50.0, 50.0, 2000),
    [0.0, math.pi, -math.pi, 2 * math.pi, -2 * math.pi, 3 * math.pi, 1e-300, -1e-300, 1e6],
    np.nextafter(math.pi, 0.0) * np.array([1.0, -1.0]),
])


def test_the_one_wrap_in_floats_is_the_array_wrap_bit_for_bit():
    assert [wrap_angle_float(a) for a in ANGLES.tolist()] == wrap_angle(ANGLES).tolist()
    wrapped = wrap_angle(ANGLES)
    assert np.all((wrapped > -math.pi) & (wrapped <= math.pi))  # (-pi, pi]


@pytest.mark.parametrize("counts", [4096, 1000, 7])
def test_the_encoder_reading_in_floats_is_the_array_reading_bit_for_bit(counts):
    angles = RNG.uniform(-100.0, 100.0, size=(50, 12))
    fast = [read_encoder_floats(row, encoder_quantum(counts)) for row in angles.tolist()]
    assert fast == read_encoders(angles, counts).tolist()
    # the world's encoders read with the same model as the kinematic simulator
    world = Encoders(counts)
    for row in angles:
        assert world.read(row.reshape(-1, 3)).tolist() == read_encoders(row, counts).tolist()
        assert world.read_floats(row.tolist()).tolist() == read_encoders(row, counts).tolist()


@pytest.mark.parametrize("n", [1, 4, 8])
def test_the_steering_rates_in_floats_are_the_jacobians_third_row_bit_for_bit(n):
    geometry = CasterGeometry(wheel_radius=0.03, link_length=0.05, link_angle=0.6)
    for _ in range(200):
        a, b = RNG.uniform(-1.0, 1.0, size=(2, n))
        phi, twist = RNG.uniform(-10.0, 10.0, n), RNG.normal(size=3)
        reference = (inverse_jacobian(geometry, a, b, phi) @ twist)[:, 2]
        fast = steering_rate_floats(geometry, a.tolist(), b.tolist(), phi.tolist(), twist)
        assert fast == reference.tolist()


def test_the_slip_shortcut_is_the_contact_velocities_minus_the_rolling():
    n, r, d = 3, 0.025, 0.04
    links = [list(row) for row in RNG.normal(size=(n, 6))]
    omega = RNG.normal(scale=10.0, size=2 * n).tolist()
    directions, velocities = contacts.contact_motion(links, d)
    expected = [math.hypot(vx - r * omega[k] * directions[k // 2][0],
                           vy - r * omega[k] * directions[k // 2][1])
                for k, (vx, vy) in enumerate(velocities)]
    np.testing.assert_allclose(contacts.slips(links, omega, r, d), expected, rtol=1e-12)
