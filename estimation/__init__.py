"""Kinematic model, caster-position estimators and calibration-log I/O (pure numpy/scipy/filterpy).

The base layer of active-caster: it imports nothing else of ours, and no gymnasium or pymunk.
"""

from estimation.base import CasterEstimator, NoiseModel
from estimation.factory import DEFAULT_ESTIMATOR, ESTIMATORS, make_estimator
from estimation.kinematics import CasterGeometry

__all__ = [
    "DEFAULT_ESTIMATOR",
    "ESTIMATORS",
    "CasterEstimator",
    "CasterGeometry",
    "NoiseModel",
    "make_estimator",
]
