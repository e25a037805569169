"""The files of ``active-caster compare --out``: the table, the CSV and the figures of agents run
on the same episodes (the demo draws its controller figures with the same functions).

``comparison.md`` (the table, readable units), ``comparison.csv`` (one row per agent, the JSON's
metric names, SI units: m, rad, s, N, J), ``trajectories.png`` (each agent's path on the first
episodes, with the object's outline at the start and at the goal), ``success_time.png`` and
``slip.png``.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence

from matplotlib.figure import Figure

from agents.evaluation import METRICS, EpisodeResult
from estimation.kinematics import rotation
from train.evaluation import COLUMNS, Summaries, format_table

PLOTTED_EPISODES = 4  # episodes drawn in trajectories.png
OUTPUT_FILES = ("comparison.md", "comparison.csv", "trajectories.png", "success_time.png",
                "slip.png")
DPI = 110


def comparison_files(results: Mapping[str, Sequence[EpisodeResult]], summaries: Summaries,
                     heading: str) -> dict[str, bytes]:
    """Every file of :data:`OUTPUT_FILES`, rendered in memory (name -> content)."""
    return {
        "comparison.md": f"# {heading}\n\n{format_table(summaries, markdown=True)}\n".encode(),
        "comparison.csv": metrics_csv(summaries).encode(),
        "trajectories.png": png(trajectory_figure(results)),
        "success_time.png": png(bar_figure(summaries, ("success_rate", "mean_time_to_goal"))),
        "slip.png": png(bar_figure(summaries, ("mean_slip", "mean_internal_force"))),
    }


def trajectory_figure(results: Mapping[str, Sequence[EpisodeResult]],
                      n_episodes: int = PLOTTED_EPISODES) -> Figure:
    """The path of each agent's reference point on the first episodes: one panel per episode, the
    outline at the start (grey) and at the goal (dashed), the goal marked."""
    first = next(iter(results.values()))
    count = min(n_episodes, len(first))
    fig = Figure(figsize=(4.0 * count, 4.2), layout="constrained")
    axes = fig.subplots(1, count, squeeze=False)[0]
    for k, ax in enumerate(axes):
        base = first[k]
        for pose, style in ((base.trajectory[0], dict(color="0.6", lw=1.0)),
                            (base.goal, dict(color="k", lw=1.0, ls="--"))):
            outline = base.vertices @ rotation(pose[2]).T + pose[:2]
            ax.fill(outline[:, 0], outline[:, 1], fill=False, **style)
        ax.plot(*base.goal[:2], "x", color="k", ms=9, label="goal")
        for name, runs in results.items():
            path = runs[k].trajectory
            label = name if runs[k].success else f"{name} (failed)"
            ax.plot(path[:, 0], path[:, 1], lw=1.5, label=label)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"episode {k} (seed {base.seed})", fontsize=9)
        ax.set_xlabel("x [m]")
        ax.legend(fontsize=7, loc="best")
    axes[0].set_ylabel("y [m]")
    return fig


def bar_figure(summaries: Summaries, metrics: Sequence[str]) -> Figure:
    """One bar panel per metric, one bar per agent (in readable units)."""
    names = list(summaries)
    fig = Figure(figsize=(1.6 + 1.4 * len(names) * len(metrics), 3.6), layout="constrained")
    for ax, key in zip(fig.subplots(1, len(metrics), squeeze=False)[0], metrics, strict=True):
        title, factor, _ = COLUMNS[key]
        values = [summaries[n][key] * factor for n in names]
        ax.bar(range(len(names)), [0.0 if math.isnan(v) else v for v in values],
               color=[f"C{i}" for i in range(len(names))])
        ax.set_xticks(range(len(names)), [n.replace("/", "/\n") for n in names], fontsize=8)
        ax.set_title(title, fontsize=10)
    return fig


def png(fig: Figure) -> bytes:
    """The figure as PNG bytes at :data:`DPI`."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI)
    return buffer.getvalue()


def metrics_csv(summaries: Summaries) -> str:
    """One row per agent, one column per metric of :data:`agents.evaluation.METRICS` (SI units,
    empty for NaN)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["agent", *METRICS])
    for name, metrics in summaries.items():
        writer.writerow([name, *("" if math.isnan(metrics[k]) else repr(metrics[k])
                                 for k in METRICS)])
    return buffer.getvalue()
