"""What fixes a simulated world (:class:`WorldSpec`) and how its weight rests on the wheels.

Pure numpy/scipy: :mod:`caster_env.physics` builds the pymunk world from a spec and re-exports
both names.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import minimize

from caster_env.shapes import check_polygon, polygon_centroid, validate_casters
from estimation import defaults
from estimation.kinematics import CasterGeometry, FloatArray

MAX_CASTERS = defaults.MAX_CASTERS
LOAD_FLOOR = 0.05  # smallest caster load, as a fraction of an even share


@dataclass(frozen=True, eq=False)
class WorldSpec:
    """Everything that fixes a world, validated on construction (ValueError naming the field).

    Args:
        vertices: ``(M, 2)`` object polygon in the object frame [m], convex or concave.
        caster_positions: ``(N, 2)`` TRUE steering-axis positions ``(a_i, b_i)`` [m], 1 <= N <= 8,
            each inside the polygon, pairwise at least ``2 l`` apart.
        geometry: caster dimensions ``r, l, alpha``.
        mass: object mass [kg]; its inertia follows from the polygon.
        link_mass: mass of each caster link with its wheels [kg].
        mu: wheel-ground friction coefficient.
        pivot_friction: Coulomb friction torque of each passive pivot [N m].
        max_wheel_speed: motor speed limit [rad/s].
        max_wheel_torque: motor torque limit [N m].
        physics_dt: one substep [s].
        passive: no motors, free-rolling wheels (the object is moved by ``step``'s ``wrench``).
        initial_pose: world pose ``(x, y, Phi)`` of the object frame at t = 0 [m, m, rad].
        initial_phi: ``(N,)`` link angles at t = 0 [rad]; ``None``: all 0.
        gravity: [m/s^2], for the wheel loads.
        rolling_resistance: passive mode: rolling resistance per unit normal load.
        creep: driven mode: tyre creep [s/m]; a wheel passing the horizontal force ``F`` under the
            load ``N_w`` slides at ``F / (creep N_w)`` below the friction limit. Raised where
            needed for the feedback to settle, to ``iterations * n_substeps * link_mass /
            (CREEP_GAIN dt N_w)`` (the stiffness with which the rigid solver answers).
        solver_iterations: Chipmunk solver iterations per substep.
    """

    vertices: np.ndarray
    caster_positions: np.ndarray
    geometry: CasterGeometry = CasterGeometry()
    mass: float = defaults.OBJECT_MASS  # [kg]
    link_mass: float = defaults.LINK_MASS  # [kg]
    mu: float = defaults.FRICTION
    pivot_friction: float = 0.0  # [N m]
    max_wheel_speed: float = defaults.MAX_WHEEL_SPEED  # [rad/s]
    max_wheel_torque: float = defaults.MAX_WHEEL_TORQUE  # [N m]
    physics_dt: float = 1 / defaults.PHYSICS_RATE  # [s]
    passive: bool = False
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_phi: np.ndarray | None = None
    gravity: float = 9.81  # [m/s^2]
    rolling_resistance: float = 0.0
    creep: float = 500.0  # [s/m]
    solver_iterations: int = 10

    def __post_init__(self) -> None:
        if not isinstance(self.geometry, CasterGeometry):
            raise ValueError(f"geometry must be a CasterGeometry, "
                             f"got {type(self.geometry).__name__}")
        vertices = check_polygon(self.vertices, "vertices")
        positions = np.array(self.caster_positions, dtype=float)
        if positions.ndim != 2 or positions.shape[1] != 2 or not 1 <= len(positions) <= MAX_CASTERS:
            raise ValueError(f"caster_positions must have shape (N, 2) with 1 <= N <= "
                             f"{MAX_CASTERS}, got {positions.shape}")
        positions = validate_casters(vertices, positions, self.geometry, name="caster")
        for name in ("mass", "link_mass", "mu", "max_wheel_speed", "max_wheel_torque", "gravity",
                     "creep", "physics_dt"):
            _check_number(name, getattr(self, name), positive=True)
        for name in ("pivot_friction", "rolling_resistance"):
            _check_number(name, getattr(self, name), positive=False)
        if self.physics_dt > 0.05:
            raise ValueError(f"physics_dt must be at most 0.05 s, got {self.physics_dt!r}")
        if not isinstance(self.passive, (bool, np.bool_)):
            raise ValueError(f"passive must be True or False, got {self.passive!r}")
        if not is_count(self.solver_iterations):
            raise ValueError(f"solver_iterations must be an integer >= 1, "
                             f"got {self.solver_iterations!r}")
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "caster_positions", positions)
        self._set_start(self.initial_pose, self.initial_phi)

    def _set_start(self, initial_pose: object, initial_phi: object) -> None:
        pose = np.array(initial_pose, dtype=float)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"initial_pose must be 3 finite numbers (x, y, Phi), "
                             f"got {initial_pose!r}")
        n = len(self.caster_positions)
        phi = np.zeros(n) if initial_phi is None else np.array(initial_phi, dtype=float)
        if phi.shape != (n,) or not np.all(np.isfinite(phi)):
            raise ValueError(f"initial_phi must hold {n} finite link angles [rad], "
                             f"got shape {phi.shape}")
        object.__setattr__(self, "initial_pose", tuple(float(v) for v in pose))
        object.__setattr__(self, "initial_phi", phi)

    def started(self, initial_pose: ArrayLike, initial_phi: ArrayLike | None) -> WorldSpec:
        """This world starting at another pose and link angles (only they are checked again: a
        new episode of an object whose outline and casters were checked once)."""
        spec = copy.copy(self)
        spec._set_start(initial_pose, initial_phi)
        return spec

    @property
    def n_casters(self) -> int:
        return len(self.caster_positions)


def wheel_loads(spec: WorldSpec) -> FloatArray:
    """Static normal load of every wheel ``(N, 2)`` [N].

    The object's weight acts at its centroid and is shared among the casters as the least-norm
    solution of static equilibrium (vertical force and both tipping moments), each caster's load
    taken at its steering axis (the ~4 cm from axis to wheels is neglected). If that leaves a
    caster below ``LOAD_FLOOR`` of an even share, the least-norm solution with that floor is used.
    Each link carries its own weight; each caster's load is split evenly over its two wheels. With
    N <= 2, or all casters on one line, the object's weight is split evenly: the object is assumed
    supported (held level by whoever pushes it).

    Raises:
        ValueError: when the centre of mass lies outside the casters' support polygon.
    """
    positions = spec.caster_positions
    n = len(positions)
    weight = spec.mass * spec.gravity  # [N]
    even = np.full(n, weight / n)
    if n <= 2 or np.linalg.matrix_rank(positions - positions[0], tol=1e-9) < 2:
        caster = even
    else:
        system = np.vstack([np.ones(n), positions.T])  # rows: force, moments about y and x
        target = weight * np.concatenate([[1.0], polygon_centroid(spec.vertices)])
        caster = np.linalg.lstsq(system, target, rcond=None)[0]
        floor = LOAD_FLOOR * weight / n
        if caster.min() < floor:
            caster = _floored_loads(system, target, floor, even)
    caster = caster + spec.link_mass * spec.gravity
    return np.repeat(0.5 * caster[:, None], 2, axis=1)


def _floored_loads(system: FloatArray, target: FloatArray, floor: float,
                   start: FloatArray) -> FloatArray:
    """Least-norm loads, each at least ``floor``, that balance the weight."""
    result = minimize(lambda f: 0.5 * f @ f, start, jac=lambda f: f, method="SLSQP",
                      bounds=[(floor, None)] * len(start),
                      constraints=[{"type": "eq", "fun": lambda f: system @ f - target,
                                    "jac": lambda f: system}])
    if not result.success or np.abs(system @ result.x - target).max() > 1e-6 * target[0]:
        raise ValueError("caster_positions: the centre of mass lies outside the casters' "
                         "support polygon (the object would tip over)")
    return result.x


def is_count(value: object) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 1


def _check_number(name: str, value: object, positive: bool) -> None:
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    if not ok or not math.isfinite(value) or (value <= 0 if positive else value < 0):
        need = "positive" if positive else "non-negative"
        raise ValueError(f"{name} must be a {need} finite number, got {value!r}")
