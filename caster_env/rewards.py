"""Reward of ``ActiveCaster-v0``: a dict of pure term functions, weighted by the config.

Each term maps one :class:`StepOutcome` to a number; the env reports the unweighted terms in
``info["reward_terms"]`` and the reward is ``sum(weight[name] * term[name])`` with the weights of
:attr:`caster_env.config.EnvConfig.reward_weights` (penalties carry a negative weight). All terms
use the TRUE pose: the reward is the task's judge, not part of what the agent observes.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import NamedTuple

import numpy as np

from estimation.kinematics import FloatArray, wrap_angle_float


class StepOutcome(NamedTuple):
    """What happened over one control step, as the reward terms see it."""

    error_before: float  # pose error at the start of the step [m] (see pose_error)
    error_after: float  # pose error at the end of the step [m]
    action: FloatArray  # the normalised action applied, in [-1, 1]
    slip: FloatArray  # (N, 2) slip speed of each wheel contact at the end of the step [m/s]
    success: bool  # the true pose is within the success tolerance of the goal
    out_of_arena: bool  # the object left the arena


def goal_error(pose: FloatArray, goal: FloatArray) -> tuple[float, float]:
    """Distance [m] and wrapped heading error [rad] from ``pose`` to ``goal`` (world frames)."""
    distance = math.hypot(goal[0] - pose[0], goal[1] - pose[1])
    return distance, wrap_angle_float(goal[2] - pose[2])


def pose_error(pose: FloatArray, goal: FloatArray, heading_scale: float) -> float:
    """Scalar pose error [m]: distance plus ``heading_scale`` [m/rad] times the heading error."""
    distance, heading = goal_error(pose, goal)
    return distance + heading_scale * abs(heading)


def is_success(pose: FloatArray, goal: FloatArray, distance_tol: float, angle_tol: float) -> bool:
    """Whether ``pose`` is within ``distance_tol`` [m] and ``angle_tol`` [rad] of ``goal``."""
    distance, heading = goal_error(pose, goal)
    return distance <= distance_tol and abs(heading) <= angle_tol


def progress(outcome: StepOutcome) -> float:
    """Decrease of the pose error over the step [m] (dense; negative when moving away)."""
    return outcome.error_before - outcome.error_after


def effort(outcome: StepOutcome) -> float:
    """Mean squared normalised action, in [0, 1]."""
    a = outcome.action
    return float(np.dot(a, a)) / a.size


def slip(outcome: StepOutcome) -> float:
    """Mean wheel slip speed [m/s]."""
    return sum(outcome.slip.ravel().tolist()) / outcome.slip.size


def success(outcome: StepOutcome) -> float:
    """1 on reaching the goal."""
    return float(outcome.success)


def out_of_arena(outcome: StepOutcome) -> float:
    """1 on leaving the arena."""
    return float(outcome.out_of_arena)


REWARD_TERMS: dict[str, Callable[[StepOutcome], float]] = {
    "progress": progress,
    "effort": effort,
    "slip": slip,
    "success": success,
    "out_of_arena": out_of_arena,
}
"""Term name -> pure function of the step outcome."""


def reward_terms(outcome: StepOutcome) -> dict[str, float]:
    """Every term of :data:`REWARD_TERMS`, unweighted."""
    return {name: term(outcome) for name, term in REWARD_TERMS.items()}


def total_reward(terms: Mapping[str, float], weights: Mapping[str, float]) -> float:
    """Weighted sum of the terms; a weight for an unknown term raises ``ValueError``."""
    if not weights.keys() <= terms.keys():
        unknown = sorted(set(weights) - set(terms))[0]
        raise ValueError(f"reward weight for unknown term {unknown!r}")
    return float(sum(weights[name] * terms[name] for name in weights))
