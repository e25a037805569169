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
from estimation.factory import DEFAULT_ESTIMATOR
from estimation.logio import CalibrationLog, read_log, write_log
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
    assert "odometry RMSE against the pose sensor (start fitted to its track): nominal" in out
    assert "the sensor's noise floor" in out
    assert "well excited" in out and "poorly excited" not in out
    assert DEFAULT_ESTIMATOR in lines[0]
    assert "unwrapped" not in out and "left out" not in out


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
    # judged fairly: the example's positions are right, so its odometry is the sensor's floor
    assert doc["odometry_rmse"]["estimated"] <= 1.2 * doc["odometry_rmse"]["noise_floor"]
    assert doc["rejected"] == {"encoders": [], "poses": []} and doc["unwrapped"] == {}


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


@pytest.mark.slow  # two fresh interpreters
def test_installed_script_runs(tmp_path: Path) -> None:
    script = Path(sys.executable).with_name("active-caster")
    assert script.exists(), "the project must be installed (pip install -e .)"
    env = {**os.environ, "MPLBACKEND": "Agg"}
    done = subprocess.run([str(script), "calibrate", "--example", "--json", "--plot",
                           str(tmp_path / "c.svg")], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=300)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["estimator"] == DEFAULT_ESTIMATOR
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


def log_from(tmp: Path, change: Callable[[CalibrationLog], CalibrationLog],
             geometry: Path = EXAMPLE_GEOMETRY) -> list[str]:
    """The example log changed as numbers (its angles in radians), written back."""
    path = tmp / "run.csv"
    write_log(path, change(read_log(EXAMPLE_LOG)))
    return [str(path), "--geometry", str(geometry)]


def scaled(joints: float = 1.0, heading: float = 1.0, position: float = 1.0, time: float = 1.0
           ) -> Callable[[CalibrationLog], CalibrationLog]:
    def change(log: CalibrationLog) -> CalibrationLog:
        pose = log.pose.copy()
        pose[:, :2] *= position
        pose[:, 2] *= heading
        return CalibrationLog(t=log.t * time, encoders=log.encoders * joints, pose=pose)

    return change


def swapped(*casters: int) -> Callable[[CalibrationLog], CalibrationLog]:
    def change(log: CalibrationLog) -> CalibrationLog:
        enc = log.encoders.copy()
        for i in casters:
            enc[:, [3 * i, 3 * i + 1]] = log.encoders[:, [3 * i + 1, 3 * i]]
        return CalibrationLog(t=log.t, encoders=enc, pose=log.pose)

    return change


def reordered(i: int, j: int) -> Callable[[CalibrationLog], CalibrationLog]:
    def change(log: CalibrationLog) -> CalibrationLog:
        enc = log.encoders.copy()
        enc[:, 3 * i:3 * i + 3], enc[:, 3 * j:3 * j + 3] = (log.encoders[:, 3 * j:3 * j + 3],
                                                            log.encoders[:, 3 * i:3 * i + 3])
        return CalibrationLog(t=log.t, encoders=enc, pose=log.pose)

    return change


def in_counts(log: CalibrationLog) -> CalibrationLog:
    return CalibrationLog(t=log.t, encoders=np.round(log.encoders * 4096 / (2 * np.pi)),
                          pose=log.pose)


def faulty(kind: str) -> Callable[[CalibrationLog], CalibrationLog]:
    from estimation.faults import inject_fault

    return lambda log: inject_fault(log, kind, caster=2, start=12.0)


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
    "cell over the CSV field limit": (lambda d: log_with(d, set_cell(9, "x", "1" * 140_000)),
                                      ["run.csv", "line 9", "unreadable CSV", "field limit"]),
    "huge encoder value": (lambda d: log_with(d, set_cell(20, "theta_R_1", "1e300")),
                           ["run.csv", "line 20", "'theta_R_1'", "1e+300 rad",
                            "not a joint angle"]),
    "huge position": (lambda d: log_with(d, set_cell(12, "x", "-1e300")),
                      ["run.csv", "line 12", "'x'", "not a pose in metres"]),
    "tiny link angle": (lambda d: geometry_with(d, geometry_text(link_angle="1e-9")),
                        ["geom.toml", "link_angle = 1e-09 rad", "singular"]),
    "link angle near pi/2": (lambda d: geometry_with(d, geometry_text(link_angle="1.5707963")),
                             ["geom.toml", "link_angle", "offset", "singular"]),
    "angles in degrees": (lambda d: log_from(d, scaled(joints=180 / np.pi, heading=180 / np.pi)),
                          ["angles look like degrees", "--angle-unit deg", "travel 59.3x"]),
    "Phi in degrees": (lambda d: log_from(d, scaled(heading=180 / np.pi)),
                       ["Phi looks like degrees"]),
    "radians read as degrees": (lambda d: [*log_from(d, scaled()), "--angle-unit", "deg"],
                                ["look like radians, not degrees"]),
    "raw counts": (lambda d: log_from(d, in_counts),
                   ["raw encoder counts", "about 41", "--counts-per-rev"]),
    "x, y in millimetres": (lambda d: log_from(d, scaled(position=1000.0)),
                            ["x and y look like millimetres", "0.00122x"]),
    "wheel radius in millimetres": (lambda d: geometry_with(d, geometry_text(wheel_radius="25")),
                                    ["wheel_radius = 25 m does not fit", "1e+03x",
                                     "about 0.0249 m"]),
    "wheel radius twice": (lambda d: geometry_with(d, geometry_text(wheel_radius="0.05")),
                           ["wheel_radius = 0.05 m", "2x", "about 0.0249 m"]),
    "swapped wheel columns": (lambda d: log_from(d, swapped(1)),
                              ["theta_L and theta_R columns of caster 1 look swapped"]),
    "every caster's wheel columns swapped": (lambda d: log_from(d, swapped(0, 1, 2, 3)),
                                             ["every caster's theta_L and theta_R"]),
    "caster columns out of order": (lambda d: log_from(d, reordered(0, 2)),
                                    ["do not follow the geometry's nominal order", "caster 0",
                                     "caster 2's nominal (-0.5, -0.3) m"]),
    "nominal in millimetres": (lambda d: geometry_with(d, geometry_text(
        nominal="[[500, 300], [-500, 300], [-500, -300], [500, -300]]")),
                               ["nominal positions look like millimetres", "1166 m"]),
    "t in milliseconds": (lambda d: log_from(d, scaled(time=1000.0)),
                          ["t looks like milliseconds", "20 apart"]),
    "pose latency beyond the log": (lambda d: ["--example", "--pose-latency", "1000"],
                                    ["pose latency of 1000 s", "every pose sample", "30 s"]),
    "encoder fault given to paper": (lambda d: [*log_from(d, faulty("step")), "--estimator",
                                                "paper"],
                                     ["caster 2's encoders disagree", "t = 11.9", "paper",
                                      "cannot leave"]),
    "counts per rev not positive": (lambda d: ["--example", "--counts-per-rev", "0"],
                                    ["--counts-per-rev must be a positive number"]),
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


