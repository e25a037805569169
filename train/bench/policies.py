"""``active-caster bench policies``: the shipped RL policies against resolved-rate control.

Every shipped policy (:data:`agents.registry.SHIPPED_POLICIES` that is installed),
``resolved-rate/true`` and ``resolved-rate/estimated`` (the controller on the same estimate the
policies read) run the same seeded episodes of the default ``ActiveCaster-v0`` (each
policy in its own action mode; the episodes, objects, placements and goals are the same whatever
the mode). The default episode seed, 1, is not the seed of the training runs' evaluations (0), so
the episodes are held out from training and from the choice of the shipped checkpoint alike.
Printed: the comparison table, each policy's paired time ratio to ``resolved-rate/true``, its
training budget and wall time (the last row of its ``eval.csv``), and the targets of ``ppo``:

* success rate >= 95 %;
* mean time to goal within 10 % of ``resolved-rate/true``'s (paired: the episodes both reached);
* trained in at most 30 minutes (the run's own wall-time record, on the machine it ran on).
"""

from __future__ import annotations

import math

from agents.evaluation import evaluate, summarize
from agents.registry import SHIPPED_POLICIES, agent_names, shipped_policy_path
from agents.run_folder import COMMAND_FILE, RunConfig, read_eval
from train.bench.common import check, check_lines, paired_times
from train.bench.control import DEFAULT_EPISODES, ESTIMATED, TRUE
from train.evaluation import format_table

SHIPPED = "ppo"
SUCCESS_TARGET = 0.95
TIME_TOLERANCE = 0.10  # relative, above resolved-rate/true
TRAINING_MINUTES = 30.0
DEFAULT_SEED = 1


def shipped_policies() -> list[str]:
    """Names of the shipped policies that are installed, in registry order."""
    return [name for name in SHIPPED_POLICIES if name in agent_names()]


def training_record(name: str) -> dict[str, float | str]:
    """Budget, wall time [s], action mode and residual scale of a shipped policy's run."""
    folder = shipped_policy_path(name).parent
    run, rows = RunConfig.read(folder), read_eval(folder)
    last = rows[-1] if rows else {}
    commands = (folder / COMMAND_FILE).read_text().splitlines()
    return {"timesteps": run.timesteps, "seconds": float(last.get("seconds", "nan")),
            "action_mode": run.env_config.action_mode,
            "residual": run.residual,
            "command": commands[-1] if commands else ""}


def run_policies_bench(episodes: int = DEFAULT_EPISODES, seed: int = DEFAULT_SEED,
                       workers: int = 1, progress: bool = False) -> dict:
    """Run ``resolved-rate/true`` and the shipped policies; a JSON-ready summary."""
    names = shipped_policies()
    if SHIPPED not in names:
        raise ValueError(f"the shipped policy {SHIPPED!r} is not installed")
    results = evaluate([TRUE, ESTIMATED, *names], episodes=episodes, seed=seed, workers=workers,
                       progress=progress)
    summaries = {name: summarize(runs) for name, runs in results.items()}
    ratios = {name: paired_times(results[TRUE], results[name]) for name in names}
    training = {name: training_record(name) for name in names}
    ppo, record = summaries[SHIPPED], training[SHIPPED]
    minutes = record["seconds"] / 60.0
    time_ratio = ratios[SHIPPED]["time_ratio"]
    checks = [
        check(f"{SHIPPED} success rate", ppo["success_rate"], f">= {SUCCESS_TARGET:.0%}",
              ppo["success_rate"] >= SUCCESS_TARGET, "{:.1%}"),
        check(f"{SHIPPED} / true time to goal", time_ratio, f"<= {1 + TIME_TOLERANCE:.2f}",
              time_ratio <= 1.0 + TIME_TOLERANCE, "{:.3f}"),
        check(f"{SHIPPED} training wall time [min]", minutes, f"<= {TRAINING_MINUTES:g}",
              minutes <= TRAINING_MINUTES, "{:.1f}"),
    ]
    return {"episodes": episodes, "seed": seed, "agents": summaries, "ratios": ratios,
            "training": training, "checks": checks,
            "command": f"active-caster bench policies --episodes {episodes} --seed {seed} "
                       f"--workers {workers}"}


def format_report(summary: dict) -> str:
    """The table, the ratios, the training records, the checks and the command."""
    lines = [f"bench policies: default ActiveCaster-v0, {summary['episodes']} held-out episodes "
             f"from seed {summary['seed']}", "", format_table(summary["agents"]), ""]
    for name, r in summary["ratios"].items():
        t = summary["training"][name]
        mode = t["action_mode"] + (f", residual {t['residual']:g}" if t["residual"] else "")
        minutes = "n/a" if math.isnan(t["seconds"]) else f"{t['seconds'] / 60:.1f} min"
        lines.append(f"  {name} ({mode}): time to goal / true {r['time_ratio']:.3f} (paired over "
                     f"{r['paired_episodes']} episodes); trained {t['timesteps']} timesteps in "
                     f"{minutes}: {t['command']}")
    lines += ["", *check_lines(summary["checks"]), "", f"reproduce: {summary['command']}"]
    return "\n".join(lines)
