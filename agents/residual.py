"""Residual policies: a learnt correction on top of the resolved-rate controller.

The env receives ``clip(base + scale * correction, -1, 1)``: ``base`` is
:class:`~agents.resolved_rate.ResolvedRateAgent`'s action for the same observation (in the env's
action mode, over the kinematics the observation carries) and ``correction`` the policy's action
in ``[-1, 1]``. A policy whose output is zero is the controller itself, so learning starts from a
working behaviour and only has to improve on it (Johannink et al., "Residual Reinforcement
Learning for Robot Control", 2019; Silver et al., "Residual Policy Learning", 2018).

:class:`ResidualWrapper` gives a training env this action interface (:class:`ResidualVectorWrapper`
a vector env, all its envs at once); :class:`ResidualAgent` runs a trained policy the same way in
an ordinary env (evaluation, comparison). All call :func:`residual_action`, the one home of the
rule.
"""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from agents.base import Agent
from agents.resolved_rate import ResolvedRateAgent
from caster_env.config import EnvConfig

MAX_RESIDUAL_SCALE = 2.0
"""Largest correction scale: beyond it the policy can override the controller everywhere."""


def check_residual_scale(scale: object, name: str = "residual") -> float:
    """``scale`` as a float in ``[0, MAX_RESIDUAL_SCALE]`` (0: no residual), else ``ValueError``."""
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (
            math.isfinite(scale) and 0.0 <= scale <= MAX_RESIDUAL_SCALE):
        raise ValueError(f"{name} must be a number in [0, {MAX_RESIDUAL_SCALE}], got {scale!r}")
    return float(scale)


def residual_action(base: np.ndarray, correction: np.ndarray, scale: float) -> np.ndarray:
    """``clip(base + scale * clip(correction, -1, 1), -1, 1)`` as float32 (any batch shape)."""
    correction = np.clip(np.asarray(correction, dtype=np.float64), -1.0, 1.0)
    combined = np.asarray(base, dtype=np.float64) + scale * correction
    return np.clip(combined, -1.0, 1.0).astype(np.float32)


class ResidualAgent(Agent):
    """``base`` corrected by ``policy``, as :func:`residual_action` combines them.

    Args:
        base: the controller (stateless, as :class:`ResolvedRateAgent` is).
        policy: the learnt correction (e.g. :class:`agents.registry.PolicyAgent`).
        scale: the correction's full scale, a fraction of the action box.
    """

    def __init__(self, base: Agent, policy: Agent, scale: float) -> None:
        self.base, self.policy = base, policy
        self.scale = check_residual_scale(scale, "scale")

    @classmethod
    def from_config(cls, config: EnvConfig, policy: Agent, scale: float) -> ResidualAgent:
        """The residual agent over the resolved-rate controller of an env built from ``config``."""
        return cls(ResolvedRateAgent.from_config(config), policy, scale)

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """The controller's action plus the policy's scaled correction."""
        base, _ = self.base.predict(observation, None, episode_start, True)
        correction, state = self.policy.predict(observation, state, episode_start, deterministic)
        return residual_action(base, correction, self.scale), state

    def reset(self) -> None:
        """Reset both parts."""
        self.base.reset()
        self.policy.reset()


def _base_controller(env: gym.Env | gym.vector.VectorEnv, base: Agent | None) -> Agent:
    """``base``, or the resolved-rate controller of the env's config."""
    return base if base is not None else ResolvedRateAgent.from_config(env.unwrapped.config)


def _checked_correction(action: np.ndarray, shape: tuple[int, ...], what: str) -> np.ndarray:
    """``action`` as floats of ``shape``, all finite (the clip in :func:`residual_action` would
    hide an inf); one clear error naming the entry otherwise."""
    correction = np.asarray(action, dtype=np.float64)
    if correction.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {correction.shape}")
    if not np.isfinite(correction).all():
        where = tuple(int(v) for v in np.argwhere(~np.isfinite(correction))[0])
        place = f"index {where[0]}" if len(where) == 1 else f"env {where[0]}, index {where[1]}"
        raise ValueError(f"{what} has a non-finite value {correction[where]} at {place}")
    return correction


class ResidualWrapper(gym.Wrapper[np.ndarray, np.ndarray, np.ndarray, np.ndarray]):
    """An ``ActiveCaster-v0`` env whose action is the correction of a residual policy.

    The action space stays the env's ``Box(-1, 1)``; each step adds ``scale`` times the action to
    the resolved-rate controller's action for the current observation. ``info["base_action"]``
    holds the controller's action of the step.

    Args:
        env: an ``ActiveCaster-v0`` env (possibly wrapped).
        scale: the correction's full scale, a fraction of the action box.
        base: the controller; default the resolved-rate controller of the env's config.
    """

    def __init__(self, env: gym.Env, scale: float, base: Agent | None = None) -> None:
        super().__init__(env)
        self.scale = check_residual_scale(scale, "scale")
        self.base = _base_controller(env, base)
        self._observation: np.ndarray | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the env and the controller."""
        self.base.reset()
        self._observation, info = self.env.reset(seed=seed, options=options)
        return self._observation, info

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env with the controller's action corrected by ``action``."""
        if self._observation is None:
            raise RuntimeError("call reset() before step()")
        correction = _checked_correction(action, self.action_space.shape, "action")
        base, _ = self.base.predict(self._observation)
        self._observation, reward, terminated, truncated, info = self.env.step(
            residual_action(base, correction, self.scale))
        info["base_action"] = base
        return self._observation, reward, terminated, truncated, info


class ResidualVectorWrapper(gym.vector.VectorWrapper):
    """:class:`ResidualWrapper` of every env of a vector env of ``ActiveCaster-v0`` (the
    controller acts on the batch of observations; ``info["base_action"]`` holds its actions).

    Args:
        env: a vector env of ``ActiveCaster-v0`` (``gym.make_vec``).
        scale: the correction's full scale, a fraction of the action box.
        base: the controller; default the resolved-rate controller of the env's config.
    """

    def __init__(self, env: gym.vector.VectorEnv, scale: float, base: Agent | None = None) -> None:
        super().__init__(env)
        self.scale = check_residual_scale(scale, "scale")
        self.base = _base_controller(env, base)
        self._observation: np.ndarray | None = None

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the envs and the controller."""
        self.base.reset()
        self._observation, info = self.env.reset(seed=seed, options=options)
        return self._observation, info

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step the envs with the controller's actions corrected by ``actions``."""
        if self._observation is None:
            raise RuntimeError("call reset() before step()")
        correction = _checked_correction(actions, self.action_space.shape, "actions")
        base, _ = self.base.predict(self._observation)
        self._observation, rewards, terminated, truncated, info = self.env.step(
            residual_action(base, correction, self.scale))
        info["base_action"], info["_base_action"] = base, np.ones(self.num_envs, bool)
        return self._observation, rewards, terminated, truncated, info
