"""The simulated world: a rigid object on N double-wheel casters, seen from above (pymunk).

This is the "real" system the software is tested against, so it is built from rigid bodies and
contact constraints, never from the kinematic model: of ``estimation.kinematics`` it takes the
caster dimensions (:class:`~estimation.kinematics.CasterGeometry`) only.

Bodies and constraints (docs/design.md sections 3 and 5):

* The object: a dynamic body whose shapes are the polygon (a concave outline is split into convex
  pieces), density ``mass / area``, so mass, centre of mass and inertia follow from the shape. Its
  body frame is the polygon's frame (the object frame of the pose), not necessarily the centre of
  mass.
* Caster ``i``: a link body on a passive pivot (``PivotJoint`` object <-> link) at ``(a_i, b_i)``,
  its x-axis along the link direction ``e = (cos, sin)(Phi + phi_i)``, its mass at the axle centre
  ``s e`` from the pivot; optional Coulomb pivot friction (a ``SimpleMotor`` at rate 0 whose torque
  is capped at ``pivot_friction``).
* Wheel-ground contact (pymunk has no gravity seen from above, so the contact is modelled here):
  one kinematic "ground" body per wheel and a velocity-only constraint (``max_bias = 0``) at the
  contact point ``(a, b) + l (cos, sin)(phi -+ alpha)`` (L: minus, R: plus):

  - driven (``passive=False``): a ``PivotJoint`` whose ground anchor moves at ``r omega e(t)``.
    Its force cap is a circle, so the ground force obeys the friction circle; a wheel asked for
    more slips. The anchor sits 1 m from its ground body's centre and that body turns, so the
    anchor's velocity turns with the link within the step (exact to first order in time). The
    motor is a stiff velocity servo with negligible wheel inertia, ``omega = clip(command,
    +-max_wheel_speed)``, whose torque limit also caps the traction: ``|F| <= min(mu N_w,
    max_wheel_torque / r)``. Rigid contacts of N >= 2 casters would keep any internal stress for
    ever, so the wheels creep: a wheel passing the force ``F`` slides at ``-F / c`` with
    ``c = creep N_w`` (fed back once per step from the previous step's force; see ``creep``).
  - free-rolling (``passive=True``): a ``GrooveJoint`` along ``e`` through the axle centre (two
    parallel grooves through the wheels would be a nearly redundant pair that fights), to the L
    ground body resting at the L contact's mid-step position: no force along ``e`` (free
    rolling), the sideways force capped at ``mu (N_L + N_R)`` and shared evenly by the wheels;
    optional Coulomb rolling resistance, a groove across ``e`` through each contact capped at
    ``rolling_resistance N_w``. ``omega`` follows the contact's rolling
    velocity; no side slip up to the friction limit.

  ``N_w`` is the wheel's static share of the weight (:func:`wheel_loads`).
* Per control step the ground bodies are written once through ``pymunk.batch``, and all bodies
  are read back the same way; the substeps run inside Chipmunk with no Python per wheel. The
  arithmetic per wheel between those calls is :mod:`caster_env.contacts`, on Python floats; what
  the accessors derive from a step's state is computed once, when first asked for.

Ground forces are read from the constraints' accumulated impulse vectors (Chipmunk's ``jAcc``;
pymunk only exposes its length). Everything beyond pymunk's public API (that read, the batch
reads and writes, stepping Chipmunk directly) goes through :mod:`caster_env.chipmunk`, which
checks the pymunk version and the memory layouts it relies on.

What cannot be restored mid-episode: there is no ``set_state``; the solver's warm-start impulses
and the ground bodies live inside Chipmunk. Start again with a new :class:`CasterWorld` (a fresh
Space; cheap).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import pymunk
from numpy.typing import ArrayLike
from pymunk.autogeometry import convex_decomposition

from caster_env import contacts
from caster_env.chipmunk import (
    BodyBatch,
    check_body_order,
    impulse_buffers,
    impulse_pointers,
    read_impulses,
    restart_body,
    restart_constraints,
    space_stepper,
    warm_starts,
)
from caster_env.scalar import finite_floats
from caster_env.shapes import polygon_area
from caster_env.world_spec import MAX_CASTERS, WorldSpec, is_count, wheel_loads
from estimation.kinematics import FloatArray, wrap_angle, wrap_angle_float

__all__ = ["MAX_CASTERS", "CasterWorld", "CasterWorlds", "WorldSpec", "wheel_loads"]

CREEP_GAIN = 0.5  # largest loop gain of the once-per-step creep feedback
SLIDING = 0.999  # a wheel whose force reaches this fraction of its limit is sliding
_GROOVE_REACH = 10.0  # [m] groove length either side of the contact (never reached)


class CasterWorld:
    """A pymunk world of one object on N casters, stepped at a constant ``physics_dt``.

    State accessors (fresh arrays, SI units, angles [rad]): :attr:`time`, :attr:`pose`,
    :attr:`twist`, :attr:`joint_angles`, :attr:`joint_rates`, :attr:`slip`, :attr:`sliding`,
    :attr:`wheel_forces`, :attr:`internal_force`, :attr:`motor_power`, :attr:`pivot_points`,
    :attr:`contact_points`; constants :attr:`wheel_loads`, :attr:`traction_limit`,
    :attr:`center_of_mass`, :attr:`object_moment`.

    Args:
        spec: the world to build, in a fresh pymunk Space.
        loads: ``wheel_loads(spec)`` when already computed (``None``: computed here).
    """

    def __init__(self, spec: WorldSpec, loads: FloatArray | None = None) -> None:
        self.spec = spec
        self.n_casters = n = spec.n_casters
        self._r = spec.geometry.wheel_radius
        self._s, self._d = spec.geometry.offset, spec.geometry.half_track
        self.time = 0.0  # [s]
        self.wheel_loads = wheel_loads(spec) if loads is None else loads  # (N, 2) [N]
        friction = spec.mu * self.wheel_loads  # [N]
        self.traction_limit = (friction if spec.passive
                               else np.minimum(friction, spec.max_wheel_torque / self._r))
        self._space = space = pymunk.Space()
        space.iterations = int(spec.solver_iterations)
        parts = _add_world(space, spec, self.traction_limit, self.wheel_loads)
        self._body = body = parts.bodies[0]
        self._cog = tuple(body.center_of_gravity)  # [m] object frame
        joints, resistance = parts.joints, parts.resistance
        self._jacc = impulse_pointers(joints) + impulse_pointers(resistance)
        check_body_order(space, parts.bodies)  # the batch rows
        space.step(0.0)  # pymunk's checks of the bodies; step() then calls Chipmunk directly
        self._step_space = space_stepper(space)
        self._batch = BodyBatch(space, 1 + 3 * n)
        self._ground = self._batch.put[1 + n:]  # the ground rows, written by _pack_ground
        self._pack_ground = struct.Struct(f"{self._ground.size}d").pack_into  # (buffer, 0, *rows)
        self._put_bodies = self._batch.put[:1 + n]  # object and links, written back unchanged
        self._bodies = self._batch.read()[:1 + n]  # view, refreshed by every read
        self._creep_rates: dict[int, list[float]] = {}
        self._wheel_angle = [0.0] * (2 * n)  # [rad], accumulated, (L, R) per caster
        self._omega = [0.0] * (2 * n)  # [rad/s] wheel spin
        self._dt_last = spec.physics_dt
        self._read_state()
        if spec.passive:
            self._omega = contacts.rolling_rates(*self._kinematics(), self._r)

    # -------------------------------------------------------------------------- stepping
    def step(self, wheel_rate_commands: ArrayLike | None, n_substeps: int,
             wrench: ArrayLike | None = None) -> None:
        """Advance by ``n_substeps * physics_dt``.

        Args:
            wheel_rate_commands: ``(N, 2)`` commanded ``(theta_L_dot, theta_R_dot)`` [rad/s],
                clipped to ``max_wheel_speed``; ``None`` holds the wheels still. Ignored in
                passive mode.
            n_substeps: number of physics substeps, >= 1.
            wrench: ``(3,)`` external force ``(fx, fy)`` [N] (world frame) at the object frame's
                origin and torque [N m], held over the step; ``None``: none.
        """
        if not is_count(n_substeps):
            raise ValueError(f"n_substeps must be an integer >= 1, got {n_substeps!r}")
        n, dt = self.n_casters, self.spec.physics_dt
        span = n_substeps * dt  # [s]
        passive = self.spec.passive
        if passive:
            self._pack_ground(self._ground, 0, *contacts.passive_ground(
                self._contact_positions(), self._kinematics()[1], span))
        else:
            command = ([0.0] * (2 * n) if wheel_rate_commands is None
                       else finite_floats(wheel_rate_commands, (n, 2), "wheel_rate_commands"))
            rows, self._omega = contacts.driven_ground(
                self._state[1:], command, self._wheel_forces(), self._creep_rate(n_substeps),
                self.spec.max_wheel_speed, self._r, span)
            self._pack_ground(self._ground, 0, *rows)
        np.copyto(self._put_bodies, self._bodies)
        self._batch.write()

        body, step_space = self._body, self._step_space
        if wrench is not None:
            fx, fy, torque = finite_floats(wrench, (3,), "wrench")
            lever = body.position - body.local_to_world(body.center_of_gravity)  # mass centre ->
            torque += lever.x * fy - lever.y * fx  # origin, held over the step
        if passive:
            start, psi_start = self._contact_positions(), [row[0] for row in self._state[1:]]
        for _ in range(n_substeps):
            if wrench is not None:
                body.force = (fx, fy)
                body.torque = torque
            step_space(dt)
        self.time += span
        self._dt_last = dt
        self._read_state()
        if passive:
            psi_end = [row[0] for row in self._state[1:]]
            for k, turned in enumerate(contacts.rolled(start, self._contact_positions(),
                                                       psi_start, psi_end, self._r)):
                self._wheel_angle[k] += turned
            self._omega = contacts.rolling_rates(*self._kinematics(), self._r)
        else:
            self._wheel_angle = [angle + span * omega for angle, omega
                                 in zip(self._wheel_angle, self._omega, strict=True)]

    def _creep_rate(self, n_substeps: int) -> list[float]:
        """Creep speed per unit force ``1 / c`` [m/(s N)], wheel by wheel.

        The rigid solver answers a target mismatch with about ``iterations * n_substeps *
        link_mass / dt`` [N s/m]; ``c`` stays above that over ``CREEP_GAIN`` so that the
        one-step-late feedback settles."""
        rate = self._creep_rates.get(n_substeps)
        if rate is None:
            stiff = (self._space.iterations * n_substeps * self.spec.link_mass
                     / (CREEP_GAIN * self.spec.physics_dt))
            rate = (1.0 / np.maximum(self.spec.creep * self.wheel_loads, stiff)).ravel().tolist()
            self._creep_rates[n_substeps] = rate
        return rate

    def _read_state(self) -> None:
        """One batch read of every body; derived quantities are computed once, when asked for."""
        self._batch.read()
        self._state: list[list[float]] = self._bodies.tolist()  # object, links: floats
        self._forces: list[contacts.Vec] | None = None
        self._motion: tuple[list[contacts.Vec], list[contacts.Vec]] | None = None
        self._positions: list[contacts.Vec] | None = None
        self._slip: list[float] | None = None

    def _kinematics(self) -> tuple[list[contacts.Vec], list[contacts.Vec]]:
        """Link directions and contact velocities (:func:`contacts.contact_motion`), once."""
        if self._motion is None:
            self._motion = contacts.contact_motion(self._state[1:], self._d)
        return self._motion

    def _contact_positions(self) -> list[contacts.Vec]:
        """World positions of the wheel contacts [m] (computed once a step)."""
        if self._positions is None:
            self._positions = contacts.contact_positions(self._state[1:], self._kinematics()[0],
                                                         self._s, self._d)
        return self._positions

    def _slips(self) -> list[float]:
        """``|v_contact - r omega e|`` [m/s] per wheel (computed once a step)."""
        if self._slip is None:
            self._slip = contacts.slips(self._state[1:], self._omega, self._r, self._d)
        return self._slip

    def _wheel_forces(self) -> list[contacts.Vec]:
        """Ground force on each wheel ``(fx, fy)`` [N], (L, R) per caster, from the impulses
        on the ground bodies over the last substep."""
        if self._forces is None:
            n, dt = self.n_casters, self._dt_last
            if self.spec.passive:  # the caster's sideways force, shared by its wheels
                jacc = [(p[0], p[1]) for p in self._jacc]
                wheels = [(0.5 * jx, 0.5 * jy) for jx, jy in jacc[:n] for _ in range(2)]
                if len(jacc) > n:  # rolling resistance
                    wheels = [(wx + rx, wy + ry)
                              for (wx, wy), (rx, ry) in zip(wheels, jacc[n:], strict=True)]
                self._forces = [(-jx / dt, -jy / dt) for jx, jy in wheels]
            else:
                self._forces = [(-p[0] / dt, -p[1] / dt) for p in self._jacc]
        return self._forces

    # ----------------------------------------------------------------------- accessors
    @property
    def pose(self) -> FloatArray:
        """World pose ``(x, y, Phi)`` of the object frame [m, m, rad], Phi wrapped to (-pi, pi]."""
        angle, x, y = self._state[0][:3]
        return np.array([x, y, wrap_angle_float(angle)])

    @property
    def twist(self) -> FloatArray:
        """Object-frame twist ``(vx, vy, w)`` of the object frame's origin [m/s, m/s, rad/s]."""
        angle, _, _, vx, vy, w = self._state[0]
        c, s = math.cos(angle), math.sin(angle)
        gx, gy = self._cog
        ox, oy = -(c * gx - s * gy), -(s * gx + c * gy)  # mass centre -> origin, world frame
        vx, vy = vx - w * oy, vy + w * ox
        return np.array([c * vx + s * vy, -s * vx + c * vy, w])

    @property
    def joint_angles(self) -> FloatArray:
        """``(N, 3)`` TRUE ``(theta_L, theta_R, phi)`` [rad]; wheels accumulated, phi wrapped."""
        return np.array(self.joint_angle_floats()).reshape(self.n_casters, 3)

    def joint_angle_floats(self) -> list[float]:
        """:attr:`joint_angles` flat, in log column order ``(theta_L_0, theta_R_0, phi_0, ...)``,
        as Python floats (for :meth:`caster_env.sensors.Encoders.read_floats`)."""
        heading, angle, flat = self._state[0][0], self._wheel_angle, []
        for k, row in enumerate(self._state[1:]):
            flat += (angle[2 * k], angle[2 * k + 1], wrap_angle_float(row[0] - heading))
        return flat

    @property
    def joint_rates(self) -> FloatArray:
        """``(N, 3)`` TRUE ``(theta_L_dot, theta_R_dot, phi_dot)`` [rad/s]."""
        yaw_rate, omega = self._state[0][5], self._omega
        return np.array([(omega[2 * i], omega[2 * i + 1], row[5] - yaw_rate)
                         for i, row in enumerate(self._state[1:])])

    @property
    def slip(self) -> FloatArray:
        """``(N, 2)`` slip speed of each wheel contact, ``|v_contact - r omega e|`` [m/s]."""
        return np.array(self._slips()).reshape(self.n_casters, 2)

    def slip_floats(self) -> list[float]:
        """:attr:`slip` flat, ``(L, R)`` per caster, as Python floats (the env's reward)."""
        return list(self._slips())

    @property
    def sliding(self) -> np.ndarray:
        """``(N, 2)`` bool: the wheel's ground force is at its friction (or traction) limit."""
        forces = np.array(self._wheel_forces()).reshape(self.n_casters, 2, 2)
        if self.spec.passive:  # the caster's sideways groove is capped at the pair's friction
            side = np.linalg.norm(forces.sum(axis=1), axis=-1)
            limit = SLIDING * self.traction_limit.sum(axis=1)
            return np.repeat((side >= limit)[:, None], 2, axis=1)
        return np.linalg.norm(forces, axis=-1) >= SLIDING * self.traction_limit

    @property
    def wheel_forces(self) -> FloatArray:
        """``(N, 2, 2)`` horizontal ground force on each wheel, world frame [N] (last substep)."""
        return np.array(self._wheel_forces()).reshape(self.n_casters, 2, 2)

    @property
    def internal_force(self) -> float:
        """How much the wheels fight each other [N]: ``sum |F_wheel| - |sum F_wheel|``."""
        return contacts.internal_force(self._wheel_forces())

    @property
    def motor_power(self) -> float:
        """Mechanical power of the wheel motors, ``sum |tau omega|``, ``tau = r F.e`` [W]; 0 when
        passive."""
        if self.spec.passive:
            return 0.0
        return contacts.motor_power(self._kinematics()[0], self._wheel_forces(), self._omega,
                                    self._r)

    @property
    def pivot_points(self) -> FloatArray:
        """``(N, 2)`` world positions of the steering axes [m]."""
        return self._bodies[1:, 1:3].copy()

    @property
    def contact_points(self) -> FloatArray:
        """``(N, 2, 2)`` world positions of the wheel contacts (caster, L/R, xy) [m]."""
        return np.array(self._contact_positions()).reshape(self.n_casters, 2, 2)

    @property
    def center_of_mass(self) -> FloatArray:
        """The object's centre of mass in the object frame [m]."""
        return np.array(self._body.center_of_gravity)

    @property
    def object_moment(self) -> float:
        """The object's moment of inertia about its centre of mass [kg m^2]."""
        return float(self._body.moment)


