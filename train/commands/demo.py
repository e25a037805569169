"""``active-caster demo``: reproduce the paper and compare estimators and controllers, as a report.

::

    active-caster demo [--out DIR] [--quick]

Writes ``DIR/report.md`` (default ``demo-report``), its figures and ``summary.json``
(:mod:`train.demo`); ``--quick`` runs fewer logs and episodes.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from train.args import check_out_folder

DEFAULT_OUT = Path("demo-report")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``demo`` on the ``active-caster`` command line."""
    parser = subparsers.add_parser(
        "demo", help="reproduce the paper and compare estimators and controllers (a report)",
        description="Run the paper's simulation and experiment (in the simulated world), every "
        "estimator against the Cramer-Rao bound and every controller on the same episodes, on "
        "embedded seeded defaults; write a Markdown report with figures.",
    )
    parser.add_argument("--out", default=DEFAULT_OUT, type=Path, metavar="DIR",
                        help=f"output folder, created if missing (default {DEFAULT_OUT})")
    parser.add_argument("--quick", action="store_true",
                        help="fewer logs and episodes: the same report in less time")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Check ``--out``, run the demo, say where its report is."""
    check_out_folder(args.out)
    # the whole stack (numpy, pymunk, torch, matplotlib) loads only when it runs
    from train import demo

    start = time.perf_counter()
    files = demo.run_demo(demo.DemoSettings.for_run(args.quick), args.out)
    figures = [path for path in files if path.suffix == ".png"]
    print(f"wrote {args.out / demo.REPORT} with {len(figures)} figures and {demo.SUMMARY} into "
          f"{args.out}/ in {time.perf_counter() - start:.0f} s")
    return 0
