"""The kinematic model against an independent derivation from rigid-body motion."""

import math

import numpy as np
import pytest

from estimation.kinematics import (
    CasterGeometry,
    encoder_rates,
    integrate_pose,
    inverse_jacobian,
    module_headings,
    module_increment_step,
    module_increments,
    module_motion,
    module_motion_matrix,
    pivot_velocities,
    stacked_inverse_jacobian,
    twist_from_joint_rates,
    wrap_angle,
)


def _perp(v):
    return np.array([-v[1], v[0]])


def joint_rates_from_rigid_motion(geometry, a, b, phi, twist):
    """Joint rates from first principles, without eq. (2).

    The link rotates at ``w + phi_dot``; each wheel contact point is a point of the link.
    Rolling: its velocity along the link direction equals ``r * theta_dot``. No side slip: its
    velocity across the link direction is zero. Four linear equations in (theta_L_dot,
    theta_R_dot, phi_dot), one redundant; solved by least squares.
    """
    r, l, alpha = geometry.wheel_radius, geometry.link_length, geometry.link_angle
    vx, vy, w = twist
    v_pivot = np.array([vx, vy]) + w * _perp(np.array([a, b]))
    e = np.array([math.cos(phi), math.sin(phi)])
    n = _perp(e)
    rows, rhs = [], []
    for j, sign in enumerate((-1.0, 1.0)):  # L at phi - alpha, R at phi + alpha
        q = l * np.array([math.cos(phi + sign * alpha), math.sin(phi + sign * alpha)])
        # v_contact = v_pivot + (w + phi_dot) perp(q)
        # e . v_contact = r theta_dot_j
        row = np.zeros(3)
        row[j] = r
        row[2] = -e @ _perp(q)
        rows.append(row)
        rhs.append(e @ v_pivot + w * (e @ _perp(q)))
        # n . v_contact = 0
        rows.append(np.array([0.0, 0.0, n @ _perp(q)]))
        rhs.append(-(n @ v_pivot) - w * (n @ _perp(q)))
    sol, residual, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    return sol


def random_geometry(rng):
    return CasterGeometry(
        wheel_radius=rng.uniform(0.01, 0.1),
        link_length=rng.uniform(0.02, 0.2),
        link_angle=rng.uniform(0.1, 1.4),
    )


def test_inverse_jacobian_matches_rigid_body_derivation():
    rng = np.random.default_rng(0)
    for _ in range(200):
        geometry = random_geometry(rng)
        a, b = rng.uniform(-1, 1, 2)
        phi = rng.uniform(-math.pi, math.pi)
        twist = rng.normal(size=3)
        expected = joint_rates_from_rigid_motion(geometry, a, b, phi, twist)
        got = inverse_jacobian(geometry, a, b, phi) @ twist
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)


def test_inverse_jacobian_matches_finite_differences_of_contact_points():
    """Move the object along the twist for a tiny time and read the joint rates from geometry."""
    rng = np.random.default_rng(1)
    geometry = CasterGeometry()
    l, alpha, r = geometry.link_length, geometry.link_angle, geometry.wheel_radius
    h = 1e-6
    for _ in range(50):
        a, b = rng.uniform(-0.6, 0.6, 2)
        phi = rng.uniform(-math.pi, math.pi)
        twist = rng.normal(size=3)
        rates = inverse_jacobian(geometry, a, b, phi) @ twist
        # Object starts at the origin; after h its pose is integrate_pose(0, twist, h), O(h^3).
        pose1 = integrate_pose(np.zeros(3), twist, h)
        phi1 = phi + rates[2] * h
        heading = pose1[2]
        pivot0 = np.array([a, b])
        c, s = math.cos(heading), math.sin(heading)
        pivot1 = pose1[:2] + np.array([[c, -s], [s, c]]) @ pivot0
        for j, sign in enumerate((-1.0, 1.0)):
            ang0, ang1 = phi + sign * alpha, heading + phi1 + sign * alpha
            contact0 = pivot0 + l * np.array([math.cos(ang0), math.sin(ang0)])
            contact1 = pivot1 + l * np.array([math.cos(ang1), math.sin(ang1)])
            travel = contact1 - contact0
            e = np.array([math.cos(phi), math.sin(phi)])
            # rolling: distance along the wheel direction = r theta_dot h; no sideways travel
            assert travel @ e == pytest.approx(r * rates[j] * h, abs=1e-10)
            assert travel @ _perp(e) == pytest.approx(0.0, abs=1e-10)


