"""``docs/benchmarks.md`` written from the benchmarks' JSON output.

::

    python -m train.bench.docs [--folder docs/bench] [--out docs/benchmarks.md]

Each benchmark's JSON document (one file per benchmark in the folder, written by the command of
:data:`SOURCES`) becomes one section: its figures, its checks with PASS / FAIL, the command that
produced it and, for timings, the load of the machine it ran on. A benchmark without its file is
listed with the command that writes it.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from estimation.steering import SteeringModel
from train.args import OneLineParser
from train.bench import env as bench_env
from train.evaluation import format_table
from train.experiments import CHECK_TIMES
from train.outputs import atomic_path

SOURCES: dict[str, tuple[str, str]] = {
    "estimators": ("Estimators",
                   "active-caster bench estimators --json docs/bench/estimators.json"),
    "env": ("Environment speed",
            "active-caster bench env --profile 4 --json > docs/bench/env.json"),
    "control": ("Resolved-rate control",
                "active-caster bench control --episodes 100 --seed 0 --workers 2 --json "
                "> docs/bench/control.json"),
    "policies": ("Shipped policies",
                 "active-caster bench policies --episodes 100 --seed 1 --workers 2 --json "
                 "> docs/bench/policies.json"),
    "online": ("The online estimate under every agent",
               "active-caster bench online --episodes 100 --seed 7 --workers 2 --json "
               "> docs/bench/online.json"),
    "online-world-slip": ("The online estimate against the bound under the world's own slips",
                          "active-caster bench online --agents resolved-rate/estimated,ppo "
                          "--episodes 100 --seed 7 --workers 2 --bound-model "
                          "side_slip_std=3e-4 side_slip_ratio=0.05 bias_std=9e-4 "
                          "bias_ratio=0.17 bias_time=0.5 motion_scale=1.7 --json "
                          "> docs/bench/online-world-slip.json"),
    "online-decentralized": ("The online estimate of `decentralized`",
                             "active-caster bench online --episodes 100 --seed 7 --workers 2 "
                             "--estimator decentralized --json "
                             "> docs/bench/online-decentralized.json"),
    "online-paper": ("The online estimate of the paper's filter",
                     "active-caster bench online --episodes 100 --seed 7 --workers 2 "
                     "--estimator paper --json > docs/bench/online-paper.json"),
    "online-coupled": ("The online estimate of `coupled`",
                       "active-caster bench online --episodes 100 --seed 7 --workers 2 "
                       "--estimator coupled --json > docs/bench/online-coupled.json"),
    "faults": ("Encoder faults",
               "active-caster bench faults --json docs/bench/faults.json"),
}
"""Benchmark -> (section title, the command that writes its JSON file)."""
HEADER = """# Benchmarks

Measured figures of the benchmarks behind the project's targets, written by
`python -m train.bench.docs` from the JSON files in `docs/bench/` (each section names the command
that regenerates its file). Accuracy figures are seeded and repeat exactly; timings depend on the
machine and on its load, which is given beside them.
"""


def render(docs: dict[str, dict | None]) -> str:
    """The Markdown page from each benchmark's JSON document (``None``: not run)."""
    sections = [HEADER]
    for name, (title, command) in SOURCES.items():
        doc = docs.get(name)
        lines = [f"## {title}", ""]
        if doc is None:
            lines += [f"Not measured yet: `{command}`.", ""]
        else:
            lines += [*RENDER[name](doc), "", *_checks(doc), f"Figures written by `{command}`; "
                      f"the benchmark's own command: `{doc['command']}`.", ""]
        sections.append("\n".join(lines))
    return "\n".join(sections)


