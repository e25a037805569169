"""What the benchmarks share: their checks, their JSON and the paired comparison of times."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence

import numpy as np

from agents.evaluation import EpisodeResult


def check(name: str, value: float, target: str, passed: bool, fmt: str) -> dict:
    """One target: its name, the value (None for NaN), the value as printed, the target and
    whether it passed."""
    text = "n/a" if math.isnan(value) else fmt.format(value)
    return {"name": name, "value": None if math.isnan(value) else value, "value_text": text,
            "target": target, "passed": bool(passed)}


def check_lines(checks: Sequence[dict], fmt: str = "{:.4g}") -> list[str]:
    """``PASS  name: value (target ...)`` per check: its ``value_text``, or its ``value`` in
    ``fmt`` (``-`` for None)."""
    def text(c: dict) -> str:
        if "value_text" in c:
            return c["value_text"]
        return "-" if c["value"] is None else fmt.format(c["value"])

    return [f"{'PASS' if c['passed'] else 'FAIL'}  {c['name']}: {text(c)} "
            f"(target {c['target']})" for c in checks]


def status(summary: dict) -> int:
    """A benchmark's exit status: 0 when every check passed, else 1."""
    return 0 if all(c["passed"] for c in summary["checks"]) else 1


def print_bench(summary: dict, as_json: bool, report: Callable[[dict], str]) -> int:
    """Print a benchmark's summary (strict JSON or ``report(summary)``); its :func:`status`."""
    print(json.dumps(without_nan(summary), allow_nan=False) if as_json else report(summary))
    return status(summary)


def without_nan(value: object) -> object:
    """``value`` with every NaN float replaced by None, for strict JSON."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: without_nan(v) for k, v in value.items()}
    if isinstance(value, list):
        return [without_nan(v) for v in value]
    return value


def paired_times(reference: Sequence[EpisodeResult],
                 other: Sequence[EpisodeResult]) -> dict[str, float]:
    """Times to goal of ``other`` against ``reference`` over the episodes both reached the goal:
    ratio of the means, mean difference [s] and its standard error [s], number of episodes (NaN
    where undefined)."""
    pairs = np.array([(a.time_to_goal, b.time_to_goal)
                      for a, b in zip(reference, other, strict=True)
                      if a.success and b.success]).reshape(-1, 2)
    ref, oth = pairs.T
    diff = oth - ref
    return {"time_ratio": float(oth.mean() / ref.mean()) if len(diff) else math.nan,
            "time_difference": float(diff.mean()) if len(diff) else math.nan,
            "time_difference_sem": (float(diff.std(ddof=1) / math.sqrt(len(diff)))
                                    if len(diff) > 1 else math.nan),
            "paired_episodes": len(diff)}
