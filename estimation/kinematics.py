"""Kinematic model of an object carried by N double-wheel casters: the one home of the model.

Conventions (docs/design.md section 3; Ohara, Lee, Okamoto, "Parameter Estimation Experiment and
Development of Decentralized Caster Modules", eqs. (1)-(4)):

* Object pose ``(x, y, Phi)`` in the world frame; object twist ``V = (vx, vy, w)`` in the
  object frame.
* Caster ``i`` has its steering axis at ``(a_i, b_i)`` in the object frame and link angle
  ``phi_i`` from the object x-axis to the vector steering axis -> axle centre. Its wheel contact
  points are ``(a, b) + l (cos(phi -+ alpha), sin(phi -+ alpha))`` (L: minus, R: plus), and a
  positive wheel rate rolls the contact point along ``(cos phi, sin phi)``.
* Caster offset ``s = l cos(alpha)``, half track ``d = l sin(alpha)``, wheel radius ``r``.

Joint rates of one caster are ordered ``(theta_L_dot, theta_R_dot, phi_dot)``; encoder readings
of N casters are a flat array ``(theta_L_0, theta_R_0, phi_0, theta_L_1, ...)``, the column
order of the calibration log (docs/design.md section 6).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from estimation import defaults

FloatArray = NDArray[np.float64]
_TAU = 2.0 * math.pi


@dataclass(frozen=True)
class CasterGeometry:
    """Dimensions of one double-wheel caster module (all modules are assumed identical).

    Args:
        wheel_radius: ``r`` [m], radius of both wheels.
        link_length: ``l`` [m], distance from the steering axis to each wheel contact point.
        link_angle: ``alpha`` [rad], half-angle between the two contact points seen from the
            steering axis, in (0, pi/2).
    """

    wheel_radius: float = defaults.WHEEL_RADIUS  # r [m]
    link_length: float = defaults.LINK_LENGTH  # l [m]
    link_angle: float = defaults.LINK_ANGLE  # alpha [rad]

    def __post_init__(self) -> None:
        for name in ("wheel_radius", "link_length", "link_angle"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
                raise ValueError(f"{name} must be a number, got {value!r}")
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        if self.link_angle >= math.pi / 2:
            raise ValueError(f"link_angle must lie in (0, pi/2) rad, got {self.link_angle!r}")

    @property
    def offset(self) -> float:
        """Caster offset ``s = l cos(alpha)`` [m]: steering axis to axle centre."""
        return self.link_length * math.cos(self.link_angle)

    @property
    def half_track(self) -> float:
        """Half track ``d = l sin(alpha)`` [m]: axle centre to each wheel."""
        return self.link_length * math.sin(self.link_angle)


def inverse_jacobian(
    geometry: CasterGeometry, a: ArrayLike, b: ArrayLike, phi: ArrayLike
) -> FloatArray:
    """Inverse Jacobian of one caster, eq. (2) of the paper (docs/design.md section 3).

    Maps the object twist ``(vx, vy, w)`` [m/s, m/s, rad/s] (object frame) to the joint rates
    ``(theta_L_dot, theta_R_dot, phi_dot)`` [rad/s].

    Args:
        geometry: caster dimensions.
        a, b: steering-axis position in the object frame [m]; broadcast with ``phi``.
        phi: link angle [rad].

    Returns:
        Array of shape ``broadcast(a, b, phi).shape + (3, 3)``.
    """
    r, l, alpha = geometry.wheel_radius, geometry.link_length, geometry.link_angle
    a, b, phi = np.broadcast_arrays(
        np.asarray(a, float), np.asarray(b, float), np.asarray(phi, float)
    )
    cm, sm = np.cos(phi - alpha), np.sin(phi - alpha)
    cp, sp = np.cos(phi + alpha), np.sin(phi + alpha)
    c, s = np.cos(phi), np.sin(phi)
    lrca = l * r * math.cos(alpha)
    out = np.empty(phi.shape + (3, 3))
    # Rows 1-2: rolling of the L / R wheel, 1/(r C_alpha) (C, S, a S - b C) at phi -+ alpha.
    out[..., 0, 0] = cm / (r * math.cos(alpha))
    out[..., 0, 1] = sm / (r * math.cos(alpha))
    out[..., 0, 2] = (a * sm - b * cm) / (r * math.cos(alpha))
    out[..., 1, 0] = cp / (r * math.cos(alpha))
    out[..., 1, 1] = sp / (r * math.cos(alpha))
    out[..., 1, 2] = (a * sp - b * cp) / (r * math.cos(alpha))
    # Row 3: no side slip of the axle, 1/(l r C_alpha) (r S, -r C, -l r C_alpha - b r S - a r C).
    out[..., 2, 0] = r * s / lrca
    out[..., 2, 1] = -r * c / lrca
    out[..., 2, 2] = (-lrca - b * r * s - a * r * c) / lrca
    return out


def steering_rate_floats(
    geometry: CasterGeometry, a: Sequence[float], b: Sequence[float], phi: Sequence[float],
    twist: FloatArray,
) -> list[float]:
    """Steering rates ``phi_dot`` [rad/s] of casters at ``(a_i, b_i)`` [m] with link angles
    ``phi_i`` [rad] (Python floats) under one object twist ``(3,)``: the third row of
    :func:`inverse_jacobian` times the twist, by the same operations (the same bits), for the
    per-step paths where building the whole Jacobian costs more than the arithmetic."""
    r = geometry.wheel_radius
    lrca = geometry.link_length * r * math.cos(geometry.link_angle)
    jinv = np.zeros((len(phi), 3, 3))  # the reference's product, whose rounding depends on it
    for i, (a_i, b_i, phi_i) in enumerate(zip(a, b, phi, strict=True)):
        c, s = math.cos(phi_i), math.sin(phi_i)
        jinv[i, 2] = r * s / lrca, -r * c / lrca, (-lrca - b_i * r * s - a_i * r * c) / lrca
    return (jinv @ twist)[:, 2].tolist()


def stacked_inverse_jacobian(
    geometry: CasterGeometry, positions: ArrayLike, phi: ArrayLike
) -> FloatArray:
    """The 3N x 3 map from object twist to all joint rates, eq. (1) stacked over the casters.

    Args:
        geometry: caster dimensions.
        positions: ``(N, 2)`` steering-axis positions ``(a_i, b_i)`` [m].
        phi: ``(N,)`` link angles [rad].

    Returns:
        ``(3N, 3)`` array; rows ``3i..3i+2`` belong to caster ``i``.
    """
    positions = _positions(positions)
    phi = np.asarray(phi, float)
    return inverse_jacobian(geometry, positions[:, 0], positions[:, 1], phi).reshape(-1, 3)


def twist_from_joint_rates(
    geometry: CasterGeometry, positions: ArrayLike, phi: ArrayLike, rates: ArrayLike
) -> FloatArray:
    """Odometry: least-squares object twist from measured joint rates (eq. (1) inverted).

    Args:
        geometry: caster dimensions.
        positions: ``(N, 2)`` caster positions believed by the caller [m].
        phi: ``(N,)`` link angles [rad].
        rates: ``(3N,)`` or ``(N, 3)`` joint rates ``(theta_L_dot, theta_R_dot, phi_dot)`` [rad/s].

    Returns:
        ``(3,)`` twist ``(vx, vy, w)`` in the object frame [m/s, m/s, rad/s].
    """
    jinv = stacked_inverse_jacobian(geometry, positions, phi)
    rates = np.asarray(rates, float).reshape(-1)
    if rates.shape[0] != jinv.shape[0]:
        raise ValueError(
            f"rates must hold 3 values per caster ({jinv.shape[0]}), got {rates.shape[0]}"
        )
    twist, *_ = np.linalg.lstsq(jinv, rates, rcond=None)
    return twist


def integrate_pose(pose: ArrayLike, twist: ArrayLike, dt: float) -> FloatArray:
    """Dead reckoning, eq. (4) of the paper with the rotation to the world frame.

    ``x_{k+1} = x_k + R(Phi_k + w dt / 2) (vx, vy) dt``, ``Phi_{k+1} = Phi_k + w dt`` (midpoint
    heading, second-order accurate for a constant twist).

    Args:
        pose: ``(..., 3)`` world pose ``(x, y, Phi)`` [m, m, rad].
        twist: ``(..., 3)`` object-frame twist ``(vx, vy, w)`` held over the interval.
        dt: interval [s].

    Returns:
        The pose at the end of the interval, same shape as ``pose``.
    """
    pose = np.asarray(pose, float)
    twist = np.asarray(twist, float)
    heading = pose[..., 2] + 0.5 * twist[..., 2] * dt
    c, s = np.cos(heading), np.sin(heading)
    out = np.empty(np.broadcast_shapes(pose.shape, twist.shape))
    out[..., 0] = pose[..., 0] + (c * twist[..., 0] - s * twist[..., 1]) * dt
    out[..., 1] = pose[..., 1] + (s * twist[..., 0] + c * twist[..., 1]) * dt
    out[..., 2] = pose[..., 2] + twist[..., 2] * dt
    return out


def integrate_pose_step(
    pose: ArrayLike, twist: ArrayLike, dt: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One :func:`integrate_pose` step (eq. (4)) of a single pose, with its Jacobians.

    The scalar fast path used inside the filters; the end pose equals :func:`integrate_pose`'s.

    Args:
        pose: ``(3,)`` world pose ``(x, y, Phi)`` at the start of the interval [m, m, rad].
        twist: ``(3,)`` object-frame twist ``(vx, vy, w)`` held over the interval.
        dt: interval [s].

    Returns:
        ``(pose_next, F, B)``: the end pose and the ``3 x 3`` derivatives of the end pose with
        respect to the start pose and to the twist.
    """
    pose_next, (c, s, dx, dy) = _pose_step(np.asarray(pose, float).tolist(),
                                           np.asarray(twist, float).tolist(), dt)
    pose_next = np.array(pose_next)
    # d(x, y)/dheading: the world displacement rotated by +90 deg.
    jac_f = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]])
    jac_b = np.array(
        [[c * dt, -s * dt, -0.5 * dt * dy], [s * dt, c * dt, 0.5 * dt * dx], [0.0, 0.0, dt]]
    )
    return pose_next, jac_f, jac_b


