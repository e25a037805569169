"""The pymunk world against the kinematic model, friction, passive pushing and bad specs.

The world never calls the model; these tests drive it with wheel rates from the TRUE kinematics
(``inverse_jacobian`` with the true positions and the world's current link angles) and compare.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from caster_env.physics import CasterWorld, WorldSpec, wheel_loads
from caster_env.shapes import default_nominal, named_shape, polygon_area, polygon_centroid
from estimation.kinematics import CasterGeometry, inverse_jacobian, wrap_angle

GEOMETRY = CasterGeometry()
NOMINAL = np.array([[0.5, 0.3], [-0.5, 0.3], [-0.5, -0.3], [0.5, -0.3]])
TRUE = NOMINAL + [[0.02, -0.01], [0.0, 0.03], [-0.02, 0.0], [0.01, 0.01]]
SUBSTEPS = 5  # 100 Hz control at the default 500 Hz physics


def _rates(world: CasterWorld, positions: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Joint rates eq. (2) gives for ``twist`` at the world's current link angles, (N, 3)."""
    phi = world.joint_angles[:, 2]
    return inverse_jacobian(GEOMETRY, positions[:, 0], positions[:, 1], phi) @ twist


def _drive(world: CasterWorld, positions: np.ndarray, profile, steps: int,
           substeps: int = SUBSTEPS):
    """Drive with the true kinematics; yield (commanded twist at the step's end, world) per step."""
    span = substeps * world.spec.physics_dt
    for _ in range(steps):
        rates = _rates(world, positions, profile(world.time + 0.5 * span))
        world.step(rates[:, :2], substeps)
        yield profile(world.time), world


def _turning(t: float) -> np.ndarray:
    """Forward, sideways and turning, ramped in over 2 s (acceleration <= 0.1 m/s^2)."""
    return np.array([0.2, 0.05, 0.4]) * min(1.0, t / 2.0)


def _check_follows_model(vertices: np.ndarray, positions: np.ndarray, seconds: float,
                         substeps: int = SUBSTEPS) -> None:
    world = CasterWorld(WorldSpec(vertices, positions, GEOMETRY,
                                  initial_phi=np.array([3.0, 2.0, 1.0, 0.0])[: len(positions)]))
    span = substeps * world.spec.physics_dt
    steps = int(round(seconds / span))
    previous = None
    for k, (target, w) in enumerate(_drive(world, positions, _turning, steps, substeps)):
        rates = _rates(w, positions, w.twist)
        command = w.joint_rates[:, :2]
        if previous is not None and k * span > 2.5:  # casters settled after the ramp
            # Tolerances: (a) commands are held over a step while the consistent rates move on,
            # so half of the change of the command over a step; (b) creep, each wheel sliding at
            # |F| / c with c >= creep * N_w (WorldSpec), over r for a wheel rate and over the
            # caster offset s for the swivel rate (side creep of the axle); 10 % for rounding.
            hold = 0.5 * np.abs(command - previous).max()
            force = np.linalg.norm(w.wheel_forces, axis=-1)
            creep = (force / (w.spec.creep * w.wheel_loads)).max()
            wheel_tol = 1.1 * (hold + creep / GEOMETRY.wheel_radius)
            swivel_tol = 1.1 * (hold + creep / GEOMETRY.offset)
            assert np.abs(command - rates[:, :2]).max() <= wheel_tol
            assert np.abs(w.joint_rates[:, 2] - rates[:, 2]).max() <= swivel_tol
            # the object follows the commanded twist up to the change of the command over one
            # step (acceleration x step) plus the creep (over the smallest lever for w)
            lever = np.hypot(*positions.T).min()
            change = 0.1 * span * np.ones(3)  # |d twist / dt| <= 0.1 [m/s^2, rad/s^2]
            slack = 1.1 * (change + creep * np.array([1.0, 1.0, 1.0 / lever]))
            assert np.all(np.abs(w.twist - target) <= slack)
        previous = command


@pytest.mark.parametrize("substeps", [5, 10])  # 100 Hz and 50 Hz control
def test_world_follows_true_kinematics_and_eq2(substeps):
    _check_follows_model(named_shape("rectangle"), TRUE, seconds=6.0, substeps=substeps)


