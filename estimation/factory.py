"""The estimator registry: every estimator by name, the one list the command line, the env, the
agents, the benchmarks, the demo and the tests offer.

Adding an estimator takes its class and one call::

    from estimation import register_estimator

    register_estimator("mine", MyEstimator, online=True)

after which ``make_estimator("mine", ...)``, ``calibrate --estimator mine``,
``gym.make("ActiveCaster-v0", config={"estimator": "mine"})`` (online ones only) and
``resolved-rate/estimated`` under ``--env-config estimator=mine`` all build it. A factory is
called as ``factory(geometry, nominal, noise=..., initial_pose=..., **options)`` and returns a
:class:`~estimation.base.CasterEstimator`; it may also be given as ``"module:attribute"``, which
is imported when the estimator is first built (as Gymnasium's entry points are), so listing the
names imports none of the estimators.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

from numpy.typing import ArrayLike

from estimation.base import CasterEstimator, NoiseModel
from estimation.kinematics import CasterGeometry
from estimation.latency import DelayedPose

EstimatorFactory = Callable[..., CasterEstimator]

DEFAULT_ESTIMATOR = "steering"


@dataclass(frozen=True)
class EstimatorSpec:
    """One registered estimator.

    Args:
        name: the name users type.
        factory: the estimator's class (or any callable with its signature), or
            ``"module:attribute"`` naming one.
        online: whether it estimates step by step, as the env needs (``False``: it solves a whole
            log at once, like ``batch``).
    """

    name: str
    factory: EstimatorFactory | str
    online: bool

    def load(self) -> EstimatorFactory:
        """The factory itself (imported on first use when given as ``"module:attribute"``)."""
        if callable(self.factory):
            return self.factory
        module, _, attribute = self.factory.partition(":")
        return getattr(importlib.import_module(module), attribute)


_REGISTRY: dict[str, EstimatorSpec] = {}


def register_estimator(name: str, factory: EstimatorFactory | str, *, online: bool) -> None:
    """Make ``name`` known to :func:`make_estimator` and to every list of estimators.

    Args:
        name: a new name (a name is registered once).
        factory: the estimator's class or ``"module:attribute"`` (see the module docstring).
        online: whether it works step by step (the env offers the online ones only).

    Raises:
        ValueError: an empty or taken name, a factory that is neither callable nor
            ``"module:attribute"``, or ``online`` not a bool.
    """
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"estimator name must be a non-empty string, got {name!r}")
    if name in _REGISTRY:
        raise ValueError(f"estimator {name!r} is already registered")
    if not callable(factory) and not (isinstance(factory, str) and ":" in factory):
        raise ValueError(f"estimator {name!r}: factory must be callable or 'module:attribute', "
                         f"got {factory!r}")
    if not isinstance(online, bool):
        raise ValueError(f"estimator {name!r}: online must be True or False, got {online!r}")
    _REGISTRY[name] = EstimatorSpec(name, factory, online)


def estimator_names(online: bool | None = None) -> tuple[str, ...]:
    """The registered names in registration order (:data:`DEFAULT_ESTIMATOR` first); only the
    online (``True``) or offline (``False``) ones when ``online`` is given."""
    return tuple(name for name, spec in _REGISTRY.items()
                 if online is None or spec.online == online)


def make_estimator(
    name: str,
    geometry: CasterGeometry,
    nominal: ArrayLike,
    noise: NoiseModel | None = None,
    initial_pose: ArrayLike | None = None,
    pose_latency: float = 0.0,
    **options: object,
) -> CasterEstimator:
    """Construct the estimator called ``name`` (one of :func:`estimator_names`).

    Args:
        name: estimator name.
        geometry: caster dimensions.
        nominal: ``(N, 2)`` nominal caster positions [m].
        noise: sensor assumptions (defaults of :class:`NoiseModel` when ``None``).
        initial_pose: known starting pose, or ``None`` to take the first pose sample.
        pose_latency: age of every pose sample when it arrives [s]; above 0 the estimator runs
            that far behind and reports its pose carried to now
            (:class:`estimation.latency.DelayedPose`).
        **options: keyword options of that estimator's class.

    Raises:
        ValueError: an unknown name (listing the known ones), or a bad argument.
    """
    if name not in _REGISTRY:
        raise ValueError(f"estimator must be one of {', '.join(_REGISTRY)}, got {name!r}")
    factory = _REGISTRY[name].load()
    estimator = factory(geometry, nominal, noise=noise, initial_pose=initial_pose, **options)
    if getattr(estimator, "name", None) != name:
        estimator.name = name  # type: ignore[misc]  # reports carry the name it was built by
    return with_pose_latency(estimator, pose_latency)


def with_pose_latency(estimator: CasterEstimator, pose_latency: float) -> CasterEstimator:
    """``estimator`` itself for a latency of 0, else wrapped to fuse each sample at its capture
    time (:class:`estimation.latency.DelayedPose`)."""
    if pose_latency == 0:
        return estimator
    return DelayedPose(estimator, pose_latency)  # type: ignore[return-value]


register_estimator("steering", "estimation.steering:SteeringEstimator", online=True)
register_estimator("coupled", "estimation.coupled:CoupledEstimator", online=True)
register_estimator("paper", "estimation.paper:PaperEstimator", online=True)
register_estimator("decentralized", "estimation.decentralized:DecentralizedEstimator",
                   online=True)
register_estimator("batch", "estimation.batch:BatchEstimator", online=False)