def _estimators(doc: dict) -> list[str]:
    config, bound = doc["config"], doc["crlb_std_mm"]
    times = [f"{t:g}" for t in CHECK_TIMES if t <= config["duration"] + 1e-9]
    rows = ["| estimator | " + " | ".join(f"largest / RMS error at {t} s [mm]" for t in times)
            + " | error / sqrt(CRLB) | NEES per dof [95 % band] | cost (N = 4) |",
            "| --- |" + " ---: |" * (len(times) + 3)]
    for name, est in doc["estimators"].items():
        if not est.get("available"):
            continue
        cells = []
        for t in times:
            e = est["error_vs_time_mm"].get(t)
            cells.append("-" if e is None else f"{e['max']:.2f} / {e['rms']:.2f}")
        low, high = est["nees_interval"]
        cost = (f"{est['us_per_step']:.0f} us per step" if "us_per_step" in est
                else f"{est['solve_s']:.2f} s per log" if "solve_s" in est else "-")
        rows.append(f"| `{name}` | " + " | ".join(cells) + f" | {est['crlb_ratio_rms']:.2f} | "
                    f"{est['nees_per_dof']:.2f} [{low:.2f}, {high:.2f}] | {cost} |")
    odometry = doc["odometry"]
    runs = len(config["seeds"]) * len(config["n_casters"])
    if "floor_ratio" in odometry:
        worst = {k: max(v) for k, v in odometry["floor_ratio"].items()}
        second = ("; worst run over the sensor's own noise floor: "
                  + ", ".join(f"`{k}` {v:.3g}" for k, v in worst.items()) + ".")
    else:
        second = ("; from the true start against the true track: "
                  + ", ".join(f"`{k}` {v:.3g}" for k, v in odometry["from_truth_pooled"].items())
                  + ".")
    return [
        f"{runs} simulated {config['trajectory']} logs of {config['duration']:g} s "
        f"(N = {', '.join(map(str, config['n_casters']))} casters, seeds "
        f"{', '.join(map(str, config['seeds']))}), the default sensors; sqrt(CRLB) per "
        f"coordinate {bound['min']:.2f}-{bound['max']:.2f} mm.{_load(doc)}",
        "",
        *rows,
        "",
        "Odometry RMSE against the pose sensor, estimated over nominal positions, pooled over the "
        "runs: " + ", ".join(f"`{k}` {v:.3g}" for k, v in odometry["pooled"].items()) + second,
    ]


