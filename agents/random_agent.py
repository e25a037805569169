"""Uniformly random actions: the harshest driver of the casters, for the estimators' benchmarks.

Every action is drawn uniformly from the action box, independently each step, so the modules'
wheel commands fit no rigid motion and the wheels fight and slide all the time: an estimator
that learns the positions from such encoders has been misled.

The draws of an episode are seeded by its first observation, so an episode (a reset seed) gets
the same actions whichever process runs it and however many episodes ran before.
"""

from __future__ import annotations

import zlib

import numpy as np

from agents.base import Agent
from caster_env.config import EnvConfig


class RandomAgent(Agent):
    """Actions uniform in ``[-1, 1]^A``.

    Args:
        action_size: length of an action.
    """

    def __init__(self, action_size: int) -> None:
        if isinstance(action_size, bool) or not isinstance(action_size, int) or action_size < 1:
            raise ValueError(f"action_size must be a positive integer, got {action_size!r}")
        self.action_size = action_size
        self._rng: np.random.Generator | None = None

    @classmethod
    def from_config(cls, config: EnvConfig) -> RandomAgent:
        """The agent for an env of ``config`` (its action size)."""
        return cls(config.action_size)

    def reset(self) -> None:
        """The next observation starts an episode (and seeds its draws)."""
        self._rng = None

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """A uniform random action per observation row (``deterministic`` changes nothing: the
        agent is random by design)."""
        obs = np.asarray(observation, dtype=np.float32)
        starting = self._rng is None or (episode_start is not None and bool(np.any(episode_start)))
        if starting:
            self._rng = np.random.default_rng(zlib.crc32(obs.tobytes()))
        shape = (self.action_size,) if obs.ndim == 1 else (obs.shape[0], self.action_size)
        return self._rng.uniform(-1.0, 1.0, shape).astype(np.float32), state
