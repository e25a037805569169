"""Every per-step fast path gives its readable reference's numbers: the angle wrap, the sensor
model, the steering rates of eq. (2), the contacts' slip and the steering estimator's compromise
and rows here (bit for bit where the twin does the same operations on Python floats); the pose
step and the module increments in ``estimation/test_paper.py`` and
``estimation/test_kinematics.py``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from caster_env import contacts
from caster_env.sensors import Encoders
from estimation.base import DrivenWheels, NoiseModel
from estimation.kinematics import (
    CasterGeometry,
    inverse_jacobian,
    steering_rate_floats,
    wrap_angle,
    wrap_angle_float,
)
from estimation.sensor_model import encoder_quantum, read_encoder_floats, read_encoders
from estimation.steering import (
    SteeringEstimator,
    SteeringInterval,
    SteeringRows,
    compromise_motion,
)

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


def _steering_estimator(n: int) -> SteeringEstimator:
    geometry = CasterGeometry(wheel_radius=0.03, link_length=0.05, link_angle=0.6)
    return SteeringEstimator(geometry, RNG.normal(size=(n, 2)), NoiseModel(driven=DrivenWheels()))


def _same_array(fast: np.ndarray, reference: np.ndarray) -> bool:
    """The same numbers in the same layout (numpy's sums follow the strides)."""
    return (fast.shape == reference.shape and fast.strides == reference.strides
            and fast.tobytes() == reference.tobytes())


@pytest.mark.parametrize("n", [3, 4, 7, 8])
def test_the_compromise_in_floats_is_compromise_motion_bit_for_bit(n):
    est = _steering_estimator(n)
    for _ in range(200):
        positions = RNG.normal(size=(n, 2)) * 10 ** RNG.uniform(-2.0, 1.0)
        D = RNG.normal(size=(n, 3)) * 10 ** RNG.uniform(-5.0, 0.0, size=(n, 3))
        A = RNG.normal(size=(n, 3, 3)) * 1e-4
        R = A @ A.transpose(0, 2, 1)
        fast, reference = est._compromise(D, positions, R), compromise_motion(D, positions, R)
        assert all(_same_array(f, r) for f, r in zip(fast, reference, strict=True))


@pytest.mark.parametrize(("n", "k"), [(3, 1), (4, 5), (7, 7), (4, 9), (8, 5)])
def test_the_steering_rows_in_floats_are_steering_rows_of_bit_for_bit(n, k):
    est = _steering_estimator(n)
    for _ in range(100):
        est._span = 0.02 * k
        samples = RNG.normal(size=(k, n, 3)) * 1e-3
        phi = RNG.uniform(-3.0, 3.0, (k, n))
        normals = np.stack([-np.sin(phi), np.cos(phi)], axis=-1)
        G = np.zeros((n, 3, 3))
        G[:, :, :2] = RNG.normal(size=(n, 3, 2))
        residual = RNG.normal(size=(n, 2)) * 1e-4
        interval = SteeringInterval(samples.sum(axis=0), np.zeros((n, 3, 3)), samples, normals,
                                    normals.mean(axis=0), np.zeros(n))
        shifts, kn = samples[:, None], normals[:, None]
        rows = SteeringRows.of(G[None], (shifts[..., 0], shifts[..., 1]), (kn[..., 0], kn[..., 1]),
                               interval.normal[None], residual[None], np.full((1, 1), est._span),
                               est.geometry.offset, est.noise.counts_per_rev, est.model,
                               est.dim_x + 3)
        variance, H, terms = est._rows_of(interval, G, residual)
        assert _same_array(variance, rows.variance[0]) and _same_array(H, rows.H[0])
        reference = [*(a[0].tolist() for a in (rows.base, rows.bx, rows.by, rows.nx, rows.ny)),
                     rows.fitted[0].tolist(), float(rows.slip[0, 0])]
        assert repr(terms) == repr(reference)  # repr: -0.0 and 0.0 apart
        # the linearisation at a point, the modules in use only
        z = RNG.normal(size=est.dim_x + 3) * 0.1
        used = np.flatnonzero(RNG.uniform(size=n) < 0.8)
        h, Hu = est._linearised(H, terms, z, used)
        h_ref, H_ref = (a[0] for a in rows.linearised(z[None]))
        assert _same_array(h, h_ref[used]) and _same_array(Hu, H_ref[used])