def test_an_unknown_angle_unit_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    status = main(["calibrate", "--example", "--angle-unit", "grad"])
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and "--angle-unit" in err


def calibrated(args: list[str], capsys: pytest.CaptureFixture[str]) -> dict:
    status, out, err = run_cli([*args, "--json"], capsys)
    assert status == 0 and err == "", err
    return json.loads(out)


def largest_error(doc: dict) -> float:
    truth = np.array(example_truth()["true_positions"])
    return float(np.linalg.norm(np.array(doc["positions"]) - truth, axis=1).max())


@pytest.mark.parametrize("low", [-np.pi, 0.0], ids=["[-pi, pi)", "[0, 2 pi)"])
def test_wrapped_angles_calibrate_as_the_unwrapped_log(
    low: float, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    clean = calibrated(["--example"], capsys)

    def wrap(log: CalibrationLog) -> CalibrationLog:
        return CalibrationLog(t=log.t, encoders=np.mod(log.encoders - low, 2 * np.pi) + low,
                              pose=log.pose)

    args = log_from(tmp_path, wrap)
    doc = calibrated(args, capsys)
    assert largest_error(doc) <= 1.1 * largest_error(clean)
    assert doc["odometry_rmse"]["estimated"] <= 1.1 * clean["odometry_rmse"]["estimated"]
    # every wheel column wrapped; the steering angles are used through wrapped differences
    enc = read_log(EXAMPLE_LOG).encoders
    for i in range(4):
        for side, j in (("L", 3 * i), ("R", 3 * i + 1)):
            turns = np.floor((enc[:, j] - low) / (2 * np.pi))
            assert doc["unwrapped"][f"theta_{side}_{i}"] == int(np.abs(np.diff(turns)).sum())
    assert not any(name.startswith("phi") for name in doc["unwrapped"])
    status, out, _ = run_cli(args, capsys)
    assert status == 0 and "wrapped angles unwrapped: theta_L_0 (" in out


def test_a_log_in_degrees_or_counts_reads_as_the_log_in_radians(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    clean = np.array(calibrated(["--example"], capsys)["positions"])
    degrees = log_from(tmp_path, scaled(joints=180 / np.pi, heading=180 / np.pi))
    positions = np.array(calibrated([*degrees, "--angle-unit", "deg"], capsys)["positions"])
    np.testing.assert_allclose(positions, clean, atol=1e-9)
    counts = log_from(tmp_path, in_counts)
    positions = np.array(calibrated([*counts, "--counts-per-rev", "4096"], capsys)["positions"])
    np.testing.assert_allclose(positions, clean, atol=1e-9)


def test_a_counter_that_wraps_at_a_declared_range_is_unwrapped(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    clean = calibrated(["--example"], capsys)
    span = 50_000  # [counts] not a whole number of turns of a 4096-count encoder

    def wrapped_counts(log: CalibrationLog) -> CalibrationLog:
        counts = in_counts(log).encoders
        counts[:, 0::3] = np.mod(counts[:, 0::3], span)
        counts[:, 1::3] = np.mod(counts[:, 1::3], span)
        return CalibrationLog(t=log.t, encoders=counts, pose=log.pose)

    args = [*log_from(tmp_path, wrapped_counts), "--counts-per-rev", "4096"]
    doc = calibrated([*args, "--wrap-range", str(span)], capsys)
    np.testing.assert_allclose(doc["positions"], clean["positions"], atol=1e-9)
    assert sum(doc["unwrapped"].values()) > 0
    status, _, err = run_cli(args, capsys)  # undeclared, the wraps are faults to every caster
    assert status == 2 and err.count("\n") == 1


def test_what_the_estimator_left_out_is_reported(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = log_from(tmp_path, faulty("slip"))
    clean = calibrated(["--example"], capsys)
    doc = calibrated(args, capsys)
    assert largest_error(doc) <= 3 * largest_error(clean)
    spans = doc["rejected"]["encoders"]
    assert spans and {span["caster"] for span in spans} == {2}
    # the wheel read half its rolling from 12 s for 3 s (example rows at 50 Hz)
    assert min(span["start"] for span in spans) <= 12.0 <= max(span["end"] for span in spans)
    status, out, _ = run_cli(args, capsys)
    assert status == 0 and "left out: caster 2's encoders from t = " in out
    assert "warning: encoders left out on caster 2" in out
