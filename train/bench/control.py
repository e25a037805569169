"""``active-caster bench control``: resolved-rate control with true, estimated, nominal kinematics.

On the default ``ActiveCaster-v0`` (4 casters, placement error up to 6 cm, coupled estimator),
the three resolved-rate agents run the same seeded episodes (:mod:`agents.evaluation`). Printed:
the comparison table, the ratios to ``resolved-rate/true`` and the targets with PASS / FAIL:

* ``resolved-rate/estimated`` succeeds in at least 99 % of the episodes;
* its mean time to goal is within 5 % of ``resolved-rate/true``'s;
* ``resolved-rate/nominal`` is clearly worse: at least twice the wheel slip, and slower, by a
  paired mean difference of more than three standard errors (wrong kinematics cost time mostly
  while turning, since the pose feedback corrects them, so the time penalty is a few per cent:
  "clearly" here means beyond doubt, not large).

Times are compared on the episodes both agents finished (paired), so an agent that fails the hard
episodes does not look faster; the unpaired means (each agent's own successes) are in the table.
The table's estimator error column tells whether an online estimate ended closer to the truth
than the nominal positions (the nominal row's error is the placement offset itself).
"""

from __future__ import annotations

import argparse
import json
import math
import os
from collections.abc import Callable, Sequence

import numpy as np

from train.cli import OneLineParser

TRUE, ESTIMATED, NOMINAL = "resolved-rate/true", "resolved-rate/estimated", "resolved-rate/nominal"
SUCCESS_TARGET = 0.99
TIME_TOLERANCE = 0.05  # relative
SLIP_FACTOR = 2.0  # nominal / true
SIGNIFICANCE = 3.0  # standard errors of the paired time difference
DEFAULT_EPISODES = 100


def paired_times(reference: Sequence, other: Sequence) -> dict[str, float]:
    """Times to goal of ``other`` against ``reference`` over the episodes both reached the goal:
    ratio of the means, mean difference [s] and its standard error [s], number of episodes (NaN
    where undefined)."""
    pairs = np.array([(a.time_to_goal, b.time_to_goal) for a, b in zip(reference, other,
                                                                       strict=True)
                      if a.success and b.success]).reshape(-1, 2)
    ref, oth = pairs.T
    diff = oth - ref
    return {"time_ratio": float(oth.mean() / ref.mean()) if len(diff) else math.nan,
            "time_difference": float(diff.mean()) if len(diff) else math.nan,
            "time_difference_sem": (float(diff.std(ddof=1) / math.sqrt(len(diff)))
                                    if len(diff) > 1 else math.nan),
            "paired_episodes": len(diff)}


def run_control_bench(episodes: int, seed: int, workers: int, progress: bool = False) -> dict:
    """Run the three agents and check the targets; a JSON-ready summary."""
    from agents.evaluation import evaluate, summarize

    results = evaluate([TRUE, ESTIMATED, NOMINAL], episodes=episodes, seed=seed,
                       workers=workers, progress=progress)
    summaries = {name: summarize(runs) for name, runs in results.items()}
    ratios = {name: {**paired_times(results[TRUE], results[name]),
                     **{key: summaries[name][metric] / summaries[TRUE][metric]
                        for key, metric in (("slip", "mean_slip"),
                                            ("internal_force", "mean_internal_force"),
                                            ("energy", "mean_energy"))}}
              for name in (ESTIMATED, NOMINAL)}
    est_time, nom = ratios[ESTIMATED]["time_ratio"], ratios[NOMINAL]
    sem = nom["time_difference_sem"]
    slower = nom["time_difference"] / sem if sem > 0 else math.nan  # NaN: undefined
    checks = [
        _check(f"{ESTIMATED} success rate", summaries[ESTIMATED]["success_rate"],
               f">= {SUCCESS_TARGET:.0%}", summaries[ESTIMATED]["success_rate"] >= SUCCESS_TARGET,
               "{:.1%}"),
        _check(f"{ESTIMATED} / true time to goal", est_time, f"within 1 +- {TIME_TOLERANCE}",
               abs(est_time - 1.0) <= TIME_TOLERANCE, "{:.3f}"),
        _check(f"{NOMINAL} / true slip", ratios[NOMINAL]["slip"], f">= {SLIP_FACTOR:g}",
               ratios[NOMINAL]["slip"] >= SLIP_FACTOR, "{:.2f}"),
        _check(f"{NOMINAL} - true time to goal, in standard errors", slower,
               f"> {SIGNIFICANCE:g}", slower > SIGNIFICANCE, "{:.1f}"),
    ]
    return {"episodes": episodes, "seed": seed, "controllers": summaries, "ratios": ratios,
            "checks": checks,
            "command": f"active-caster bench control --episodes {episodes} --seed {seed} "
                       f"--workers {workers}"}