def _env(doc: dict) -> list[str]:
    ref = doc["reference"]
    lines = [f"Random actions, N = 4 casters, the default estimator, one process.{_load(doc)}", ""]
    rows = ["| native vector env | env-steps/s | us per env-step | physics only [env-steps/s] | "
            "env / physics | env / LunarLander-v3 |", "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for row in doc.get("vector", []):
        rate = row["steps_per_second"]
        versus = _number(rate / ref["steps_per_second"] if ref else None, "{:.2f}")
        rows.append(f"| K = {row['k']} ({row['steps']} env-steps) | {rate:.0f} | "
                    f"{1e6 / rate:.1f} | {row['physics_steps_per_second']:.0f} | "
                    f"{rate / row['physics_steps_per_second']:.2f} | {versus} |")
    lines += [*rows, ""]
    spaces = doc.get("spaces")
    if spaces:
        lines += [f"Chipmunk's own step of K = {spaces['k']} worlds: {spaces['one space']:.1f} us "
                  f"per env-step in one space, {spaces['a space per world']:.1f} in a space per "
                  "world (least of repeated runs).", ""]
    rows = ["| single env | steps/s | us per step | CPU us per step | physics only [steps/s] |",
            "| --- | ---: | ---: | ---: | ---: |"]
    for row in doc["envs"] + ([ref] if ref else []):
        rows.append(f"| {row['label']} | {row['steps_per_second']:.0f} | "
                    f"{1e6 / row['steps_per_second']:.1f} | "
                    f"{1e6 / row['cpu_steps_per_second']:.1f} | "
                    f"{_number(row.get('physics_steps_per_second'), '{:.0f}')} |")
    lines += rows
    if ref is None:
        lines += ["", "LunarLander-v3 was not measured (Box2D is not installed)."]
    if doc.get("ppo"):
        runs = list(doc["ppo"].values())
        lines += ["", "SB3 PPO in `active-caster train` (the packaged hyperparameters, "
                  f"{runs[0]['steps']} timesteps): " + "; ".join(
                      f"{row['label']} {row['steps_per_second']:.0f} env-steps/s"
                      for row in runs) + "."]
        bound = bench_env.ppo_bound(doc["ppo"])
        if not math.isnan(bound):
            lines[-1] += (f" SB3 alone (an env that costs nothing) bounds the native / processes "
                          f"ratio at {bound:.2f} with these hyperparameters.")
    if doc.get("workers"):
        w = doc["workers"]
        lines += ["", f"{w['many']['label']}: {w['many']['steps_per_second']:.0f} env-steps/s; "
                  f"{w['one']['label']}: {w['one']['steps_per_second']:.0f}."]
        if w.get("rounds"):
            lines[-1] += (" In rounds, one then the other: " + ", ".join(
                f"{row['many'] / row['one']:.2f}" for row in w["rounds"]) + " times one process.")
    if doc.get("rounds"):
        lines += ["", "The checks' figures, in rounds of back-to-back runs (steps/s; "
                  "LunarLander-v3 run before and after the others, the two together; the checks "
                  "take the median over the rounds of each ratio):", "",
                  "| round | LunarLander-v3 | single env | native K = 64 | physics only | "
                  "K = 64 / LunarLander | K = 64 / physics | single / LunarLander |",
                  "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
        for i, row in enumerate(doc["rounds"], 1):
            lines.append(f"| {i} | {row['reference']:.0f} | {row['single']:.0f} | "
                         f"{row['native']:.0f} | {row['physics']:.0f} | "
                         f"{row['native'] / row['reference']:.2f} | "
                         f"{row['native'] / row['physics']:.2f} | "
                         f"{row['single'] / row['reference']:.2f} |")
    for key, what in (("breakdown", f"one single-env step at N = {doc.get('profile')}"),
                      ("vector_breakdown", "one vector env-step at the largest K")):
        if doc.get(key):
            parts = dict(doc[key])
            total = parts.pop("total")
            lines += ["", f"Where {what} goes ({total:.1f} us with the timers on): "
                      + ", ".join(f"{k} {v:.2f} us" for k, v in parts.items()) + "."]
    return lines


def _control(doc: dict) -> list[str]:
    lines = [f"{doc['episodes']} episodes of the default `ActiveCaster-v0` from seed "
             f"{doc['seed']}.", "", format_table(doc["controllers"], markdown=True), ""]
    for name, r in doc["ratios"].items():
        lines.append(f"- `{name}` against `resolved-rate/true`: time to goal {r['time_ratio']:.3f} "
                     f"(paired over {r['paired_episodes']} episodes), slip {r['slip']:.2f}, "
                     f"internal force {r['internal_force']:.2f}, energy {r['energy']:.2f}.")
    return lines


def _policies(doc: dict) -> list[str]:
    lines = [f"{doc['episodes']} held-out episodes of the default `ActiveCaster-v0` from seed "
             f"{doc['seed']}.", "", format_table(doc["agents"], markdown=True), ""]
    for name, r in doc["ratios"].items():
        t = doc["training"][name]
        minutes = "-" if t["seconds"] is None or math.isnan(t["seconds"]) else \
            f"{t['seconds'] / 60:.1f} min"
        lines.append(f"- `{name}` ({t['action_mode']}"
                     + (f", residual {t['residual']:g}" if t["residual"] else "")
                     + f"): time to goal / true {_number(r['time_ratio'], '{:.3f}')}; trained "
                     f"{t['timesteps']} timesteps in {minutes} (`{t['command']}`).")
    return lines


def _online(doc: dict) -> list[str]:
    rows = ["| agent | median / p95 / max error [mm] | nominal median [mm] | worse than nominal "
            "| NEES per dof [95 % band] | beyond 3 std | success | bound: white / rolling / "
            "steering [mm] | error / rolling, / steering bound | efficient median / p95 [mm] |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name, a in doc["agents"].items():
        band = a["nees_band"]
        nees = "-" if a["nees_per_dof"] is None else (
            f"{a['nees_per_dof']:.2f} [{band[0]:.2f}, {band[1]:.2f}]")
        beyond = _number(a["beyond_3_std"], "{:.1%}")
        steering = a.get("steering_bound_median")  # older records have two bounds
        bounds = f"{1e3 * a['bound_median']:.1f} / {1e3 * a['rolling_bound_median']:.1f}"
        ratios = f"{a['rolling_bound_ratio']:.2f}"
        if steering is not None:
            bounds += f" / {1e3 * steering:.1f}"
            ratios += f", {a['steering_bound_ratio']:.2f}"
        efficient = "-"
        if a.get("efficient_median_error") is not None:  # older records have none
            efficient = (f"{1e3 * a['efficient_median_error']:.1f} / "
                         f"{1e3 * a['efficient_p95_error']:.1f}")
        rows.append(f"| `{name}` | {1e3 * a['median_error']:.1f} / {1e3 * a['p95_error']:.1f} / "
                    f"{1e3 * a['max_error']:.1f} | {1e3 * a['nominal_median_error']:.1f} | "
                    f"{a['worse_than_nominal']:.0%} | {nees} | {beyond} | "
                    f"{a['success_rate']:.0%} | {bounds} | {ratios} | {efficient} |")
    return [f"{doc['episodes']} episodes per agent of the default `ActiveCaster-v0` from seed "
            f"{doc['seed']}, estimator {doc['estimator']}; the largest caster error at the "
            "episode's end. The bounds are the medians over the episodes of the Cramer-Rao bound "
            "of each episode's own motion and sensing on that error "
            "(`estimation.crlb.episode_bound`): with the driven wheels' rates within the slip "
            "allowance as white noise; as if the wheels had rolled and the axles held sideways; "
            "and under the steering model, the wheel rows echoes of the commands and the axles' "
            "side slips modelled (`estimation.crlb.steering_covariance`). Then the median of the "
            "error over the rolling and the steering bounds, and the median and 95th percentile "
            "over the episodes of the largest caster error an estimator attaining each "
            "episode's steering bound would make (its errors drawn from the bound's covariance, "
            "`estimation.crlb.efficient_errors`)." + _bound_model(doc), "", *rows]


def _bound_model(doc: dict) -> str:
    """The steering bound's model where it is not the estimator's own (``--bound-model``)."""
    model, own = doc.get("bound_model"), asdict(SteeringModel())
    if not model or model == own:
        return ""
    changed = ", ".join(f"`{k}` {v:g}" for k, v in model.items() if own.get(k) != v)
    return f" The steering bound's side slips are not the estimator's: {changed}."


def _faults(doc: dict) -> list[str]:
    names = list(doc["clean"])
    rows = ["| fault | " + " | ".join(f"`{n}`" for n in names) + " |",
            "| --- |" + " ---: |" * len(names),
            "| clean | " + " | ".join(
                f"{max(doc['clean'][n]['error_mm']):.2f} mm / "
                f"{_number(doc['clean'][n]['nees_per_dof'], '{:.2f}')}" for n in names) + " |"]
    for kind, row in doc["faults"].items():
        cells = []
        for n in names:
            cell = row[n]
            cells.append(f"refused {len(cell['refused'])}/{len(cell['ratio'])}"
                         if cell["worst_ratio"] is None else
                         f"{cell['worst_ratio']:.2f}x / {_number(cell['nees_per_dof'], '{:.2f}')}")
        rows.append(f"| {kind} | " + " | ".join(cells) + " |")
    config = doc["config"]
    return [f"{len(config['seeds'])} push-turning logs of {config['duration']:g} s, N = "
            f"{config['n_casters']}; clean: largest error (worst seed) / NEES per dof; under a "
            "fault: largest error over the clean one (worst seed) / pooled NEES per dof, or the "
            "logs refused.", "", *rows]


RENDER: dict[str, Callable[[dict], list[str]]] = {
    "estimators": _estimators, "env": _env, "control": _control, "policies": _policies,
    "online": _online, "online-world-slip": _online, "online-decentralized": _online,
    "online-paper": _online,
    "online-coupled": _online, "faults": _faults}


def _checks(doc: dict) -> list[str]:
    if not doc.get("checks"):
        return []
    lines = [f"- {'PASS' if c['passed'] else 'FAIL'} {c['name']}: "
             f"{c.get('value_text') or _number(c['value'], '{:.4g}')} (target {c['target']})"
             for c in doc["checks"]]
    return [*lines, ""]


def _load(doc: dict) -> str:
    load = doc.get("load_average")
    if not load:
        return ""
    cores = f" on {doc['cores']} cores" if doc.get("cores") else ""
    return f" Load average at the end: {load[0]:.2f} (1 min){cores}."


def _number(value: float | None, fmt: str) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else \
        fmt.format(value)


def main(argv: list[str] | None = None) -> int:
    """Write the page; exit status 2 for an unreadable JSON file."""
    parser = OneLineParser(prog="python -m train.bench.docs", description=__doc__.splitlines()[0])
    parser.add_argument("--folder", type=Path, default=Path("docs/bench"),
                        help="the benchmarks' JSON files (default docs/bench)")
    parser.add_argument("--out", type=Path, default=Path("docs/benchmarks.md"),
                        help="the page to write (default docs/benchmarks.md)")
    args = parser.parse_args(argv)
    docs: dict[str, dict | None] = {}
    for name in SOURCES:
        path = args.folder / f"{name}.json"
        try:
            docs[name] = json.loads(path.read_text()) if path.is_file() else None
        except (OSError, json.JSONDecodeError) as exc:
            print(f"train.bench.docs: error: {path}: {exc}", file=sys.stderr)
            return 2
    with atomic_path(args.out) as tmp:
        tmp.write_text(render(docs), encoding="utf-8")
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