def test_broadcasting_and_stacking():
    geometry = CasterGeometry()
    positions = np.array([[0.5, 0.3], [-0.5, 0.3], [-0.5, -0.3]])
    phi = np.array([0.1, -2.0, 3.0])
    stacked = stacked_inverse_jacobian(geometry, positions, phi)
    assert stacked.shape == (9, 3)
    for i in range(3):
        np.testing.assert_array_equal(
            stacked[3 * i : 3 * i + 3], inverse_jacobian(geometry, *positions[i], phi[i])
        )
    grid = inverse_jacobian(geometry, np.zeros((4, 1)), np.zeros((1, 5)), 0.3)
    assert grid.shape == (4, 5, 3, 3)


def test_odometry_recovers_the_twist_from_exact_rates():
    rng = np.random.default_rng(2)
    geometry = CasterGeometry()
    for n in (1, 3, 6):
        positions = rng.uniform(-0.6, 0.6, (n, 2))
        phi = rng.uniform(-math.pi, math.pi, n)
        twist = rng.normal(size=3)
        rates = stacked_inverse_jacobian(geometry, positions, phi) @ twist
        np.testing.assert_allclose(
            twist_from_joint_rates(geometry, positions, phi, rates), twist, atol=1e-12
        )
    with pytest.raises(ValueError, match="rates"):
        twist_from_joint_rates(geometry, positions, phi, np.zeros(5))


def test_module_motion_gives_pivot_velocity_and_yaw_rate_from_own_encoders():
    rng = np.random.default_rng(3)
    geometry = CasterGeometry()
    positions = rng.uniform(-0.6, 0.6, (5, 2))
    phi = rng.uniform(-math.pi, math.pi, 5)
    twist = rng.normal(size=3)
    rates = stacked_inverse_jacobian(geometry, positions, phi) @ twist
    pivot, yaw = module_motion(geometry, rates, phi)
    np.testing.assert_allclose(pivot, pivot_velocities(positions, twist), atol=1e-12)
    np.testing.assert_allclose(yaw, twist[2], atol=1e-12)
    linear = np.einsum("nij,nj->ni", module_motion_matrix(geometry, phi), rates.reshape(5, 3))
    np.testing.assert_allclose(linear[:, :2], pivot, atol=1e-12)
    np.testing.assert_allclose(linear[:, 2], yaw, atol=1e-12)


def test_pose_integration_is_exact_for_translation_and_second_order_for_turns():
    twist = np.array([0.3, -0.1, 0.0])
    np.testing.assert_allclose(
        integrate_pose([1.0, 2.0, 0.5], twist, 2.0),
        [
            1.0 + 2 * (0.3 * math.cos(0.5) + 0.1 * math.sin(0.5)),
            2.0 + 2 * (0.3 * math.sin(0.5) - 0.1 * math.cos(0.5)),
            0.5,
        ],
    )
    twist = np.array([0.4, 0.0, 0.8])
    horizon = 2.0
    radius = twist[0] / twist[2]
    exact = np.array(
        [
            radius * math.sin(twist[2] * horizon),
            radius * (1 - math.cos(twist[2] * horizon)),
            twist[2] * horizon,
        ]
    )

    def error(steps):
        pose = np.zeros(3)
        for _ in range(steps):
            pose = integrate_pose(pose, twist, horizon / steps)
        return np.linalg.norm(pose - exact)

    # midpoint heading: the global error falls 4x when the step halves
    assert error(40) / error(80) == pytest.approx(4.0, rel=0.05)


def test_encoder_rates_unwrap_steering_angle():
    prev = np.array([0.0, 0.0, math.pi - 0.01])
    cur = np.array([0.1, -0.1, -math.pi + 0.01])
    rates, phi_mid = encoder_rates(prev, cur, 0.1)
    np.testing.assert_allclose(rates, [[1.0, -1.0, 0.2]], atol=1e-12)
    assert abs(wrap_angle(phi_mid[0] - math.pi)) < 1e-12


