"""``active-caster calibrate``: find where the casters sit from a recorded log.

::

    active-caster calibrate LOG.csv --geometry GEOM.toml [--estimator NAME] [--pose-latency S]
                            [--angle-unit rad|deg] [--counts-per-rev C] [--wrap-range R]
                            [--accuracy M] [--json] [--plot OUT]
    active-caster calibrate --example [--json] [--plot OUT]

Prints a table of nominal vs estimated positions with their uncertainty, the odometry check of the
paper's Figs. 10-11 beside the sensor's noise floor, the excitation verdict and what was left out;
``--json`` prints one JSON object instead
(:meth:`estimation.calibrate.CalibrationResult.to_json`). The work is
:func:`estimation.calibrate.calibrate_file`.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from train.args import UsageError


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``calibrate`` on the ``active-caster`` command line."""
    parser = subparsers.add_parser(
        "calibrate",
        help="estimate caster positions from a recorded log",
        description="Replay a calibration log (CSV) through an estimator and report where each "
        "caster sits, with its uncertainty, odometry with nominal vs estimated positions against "
        "the pose sensor, and whether the log turned enough to identify the positions.",
    )
    parser.add_argument("log", nargs="?", metavar="LOG.csv", help="calibration log (CSV)")
    parser.add_argument("--geometry", metavar="GEOM.toml", help="geometry file (TOML)")
    parser.add_argument("--example", action="store_true",
                        help="calibrate the bundled example log (no LOG or --geometry)")
    parser.add_argument("--estimator", metavar="NAME",
                        help="steering (default), coupled, paper, decentralized or batch")
    parser.add_argument("--pose-latency", default="0", metavar="S|auto",
                        help="age of each pose sample when it was logged [s]: it is fused at "
                        "the time it was captured; 'auto' estimates it from the log's headings "
                        "(default 0)")
    parser.add_argument("--angle-unit", default="rad", choices=("rad", "deg"),
                        help="unit of the log's angles: joint angles and Phi (default rad)")
    parser.add_argument("--counts-per-rev", type=float, metavar="C",
                        help="the joint columns hold raw encoder counts, C per revolution")
    parser.add_argument("--wrap-range", type=float, metavar="R",
                        help="the joint readings wrap over R (in the joint columns' unit, e.g. "
                        "65536 counts of a 16-bit counter), besides one turn")
    parser.add_argument("--accuracy", type=float, metavar="M",
                        help="accuracy to judge the excitation by [m]: the largest std the log's "
                        "Cramer-Rao bound may leave (default 0.002)")
    parser.add_argument("--json", action="store_true", help="print one JSON object only")
    parser.add_argument("--plot", metavar="OUT.png",
                        help="write a figure (format from the extension: png, pdf, svg...)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Check every argument, calibrate, write the figure, print the report."""
    from estimation.calibrate import calibrate_file, plot
    from estimation.factory import DEFAULT_ESTIMATOR, estimator_names

    log_path, geometry_path = _inputs(args)
    estimator = args.estimator or DEFAULT_ESTIMATOR
    if estimator not in estimator_names():
        raise UsageError(f"--estimator must be one of {', '.join(estimator_names())}, "
                         f"got {estimator!r}")
    for name in ("counts_per_rev", "wrap_range", "accuracy"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value > 0):
            raise UsageError(f"--{name.replace('_', '-')} must be a positive number, got {value!r}")
    plot_format = _plot_format(args.plot) if args.plot else None
    options = {"accuracy": args.accuracy} if args.accuracy is not None else {}
    result, log = calibrate_file(
        log_path, geometry_path, estimator=estimator,
        pose_latency=_latency_option(args.pose_latency),
        angle_unit=args.angle_unit, counts_per_rev=args.counts_per_rev,
        wrap_range=args.wrap_range, **options)
    if args.plot:
        from train.outputs import atomic_path

        with atomic_path(args.plot) as tmp:
            plot(result, log, tmp, format=plot_format)
    if args.json:
        print(json.dumps(result.to_json(), allow_nan=False))
    else:
        print(result.report(log_path))
        if args.plot:
            print(f"figure: {args.plot}")
    return 0


def _latency_option(text: str) -> float | None:
    """``--pose-latency``: seconds, or ``None`` for ``auto``."""
    if text.strip().lower() == "auto":
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise UsageError(f"--pose-latency must be a finite number of seconds >= 0 or 'auto', "
                         f"got {text!r}")
    return value


def _inputs(args: argparse.Namespace) -> tuple[Path, Path]:
    """The log and geometry paths, from the arguments or the bundled example."""
    if args.example:
        if args.log or args.geometry:
            raise UsageError("--example calibrates the bundled log: give no LOG or --geometry")
        from estimation.data import example_paths

        return example_paths()
    if not args.log:
        raise UsageError("give a LOG.csv to calibrate (or --example for the bundled one)")
    if not args.geometry:
        raise UsageError("--geometry GEOM.toml is required with a LOG.csv")
    return Path(args.log), Path(args.geometry)


def _plot_format(path: str) -> str:
    """The image format of ``--plot``, checked before any work: a known extension, an existing
    folder."""
    target = Path(path)
    if target.parent and not target.parent.is_dir():
        raise UsageError(f"--plot: folder {target.parent} does not exist")
    if target.is_dir():
        raise UsageError(f"--plot: {target} is a folder")
    from matplotlib.figure import Figure

    formats = Figure().canvas.get_supported_filetypes()
    suffix = target.suffix.lower().lstrip(".")
    if suffix not in formats:
        raise UsageError(f"--plot: unknown image format {target.suffix or '(none)'!r} of {target} "
                         f"(use one of {', '.join('.' + f for f in sorted(formats))})")
    return suffix
