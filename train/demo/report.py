"""The report of ``active-caster demo``: Markdown text, ``summary.json`` and the figures, rendered
in memory from the four parts' results (:mod:`train.demo.parts`)."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np

from caster_env.config import EnvConfig
from estimation import defaults
from estimation.base import NoiseModel
from estimation.factory import DEFAULT_ESTIMATOR
from estimation.kinematics import FloatArray
from estimation.sensor_model import SensorSpec
from train.comparison import bar_figure, trajectory_figure
from train.demo import figures as figs
from train.demo.parts import (
    TOLERANCE_SIGMAS,
    ControllerComparison,
    DemoSettings,
    EstimatorComparison,
    Experiment,
    PaperSimulation,
)
from train.evaluation import format_table
from train.experiments import CHECK_TIMES, PAPER_DRIFT

REPORT = "report.md"
SUMMARY = "summary.json"

FIGURES = {
    "paper_simulation": "paper_simulation.png",
    "experiment_layout": "experiment_layout.png",
    "experiment_convergence": "experiment_convergence.png",
    "experiment_odometry": "experiment_odometry.png",
    "estimators": "estimators.png",
    "controllers_trajectories": "controllers_trajectories.png",
    "controllers_success": "controllers_success.png",
    "controllers_slip": "controllers_slip.png",
}


def render(settings: DemoSettings, out: Path, paper: PaperSimulation, experiment: Experiment,
           estimators: EstimatorComparison, controllers: ControllerComparison, *,
           seconds: Sequence[float], start: float) -> dict[str, bytes]:
    """Every output file (name -> content): the figures, ``summary.json`` and ``report.md``.

    ``seconds`` are the four parts' run times [s]; ``start`` is the ``time.perf_counter()`` of
    the run's start (the total reported includes rendering the figures).
    """
    trajectories = trajectory_figure(controllers.results)
    trajectories.suptitle(f"controllers on the same episodes (first {len(trajectories.axes)})")
    success = bar_figure(controllers.summaries, ("success_rate", "mean_time_to_goal"))
    slip = bar_figure(controllers.summaries, ("mean_slip", "mean_internal_force"))
    for fig in (success, slip):
        fig.suptitle(f"controllers over {settings.episodes} episodes")
    figures = {
        "paper_simulation": figs.paper_simulation_figure(paper),
        "experiment_layout": figs.experiment_layout_figure(experiment),
        "experiment_convergence": figs.experiment_convergence_figure(experiment),
        "experiment_odometry": figs.experiment_odometry_figure(experiment),
        "estimators": figs.estimators_figure(estimators),
        "controllers_trajectories": trajectories,
        "controllers_success": success,
        "controllers_slip": slip,
    }
    files = {FIGURES[key]: figs.png(fig) for key, fig in figures.items()}
    total = time.perf_counter() - start
    summary = summarize(settings, out, paper, experiment, estimators, controllers, seconds,
                        total)
    files[SUMMARY] = (json.dumps(summary, indent=1, allow_nan=False) + "\n").encode()
    files[REPORT] = markdown(settings, summary).encode()
    return files


def summarize(settings: DemoSettings, out: Path, paper: PaperSimulation, experiment: Experiment,
              estimators: EstimatorComparison, controllers: ControllerComparison,
              seconds: Sequence[float], total: float) -> dict:
    """Every number of the report, JSON-ready (SI units: m, rad, s; ``null`` for NaN)."""
    default = paper.results[DEFAULT_ESTIMATOR]
    deviation = np.abs(default.delta - paper.delta_true)
    rec = experiment.recording
    part3_times = [t for t in CHECK_TIMES if t <= settings.estimator_duration + 1e-9]
    return _clean({
        "command": settings.command(out),
        "settings": asdict(settings),
        "context": _context(experiment),
        "seconds": {"paper_simulation": seconds[0], "experiment": seconds[1],
                    "estimators": seconds[2], "controllers": seconds[3], "total": total},
        "paper_simulation": {
            "duration": paper.run.log.duration,
            "nominal": paper.nominal,
            "true_positions": paper.run.true_positions,
            "delta_true": list(paper.delta_true),
            "estimators": {name: {"delta": r.delta,
                                  "delta_std": r.position_std / np.abs(paper.nominal)}
                           for name, r in paper.results.items()},
            "crlb_std": paper.crlb_std,
            "tolerance_sigmas": TOLERANCE_SIGMAS,
            "default_estimator": DEFAULT_ESTIMATOR,
            "default_delta_deviation": deviation,
            "default_delta_tolerance": paper.tolerance,
            "default_within_tolerance": bool(np.all(deviation <= paper.tolerance)),
        },
        "experiment": {
            "duration": rec.log.duration,
            "nominal": rec.nominal,
            "true_positions": rec.true_positions,
            "max_slip": rec.max_slip,
            "excitation": next(iter(experiment.results.values())).excitation,
            "estimators": {name: {"positions": r.positions, "position_std": r.position_std,
                                  "error": np.linalg.norm(r.positions - rec.true_positions,
                                                          axis=1)}
                           for name, r in experiment.results.items()},
            "nominal_error": np.linalg.norm(rec.nominal - rec.true_positions, axis=1),
            "odometry_rmse": {
                "nominal": next(iter(experiment.results.values())).odometry_rmse_nominal,
                **{name: r.odometry_rmse_estimated for name, r in experiment.results.items()},
                "true": experiment.rmse_true,
            },
        },
        "estimators": {
            "n_casters": estimators.n_casters,
            "rms_error_at": {name: {f"{t:g}": _at(estimators.times[name],
                                                  estimators.rms_error[name], t)
                                    for t in part3_times}
                             for name in estimators.times},
            "crlb_rms_at": {f"{t:g}": _at(estimators.crlb_times, estimators.crlb_rms, t)
                            for t in part3_times},
            "final_rms": estimators.final_rms,
            "final_max": estimators.final_max,
            "final_rms_over_crlb": {name: v / float(estimators.crlb_rms[-1])
                                    for name, v in estimators.final_rms.items()},
            "seconds_per_log": estimators.seconds,
        },
        "controllers": {"episodes": settings.episodes, "seed": settings.episode_seed,
                        "agents": controllers.summaries},
    })


def markdown(settings: DemoSettings, s: dict) -> str:
    """The report text from the summary (every number shown is in ``summary.json``)."""
    p1, p2, p3, p4 = (s[k] for k in ("paper_simulation", "experiment", "estimators",
                                     "controllers"))
    c = s["context"]
    sensors, geometry, env = c["sensors"], c["geometry"], c["env"]
    lines = [
        "# active-caster demo",
        "",
        f"Generated by `{s['command']}` in {s['seconds']['total']:.0f} s "
        f"({'quick' if settings.quick else 'full'} run). Every run is seeded: the same command "
        "gives the same numbers. All numbers are also in `summary.json` (SI units).",
        "",
        f"Sensors everywhere: encoders at {sensors['encoder_rate']:g} Hz with "
        f"{sensors['counts_per_rev']} counts/rev, an external pose sensor at "
        f"{sensors['pose_rate']:g} Hz with {1e3 * sensors['pose_position_std']:g} mm and "
        f"{math.degrees(sensors['pose_heading_std']):g} deg of noise; casters r = "
        f"{1e3 * geometry['wheel_radius']:g} mm, l = {1e3 * geometry['link_length']:g} mm, "
        f"alpha = {math.degrees(geometry['link_angle']):g} deg.",
        "",
        *_part1(settings, p1, c),
        *_part2(settings, p2, c),
        *_part3(settings, p3, c),
        "## 4. Controllers on the same episodes",
        "",
        f"Every registered agent ({', '.join(f'`{n}`' for n in p4['agents'])}) on the same "
        f"{p4['episodes']} seeded episodes of `ActiveCaster-v0` (seed {p4['seed']}, default "
        f"config: the {_size(env['shape_size'])} {env['shape']} on {env['n_casters']} casters "
        f"misplaced by up to {1e3 * env['placement_error']:g} mm, goal "
        f"{env['goal_distance'][0]:g}-{env['goal_distance'][1]:g} m away and turned by up to "
        f"{math.degrees(max(map(abs, env['goal_turn']))):g} deg, success within "
        f"{1e3 * env['success_distance']:g} mm and {math.degrees(env['success_angle']):g} deg "
        "of it on the TRUE pose). "
        "The resolved-rate controller drives with the true positions, with the online estimate "
        "of the default estimator, or with the nominal positions; the shipped PPO policies "
        "(`ppo`: a correction learnt on top of resolved-rate control in twist actions, "
        "`ppo/residual-wheels` the same in wheel-rate actions, `ppo/twist` and `ppo/wheels` "
        "alone) "
        "read the same observation as the controller with the online estimate.",
        "",
        format_table(p4["agents"], markdown=True),
        "",
        *_estimate_note(p4["agents"]),
        f"![controller trajectories]({FIGURES['controllers_trajectories']})",
        "",
        f"![success and time to goal]({FIGURES['controllers_success']})",
        f"![slip and internal force]({FIGURES['controllers_slip']})",
        "",
        "## Reproduce",
        "",
        f"- this report: `{s['command']}`",
        f"- part 2 from files: `active-caster record --out rec --seed {settings.experiment_seed} "
        f"--scenario push-semicircle --duration {settings.experiment_duration:g} --n-casters "
        f"{settings.experiment_casters} --placement-error "
        f"{settings.experiment_placement_error:g}` then "
        "`active-caster calibrate rec/log.csv --geometry rec/geometry.toml --plot rec.png` "
        f"(the same log: it prints the `{DEFAULT_ESTIMATOR}` positions and odometry figures above)",
        f"- part 4: `active-caster compare --agents {','.join(p4['agents'])} --episodes "
        f"{p4['episodes']} --seed {p4['seed']}`",
        "- a larger part 3 (3-6 casters, NEES, cost per update): `active-caster bench estimators`",
        "",
        "Run time on this machine: " + ", ".join(
            f"part {i + 1} {s['seconds'][k]:.1f} s" for i, k in enumerate(
                ("paper_simulation", "experiment", "estimators", "controllers")))
        + f"; total {s['seconds']['total']:.1f} s (figures included).",
        "",
    ]
    return "\n".join(lines)


def _part1(settings: DemoSettings, p: dict, c: dict) -> list[str]:
    default = p["default_estimator"]
    truth = p["delta_true"]
    rows = ["| estimator | caster | delta_a | delta_b | std (delta_a, delta_b) |",
            "| --- | ---: | ---: | ---: | ---: |"]
    for name, est in p["estimators"].items():
        casters = [0] if name == "paper" else range(len(est["delta"]))
        for i in casters:
            label = "all (one shared pair)" if name == "paper" else str(i)
            d, sd = est["delta"][i], est["delta_std"][i]
            rows.append(f"| {name} | {label} | {d[0]:.4f} | {d[1]:.4f} | "
                        f"({sd[0]:.4f}, {sd[1]:.4f}) |")
    worst = np.max(np.array(p["default_delta_deviation"]) / np.array(p["default_delta_tolerance"]))
    nominal = ", ".join(f"({a:g}, {b:g})" for a, b in p["nominal"])
    crlb = 1e3 * np.array(p["crlb_std"])
    tolerance = np.array(p["default_delta_tolerance"])
    return [
        "## 1. The paper's simulation (its Figs. 2-3)",
        "",
        f"The object is driven along the paper's trajectory (forward with a sideways drift and an "
        f"S-shaped turn, {p['duration']:g} s, kinematic model, seed {settings.paper_seed}). "
        f"Nominal caster positions (a*, b*) = {nominal} m; the true ones are "
        f"(delta_a a*, delta_b b*) with (delta_a, delta_b) = ({truth[0]:g}, {truth[1]:g}). The "
        "layout is off-centre on purpose: a common scale of a layout symmetric about the "
        "reference point does not change the least-squares twist of eq. (1), so the paper's "
        "filter could not see it. The paper's filter estimates one shared (delta_a, delta_b) "
        f"(eq. (7)) with its fictitious parameter noise S ({1e3 * c['paper_drift']:g} "
        "mm/sqrt(s)); the default estimator "
        f"(`{default}`) estimates every position, shown as its per-caster ratio a_i / a_i*.",
        "",
        *rows,
        "",
        f"Cramer-Rao standard deviation per coordinate: {_fmt_pairs(crlb, '{:.3f}')} mm. "
        f"Tolerance on `{default}`'s delta: {p['tolerance_sigmas']:g} of those over |a_i*| "
        f"(resp. |b_i*|), i.e. {_fmt_pairs(tolerance, '{:.4f}')}; largest deviation "
        f"{worst:.2f} of its tolerance: "
        f"**{'within' if p['default_within_tolerance'] else 'NOT within'} tolerance**.",
        "",
        f"![the paper's simulation]({FIGURES['paper_simulation']})",
        "",
    ]


def _part2(settings: DemoSettings, p: dict, c: dict) -> list[str]:
    names = list(p["estimators"])
    head = "| caster | nominal [m] | true [m] | " + " | ".join(
        f"{n} [m] (+-std [mm]) | {n} error [mm]" for n in names) + " | nominal error [mm] |"
    rows = [head, "| ---: | ---: | ---: | " + " | ".join(["---: | ---:"] * len(names))
            + " | ---: |"]
    for i, (nom, true) in enumerate(zip(p["nominal"], p["true_positions"], strict=True)):
        cells = [str(i), _pair(nom), _pair(true)]
        for n in names:
            est = p["estimators"][n]
            std = 1e3 * np.array(est["position_std"][i])
            cells += [f"{_pair(est['positions'][i])} (+-{std[0]:.2f}, {std[1]:.2f})",
                      f"{1e3 * est['error'][i]:.2f}"]
        cells.append(f"{1e3 * p['nominal_error'][i]:.1f}")
        rows.append("| " + " | ".join(cells) + " |")
    rmse = p["odometry_rmse"]
    odometry = ["| odometry with | RMS distance to the sensor [mm] | / nominal |",
                "| --- | ---: | ---: |"]
    for key, value in rmse.items():
        label = {"nominal": "nominal positions (Fig. 10)",
                 "true": "true positions (the model's floor in this world)"}.get(
                     key, f"{key} positions (Fig. 11)")
        odometry.append(f"| {label} | {1e3 * value:.1f} | {value / rmse['nominal']:.3f} |")
    return [
        "## 2. The paper's experiment, in the simulated world (its Figs. 7-11)",
        "",
        f"The pymunk world (the physics, not the kinematic model) with passive, free-rolling "
        f"casters under the {_size(c['object_size'])} rectangle ({c['object_mass']:g} kg, "
        f"{settings.experiment_casters} casters, each misplaced by up to "
        f"{1e3 * settings.experiment_placement_error:g} mm), pushed by a scripted operator along "
        f"a semicircle for {p['duration']:g} s "
        f"(`active-caster record`, seed {settings.experiment_seed}); "
        f"{p['excitation']:.2f} rad of turning, largest wheel slip {1e3 * p['max_slip']:.2f} "
        "mm/s. The pose comes from the external sensor only; the estimators never see the "
        "truth. Both run with their defaults (the paper's filter on the positions directly: "
        "the misplacement is no common scale here).",
        "",
        *rows,
        "",
        *odometry,
        "",
        f"![caster positions]({FIGURES['experiment_layout']})",
        "",
        f"![position error over time]({FIGURES['experiment_convergence']})",
        "",
        f"![odometry]({FIGURES['experiment_odometry']})",
        "",
    ]


def _part3(settings: DemoSettings, p: dict, c: dict) -> list[str]:
    times = list(p["crlb_rms_at"])
    head = ("| estimator | " + " | ".join(f"t = {t} s [mm]" for t in times)
            + " | final max [mm] | final RMS / bound | seconds per log |")
    rows = [head, "| --- |" + " ---: |" * (len(times) + 3)]
    for name, at in p["rms_error_at"].items():
        cells = [name] + [_mm(at[t]) for t in times] + [
            f"{1e3 * p['final_max'][name]:.2f}", f"{p['final_rms_over_crlb'][name]:.2f}",
            f"{p['seconds_per_log'][name]:.2f}"]
        rows.append("| " + " | ".join(cells) + " |")
    rows.append("| Cramer-Rao bound | " + " | ".join(_mm(p["crlb_rms_at"][t]) for t in times)
                + " | | 1 | |")
    seeds = settings.estimator_seeds
    single = len(seeds) == 1
    return [
        "## 3. Estimators side by side on the same data",
        "",
        f"{len(seeds)} kinematic log{'' if single else 's'} of {settings.estimator_duration:g} s "
        f"(seed{'' if single else 's'} {', '.join(map(str, seeds))}): the "
        f"{_size(c['object_size'])} rectangle on {p['n_casters']} casters misplaced by up to "
        f"{1e3 * settings.estimator_placement_error:g} mm, pushed with random turns. The "
        "model holds exactly there, so the Cramer-Rao bound applies. Error: the RMS over logs "
        "and casters of |estimate - true| (a distance per caster); bound: "
        "sqrt(mean trace(CRLB) / N), the same RMS of the per-caster bound sqrt(trace of its 2x2 "
        f"block), with the estimators' prior ({1e3 * c['position_prior_std']:g} mm per "
        "coordinate) included. `batch` is offline "
        "and solves the log so far at doubling times."
        + (" With a single log the error is one draw, which may fall below the bound (a bound on "
           "the mean square)." if single else ""),
        "",
        *rows,
        "",
        f"![estimators against the bound]({FIGURES['estimators']})",
        "",
    ]


def _context(experiment: Experiment) -> dict:
    """The library defaults the report describes: sensors, casters, priors, object, env."""
    env = EnvConfig()
    return {
        "sensors": asdict(SensorSpec()),
        "geometry": asdict(experiment.recording.geometry),
        "position_prior_std": NoiseModel().position_prior_std,
        "paper_drift": PAPER_DRIFT,
        "object_mass": defaults.OBJECT_MASS,
        "object_size": defaults.OBJECT_SIZE,
        "env": {key: getattr(env, key) for key in (
            "shape", "shape_size", "n_casters", "placement_error", "goal_distance", "goal_turn",
            "success_distance", "success_angle")},
    }


def _estimate_note(agents: dict) -> list[str]:
    """A sentence setting the online estimate's final error against the placement error."""
    if not {"resolved-rate/estimated", "resolved-rate/nominal"} <= set(agents):
        return []
    estimated = agents["resolved-rate/estimated"]["final_estimator_error"]
    nominal = agents["resolved-rate/nominal"]["final_estimator_error"]
    return ["The estimator error of `resolved-rate/nominal` is the placement error itself "
            f"(it drives with the nominal layout): {1e3 * nominal:.1f} mm on average, the largest "
            "caster per episode; the online estimate that `resolved-rate/estimated` drives with "
            f"ends {1e3 * estimated:.1f} mm from the truth on the same episodes.", ""]


def _at(times: FloatArray, values: FloatArray, t: float) -> float:
    """The value at the snapshot nearest ``t`` (NaN when none is within 1 s)."""
    k = int(np.argmin(np.abs(times - t)))
    return float(values[k]) if abs(times[k] - t) <= 1.0 else math.nan


def _clean(value: object) -> object:
    """Arrays to lists, numpy scalars to floats, NaN and inf to ``None``, recursively."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_clean(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def _size(size: Sequence[float]) -> str:
    return f"{size[0]:g} m x {size[1]:g} m"


def _mm(value: float | None) -> str:
    return "-" if value is None else f"{1e3 * value:.2f}"


def _pair(point: Sequence[float]) -> str:
    return f"({point[0]:.4f}, {point[1]:.4f})"


def _fmt_pairs(values: FloatArray, fmt: str) -> str:
    return ", ".join("(" + ", ".join(fmt.format(v) for v in row) + ")" for row in values)