def integrate_pose_floats(pose: Sequence[float], twist: Sequence[float],
                          dt: float) -> list[float]:
    """:func:`integrate_pose_step`'s end pose on Python floats (the same operations, the same
    bits), for the per-step paths where building arrays costs more than the arithmetic."""
    return _pose_step(pose, twist, dt)[0]


def _pose_step(pose: Sequence[float], twist: Sequence[float],
               dt: float) -> tuple[list[float], tuple[float, float, float, float]]:
    """Eq. (4) on floats: the end pose and ``(cos, sin)`` of the midpoint heading and the
    world displacement ``(dx, dy)``, which the Jacobians take."""
    x, y, heading = pose
    vx, vy, w = twist
    heading_mid = heading + 0.5 * w * dt
    c, s = math.cos(heading_mid), math.sin(heading_mid)
    dx, dy = (c * vx - s * vy) * dt, (s * vx + c * vy) * dt
    return [x + dx, y + dy, heading + w * dt], (c, s, dx, dy)


def integrate_pose_jacobian(
    pose: ArrayLike, twist: ArrayLike, dt: float
) -> tuple[FloatArray, FloatArray]:
    """Jacobians ``(F, B)`` of one :func:`integrate_pose` step, see :func:`integrate_pose_step`."""
    _, jac_f, jac_b = integrate_pose_step(pose, twist, dt)
    return jac_f, jac_b


