"""The world's wheel-ground contacts, once per control step (no pymunk).

:class:`~caster_env.physics.CasterWorld` keeps the bodies; this is the arithmetic between its
batch reads and writes, a few numbers per wheel, on Python floats (numpy's call overhead would
cost more than the arithmetic). :class:`~caster_env.physics.CasterWorlds` steps many worlds at
once with the numpy functions at the end (``*_batch``): the same formulas by the same operations
in the same order, so they give the same bits as the float functions world by world
(``tests/caster_env/test_vector_physics.py``).

Wheels are ordered (L, R) per caster; vectors are world-frame ``(x, y)`` tuples. A link row is
the link body's batch row ``(psi, x, y, vx, vy, psi_dot)``: angle [rad], origin (the steering
axis) [m], velocity of its mass centre (the axle centre) [m/s], angular velocity [rad/s]. ``s``,
``d``, ``r``: caster offset, half track and wheel radius [m].
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from estimation.kinematics import FloatArray

Vec = tuple[float, float]
Link = Sequence[float]


def driven_ground(links: Sequence[Link], command: Sequence[float], forces: Sequence[Vec],
                  creep_rate: Sequence[float], max_speed: float, r: float,
                  span: float) -> tuple[list[float], list[float]]:
    """Ground-body rows (flat, ``(angle, x, y, vx, vy, w)`` per wheel) that move each driven
    wheel's contact anchor at ``r omega e``, less its creep, and the clipped wheel rates.

    The anchor sits 1 m from its ground body's centre, which turns at ``w_g = sqrt|roll
    psi_dot|`` (``roll = r omega`` [m/s]), so it moves at ``v_g + w_g z x r_g(t) = roll e_mid +
    roll psi_dot (t - t_mid) n_mid + O(t^2)``: its velocity turns with the link over the step
    (``e_mid``, ``n_mid``: link direction and its normal at mid-step). The creep is the last
    substep's ground force times ``creep_rate`` [m/(s N)]. Positions are left at 0: the wheel
    joints constrain velocities only.

    Args:
        links: the N link rows.
        command: ``2N`` commanded wheel rates [rad/s], clipped to ``+-max_speed``.
        forces: ``2N`` ground forces on the wheels [N].
        creep_rate: ``2N`` creep speeds per unit force [m/(s N)].
        max_speed: wheel speed limit [rad/s].
        r: wheel radius [m].
        span: the control step [s].

    Returns:
        ``(rows, omega)``: ``12 N`` floats and the ``2N`` clipped wheel rates [rad/s].
    """
    half, omega, rows = 0.5 * span, [], []
    for i, (psi, _, _, _, _, psi_dot) in enumerate(links):
        psi_mid = psi + half * psi_dot
        c, s = math.cos(psi_mid), math.sin(psi_mid)
        for k in (2 * i, 2 * i + 1):
            wanted = command[k]
            omega_k = -max_speed if wanted < -max_speed else (
                max_speed if wanted > max_speed else wanted)
            roll = r * omega_k
            turn = roll * psi_dot  # [m/s^2]
            w_g = math.sqrt(abs(turn))
            angle = psi_mid - half * w_g
            if turn < 0:
                angle += math.pi
            speed = roll - math.copysign(w_g, turn)  # [m/s] along e_mid
            fx, fy = forces[k]
            rows += (angle, 0.0, 0.0, speed * c - fx * creep_rate[k],
                     speed * s - fy * creep_rate[k], w_g)
            omega.append(omega_k)
    return rows, omega


def passive_ground(positions: Sequence[Vec], velocities: Sequence[Vec],
                   span: float) -> list[float]:
    """Ground-body rows (flat) of free-rolling wheels: at rest, unturned, at the contacts'
    mid-step positions (the grooves' lever arms)."""
    rows: list[float] = []
    for (px, py), (vx, vy) in zip(positions, velocities, strict=True):
        rows += (0.0, px + 0.5 * span * vx, py + 0.5 * span * vy, 0.0, 0.0, 0.0)
    return rows


def contact_motion(links: Sequence[Link], d: float) -> tuple[list[Vec], list[Vec]]:
    """Link directions ``e`` (one per caster) and contact velocities [m/s] (one per wheel):
    ``v = v_cog + w z x (-+ d n) = v_cog +- w d e`` with ``n`` the left normal of ``e``."""
    e: list[Vec] = []
    vel: list[Vec] = []
    for psi, _, _, vx, vy, psi_dot in links:
        c, s = math.cos(psi), math.sin(psi)
        e.append((c, s))
        turn = d * psi_dot
        vel += ((vx + turn * c, vy + turn * s), (vx - turn * c, vy - turn * s))
    return e, vel


def contact_positions(links: Sequence[Link], directions: Sequence[Vec], s: float,
                      d: float) -> list[Vec]:
    """Contact positions [m]: the axle centre ``p + s e`` -+ ``d n``."""
    pos: list[Vec] = []
    for (_, x, y, *_), (c, sn) in zip(links, directions, strict=True):
        ax, ay = x + s * c, y + s * sn
        pos += ((ax + d * sn, ay - d * c), (ax - d * sn, ay + d * c))
    return pos


def slips(links: Sequence[Link], omega: Sequence[float], r: float, d: float) -> list[float]:
    """Slip speed of each contact, ``|v_contact - r omega e|`` [m/s], straight from the link rows
    (the contact velocities of :func:`contact_motion`, without building its lists)."""
    out: list[float] = []
    sqrt, k = math.sqrt, 0
    for psi, _, _, vx, vy, psi_dot in links:
        c, s = math.cos(psi), math.sin(psi)
        turn = d * psi_dot
        roll_l, roll_r = r * omega[k], r * omega[k + 1]
        lx, ly = vx + turn * c - roll_l * c, vy + turn * s - roll_l * s
        rx, ry = vx - turn * c - roll_r * c, vy - turn * s - roll_r * s
        out += (sqrt(lx * lx + ly * ly), sqrt(rx * rx + ry * ry))
        k += 2
    return out


def rolling_rates(directions: Sequence[Vec], velocities: Sequence[Vec], r: float) -> list[float]:
    """Spin of free-rolling wheels: the contact velocity along ``e`` over ``r`` [rad/s]."""
    return [(vx * directions[k // 2][0] + vy * directions[k // 2][1]) / r
            for k, (vx, vy) in enumerate(velocities)]


def rolled(start: Sequence[Vec], end: Sequence[Vec], psi_start: Sequence[float],
           psi_end: Sequence[float], r: float) -> list[float]:
    """Wheel angle increments [rad] of free-rolling wheels over a step: each contact's
    displacement along ``e`` at mid-step, over ``r``."""
    out = []
    for k, ((x1, y1), (x0, y0)) in enumerate(zip(end, start, strict=True)):
        psi = 0.5 * (psi_start[k // 2] + psi_end[k // 2])
        out.append(((x1 - x0) * math.cos(psi) + (y1 - y0) * math.sin(psi)) / r)
    return out


def internal_force(forces: Sequence[Vec]) -> float:
    """How much the wheels fight each other [N]: ``sum |F_wheel| - |sum F_wheel|``."""
    total = sx = sy = 0.0
    for fx, fy in forces:
        total += math.sqrt(fx * fx + fy * fy)
        sx += fx
        sy += fy
    return total - math.sqrt(sx * sx + sy * sy)


def motor_power(directions: Sequence[Vec], forces: Sequence[Vec], omega: Sequence[float],
                r: float) -> float:
    """``sum |tau omega|`` [W] with the wheel torque ``tau = r F.e`` [N m]."""
    return sum(abs(r * (fx * directions[k // 2][0] + fy * directions[k // 2][1]) * omega_k)
               for k, ((fx, fy), omega_k) in enumerate(zip(forces, omega, strict=True)))


# ---- K worlds at once ----------------------------------------------------------------------
# Arrays lead with the world axis K. Sums over wheels run over a non-innermost axis, which numpy
# adds in order (as the float functions do), where a sum over the innermost axis would pair.


def driven_ground_batch(links: FloatArray, command: FloatArray, forces: FloatArray,
                        creep_rate: FloatArray, max_speed: float | FloatArray, r: float,
                        span: float) -> tuple[FloatArray, FloatArray]:
    """:func:`driven_ground` of K worlds: ``links (K, N, 6)``, ``command (K, 2N)`` [rad/s],
    ``forces (K, 2N, 2)`` [N], ``creep_rate (K, 2N)`` [m/(s N)], ``max_speed`` [rad/s] (or
    ``(K, 1)``); returns the ground rows ``(K, 2N, 6)`` and the clipped wheel rates ``(K, 2N)``
    [rad/s]."""
    half = 0.5 * span
    k, n = links.shape[:2]
    psi_dot = links[..., 5]
    psi_mid = links[..., 0] + half * psi_dot
    c, s = np.cos(psi_mid)[..., None], np.sin(psi_mid)[..., None]  # (K, N, 1): both wheels
    omega = np.minimum(np.maximum(command, -max_speed), max_speed)
    roll = (r * omega).reshape(k, n, 2)  # per caster, its two wheels
    turn = roll * psi_dot[..., None]  # [m/s^2]
    w_g = np.sqrt(np.abs(turn))
    rows = np.empty((k, n, 2, 6))
    rows[..., 0] = psi_mid[..., None] - half * w_g
    rows[..., 0] += (turn < 0) * math.pi
    rows[..., 1:3] = 0.0
    speed = roll - np.copysign(w_g, turn)  # [m/s] along e_mid
    creep = (forces * creep_rate[..., None]).reshape(k, n, 2, 2)
    rows[..., 3] = speed * c - creep[..., 0]
    rows[..., 4] = speed * s - creep[..., 1]
    rows[..., 5] = w_g
    return rows.reshape(k, 2 * n, 6), omega


def slips_batch(links: FloatArray, omega: FloatArray, r: float, d: float) -> FloatArray:
    """:func:`slips` of K worlds: ``links (K, N, 6)``, ``omega (K, 2N)``; ``(K, N, 2)`` [m/s].
    Both wheels of every caster go through numpy together, the side axis first (so that each
    call runs over K N entries in its inner loop)."""
    k, n = links.shape[:2]
    psi = links[..., 0]
    c, s = np.cos(psi), np.sin(psi)
    turn = d * links[..., 5]
    roll = (r * omega).reshape(k, n, 2).transpose(2, 0, 1)  # (2, K, N): L, R
    turn_x, turn_y = _SIDES * (turn * c), _SIDES * (turn * s)  # +turn e on L, -turn e on R
    # the contact velocities less r omega e: L = v + turn e - roll_L e, R = v - turn e - roll_R e
    x = links[..., 3] + turn_x - roll * c
    y = links[..., 4] + turn_y - roll * s
    out = np.empty((k, n, 2))
    np.sqrt(x * x + y * y, out=out.transpose(2, 0, 1))
    return out


_SIDES = np.array([1.0, -1.0])[:, None, None]  # the turn's sign at the L and R contact


def internal_force_batch(forces: FloatArray) -> FloatArray:
    """:func:`internal_force` of K worlds: ``forces (K, 2N, 2)`` [N]; ``(K,)`` [N]."""
    wheels = forces.transpose(1, 2, 0).copy()  # (2N, 2, K) wheel-major: added in order
    fx, fy = wheels[:, 0], wheels[:, 1]
    total, sx, sy = np.sqrt(fx * fx + fy * fy).sum(axis=0), fx.sum(axis=0), fy.sum(axis=0)
    return total - np.sqrt(sx * sx + sy * sy)


def motor_power_batch(links: FloatArray, forces: FloatArray, omega: FloatArray,
                      r: float) -> FloatArray:
    """:func:`motor_power` of K worlds: ``links (K, N, 6)``, ``forces (K, 2N, 2)``, ``omega
    (K, 2N)``; ``(K,)`` [W]."""
    psi = np.repeat(links[..., 0], 2, axis=-1)
    tangential = forces[..., 0] * np.cos(psi) + forces[..., 1] * np.sin(psi)  # [N]
    return np.abs(r * tangential * omega).T.copy().sum(axis=0)
