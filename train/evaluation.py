"""Agents evaluated on seeded episodes, reported: the tables and the JSON of ``active-caster
evaluate`` and ``compare``, shared with the benchmarks and the demo.

The JSON document is ``{"episodes": n, "seed": s, "controllers": {name: metrics}}`` (metrics of
:data:`agents.evaluation.METRICS`, SI units: m, rad, s, N, J; ``null`` for a time to goal without
any success).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from agents.evaluation import EpisodeResult, evaluate, summarize

Summaries = Mapping[str, Mapping[str, float]]

# metric -> (column title, factor from SI, format) of the human-readable tables
COLUMNS: dict[str, tuple[str, float, str]] = {
    "success_rate": ("success [%]", 100.0, "{:.1f}"),
    "mean_time_to_goal": ("time to goal [s]", 1.0, "{:.2f}"),
    "final_position_error": ("final position error [mm]", 1000.0, "{:.1f}"),
    "final_heading_error": ("final heading error [deg]", 180.0 / math.pi, "{:.2f}"),
    "mean_slip": ("slip [mm/s]", 1000.0, "{:.2f}"),
    "mean_internal_force": ("internal force [N]", 1.0, "{:.1f}"),
    "mean_energy": ("energy [J]", 1.0, "{:.1f}"),
    "final_estimator_error": ("estimator error [mm]", 1000.0, "{:.1f}"),
    "final_estimator_nees": ("estimator NEES/dof", 1.0, "{:.2f}"),
}


@dataclass(frozen=True)
class EvaluationSettings:
    """Which episodes, how many processes, which env (the options of ``evaluate``).

    Args:
        episodes: episodes per agent.
        seed: seed of the episode seeds.
        workers: processes to run episodes in.
        env_config: :class:`~caster_env.config.EnvConfig` fields shared by every agent.
        env_config_text: those settings as the user wrote them (for the report's title).
    """

    episodes: int
    seed: int = 0
    workers: int = 1
    env_config: Mapping[str, Any] = field(default_factory=dict)
    env_config_text: Sequence[str] = ()

    @property
    def title(self) -> str:
        """One line naming what was run."""
        settings = " ".join(self.env_config_text)
        return (f"ActiveCaster-v0: {self.episodes} episodes from seed {self.seed}"
                + (f", env config {settings}" if settings else ""))


def evaluate_agents(
    names: Sequence[str], settings: EvaluationSettings, progress: bool = False
) -> tuple[dict[str, list[EpisodeResult]], dict[str, dict[str, float]]]:
    """Run the agents on the same episodes: every episode's result and each agent's metrics.

    Raises:
        ValueError: a bad agent name or env setting, before any episode runs.
    """
    results = evaluate(names, episodes=settings.episodes, seed=settings.seed,
                       env_config=dict(settings.env_config), workers=settings.workers,
                       progress=progress)
    return results, {name: summarize(runs) for name, runs in results.items()}


def to_json(summaries: Summaries, episodes: int, seed: int) -> dict:
    """The JSON document (NaN -> null)."""
    controllers = {name: {k: (None if math.isnan(v) else v) for k, v in metrics.items()}
                   for name, metrics in summaries.items()}
    return {"episodes": episodes, "seed": seed, "controllers": controllers}


def format_table(summaries: Summaries, markdown: bool = False) -> str:
    """One row per agent, one column per metric, in readable units (aligned text or Markdown);
    NaN or None (a JSON document's null) shows as ``-``."""
    header = ["agent"] + [title for title, _, _ in COLUMNS.values()]
    rows = [[name] + ["-" if metrics.get(key) is None or math.isnan(metrics[key])
                      else fmt.format(metrics[key] * factor)
                      for key, (_, factor, fmt) in COLUMNS.items()]
            for name, metrics in summaries.items()]
    if markdown:
        lines = [header, ["---"] + ["---:"] * len(COLUMNS), *rows]
        return "\n".join("| " + " | ".join(line) + " |" for line in lines)
    widths = [max(len(line[j]) for line in [header, *rows]) for j in range(len(header))]
    return "\n".join("  ".join(cell.ljust(w) if j == 0 else cell.rjust(w)
                               for j, (cell, w) in enumerate(zip(line, widths, strict=True)))
                     for line in [header, *rows])


def report(summaries: Summaries, settings: EvaluationSettings, as_json: bool) -> str:
    """The strict JSON document (``as_json``), or the title line and the table."""
    if as_json:
        return json.dumps(to_json(summaries, settings.episodes, settings.seed), allow_nan=False)
    return f"{settings.title}\n\n{format_table(summaries)}"
