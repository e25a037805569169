"""The one door to pymunk's and Chipmunk's internals, for what pymunk's public API does not give.

:mod:`caster_env.physics` builds the world from pymunk's public classes; what it needs beyond
them goes through here, on the pymunk major version checked below and with layout probes that
raise ``RuntimeError`` on a build that does not match:

* stepping a Space straight through Chipmunk's ``cpSpaceStep`` (pymunk's ``Space.step`` adds
  Python bookkeeping per call the world does not need);
* reading and writing every body's state in one call each way (``pymunk.batch`` with its structs
  built once and numpy arrays as buffers; its Python wrappers cost more than the Chipmunk calls);
* the accumulated impulse vector ``jAcc`` of a joint (pymunk exposes only its length), read from
  the Chipmunk 7 constraint structs through cffi, one joint at a time or many joints in one copy
  (:func:`impulse_buffers`, :func:`read_impulses`);
* starting bodies and constraints again as new ones (:func:`restart_body`,
  :func:`restart_constraints`: pymunk's setters, each a Chipmunk call, without their Python
  wrappers) with their accumulated impulses cleared (:func:`warm_starts`): the solver's warm
  start, the one state a constraint carries from one step to the next.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial

import numpy as np
import pymunk
import pymunk.batch as pmb
from pymunk._chipmunk import ffi
from pymunk._chipmunk import lib as _cp

from estimation.kinematics import FloatArray

SUPPORTED_MAJOR = 7
"""The pymunk major version whose Chipmunk structs this module reads (``pyproject.toml`` pins
``pymunk>=7,<8``)."""
_FIELDS = (pmb.BodyFields.ANGLE | pmb.BodyFields.POSITION | pmb.BodyFields.VELOCITY
           | pmb.BodyFields.ANGULAR_VELOCITY)
# Chipmunk 7 structs in 8-byte words: cpConstraint is 13 (maxForce at 6); cpPivotJoint continues
# anchorA 13, anchorB 15, r1, r2, k, jAcc 25; cpGrooveJoint grv_n 13, grv_a 15, grv_b 17, anchorB,
# grv_tn, clamp, r1, r2, k, jAcc 32; cpSimpleMotor rate 13, iSum 14, jAcc 15.
_MAX_FORCE, _PIVOT_ANCHOR, _PIVOT_JACC, _GROOVE_A, _GROOVE_JACC, _WORDS = 6, 13, 25, 15, 32, 40
_MOTOR_RATE, _MOTOR_JACC = 13, 15


def check_version(version: str = pymunk.version) -> None:
    """Raise ``RuntimeError`` unless ``version`` is a pymunk of :data:`SUPPORTED_MAJOR`."""
    major = version.split(".")[0]
    if major != str(SUPPORTED_MAJOR):
        raise RuntimeError(f"caster_env.chipmunk reads Chipmunk structs laid out as in pymunk "
                           f"{SUPPORTED_MAJOR}.x; this is pymunk {version}")


check_version()


def space_stepper(space: pymunk.Space) -> Callable[[float], None]:
    """A function stepping ``space`` by ``dt`` [s] in Chipmunk directly (call ``space.step(0)``
    once first, so that pymunk has checked its bodies)."""
    return partial(_cp.cpSpaceStep, space._space)


def check_body_order(space: pymunk.Space, bodies: Sequence[pymunk.Body]) -> None:
    """Raise ``RuntimeError`` unless Chipmunk iterates the space's bodies in the order given
    (the rows of :class:`BodyBatch`)."""
    ids = pmb.Buffer()
    pmb.get_space_bodies(space, pmb.BodyFields.BODY_ID, ids)
    if list(memoryview(ids.int_buf()).cast("P")) != [b.id for b in bodies]:
        raise RuntimeError("this pymunk build iterates bodies out of insertion order")


class BodyBatch:
    """Every body's angle, position, velocity and angular velocity in one call each way.

    Rows follow the order the bodies were added: ``(angle, x, y, vx, vy, w)`` [rad, m, m, m/s,
    m/s, rad/s], the position and velocity of the body's mass centre.

    Args:
        space: the space whose bodies are read and written.
        rows: its number of bodies.
    """

    def __init__(self, space: pymunk.Space, rows: int) -> None:
        layout = pmb.get_body_layout(_FIELDS)
        if layout.float_stride != 6 or [layout[getattr(pmb.BodyFields, f)][0] for f in
                                        ("ANGLE", "POSITION", "VELOCITY", "ANGULAR_VELOCITY")] != [
                0, 1, 3, 5]:
            raise RuntimeError("this pymunk build packs batch body fields differently")
        self._space = space._space
        self.put = np.zeros((rows, 6))  # what write() sends
        self._got = np.zeros((rows + 1, 6))  # read() lands here (one spare row, never used)
        self._buffers = (pmb.Buffer(), pmb.Buffer())
        self._buffers[0].set_float_buf(self._got.reshape(-1))
        self._buffers[1].set_float_buf(self.put.reshape(-1))
        self._arrays = [b._float_arr for b in self._buffers]
        self._data = []
        for buffer in self._buffers:
            data = ffi.new("pmBatchedData *")
            data.fields = _FIELDS.value
            data.floatArray = buffer._float_arr
            data.intArray = buffer._int_arr
            self._data.append(data)
        self._get_fn = ffi.addressof(_cp, "pmSpaceBodyGetIteratorFuncBatched")
        self._set_fn = ffi.addressof(_cp, "pmSpaceBodySetIteratorFuncBatched")
        start = self._arrays[0].arr
        self.read()
        if self._arrays[0].arr != start or self._arrays[0].num != 6 * rows:
            raise RuntimeError("pymunk batch reads did not land in the given buffer")

    def read(self) -> FloatArray:
        """``(rows, 6)`` view of the bodies' state, valid until the next read."""
        self._arrays[0].num = 0
        _cp.cpSpaceEachBody(self._space, self._get_fn, self._data[0])
        return self._got[:-1]

    def write(self) -> None:
        """Send :attr:`put` to the bodies."""
        self._arrays[1].num = 0
        _cp.cpSpaceEachBody(self._space, self._set_fn, self._data[1])
        self._arrays[1].num = self.put.size