def rotation(angle: ArrayLike) -> FloatArray:
    """2-D rotation matrix ``R(angle)`` of shape ``angle.shape + (2, 2)``."""
    angle = np.asarray(angle, float)
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def pivot_velocities(positions: ArrayLike, twist: ArrayLike) -> FloatArray:
    """Velocity of each steering axis in the object frame for a rigid object twist.

    ``v_P,i = (vx - w b_i, vy + w a_i)``; its sensitivity to ``(a_i, b_i)`` is
    ``w [[0, -1], [1, 0]]``, so pure translation (``w = 0``) tells nothing about where the
    casters are.

    Args:
        positions: ``(N, 2)`` caster positions [m].
        twist: ``(3,)`` object-frame twist.

    Returns:
        ``(N, 2)`` pivot velocities [m/s].
    """
    positions = _positions(positions)
    vx, vy, w = np.asarray(twist, float)
    return np.column_stack([vx - w * positions[:, 1], vy + w * positions[:, 0]])


def module_motion(
    geometry: CasterGeometry, rates: ArrayLike, phi: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """What one module's own three encoders say, with no knowledge of where it is mounted.

    docs/design.md section 3: ``e.v_P = r (thL_dot + thR_dot) / 2``, ``psi_dot = r (thL_dot -
    thR_dot) / (2 d)``, ``n.v_P = -s psi_dot`` (e, n: link direction and its left normal), and
    the object's yaw rate ``w = psi_dot - phi_dot``.

    Args:
        geometry: caster dimensions.
        rates: ``(..., 3)`` joint rates ``(theta_L_dot, theta_R_dot, phi_dot)`` [rad/s]; a flat
            ``(3N,)`` array is read as ``(N, 3)``.
        phi: ``(...)`` link angles [rad].

    Returns:
        ``(pivot_velocity, yaw_rate)``: ``(..., 2)`` pivot velocity in the object frame [m/s] and
        ``(...)`` object yaw rate [rad/s].
    """
    rates = np.asarray(rates, float)
    if rates.ndim == 1 and rates.shape[0] != 3:
        rates = rates.reshape(-1, 3)
    phi = np.asarray(phi, float)
    r = geometry.wheel_radius
    v_along = 0.5 * r * (rates[..., 0] + rates[..., 1])
    psi_dot = r * (rates[..., 0] - rates[..., 1]) / (2.0 * geometry.half_track)
    v_normal = -geometry.offset * psi_dot
    c, s = np.cos(phi), np.sin(phi)
    pivot = np.stack([c * v_along - s * v_normal, s * v_along + c * v_normal], -1)
    return pivot, psi_dot - rates[..., 2]


def module_headings(geometry: CasterGeometry, encoders: ArrayLike) -> FloatArray:
    """Each module's own account of the object's heading at every reading, 0 at the first.

    The sum of its yaw increments (:func:`module_motion`), which telescopes to
    ``r (theta_L - theta_R) / (2 d) - phi``: quantisation does not accumulate, and no caster
    position is needed.

    Args:
        geometry: caster dimensions.
        encoders: ``(T, 3N)`` readings ``(theta_L_i, theta_R_i, phi_i)`` [rad].

    Returns:
        ``(T, N)`` heading change since the first reading [rad].
    """
    encoders = np.asarray(encoders, float)
    n = encoders.shape[1] // 3
    # Unit dt: module_motion is linear in the rates, so "rates" over dt = 1 are the increments
    # and its yaw rate output is each module's yaw increment w dt [rad].
    increments, phi = encoder_rates(encoders[:-1], encoders[1:], 1.0)
    _, yaw = module_motion(geometry, increments, phi)
    return np.vstack([np.zeros(n), np.cumsum(yaw.reshape(-1, n), axis=0)])


def module_motion_matrix(geometry: CasterGeometry, phi: ArrayLike) -> FloatArray:
    """The linear map of :func:`module_motion`: ``(v_Px, v_Py, w) = M(phi) rates``.

    Useful to carry the encoder noise covariance into pivot-velocity space.

    Returns:
        ``phi.shape + (3, 3)`` array.
    """
    phi = np.asarray(phi, float)
    r, s, d = geometry.wheel_radius, geometry.offset, geometry.half_track
    c, sn = np.cos(phi), np.sin(phi)
    out = np.empty(phi.shape + (3, 3))
    # v_P = e (r/2)(thL + thR) + n (-s r / (2d))(thL - thR), e = (c, sn), n = (-sn, c).
    ka, kn = 0.5 * r, -s * r / (2.0 * d)
    c_ka, s_kn, s_ka, c_kn = c * ka, sn * kn, sn * ka, c * kn
    out[..., 0, 0], out[..., 0, 1] = c_ka - s_kn, c_ka + s_kn
    out[..., 1, 0], out[..., 1, 1] = s_ka + c_kn, s_ka - c_kn
    out[..., :2, 2] = 0.0
    # w = r (thL - thR) / (2 d) - phi_dot.
    out[..., 2, :] = (r / (2.0 * d), -r / (2.0 * d), -1.0)
    return out


def encoder_rates(
    previous: ArrayLike, current: ArrayLike, dt: float, steering_offset: float = 0.0
) -> tuple[FloatArray, FloatArray]:
    """Joint rates and mid-interval link angles from two consecutive encoder readings.

    Args:
        previous, current: ``(3N,)`` readings ``(theta_L_i, theta_R_i, phi_i)`` [rad]; wheel
            angles are accumulated, link angles may be wrapped (their difference is wrapped to
            (-pi, pi]).
        dt: time between the readings [s], positive.
        steering_offset: added to the link angles read [rad]: half a count for encoders that
            report the lower edge of their count (``NoiseModel.steering_offset``), since a
            steering reading is absolute and its quantisation does not cancel.

    Returns:
        ``(rates, phi_mid)``: ``(N, 3)`` joint rates [rad/s] and ``(N,)`` link angles at the middle
        of the interval [rad].
    """
    previous = np.asarray(previous, float).reshape(-1, 3)
    current = np.asarray(current, float).reshape(-1, 3)
    delta = current - previous
    delta[:, 2] = wrap_angle(delta[:, 2])
    return delta / dt, previous[:, 2] + (0.5 * delta[:, 2] + steering_offset)


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Wrap angles to (-pi, pi] [rad]: ``pi - ((pi - angle) mod 2 pi)``, the one wrap formula of
    the project (:func:`wrap_angle_float` is its twin for one Python float)."""
    angle = np.asarray(angle, float)
    return np.pi - np.mod(np.pi - angle, _TAU)


def wrap_angle_float(angle: float) -> float:
    """:func:`wrap_angle` of one Python float, by the same operations (the same bits), for the
    per-step paths where numpy's call overhead costs more than the arithmetic."""
    return math.pi - (math.pi - angle) % _TAU


def _positions(positions: ArrayLike) -> FloatArray:
    positions = np.asarray(positions, float)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"positions must have shape (N, 2), got {positions.shape}")
    return positions


