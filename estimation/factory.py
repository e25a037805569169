"""Build an estimator by name: the one list of estimators the command line and the env offer."""

from __future__ import annotations

import importlib

from numpy.typing import ArrayLike

from estimation.base import CasterEstimator, NoiseModel
from estimation.kinematics import CasterGeometry

ESTIMATORS: dict[str, str] = {
    "coupled": "estimation.coupled:CoupledEstimator",
    "paper": "estimation.paper:PaperEstimator",
    "decentralized": "estimation.decentralized:DecentralizedEstimator",
    "batch": "estimation.batch:BatchEstimator",
}
"""Estimator name -> ``module:class``. ``coupled`` is the default."""

DEFAULT_ESTIMATOR = "coupled"


def make_estimator(
    name: str,
    geometry: CasterGeometry,
    nominal: ArrayLike,
    noise: NoiseModel | None = None,
    initial_pose: ArrayLike | None = None,
    pose_latency: float = 0.0,
    **options: object,
) -> CasterEstimator:
    """Construct the estimator called ``name`` (see :data:`ESTIMATORS`).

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
    """
    if name not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {', '.join(ESTIMATORS)}, got {name!r}")
    module, cls = ESTIMATORS[name].split(":")
    estimator_cls = getattr(importlib.import_module(module), cls)
    estimator = estimator_cls(geometry, nominal, noise=noise, initial_pose=initial_pose, **options)
    return with_pose_latency(estimator, pose_latency)


def with_pose_latency(estimator: CasterEstimator, pose_latency: float) -> CasterEstimator:
    """``estimator`` itself for a latency of 0, else wrapped to fuse each sample at its capture
    time (:class:`estimation.latency.DelayedPose`)."""
    from estimation.latency import DelayedPose

    if pose_latency == 0:
        return estimator
    return DelayedPose(estimator, pose_latency)  # type: ignore[return-value]
