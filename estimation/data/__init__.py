"""The bundled example calibration: a simulated 30 s push-turning log of 4 casters placed a few cm
off nominal, its geometry file and the truth behind it (regenerate with
``python -m estimation.data.make_example``)."""

from __future__ import annotations

import json
from importlib.resources import files
from pathlib import Path

EXAMPLE_LOG = "example_log.csv"
EXAMPLE_GEOMETRY = "example_geometry.toml"
EXAMPLE_TRUTH = "example_truth.json"


def example_paths() -> tuple[Path, Path]:
    """``(log_path, geometry_path)`` of the bundled example (installed package data)."""
    return _data_path(EXAMPLE_LOG), _data_path(EXAMPLE_GEOMETRY)


def example_truth() -> dict[str, object]:
    """The truth behind the example: ``true_positions`` [m], ``nominal`` [m] and how it was made."""
    return json.loads(_data_path(EXAMPLE_TRUTH).read_text(encoding="utf-8"))


def _data_path(name: str) -> Path:
    # The package is installed as plain files (setuptools package-data), so this is a real path.
    return Path(str(files(__name__).joinpath(name)))
