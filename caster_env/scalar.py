"""Python-float helpers for the env's per-step paths, where numpy's per-call overhead costs more
than the arithmetic on a few numbers."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike


def all_finite(values: Sequence[float]) -> bool:
    """Whether every value is finite (their sum is, unless one is not or the sum overflows)."""
    return math.isfinite(sum(values)) or all(map(math.isfinite, values))


def finite_floats(value: ArrayLike, shape: tuple[int, ...], name: str) -> list[float]:
    """``value`` checked for its shape and finiteness (``ValueError`` naming it), as a flat list."""
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    flat = arr.ravel().tolist()
    if not all_finite(flat):
        raise ValueError(f"{name} must be finite")
    return flat
