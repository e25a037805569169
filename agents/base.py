"""The one interface of every agent: Stable-Baselines3's ``predict`` plus ``reset``.

Model-based controllers and trained policies alike implement
``predict(observation, state=None, episode_start=None, deterministic=True) -> (action, state)``
(the signature of :meth:`stable_baselines3.common.base_class.BaseAlgorithm.predict`), so SB3's
:func:`~stable_baselines3.common.evaluation.evaluate_policy` and our own
:mod:`agents.evaluation` run any of them. ``observation`` is one observation ``(D,)`` or a batch
``(B, D)`` from a vectorised env; the action has the matching shape. ``state`` is the recurrent
state SB3 threads through the calls (``None`` for agents without one) and ``episode_start`` marks
the batch rows whose episode has just begun.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np


class Agent(ABC):
    """Something that maps observations to actions, the way an SB3 model does."""

    @abstractmethod
    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """The action for ``observation``.

        Args:
            observation: ``(D,)`` or ``(B, D)``.
            state: recurrent state returned by the previous call (``None`` at the start).
            episode_start: ``(B,)`` bool, the rows whose episode starts with this observation.
            deterministic: the agent's best action rather than a sample (model-based agents are
                always deterministic).

        Returns:
            ``(action, state)``: action ``(A,)`` or ``(B, A)``, float32; the next state.
        """

    def reset(self) -> None:  # noqa: B027  (a real default: stateless agents keep nothing)
        """Forget everything about the episode so far, before a new one starts.

        Agents whose action depends only on the current observation have nothing to forget;
        those with memory override this.
        """
