"""Top-down drawing of ``ActiveCaster-v0`` with pygame (the env imports this module only when it
renders, so pygame loads only then).

Drawn: the arena (grey circle around the start), the goal pose (green outline), the object at
its true pose (blue) and at its estimated pose (orange outline), each caster's link, axle and
wheels (dark grey), and where the estimator believes the casters are (red crosses, with a circle
of two standard deviations), placed with the TRUE pose so their error is visible.
Headless ``rgb_array`` rendering works with ``SDL_VIDEODRIVER=dummy``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")  # before pygame is imported

import numpy as np  # noqa: E402
import pygame  # noqa: E402

from estimation.kinematics import CasterGeometry, FloatArray  # noqa: E402

WINDOW_SIZE = 600  # [px], square
_MARGIN = 0.2  # [m] shown beyond the arena
_WHITE, _GREY, _DARK = (255, 255, 255), (200, 200, 200), (60, 60, 60)
_BLUE, _EDGE, _GREEN = (150, 190, 235), (30, 70, 140), (40, 160, 60)
_ORANGE, _RED = (240, 140, 20), (210, 30, 30)


@dataclass(frozen=True)
class Scene:
    """What one frame shows (world frame [m, rad] unless said otherwise)."""

    vertices: FloatArray  # (M, 2) outline, object frame
    pose: FloatArray  # (3,) true pose
    goal: FloatArray  # (3,)
    start: FloatArray  # (3,) the arena is centred on its position
    true_positions: FloatArray  # (N, 2) object frame
    estimated_positions: FloatArray  # (N, 2) object frame
    position_std: FloatArray  # (N, 2)
    estimated_pose: FloatArray  # (3,)
    joint_angles: FloatArray  # (N, 3) true (theta_L, theta_R, phi)
    geometry: CasterGeometry
    arena_radius: float  # [m]


def to_world(points: FloatArray, pose: FloatArray) -> FloatArray:
    """Object-frame points ``(K, 2)`` to the world frame, for the pose ``(x, y, Phi)``."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return points @ np.array([[c, s], [-s, c]]) + pose[:2]


class Renderer:
    """A pygame canvas for one env: a window (``human``) or an off-screen surface.

    Args:
        mode: ``"human"`` or ``"rgb_array"``.
        arena_radius: radius of the area shown around the start [m].
        fps: frame rate of the ``human`` window [1/s].
        size: canvas side [px].
    """

    def __init__(self, mode: str, arena_radius: float, fps: float = 50.0, size: int = WINDOW_SIZE):

        if mode not in ("human", "rgb_array"):
            raise ValueError(f"render mode must be human or rgb_array, got {mode!r}")
        self.mode, self.fps, self.size = mode, fps, size
        self.scale = size / (2.0 * (arena_radius + _MARGIN))  # [px/m]
        if mode == "human":
            pygame.display.init()
            self._window: Any = pygame.display.set_mode((size, size))
            pygame.display.set_caption("ActiveCaster-v0")
            self._clock: Any = pygame.time.Clock()
        self._canvas: Any = pygame.Surface((size, size))

    def draw(self, scene: Scene) -> np.ndarray | None:
        """Draw one frame; returns ``(size, size, 3)`` uint8 for ``rgb_array``, else ``None``."""
        canvas, centre = self._canvas, scene.start[:2]
        canvas.fill(_WHITE)
        pygame.draw.circle(canvas, _GREY, self._px(centre[None], centre)[0],
                           round(scene.arena_radius * self.scale), width=2)
        outline = scene.vertices
        pygame.draw.polygon(canvas, _GREEN, self._px(to_world(outline, scene.goal), centre), 2)
        body = self._px(to_world(outline, scene.pose), centre)
        pygame.draw.polygon(canvas, _BLUE, body)
        pygame.draw.polygon(canvas, _EDGE, body, 2)
        heading = to_world(np.array([[0.0, 0.0], [0.15, 0.0]]), scene.pose)
        pygame.draw.line(canvas, _EDGE, *self._px(heading, centre), 3)
        estimate = self._px(to_world(outline, scene.estimated_pose), centre)
        pygame.draw.polygon(canvas, _ORANGE, estimate, 1)
        self._draw_casters(canvas, scene, centre)
        if self.mode == "human":
            self._window.blit(canvas, (0, 0))
            pygame.event.pump()
            pygame.display.flip()
            self._clock.tick(self.fps)
            return None
        return np.transpose(pygame.surfarray.array3d(canvas), (1, 0, 2))

    def close(self) -> None:
        """Close the window (``human``)."""
        if self.mode == "human":
            pygame.display.quit()

    def _draw_casters(self, canvas: Any, scene: Scene, centre: FloatArray) -> None:
        g = scene.geometry
        pivots = to_world(scene.true_positions, scene.pose)
        for pivot, phi in zip(pivots, scene.joint_angles[:, 2], strict=True):
            psi = scene.pose[2] + phi  # link direction in the world [rad]
            axle = pivot + g.offset * np.array([math.cos(psi), math.sin(psi)])
            wheels = [pivot + g.link_length * np.array([math.cos(psi + k), math.sin(psi + k)])
                      for k in (-g.link_angle, g.link_angle)]
            along = g.wheel_radius * np.array([math.cos(psi), math.sin(psi)])
            pygame.draw.line(canvas, _DARK, *self._px(np.array([pivot, axle]), centre), 2)
            pygame.draw.line(canvas, _DARK, *self._px(np.array(wheels), centre), 2)
            for w in wheels:
                tread = self._px(np.array([w - along, w + along]), centre)
                pygame.draw.line(canvas, _DARK, *tread, 4)
            pygame.draw.circle(canvas, _DARK, self._px(pivot[None], centre)[0], 3)
        believed = to_world(scene.estimated_positions, scene.pose)
        spread = scene.position_std.max(axis=1)  # [m]
        for (x, y), std in zip(self._px(believed, centre), spread, strict=True):
            pygame.draw.line(canvas, _RED, (x - 5, y - 5), (x + 5, y + 5), 2)
            pygame.draw.line(canvas, _RED, (x - 5, y + 5), (x + 5, y - 5), 2)
            radius = round(2.0 * std * self.scale)
            if radius >= 2:
                pygame.draw.circle(canvas, _RED, (x, y), min(radius, self.size), width=1)

    def _px(self, points: FloatArray, centre: FloatArray) -> list[tuple[int, int]]:
        """World points ``(K, 2)`` [m] to pixel coordinates (y up on screen)."""
        rel = (np.asarray(points, dtype=float) - centre) * self.scale
        half = self.size / 2
        return [(round(half + x), round(half - y)) for x, y in rel]