def format_report(summary: dict) -> str:
    """The table, the ratios to true, the checks with PASS / FAIL and the command."""
    from train.evaluate_cmd import format_table

    lines = [f"bench control: default ActiveCaster-v0, {summary['episodes']} episodes from seed "
             f"{summary['seed']}", "", format_table(summary["controllers"]), "",
             "ratios to resolved-rate/true:"]
    for name, r in summary["ratios"].items():
        lines.append(f"  {name}: time to goal {r['time_ratio']:.3f} (paired over "
                     f"{r['paired_episodes']} episodes: {r['time_difference']:+.3f} s "
                     f"+- {r['time_difference_sem']:.3f} s), slip {r['slip']:.2f}, internal force "
                     f"{r['internal_force']:.2f}, energy {r['energy']:.2f}")
    lines.append("")
    lines += [f"{'PASS' if c['passed'] else 'FAIL'}  {c['name']}: {c['value_text']} "
              f"(target {c['target']})" for c in summary["checks"]]
    lines += ["", f"reproduce: {summary['command']}"]
    return "\n".join(lines)


def add_episode_arguments(parser: argparse.ArgumentParser, default_seed: int = 0,
                          seed_note: str = "") -> None:
    """``--episodes``, ``--seed``, ``--workers``, ``--json``: the options of the benchmarks that
    run agents on seeded episodes (this one and ``bench policies``)."""
    parser.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, metavar="N",
                        help=f"episodes per agent (default {DEFAULT_EPISODES})")
    parser.add_argument("--seed", type=int, default=default_seed, metavar="S",
                        help=f"episode seed (default {default_seed}{seed_note})")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), metavar="K",
                        help="processes (default: up to 2)")
    parser.add_argument("--json", action="store_true", help="print one JSON object only")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``active-caster bench control``."""
    add_episode_arguments(parser)


def print_bench(summary: dict, as_json: bool, report: Callable[[dict], str]) -> int:
    """Print a benchmark's summary (strict JSON or ``report(summary)``); exit status 0 when
    every check passed, else 1."""
    if as_json:
        print(json.dumps(_without_nan(summary), allow_nan=False))
    else:
        print(report(summary))
    return 0 if all(c["passed"] for c in summary["checks"]) else 1


def run(args: argparse.Namespace) -> int:
    """Run the benchmark, print it; exit status 0 when every target passes, else 1."""
    import sys

    summary = run_control_bench(args.episodes, args.seed, args.workers,
                                progress=not args.json and sys.stderr.isatty())
    return print_bench(summary, args.json, format_report)


def main(argv: Sequence[str] | None = None) -> int:
    """Run as ``python -m train.bench_control``."""
    parser = OneLineParser(prog="active-caster bench control",
                           description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


def _check(name: str, value: float, target: str, passed: bool, fmt: str) -> dict:
    text = "n/a" if math.isnan(value) else fmt.format(value)
    return {"name": name, "value": None if math.isnan(value) else value, "value_text": text,
            "target": target, "passed": bool(passed)}


def _without_nan(value: object) -> object:
    """``value`` with every NaN float replaced by None, for strict JSON."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: _without_nan(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_without_nan(v) for v in value]
    return value


if __name__ == "__main__":
    raise SystemExit(main())