def module_increments(
    geometry: CasterGeometry,
    readings: ArrayLike,
    steering_offset: float = 0.0,
) -> FloatArray:
    """Each module's own displacement over a run of encoder readings, in the object frame.

    The sum over the sample intervals of :func:`module_motion_matrix` ``(phi_mid) @ increments``:
    the object-frame pivot displacement ``(dx_P, dy_P)`` [m] and the object's yaw increment
    ``dPhi`` [rad] told by module i's three encoders alone. It is linear in the readings, so the
    quantisation errors of the intermediate readings cancel (up to the slow change of ``phi``)
    and only the first and last reading's errors remain: the measurement the filters fuse per
    interval is as precise as one increment, however many samples the interval holds. For a
    rigid object (docs/design.md section 3):

        D_i = integral (vx, vy) dt + (integral w dt) (-b_i, a_i),    dPhi_i = integral w dt

    with ``(vx, vy, w)`` the object-frame twist, exactly, whatever the twist does in between.

    Args:
        geometry: caster dimensions.
        readings: ``(K + 1, 3N)`` consecutive encoder readings (log column order), K >= 1.
        steering_offset: see :func:`encoder_rates`.

    Returns:
        ``(N, 3)`` array ``(dx_P, dy_P, dPhi)`` per module.
    """
    readings = np.asarray(readings, float)
    if readings.ndim != 2 or readings.shape[0] < 2 or readings.shape[1] % 3:
        raise ValueError(f"readings must have shape (K + 1, 3N) with K >= 1, got {readings.shape}")
    n = readings.shape[1] // 3
    increments, phi = encoder_rates(readings[:-1], readings[1:], 1.0, steering_offset)
    moved = np.einsum("kij,kj->ki", module_motion_matrix(geometry, phi), increments)
    return moved.reshape(-1, n, 3).sum(axis=0)


