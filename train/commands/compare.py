"""``active-caster compare``: several agents on the same seeded episodes, side by side.

::

    active-caster compare [--agents a,b,...] [--episodes N] [--seed S] [--out DIR] [--json]
                          [--workers K] [--env-config key=value ...]

Default agents: every registered one (:func:`agents.registry.agent_names`): resolved-rate with
the true, the estimated and the nominal caster positions, and the shipped policies ``ppo``,
``ppo/residual-twist``, ``ppo/twist``, ``ppo/wheels``, each in its own action mode. The
table (and ``--json``) is that of ``active-caster evaluate``. ``--out DIR`` also writes
``comparison.md`` (the table, readable units), ``comparison.csv`` (one row per agent, the JSON's
metric names, SI units: m, rad, s, N, J), ``trajectories.png`` (each agent's path on the first
episodes, with the object's outline at the start and at the goal), ``success_time.png`` and
``slip.png``; nothing is written unless the whole comparison succeeds.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from train.cli import UsageError
from train.evaluate_cmd import (
    COLUMNS,
    add_run_arguments,
    evaluate_agents,
    format_table,
    print_report,
    title,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from agents.evaluation import EpisodeResult

PLOTTED_EPISODES = 4  # episodes drawn in trajectories.png
OUTPUT_FILES = ("comparison.md", "comparison.csv", "trajectories.png", "success_time.png",
                "slip.png")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``compare`` on the ``active-caster`` command line."""
    parser = subparsers.add_parser(
        "compare", help="run several agents on the same episodes and compare them",
        description="Run agents on the same seeded ActiveCaster-v0 episodes and compare success, "
        "time to goal, final errors, wheel slip, internal force, energy and estimator error.",
    )
    parser.add_argument("--agents", metavar="A,B,...",
                        help="comma-separated agent names (default: every registered agent, "
                        "the resolved-rate controllers and the shipped policies)")
    parser.add_argument("--out", metavar="DIR", help="write the table and figures into DIR")
    add_run_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Check the arguments, run the comparison, write the files, print the report."""
    if args.agents is None:
        from agents.registry import agent_names

        args.agents = ",".join(agent_names())
    names = [name.strip() for name in args.agents.split(",")]
    if not all(names):
        raise UsageError(f"--agents: empty name in {args.agents!r}")
    if len(set(names)) != len(names):
        raise UsageError(f"--agents: a name is given twice in {args.agents!r}")
    out = Path(args.out) if args.out else None
    if out is not None and out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} exists and is not a folder")
    results, summaries = evaluate_agents(names, args)
    if out is not None:
        write_outputs(out, results, summaries, title(args))
    print_report(summaries, args)
    if out is not None and not args.json:
        print(f"\nwritten: {', '.join(str(out / name) for name in OUTPUT_FILES)}")
    return 0


def write_outputs(out: Path, results: Mapping[str, Sequence[EpisodeResult]],
                  summaries: Mapping[str, Mapping[str, float]], heading: str) -> None:
    """Render every file of :data:`OUTPUT_FILES` in memory, then write each through
    ``atomic_path`` (creating ``out`` if needed)."""
    from train.outputs import atomic_path

    files: dict[str, bytes] = {
        "comparison.md": f"# {heading}\n\n{format_table(summaries, markdown=True)}\n".encode(),
        "comparison.csv": _csv(summaries).encode(),
        "trajectories.png": _png(trajectory_figure(results)),
        "success_time.png": _png(bar_figure(summaries, ("success_rate", "mean_time_to_goal"))),
        "slip.png": _png(bar_figure(summaries, ("mean_slip", "mean_internal_force"))),
    }
    out.mkdir(parents=True, exist_ok=True)
    assert tuple(files) == OUTPUT_FILES
    for name, content in files.items():
        with atomic_path(out / name) as tmp:
            tmp.write_bytes(content)


def trajectory_figure(results: Mapping[str, Sequence[EpisodeResult]],
                      n_episodes: int = PLOTTED_EPISODES) -> Figure:
    """The path of each agent's reference point on the first episodes: one panel per episode, the
    outline at the start (grey) and at the goal (dashed), the goal marked."""
    from matplotlib.figure import Figure

    from estimation.kinematics import rotation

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


def bar_figure(summaries: Mapping[str, Mapping[str, float]], metrics: Sequence[str]) -> Figure:
    """One bar panel per metric, one bar per agent (in readable units)."""
    from matplotlib.figure import Figure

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


def _png(fig: Figure) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    return buffer.getvalue()


def _csv(summaries: Mapping[str, Mapping[str, float]]) -> str:
    from agents.evaluation import METRICS

    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["agent", *METRICS])
    for name, metrics in summaries.items():
        writer.writerow([name, *("" if math.isnan(metrics[k]) else repr(metrics[k])
                                 for k in METRICS)])
    return buffer.getvalue()
