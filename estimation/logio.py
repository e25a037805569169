"""Calibration logs and geometry files: the on-disk formats of DESIGN.md section 6."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimation.kinematics import FloatArray


@dataclass(frozen=True)
class CalibrationLog:
    """One recorded run, one row per encoder sample.

    Attributes:
        t: ``(T,)`` sample times [s], strictly increasing.
        encoders: ``(T, 3N)`` readings ``(theta_L_i, theta_R_i, phi_i)`` [rad] in log column order.
        pose: ``(T, 3)`` external pose sensor ``(x, y, Phi)`` [m, m, rad]; rows without a sensor
            sample are NaN.
    """

    t: FloatArray
    encoders: FloatArray
    pose: FloatArray

    @property
    def n_casters(self) -> int:
        return self.encoders.shape[1] // 3

    @property
    def has_pose(self) -> np.ndarray:
        """``(T,)`` bool: rows that hold a sensor sample."""
        return ~np.isnan(self.pose[:, 0])

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])
