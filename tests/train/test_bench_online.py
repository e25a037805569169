"""``active-caster bench online``: what it reports of the online estimate and how it judges it."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from caster_env.config import EnvConfig
from estimation.steering import SteeringModel
from train import cli
from train.bench import online as bench_online
from train.bench.online import CONTROLLER, format_report, run_online_bench

AGENTS = [CONTROLLER, "random"]


@pytest.fixture(scope="module")
def summary():
    return run_online_bench(agents=AGENTS, episodes=3, seed=11)


def test_every_agent_is_summed_up_from_its_episodes(summary):
    assert list(summary["agents"]) == AGENTS
    prior = math.sqrt(2.0) * EnvConfig().prior_std  # [m] a caster's two coordinates
    for s in summary["agents"].values():
        errors, bounds = np.array(s["episode_errors"]), np.array(s["episode_bounds"])
        assert errors.shape == (3,) and bounds.shape == (3, 3)
        assert s["median_error"] == pytest.approx(np.median(errors))
        assert s["max_error"] == pytest.approx(errors.max())
        assert 0.0 <= s["worse_than_nominal"] <= 1.0 and 0.0 <= s["beyond_3_std"] <= 1.0
        low, high = s["nees_band"]
        assert 0.0 < low < 1.0 < high
        # rolling wheels would tell more than driven ones; neither tells more than nothing
        assert np.all(bounds[:, 1] < bounds[:, 0]) and np.all(bounds <= prior * (1 + 1e-9))
        assert s["rolling_bound_ratio"] == pytest.approx(np.median(errors / bounds[:, 1]))
        assert s["steering_bound_ratio"] == pytest.approx(np.median(errors / bounds[:, 2]))
        # an estimator attaining the bound: the largest of four casters' errors, each of which
        # is Rayleigh-like, lies between the Rayleigh median of the largest caster alone
        # (0.83 of its rms) and the median of the largest of four equal ones (1.36 of it)
        assert 0.8 * np.median(bounds[:, 2]) < s["efficient_median_error"]
        assert s["efficient_median_error"] < 1.4 * bounds[:, 2].max()
        assert s["efficient_p95_error"] > s["efficient_median_error"]
        course = s["course"]
        assert len(course["t"]) == len(course["median"]) and course["t"][0] == 0.0


def test_the_targets_are_judged_and_printed_with_the_command(summary):
    names = [c["name"] for c in summary["checks"]]
    for agent in AGENTS:
        assert f"{agent}: NEES per dof" in names
        assert f"{agent}: episodes worse than nominal" in names
    # the controller's fixed targets, or 1.2x an efficient estimator's where they are beyond it
    checks = {c["name"]: c for c in summary["checks"]}
    s = summary["agents"][CONTROLLER]
    for label, key, fixed in (("median end error", "median", bench_online.CONTROLLER_MEDIAN),
                              ("95th percentile", "p95", bench_online.CONTROLLER_P95)):
        check = checks[f"{CONTROLLER}: {label} [mm]"]
        efficient = s[f"efficient_{key}_error"]
        beyond = efficient > fixed
        assert ("efficient estimator" in check["target"]) == beyond
        target = bench_online.BOUND_RATIO * efficient if beyond else fixed
        assert check["passed"] == (s[f"{key}_error"] <= target)
    assert any("time to goal" in name for name in names)
    text = format_report(summary)
    for agent in AGENTS:
        assert f"\n{agent} " in text
    assert text.rstrip().endswith(summary["command"])
    assert "--seed 11" in summary["command"] and "--episodes 3" in summary["command"]


def test_another_estimator_is_judged_on_its_honesty_against_the_same_reference():
    summary = run_online_bench(agents=[CONTROLLER], episodes=1, seed=11,
                               estimator="decentralized")
    assert summary["estimator"] == "decentralized"
    assert "--estimator decentralized" in summary["command"]
    assert summary["agents"][CONTROLLER]["time_ratio"] > 0
    # the accuracy targets are the default estimator's
    names = [c["name"] for c in summary["checks"]]
    assert names and all(any(word in name for word in ("worse than nominal", "NEES", "3 std"))
                         for name in names)


def test_the_bound_under_smaller_side_slips_is_sharper_and_recorded(summary):
    # a world whose axles slide sideways less than the estimator assumes holds more information
    fields = {"side_slip_std": 3e-4, "side_slip_ratio": 0.05, "bias_std": 9e-4,
              "bias_ratio": 0.17, "bias_time": 0.5}
    sharper = run_online_bench(agents=[CONTROLLER], episodes=3, seed=11, bound_model=fields)
    before = np.array(summary["agents"][CONTROLLER]["episode_bounds"])
    after = np.array(sharper["agents"][CONTROLLER]["episode_bounds"])
    np.testing.assert_allclose(after[:, :2], before[:, :2])  # the other two bounds are not its
    assert np.all(after[:, 2] < before[:, 2])
    assert sharper["bound_model"]["bias_time"] == 0.5
    assert summary["bound_model"] == dataclasses.asdict(SteeringModel())
    assert "--bound-model side_slip_std=0.0003" in sharper["command"]


def test_the_command_line_prints_json_and_refuses_bad_input(capsys):
    # exit 0 when every check passes, 1 when one fails: either way the figures are printed
    status = cli.main(["bench", "online", "--agents", "random", "--episodes", "1", "--json"])
    assert status in (0, 1)
    doc = json.loads(capsys.readouterr().out)
    assert list(doc["agents"]) == ["random"]
    assert cli.main(["bench", "online", "--agents", "nope", "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown agent 'nope'" in err[0]
    assert cli.main(["bench", "online", "--agents", ",", "--episodes", "1"]) == 2
    assert "no agent named" in capsys.readouterr().err
    for item, message in (("bias_tim=0.5", "unknown steering model field 'bias_tim'"),
                          ("bias_time=-1", "bias_time must be positive"),
                          ("bias_time", "expected KEY=VALUE")):
        assert cli.main(["bench", "online", "--episodes", "1", "--bound-model", item]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0]
