"""Learning curves of training runs: held-out success rate and time to goal against timesteps,
from each run's ``eval.csv`` (:data:`agents.run_folder.EVAL_COLUMNS`).

``active-caster train`` writes ``RUN/learning_curve.png`` at the end of every segment; the figure
of the shipped policies is drawn by the same function.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from pathlib import Path

from matplotlib.figure import Figure

from agents.run_folder import read_eval
from train.args import OneLineParser
from train.outputs import atomic_path

CURVE_FILE = "learning_curve.png"


def learning_curve_figure(runs: Sequence[tuple[str, Sequence[dict[str, str]]]],
                          reference_time: float | None = None) -> Figure:
    """Success rate and mean time to goal of each ``(label, eval rows)`` run against timesteps;
    ``reference_time`` [s] (a controller's time to goal) is drawn with its +10 % band."""
    fig = Figure(figsize=(9.0, 3.6), layout="constrained")
    success, timing = fig.subplots(1, 2)
    for label, rows in runs:
        steps = [int(row["timesteps"]) for row in rows]
        success.plot(steps, [100 * float(row["success_rate"]) for row in rows], "o-", ms=3,
                     label=label)
        times = [float(row["mean_time_to_goal"]) for row in rows]
        timing.plot(steps, [t if math.isfinite(t) else math.nan for t in times], "o-", ms=3,
                    label=label)
    success.axhline(95.0, color="0.5", ls="--", lw=0.8, label="95 %")
    success.set(xlabel="timesteps", ylabel="held-out success [%]", ylim=(-3, 103))
    if reference_time is not None:
        timing.axhline(reference_time, color="k", lw=0.8, label="resolved-rate/true")
        timing.axhline(1.1 * reference_time, color="0.5", ls="--", lw=0.8, label="+10 %")
    timing.set(xlabel="timesteps", ylabel="mean time to goal (successes) [s]")
    for axes in (success, timing):
        axes.grid(alpha=0.3)
        axes.legend(fontsize=7)
    return fig


def write_learning_curve(folder: Path, rows: Sequence[dict[str, str]]) -> Path:
    """Draw one run's curve into ``folder/learning_curve.png`` (atomically); its path."""
    path = folder / CURVE_FILE
    figure = learning_curve_figure([(folder.name, rows)])
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png", dpi=110)
    return path


def main(argv: list[str] | None = None) -> int:
    """``python -m train.curves --out F.png RUN [RUN ...]``: the curves of several runs."""
    parser = OneLineParser(prog="python -m train.curves",
                           description="learning curves of training runs")
    parser.add_argument("runs", nargs="+", type=Path, help="run folders (with eval.csv)")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    parser.add_argument("--reference", type=float, metavar="S",
                        help="time to goal of resolved-rate/true on the same episodes [s]")
    args = parser.parse_args(argv)
    runs = [(run.name, read_eval(run)) for run in args.runs]
    empty = [name for name, rows in runs if not rows]
    if empty:
        print(f"train.curves: error: {empty[0]}: no eval.csv rows", file=sys.stderr)
        return 2
    figure = learning_curve_figure(runs, args.reference)
    with atomic_path(args.out) as tmp:
        figure.savefig(tmp, format="png", dpi=110)
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
