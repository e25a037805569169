"""``active-caster bench faults``: what it reports and how it judges the targets."""

from __future__ import annotations

import contextlib
import io
import json

import pytest

from train import cli
from train.bench import faults
from train.bench.faults import NEES_TARGET, RATIO_TARGET, format_report


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """One ``bench faults`` run from the command line (``--quick`` keeps the first seed; 3
    casters, 20 s logs): its exit status, what it printed and the JSON it wrote."""
    out = tmp_path_factory.mktemp("faults") / "faults.json"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = cli.main(["bench", "faults", "--seeds", "1", "2", "--quick", "--casters", "3",
                           "--duration", "20", "--json", str(out)])
    return status, printed.getvalue(), json.loads(out.read_text())


def test_every_fault_and_estimator_is_judged(bench):
    from estimation.factory import estimator_names
    from estimation.faults import FAULTS

    _, _, summary = bench
    assert summary["config"]["seeds"] == [1]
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


def test_the_report_prints_the_table_the_checks_and_the_command(bench):
    _, printed, summary = bench
    text = format_report(summary)
    assert printed == text + "\n"  # the report of the JSON it wrote
    assert "fault" in text.splitlines()[2] and "clean" in text
    assert sum(line.startswith(("PASS", "FAIL")) for line in text.splitlines()) == len(
        summary["checks"])
    assert text.rstrip().endswith(summary["command"])
    assert summary["command"] == ("active-caster bench faults --seeds 1 --casters 3 "
                                  "--duration 20 --quick")
    assert "reproduce: active-caster bench faults" in printed


def test_every_estimator_meets_its_target_under_every_fault(bench):
    status, _, summary = bench
    assert [c["name"] for c in summary["checks"] if not c["passed"]] == []
    assert status == 0


def test_a_failed_check_makes_the_exit_status_1(monkeypatch, bench, capsys):
    _, _, summary = bench
    failed = {**summary, "checks": [{**summary["checks"][0], "passed": False},
                                    *summary["checks"][1:]]}
    monkeypatch.setattr(faults, "run_fault_bench", lambda **_: failed)
    assert cli.main(["bench", "faults"]) == 1
    assert "FAIL" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["--casters", "0"], "--casters"),
    (["--duration", "10"], "--duration"),
])
def test_bad_options_are_one_line_errors(argv, message, capsys):
    assert cli.main(["bench", "faults", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
