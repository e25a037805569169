"""Kinematic model, caster-position estimators and calibration-log I/O (pure numpy/scipy/filterpy).

The base layer of active-caster: it imports nothing else of ours, and no gymnasium or pymunk.
Estimators are built by name (:func:`make_estimator`); :func:`register_estimator` adds one.
"""

from estimation.base import CasterEstimator, NoiseModel
from estimation.factory import (
    DEFAULT_ESTIMATOR,
    estimator_names,
    make_estimator,
    register_estimator,
)
from estimation.kinematics import CasterGeometry

__all__ = [
    "DEFAULT_ESTIMATOR",
    "CasterEstimator",
    "CasterGeometry",
    "NoiseModel",
    "estimator_names",
    "make_estimator",
    "register_estimator",
]
