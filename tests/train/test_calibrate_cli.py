"""``active-caster calibrate``: the report a user reads, the JSON a script reads, the figure, and
one clear line with exit status 2 (no traceback, no output file) for every bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from estimation.data import example_paths, example_truth
from train.cli import main

EXAMPLE_LOG, EXAMPLE_GEOMETRY = example_paths()
LOG_LINES = EXAMPLE_LOG.read_text().splitlines()
GEOMETRY_TEXT = EXAMPLE_GEOMETRY.read_text()
HEADER = LOG_LINES[0].split(",")


def run_cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    status = main(["calibrate", *args])
    out, err = capsys.readouterr()
    return status, out, err


def test_example_report(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, err = run_cli(["--example"], capsys)
    assert status == 0 and err == ""
    lines = out.splitlines()
    table = lines[lines.index("") + 1: lines.index("") + 6]
    assert table[0].split()[:3] == ["caster", "nominal", "a"]
    # Aligned: every row of the table has the same width, one row per caster.
    assert len({len(line) for line in table}) == 1
    assert [line.split()[0] for line in table[1:]] == ["0", "1", "2", "3"]
    assert "odometry RMSE against the pose sensor: nominal" in out
    assert "well excited" in out and "poorly excited" not in out
    assert "coupled" in lines[0]


def test_json_is_one_object_matching_the_truth(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, err = run_cli(["--example", "--json"], capsys)
    assert status == 0 and err == ""
    doc = json.loads(out)  # the whole of stdout is the one object
    assert list(doc)[:6] == ["estimator", "positions", "position_std", "delta", "odometry_rmse",
                             "excitation"]
    truth = np.array(example_truth()["true_positions"])
    positions, std = np.array(doc["positions"]), np.array(doc["position_std"])
    # The example's placement error is up to 4 cm; a calibration is only useful if it lands within
    # its own stated uncertainty (5 sigma, so a consistent filter fails once in ~10^6 coordinates;
    # 1 mm covers the encoders' floor quantisation bias the filter does not model).
    assert np.all(np.abs(positions - truth) < 5 * std + 1e-3)
    assert doc["odometry_rmse"]["estimated"] < doc["odometry_rmse"]["nominal"]


def late_example(tmp_path: Path, rows: int = 3) -> Path:
    """The example log with its samples written ``rows`` rows (20 ms each) after their capture,
    as a sensor with that latency logs them."""
    pose_columns = [HEADER.index(c) for c in ("x", "y", "Phi")]
    table = [line.split(",") for line in LOG_LINES]
    late = [row[:] for row in table]
    for k in range(1, len(table)):
        for j in pose_columns:
            late[k][j] = table[k - rows][j] if k > rows else ""
    path = tmp_path / "late.csv"
    path.write_text("\n".join(",".join(row) for row in late) + "\n")
    return path


def test_a_late_pose_sensor_is_calibrated_at_its_capture_times(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    truth = np.array(example_truth()["true_positions"])
    args = [str(late_example(tmp_path)), "--geometry", str(EXAMPLE_GEOMETRY), "--json"]
    status, out, _ = run_cli([*args, "--pose-latency", "0.06"], capsys)
    doc = json.loads(out)
    error = np.abs(np.array(doc["positions"]) - truth)
    assert status == 0 and np.all(error < 5 * np.array(doc["position_std"]) + 1e-3)
    assert doc["pose_latency"] == 0.06 and doc["pose_latency_std"] is None
    _, naive, _ = run_cli(args, capsys)
    assert np.abs(np.array(json.loads(naive)["positions"]) - truth).max() > 2 * error.max()
    # the last 3 rows' samples would arrive after the log and are not in it; none was captured
    # before its first row
    assert not any("left out" in w for w in doc["warnings"])


def test_the_latency_can_be_estimated_from_the_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = late_example(tmp_path)
    status, out, _ = run_cli([str(path), "--geometry", str(EXAMPLE_GEOMETRY), "--json",
                              "--pose-latency", "auto"], capsys)
    doc = json.loads(out)
    assert status == 0 and 0 < doc["pose_latency_std"] < 0.003
    assert abs(doc["pose_latency"] - 0.06) <= 4 * doc["pose_latency_std"]
    truth = np.array(example_truth()["true_positions"])
    assert np.all(np.abs(np.array(doc["positions"]) - truth)
                  < 5 * np.array(doc["position_std"]) + 1e-3)
    status, out, _ = run_cli([str(path), "--geometry", str(EXAMPLE_GEOMETRY),
                              "--pose-latency", "AUTO"], capsys)
    assert status == 0 and "ms, estimated from the log's headings" in out


def test_auto_latency_refuses_a_log_that_cannot_tell(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # a steady half circle: a delay looks like a heading offset
    from estimation.kinematics import CasterGeometry
    from estimation.logio import write_log
    from estimation.simulate import simulate_log

    run = simulate_log(CasterGeometry(), np.array(example_truth()["true_positions"]),
                       duration=30.0, trajectory="semicircle", seed=0)
    write_log(tmp_path / "arc.csv", run.log)
    status, out, err = run_cli([str(tmp_path / "arc.csv"), "--geometry", str(EXAMPLE_GEOMETRY),
                                "--pose-latency", "auto"], capsys)
    assert status == 2 and out == "" and err.count("\n") == 1
    assert "cannot tell its pose latency" in err and "yaw rate must change" in err


def test_plot_is_written_atomically(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out_png = tmp_path / "calibration.png"
    status, out, _ = run_cli([str(EXAMPLE_LOG), "--geometry", str(EXAMPLE_GEOMETRY), "--plot",
                              str(out_png), "--estimator", "coupled"], capsys)
    assert status == 0 and f"figure: {out_png}" in out
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.png"]  # no temp left


def test_installed_script_runs(tmp_path: Path) -> None:
    script = Path(sys.executable).with_name("active-caster")
    assert script.exists(), "the project must be installed (pip install -e .)"
    env = {**os.environ, "MPLBACKEND": "Agg"}
    done = subprocess.run([str(script), "calibrate", "--example", "--json", "--plot",
                           str(tmp_path / "c.svg")], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=300)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["estimator"] == "coupled"
    assert b"<svg" in (tmp_path / "c.svg").read_bytes()[:400]
    bad = subprocess.run([str(script), "calibrate", str(tmp_path / "none.csv"), "--geometry",
                          str(EXAMPLE_GEOMETRY)], capture_output=True, text=True, env=env,
                         timeout=300)
    assert bad.returncode == 2 and bad.stdout == ""
    assert bad.stderr.count("\n") == 1 and "Traceback" not in bad.stderr
    assert "none.csv: file not found" in bad.stderr


# ---- bad input: each case writes its files into a folder and returns the arguments ----------


def log_with(tmp: Path, edit: Callable[[list[list[str]]], None]) -> list[str]:
    """A copy of the example log, edited as a table of cells (row 0 is the header, line 1)."""
    table = [line.split(",") for line in LOG_LINES]
    edit(table)
    path = tmp / "run.csv"
    path.write_text("\n".join(",".join(row) for row in table) + "\n")
    return [str(path), "--geometry", str(EXAMPLE_GEOMETRY)]


def geometry_with(tmp: Path, text: str) -> list[str]:
    path = tmp / "geom.toml"
    path.write_text(text)
    return [str(EXAMPLE_LOG), "--geometry", str(path)]


def set_cell(line: int, column: str, value: str) -> Callable[[list[list[str]]], None]:
    def edit(table: list[list[str]]) -> None:
        table[line - 1][HEADER.index(column)] = value

    return edit


def drop_column(name: str) -> Callable[[list[list[str]]], None]:
    def edit(table: list[list[str]]) -> None:
        j = HEADER.index(name)
        for row in table:
            del row[j]

    return edit


def rename_column(name: str, new: str) -> Callable[[list[list[str]]], None]:
    def edit(table: list[list[str]]) -> None:
        table[0][HEADER.index(name)] = new

    return edit


def keep_rows(rows: slice) -> Callable[[list[list[str]]], None]:
    def edit(table: list[list[str]]) -> None:
        table[:] = table[:1] + table[1:][rows]

    return edit


def blank_pose(table: list[list[str]]) -> None:
    for row in table[1:]:
        row[-3:] = ["", "", ""]


def first_rows_one_pose(table: list[list[str]]) -> None:
    """Keep the first 12 log rows (enough encoder rows), with only row 0's pose sample."""
    table[:] = table[:13]
    for row in table[2:]:
        row[-3:] = ["", "", ""]


