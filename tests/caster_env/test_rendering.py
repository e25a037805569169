"""Rendering: headless rgb_array frames show the state; human mode runs on the dummy driver."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import caster_env
from caster_env.rendering import WINDOW_SIZE, Renderer, Scene, to_world
from caster_env.shapes import default_nominal, named_shape
from estimation.kinematics import CasterGeometry


def scene(pose=(0.0, 0.0, 0.0), std=0.05) -> Scene:
    vertices = named_shape("rectangle")
    nominal = default_nominal(vertices, 4)
    return Scene(
        vertices=vertices, pose=np.array(pose), goal=np.array([1.0, 0.5, 0.3]),
        start=np.zeros(3), true_positions=nominal + 0.02, estimated_positions=nominal,
        position_std=np.full((4, 2), std), estimated_pose=np.array(pose) + 0.01,
        joint_angles=np.zeros((4, 3)), geometry=CasterGeometry(), arena_radius=2.5,
    )


def test_rgb_array_frame_shows_the_object_where_it_is():
    renderer = Renderer("rgb_array", arena_radius=2.5)
    frame = renderer.draw(scene())
    assert frame.shape == (WINDOW_SIZE, WINDOW_SIZE, 3) and frame.dtype == np.uint8
    centre = frame[WINDOW_SIZE // 2 - 5 : WINDOW_SIZE // 2 + 5, WINDOW_SIZE // 2 + 20]
    assert (centre != 255).any()  # the object's fill covers the middle of the canvas
    moved = renderer.draw(scene(pose=(-1.5, -1.5, 1.0)))
    assert not np.array_equal(frame, moved)
    assert (moved[WINDOW_SIZE // 2, WINDOW_SIZE // 2 + 20] == 255).all()  # nothing there now
    renderer.close()


def test_to_world_rotates_then_translates():
    pts = to_world(np.array([[1.0, 0.0], [0.0, 2.0]]), np.array([1.0, -1.0, np.pi / 2]))
    np.testing.assert_allclose(pts, [[1.0, 0.0], [-1.0, -1.0]], atol=1e-12)


def test_human_mode_draws_to_a_window_and_returns_none():
    renderer = Renderer("human", arena_radius=2.5, fps=1000)
    assert renderer.draw(scene()) is None
    renderer.close()
    with pytest.raises(ValueError, match="render mode must be human or rgb_array"):
        Renderer("ansi", arena_radius=2.5)


def test_env_renders_rgb_array_and_human():
    env = gym.make(caster_env.ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    env.step(np.ones(8, dtype=np.float32))
    for _ in range(20):
        env.step(np.ones(8, dtype=np.float32))
    later = env.render()
    assert first.shape == (WINDOW_SIZE, WINDOW_SIZE, 3) and not np.array_equal(first, later)
    env.close()
    env.close()  # closing twice is allowed
    human = gym.make(caster_env.ENV_ID, render_mode="human")
    human.reset(seed=0)  # renders the first frame
    assert human.render() is None
    human.step(np.zeros(8, dtype=np.float32))
    human.close()


def test_render_without_mode_warns_and_returns_none():
    env = gym.make(caster_env.ENV_ID).unwrapped
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_pygame_is_not_imported_until_rendering():
    code = ("import sys, gymnasium as gym, caster_env; env = gym.make('ActiveCaster-v0'); "
            "env.reset(seed=0); env.step(env.action_space.sample()); "
            "print('pygame' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
