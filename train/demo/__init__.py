"""``active-caster demo``: the main job on embedded defaults, as a Markdown report with figures.

:func:`run_demo` runs the four parts (:mod:`train.demo.parts`), renders the report in memory
(:mod:`train.demo.report`, figures from :mod:`train.demo.figures`) and writes ``report.md``, its
PNG figures and ``summary.json`` (every number of the report, SI units) only once all four parts
have succeeded, each file through :func:`train.outputs.atomic_path`, ``report.md`` last.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path

from tqdm import tqdm

from train.demo.parts import (
    DemoSettings,
    compare_controllers,
    compare_estimators,
    experiment,
    paper_simulation,
)
from train.demo.report import REPORT, SUMMARY, render
from train.outputs import write_files

__all__ = ["REPORT", "SUMMARY", "DemoSettings", "run_demo"]


def run_demo(settings: DemoSettings, out: Path, progress: bool = True) -> list[Path]:
    """Run the four parts (a progress bar on stderr, one step per part), write the report into
    ``out``; the files written."""
    parts: list[tuple[str, Callable[[DemoSettings], object]]] = [
        ("1/4 paper's simulation", paper_simulation),
        ("2/4 paper's experiment", experiment),
        ("3/4 estimators", compare_estimators),
        ("4/4 controllers", compare_controllers),
    ]
    done, seconds = [], []
    start = time.perf_counter()
    with tqdm(total=len(parts), unit="part", file=sys.stderr, dynamic_ncols=True,
              disable=not progress) as bar:
        for label, part in parts:
            bar.set_description(label)
            begin = time.perf_counter()
            done.append(part(settings))
            seconds.append(time.perf_counter() - begin)
            bar.update()
    files = render(settings, out, *done, seconds=seconds, start=start)
    return write_files(out, files, last=REPORT)
