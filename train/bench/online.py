"""``active-caster bench online``: the online estimate the observation hands to the agents.

Every agent runs the same seeded episodes of the default ``ActiveCaster-v0`` with the env's
online estimator (the default one, or ``--estimator``). Judged at the episode's end, on the
truth the estimator never sees (:class:`agents.evaluation.EpisodeResult`):

* the largest caster error: median, 95th percentile and maximum, beside the nominal layout's;
* the share of episodes ending worse than the nominal layout (largest error above the nominal
  one's);
* the pooled NEES per degree of freedom, ``mean((estimated - true)^2 / std^2)`` over every
  coordinate of every episode, with its chi-square 95 % band for that many coordinates
  (:func:`estimation.consistency.average_interval`);
* the share of coordinates more than 3 std off (0.27 % for an honest Gaussian estimate);
* the error against time, median and 10-90 % band over the episodes, as a figure (``--plot``);
* the Cramer-Rao bound of each episode's own motion and sensing on the largest caster error
  (:func:`estimation.crlb.episode_bound`) three ways: the driven wheels' rates within the slip
  allowance as white noise; as if the wheels had rolled and the axles held sideways, the most
  the encoders could say; and under the steering model, where the wheel rows echo the
  commands and the axles' side slips are modelled (:func:`estimation.crlb.steering_covariance`);
  with the median ratio of the error to the last two, and the median and 95th percentile of
  the largest caster error an estimator attaining the steering bound would make.

Targets (PASS / FAIL): for every agent at most 2 % of episodes worse than nominal, NEES per dof
within [0.5, 2.0], at most 2 % of coordinates beyond 3 std; for every agent that reaches the
goal in at least half of its episodes a median end error at most half the nominal layout's;
under ``resolved-rate/estimated`` a median of at most 8 mm and a 95th percentile of at most
25 mm, success at least 99 % and time to goal within 5 % of ``resolved-rate/true`` (paired);
under ``ppo`` a median of at most 20 mm. Where the episodes' information puts 8 mm (25 mm)
beyond reach, that is where an estimator attaining each episode's steering bound would have a
larger median (95th percentile; its errors drawn from the bound's covariance,
:func:`efficient_figures`), the controller's must be at most 1.2 times that instead; the
rolling-wheel bound, which no axle's side slip limits, is reported beside it. These accuracy
targets are the default estimator's: under ``--estimator`` another one is judged on the honesty
targets alone (``paper``, the faithful baseline, and ``decentralized``, one filter per module,
report what they reach).
The default episode seed is one no test or tuning used.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from dataclasses import fields as dataclass_fields

import numpy as np

from agents.evaluation import EpisodeResult, evaluate
from agents.registry import agent_names
from caster_env.config import EnvConfig
from estimation.consistency import average_interval
from estimation.crlb import efficient_errors
from estimation.factory import DEFAULT_ESTIMATOR
from estimation.steering import SteeringModel
from train.bench.common import check, check_lines, paired_times

DEFAULT_AGENTS = ("resolved-rate/estimated", "ppo", "ppo/residual-wheels", "ppo/twist",
                  "ppo/wheels", "random")
DEFAULT_EPISODES = 100
DEFAULT_SEED = 7  # no test and no tuning used these episodes
REFERENCE = "resolved-rate/true"
CONTROLLER = "resolved-rate/estimated"
WORSE_TARGET = 0.02
NEES_BAND = (0.5, 2.0)
BEYOND_TARGET = 0.02
HALF_NOMINAL = 0.5
CONTROLLER_MEDIAN, CONTROLLER_P95 = 0.008, 0.025  # [m]
CONTROLLER_SUCCESS, CONTROLLER_TIME = 0.99, 0.05
PPO_MEDIAN = 0.020  # [m]
BOUND_RATIO = 1.2
EFFICIENT_DRAWS = 400  # errors drawn per episode for an efficient estimator's figures


def agent_summary(results: Sequence[EpisodeResult]) -> dict:
    """The estimate's figures over one agent's episodes (errors [m])."""
    error = np.array([r.final_estimator_error for r in results])
    nominal = np.array([r.nominal_error for r in results])
    z = np.concatenate([r.final_estimator_z for r in results])
    dof = results[0].final_estimator_z.size
    fixed = bool(np.isnan(z).any())
    low, high = (math.nan, math.nan) if fixed else average_interval(dof, len(results))
    times = [r.time_to_goal for r in results if r.success]
    bounds = np.array([r.bound for r in results])  # (episodes, 3): white, rolling, steering
    efficient = efficient_figures([r.bound_covariance for r in results])
    return {
        "episodes": len(results),
        "median_error": float(np.median(error)),
        "p95_error": float(np.percentile(error, 95)),
        "max_error": float(error.max()),
        "nominal_median_error": float(np.median(nominal)),
        "worse_than_nominal": float(np.mean(error > nominal)),
        "nees_per_dof": math.nan if fixed else float(np.mean(z**2)),
        "nees_band": [low / dof, high / dof],
        "beyond_3_std": math.nan if fixed else float(np.mean(np.abs(z) > 3.0)),
        "success_rate": float(np.mean([r.success for r in results])),
        "mean_time_to_goal": float(np.mean(times)) if times else math.nan,
        "course": course(results),
        "bound_median": float(np.median(bounds[:, 0])),
        "rolling_bound_median": float(np.median(bounds[:, 1])),
        "rolling_bound_ratio": float(np.median(error / bounds[:, 1])),
        "steering_bound_median": float(np.median(bounds[:, 2])),
        "steering_bound_ratio": float(np.median(error / bounds[:, 2])),
        "efficient_median_error": efficient[0],
        "efficient_p95_error": efficient[1],
        "episode_errors": error.tolist(),
        "episode_bounds": bounds.tolist(),
    }


def efficient_figures(covariances: Sequence[np.ndarray]) -> tuple[float, float]:
    """The median and 95th percentile over the episodes of the largest caster error an
    estimator attaining each episode's steering bound would make, averaged over draws
    (:func:`estimation.crlb.efficient_errors`, a fixed generator) [m]; NaN without bounds."""
    covariances = np.array(covariances)
    if covariances.size == 0 or np.isnan(covariances).any():
        return math.nan, math.nan
    draws = efficient_errors(covariances, EFFICIENT_DRAWS, np.random.default_rng(0))
    return (float(np.median(draws, axis=1).mean()),
            float(np.percentile(draws, 95, axis=1).mean()))


def course(results: Sequence[EpisodeResult], step: float = 0.1) -> dict:
    """Median and 10-90 % band of the largest error, and the median of the mean std, against
    time, every ``step`` seconds while at least half of the episodes last [s, m]."""
    control_dt = EnvConfig().control_dt  # [s] the bench runs the default env
    courses = [r.estimate for r in results]
    every = max(1, int(round(step / control_dt)))
    t, median, low, high, std = [], [], [], [], []
    for row in range(0, max(c.shape[0] for c in courses), every):
        alive = np.array([c[row] for c in courses if c.shape[0] > row])
        if 2 * len(alive) < len(courses):
            break
        t.append(row * control_dt)
        median.append(float(np.median(alive[:, 0])))
        low.append(float(np.percentile(alive[:, 0], 10)))
        high.append(float(np.percentile(alive[:, 0], 90)))
        std.append(float(np.median(alive[:, 1])))
    return {"t": t, "median": median, "p10": low, "p90": high, "std": std}


def run_online_bench(agents: Sequence[str] = DEFAULT_AGENTS, episodes: int = DEFAULT_EPISODES,
                     seed: int = DEFAULT_SEED, estimator: str | None = None, workers: int = 1,
                     progress: bool = False,
                     bound_model: Mapping[str, float] | None = None) -> dict:
    """Run the agents (and ``resolved-rate/true`` for the time reference); a JSON-ready summary.

    ``bound_model``: :class:`~estimation.steering.SteeringModel` fields for the steering bound
    (the side slips of a world measured otherwise; the estimator's own model when ``None``).

    Raises:
        ValueError: an unknown agent or estimator, or a bad count.
    """
    names = list(dict.fromkeys(agents))
    unknown = [name for name in names if name not in agent_names()]
    if unknown:
        raise ValueError(f"unknown agent {unknown[0]!r}; known: {', '.join(agent_names())}")
    settings = {} if estimator is None else {"estimator": estimator}
    model = steering_model(bound_model)
    results = evaluate(names, episodes=episodes, seed=seed, env_config=settings, workers=workers,
                       progress=progress, bound=True, bound_model=model)
    summaries = {name: agent_summary(results[name]) for name in names}
    # the accuracy targets are the default estimator's; any other is judged on its honesty
    accuracy = estimator in (None, DEFAULT_ESTIMATOR)
    checks = _checks(summaries, accuracy)
    if CONTROLLER in names:
        # the reference reads the true positions, whatever the estimator under test
        reference = evaluate([REFERENCE], episodes=episodes, seed=seed, workers=workers,
                             progress=progress)[REFERENCE]
        timing = paired_times(reference, results[CONTROLLER])
        summaries[CONTROLLER]["time_ratio"] = timing["time_ratio"]
        ratio = timing["time_ratio"]
        if accuracy:
            checks.append(check(f"{CONTROLLER} / {REFERENCE} time to goal", ratio,
                                f"<= {1 + CONTROLLER_TIME:.2f}", ratio <= 1 + CONTROLLER_TIME,
                                "{:.3f}"))
    command = (f"active-caster bench online --agents {','.join(names)} --episodes {episodes} "
               f"--seed {seed}" + (f" --estimator {estimator}" if estimator else ""))
    if bound_model:
        command += " --bound-model " + " ".join(f"{k}={v!r}" for k, v in bound_model.items())
    return {"episodes": episodes, "seed": seed, "estimator": estimator or "default",
            "bound_model": asdict(model or SteeringModel()), "agents": summaries,
            "checks": checks, "command": command}


def steering_model(fields: Mapping[str, float] | None) -> SteeringModel | None:
    """The steering model of the given fields (``None``: the estimator's own).

    Raises:
        ValueError: an unknown field or a bad value, named.
    """
    if not fields:
        return None
    known = {f.name for f in dataclass_fields(SteeringModel)}
    unknown = sorted(set(fields) - known)
    if unknown:
        raise ValueError(f"unknown steering model field {unknown[0]!r}; known: "
                         f"{', '.join(sorted(known))}")
    try:
        return SteeringModel(**fields)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"steering model: {exc}") from None


def _checks(summaries: dict[str, dict], accuracy: bool = True) -> list[dict]:
    """The honesty checks of every agent and, with ``accuracy``, the accuracy ones."""
    checks = []
    for name, s in summaries.items():
        if math.isnan(s["nees_per_dof"]):
            continue  # a fixed estimate (none, oracle) claims no std to be judged on
        checks.append(check(f"{name}: episodes worse than nominal", s["worse_than_nominal"],
                            f"<= {WORSE_TARGET:.0%}", s["worse_than_nominal"] <= WORSE_TARGET,
                            "{:.1%}"))
        low, high = NEES_BAND
        checks.append(check(f"{name}: NEES per dof", s["nees_per_dof"], f"in [{low}, {high}]",
                            low <= s["nees_per_dof"] <= high, "{:.2f}"))
        checks.append(check(f"{name}: coordinates beyond 3 std", s["beyond_3_std"],
                            f"<= {BEYOND_TARGET:.0%}", s["beyond_3_std"] <= BEYOND_TARGET,
                            "{:.1%}"))
        if accuracy and s["success_rate"] >= 0.5:
            ratio = s["median_error"] / s["nominal_median_error"]
            checks.append(check(f"{name}: median end error / nominal's", ratio,
                                f"<= {HALF_NOMINAL:g}", ratio <= HALF_NOMINAL, "{:.2f}"))
    if accuracy and CONTROLLER in summaries:
        s = summaries[CONTROLLER]
        for label, key, fixed in (("median end error", "median", CONTROLLER_MEDIAN),
                                  ("95th percentile", "p95", CONTROLLER_P95)):
            value, efficient = s[f"{key}_error"], s[f"efficient_{key}_error"]
            if efficient > fixed:  # beyond the episodes' information: 1.2x what it allows
                target = BOUND_RATIO * efficient
                text = (f"<= {1e3 * target:.1f} ({BOUND_RATIO:g} x an efficient estimator's "
                        f"{1e3 * efficient:.1f}; {1e3 * fixed:g} is beyond the bound)")
            else:
                target, text = fixed, f"<= {1e3 * fixed:g}"
            checks.append(check(f"{CONTROLLER}: {label} [mm]", 1e3 * value, text,
                                value <= target, "{:.1f}"))
        checks.append(check(f"{CONTROLLER}: success rate", s["success_rate"],
                            f">= {CONTROLLER_SUCCESS:.0%}",
                            s["success_rate"] >= CONTROLLER_SUCCESS, "{:.1%}"))
    if accuracy and "ppo" in summaries:
        s = summaries["ppo"]
        checks.append(check("ppo: median end error [mm]", 1e3 * s["median_error"],
                            f"<= {1e3 * PPO_MEDIAN:g}", s["median_error"] <= PPO_MEDIAN,
                            "{:.1f}"))
    return checks


def format_report(summary: dict) -> str:
    """The table of every agent's figures, the checks and the command."""
    lines = [f"bench online: default ActiveCaster-v0, estimator {summary['estimator']}, "
             f"{summary['episodes']} episodes from seed {summary['seed']}; largest caster error "
             "at the episode's end", "",
             f"{'agent':26s} {'median':>7s} {'p95':>7s} {'max':>7s} {'nominal':>8s} "
             f"{'worse':>6s} {'NEES/dof':>9s} {'95 % band':>13s} {'>3 std':>7s} {'success':>8s} "
             f"{'white':>6s} {'rolled':>6s} {'e/rolled':>8s} {'steer':>6s} {'e/steer':>7s} "
             f"{'eff':>6s} {'eff95':>6s}"]
    for name, s in summary["agents"].items():
        low, high = s["nees_band"]
        band = "-" if math.isnan(low) else f"[{low:.2f}, {high:.2f}]"
        nees = "-" if math.isnan(s["nees_per_dof"]) else f"{s['nees_per_dof']:.2f}"
        beyond = "-" if math.isnan(s["beyond_3_std"]) else f"{s['beyond_3_std']:.1%}"
        lines.append(f"{name:26s} {1e3 * s['median_error']:6.1f}  {1e3 * s['p95_error']:6.1f}  "
                     f"{1e3 * s['max_error']:6.1f}  {1e3 * s['nominal_median_error']:7.1f}  "
                     f"{s['worse_than_nominal']:5.0%}  {nees:>9s} {band:>13s} {beyond:>7s} "
                     f"{s['success_rate']:7.0%}  {1e3 * s['bound_median']:5.1f}  "
                     f"{1e3 * s['rolling_bound_median']:5.1f}  {s['rolling_bound_ratio']:7.2f}  "
                     f"{1e3 * s['steering_bound_median']:5.1f}  {s['steering_bound_ratio']:6.2f}  "
                     f"{1e3 * s['efficient_median_error']:5.1f}  "
                     f"{1e3 * s['efficient_p95_error']:5.1f}")
    lines += ["(errors in mm; nominal: the nominal layout's median; the median Cramer-Rao bound "
              "of the episodes: white, the driven wheels' rates within the slip allowance as "
              "white noise; rolled, as if they had rolled; steer, under the steering model; "
              "e/rolled, e/steer: the median of the error over each; eff, eff95: the median "
              "and 95th percentile of an estimator attaining the steering bound)", "",
              *check_lines(summary["checks"]), "", f"reproduce: {summary['command']}"]
    return "\n".join(lines)


def plot(summary: dict, path: str) -> None:
    """The error against time of every agent (median, 10-90 % band) and its median std."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, s in summary["agents"].items():
        c = s["course"]
        line, = ax.plot(c["t"], 1e3 * np.array(c["median"]), label=name)
        ax.fill_between(c["t"], 1e3 * np.array(c["p10"]), 1e3 * np.array(c["p90"]),
                        color=line.get_color(), alpha=0.15)
        ax.plot(c["t"], 1e3 * np.array(c["std"]), color=line.get_color(), linestyle=":")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("largest caster error [mm] (dotted: median std)")
    ax.set_title(f"online estimate ({summary['estimator']}), {summary['episodes']} episodes "
                 f"from seed {summary['seed']}")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
