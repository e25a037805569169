"""``active-caster bench faults``: every estimator under encoder faults, against its clean error.

Each seed makes a kinematic log (:func:`estimation.simulate.simulate_log`, push-turning, 100 Hz
encoders with 4096 counts/rev, pose sensor 10 Hz / 5 mm / 0.3 deg) of N casters at the default
layout of the 1.2 m x 0.8 m rectangle, misplaced by up to 7 cm, and writes into it each fault of
:data:`estimation.faults.FAULTS` (:func:`estimation.faults.inject_fault`) on one caster
(``seed % N``) from ``t = 8 + 2 (seed % 5)`` s:

* ``step``: a wheel reading jumps by 100 rad and stays there;
* ``spike``: one wheel reading is 100 rad off;
* ``slip``: a wheel reads half its rolling for 3 s (a skid);
* ``frozen``: a wheel reading holds for 3 s;
* ``missing-rows``: 1 s of rows is missing.

Every registered estimator (:func:`estimation.estimator_names`) calibrates the clean and every
faulty log
(:func:`estimation.calibrate.calibrate`). Reported per fault and estimator: the largest caster
error over the clean log's (worst seed), the pooled NEES of the final positions per degree of
freedom, or the runs it refused with the message.

Target (PASS / FAIL) per fault and estimator: on every seed the error stays within
:data:`RATIO_TARGET` times the clean error with a pooled NEES/dof at most :data:`NEES_TARGET`, or
the log is refused (exit status 2 on the command line) with a message naming the faulty caster and
the time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from caster_env.shapes import default_nominal, named_shape
from estimation import defaults
from estimation.calibrate import calibrate
from estimation.consistency import nees
from estimation.factory import estimator_names, make_estimator
from estimation.faults import FAULTS, inject_fault
from estimation.kinematics import CasterGeometry
from estimation.simulate import displaced_positions, simulate_log
from train.bench.common import check_lines

DEFAULT_SEEDS = (0, 1, 2, 3, 4, 5)
DEFAULT_CASTERS = 4
PLACEMENT_ERROR = 0.07  # [m]
RATIO_TARGET = 3.0  # largest error under a fault / on the clean log
NEES_TARGET = 3.0  # pooled NEES per degree of freedom under a fault
FAULT_SETTINGS = {
    "step": {"size": 100.0},
    "spike": {"size": 100.0},
    "slip": {"duration": 3.0, "slip": 0.5},
    "frozen": {"duration": 3.0},
    "missing-rows": {"duration": 1.0},
}
"""How each fault is written (:func:`estimation.faults.inject_fault` options)."""


def fault_start(seed: int) -> float:
    """When the fault of a seed begins [s]."""
    return 8.0 + 2.0 * (seed % 5)


def run_fault_bench(
    seeds: Sequence[int] = DEFAULT_SEEDS,
    n_casters: int = DEFAULT_CASTERS,
    duration: float = 30.0,
    quick: bool = False,
) -> dict:
    """Run the fault benchmark.

    Args:
        seeds: log seeds.
        n_casters: caster count.
        duration: length of each log [s], at least 20 (the faults fall within 8-19 s).
        quick: only the first seed.

    Returns:
        A JSON-ready dict: ``config``, ``command``, ``clean`` (per estimator: largest error per
        seed [mm], NEES/dof), ``faults`` (per fault, per estimator: ``ratio`` per seed (``None``
        where refused), ``worst_ratio``, ``nees_per_dof``, ``refused`` (seed, message),
        ``passed``) and ``checks``.
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds must not be empty")
    if not 1 <= n_casters <= defaults.MAX_CASTERS:
        raise ValueError(f"n_casters must lie in 1..8, got {n_casters!r}")
    if not (math.isfinite(duration) and duration >= 20.0):
        raise ValueError(f"duration must be at least 20 s, got {duration!r}")
    if quick:
        seeds = seeds[:1]
    names = list(estimator_names())
    clean: dict = {name: {"error_mm": [], "nees": [], "dof": 0} for name in names}
    faults: dict = {kind: {name: {"ratio": [], "nees": [], "dof": 0, "refused": []}
                           for name in names} for kind in FAULTS}
    for seed in seeds:
        run, nominal = _log(n_casters, seed, duration)
        caster, start = seed % n_casters, fault_start(seed)
        for name in names:
            error, value = _calibrate(name, run.log, nominal, run.true_positions)
            clean[name]["error_mm"].append(1e3 * error)
            clean[name]["nees"].append(value)
            clean[name]["dof"] += nominal.size
        for kind in FAULTS:
            log = inject_fault(run.log, kind, caster=caster, start=start,
                               **FAULT_SETTINGS[kind])
            for name in names:
                cell = faults[kind][name]
                try:
                    error, value = _calibrate(name, log, nominal, run.true_positions)
                except ValueError as exc:
                    cell["ratio"].append(None)
                    cell["refused"].append({"seed": seed, "message": str(exc),
                                            "names_the_fault": _names_the_fault(
                                                str(exc), kind, caster, start)})
                    continue
                cell["ratio"].append(1e3 * error / clean[name]["error_mm"][-1])
                cell["nees"].append(value)
                cell["dof"] += nominal.size
    summary = {
        "config": {"seeds": seeds, "n_casters": n_casters, "duration": duration, "quick": quick,
                   "faults": {kind: {"caster": "seed % N", "start": "8 + 2 (seed % 5) s",
                                     **FAULT_SETTINGS[kind]} for kind in FAULTS}},
        "command": _command(seeds, n_casters, duration, quick),
        "clean": {name: {"error_mm": c["error_mm"], "nees_per_dof": _nees(c)}
                  for name, c in clean.items()},
        "faults": {kind: {name: _judge(cell) for name, cell in row.items()}
                   for kind, row in faults.items()},
    }
    summary["checks"] = [
        {"name": f"{kind}, {name}", "target": f"error <= {RATIO_TARGET:g}x clean and NEES/dof "
         f"<= {NEES_TARGET:g}, or refused naming the caster and the time",
         "value": cell["worst_ratio"], "passed": cell["passed"]}
        for kind, row in summary["faults"].items() for name, cell in row.items()]
    return summary