class CasterWorlds:
    """K driven worlds of N casters each, in one pymunk Space, stepped together.

    The vector env's physics (:class:`caster_env.vector.ActiveCasterVectorEnv`): world ``k``
    behaves exactly as ``CasterWorld(specs[k])`` would, bit for bit, because worlds sharing a
    space touch no common body and Chipmunk solves each world's constraints in the order they
    were added (:func:`_add_world`; :meth:`replace` keeps that order). Per control step every
    ground body is written and every body read in one ``pymunk.batch`` call each way, the
    contact arithmetic runs in numpy over all wheels (:mod:`caster_env.contacts`, ``*_batch``)
    and Chipmunk steps the space once per substep.

    State (arrays with a leading world axis, SI units, angles [rad]): :attr:`time`, :attr:`pose`,
    :attr:`twist`, :attr:`joint_angles`, :attr:`slip`, :attr:`wheel_forces`,
    :attr:`internal_force`, :attr:`motor_power`, :attr:`pivot_points`; constants per world
    :attr:`wheel_loads`, :attr:`traction_limit`.

    Args:
        specs: one driven world each, all with the same number of casters, physics step,
            solver iterations and pivot friction (on or off).
    """

    def __init__(self, specs: Sequence[WorldSpec]) -> None:
        if not specs:
            raise ValueError("specs must hold at least one world")
        first = specs[0]
        self.n_worlds, self.n_casters = k, n = len(specs), first.n_casters
        self._shape = (first.n_casters, first.physics_dt, first.solver_iterations,
                       first.pivot_friction > 0)
        self._r, self._s, self._d = (first.geometry.wheel_radius, first.geometry.offset,
                                     first.geometry.half_track)
        self._rows = 1 + 3 * n  # bodies per world: object, links, ground bodies
        self._space = space = pymunk.Space()
        space.iterations = int(first.solver_iterations)
        self.specs: list[WorldSpec] = [first] * k
        self._parts: list[_WorldParts] = []
        self._impulses: list[list] = []
        self._warm_starts: list[list] = []  # every constraint's accumulated impulse, per world
        self.wheel_loads = np.zeros((k, n, 2))  # [N]
        self.traction_limit = np.zeros((k, n, 2))  # [N]
        self._max_wheel_speed = np.zeros((k, 1))  # [rad/s]
        self._cog = np.zeros((k, 2))  # [m] object frame
        for world, spec in enumerate(specs):
            self._check(spec)
            self._install(world, spec, None)
        self._dt = first.physics_dt  # [s]
        check_body_order(space, [b for parts in self._parts for b in parts.bodies])
        space.step(0.0)  # pymunk's checks of the bodies; step() then calls Chipmunk directly
        self._step_space = space_stepper(space)
        self._batch = BodyBatch(space, k * self._rows)
        self._put = self._batch.put.reshape(k, self._rows, 6)
        self._got = self._batch.read().reshape(k, self._rows, 6)  # view, refreshed by reads
        self.time = np.zeros(k)  # [s]
        self._wheel_angle = np.zeros((k, 2 * n))  # [rad], accumulated, (L, R) per caster
        self._omega = np.zeros((k, 2 * n))  # [rad/s]
        self._forces = np.zeros((k, 2 * n, 2))  # [N] on the wheels, last substep
        self._creep_rates: dict[int, FloatArray] = {}
        self._impulse_buffers = [b for world in self._impulses for b in world]
        self._read_state()

    def _check(self, spec: WorldSpec) -> None:
        if spec.passive:
            raise ValueError("CasterWorlds steps driven worlds only (passive=False)")
        shape = (spec.n_casters, spec.physics_dt, spec.solver_iterations, spec.pivot_friction > 0)
        if shape != self._shape or (spec.geometry.wheel_radius, spec.geometry.offset,
                                    spec.geometry.half_track) != (self._r, self._s, self._d):
            raise ValueError("every world of a CasterWorlds needs the same number of casters, "
                             "caster geometry, physics_dt, solver_iterations and pivot friction")

    def _install(self, world: int, spec: WorldSpec, loads: FloatArray | None) -> None:
        """Build world ``world`` at the end of the space (a new slot), or start its bodies and
        constraints again as ``spec`` (:meth:`_restart`)."""
        loads = wheel_loads(spec) if loads is None else loads
        limit = np.minimum(spec.mu * loads, spec.max_wheel_torque / self._r)
        if world == len(self._parts):
            parts = _add_world(self._space, spec, limit, loads)
            self._parts.append(parts)
            joints = impulse_buffers(parts.joints, check=not self._impulses)
            self._impulses.append(joints)
            # the pivots and their friction motors, then the wheel contacts' own buffers
            pivots = parts.constraints[:len(parts.constraints) - len(parts.joints)]
            self._warm_starts.append(warm_starts(pivots) + joints)
        else:
            self._restart(world, spec, limit)
        self.specs[world] = spec
        self.wheel_loads[world], self.traction_limit[world] = loads, limit
        self._max_wheel_speed[world] = spec.max_wheel_speed
        self._cog[world] = self._parts[world].bodies[0].center_of_gravity

    def _restart(self, world: int, spec: WorldSpec, traction_limit: FloatArray) -> None:
        """World ``world``'s pymunk objects set to what :func:`_add_world` builds for ``spec``.

        What a new body and constraint hold that a stepped one may not: the masses, the centre
        of mass, the pose, zero velocities and forces (the pose set angle first, as
        :func:`_add_world` does: the position then follows from the angle and the centre of
        mass alone), the pivots' anchors, the force caps and zero accumulated impulses (the
        solver's warm start). The ground bodies are written before every step, and the
        worlds' bodies, without shapes, meet no collision or sleeping state.
        """
        parts, n = self._parts[world], self.n_casters
        body, links = parts.bodies[0], parts.bodies[1:1 + n]
        mass, moment, cog = _mass_properties(spec.vertices, spec.mass)
        x0, y0, heading0 = spec.initial_pose
        restart_body(body, mass, moment, cog, heading0, (x0, y0))
        link_moment, offset = spec.link_mass * self._d**2, (self._s, 0.0)
        constraints, anchors, caps = iter(parts.constraints), [], []
        for link, anchor, phi in zip(links, spec.caster_positions.tolist(),
                                     spec.initial_phi.tolist(), strict=True):
            restart_body(link, spec.link_mass, link_moment, offset, heading0 + phi, anchor,
                         frame=body)
            anchors.append((next(constraints), anchor))  # the pivot, then its friction
            if spec.pivot_friction > 0:
                caps.append((next(constraints), spec.pivot_friction))
        caps += zip(parts.joints, traction_limit.reshape(-1).tolist(), strict=True)
        restart_constraints(anchors, caps, self._warm_starts[world])

    def replace(self, worlds: Sequence[int], specs: Sequence[WorldSpec],
                loads: Sequence[FloatArray | None] | None = None) -> None:
        """Start new worlds in the slots ``worlds`` (a new episode each), at time 0.

        Each slot keeps its bodies and constraints, in their order, set to what a new world of
        its spec holds (:meth:`_restart`).

        Args:
            worlds: the slots.
            specs: their new worlds, shaped as the others.
            loads: their :func:`wheel_loads`, if already computed (``None``: computed here).
        """
        loads = [None] * len(specs) if loads is None else loads
        for world, spec, load in zip(worlds, specs, loads, strict=True):
            self._check(spec)
            self._install(world, spec, load)
        worlds = list(worlds)
        if worlds:
            self.time[worlds] = 0.0
            self._wheel_angle[worlds] = self._omega[worlds] = self._forces[worlds] = 0.0
            self._creep_rates.clear()
            self._batch.read()
            self._read_state()

    def step(self, wheel_rate_commands: ArrayLike | None, n_substeps: int) -> None:
        """Advance every world by ``n_substeps * physics_dt``.

        Args:
            wheel_rate_commands: ``(K, N, 2)`` commanded ``(theta_L_dot, theta_R_dot)`` per
                world [rad/s], clipped to each world's ``max_wheel_speed``; ``None`` holds the
                wheels still.
            n_substeps: number of physics substeps, >= 1.
        """
        if not is_count(n_substeps):
            raise ValueError(f"n_substeps must be an integer >= 1, got {n_substeps!r}")
        k, n = self.n_worlds, self.n_casters
        if wheel_rate_commands is None:
            command = np.zeros((k, 2 * n))
        else:
            command = np.asarray(wheel_rate_commands, dtype=float)
            if command.shape != (k, n, 2):
                raise ValueError(f"wheel_rate_commands must have shape {(k, n, 2)}, "
                                 f"got {command.shape}")
            if not np.isfinite(command).all():
                raise ValueError("wheel_rate_commands must be finite")
            command = command.reshape(k, 2 * n)
        dt = self._dt
        span = n_substeps * dt  # [s]
        rows, self._omega = contacts.driven_ground_batch(
            self._state[:, 1:1 + n], command, self._forces, self._creep_rate(n_substeps),
            self._max_wheel_speed, self._r, span)
        self._put[:, :1 + n] = self._got[:, :1 + n]  # object and links written back unchanged
        self._put[:, 1 + n:] = rows
        self._batch.write()
        step_space = self._step_space
        for _ in range(n_substeps):
            step_space(dt)
        self.time += span
        self._wheel_angle += span * self._omega
        self._batch.read()
        # the force on the wheel is minus the impulse on the ground body, over the substep
        self._forces = read_impulses(self._impulse_buffers).reshape(k, 2 * n, 2) / -dt
        self._read_state()

    def _creep_rate(self, n_substeps: int) -> FloatArray:
        """:meth:`CasterWorld._creep_rate` of every world, ``(K, 2N)``."""
        rate = self._creep_rates.get(n_substeps)
        if rate is None:
            first = self.specs[0]
            stiff = (first.solver_iterations * n_substeps * np.array(
                [spec.link_mass for spec in self.specs]) / (CREEP_GAIN * first.physics_dt))
            creep = np.array([spec.creep for spec in self.specs])
            rate = (1.0 / np.maximum(creep[:, None, None] * self.wheel_loads,
                                     stiff[:, None, None])).reshape(self.n_worlds, -1)
            self._creep_rates[n_substeps] = rate
        return rate

    def _read_state(self) -> None:
        """The last batch read (a view, valid until the next read); the slips, once per
        step."""
        self._state = self._got  # (K, rows, 6), object, links, ground bodies
        links = self._state[:, 1:1 + self.n_casters]
        self._slip = contacts.slips_batch(links, self._omega, self._r, self._d)

    # ----------------------------------------------------------------------- accessors
    @property
    def pose(self) -> FloatArray:
        """``(K, 3)`` world poses ``(x, y, Phi)`` of the object frames, Phi wrapped."""
        body = self._state[:, 0]
        out = np.empty((self.n_worlds, 3))
        out[:, :2] = body[:, 1:3]
        out[:, 2] = wrap_angle(body[:, 0])
        return out

    @property
    def twist(self) -> FloatArray:
        """``(K, 3)`` object-frame twists ``(vx, vy, w)`` of the object frames' origins."""
        angle, vx, vy, w = (self._state[:, 0, j] for j in (0, 3, 4, 5))
        c, s = np.cos(angle), np.sin(angle)
        gx, gy = self._cog[:, 0], self._cog[:, 1]
        ox, oy = -(c * gx - s * gy), -(s * gx + c * gy)
        vx, vy = vx - w * oy, vy + w * ox
        return np.stack([c * vx + s * vy, -s * vx + c * vy, w], axis=-1)

    @property
    def joint_angles(self) -> FloatArray:
        """``(K, N, 3)`` TRUE ``(theta_L, theta_R, phi)`` [rad]; wheels accumulated, phi
        wrapped."""
        out = np.empty((self.n_worlds, self.n_casters, 3))
        out[..., 0], out[..., 1] = self._wheel_angle[:, 0::2], self._wheel_angle[:, 1::2]
        heading = self._state[:, 0, 0]
        out[..., 2] = wrap_angle(self._state[:, 1:1 + self.n_casters, 0] - heading[:, None])
        return out

    @property
    def slip(self) -> FloatArray:
        """``(K, N, 2)`` slip speed of each wheel contact [m/s]."""
        return self._slip.copy()

    @property
    def wheel_forces(self) -> FloatArray:
        """``(K, N, 2, 2)`` ground force on each wheel, world frame [N] (last substep)."""
        return self._forces.reshape(self.n_worlds, self.n_casters, 2, 2).copy()

    @property
    def internal_force(self) -> FloatArray:
        """``(K,)`` how much the wheels fight each other [N]."""
        return contacts.internal_force_batch(self._forces)

    @property
    def motor_power(self) -> FloatArray:
        """``(K,)`` mechanical power of the wheel motors [W]."""
        return contacts.motor_power_batch(self._state[:, 1:1 + self.n_casters], self._forces,
                                          self._omega, self._r)

    @property
    def pivot_points(self) -> FloatArray:
        """``(K, N, 2)`` world positions of the steering axes [m]."""
        return self._state[:, 1:1 + self.n_casters, 1:3].copy()


