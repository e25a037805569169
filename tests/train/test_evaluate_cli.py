"""``active-caster evaluate`` and ``compare``: the JSON a script reads, the files of ``--out``, and
one line with exit status 2 (no traceback, no output folder) for every bad input."""

import csv
import json
from pathlib import Path

import pytest

from agents.evaluation import METRICS
from train.cli import main
from train.comparison import OUTPUT_FILES


def run_cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    status = main(args)
    out, err = capsys.readouterr()
    return status, out, err


def test_evaluate_json_is_one_clean_object(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, err = run_cli(["evaluate", "--agent", "resolved-rate/true", "--episodes", "2",
                                "--seed", "3", "--json", "--env-config", "goal_distance=[0.2,0.4]",
                                "shape=table"], capsys)
    assert status == 0 and err == ""
    doc = json.loads(out)  # the whole of stdout is the one object
    assert doc["episodes"] == 2 and doc["seed"] == 3
    metrics = doc["controllers"]["resolved-rate/true"]
    assert list(metrics) == list(METRICS)
    assert 0.0 <= metrics["success_rate"] <= 1.0
    assert metrics["final_estimator_error"] == 0.0  # true kinematics: the oracle estimator


def test_evaluate_report_is_a_table(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = run_cli(["evaluate", "--agent", "resolved-rate/nominal", "--episodes", "1"],
                             capsys)
    assert status == 0
    lines = out.splitlines()
    assert lines[0] == "ActiveCaster-v0: 1 episodes from seed 0"
    assert lines[2].split()[:3] == ["agent", "success", "[%]"]
    assert lines[3].startswith("resolved-rate/nominal ")


def test_compare_writes_table_csv_and_figures(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    out_dir = tmp_path / "cmp"
    names = "resolved-rate/true,resolved-rate/nominal"
    status, out, err = run_cli(["compare", "--agents", names, "--episodes", "2", "--out",
                                str(out_dir), "--json"], capsys)
    assert status == 0 and err == ""
    doc = json.loads(out)
    assert list(doc["controllers"]) == names.split(",")
    assert sorted(p.name for p in out_dir.iterdir()) == sorted(OUTPUT_FILES)  # no temp left
    for name in OUTPUT_FILES:
        if name.endswith(".png"):
            assert (out_dir / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.DictReader((out_dir / "comparison.csv").open()))
    assert [r["agent"] for r in rows] == names.split(",")
    for row in rows:  # the CSV holds the JSON's numbers
        for key, value in doc["controllers"][row["agent"]].items():
            assert (row[key] == "") if value is None else float(row[key]) == pytest.approx(value)
    table = (out_dir / "comparison.md").read_text().splitlines()
    assert table[0].startswith("# ActiveCaster-v0: 2 episodes")
    assert [line.split(" | ")[0] for line in table[4:]] == [f"| {n}" for n in names.split(",")]


@pytest.mark.parametrize(("args", "message"), [
    (["evaluate", "--agent", "resolved-rate/ture"], "unknown agent 'resolved-rate/ture'"),
    (["evaluate", "--agent", "resolved-rate/true", "--episodes", "0"],
     "argument --episodes: must be an integer >= 1, got '0'"),
    (["evaluate", "--agent", "resolved-rate/true", "--episodes", "ten"],
     "argument --episodes: must be an integer >= 1, got 'ten'"),
    (["evaluate", "--agent", "resolved-rate/true", "--workers", "0"],
     "argument --workers: must be an integer >= 1"),
    (["evaluate", "--agent", "resolved-rate/true", "--env-config", "n_caster=3"],
     "unknown config key 'n_caster' (did you mean 'n_casters'?)"),
    (["evaluate", "--agent", "resolved-rate/true", "--env-config", "n_casters=12"],
     "n_casters must be an integer in [1, 8], got 12"),
    (["evaluate", "--agent", "resolved-rate/true", "--env-config", "mass"],
     "--env-config: expected KEY=VALUE, got 'mass'"),
    (["evaluate", "--agent", "resolved-rate/true", "--env-config", "mass=3", "mass=4"],
     "--env-config: mass given twice"),
    (["evaluate", "--agent", "resolved-rate/true", "--env-config", "estimator=paper"],
     "agent resolved-rate/true runs with estimator oracle, not 'paper'"),
    (["evaluate", "--agent", "no/such/policy.zip"], "agent no/such/policy.zip: no such file"),
    (["compare", "--agents", "resolved-rate/true,nope"], "unknown agent 'nope'"),
    (["compare", "--agents", "resolved-rate/true,,resolved-rate/nominal"], "empty name"),
    (["compare", "--agents", "resolved-rate/true,resolved-rate/true"], "given twice"),
    (["compare", "--episodes", "-1"], "argument --episodes: must be an integer >= 1, got '-1'"),
])
def test_bad_input_is_one_line_exit_2_and_no_output(args: list[str], message: str, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    out_dir = tmp_path / "out"
    extra = ["--out", str(out_dir)] if args[0] == "compare" else []
    status, out, err = run_cli([*args, *extra], capsys)
    assert status == 2 and out == ""
    assert err.count("\n") == 1 and message in err and "Traceback" not in err
    assert err.startswith(f"active-caster {args[0]}: error: ")
    assert not out_dir.exists()


def test_out_must_be_a_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "file.txt"
    target.write_text("keep me")
    status, _, err = run_cli(["compare", "--episodes", "1", "--out", str(target)], capsys)
    assert status == 2 and "exists and is not a folder" in err
    assert target.read_text() == "keep me"
