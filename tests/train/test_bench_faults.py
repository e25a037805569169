"""``active-caster bench faults``: what it reports and how it judges the targets."""

from __future__ import annotations

import json

import pytest

from train import cli
from train.bench.faults import NEES_TARGET, RATIO_TARGET, format_report, run_fault_bench


@pytest.fixture(scope="module")
def summary():
    return run_fault_bench(seeds=[1], n_casters=3, duration=20.0)


def test_every_fault_and_estimator_is_judged(summary):
    from estimation.factory import estimator_names
    from estimation.faults import FAULTS

    names = estimator_names()
    assert list(summary["faults"]) == list(FAULTS)
    for row in summary["faults"].values():
        assert list(row) == list(names)
        for cell in row.values():
            refused = cell["refused"]
            survived = cell["worst_ratio"] is None or (
                cell["worst_ratio"] <= RATIO_TARGET and cell["nees_per_dof"] <= NEES_TARGET)
            assert cell["passed"] == (survived and all(r["names_the_fault"] for r in refused))
    # the paper's filter uses every reading: it refuses every faulty log, naming the fault
    for kind, row in summary["faults"].items():
        paper = row["paper"]
        assert paper["ratio"] == [None] and paper["refused"][0]["names_the_fault"], kind
    assert len(summary["checks"]) == len(FAULTS) * len(names)


def test_the_report_prints_the_table_the_checks_and_the_command(summary):
    text = format_report(summary)
    assert "fault" in text.splitlines()[2] and "clean" in text
    assert sum(line.startswith(("PASS", "FAIL")) for line in text.splitlines()) == len(
        summary["checks"])
    assert text.rstrip().endswith(summary["command"])
    assert summary["command"] == ("active-caster bench faults --seeds 1 --casters 3 "
                                  "--duration 20")


def test_the_command_line_writes_its_json(tmp_path, capsys):
    out = tmp_path / "faults.json"
    status = cli.main(["bench", "faults", "--seeds", "2", "--casters", "3", "--duration", "20",
                       "--quick", "--json", str(out)])
    data = json.loads(out.read_text())
    assert status == (0 if all(c["passed"] for c in data["checks"]) else 1)
    assert "reproduce: active-caster bench faults" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["--casters", "0"], "--casters"),
    (["--duration", "10"], "--duration"),
])
def test_bad_options_are_one_line_errors(argv, message, capsys):
    assert cli.main(["bench", "faults", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