class _WorldParts(NamedTuple):
    """One world's pymunk objects, as :func:`_add_world` added them to its space."""

    bodies: list[pymunk.Body]  # the batch rows: object, links, ground bodies (L, R per caster)
    constraints: list[pymunk.Constraint]  # every constraint, in the order added
    joints: list[pymunk.Constraint]  # the wheel contacts (driven) or sideways grooves (passive)
    resistance: list[pymunk.GrooveJoint]  # passive rolling resistance


def _add_world(space: pymunk.Space, spec: WorldSpec, traction_limit: FloatArray,
               loads: FloatArray) -> _WorldParts:
    """Add one world's bodies and constraints to ``space``, always in the same order (bodies:
    object, links, ground bodies; constraints: per caster its pivot and pivot friction, then the
    wheel contacts), so that worlds sharing a space are solved exactly as alone."""
    geometry = spec.geometry
    s, d = geometry.offset, geometry.half_track
    x0, y0, heading0 = spec.initial_pose
    body = _object_body(spec.vertices, spec.mass)
    space.add(body)
    body.angle = heading0  # angle first: Chipmunk turns a body about its mass centre
    body.position = (x0, y0)
    links, grounds, constraints, joints, resistance = [], [], [], [], []
    for a, b, phi in zip(*spec.caster_positions.T, spec.initial_phi, strict=True):
        link = pymunk.Body(spec.link_mass, spec.link_mass * d**2)  # mass at the wheels
        link.center_of_gravity = (s, 0.0)
        link.angle = heading0 + phi
        link.position = body.local_to_world((a, b))
        constraints.append(pymunk.PivotJoint(body, link, (a, b), (0.0, 0.0)))
        space.add(link, constraints[-1])
        if spec.pivot_friction > 0:
            motor = pymunk.SimpleMotor(body, link, 0.0)
            motor.max_force = spec.pivot_friction
            space.add(motor)
            constraints.append(motor)
        links.append(link)

    def groove(link: pymunk.Body, ground: pymunk.Body, contact: tuple[float, float],
               direction: tuple[float, float], limit: float) -> pymunk.GrooveJoint:
        """A groove on the link through ``contact`` along ``direction`` (link frame): the contact
        cannot move across it relative to the ground body, up to the force ``limit`` [N]."""
        reach = _GROOVE_REACH * np.asarray(direction)
        joint = pymunk.GrooveJoint(link, ground, tuple(contact - reach), tuple(contact + reach),
                                   (0.0, 0.0))
        joint.max_bias, joint.max_force = 0.0, limit
        space.add(joint)
        constraints.append(joint)
        return joint

    for i, link in enumerate(links):  # ground bodies after all links: rows 1 + N + 2 i + side
        for side, sign in enumerate((-1.0, 1.0)):
            ground = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            space.add(ground)
            grounds.append(ground)
            contact = (s, sign * d)
            if spec.passive:
                if side == 0:  # one sideways groove per caster, through the axle centre
                    joints.append(groove(link, ground, (s, 0.0), (1.0, 0.0),
                                         float(traction_limit[i].sum())))
                if spec.rolling_resistance > 0:
                    resistance.append(groove(link, ground, contact, (0.0, 1.0),
                                             spec.rolling_resistance * float(loads[i, side])))
            else:
                joint = pymunk.PivotJoint(link, ground, contact, (0.0, -1.0))  # driven_ground
                joint.max_bias, joint.max_force = 0.0, float(traction_limit[i, side])
                space.add(joint)
                constraints.append(joint)
                joints.append(joint)
    return _WorldParts([body, *links, *grounds], constraints, joints, resistance)


