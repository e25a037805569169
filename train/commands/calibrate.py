"""``active-caster calibrate``: find where the casters sit from a recorded log.

::

    active-caster calibrate LOG.csv --geometry GEOM.toml [--estimator NAME] [--pose-latency S]
                            [--json] [--plot OUT]
    active-caster calibrate --example [--json] [--plot OUT]

Prints a table of nominal vs estimated positions with their uncertainty, the odometry check of the
paper's Figs. 10-11 and the excitation verdict; ``--json`` prints one JSON object instead
(:meth:`estimation.calibrate.CalibrationResult.to_json`).
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from train.args import UsageError

if TYPE_CHECKING:
    from estimation.calibrate import CalibrationResult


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
                        help="coupled (default), paper, decentralized or batch")
    parser.add_argument("--pose-latency", default="0", metavar="S|auto",
                        help="age of each pose sample when it was logged [s]: it is fused at "
                        "the time it was captured; 'auto' estimates it from the log's headings "
                        "(default 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object only")
    parser.add_argument("--plot", metavar="OUT.png",
                        help="write a figure (format from the extension: png, pdf, svg...)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Check every argument, calibrate, write the figure, print the report."""
    from estimation.calibrate import at_capture_times, calibrate, plot
    from estimation.factory import DEFAULT_ESTIMATOR, estimator_names
    from estimation.logio import read_geometry, read_log

    log_path, geometry_path = _inputs(args)
    estimator = args.estimator or DEFAULT_ESTIMATOR
    if estimator not in estimator_names():
        raise UsageError(f"--estimator must be one of {', '.join(estimator_names())}, "
                         f"got {estimator!r}")
    latency = _latency_option(args.pose_latency)
    plot_format = _plot_format(args.plot) if args.plot else None
    geometry, nominal = read_geometry(geometry_path)
    log = read_log(log_path, n_casters=nominal.shape[0])
    latency, latency_std = _latency(log, geometry, latency)
    log, dropped = at_capture_times(log, latency)
    result = calibrate(log, geometry, nominal, estimator=estimator)
    if dropped:
        result = replace(result, warnings=(*result.warnings, (
            f"{dropped} pose sample(s) captured before the first encoder row "
            f"(pose latency {1e3 * latency:.1f} ms) left out")))
    if args.plot:
        from train.outputs import atomic_path

        with atomic_path(args.plot) as tmp:
            plot(result, log, tmp, format=plot_format)
    if args.json:
        doc = {**result.to_json(), "pose_latency": latency, "pose_latency_std": latency_std}
        print(json.dumps(doc, allow_nan=False))
    else:
        print(report(result, log_path, log.duration, int(log.has_pose.sum())))
        if latency_std is not None:
            print(f"pose latency: {1e3 * latency:.1f} +- {1e3 * latency_std:.1f} ms, estimated "
                  "from the log's headings")
        elif latency:
            print(f"pose latency: {1e3 * latency:g} ms, as given")
        if args.plot:
            print(f"figure: {args.plot}")
    return 0


AUTO_LATENCY_MAX_STD = 0.005  # [s] an estimated latency must be at least this certain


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


def _latency(log, geometry, given: float | None) -> tuple[float, float | None]:
    """The latency to apply and, when estimated, its std (``given`` None: estimate it)."""
    from estimation.latency import estimate_latency

    if given is not None:
        return given, None
    try:
        found = estimate_latency(log, geometry)
    except ValueError as exc:
        raise UsageError(f"--pose-latency auto: {exc}") from None
    if found.std > AUTO_LATENCY_MAX_STD:
        raise UsageError(f"--pose-latency auto: this log cannot tell its pose latency "
                         f"({1e3 * found.latency:.0f} +- {1e3 * found.std:.0f} ms): its yaw rate "
                         f"must change while it is recorded; give the latency in seconds")
    if found.latency < -3 * found.std:
        raise UsageError(f"--pose-latency auto: the pose samples lead the encoders by "
                         f"{-1e3 * found.latency:.1f} +- {1e3 * found.std:.1f} ms: check the "
                         f"log's timestamps, or give --pose-latency 0")
    return max(found.latency, 0.0), found.std


def report(result: CalibrationResult, log_path: Path, duration: float, sensor_rows: int) -> str:
    """The human-readable report of a calibration: an aligned table per caster, the odometry
    check and the excitation verdict.

    Args:
        result: what :func:`estimation.calibrate.calibrate` found.
        log_path: the log it came from (named in the title).
        duration: length of the log [s].
        sensor_rows: number of pose samples in the log.
    """
    from estimation.calibrate import MIN_EXCITATION, POORLY_EXCITED

    header = ["caster", "nominal a [m]", "nominal b [m]", "estimated a [m]", "estimated b [m]",
              "delta a", "delta b"]
    rows = []
    for i, (nom, pos, std, delta) in enumerate(zip(result.nominal, result.positions,
                                                    result.position_std, result.delta,
                                                    strict=True)):
        rows.append([str(i), *(f"{v:.4f}" for v in nom),
                     *(f"{p:.4f} +- {s * 1000:.2f} mm" for p, s in zip(pos, std, strict=True)),
                     *("-" if math.isnan(d) else f"{d:.4f}" for d in delta)])
    widths = [max(len(line[j]) for line in [header, *rows]) for j in range(len(header))]
    table = ["  ".join(cell.rjust(w) for cell, w in zip(line, widths, strict=True))
             for line in [header, *rows]]
    verdict = "well excited" if result.well_excited else POORLY_EXCITED
    lines = [
        f"calibration of {log_path} with the {result.estimator} estimator "
        f"({result.nominal.shape[0]} casters, {duration:.1f} s, {sensor_rows} pose samples)",
        "",
        *table,
        "",
        "odometry RMSE against the pose sensor: "
        f"nominal {result.odometry_rmse_nominal * 1000:.1f} mm, "
        f"estimated {result.odometry_rmse_estimated * 1000:.1f} mm",
        f"excitation: {result.excitation:.2f} rad of turning (at least {MIN_EXCITATION} rad "
        f"needed): {verdict}",
    ]
    if result.rejected_poses:
        lines.append(f"pose samples rejected as outliers: {result.rejected_poses}")
    lines += [f"warning: {w}" for w in result.warnings if not w.startswith(POORLY_EXCITED)]
    return "\n".join(lines)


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
