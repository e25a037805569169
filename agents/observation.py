"""Named views into an ``ActiveCaster-v0`` observation (the table of the env's class docstring).

The env builds its observation as one flat vector; a controller that is not a neural network needs
its pieces back. :class:`ObservationLayout` names them for a given config, and reads them from one
observation ``(D,)`` or a batch ``(B, D)`` (SB3's vectorised envs). Everything it returns is what
the agent may see: estimates and measurements, never the truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from caster_env.config import EnvConfig
from estimation.kinematics import FloatArray


@dataclass(frozen=True)
class ObservationLayout:
    """Where each quantity sits in the observation of an env with ``n_casters`` casters.

    Args:
        n_casters: ``N``.
        action_size: ``A`` (``2N`` in ``"wheels"`` mode, 3 in ``"twist"`` mode).
    """

    n_casters: int
    action_size: int

    @classmethod
    def from_config(cls, config: EnvConfig) -> ObservationLayout:
        """The layout of an env built from ``config``."""
        return cls(config.n_casters, config.action_size)

    @property
    def size(self) -> int:
        """Length ``7 + 6N + A`` of one observation."""
        return 7 + 6 * self.n_casters + self.action_size

    def batch(self, observation: ArrayLike) -> tuple[FloatArray, bool]:
        """The observation as a ``(B, D)`` float array, and whether it was one ``(D,)`` vector.

        Raises:
            ValueError: if the last axis is not ``D`` long or there are more than two axes.
        """
        obs = np.asarray(observation, dtype=float)
        single = obs.ndim == 1
        if obs.ndim not in (1, 2) or obs.shape[-1] != self.size:
            raise ValueError(f"observation must have shape ({self.size},) or (B, {self.size}) for "
                             f"{self.n_casters} casters, got {obs.shape}")
        return (obs[None] if single else obs), single

    @staticmethod
    def goal_error(obs: FloatArray) -> FloatArray:
        """``(B, 2)`` goal position minus estimated position, object frame [m]."""
        return obs[:, 0:2]

    @staticmethod
    def heading_error(obs: FloatArray) -> FloatArray:
        """``(B,)`` goal heading minus estimated heading, wrapped to (-pi, pi] [rad]."""
        return np.arctan2(obs[:, 2], obs[:, 3])

    @staticmethod
    def twist(obs: FloatArray) -> FloatArray:
        """``(B, 3)`` estimated object twist ``(vx, vy, w)`` [m/s, m/s, rad/s]."""
        return obs[:, 4:7]

    def steering_angles(self, obs: FloatArray) -> FloatArray:
        """``(B, N)`` measured link angles ``phi_i`` [rad]."""
        end = 7 + 2 * self.n_casters
        return np.arctan2(obs[:, 7:end:2], obs[:, 8:end:2])

    def positions(self, obs: FloatArray) -> FloatArray:
        """``(B, N, 2)`` estimated caster positions ``(a_i, b_i)`` [m]."""
        n = self.n_casters
        return obs[:, 7 + 2 * n : 7 + 4 * n].reshape(-1, n, 2)

    def position_std(self, obs: FloatArray) -> FloatArray:
        """``(B, N, 2)`` standard deviation of the estimated positions [m]."""
        n = self.n_casters
        return obs[:, 7 + 4 * n : 7 + 6 * n].reshape(-1, n, 2)

    def previous_action(self, obs: FloatArray) -> FloatArray:
        """``(B, A)`` the action applied at the previous step (clipped to [-1, 1])."""
        return obs[:, 7 + 6 * self.n_casters :]
