"""Kinematic model, caster-position estimators and calibration-log I/O (pure numpy/scipy/filterpy).

The base layer of active-caster: it imports nothing else of ours, and no gymnasium or pymunk.
Estimators are built by name (:func:`make_estimator`); :func:`register_estimator` adds one.

The names below load their modules on first use, so that ``import estimation.defaults`` (what
the command line's ``--help`` reads) loads neither numpy nor scipy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from estimation.base import CasterEstimator, NoiseModel
    from estimation.factory import (
        DEFAULT_ESTIMATOR,
        estimator_names,
        make_estimator,
        register_estimator,
    )
    from estimation.kinematics import CasterGeometry

_EXPORTS = {
    "DEFAULT_ESTIMATOR": "estimation.factory",
    "CasterEstimator": "estimation.base",
    "CasterGeometry": "estimation.kinematics",
    "NoiseModel": "estimation.base",
    "estimator_names": "estimation.factory",
    "make_estimator": "estimation.factory",
    "register_estimator": "estimation.factory",
}
__all__ = [
    "DEFAULT_ESTIMATOR",
    "CasterEstimator",
    "CasterGeometry",
    "NoiseModel",
    "estimator_names",
    "make_estimator",
    "register_estimator",
]


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'estimation' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
