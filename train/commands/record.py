"""``active-caster record``: push the simulated object by hand and write a calibration log.

::

    active-caster record --out DIR [--seed S] [--scenario push-semicircle|push-random]
                         [--duration 30] [--n-casters 4] [--placement-error 0.06]

The world (passive mode, free-rolling casters) is pushed by the scripted operator along the
scenario's path; the encoders are sampled at 100 Hz and the pose sensor at 10 Hz with the
defaults of DESIGN.md section 5. Writes ``DIR/log.csv`` and ``DIR/geometry.toml`` (the NOMINAL
layout) in the formats of DESIGN.md section 6, and ``DIR/truth.json`` with the true positions.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from train.cli import UsageError

if TYPE_CHECKING:
    from estimation.kinematics import CasterGeometry, FloatArray
    from estimation.logio import CalibrationLog

SCENARIOS = {"push-semicircle": "semicircle", "push-random": "random"}
ENCODER_RATE = 100.0  # [Hz], one log row per encoder sample
SUBSTEPS = 5  # physics substeps per encoder sample (500 Hz physics)
OBJECT_MASS = 30.0  # [kg], the default 1.2 m x 0.8 m object


@dataclass(frozen=True)
class RecordArgs:
    """What ``record`` needs, checked."""

    out: Path
    seed: int = 0
    scenario: str = "push-semicircle"
    duration: float = 30.0  # [s]
    n_casters: int = 4
    placement_error: float = 0.06  # [m]
    pose_latency: float = 0.0  # [s]

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise UsageError(f"--scenario must be one of {', '.join(SCENARIOS)}, "
                             f"got {self.scenario!r}")
        if not (math.isfinite(self.duration) and self.duration >= 1.0):
            raise UsageError(f"--duration must be at least 1 s, got {self.duration!r}")
        if not 1 <= self.n_casters <= 8:
            raise UsageError(f"--n-casters must lie in 1..8, got {self.n_casters!r}")
        if not (math.isfinite(self.placement_error) and self.placement_error >= 0):
            raise UsageError(f"--placement-error must be a non-negative length [m], "
                             f"got {self.placement_error!r}")
        if not (math.isfinite(self.pose_latency) and self.pose_latency >= 0):
            raise UsageError(f"--pose-latency must be a finite number of seconds >= 0, "
                             f"got {self.pose_latency!r}")
        if self.out.exists() and not self.out.is_dir():
            raise UsageError(f"--out {self.out} exists and is not a folder")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``record`` on the ``active-caster`` command line."""
    parser = subparsers.add_parser(
        "record",
        help="simulate a pushed object and write a calibration log",
        description="Push the simulated object (free-rolling casters at displaced positions) "
        "along a path by a scripted operator; write the encoder and pose-sensor log, the "
        "nominal geometry and the true caster positions.",
    )
    parser.add_argument("--out", required=True, type=Path, metavar="DIR",
                        help="output folder (created if missing)")
    parser.add_argument("--seed", type=int, default=0, help="seed of placement, path and noise")
    parser.add_argument("--scenario", default="push-semicircle", choices=sorted(SCENARIOS),
                        help="the operator's path (default push-semicircle)")
    parser.add_argument("--duration", type=float, default=30.0, help="length of the log [s]")
    parser.add_argument("--n-casters", type=int, default=4, help="number of casters (1..8)")
    parser.add_argument("--placement-error", type=float, default=0.06, metavar="METRES",
                        help="largest distance of a true caster from its nominal place [m]")
    parser.add_argument("--pose-latency", type=float, default=0.0, metavar="S",
                        help="age of each pose sample when it is logged [s] (default 0): the "
                        "log then needs calibrate --pose-latency")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Check the arguments, record, write the three files, print a summary."""
    options = RecordArgs(out=args.out, seed=args.seed, scenario=args.scenario,
                         duration=args.duration, n_casters=args.n_casters,
                         placement_error=args.placement_error, pose_latency=args.pose_latency)
    recording = record(options)
    paths = write(recording, options.out)
    log = recording.log
    print(f"wrote {', '.join(str(p) for p in paths)}: {len(log.t)} rows over {log.duration:g} s, "
          f"{int(log.has_pose.sum())} pose samples, max wheel slip "
          f"{1000 * recording.max_slip:.2f} mm/s")
    return 0


@dataclass(frozen=True)
class Recording:
    """A simulated push: the log, the geometry and nominal layout, and the truth."""

    log: CalibrationLog
    geometry: CasterGeometry
    nominal: FloatArray  # (N, 2) [m]
    true_positions: FloatArray  # (N, 2) [m]
    max_slip: float  # [m/s], largest true wheel slip seen


def record(options: RecordArgs) -> Recording:
    """Run the passive world pushed by the scripted operator and sample the sensors.

    The casters start trailing the operator's first direction of motion, as they would after
    the operator lined the object up. One seed drives the placement, the path and the sensor
    noise (three independent streams).
    """
    import numpy as np

    from caster_env.operator import ScriptedPusher
    from caster_env.physics import CasterWorld, WorldSpec
    from caster_env.sensors import Encoders, PoseSensor
    from caster_env.shapes import default_nominal, named_shape
    from estimation.kinematics import CasterGeometry, pivot_velocities, rotation
    from estimation.logio import CalibrationLog
    from estimation.simulate import displaced_positions

    placement_rng, path_rng, sensor_rng = np.random.default_rng(options.seed).spawn(3)
    geometry = CasterGeometry()
    vertices = named_shape("rectangle")
    nominal = default_nominal(vertices, options.n_casters)
    true = displaced_positions(nominal, options.placement_error, placement_rng)
    pusher = ScriptedPusher(SCENARIOS[options.scenario], duration=options.duration,
                            mass=OBJECT_MASS, rng=path_rng)
    pose0, velocity0 = pusher.reference(0.5)  # early motion, after the start of the ramp
    twist0 = np.concatenate([rotation(-pose0[2]) @ velocity0[:2], velocity0[2:]])
    start = pivot_velocities(true, twist0)
    try:
        spec = WorldSpec(vertices, true, geometry, mass=OBJECT_MASS, passive=True,
                         initial_phi=np.arctan2(-start[:, 1], -start[:, 0]))
    except ValueError as exc:  # a displaced caster off the object or onto another one
        raise UsageError(f"--placement-error {options.placement_error:g} m: {exc}") from exc
    world = CasterWorld(spec)
    encoders = Encoders()
    sensor = PoseSensor(rng=sensor_rng, latency=options.pose_latency)

    rows = int(round(options.duration * ENCODER_RATE)) + 1
    dt = 1.0 / ENCODER_RATE
    substeps = int(round(dt / spec.physics_dt))
    times = np.arange(rows) * dt
    readings = np.empty((rows, 3 * options.n_casters))
    poses = np.full((rows, 3), np.nan)
    max_slip = 0.0
    for k, t in enumerate(times):
        pose = world.pose
        readings[k] = encoders.read(world.joint_angles)
        measured = sensor.sample(t, pose)
        if measured is not None:
            poses[k] = measured
        if k + 1 < rows:
            world.step(None, substeps, pusher.wrench(t, pose, world.twist))
            max_slip = max(max_slip, float(world.slip.max()))
    log = CalibrationLog(t=times, encoders=readings, pose=poses)
    return Recording(log=log, geometry=geometry, nominal=nominal, true_positions=true,
                     max_slip=max_slip)


def write(recording: Recording, out: Path) -> list[Path]:
    """Write ``log.csv``, ``geometry.toml`` and ``truth.json`` into ``out`` (created if missing);
    each appears only once all three are written."""
    import json

    from estimation.logio import write_geometry, write_log
    from train.outputs import atomic_path

    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "log.csv", out / "geometry.toml", out / "truth.json"]
    truth = {"true_positions": recording.true_positions.tolist(),
             "max_slip": recording.max_slip}
    with atomic_path(paths[0]) as log_tmp, atomic_path(paths[1]) as geometry_tmp, \
            atomic_path(paths[2]) as truth_tmp:
        write_log(log_tmp, recording.log)
        write_geometry(geometry_tmp, recording.geometry, recording.nominal)
        truth_tmp.write_text(json.dumps(truth, indent=1) + "\n", encoding="utf-8")
    return paths