def _object_body(vertices: FloatArray, mass: float) -> pymunk.Body:
    """The object as a dynamic body with the mass, moment and centre of mass of its convex
    pieces at their density (:func:`_mass_properties`), and no shapes: nothing collides, and
    shapes would only cost the broad phase of a space shared by many worlds."""
    m, moment, cog = _mass_properties(vertices, mass)
    body = pymunk.Body(m, moment)
    body.center_of_gravity = cog
    return body


_MASS_PROPERTIES: dict[tuple[bytes, float], tuple[float, float, tuple[float, float]]] = {}


def _mass_properties(vertices: FloatArray, mass: float) -> tuple[float, float,
                                                                 tuple[float, float]]:
    """Mass [kg], moment [kg m^2] and centre of mass [m] of the outline's convex pieces at the
    density ``mass / area``, as Chipmunk accumulates them from the shapes (the same numbers as a
    body carrying the shapes); kept for the outlines seen, as most envs reuse one."""
    key = (np.asarray(vertices, float).tobytes(), float(mass))
    found = _MASS_PROPERTIES.get(key)
    if found is not None:
        return found
    space, body = pymunk.Space(), pymunk.Body()
    closed = [tuple(v) for v in vertices] + [tuple(vertices[0])]
    pieces = convex_decomposition(closed, 1e-9 * float(np.ptp(vertices, axis=0).max()))
    shapes = [pymunk.Poly(body, [tuple(p) for p in piece]) for piece in pieces]
    for shape in shapes:
        shape.density = mass / polygon_area(vertices)  # [kg/m^2]
    space.add(body, *shapes)
    if not math.isclose(body.mass, mass, rel_tol=1e-6):
        raise ValueError(f"vertices: the convex pieces lost area ({body.mass:.4f} of {mass} kg)")
    found = (body.mass, body.moment, tuple(body.center_of_gravity))
    if len(_MASS_PROPERTIES) >= 64:  # random outlines: keep the cache small
        _MASS_PROPERTIES.clear()
    _MASS_PROPERTIES[key] = found
    return found
