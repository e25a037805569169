"""The scripted pusher as an agent: the operator's push for what a person sees, one or a batch."""

import math

import numpy as np
import pytest

from agents.pusher import PusherAgent, pusher_observation
from caster_env.operator import ScriptedPusher
from caster_env.physics import CasterWorld, WorldSpec
from caster_env.shapes import default_nominal, named_shape
from estimation.kinematics import CasterGeometry


def test_agent_pushes_as_the_operator_does_on_the_passive_world() -> None:
    vertices = named_shape("rectangle")
    world = CasterWorld(WorldSpec(vertices, default_nominal(vertices, 4), CasterGeometry(),
                                  passive=True, initial_phi=np.full(4, math.pi)))
    pusher = ScriptedPusher("semicircle", duration=5.0)
    agent = PusherAgent(pusher)
    observations = []
    for _ in range(50):
        obs = pusher_observation(world.time, world.pose, world.twist)
        wrench, state = agent.predict(obs)
        assert state is None
        np.testing.assert_array_equal(wrench, pusher.wrench(world.time, world.pose, world.twist))
        observations.append(obs)
        world.step(None, 10, wrench)
    assert math.hypot(*world.pose[:2]) > 0.05  # the push moved the object
    batch, _ = agent.predict(np.stack(observations))
    assert batch.shape == (50, 3)
    for obs, row in zip(observations, batch, strict=True):
        np.testing.assert_array_equal(row, agent.predict(obs)[0])


def test_a_wrong_observation_shape_names_the_layout() -> None:
    agent = PusherAgent(ScriptedPusher())
    with pytest.raises(ValueError, match=r"\(t, x, y, Phi, vx, vy, w\), got \(6,\)"):
        agent.predict(np.zeros(6))
