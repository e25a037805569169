"""``active-caster bench estimators``: accuracy against the Cramer-Rao bound, consistency (NEES)
and cost of every estimator, and the project's headline estimation targets.

Each run is a kinematic log (:func:`estimation.simulate.simulate_log`, "push-turning" unless
``--trajectory`` says otherwise, the default sensors) of an object with N casters at the default
layout of the default rectangle, misplaced by up to :data:`PLACEMENT_ERROR`. Every registered
estimator (:func:`estimation.estimator_names`) replays the same log through
:func:`estimation.calibrate.calibrate`. Reported per estimator: largest and RMS caster position
error at the times of :data:`train.experiments.CHECK_TIMES` (batch: at the end only), final error
over ``sqrt(CRLB)`` per coordinate (RMS), the pooled NEES of the final positions per degree of
freedom with its chi-square interval, and the cost per predict + update for N = 4 (batch: seconds
per solve of the whole log). The CRLB is that of the interval measurement model
(:mod:`estimation.crlb`), also given with the intervals treated as independent (what a filter
fusing one interval at a time assumes).

Odometry (the paper's Figs. 10 and 11, calibrate's ``odometry_rmse``: dead reckoning placed by the
rigid motion that best fits the whole sensor track, RMS distance to the pose samples) per run, with
the nominal, the true and each estimator's positions, beside the sensor's noise floor (what a
perfect dead reckoning would still show against this sensor,
:func:`estimation.calibrate.noise_floor`), and pooled over the runs (RMS of the runs' RMSEs).

Targets (PASS / FAIL):

* the default estimator's largest final error <= 3 mm;
* the default at least 10x more accurate (final RMS error) than paper;
* the default costs at most 50 us per predict + update for N = 4 (on an idle machine);
* the paper's own case (true = (0.3 a*, 0.4 b*), trajectory "paper", paper filter with the
  "delta" parameterisation and the paper's fictitious noise S, layout
  :data:`train.experiments.PAPER_NOMINAL`): delta within 0.01 of (0.3, 0.4) on every seed;
* odometry RMSE with the default's positions <= 25 % of that with the nominal positions, pooled
  over the runs;
* in every run, the odometry RMSE with the default's positions at most :data:`FLOOR_TARGET` times
  the sensor's noise floor, and at most the nominal positions' (a correct calibration never
  looks worse than none).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence

import numpy as np

from caster_env.shapes import default_nominal, named_shape
from estimation import defaults
from estimation.calibrate import calibrate, odometry_rmse
from estimation.consistency import average_interval, nees
from estimation.crlb import crlb_for_run
from estimation.factory import DEFAULT_ESTIMATOR, estimator_names, make_estimator
from estimation.kinematics import CasterGeometry
from estimation.simulate import SimulatedRun, displaced_positions, simulate_log
from train.bench.common import check_lines
from train.experiments import CHECK_TIMES, DELTA_TRUE, paper_case_run, paper_filter

PLACEMENT_ERROR = 0.07  # [m]
MAX_ERROR_TARGET = 0.003  # [m], the default estimator
ADVANTAGE_TARGET = 10.0  # the default's RMS error is this many times smaller than paper's
DELTA_TOLERANCE = 0.01
ODOMETRY_TARGET = 0.25  # odometry RMSE with estimated / with nominal positions, pooled
FLOOR_TARGET = 1.2  # odometry RMSE with estimated positions / the sensor's noise floor, every run
COST_TARGET = 50.0  # [us] per predict + update of the default estimator, N = 4
TIMING_REPEATS = 3
DEFAULT_SEEDS = (0, 1, 2, 3, 4, 5)  # six noise draws
DEFAULT_CASTERS = (3, 4, 5, 6)
DEFAULT_TRAJECTORY = "push-turning"
BENCH_TRAJECTORIES = ("push-turning", "swerving", "semicircle", "paper")
"""Profiles of :func:`estimation.simulate.twist_profile` the logs may follow ("translation"
cannot identify the positions: its CRLB is infinite)."""


def run_estimator_bench(
    seeds: Sequence[int] = DEFAULT_SEEDS,
    n_casters: Sequence[int] = DEFAULT_CASTERS,
    duration: float = defaults.LOG_DURATION,
    quick: bool = False,
    trajectory: str = DEFAULT_TRAJECTORY,
) -> dict:
    """Run the estimator benchmark.

    Args:
        seeds: log seeds; every (N, seed) pair is one log.
        n_casters: caster counts to try.
        duration: length of each log [s].
        quick: only the first seed and N = 4 (or the first N given), one timing repeat.
        trajectory: twist profile of the logs, one of :data:`BENCH_TRAJECTORIES`.

    Returns:
        A JSON-ready dict: ``config``, ``command``, ``estimators`` (per name), ``crlb_std_mm``
        and ``crlb_independent_std_mm`` (min, median, max over the coordinates of all runs),
        ``paper_case``, ``odometry`` (see :func:`_odometry_summary`), ``runs`` (per log: CRLB,
        odometry RMSEs and each estimator's largest final error) and ``checks`` (list of
        ``name``, ``target``, ``value``, ``passed``).
    """
    seeds, n_casters = _check_config(seeds, n_casters, duration)
    if trajectory not in BENCH_TRAJECTORIES:
        raise ValueError(f"trajectory must be one of {', '.join(BENCH_TRAJECTORIES)}, "
                         f"got {trajectory!r}")
    if quick:
        seeds, n_casters = seeds[:1], ([4] if 4 in n_casters else n_casters[:1])
    runs = [(n, seed) for n in n_casters for seed in seeds]
    records = {name: _Record() for name in estimator_names()}
    bound_std, independent_std, per_run = [], [], []
    for n, seed in runs:
        run, nominal = _bench_run(n, seed, duration, trajectory)
        bound, independent = _crlb(run)
        bound_std.append(np.sqrt(np.diag(bound)))
        independent_std.append(np.sqrt(np.diag(independent)))
        row = {"n_casters": n, "seed": seed, "crlb_std_max_mm": 1e3 * float(bound_std[-1].max()),
               "crlb_independent_std_max_mm": 1e3 * float(independent_std[-1].max()),
               "odometry_rmse_mm": {"nominal": 1e3 * _odometry(run, nominal),
                                    "true": 1e3 * _odometry(run, run.true_positions)}}
        for name, record in records.items():
            record.add(name, run, nominal, bound, duration)
            if record.available:
                row[f"{name}_final_max_mm"] = 1e3 * float(record.final[-1].max())
                row["odometry_rmse_mm"][name] = 1e3 * record.odometry[-1]
                row.setdefault("odometry_floor_mm", 1e3 * record.floor[-1])
        per_run.append(row)
    estimators = {name: record.summary() for name, record in records.items()}
    repeats = 1 if quick else TIMING_REPEATS
    for name, cost in _timing(list(estimator_names()), duration, repeats).items():
        estimators[name].update(cost)
    paper_case = _paper_case(seeds, duration)
    odometry = _odometry_summary(per_run, [n for n, e in estimators.items() if e["available"]])
    summary = {
        "config": {"seeds": seeds, "n_casters": n_casters, "duration": duration, "quick": quick,
                   "trajectory": trajectory},
        "command": _command(seeds, n_casters, duration, quick, trajectory),
        "estimators": estimators,
        "crlb_std_mm": _spread(bound_std),
        "crlb_independent_std_mm": _spread(independent_std),
        "paper_case": paper_case,
        "odometry": odometry,
        "runs": per_run,
        "load_average": list(os.getloadavg()),  # the timings' conditions
        "cores": os.cpu_count(),
    }
    summary["checks"] = _checks(estimators, paper_case, odometry)
    return summary


def _spread(std: list[np.ndarray]) -> dict:
    mm = 1e3 * np.concatenate(std)
    return {"min": float(mm.min()), "median": float(np.median(mm)), "max": float(mm.max())}


def _odometry_summary(per_run: list[dict], names: list[str]) -> dict:
    """Odometry ratios per run and pooled, ``name = "true"`` being the positions' floor:
    ``ratio[name]`` (RMSE with that estimator's positions over the RMSE with the nominal ones),
    ``pooled[name]`` (RMS over the runs of the numerator over that of the denominator) and
    ``floor_ratio[name]`` (the RMSE over the sensor's noise floor)."""
    out: dict = {"ratio": {}, "pooled": {}, "floor_ratio": {}}
    nominal = np.array([row["odometry_rmse_mm"]["nominal"] for row in per_run])
    floor = np.array([row["odometry_floor_mm"] for row in per_run])
    for name in ["true", *names]:
        value = np.array([row["odometry_rmse_mm"][name] for row in per_run])
        out["ratio"][name] = (value / nominal).tolist()
        out["pooled"][name] = _rms(value) / _rms(nominal)
        out["floor_ratio"][name] = (value / floor).tolist()
    return out


class _Record:
    """Errors of one estimator over the runs."""

    def __init__(self) -> None:
        self.available = True
        self.at_time: dict[float, list[np.ndarray]] = {}
        self.final: list[np.ndarray] = []
        self.z2: list[np.ndarray] = []
        self.nees: list[float] = []
        self.dof = 0
        self.odometry: list[float] = []  # [m] calibrate's odometry RMSE, estimated positions
        self.floor: list[float] = []  # [m] the sensor's noise floor calibrate reports

    def add(self, name: str, run: SimulatedRun, nominal: np.ndarray, bound: np.ndarray,
            duration: float) -> None:
        """Replay ``run`` through a fresh ``name`` estimator and record its errors."""
        if not self.available:
            return
        try:
            est = make_estimator(name, CasterGeometry(), nominal)
        except ImportError:  # not written yet: reported as unavailable
            self.available = False
            return
        # Online estimators: snapshots every 5 s; offline (batch): the final solve only.
        result = calibrate(run.log, CasterGeometry(), nominal, estimator=est,
                           history_every=5.0 if est.online else duration)
        true = run.true_positions
        for t_check in CHECK_TIMES:
            if t_check > duration + 1e-9 or (not est.online and t_check < duration - 1e-9):
                continue
            k = int(np.argmin(np.abs(result.history.t - t_check)))
            if abs(result.history.t[k] - t_check) < 0.5:
                dist = np.linalg.norm(result.history.positions[k] - true, axis=1)
                self.at_time.setdefault(t_check, []).append(dist)
        error = (result.positions - true).ravel()
        self.final.append(np.linalg.norm(result.positions - true, axis=1))
        self.z2.append(error**2 / np.diag(bound))
        self.nees.append(float(nees(error, est.position_covariance)))
        self.dof += error.size
        self.odometry.append(result.odometry_rmse_estimated)
        self.floor.append(result.odometry_floor)

    def summary(self) -> dict:
        if not self.available:
            return {"available": False}
        final = np.concatenate(self.final)
        # Sum of NEES over runs ~ chi2(sum of dof): its average per dof against that interval.
        low, high = average_interval(1, self.dof, 0.95)
        return {
            "available": True,
            "error_vs_time_mm": {
                f"{t:g}": {"max": 1e3 * float(np.concatenate(d).max()),
                           "rms": 1e3 * _rms(np.concatenate(d))}
                for t, d in sorted(self.at_time.items())
            },
            "final_max_mm": 1e3 * float(final.max()),
            "final_rms_mm": 1e3 * _rms(final),
            "crlb_ratio_rms": float(np.sqrt(np.mean(np.concatenate(self.z2)))),
            "nees_per_dof": float(np.sum(self.nees) / self.dof),
            "nees_interval": [low, high],
        }


def _bench_run(n: int, seed: int, duration: float,
               trajectory: str = DEFAULT_TRAJECTORY) -> tuple[SimulatedRun, np.ndarray]:
    nominal = default_nominal(named_shape("rectangle"), n)
    true = displaced_positions(nominal, PLACEMENT_ERROR, np.random.default_rng([seed, n]))
    run = simulate_log(CasterGeometry(), true, duration=duration, trajectory=trajectory,
                       seed=1000 * n + seed)
    return run, nominal


def _odometry(run: SimulatedRun, positions: np.ndarray) -> float:
    """calibrate's odometry RMSE [m] of the run's log with ``positions`` (start fitted)."""
    return odometry_rmse(run.log, CasterGeometry(), positions)


def _crlb(run: SimulatedRun) -> tuple[np.ndarray, np.ndarray]:
    """The run's CRLB, and the same with the intervals treated as independent."""
    return (crlb_for_run(run, CasterGeometry()),
            crlb_for_run(run, CasterGeometry(), shared_readings=False))


def _timing(names: list[str], duration: float, repeats: int) -> dict[str, dict]:
    """Cost on one N = 4 log (generated beforehand): microseconds per predict + update for the
    online estimators, seconds per whole-log solve for an offline one (best of ``repeats``)."""
    run, nominal = _bench_run(4, 0, duration)
    log = run.log
    dts = np.concatenate([[log.t[1] - log.t[0]], np.diff(log.t)]).tolist()
    poses = [p if ok else None for p, ok in zip(log.pose, log.has_pose, strict=True)]
    costs: dict[str, dict] = {}
    for name in names:
        try:
            make_estimator(name, CasterGeometry(), nominal)
        except ImportError:
            continue
        best = math.inf
        for _ in range(repeats):
            est = make_estimator(name, CasterGeometry(), nominal)
            start = time.perf_counter()
            for encoders, dt, pose in zip(log.encoders, dts, poses, strict=True):
                est.predict(encoders, dt)
                est.update(pose)
            _ = est.positions  # an offline estimator solves here
            best = min(best, time.perf_counter() - start)
        costs[name] = {"us_per_step": 1e6 * best / log.t.size} if est.online else {
            "solve_s": best}
    return costs


def _paper_case(seeds: Sequence[int], duration: float) -> dict:
    """The paper's simulation: true positions (0.3 a*, 0.4 b*), its trajectory, its filter."""
    if "paper" not in estimator_names():
        return {"available": False}
    deltas, odometry = [], []
    for seed in seeds:
        run = paper_case_run(duration, seed)
        est = paper_filter()
        result = calibrate(run.log, CasterGeometry(), est.nominal, estimator=est,
                           history_every=duration)
        deltas.append(result.delta.tolist())
        odometry.append(result.odometry_rmse_estimated / result.odometry_rmse_nominal)
    deviation = np.abs(np.array(deltas) - DELTA_TRUE).max(axis=(1, 2))
    return {"available": True, "delta": deltas, "odometry_ratio": odometry,
            "max_deviation": float(deviation.max()),
            "converged": int(np.sum(deviation <= DELTA_TOLERANCE)), "runs": len(deltas)}


def _checks(estimators: dict, paper_case: dict, odometry: dict) -> list[dict]:
    label = DEFAULT_ESTIMATOR
    default, paper = estimators.get(label, {}), estimators.get("paper", {})
    checks = []

    def add(name: str, target: str, value: float | None, passed: bool) -> None:
        checks.append({"name": name, "target": target, "value": value, "passed": bool(passed)})

    if default.get("available"):
        value = default["final_max_mm"]
        add(f"{label} largest final error", f"<= {1e3 * MAX_ERROR_TARGET:g} mm", value,
            value <= 1e3 * MAX_ERROR_TARGET)
        value = odometry["pooled"][label]
        add(f"odometry RMSE estimated / nominal, {label}, pooled over "
            f"{len(odometry['ratio']['true'])} runs (with the true positions "
            f"{odometry['pooled']['true']:.3g})", f"<= {ODOMETRY_TARGET:g}", value,
            value <= ODOMETRY_TARGET)
        over_floor = odometry["floor_ratio"][label]
        worst = int(np.argmax(over_floor))
        add(f"odometry RMSE estimated / the sensor's noise floor, {label}, worst run (with the "
            f"true positions there {odometry['floor_ratio']['true'][worst]:.3g})",
            f"<= {FLOOR_TARGET:g}", over_floor[worst], over_floor[worst] <= FLOOR_TARGET)
        over_nominal = odometry["ratio"][label]
        worst = int(np.argmax(over_nominal))
        add(f"odometry RMSE estimated / nominal, {label}, worst run (with the true positions "
            f"there {odometry['ratio']['true'][worst]:.3g})", "<= 1", over_nominal[worst],
            over_nominal[worst] <= 1.0)
        if "us_per_step" in default:
            value = default["us_per_step"]
            add(f"{label} cost per predict + update, N = 4", f"<= {COST_TARGET:g} us", value,
                value <= COST_TARGET)
    else:
        add(f"{label} estimator", "available", None, False)
    if default.get("available") and paper.get("available"):
        value = paper["final_rms_mm"] / max(default["final_rms_mm"], 1e-12)
        add(f"paper / {label} final RMS error", f">= {ADVANTAGE_TARGET:g}", value,
            value >= ADVANTAGE_TARGET)
    if paper_case.get("available"):
        value = paper_case["max_deviation"]
        add(f"paper case: |delta - (0.3, 0.4)|, worst of {paper_case['runs']} seeds "
            f"({paper_case['converged']} within)", f"<= {DELTA_TOLERANCE:g}", value,
            value <= DELTA_TOLERANCE)
    else:
        add("paper estimator (delta parameterisation)", "available", None, False)
    return checks


def format_report(summary: dict) -> str:
    """The benchmark as an aligned text table, the checks with PASS / FAIL, and the command."""
    times = [f"{t:g}" for t in CHECK_TIMES if t <= summary["config"]["duration"] + 1e-9]
    head = ["estimator"] + [f"t={t}s max/rms [mm]" for t in times] + [
        "err/sqrt(CRLB)", "NEES/dof", "cost"]
    rows = [head]
    for name, est in summary["estimators"].items():
        if not est.get("available"):
            rows.append([name, "not available"] + [""] * (len(head) - 2))
            continue
        cells = [name]
        for t in times:
            e = est["error_vs_time_mm"].get(t)
            cells.append("-" if e is None else f"{e['max']:.2f} / {e['rms']:.2f}")
        low, high = est["nees_interval"]
        if "us_per_step" in est:
            cost = f"{est['us_per_step']:.0f} us/step"
        else:
            cost = f"{est['solve_s']:.2f} s/solve" if "solve_s" in est else "-"
        cells += [f"{est['crlb_ratio_rms']:.2f}",
                  f"{est['nees_per_dof']:.2f} [{low:.2f}, {high:.2f}]", cost]
        rows.append(cells)
    widths = [max(len(r[j]) for r in rows) for j in range(len(head))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    config = summary["config"]
    bound, independent = summary["crlb_std_mm"], summary["crlb_independent_std_mm"]
    lines = [
        f"estimator benchmark: {len(config['n_casters']) * len(config['seeds'])} "
        f"{config['trajectory']} logs "
        f"of {config['duration']:g} s (N = {', '.join(map(str, config['n_casters']))}; seeds "
        f"{', '.join(map(str, config['seeds']))}); placement error up to "
        f"{1e3 * PLACEMENT_ERROR:g} mm",
        f"sqrt(CRLB) per coordinate: {bound['min']:.2f} .. {bound['max']:.2f} mm "
        f"(median {bound['median']:.2f}); intervals taken as independent: "
        f"{independent['min']:.2f} .. {independent['max']:.2f} mm (median "
        f"{independent['median']:.2f})",
        "",
        *lines,
        "",
        "NEES/dof: pooled NEES of the final positions per degree of freedom, [95 % interval]; "
        "cost for N = 4",
        "",
        *_odometry_lines(summary),
        "",
    ]
    lines += [*check_lines(summary["checks"]), "", f"reproduce: {summary['command']}"]
    return "\n".join(lines)


def _odometry_lines(summary: dict) -> list[str]:
    """Per-run odometry RMSEs, the sensor's floor and the ratios, and the pooled ratios."""
    names = ["nominal", "true"] + [n for n, e in summary["estimators"].items() if e["available"]]
    odometry = summary["odometry"]
    ratio = [name for name in (DEFAULT_ESTIMATOR, "true") if name in odometry["ratio"]]
    rows = [["N", "seed"] + names + ["floor"] + [f"{name}/nominal" for name in ratio]
            + [f"{name}/floor" for name in ratio]]
    for j, run in enumerate(summary["runs"]):
        rows.append([str(run["n_casters"]), str(run["seed"])]
                    + [f"{run['odometry_rmse_mm'][name]:.1f}" for name in names]
                    + [f"{run['odometry_floor_mm']:.1f}"]
                    + [f"{odometry['ratio'][name][j]:.3f}" for name in ratio]
                    + [f"{odometry['floor_ratio'][name][j]:.3f}" for name in ratio])
    widths = [max(len(r[j]) for r in rows) for j in range(len(rows[0]))]
    table = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    pooled = ", ".join(f"{name} {value:.3g}" for name, value in odometry["pooled"].items())
    lines = [
        "odometry RMSE against the pose sensor [mm], start fitted to the sensor track, beside "
        "the sensor's noise floor (calibrate's odometry_rmse, Figs. 10 / 11):",
        *table,
        f"pooled over the runs, estimated / nominal: {pooled}",
    ]
    if summary["paper_case"]["available"]:
        lines.append("the paper's case (delta = (0.3, 0.4), paper filter), estimated / nominal "
                     "per seed: " + ", ".join(f"{r:.3g}" for r in summary["paper_case"][
                         "odometry_ratio"]))
    return lines


def _check_config(seeds: Sequence[int], n_casters: Sequence[int],
                  duration: float) -> tuple[list[int], list[int]]:
    seeds, n_casters = [int(s) for s in seeds], [int(n) for n in n_casters]
    if not seeds:
        raise ValueError("seeds must not be empty")
    if not n_casters or min(n_casters) < 1:
        raise ValueError(f"n_casters must be a non-empty list of counts >= 1, got {n_casters}")
    if not (math.isfinite(duration) and duration >= 5.0):
        raise ValueError(f"duration must be at least 5 s, got {duration!r}")
    return seeds, n_casters


def _command(seeds: list[int], n_casters: list[int], duration: float, quick: bool,
             trajectory: str = DEFAULT_TRAJECTORY) -> str:
    command = (f"active-caster bench estimators --seeds {' '.join(map(str, seeds))} --casters "
               f"{' '.join(map(str, n_casters))} --duration {duration:g}")
    if trajectory != DEFAULT_TRAJECTORY:
        command += f" --trajectory {trajectory}"
    return command + (" --quick" if quick else "")


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(values))))

