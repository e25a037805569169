"""``active-caster record``: push the simulated object by hand and write a calibration log.

::

    active-caster record --out DIR [--seed S] [--scenario push-semicircle|push-random]
                         [--duration S] [--n-casters N] [--placement-error M] [--pose-latency S]

Records with :func:`caster_env.recording.record` and writes ``DIR/log.csv``,
``DIR/geometry.toml`` (the NOMINAL layout) and ``DIR/truth.json`` (the true positions)
(:func:`train.outputs.write_recording`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from estimation import defaults
from train.args import UsageError, integer, number


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``record`` on the ``active-caster`` command line."""
    parser = subparsers.add_parser(
        "record", help="simulate a pushed object and write a calibration log",
        description="Push the simulated object (free-rolling casters at displaced positions) "
        "along a path by a scripted operator; write the encoder and pose-sensor log, the "
        "nominal geometry and the true caster positions.",
    )
    parser.add_argument("--out", required=True, type=Path, metavar="DIR",
                        help="output folder (created if missing)")
    parser.add_argument("--seed", type=integer(0), default=0,
                        help="seed of placement, path and noise")
    parser.add_argument("--scenario", default="push-semicircle",
                        help="the operator's path: push-semicircle (default) or push-random")
    parser.add_argument("--duration", type=number(1.0, defaults.MAX_LOG_DURATION, "s"),
                        default=defaults.LOG_DURATION, metavar="S",
                        help=f"length of the log [s] (default {defaults.LOG_DURATION:g})")
    parser.add_argument("--n-casters", type=integer(1, defaults.MAX_CASTERS),
                        default=defaults.N_CASTERS,
                        metavar="N", help=f"number of casters (default {defaults.N_CASTERS})")
    parser.add_argument("--placement-error", type=number(0.0, unit="m"),
                        default=defaults.PLACEMENT_ERROR, metavar="METRES",
                        help="largest distance of a true caster from its nominal place [m] "
                        f"(default {defaults.PLACEMENT_ERROR:g})")
    parser.add_argument("--pose-latency", type=number(0.0, unit="s"), default=0.0, metavar="S",
                        help="age of each pose sample when it is logged [s] (default 0): the "
                        "log then needs calibrate --pose-latency")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Record, write the three files, print a summary."""
    if args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out {args.out} exists and is not a folder")
    # the world (pymunk, numpy) loads only when a recording is made: --help stays instant
    from caster_env.recording import record
    from train.outputs import write_recording

    recording = record(seed=args.seed, scenario=args.scenario, duration=args.duration,
                       n_casters=args.n_casters, placement_error=args.placement_error,
                       pose_latency=args.pose_latency)
    paths = write_recording(recording, args.out)
    log = recording.log
    print(f"wrote {', '.join(str(p) for p in paths)}: {len(log.t)} rows over {log.duration:g} s, "
          f"{int(log.has_pose.sum())} pose samples, max wheel slip "
          f"{1000 * recording.max_slip:.2f} mm/s")
    return 0
