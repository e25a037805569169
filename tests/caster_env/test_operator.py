"""The scripted pusher: its paths, its PD push with limits, and a push of the simulated world."""

from __future__ import annotations

import math

import numpy as np
import pytest

from caster_env.operator import ScriptedPusher
from caster_env.physics import CasterWorld, WorldSpec
from caster_env.shapes import named_shape
from estimation.kinematics import CasterGeometry, rotation, wrap_angle

NOMINAL = np.array([[0.5, 0.3], [-0.5, 0.3], [-0.5, -0.3], [0.5, -0.3]])


def test_semicircle_reference_is_the_papers_half_circle():
    pusher = ScriptedPusher("semicircle", radius=1.0, speed=0.2, duration=30.0)
    end, end_velocity = pusher.reference(30.0)
    # forward along +x turning left: the half circle ends 2 R to the left, facing back
    assert end == pytest.approx([0.0, 2.0, math.pi], abs=1e-6)
    assert end_velocity == pytest.approx(np.zeros(3))
    for t in np.arange(2.0, 15.0, 0.5):  # cruising
        pose, velocity = pusher.reference(t)
        assert math.hypot(pose[0], pose[1] - 1.0) == pytest.approx(1.0, abs=1e-6)  # on the circle
        assert math.hypot(*velocity[:2]) == pytest.approx(0.2, rel=1e-6)
        assert velocity[2] == pytest.approx(0.2, rel=1e-6)  # v / R
        # the object's x-axis along the direction of travel
        travel = math.atan2(velocity[1], velocity[0])
        assert wrap_angle(pose[2] - travel) == pytest.approx(0.0, abs=1e-3)


def test_random_path_is_seeded_turns_and_crabs():
    def path(seed: int) -> np.ndarray:
        pusher = ScriptedPusher("random", duration=30.0, rng=np.random.default_rng(seed))
        return np.array([np.concatenate(pusher.reference(t)) for t in np.arange(0.0, 30.0, 0.1)])

    a, b, c = path(4), path(4), path(5)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    turned = np.abs(np.diff(np.unwrap(a[:, 2]))).sum()
    assert turned > 1.0  # [rad]: the positions are observable only when the object turns
    sideways = [(rotation(-p[2]) @ p[3:5])[1] for p in a]
    assert np.abs(sideways).max() > 0.02  # [m/s]: it also moves sideways in the object frame


def test_push_points_at_the_reference_and_respects_limits():
    pusher = ScriptedPusher("semicircle", max_force=50.0, max_torque=8.0)
    target, _ = pusher.reference(5.0)
    behind = target - np.array([0.01, 0.0, 0.0])
    small = pusher.wrench(5.0, behind, np.zeros(3))
    assert small[0] > 0 and math.hypot(*small[:2]) < 50.0
    far = pusher.wrench(5.0, target - np.array([3.0, -4.0, 2.0]), np.zeros(3))
    assert math.hypot(*far[:2]) == pytest.approx(50.0)
    assert far[:2] / 50.0 == pytest.approx(np.array([3.0, -4.0]) / 5.0, abs=0.05)  # mostly P
    assert far[2] == pytest.approx(8.0)


def test_pusher_moves_the_passive_world_along_the_semicircle():
    world = CasterWorld(WorldSpec(named_shape("rectangle"), NOMINAL, CasterGeometry(),
                                  passive=True, initial_phi=np.full(4, math.pi)))
    pusher = ScriptedPusher("semicircle", duration=20.0)
    worst = 0.0
    while world.time < 20.0 - 1e-9:
        world.step(None, 5, pusher.wrench(world.time, world.pose, world.twist))
        ref, _ = pusher.reference(world.time)
        worst = max(worst, math.hypot(*(ref[:2] - world.pose[:2])))
    # a person keeps a drawn path to a few centimetres: 5 cm is 5 % of the radius
    assert worst < 0.05
    assert world.pose[:2] == pytest.approx([0.0, 2.0], abs=0.02)
    assert abs(wrap_angle(world.pose[2] - math.pi)) < 0.02


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"path": "zigzag"}, "path"),
        ({"speed": -0.2}, "speed"),
        ({"radius": 0.0}, "radius"),
        ({"max_force": float("inf")}, "max_force"),
        ({"initial_pose": (0.0, 0.0)}, "initial_pose"),
    ],
)
def test_bad_values_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ScriptedPusher(**kwargs)