def impulse_pointers(joints: Sequence[pymunk.Constraint]) -> list[ffi.CData]:
    """``double *`` to each joint's accumulated impulse vector ``jAcc`` (on body b); ``p[0],
    p[1]`` are its x, y [N s] (a cffi index costs less than a numpy view's ``tolist``).

    Raises:
        RuntimeError: a joint whose struct does not hold its known ``max_force`` and anchor
            where Chipmunk 7 keeps them.
    """
    pointers = []
    for joint in joints:
        words = _words(joint)
        groove = isinstance(joint, pymunk.GrooveJoint)
        probe, known = (_GROOVE_A, joint.groove_a) if groove else (_PIVOT_ANCHOR, joint.anchor_a)
        if words[_MAX_FORCE] != joint.max_force or tuple(words[probe:probe + 2]) != tuple(known):
            raise RuntimeError("this pymunk build has an unexpected Chipmunk constraint layout")
        offset = _GROOVE_JACC if groove else _PIVOT_JACC
        pointers.append(ffi.cast("double *", joint._constraint) + offset)
    return pointers


def _words(constraint: pymunk.Constraint, count: int = _WORDS) -> FloatArray:
    """The first ``count`` 8-byte words of a constraint's Chipmunk struct, as doubles."""
    return np.frombuffer(ffi.buffer(ffi.cast("double *", constraint._constraint), 8 * count),
                         dtype=np.float64)


def impulse_buffers(joints: Sequence[pymunk.Constraint], check: bool = True) -> list[ffi.buffer]:
    """The 16 bytes of each joint's ``jAcc`` (x, y [N s]), for :func:`read_impulses`.

    Args:
        joints: pivot or groove joints.
        check: probe each joint's struct as :func:`impulse_pointers` does (``False``: joints
            built like ones already checked).
    """
    if check:
        return [ffi.buffer(pointer, 16) for pointer in impulse_pointers(joints)]
    return [ffi.buffer(ffi.cast("double *", joint._constraint)
                       + (_GROOVE_JACC if isinstance(joint, pymunk.GrooveJoint) else _PIVOT_JACC),
                       16) for joint in joints]


