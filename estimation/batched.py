"""The online estimators of K envs stepped together: the interface, its batched forms, and the
loop over single estimators that serves every other estimator.

A vector env (:class:`caster_env.vector.ActiveCasterVectorEnv`) runs one estimator per env. An
estimator with a batched form (:data:`BATCHED_FORMS`: ``coupled``,
:class:`~estimation.coupled_batch.BatchedCoupledEstimator`; ``steering``,
:class:`~estimation.steering_batch.BatchedSteeringEstimator`) runs all K in numpy arrays with an
env axis; any other runs as :class:`LoopedEstimators`, a list of K
:class:`~estimation.base.CasterEstimator` stepped one after the other. Both give env ``k`` the
numbers its single estimator would give (a batched form to within rounding: its sums and
solves may add in another order).

Envs are addressed by ``envs``: ``slice(None)`` for all of them, or an index array (the envs a
vector env resets within a step). Arrays in and out have one row per addressed env.
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence

import numpy as np

from estimation.base import CasterEstimator
from estimation.kinematics import FloatArray

Envs = slice | np.ndarray
"""All envs (``slice(None)``) or an index array of envs."""

BATCHED_FORMS: dict[str, str] = {
    "coupled": "estimation.coupled_batch:BatchedCoupledEstimator",
    "steering": "estimation.steering_batch:BatchedSteeringEstimator",
}
"""Estimator name -> ``"module:class"`` of its batched form (a :class:`BatchedEstimator` whose
constructor takes ``(geometry, n_envs, n_casters, noise, **options)``). The form stands for the
estimator with its default options and no pose latency."""


class BatchedEstimator(ABC):
    """The online estimators of K envs of N casters each, stepped together.

    Each env's estimator has the life cycle of a :class:`~estimation.base.CasterEstimator`:
    :meth:`start` (a new episode), then per encoder sample :meth:`predict` and :meth:`update`.
    The views hold one row per env.
    """

    n_envs: int

    @abstractmethod
    def start(self, envs: Sequence[int], nominal: FloatArray, initial_pose: FloatArray) -> None:
        """New estimators for the envs ``envs``.

        Args:
            envs: the envs.
            nominal: ``(m, N, 2)`` their nominal positions [m], the prior means.
            initial_pose: ``(m, 3)`` their known starting poses.
        """

    @abstractmethod
    def predict(self, encoders: FloatArray, dt: float, envs: Envs = slice(None)) -> None:
        """:meth:`CasterEstimator.predict` of each env: ``encoders`` ``(m, 3N)`` [rad]."""

    @abstractmethod
    def update(self, poses: FloatArray, arrived: np.ndarray, envs: Envs = slice(None)) -> None:
        """:meth:`CasterEstimator.update` of each env: ``poses`` ``(m, 3)``, used where
        ``arrived`` ``(m,)`` is true (a skip elsewhere)."""

    def views(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """``(pose, twist, positions, position_std)`` at once: arrays the estimator does not
        change afterwards (the pose and twist are new after every :meth:`predict` or
        :meth:`update`; the positions and their std may be kept while they do not change)."""
        return self.pose, self.twist, self.positions, self.position_std

    @property
    @abstractmethod
    def pose(self) -> FloatArray:
        """``(K, 3)`` estimated poses."""

    @property
    @abstractmethod
    def twist(self) -> FloatArray:
        """``(K, 3)`` estimated twists."""

    @property
    @abstractmethod
    def positions(self) -> FloatArray:
        """``(K, N, 2)`` estimated caster positions [m]."""

    @property
    @abstractmethod
    def position_std(self) -> FloatArray:
        """``(K, N, 2)`` their standard deviations [m]."""


class LoopedEstimators(BatchedEstimator):
    """K single estimators, stepped one after the other.

    Args:
        make: builds env ``k``'s estimator for an episode, ``make(k, nominal (N, 2),
            initial_pose (3,))``.
        n_envs: K.
        n_casters: N.
    """

    def __init__(self, make: Callable[[int, FloatArray, FloatArray], CasterEstimator],
                 n_envs: int, n_casters: int) -> None:
        self._make, self.n_envs = make, n_envs
        self.estimators: list[CasterEstimator | None] = [None] * n_envs
        self._pose, self._twist = np.full((n_envs, 3), np.nan), np.zeros((n_envs, 3))
        self._positions = np.zeros((n_envs, n_casters, 2))
        self._std = np.zeros((n_envs, n_casters, 2))

    def start(self, envs: Sequence[int], nominal: FloatArray, initial_pose: FloatArray) -> None:
        for row, env in enumerate(envs):
            self.estimators[env] = self._make(env, nominal[row], initial_pose[row])

    def predict(self, encoders: FloatArray, dt: float, envs: Envs = slice(None)) -> None:
        for row, env in enumerate(self._ids(envs)):
            self.estimators[env].predict(encoders[row], dt)

    def update(self, poses: FloatArray, arrived: np.ndarray, envs: Envs = slice(None)) -> None:
        for row, env in enumerate(self._ids(envs)):
            est = self.estimators[env]
            est.update(poses[row] if arrived[row] else None)
            self._pose[env], self._twist[env] = est.pose, est.twist
            self._positions[env], self._std[env] = est.positions, est.position_std

    def _ids(self, envs: Envs) -> list[int]:
        return np.arange(self.n_envs)[envs].tolist()

    @property
    def pose(self) -> FloatArray:
        return self._pose.copy()

    @property
    def twist(self) -> FloatArray:
        return self._twist.copy()

    @property
    def positions(self) -> FloatArray:
        return self._positions.copy()

    @property
    def position_std(self) -> FloatArray:
        return self._std.copy()


def batched_form(name: str) -> type[BatchedEstimator] | None:
    """The batched form of the estimator ``name`` (:data:`BATCHED_FORMS`), ``None`` if it has
    none."""
    target = BATCHED_FORMS.get(name)
    if target is None:
        return None
    module, _, attribute = target.partition(":")
    return getattr(importlib.import_module(module), attribute)
