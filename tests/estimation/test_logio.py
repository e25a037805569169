"""The on-disk formats (docs/design.md section 6): exact round trips, tolerance of what spreadsheets
write, and one clear line naming file, line and column for everything a user can get wrong."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from estimation.kinematics import CasterGeometry
from estimation.logio import (
    MIN_ENCODER_ROWS,
    CalibrationLog,
    LogFormatError,
    check_log,
    log_columns,
    read_geometry,
    read_log,
    unwrap_angles,
    write_geometry,
    write_log,
)
from estimation.simulate import SensorSpec, simulate_log

NOMINAL = np.array([[0.5, 0.3], [-0.5, 0.3], [-0.5, -0.3], [0.5, -0.3]])


@pytest.fixture(scope="module")
def log() -> CalibrationLog:
    # 2 s at 20 Hz: 41 encoder rows, a pose sample every other row (rows 0, 2, ...).
    sensors = SensorSpec(encoder_rate=20.0, pose_rate=10.0)
    return simulate_log(CasterGeometry(), NOMINAL + 0.01, duration=2.0, sensors=sensors, seed=3).log


@pytest.fixture()
def log_lines(tmp_path: Path, log: CalibrationLog) -> list[str]:
    path = tmp_path / "ok.csv"
    write_log(path, log)
    return path.read_text().splitlines()


def cells(lines: list[str], line: int) -> list[str]:
    """Cells of a 1-based file line."""
    return lines[line - 1].split(",")


def set_cell(lines: list[str], line: int, column: str, value: str) -> list[str]:
    row = cells(lines, line)
    row[cells(lines, 1).index(column)] = value
    return lines[: line - 1] + [",".join(row)] + lines[line:]


def without_pose(lines: list[str], first: int) -> list[str]:
    """File lines ``first``... with their pose cells emptied."""
    return [",".join(cells(lines, i)[:-3] + ["", "", ""]) for i in range(first, len(lines) + 1)]


def write_lines(tmp_path: Path, lines: list[str], name: str = "bad.csv") -> Path:
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def log_error(path: Path, n_casters: int | None = 4) -> str:
    with pytest.raises(LogFormatError) as info:
        read_log(path, n_casters)
    message = str(info.value)
    assert "\n" not in message, "the error must be one line"
    assert str(path) in message, "the error must name the file"
    return message


def test_log_round_trip_is_exact(tmp_path: Path, log: CalibrationLog) -> None:
    path = tmp_path / "log.csv"
    write_log(path, log)
    back = read_log(path, n_casters=4)
    assert back.t.tobytes() == log.t.tobytes()
    assert back.encoders.tobytes() == log.encoders.tobytes()
    assert np.array_equal(back.pose, log.pose, equal_nan=True)
    assert np.array_equal(back.has_pose, log.has_pose)
    assert path.read_text().splitlines()[0] == ",".join(log_columns(4))


def test_round_trip_keeps_awkward_floats(tmp_path: Path) -> None:
    t = np.cumsum(np.full(12, 0.1))  # 0.1 + 0.1 + ... is not a short decimal
    enc = np.column_stack([t * 1e-300, -t * 1e11, np.full(12, math.pi)])
    pose = np.full((12, 3), np.nan)
    pose[::5] = [1 / 3, -2e-9, -math.pi]
    path = tmp_path / "log.csv"
    write_log(path, CalibrationLog(t=t, encoders=enc, pose=pose))
    back = read_log(path)
    assert back.t.tobytes() == t.tobytes() and back.encoders.tobytes() == enc.tobytes()
    assert np.array_equal(back.pose, pose, equal_nan=True)


def test_geometry_round_trip_is_exact(tmp_path: Path) -> None:
    geometry = CasterGeometry(wheel_radius=0.1 + 0.2, link_length=1e-5, link_angle=math.pi / 7)
    nominal = np.array([[0.0, -0.0], [1 / 3, -2e16], [0.5, 0.3]])
    path = tmp_path / "g.toml"
    write_geometry(path, geometry, nominal)
    back_geometry, back_nominal = read_geometry(path)
    assert back_geometry == geometry
    assert back_nominal.tobytes() == nominal.tobytes()
    assert len(path.read_text().splitlines()) == 4


def test_reads_design_example_geometry(tmp_path: Path) -> None:
    path = tmp_path / "g.toml"
    path.write_text(
        "wheel_radius = 0.025      # r [m]\n"
        "link_length = 0.0566      # l [m], steering axis to each wheel contact\n"
        "link_angle = 0.7853982    # alpha [rad]\n"
        "nominal = [[0.5, 0.3], [-0.5, 0.3], [-0.5, -0.3], [0.5, -0.3]]   # (a_i*, b_i*) [m]\n"
    )
    geometry, nominal = read_geometry(path)
    assert geometry == CasterGeometry(0.025, 0.0566, 0.7853982)
    assert np.array_equal(nominal, NOMINAL)


def test_spreadsheet_quirks_are_accepted(tmp_path: Path, log_lines: list[str]) -> None:
    # A byte-order mark, CRLF line ends, spaces after commas, "nan" for a missing pose and a
    # trailing blank line are what spreadsheet exports and numpy.savetxt produce.
    lines = [", ".join(cells(log_lines, i)) for i in range(1, len(log_lines) + 1)]
    lines = set_cell(lines, 3, " x", "nan")
    lines = set_cell(lines, 3, " y", "nan")
    lines = set_cell(lines, 3, " Phi", "NaN")
    path = tmp_path / "excel.csv"
    path.write_bytes(("\ufeff" + "\r\n".join(lines) + "\r\n\r\n").encode("utf-8"))
    back = read_log(path, 4)
    assert back.t.shape == (len(log_lines) - 1,)
    assert not back.has_pose[1] and back.has_pose[0]


def test_n_casters_comes_from_the_header(tmp_path: Path, log_lines: list[str]) -> None:
    assert read_log(write_lines(tmp_path, log_lines), None).n_casters == 4


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        ("drop phi_2", ["line 1", "missing column 'phi_2'"]),
        ("rename theta_R_1 to speed", ["line 1", "column 6", "unknown column 'speed'"]),
        ("duplicate x", ["line 1", "duplicated column 'x'"]),
        ("swap theta_L_0 theta_R_0", ["line 1", "column 2", "out of order"]),
        ("move t last", ["line 1", "column 1", "out of order"]),
        ("only pose", ["line 1", "no caster columns"]),
    ],
)
def test_header_problems(
    tmp_path: Path, log_lines: list[str], edit: str, expected: list[str]
) -> None:
    table = [cells(log_lines, i) for i in range(1, len(log_lines) + 1)]
    header = table[0]
    words = edit.split()
    if words[0] == "drop":
        keep = [j for j, name in enumerate(header) if name != words[1]]
        table = [[row[j] for j in keep] for row in table]
    elif words[0] == "rename":
        header[header.index(words[1])] = words[3]
    elif words[0] == "duplicate":
        table = [row + [row[header.index(words[1])]] for row in table]
    elif words[0] == "swap":
        i, j = header.index(words[1]), header.index(words[2])
        for row in table:
            row[i], row[j] = row[j], row[i]
    elif words[0] == "move":
        table = [row[1:] + row[:1] for row in table]
    else:
        table = [row[-3:] for row in table]
    message = log_error(write_lines(tmp_path, [",".join(row) for row in table]), None)
    for part in expected:
        assert part in message


def test_caster_count_disagreeing_with_geometry(tmp_path: Path, log_lines: list[str]) -> None:
    message = log_error(write_lines(tmp_path, log_lines), n_casters=3)
    assert "4 casters" in message and "geometry has 3" in message


@pytest.mark.parametrize(
    ("line", "column", "value", "expected"),
    [
        (5, "theta_R_1", "12abc", ["line 5", "'theta_R_1'", "not a number: '12abc'"]),
        (7, "t", "0.2", ["line 7", "'t'", "t = 0.2", "increase"]),  # line 6 holds t = 0.2
        (8, "phi_3", "", ["line 8", "'phi_3'", "empty"]),
        (9, "theta_L_0", "nan", ["line 9", "'theta_L_0'", "empty or NaN"]),
        (10, "theta_L_2", "inf", ["line 10", "'theta_L_2'", "inf"]),
        (4, "y", "", ["line 4", "column 'y'", "partial pose"]),  # line 4: a sensor row
        (5, "Phi", "0.1", ["line 5", "column 'x'", "partial pose"]),  # line 5: no sensor sample
        (12, "x", "inf", ["line 12", "column 'x'", "finite"]),
        (3, "t", "inf", ["line 3", "'t'", "finite"]),
    ],
)
def test_cell_problems(
    tmp_path: Path, log_lines: list[str], line: int, column: str, value: str, expected: list[str]
) -> None:
    message = log_error(write_lines(tmp_path, set_cell(log_lines, line, column, value)))
    for part in expected:
        assert part in message


def test_row_with_wrong_cell_count(tmp_path: Path, log_lines: list[str]) -> None:
    lines = log_lines[:]
    lines[10] = lines[10] + ",0.5"
    message = log_error(write_lines(tmp_path, lines))
    assert "line 11" in message and "17 cells, expected 16" in message


def test_no_sensor_rows(tmp_path: Path, log_lines: list[str]) -> None:
    lines = log_lines[:1] + without_pose(log_lines, first=2)
    assert "no sensor rows" in log_error(write_lines(tmp_path, lines))


def test_single_sensor_row(tmp_path: Path, log_lines: list[str]) -> None:
    lines = log_lines[:3] + without_pose(log_lines, first=4)  # line 2 (t = 0) keeps its pose
    assert "1 sensor row, at least 2" in log_error(write_lines(tmp_path, lines))


def test_too_few_encoder_rows(tmp_path: Path, log_lines: list[str]) -> None:
    lines = log_lines[:MIN_ENCODER_ROWS]  # header + MIN_ENCODER_ROWS - 1 rows
    message = log_error(write_lines(tmp_path, lines))
    assert f"{MIN_ENCODER_ROWS - 1} encoder rows, at least {MIN_ENCODER_ROWS}" in message


@pytest.mark.parametrize(("text", "expected"), [("", "empty file"), ("\n \n", "empty file")])
def test_empty_log(tmp_path: Path, text: str, expected: str) -> None:
    path = tmp_path / "empty.csv"
    path.write_text(text)
    assert expected in log_error(path)


def test_header_only(tmp_path: Path, log_lines: list[str]) -> None:
    assert "no data rows" in log_error(write_lines(tmp_path, log_lines[:1]))


def test_missing_and_unreadable_files(tmp_path: Path) -> None:
    assert "file not found" in log_error(tmp_path / "nowhere.csv")
    assert "folder" in log_error(tmp_path)
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"t,\xff\xfe\x00")
    assert "not a UTF-8 text file" in log_error(binary)


def test_in_memory_log_errors_name_the_row(log: CalibrationLog) -> None:
    enc = log.encoders.copy()
    enc[4, 5] = np.nan
    with pytest.raises(LogFormatError, match=r"row 4, column 'phi_1'"):
        check_log(CalibrationLog(t=log.t, encoders=enc, pose=log.pose))
    with pytest.raises(LogFormatError, match="encoders"):
        check_log(CalibrationLog(t=log.t, encoders=log.encoders[:, :5], pose=log.pose))
    with pytest.raises(LogFormatError, match="encoders"):
        write_log("unused.csv", CalibrationLog(t=log.t[:-1], encoders=log.encoders, pose=log.pose))


GOOD_TOML = {
    "wheel_radius": "0.025",
    "link_length": "0.0566",
    "link_angle": "0.7853982",
    "nominal": "[[0.5, 0.3], [-0.5, 0.3]]",
}


def geometry_error(tmp_path: Path, text: str) -> str:
    path = tmp_path / "geom.toml"
    path.write_text(text)
    with pytest.raises(LogFormatError) as info:
        read_geometry(path)
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    return message


def toml(**changes: str | None) -> str:
    entries = {**GOOD_TOML, **changes}
    return "".join(f"{key} = {value}\n" for key, value in entries.items() if value is not None)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (toml(link_length="0.0566 0.1"), ["invalid TOML", "line 2"]),
        (toml() + "wheel_base = 0.3\n", ["unknown key 'wheel_base'"]),
        (toml(nominal=None), ["missing key 'nominal'"]),
        (toml(wheel_radius="-0.025"), ["wheel_radius", "positive"]),
        (toml(link_length="0"), ["link_length", "positive"]),
        (toml(wheel_radius='"0.025"'), ["wheel_radius", "number"]),
        (toml(link_angle="1.6"), ["link_angle", "(0, pi/2)"]),
        (toml(link_angle="nan"), ["link_angle", "finite"]),
        (toml(nominal="[[0.5, 0.3, 0.1]]"), ["nominal[0]", "[a, b] pair"]),
        (toml(nominal="[[0.5, 0.3], 0.4]"), ["nominal[1]", "[a, b] pair"]),
        (toml(nominal='[[0.5, "left"]]'), ["nominal[0][1]", "number"]),
        (toml(nominal="[[0.5, inf]]"), ["nominal[0][1]", "finite"]),
        (toml(nominal="[]"), ["nominal", "non-empty"]),
        (toml(nominal="0.5"), ["nominal", "non-empty list"]),
        ("", ["empty file"]),
    ],
)
def test_geometry_problems(tmp_path: Path, text: str, expected: list[str]) -> None:
    message = geometry_error(tmp_path, text)
    for part in expected:
        assert part in message


def test_geometry_file_not_found(tmp_path: Path) -> None:
    with pytest.raises(LogFormatError, match="nowhere.toml: file not found"):
        read_geometry(tmp_path / "nowhere.toml")


def test_write_geometry_refuses_bad_nominal(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"nominal\[0\]"):
        write_geometry(tmp_path / "g.toml", CasterGeometry(), [[0.5, 0.3, 0.0]])
    assert not (tmp_path / "g.toml").exists()


def test_a_truncated_header_names_its_first_missing_column(tmp_path: Path) -> None:
    """A header cut short (``t, theta_L_0``) is a missing column, not a caster-count mismatch."""
    path = tmp_path / "cut.csv"
    path.write_text("t,theta_L_0\n0,1\n")
    message = log_error(path, 4)
    assert "line 1" in message and "missing column 'theta_R_0'" in message


def test_angles_in_degrees_and_counts_read_as_radians(tmp_path: Path, log: CalibrationLog) -> None:
    pose = log.pose.copy()
    pose[:, 2] = np.degrees(pose[:, 2])
    write_log(tmp_path / "deg.csv", CalibrationLog(t=log.t, encoders=np.degrees(log.encoders),
                                                   pose=pose))
    back = read_log(tmp_path / "deg.csv", angle_unit="deg")
    np.testing.assert_allclose(back.encoders, log.encoders, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(back.pose, log.pose, rtol=1e-15, atol=1e-15)
    counts = 1000.0
    write_log(tmp_path / "counts.csv", CalibrationLog(t=log.t, encoders=log.encoders * counts / (
        2 * math.pi), pose=log.pose))
    back = read_log(tmp_path / "counts.csv", counts_per_rev=counts)
    np.testing.assert_allclose(back.encoders, log.encoders, rtol=1e-15, atol=1e-15)
    assert np.array_equal(back.pose, log.pose, equal_nan=True)  # Phi stays in its angle unit
    with pytest.raises(ValueError, match="angle_unit"):
        read_log(tmp_path / "deg.csv", angle_unit="grad")
    with pytest.raises(ValueError, match="counts_per_rev"):
        read_log(tmp_path / "counts.csv", counts_per_rev=0)


def wrapped(encoders: np.ndarray, low: float, columns: slice) -> np.ndarray:
    out = encoders.copy()
    out[:, columns] = np.mod(out[:, columns] - low, 2 * np.pi) + low
    return out


@pytest.mark.parametrize("low", [-math.pi, 0.0], ids=["[-pi, pi)", "[0, 2 pi)"])
def test_wrapped_wheel_angles_are_unwrapped_and_counted(low: float) -> None:
    run = simulate_log(CasterGeometry(), NOMINAL + 0.01, duration=20.0, seed=4)
    log = run.log
    wheels = np.r_[0:log.encoders.shape[1]]
    wheels = wheels[wheels % 3 != 2]
    enc = log.encoders.copy()
    enc[:, wheels] = wrapped(log.encoders, low, slice(None))[:, wheels]
    back, unwrapped = unwrap_angles(CalibrationLog(t=log.t, encoders=enc, pose=log.pose))
    # the same increments: the wheels' readings less their first ones
    np.testing.assert_allclose(back.encoders[:, wheels] - back.encoders[0, wheels],
                               log.encoders[:, wheels] - log.encoders[0, wheels], atol=1e-9)
    names = log_columns(4)[1:-3]
    for j in wheels:
        turns = np.floor((log.encoders[:, j] - low) / (2 * np.pi))
        assert unwrapped.get(names[j], 0) == int(np.abs(np.diff(turns)).sum())
    assert unwrapped and all(not name.startswith("phi") for name in unwrapped)


def test_a_real_jump_is_not_taken_for_a_wrap() -> None:
    log = simulate_log(CasterGeometry(), NOMINAL + 0.01, duration=5.0, seed=2).log  # 100 Hz
    enc = log.encoders.copy()
    enc[200:, 4] += 100.0  # 100 rad is 15.9 turns: 0.53 rad short of 16, no wrap
    enc[250, 7] += 2 * math.pi  # a spike of exactly one turn is a wrap there and back
    back, unwrapped = unwrap_angles(CalibrationLog(t=log.t, encoders=enc, pose=log.pose))
    np.testing.assert_array_equal(back.encoders[:, 4], enc[:, 4])
    np.testing.assert_allclose(back.encoders[:, 7], log.encoders[:, 7], atol=1e-12)
    assert unwrapped == {"theta_R_2": 2}


def test_a_declared_wrap_range_is_undone_in_steering_angles_too(log: CalibrationLog) -> None:
    span = 2 * math.pi * 1.37  # a counter that overflows every 1.37 turns
    enc = log.encoders.copy()
    spin = np.linspace(0, 2.5 * span, log.t.size)  # a link spinning round, 0.3 rad a row
    enc[:, 2] = np.mod(spin, span)
    back, unwrapped = unwrap_angles(CalibrationLog(t=log.t, encoders=enc, pose=log.pose),
                                    wrap_range=span)
    np.testing.assert_allclose(back.encoders[:, 2], spin, atol=1e-9)
    assert unwrapped["phi_0"] == 2
    with pytest.raises(ValueError, match="wrap_range"):
        unwrap_angles(log, wrap_range=-1.0)


def test_numbers_beyond_what_a_double_resolves_are_refused(tmp_path: Path,
                                                             log_lines: list[str]) -> None:
    message = log_error(write_lines(tmp_path, set_cell(log_lines, 7, "theta_R_1", "1e300")))
    assert "line 7, column 'theta_R_1'" in message and "not a joint angle" in message
    message = log_error(write_lines(tmp_path, set_cell(log_lines, 4, "y", "2e6")))
    assert "line 4, column 'y'" in message and "not a pose in metres" in message


def test_a_cell_beyond_the_csv_field_limit_is_one_line(tmp_path: Path,
                                                       log_lines: list[str]) -> None:
    message = log_error(write_lines(tmp_path, set_cell(log_lines, 5, "x", "7" * 200_000)))
    assert "line 5" in message and "unreadable CSV" in message


@pytest.mark.parametrize(("angle", "expected"), [
    ("1e-9", ["link_angle = 1e-09 rad", "wheels", "apart", "singular"]),
    ("1.57075", ["link_angle = 1.57075 rad", "offset", "singular"]),
])
def test_a_link_angle_that_makes_the_model_singular_is_named(
    tmp_path: Path, angle: str, expected: list[str]
) -> None:
    message = geometry_error(tmp_path, toml(link_angle=angle))
    for part in expected:
        assert part in message
