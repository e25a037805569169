"""Regenerate the bundled example (``python -m estimation.data.make_example [FOLDER]``).

A 30 s "push-turning" run of the default 1.2 m x 0.8 m object on 4 casters of the default
geometry, each placed up to 4 cm off its nominal position, simulated by
:func:`estimation.simulate.simulate_log` (exact kinematics, 4096-count encoders at 50 Hz, 10 Hz pose
sensor with 5 mm / 0.3 deg noise) and written with :func:`estimation.logio.write_log` and
:func:`estimation.logio.write_geometry`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from estimation.data import EXAMPLE_GEOMETRY, EXAMPLE_LOG, EXAMPLE_TRUTH
from estimation.kinematics import CasterGeometry
from estimation.logio import write_geometry, write_log
from estimation.simulate import SensorSpec, displaced_positions, simulate_log

NOMINAL = ((0.5, 0.3), (-0.5, 0.3), (-0.5, -0.3), (0.5, -0.3))  # (a_i*, b_i*) [m]
PLACEMENT_ERROR = 0.04  # [m], largest offset of a caster from its nominal position
DURATION = 30.0  # [s]
TRAJECTORY = "push-turning"
ENCODER_RATE = 50.0  # [Hz]; 100 Hz would double the file size for no visible difference
SEED = 7


def make_example(folder: str | Path) -> None:
    """Write the example log, geometry and truth files into ``folder``."""
    folder = Path(folder)
    geometry = CasterGeometry()
    nominal = np.array(NOMINAL)
    truth = displaced_positions(nominal, PLACEMENT_ERROR, np.random.default_rng(SEED))
    run = simulate_log(geometry, truth, duration=DURATION, trajectory=TRAJECTORY,
                       sensors=SensorSpec(encoder_rate=ENCODER_RATE), seed=SEED)
    write_log(folder / EXAMPLE_LOG, run.log)
    write_geometry(folder / EXAMPLE_GEOMETRY, geometry, nominal)
    record = {
        "true_positions": truth.tolist(),
        "nominal": nominal.tolist(),
        "placement_error": PLACEMENT_ERROR,
        "duration": DURATION,
        "trajectory": TRAJECTORY,
        "encoder_rate": ENCODER_RATE,
        "seed": SEED,
        "generator": "estimation.data.make_example",
    }
    lines = [f"  {json.dumps(key)}: {json.dumps(value)}" for key, value in record.items()]
    (folder / EXAMPLE_TRUTH).write_text("{\n" + ",\n".join(lines) + "\n}\n", encoding="utf-8")


if __name__ == "__main__":
    make_example(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parent)
