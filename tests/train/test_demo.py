"""``active-caster demo``: the report a newcomer sees first, its numbers, and bad ``--out``."""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from agents.registry import agent_names
from estimation.factory import estimator_names
from estimation.simulate import SensorSpec
from train import demo
from train.bench.estimators import ADVANTAGE_TARGET
from train.cli import main
from train.demo.report import FIGURES

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """One ``demo --quick`` run: its folder, report text, summary and the streams it printed."""
    out = tmp_path_factory.mktemp("demo") / "report"  # not there yet: demo creates it
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        status = main(["demo", "--out", str(out), "--quick"])
    assert status == 0, stderr.getvalue()
    report = (out / demo.REPORT).read_text()
    summary = json.loads((out / demo.SUMMARY).read_text())
    return out, report, summary, stdout.getvalue(), stderr.getvalue()


@pytest.mark.slow
def test_quick_demo_writes_the_report_and_its_figures(quick):
    out, report, summary, stdout, stderr = quick
    assert str(out / demo.REPORT) in stdout  # it says where
    assert "4/4 controllers" in stderr  # the progress bar, one step per part
    for name in FIGURES.values():
        assert (out / name).read_bytes()[:8] == PNG_MAGIC
        assert f"]({name})" in report  # every figure is shown in the report
    assert not list(out.glob(".*.tmp"))  # no temporary file left behind
    for heading in ("## 1. The paper's simulation", "## 2. The paper's experiment",
                    "## 3. Estimators side by side", "## 4. Controllers"):
        assert heading in report
    assert f"`active-caster demo --out {out} --quick`" in report  # how to regenerate
    assert summary["command"] == f"active-caster demo --out {out} --quick"


@pytest.mark.slow
def test_every_number_is_finite(quick):
    _, report, summary, _, _ = quick
    assert not re.search(r"\b(nan|inf)\b", report, re.IGNORECASE)
    # JSON null stands for NaN: allowed only where a value may not exist (an offline estimator
    # has no snapshot at every check time; no time to goal without a success; no NEES for the
    # fixed positions of resolved-rate/true and /nominal, which claim no std)
    missing = [path for path, value in _leaves(summary) if value is None]
    allowed = re.compile(r"estimators/rms_error_at/batch/|/mean_time_to_goal$"
                         r"|/final_estimator_nees$")
    assert all(allowed.search(path) for path in missing), missing
    numbers = [v for _, v in _leaves(summary) if isinstance(v, float)]
    assert numbers and all(math.isfinite(v) for v in numbers)


@pytest.mark.slow
def test_paper_case_default_estimator_finds_the_papers_delta(quick):
    _, report, summary, _, _ = quick
    part = summary["paper_simulation"]
    nominal = np.array(part["nominal"])
    crlb = np.array(part["crlb_std"])
    # The bound is physics: ~300 pose samples of 5 mm over a turning path pin every coordinate far
    # below one sample's noise; a bound above it would make the tolerance below meaningless.
    assert np.all(crlb > 0) and np.all(crlb < SensorSpec().pose_position_std)
    # 4 Cramer-Rao standard deviations of each coordinate, over that nominal coordinate: the
    # chance that an efficient estimator's delta falls outside is ~6e-5 per coordinate.
    tolerance = 4.0 * crlb / np.abs(nominal)
    delta = np.array(part["estimators"][part["default_estimator"]]["delta"])
    assert np.all(np.abs(delta - part["delta_true"]) <= tolerance)
    assert part["default_within_tolerance"]
    for value in delta.ravel():  # the report shows them
        assert f"{value:.4f}" in report


@pytest.mark.slow
def test_experiment_estimate_beats_the_nominal_layout(quick):
    _, report, summary, _, _ = quick
    part = summary["experiment"]
    default = summary["paper_simulation"]["default_estimator"]
    error = np.array(part["estimators"][default]["error"])
    assert np.all(error < np.array(part["nominal_error"]))  # every caster closer to the truth
    rmse = part["odometry_rmse"]
    assert rmse[default] < rmse["nominal"]  # Fig. 11 beats Fig. 10
    assert f"{1e3 * rmse[default]:.1f}" in report and f"{1e3 * rmse['nominal']:.1f}" in report


@pytest.mark.slow
def test_estimators_side_by_side(quick):
    _, report, summary, _, _ = quick
    part = summary["estimators"]
    assert set(part["final_rms"]) == set(estimator_names())
    # the project's headline: the default estimator is at least ADVANTAGE_TARGET x the paper's
    assert part["final_rms"]["coupled"] * ADVANTAGE_TARGET <= part["final_rms"]["paper"]
    assert all(v > 0 for v in part["crlb_rms_at"].values())
    assert "| Cramer-Rao bound |" in report


@pytest.mark.slow
def test_every_registered_controller_is_compared(quick):
    _, report, summary, _, _ = quick
    agents = summary["controllers"]["agents"]
    assert list(agents) == list(agent_names(controllers=True))
    for name, metrics in agents.items():
        assert f"| {name} |" in report
        assert 0.0 <= metrics["success_rate"] <= 1.0


def test_out_is_a_file(tmp_path, capsys):
    target = tmp_path / "taken"
    target.write_text("keep me")
    assert main(["demo", "--out", str(target), "--quick"]) == 2
    _assert_one_line_error(capsys, "not a folder")
    assert target.read_text() == "keep me"


def test_out_under_a_file(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    assert main(["demo", "--out", str(tmp_path / "file" / "sub"), "--quick"]) == 2
    _assert_one_line_error(capsys, "is a file")


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux /proc")
def test_out_not_writable(capsys):
    # /proc refuses new files even to root (a chmod-ed folder would not stop root)
    assert main(["demo", "--out", "/proc/demo-report", "--quick"]) == 2
    _assert_one_line_error(capsys, "cannot write")


def test_a_failing_part_leaves_nothing(tmp_path, capsys, monkeypatch):
    def fail(*_args):
        raise ValueError("the world refused")

    monkeypatch.setattr(demo, "paper_simulation", lambda settings: object())
    monkeypatch.setattr(demo, "experiment", fail)
    out = tmp_path / "report"
    assert main(["demo", "--out", str(out), "--quick"]) == 2
    _assert_one_line_error(capsys, "the world refused", after_progress=True)
    assert not out.exists()


def _assert_one_line_error(capsys, words: str, after_progress: bool = False) -> None:
    """The error is the last line of stderr, and the only one unless the progress bar ran."""
    err = capsys.readouterr().err.strip().splitlines()
    assert err and err[-1].startswith("active-caster demo: error:") and words in err[-1]
    assert after_progress or len(err) == 1
    assert "Traceback" not in "\n".join(err)


def _leaves(value, path=""):
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _leaves(item, f"{path}/{key}")
    elif isinstance(value, list):
        for k, item in enumerate(value):
            yield from _leaves(item, f"{path}/{k}")
    else:
        yield path, value