def _log(n: int, seed: int, duration: float):
    nominal = default_nominal(named_shape("rectangle"), n)
    true = displaced_positions(nominal, PLACEMENT_ERROR, np.random.default_rng([seed, n, 12]))
    run = simulate_log(CasterGeometry(), true, duration=duration, seed=1200 + 10 * n + seed)
    return run, nominal


def _calibrate(name: str, log, nominal: np.ndarray, true: np.ndarray) -> tuple[float, float]:
    """Largest caster error [m] and the NEES of the final positions (``2N`` dof)."""
    est = make_estimator(name, CasterGeometry(), nominal)
    result = calibrate(log, CasterGeometry(), nominal, estimator=est,
                       history_every=log.duration)
    error = result.positions - true
    return (float(np.linalg.norm(error, axis=1).max()),
            float(nees(error.ravel(), est.position_covariance)))


def _nees(cell: dict) -> float | None:
    """Pooled NEES per degree of freedom."""
    return float(np.sum(cell["nees"]) / cell["dof"]) if cell["dof"] else None


def _names_the_fault(message: str, kind: str, caster: int, start: float) -> bool:
    """Whether a refusal names the faulty caster (or the missing rows) and a time within a
    second of the fault's start."""
    who = "no rows" if kind == "missing-rows" else f"caster {caster}"
    times = [float(part.split(" s")[0]) for part in message.split("t = ")[1:]]
    return who in message and any(abs(t - start) <= 1.0 for t in times)


def _judge(cell: dict) -> dict:
    ratios = [r for r in cell["ratio"] if r is not None]
    worst = max(ratios) if ratios else None
    nees = _nees(cell)
    survived = worst is None or (worst <= RATIO_TARGET and nees is not None
                                 and nees <= NEES_TARGET)
    refused_well = all(r["names_the_fault"] for r in cell["refused"])
    return {"ratio": cell["ratio"], "worst_ratio": worst, "nees_per_dof": nees,
            "refused": cell["refused"], "passed": bool(survived and refused_well)}


def format_report(summary: dict) -> str:
    """The fault table (error over clean / NEES per dof, or refused), the checks, the command."""
    config = summary["config"]
    names = list(summary["clean"])
    head = ["fault"] + names
    rows = [head, ["clean"] + [
        f"{max(summary['clean'][n]['error_mm']):.2f} mm / {summary['clean'][n]['nees_per_dof']:.2f}"
        for n in names]]
    for kind, row in summary["faults"].items():
        cells = [kind]
        for name in names:
            cell = row[name]
            refused = len(cell["refused"])
            if cell["worst_ratio"] is None:
                cells.append(f"refused {refused}/{len(cell['ratio'])}")
            else:
                text = f"{cell['worst_ratio']:.2f}x / {cell['nees_per_dof']:.2f}"
                cells.append(text + (f", refused {refused}" if refused else ""))
        rows.append(cells)
    widths = [max(len(r[j]) for r in rows) for j in range(len(head))]
    table = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines = [
        f"fault benchmark: {len(config['seeds'])} push-turning logs of {config['duration']:g} s, "
        f"N = {config['n_casters']}, seeds {', '.join(map(str, config['seeds']))}; the fault on "
        "caster seed % N from t = 8 + 2 (seed % 5) s",
        "",
        *table,
        "",
        "clean: largest error (worst seed) / NEES per dof; under a fault: largest error over the "
        "clean one (worst seed) / pooled NEES per dof, or the seeds refused",
        "",
    ]
    refusals = {(kind, name): cell["refused"][0]["message"]
                for kind, row in summary["faults"].items() for name, cell in row.items()
                if cell["refused"]}
    for (kind, name), message in refusals.items():
        lines.append(f"{kind}, {name} refused: {message}")
    if refusals:
        lines.append("")
    lines += [*check_lines(summary["checks"], "{:.3g}"), "", f"reproduce: {summary['command']}"]
    return "\n".join(lines)


def _command(seeds: list[int], n_casters: int, duration: float, quick: bool) -> str:
    command = (f"active-caster bench faults --seeds {' '.join(map(str, seeds))} --casters "
               f"{n_casters} --duration {duration:g}")
    return command + (" --quick" if quick else "")