def module_increment_step(
    geometry: CasterGeometry,
    previous: Sequence[float],
    current: Sequence[float],
    steering_offset: float = 0.0,
) -> tuple[list[float], list[float], list[float]]:
    """One sample's term of :func:`module_increments`, on Python floats.

    The per-sample fast path of the online filters (numpy's call overhead costs more than these
    few numbers): the numbers :func:`encoder_rates` (with ``dt = 1``) and
    :func:`module_motion_matrix` give for two consecutive readings, by the same operations, so
    summing ``moved`` over the samples of a run of readings gives :func:`module_increments`.

    Args:
        geometry: caster dimensions.
        previous, current: ``3N`` consecutive encoder readings (log column order) [rad].
        steering_offset: see :func:`encoder_rates`.

    Returns:
        ``(moved, increments, phi_mid)``: ``3N`` floats ``(dx_P, dy_P, dPhi)`` per module
        [m, m, rad]; the ``3N`` joint increments, the steering one wrapped to (-pi, pi] [rad];
        the ``N`` link angles at the middle of the sample [rad].
    """
    r, s, d = geometry.wheel_radius, geometry.offset, geometry.half_track
    # the entries of module_motion_matrix: rows (c ka - sn kn, c ka + sn kn), ..., (kw, -kw, -1)
    ka, kn, kw = 0.5 * r, -s * r / (2.0 * d), r / (2.0 * d)
    moved: list[float] = []
    increments: list[float] = []
    phi_mid: list[float] = []
    for i in range(0, len(current), 3):
        left, right = current[i] - previous[i], current[i + 1] - previous[i + 1]
        turn = wrap_angle_float(current[i + 2] - previous[i + 2])
        phi = previous[i + 2] + (0.5 * turn + steering_offset)
        c, sn = math.cos(phi), math.sin(phi)
        moved += ((c * ka - sn * kn) * left + (c * ka + sn * kn) * right,
                  (sn * ka + c * kn) * left + (sn * ka - c * kn) * right,
                  kw * left - kw * right - turn)
        increments += (left, right, turn)
        phi_mid.append(phi)
    return moved, increments, phi_mid