def swap_first_two(table: list[list[str]]) -> None:
    for row in table:
        row[1], row[2] = row[2], row[1]


def geometry_text(**changes: str) -> str:
    lines = []
    for line in GEOMETRY_TEXT.splitlines():
        key = line.split("=")[0].strip()
        lines.append(f"{key} = {changes[key]}" if key in changes else line)
    return "\n".join(lines) + "\n"


# Line numbers are 1-based lines of the file: the header is line 1, log row k is line k + 2.
# Example rows at 50 Hz with a 10 Hz sensor: lines 2, 7, 12, ... hold pose samples.
BAD_INPUTS: dict[str, tuple[Callable[[Path], list[str]], list[str]]] = {
    "missing column": (lambda d: log_with(d, drop_column("phi_2")),
                       ["run.csv", "line 1", "missing column 'phi_2'"]),
    "unknown column": (lambda d: log_with(d, rename_column("phi_2", "steer_2")),
                       ["run.csv", "line 1", "column 10", "unknown column 'steer_2'"]),
    "duplicated column": (lambda d: log_with(d, rename_column("theta_L_3", "theta_L_0")),
                          ["run.csv", "line 1", "column 11", "duplicated column 'theta_L_0'"]),
    "caster count": (lambda d: geometry_with(d, geometry_text(nominal="[[0.5, 0.3], [0.5, 0]]")),
                     ["example_log.csv", "line 1", "4 casters", "geometry has 2"]),
    "column order": (lambda d: log_with(d, swap_first_two),
                     ["run.csv", "line 1", "column 2", "out of order"]),
    "non-numeric cell": (lambda d: log_with(d, set_cell(40, "theta_R_2", "1;5")),
                         ["run.csv", "line 40", "'theta_R_2'", "not a number: '1;5'"]),
    "t not increasing": (lambda d: log_with(d, set_cell(30, "t", "0.5")),
                         ["run.csv", "line 30", "'t'", "t = 0.5", "increase"]),
    "empty encoder cell": (lambda d: log_with(d, set_cell(25, "phi_1", "")),
                           ["run.csv", "line 25", "'phi_1'", "empty"]),
    "NaN encoder cell": (lambda d: log_with(d, set_cell(26, "theta_L_3", "NaN")),
                         ["run.csv", "line 26", "'theta_L_3'", "NaN"]),
    "partial pose": (lambda d: log_with(d, set_cell(12, "y", "")),
                     ["run.csv", "line 12", "column 'y'", "partial pose"]),
    "no sensor rows": (lambda d: log_with(d, blank_pose), ["run.csv", "no sensor rows"]),
    "too short": (lambda d: log_with(d, keep_rows(slice(0, 9))),
                  ["run.csv", "9 encoder rows", "at least 10"]),
    "one sensor row": (lambda d: log_with(d, first_rows_one_pose), ["run.csv", "1 sensor row",
                                                                     "at least 2"]),
    "empty log": (lambda d: log_with(d, lambda table: table.clear()), ["run.csv", "empty file"]),
    "log not found": (lambda d: [str(d / "run.csv"), "--geometry", str(EXAMPLE_GEOMETRY)],
                      ["run.csv: file not found"]),
    "invalid TOML": (lambda d: geometry_with(d, geometry_text(link_length="0.0566 m")),
                     ["geom.toml", "invalid TOML", "line 2"]),
    "unknown geometry key": (lambda d: geometry_with(d, GEOMETRY_TEXT + "track = 0.04\n"),
                             ["geom.toml", "unknown key 'track'"]),
    "negative size": (lambda d: geometry_with(d, geometry_text(wheel_radius="-0.025")),
                      ["geom.toml", "wheel_radius", "positive"]),
    "link angle": (lambda d: geometry_with(d, geometry_text(link_angle="1.5708")),
                   ["geom.toml", "link_angle", "(0, pi/2)"]),
    "nominal not N x 2": (lambda d: geometry_with(d, geometry_text(nominal="[[0.5, 0.3, 0.0]]")),
                          ["geom.toml", "nominal[0]", "[a, b] pair"]),
    "nominal not numeric": (lambda d: geometry_with(d, geometry_text(nominal='[["a", 0.3]]')),
                            ["geom.toml", "nominal[0][0]", "number"]),
    "empty geometry": (lambda d: geometry_with(d, ""), ["geom.toml", "empty file"]),
    "geometry not found": (lambda d: [str(EXAMPLE_LOG), "--geometry", str(d / "g.toml")],
                           ["g.toml: file not found"]),
    "no log": (lambda d: ["--geometry", str(EXAMPLE_GEOMETRY)], ["LOG.csv", "--example"]),
    "no geometry": (lambda d: [str(EXAMPLE_LOG)], ["--geometry GEOM.toml is required"]),
    "example and log": (lambda d: ["--example", str(EXAMPLE_LOG)], ["--example", "no LOG"]),
    "unknown estimator": (lambda d: ["--example", "--estimator", "kalman"],
                          ["--estimator must be one of", "coupled", "'kalman'"]),
    "plot folder missing": (lambda d: ["--example", "--plot", str(d / "nowhere" / "c.png")],
                            ["--plot", "nowhere", "does not exist"]),
    "negative latency": (lambda d: ["--example", "--pose-latency", "-0.05"],
                         ["--pose-latency must be", ">= 0", "'-0.05'"]),
    "infinite latency": (lambda d: ["--example", "--pose-latency", "inf"],
                         ["--pose-latency must be", "finite", "'inf'"]),
    "latency not a number": (lambda d: ["--example", "--pose-latency", "60ms"],
                             ["--pose-latency must be", "or 'auto'", "'60ms'"]),
    "plot format": (lambda d: ["--example", "--plot", str(d / "c.xyz")],
                    ["--plot", "unknown image format '.xyz'"]),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_is_one_line_and_exit_2(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    make, expected = BAD_INPUTS[case]
    inputs = tmp_path / "in"
    inputs.mkdir()
    args = make(inputs)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    plot_args = [] if "--plot" in args else ["--plot", str(out_dir / "c.png")]
    status, out, err = run_cli([*args, *plot_args, "--json"], capsys)
    assert status == 2
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("active-caster calibrate: error: ")
    assert "Traceback" not in err
    for part in expected:
        assert part in err, (part, err)
    assert list(out_dir.iterdir()) == [], "no output file may be left behind"