def test_concave_object_follows_true_kinematics():
    table = named_shape("table")
    positions = default_nominal(table, 4)
    _check_follows_model(table, positions, seconds=4.0)


def test_concave_object_mass_properties_follow_shape():
    table = named_shape("table")
    world = CasterWorld(WorldSpec(table, default_nominal(table, 4), GEOMETRY, mass=20.0))
    # polar moment of the polygon about its centroid, by the triangle-fan formula
    x, y = table[:, 0], table[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = polygon_area(table)
    centroid = polygon_centroid(table)
    polar_origin = (cross * (x * x + x * xn + xn * xn + y * y + y * yn + yn * yn)).sum() / 12.0
    polar = polar_origin - area * centroid @ centroid
    assert world.center_of_mass == pytest.approx(centroid, abs=1e-9)
    assert world.object_moment == pytest.approx(20.0 / area * polar, rel=1e-6)


def _translate(world: CasterWorld, acceleration: float, steps: int) -> tuple[float, bool]:
    """Command a forward speed ramp at ``acceleration``; return max slip and whether any wheel
    reached its friction limit."""
    slip, sliding = 0.0, False
    for _, w in _drive(world, NOMINAL, lambda t: np.array([acceleration * t, 0.0, 0.0]), steps):
        slip, sliding = max(slip, w.slip.max()), sliding or bool(w.sliding.any())
    return slip, sliding


def test_slip_appears_above_mu_g_and_not_below():
    spec = WorldSpec(named_shape("rectangle"), NOMINAL, GEOMETRY)
    mu_g = spec.mu * spec.gravity  # [m/s^2], what the friction of all wheels can give all mass
    # stay below the wheel speed limit: v = a t < r * max_wheel_speed
    steps = int(0.9 * GEOMETRY.wheel_radius * spec.max_wheel_speed / (1.5 * mu_g) / 0.01)
    slow_slip, slow_sliding = _translate(CasterWorld(spec), 0.5 * mu_g, steps)
    fast_slip, fast_sliding = _translate(CasterWorld(spec), 1.5 * mu_g, steps)
    # below: only creep, at most the friction limit over c = creep * N_w
    assert not slow_sliding
    assert slow_slip <= spec.mu / spec.creep
    # above: the wheels outrun the object by the excess acceleration (0.5 mu g) times time
    assert fast_sliding
    assert fast_slip >= 0.5 * (0.5 * mu_g) * (steps - 1) * 0.01


def test_sliding_wheels_stay_on_the_friction_circle():
    spec = WorldSpec(named_shape("rectangle"), NOMINAL, GEOMETRY)
    world = CasterWorld(spec)
    world.step(np.full((4, 2), 20.0), SUBSTEPS)  # wheels spin up at once: all slide
    forces = np.linalg.norm(world.wheel_forces, axis=-1)
    assert world.sliding.all()
    assert forces == pytest.approx(spec.mu * world.wheel_loads, rel=1e-9)


def test_passive_push_casters_swivel_to_trail():
    spec = WorldSpec(named_shape("rectangle"), TRUE, GEOMETRY, passive=True,
                     initial_phi=np.array([0.5 * math.pi, -0.5 * math.pi, 2.0, -2.5]))
    world = CasterWorld(spec)
    push = np.array([40.0, 10.0, 0.0])  # [N, N, N m] world frame, at the object frame's origin
    for _ in range(300):  # 3 s: the casters travel ~50 offsets
        world.step(None, SUBSTEPS, push)
    assert world.twist[0] > 0.1  # it moves
    vx, vy, yaw_rate = world.twist
    pivot_velocity = np.array([vx, vy]) + yaw_rate * np.column_stack([-TRUE[:, 1], TRUE[:, 0]])
    trailing = np.arctan2(-pivot_velocity[:, 1], -pivot_velocity[:, 0])  # object frame
    phi = world.joint_angles[:, 2]
    # a trailing caster turns to its steady angle over a few offsets s of travel; what is left
    # is the swivel needed by the (small) yaw of the object, w s / |v_P| per rad
    swivel = abs(yaw_rate) * GEOMETRY.offset / np.hypot(*pivot_velocity.T).min()
    assert np.abs(wrap_angle(phi - trailing)).max() < 0.05 + swivel
    assert world.slip.max() < 1e-3  # rolling without side slip


def test_passive_wheels_roll_with_the_ground():
    spec = WorldSpec(named_shape("rectangle"), NOMINAL, GEOMETRY, passive=True,
                     initial_phi=np.full(4, math.pi))  # trailing a push along +x
    world = CasterWorld(spec)
    for _ in range(100):
        world.step(None, SUBSTEPS, np.array([30.0, 0.0, 0.0]))
    distance = world.pose[0]
    # pure translation with trailing casters: each wheel rolled backwards by the distance / r
    # (positive rate rolls along e, which points backwards); trapezoid integration error only
    assert world.joint_angles[:, :2] == pytest.approx(np.full((4, 2), -distance / 0.025), rel=1e-9)


def test_same_inputs_same_world():
    def run() -> np.ndarray:
        shape = named_shape("l-shape")
        world = CasterWorld(WorldSpec(shape, default_nominal(shape, 3), GEOMETRY,
                                      initial_phi=np.array([0.1, 1.0, 2.0])))
        for k in range(50):
            world.step(np.full((3, 2), 2.0 + 0.1 * k), SUBSTEPS)
        return np.concatenate([world.pose, world.joint_angles.ravel(), world.wheel_forces.ravel()])

    assert np.array_equal(run(), run())


def test_wheel_loads_balance_the_weight():
    spec = WorldSpec(named_shape("triangle"), default_nominal(named_shape("triangle"), 3), GEOMETRY)
    loads = wheel_loads(spec)
    total = (spec.mass + 3 * spec.link_mass) * spec.gravity
    assert loads.sum() == pytest.approx(total)
    # moments about the centroid balance (links carry their own weight at their own axis)
    object_share = loads.sum(axis=1) - spec.link_mass * spec.gravity
    arm = spec.caster_positions - polygon_centroid(spec.vertices)
    moment = (object_share[:, None] * arm).sum(axis=0)
    assert moment == pytest.approx([0.0, 0.0], abs=1e-9)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"mass": -1.0}, "mass"),
        ({"mu": 0.0}, "mu"),
        ({"link_mass": float("nan")}, "link_mass"),
        ({"physics_dt": 0.0}, "physics_dt"),
        ({"max_wheel_speed": -2.0}, "max_wheel_speed"),
        ({"pivot_friction": -0.1}, "pivot_friction"),
        ({"creep": 0.0}, "creep"),
        ({"solver_iterations": 0}, "solver_iterations"),
        ({"initial_phi": np.zeros(3)}, "initial_phi"),
        ({"initial_pose": (0.0, 1.0)}, "initial_pose"),
        ({"vertices": [[0, 0], [1, 0]]}, "vertices"),
        ({"caster_positions": np.zeros((9, 2))}, "caster_positions"),
        ({"caster_positions": [[0.5, 0.3], [-0.5, 0.3], [0.9, 0.0]]}, "caster 2"),
        ({"caster_positions": [[0.5, 0.3], [0.52, 0.3]]}, "casters 0 and 1"),
        ({"caster_positions": [[0.5, 0.3], [0.5, -0.3], [0.3, 0.0]]}, "caster_positions"),
    ],
)
def test_bad_spec_values_name_the_field(change, field):
    args = {"vertices": named_shape("rectangle"), "caster_positions": NOMINAL, "geometry": GEOMETRY}
    args.update(change)
    with pytest.raises(ValueError, match=field):
        CasterWorld(WorldSpec(**args))


def test_bad_step_arguments_name_the_argument():
    world = CasterWorld(WorldSpec(named_shape("rectangle"), NOMINAL, GEOMETRY))
    with pytest.raises(ValueError, match="wheel_rate_commands"):
        world.step(np.zeros((3, 2)), SUBSTEPS)
    with pytest.raises(ValueError, match="n_substeps"):
        world.step(None, 0)
    with pytest.raises(ValueError, match="wrench"):
        world.step(None, SUBSTEPS, np.array([1.0, np.nan, 0.0]))
