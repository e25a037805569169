"""``bench control``: its checks judge the targets (a result that misses one fails it), and the
report, the exit status and the strict JSON follow the checks."""

import json
import math

import pytest

from train.bench import control
from train.bench.control import ESTIMATED, NOMINAL, TRUE, control_checks
from train.cli import main

GOOD = {
    "summaries": {ESTIMATED: {"success_rate": 1.0}},
    "ratios": {ESTIMATED: {"time_ratio": 1.02},
               NOMINAL: {"slip": 3.0, "time_difference": 0.08, "time_difference_sem": 0.01}},
}


def checks_for(**changes: float) -> dict[str, bool]:
    """The checks' verdicts for the GOOD figures with some of them changed."""
    summaries = {ESTIMATED: {**GOOD["summaries"][ESTIMATED]}}
    ratios = {name: dict(r) for name, r in GOOD["ratios"].items()}
    for key, value in changes.items():
        agent, metric = key.split("__")
        target = summaries if metric == "success_rate" else ratios
        target[{"estimated": ESTIMATED, "nominal": NOMINAL}[agent]][metric] = value
    return {c["name"]: c["passed"] for c in control_checks(summaries, ratios)}


def test_figures_that_meet_every_target_pass_them_all() -> None:
    verdicts = checks_for()
    assert len(verdicts) == 4 and all(verdicts.values())


@pytest.mark.parametrize(("change", "failed"), [
    ({"estimated__success_rate": 0.98}, f"{ESTIMATED} success rate"),
    ({"estimated__time_ratio": 1.06}, f"{ESTIMATED} / true time to goal"),
    ({"estimated__time_ratio": 0.94}, f"{ESTIMATED} / true time to goal"),
    ({"nominal__slip": 1.9}, f"{NOMINAL} / true slip"),
    ({"nominal__time_difference": 0.02}, f"{NOMINAL} - true time to goal, in standard errors"),
    ({"nominal__time_difference_sem": math.nan},
     f"{NOMINAL} - true time to goal, in standard errors"),
    ({"estimated__time_ratio": math.nan}, f"{ESTIMATED} / true time to goal"),
])
def test_a_missed_target_fails_its_check_and_only_it(change: dict, failed: str) -> None:
    verdicts = checks_for(**change)
    assert [name for name, passed in verdicts.items() if not passed] == [failed]


def test_a_failed_check_makes_the_exit_status_1(monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    def fake(episodes: int = 100, seed: int = 0, workers: int = 1, progress: bool = False):
        summaries = {name: {"success_rate": 0.5} for name in (TRUE, ESTIMATED, NOMINAL)}
        checks = control_checks(summaries, GOOD["ratios"])
        return {"episodes": episodes, "seed": seed, "controllers": summaries, "checks": checks}

    monkeypatch.setattr(control, "run_control_bench", fake)
    assert main(["bench", "control", "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert [c["passed"] for c in doc["checks"]] == [False, True, True, True]


def test_report_names_every_target_and_the_command(capsys: pytest.CaptureFixture[str]) -> None:
    main(["bench", "control", "--episodes", "2", "--workers", "1", "--seed", "4"])
    out = capsys.readouterr().out
    checks = [line for line in out.splitlines() if line.startswith(("PASS", "FAIL"))]
    assert [line.split(":")[0].split("  ", 1)[1] for line in checks] == [
        f"{ESTIMATED} success rate", f"{ESTIMATED} / true time to goal",
        f"{NOMINAL} / true slip", f"{NOMINAL} - true time to goal, in standard errors"]
    for name in (TRUE, ESTIMATED, NOMINAL):
        assert any(line.startswith(name) for line in out.splitlines())
    assert "reproduce: active-caster bench control --episodes 2 --seed 4 --workers 1" in out


def test_json_is_strict(capsys: pytest.CaptureFixture[str]) -> None:
    main(["bench", "control", "--episodes", "1", "--workers", "1", "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert set(doc["controllers"]) == {TRUE, ESTIMATED, NOMINAL}
    assert len(doc["checks"]) == 4 and all(isinstance(c["passed"], bool) for c in doc["checks"])
    ratio = doc["ratios"][NOMINAL]["time_ratio"]
    assert ratio is None or ratio > 0