@pytest.mark.parametrize(
    "field,value",
    [
        ("wheel_radius", 0.0),
        ("link_length", -1.0),
        ("link_angle", 0.0),
        ("link_angle", math.pi / 2),
        ("wheel_radius", float("nan")),
        ("link_length", "0.1"),
    ],
)
def test_geometry_rejects_bad_values_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        CasterGeometry(**{field: value})


def test_geometry_derived_sizes():
    g = CasterGeometry(wheel_radius=0.025, link_length=0.0566, link_angle=math.pi / 4)
    assert g.offset == pytest.approx(0.0566 / math.sqrt(2))
    assert g.half_track == pytest.approx(0.0566 / math.sqrt(2))


def test_module_increments_integrate_the_rigid_motion_over_an_interval():
    """Over any interval, D_i = integral (vx, vy) + (integral w)(-b_i, a_i) and dPhi = integral w.

    With 2^24 counts/rev the readings are exact to 4e-7 rad, so the remaining error is the
    trapezoid rule on the true twist (sampled at 100 Hz, smooth): well under 1e-6 m.
    """
    from estimation.simulate import SensorSpec, simulate_log

    geometry = CasterGeometry()
    positions = np.array([[0.45, 0.32], [-0.52, 0.27], [-0.49, -0.33], [0.51, -0.28]])
    run = simulate_log(
        geometry, positions, duration=4.0, sensors=SensorSpec(counts_per_rev=2**24), seed=3
    )
    rows = slice(150, 171)
    got = module_increments(geometry, run.log.encoders[rows], steering_offset=math.pi / 2**24)
    twist = run.true_twist[rows]
    integral = 0.5 * (twist[1:] + twist[:-1]).sum(axis=0) * 0.01
    expected = np.column_stack(
        [
            integral[0] - integral[2] * positions[:, 1],
            integral[1] + integral[2] * positions[:, 0],
            np.full(4, integral[2]),
        ]
    )
    np.testing.assert_allclose(got, expected, atol=2e-6)
    with pytest.raises(ValueError, match="readings"):
        module_increments(geometry, run.log.encoders[:1])


def test_module_increment_step_is_the_per_sample_term_of_module_increments():
    """The float fast path gives encoder_rates' numbers exactly (same operations) and sums to
    module_increments up to rounding (numpy may fuse the multiply-adds: 1e-15 of the size),
    also across the steering wrap."""
    rng = np.random.default_rng(5)
    geometry, offset = CasterGeometry(), math.pi / 4096
    readings = np.cumsum(rng.normal(0.0, 0.3, (7, 9)), axis=0)
    readings[:, 2::3] = wrap_angle(4.0 * readings[:, 2::3])  # steering crossing +-pi
    rates, phi = encoder_rates(readings[:-1], readings[1:], 1.0, offset)
    total = np.zeros(9)
    for k in range(6):
        moved, increments, phi_mid = module_increment_step(
            geometry, readings[k].tolist(), readings[k + 1].tolist(), offset)
        assert increments == rates.reshape(6, 9)[k].tolist()
        assert phi_mid == phi.reshape(6, 3)[k].tolist()
        total += moved
    np.testing.assert_allclose(total.reshape(3, 3), module_increments(geometry, readings, offset),
                               rtol=0, atol=1e-14)


def test_every_module_tells_the_heading_without_its_position(sim):
    # the telescoped sum of a module's yaw increments: the true heading change to the
    # quantisation of the two readings it ends in (r q / (2 d) ~ 0.5 mrad per wheel, q = 1.5 mrad
    # for the link: 2.5 mrad at worst; measured 1.7-1.9), however long the log, wherever the
    # module is
    run = sim(0)
    headings = module_headings(CasterGeometry(), run.log.encoders)
    true = np.unwrap(run.true_pose[:, 2]) - run.true_pose[0, 2]
    assert headings.shape == (run.log.t.size, 4)
    np.testing.assert_allclose(headings, np.broadcast_to(true[:, None], headings.shape),
                               atol=3e-3)
