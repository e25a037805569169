"""The scripted human pusher of passive-mode runs behind the agent interface.

In passive mode nobody drives the wheels: a person pushes the object (the paper's experiment,
section 5.3), and :class:`~caster_env.operator.ScriptedPusher` plays that person. As an agent, its
observation is what the person sees (the clock and the object's TRUE motion, never where the
casters are) and its action is the push, the ``wrench`` of
:meth:`caster_env.physics.CasterWorld.step`:

====================  ============================================================================
observation (7,)      ``(t, x, y, Phi, vx, vy, w)``: time [s], world pose [m, m, rad], object-frame
                      twist [m/s, m/s, rad/s] (:func:`pusher_observation` builds it)
action (3,)           ``(fx, fy, torque)``: world-frame force [N] at the object frame's origin and
                      torque [N m]
====================  ============================================================================

Example::

    agent = PusherAgent(ScriptedPusher("semicircle"))
    wrench, _ = agent.predict(pusher_observation(world.time, world.pose, world.twist))
    world.step(None, n_substeps, wrench)
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from agents.base import Agent
from caster_env.operator import ScriptedPusher
from estimation.kinematics import FloatArray

OBSERVATION_SIZE = 7


def pusher_observation(time: float, pose: ArrayLike, twist: ArrayLike) -> FloatArray:
    """The pusher's observation ``(t, x, y, Phi, vx, vy, w)`` from the world's clock [s], pose
    ``(3,)`` (world) and twist ``(3,)`` (object frame)."""
    return np.concatenate([[float(time)], np.asarray(pose, float), np.asarray(twist, float)])


class PusherAgent(Agent):
    """Push the object along the pusher's reference path (see the module docstring).

    Args:
        pusher: the scripted person; its reference is a function of time, so the agent keeps no
            memory between calls.
    """

    def __init__(self, pusher: ScriptedPusher) -> None:
        self.pusher = pusher

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """The wrench ``(3,)`` (or ``(B, 3)``) for the observation ``(7,)`` (or ``(B, 7)``)."""
        obs = np.asarray(observation, dtype=float)
        if obs.ndim not in (1, 2) or obs.shape[-1] != OBSERVATION_SIZE:
            raise ValueError(f"pusher observation must have shape ({OBSERVATION_SIZE},) or "
                             f"(B, {OBSERVATION_SIZE}): (t, x, y, Phi, vx, vy, w), got {obs.shape}")
        rows = obs.reshape(-1, OBSERVATION_SIZE)
        wrench = np.stack([self.pusher.wrench(row[0], row[1:4], row[4:7]) for row in rows])
        return (wrench[0] if obs.ndim == 1 else wrench), state
