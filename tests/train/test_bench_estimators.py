"""``active-caster bench estimators``: what it reports and how it judges the targets."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimation.factory import DEFAULT_ESTIMATOR, estimator_names
from train import cli
from train.bench.estimators import (
    COST_TARGET,
    FLOOR_TARGET,
    MAX_ERROR_TARGET,
    ODOMETRY_TARGET,
    format_report,
    run_estimator_bench,
)


@pytest.fixture(scope="module")
def summary():
    # one short N = 4 log (errors at 5 and 10 s): every estimator, the CRLB, the odometry figures
    # and the paper case
    return run_estimator_bench(seeds=[0], n_casters=[4], duration=10.0, quick=True)


def test_every_estimator_is_reported_with_its_error_bound_ratio_nees_and_cost(summary):
    for name in estimator_names():
        est = summary["estimators"][name]
        assert est["available"]
        assert np.isfinite(est["final_max_mm"]) and np.isfinite(est["crlb_ratio_rms"])
        assert np.isfinite(est["nees_per_dof"])
        assert ("us_per_step" in est) != ("solve_s" in est)
    # the online filters are followed over time; the offline batch only at the end
    assert set(summary["estimators"]["coupled"]["error_vs_time_mm"]) == {"5", "10"}


def test_checks_judge_the_reported_values_against_the_targets(summary):
    checks = {c["name"].split(" (")[0].split(":")[0]: c for c in summary["checks"]}
    name = DEFAULT_ESTIMATOR  # the targets judge the default estimator
    default = summary["estimators"][name]
    largest = checks[f"{name} largest final error"]
    assert largest["value"] == default["final_max_mm"]
    assert largest["passed"] == (largest["value"] <= 1e3 * MAX_ERROR_TARGET)
    cost = checks[f"{name} cost per predict + update, N = 4"]
    assert cost["passed"] == (default["us_per_step"] <= COST_TARGET)
    ratio = summary["estimators"]["paper"]["final_rms_mm"] / default["final_rms_mm"]
    assert checks[f"paper / {name} final RMS error"]["value"] == pytest.approx(ratio)
    odometry = summary["odometry"]
    pooled = [c for c in summary["checks"] if "pooled" in c["name"]][0]
    assert pooled["value"] == odometry["pooled"][name]
    assert pooled["passed"] == (pooled["value"] <= ODOMETRY_TARGET)
    floor = [c for c in summary["checks"] if "noise floor" in c["name"]][0]
    assert floor["value"] == max(odometry["floor_ratio"][name])
    assert floor["passed"] == (floor["value"] <= FLOOR_TARGET)
    nominal = [c for c in summary["checks"] if f"nominal, {name}, worst run" in c["name"]][0]
    assert nominal["value"] == max(odometry["ratio"][name])
    assert nominal["passed"] == (nominal["value"] <= 1.0)
    paper = [c for c in summary["checks"] if c["name"].startswith("paper case")][0]
    assert paper["value"] == summary["paper_case"]["max_deviation"]


def test_the_true_positions_dead_reckon_to_the_sensors_floor(summary):
    # with the start fitted to the sensor track, what the true positions leave is the sensor's
    # own noise (within the floor estimate's ~5 % standard error and the encoders'
    # quantisation drift); the nominal layout, 7 cm off, drifts beyond it
    run = summary["runs"][0]
    rmse, floor = run["odometry_rmse_mm"], run["odometry_floor_mm"]
    assert 0.8 * floor <= rmse["true"] <= 1.2 * floor
    assert rmse["true"] < rmse["nominal"] and rmse["coupled"] <= rmse["nominal"]


def test_report_prints_every_check_and_the_command_that_reproduces_it(summary):
    text = format_report(summary)
    for check in summary["checks"]:
        assert check["name"] in text
    assert sum(line.startswith(("PASS", "FAIL")) for line in text.splitlines()) == len(
        summary["checks"])
    assert text.rstrip().endswith(summary["command"])
    assert "--quick" in summary["command"]


def test_command_line_writes_the_json_it_reports_for_another_trajectory(tmp_path, capsys):
    out = tmp_path / "bench.json"
    status = cli.main(["bench", "estimators", "--seeds", "1", "--casters", "3", "--duration", "5",
                       "--trajectory", "swerving", "--quick", "--json", str(out)])
    data = json.loads(out.read_text())
    assert status == (0 if all(c["passed"] for c in data["checks"]) else 1)
    assert data["config"] == {"seeds": [1], "n_casters": [3], "duration": 5.0, "quick": True,
                              "trajectory": "swerving"}
    assert data["command"].endswith("--trajectory swerving --quick")
    report = capsys.readouterr().out
    assert report.startswith("estimator benchmark: 1 swerving logs")
    assert f"reproduce: {data['command']}" in report
    with pytest.raises(ValueError, match="trajectory must be one of"):
        run_estimator_bench(seeds=[0], n_casters=[3], duration=8.0, trajectory="translation")


@pytest.mark.parametrize("argv, message", [
    (["--casters", "0"], "--casters"),
    (["--duration", "1"], "--duration: must be a number in [5, 3600] s"),
    (["--trajectory", "translation"], "trajectory must be one of"),
    (["--json", "/no/such/folder/out.json"], "does not exist"),
])
def test_bad_options_are_one_line_errors(argv, message, capsys):
    assert cli.main(["bench", "estimators", *argv]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert captured.out == ""
