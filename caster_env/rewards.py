"""Reward of ``ActiveCaster-v0``: a dict of pure term functions, weighted by the config.

Each term maps one :class:`StepOutcome` to a number; the env reports the unweighted terms in
``info["reward_terms"]`` and the reward is ``sum(weight[name] * term[name])`` with the weights of
:attr:`caster_env.config.EnvConfig.reward_weights` (penalties carry a negative weight). All terms
use the TRUE pose: the reward is the task's judge, not part of what the agent observes.

One outcome describes one env step on Python floats (:class:`~caster_env.env.ActiveCasterEnv`)
or K env steps as arrays with a leading env axis
(:class:`~caster_env.vector.ActiveCasterVectorEnv`); the terms are written once for both, with
:func:`mean` and :func:`number`, which give the same bits either way.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import NamedTuple, TypeVar

import numpy as np

from estimation.kinematics import FloatArray, wrap_angle_float

Value = TypeVar("Value", float, FloatArray)


class StepOutcome(NamedTuple):
    """What happened over one control step (floats), or over one step of K envs (arrays)."""

    error_before: float | FloatArray  # pose error at the start of the step [m] (pose_error)
    error_after: float | FloatArray  # pose error at the end of the step [m]
    action: Sequence[float] | FloatArray  # (A,) or (K, A): the normalised action, in [-1, 1]
    slip: Sequence[float] | FloatArray  # (2N,) or (K, 2N): slip speed of each wheel [m/s]
    success: bool | np.ndarray  # the true pose is within the success tolerance of the goal
    out_of_arena: bool | np.ndarray  # the object left the arena


def mean(values: Sequence[float] | FloatArray) -> float | FloatArray:
    """Mean of a sequence of floats, or over the last axis of an array (one per env), the values
    added in order in both cases."""
    if isinstance(values, np.ndarray) and values.ndim > 1:
        # the env axis innermost, so numpy adds the values in order rather than pairwise
        return np.ascontiguousarray(values.T).sum(axis=0) / values.shape[-1]
    values = values.tolist() if isinstance(values, np.ndarray) else values
    return sum(values) / len(values)


def number(flag: bool | np.ndarray) -> float | FloatArray:
    """A flag (or an array of them) as 1.0 / 0.0."""
    return flag.astype(float) if isinstance(flag, np.ndarray) else float(flag)


def goal_error(pose: Sequence[float], goal: Sequence[float]) -> tuple[float, float]:
    """Distance [m] and wrapped heading error [rad] from ``pose`` to ``goal`` (world frames)."""
    distance = math.hypot(goal[0] - pose[0], goal[1] - pose[1])
    return distance, wrap_angle_float(goal[2] - pose[2])


def pose_error(pose: Sequence[float], goal: Sequence[float], heading_scale: float) -> float:
    """Scalar pose error [m]: distance plus ``heading_scale`` [m/rad] times the heading error."""
    distance, heading = goal_error(pose, goal)
    return distance + heading_scale * abs(heading)


def is_success(pose: Sequence[float], goal: Sequence[float], distance_tol: float,
               angle_tol: float) -> bool:
    """Whether ``pose`` is within ``distance_tol`` [m] and ``angle_tol`` [rad] of ``goal``."""
    distance, heading = goal_error(pose, goal)
    return distance <= distance_tol and abs(heading) <= angle_tol


def progress(outcome: StepOutcome) -> float | FloatArray:
    """Decrease of the pose error over the step [m] (dense; negative when moving away)."""
    return outcome.error_before - outcome.error_after


def effort(outcome: StepOutcome) -> float | FloatArray:
    """Mean squared normalised action, in [0, 1]."""
    a = outcome.action
    return mean(a * a if isinstance(a, np.ndarray) else [v * v for v in a])


def slip(outcome: StepOutcome) -> float | FloatArray:
    """Mean wheel slip speed [m/s]."""
    return mean(outcome.slip)


def success(outcome: StepOutcome) -> float | FloatArray:
    """1 on reaching the goal."""
    return number(outcome.success)


def out_of_arena(outcome: StepOutcome) -> float | FloatArray:
    """1 on leaving the arena."""
    return number(outcome.out_of_arena)


REWARD_TERMS: dict[str, Callable[[StepOutcome], float | FloatArray]] = {
    "progress": progress,
    "effort": effort,
    "slip": slip,
    "success": success,
    "out_of_arena": out_of_arena,
}
"""Term name -> pure function of the step outcome."""


def reward_terms(outcome: StepOutcome) -> dict[str, float | FloatArray]:
    """Every term of :data:`REWARD_TERMS`, unweighted."""
    return {name: term(outcome) for name, term in REWARD_TERMS.items()}


def total_reward(terms: Mapping[str, Value], weights: Mapping[str, float]) -> Value:
    """Weighted sum of the terms, added in the order of ``weights`` (a float, or an array per
    env); a weight for an unknown term raises ``ValueError``."""
    if not weights.keys() <= terms.keys():
        unknown = sorted(set(weights) - set(terms))[0]
        raise ValueError(f"reward weight for unknown term {unknown!r}")
    total = 0.0
    for name, weight in weights.items():
        total = total + weight * terms[name]
    return total if isinstance(total, np.ndarray) else float(total)