def read_impulses(buffers: Sequence[ffi.buffer]) -> FloatArray:
    """``(M, 2)`` impulse vectors of the joints behind ``buffers`` (:func:`impulse_buffers`), in
    one copy (a join of the buffers costs a fraction of indexing M pointers)."""
    return np.frombuffer(b"".join(buffers), dtype=np.float64).reshape(-1, 2)


def warm_starts(constraints: Sequence[pymunk.Constraint]) -> list[ffi.buffer]:
    """The bytes of each constraint's accumulated impulse ``jAcc`` (pivot and groove joints: a
    vector, simple motors: a scalar), for :func:`restart_constraints`.

    Raises:
        RuntimeError: a constraint of another kind, or whose struct does not hold its known
            ``max_force`` and anchor (a motor: its rate) where Chipmunk 7 keeps them.
    """
    buffers = []
    for constraint in constraints:
        if isinstance(constraint, pymunk.SimpleMotor):
            words = _words(constraint, _MOTOR_JACC + 1)
            if words[_MAX_FORCE] != constraint.max_force or words[_MOTOR_RATE] != constraint.rate:
                raise RuntimeError("this pymunk build has an unexpected Chipmunk motor layout")
            buffers.append(ffi.buffer(ffi.cast("double *", constraint._constraint)
                                      + _MOTOR_JACC, 8))
        elif isinstance(constraint, (pymunk.PivotJoint, pymunk.GrooveJoint)):
            buffers += impulse_buffers([constraint])
        else:
            raise RuntimeError(f"no known jAcc in a {type(constraint).__name__}")
    return buffers


def restart_body(body: pymunk.Body, mass: float, moment: float, cog: tuple[float, float],
                 angle: float, position: tuple[float, float],
                 frame: pymunk.Body | None = None) -> None:
    """Set a dynamic body at rest with these mass properties and pose, as pymunk's setters do:
    the angle before the position, so that the position follows from the angle and the centre
    of mass alone, whatever the body held.

    Args:
        body: the body.
        mass [kg], moment [kg m^2], cog [m]: its mass properties (centre of mass in its frame).
        angle [rad], position [m]: its pose; ``position`` in the frame of ``frame`` if given
            (``frame.local_to_world(position)``), else in the world.
    """
    b = body._body
    _cp.cpBodySetMass(b, mass)
    _cp.cpBodySetMoment(b, moment)
    _cp.cpBodySetCenterOfGravity(b, cog)
    _cp.cpBodySetAngle(b, angle)
    _cp.cpBodySetPosition(b, position if frame is None
                          else _cp.cpBodyLocalToWorld(frame._body, position))
    _cp.cpBodySetVelocity(b, (0.0, 0.0))
    _cp.cpBodySetAngularVelocity(b, 0.0)
    _cp.cpBodySetForce(b, (0.0, 0.0))
    _cp.cpBodySetTorque(b, 0.0)


def restart_constraints(anchors: Sequence[tuple[pymunk.PivotJoint, tuple[float, float]]],
                        caps: Sequence[tuple[pymunk.Constraint, float]],
                        buffers: Sequence[ffi.buffer]) -> None:
    """Set pivot joints' first anchors and constraints' force caps (``anchor_a`` and
    ``max_force`` of pymunk), and zero the accumulated impulses behind ``buffers``
    (:func:`warm_starts`): the constraints start the next step as newly built ones do."""
    for joint, anchor in anchors:
        _cp.cpPivotJointSetAnchorA(joint._constraint, anchor)
    for constraint, force in caps:
        _cp.cpConstraintSetMaxForce(constraint._constraint, force)
    for buffer in buffers:
        buffer[:] = bytes(len(buffer))
