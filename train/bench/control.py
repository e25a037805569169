"""``active-caster bench control``: resolved-rate control with true, estimated, nominal kinematics.

On the default ``ActiveCaster-v0`` (4 casters, placement error up to 6 cm, the default
estimator), the three resolved-rate agents run the same seeded episodes (:mod:`agents.evaluation`).
Printed: the comparison table, the ratios to ``resolved-rate/true`` and the targets with
PASS / FAIL (:func:`control_checks`):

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

import math
from collections.abc import Mapping

from agents.evaluation import evaluate, summarize
from train.bench.common import check, check_lines, paired_times
from train.evaluation import format_table

TRUE, ESTIMATED, NOMINAL = "resolved-rate/true", "resolved-rate/estimated", "resolved-rate/nominal"
SUCCESS_TARGET = 0.99
TIME_TOLERANCE = 0.05  # relative
SLIP_FACTOR = 2.0  # nominal / true
SIGNIFICANCE = 3.0  # standard errors of the paired time difference
DEFAULT_EPISODES = 100


def run_control_bench(episodes: int = DEFAULT_EPISODES, seed: int = 0, workers: int = 1,
                      progress: bool = False) -> dict:
    """Run the three agents and check the targets; a JSON-ready summary."""
    results = evaluate([TRUE, ESTIMATED, NOMINAL], episodes=episodes, seed=seed,
                       workers=workers, progress=progress)
    summaries = {name: summarize(runs) for name, runs in results.items()}
    ratios = {name: {**paired_times(results[TRUE], results[name]),
                     **{key: summaries[name][metric] / summaries[TRUE][metric]
                        for key, metric in (("slip", "mean_slip"),
                                            ("internal_force", "mean_internal_force"),
                                            ("energy", "mean_energy"))}}
              for name in (ESTIMATED, NOMINAL)}
    return {"episodes": episodes, "seed": seed, "controllers": summaries, "ratios": ratios,
            "checks": control_checks(summaries, ratios),
            "command": f"active-caster bench control --episodes {episodes} --seed {seed} "
                       f"--workers {workers}"}


def control_checks(summaries: Mapping[str, Mapping[str, float]],
                   ratios: Mapping[str, Mapping[str, float]]) -> list[dict]:
    """The four targets, judged on the agents' metrics and their ratios to ``resolved-rate/true``
    (a NaN figure fails its target)."""
    success = summaries[ESTIMATED]["success_rate"]
    est_time, nominal = ratios[ESTIMATED]["time_ratio"], ratios[NOMINAL]
    sem = nominal["time_difference_sem"]
    slower = nominal["time_difference"] / sem if sem > 0 else math.nan  # NaN: undefined
    return [
        check(f"{ESTIMATED} success rate", success, f">= {SUCCESS_TARGET:.0%}",
              success >= SUCCESS_TARGET, "{:.1%}"),
        check(f"{ESTIMATED} / true time to goal", est_time, f"within 1 +- {TIME_TOLERANCE}",
              abs(est_time - 1.0) <= TIME_TOLERANCE, "{:.3f}"),
        check(f"{NOMINAL} / true slip", nominal["slip"], f">= {SLIP_FACTOR:g}",
              nominal["slip"] >= SLIP_FACTOR, "{:.2f}"),
        check(f"{NOMINAL} - true time to goal, in standard errors", slower,
              f"> {SIGNIFICANCE:g}", slower > SIGNIFICANCE, "{:.1f}"),
    ]


def format_report(summary: dict) -> str:
    """The table, the ratios to true, the checks with PASS / FAIL and the command."""
    lines = [f"bench control: default ActiveCaster-v0, {summary['episodes']} episodes from seed "
             f"{summary['seed']}", "", format_table(summary["controllers"]), "",
             "ratios to resolved-rate/true:"]
    for name, r in summary["ratios"].items():
        lines.append(f"  {name}: time to goal {r['time_ratio']:.3f} (paired over "
                     f"{r['paired_episodes']} episodes: {r['time_difference']:+.3f} s "
                     f"+- {r['time_difference_sem']:.3f} s), slip {r['slip']:.2f}, internal force "
                     f"{r['internal_force']:.2f}, energy {r['energy']:.2f}")
    lines += ["", *check_lines(summary["checks"]), "", f"reproduce: {summary['command']}"]
    return "\n".join(lines)
