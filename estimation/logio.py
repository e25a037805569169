"""Calibration logs and geometry files: the on-disk formats of docs/design.md section 6.

Calibration log (CSV, one header row, one row per encoder sample)::

    t,theta_L_0,theta_R_0,phi_0,...,theta_L_{N-1},theta_R_{N-1},phi_{N-1},x,y,Phi

``t`` [s] strictly increasing; wheel angles accumulated [rad]; link angles [rad]; ``x, y, Phi``
the external pose sensor [m, m, rad], empty (or ``nan``) in rows without a sensor sample.

Geometry file (TOML)::

    wheel_radius = 0.025      # r [m]
    link_length = 0.0566      # l [m], steering axis to each wheel contact
    link_angle = 0.7853982    # alpha [rad]
    nominal = [[0.5, 0.3], [-0.5, 0.3], [-0.5, -0.3], [0.5, -0.3]]   # (a_i*, b_i*) [m]

Logs in other units are read with ``angle_unit="deg"`` (every angle in degrees) or
``counts_per_rev`` (joint columns in raw encoder counts); :func:`unwrap_angles` undoes joint
angles that wrap within one turn (absolute encoders, counters that overflow).

Everything a user can get wrong in these files raises :class:`LogFormatError`, one line naming the
file and, where it applies, the line number in the file (1-based) and the column.
"""

from __future__ import annotations

import csv
import math
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from estimation.kinematics import CasterGeometry, FloatArray

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

MIN_SENSOR_ROWS = 2
"""A log needs at least this many rows with a pose sample (one fixes the start, one to compare)."""

MIN_ENCODER_ROWS = 10
"""A log needs at least this many encoder rows (nine intervals of odometry)."""

POSE_COLUMNS = ("x", "y", "Phi")
ANGLE_UNITS = ("rad", "deg")
RESOLVED_COUNTS = 2.0**52
"""Largest reading a double resolves to one encoder count [counts]: beyond it a joint angle is
not a measurement (``2^52 * 2 pi / counts_per_rev`` rad)."""
MAX_COORDINATE = 1e6  # [m]
"""Largest pose sensor coordinate accepted (1000 km from its origin)."""
LINK_ANGLE_MARGIN = 1e-4  # [rad]
"""Closest ``link_angle`` to 0 or pi/2 accepted: at 0 the two wheels coincide (their difference
tells no yaw), at pi/2 the caster has no offset; either way eq. (2) is singular."""
DEFAULT_COUNTS_PER_REV = 4096  # [counts/rev], the noise model's default
UNWRAP_TOLERANCE = 8.0
"""A jump is a wrap when, less the multiple of the period, it leaves the joint's rate changed by
at most this many times the typical change of rate between samples (a robust spread of the
column's second differences), twice the largest change away from the jumps, or 16 counts."""
GEOMETRY_KEYS = ("wheel_radius", "link_length", "link_angle", "nominal")
_CASTER_COLUMN = re.compile(r"(theta_L|theta_R|phi)_(\d+)")


class LogFormatError(ValueError):
    """A calibration log or geometry file that cannot be used; the message is one line naming the
    file, and the line (1-based) and column where it applies."""


@dataclass(frozen=True)
class CalibrationLog:
    """One recorded run, one row per encoder sample.

    Attributes:
        t: ``(T,)`` sample times [s], strictly increasing.
        encoders: ``(T, 3N)`` readings ``(theta_L_i, theta_R_i, phi_i)`` [rad] in log column order.
        pose: ``(T, 3)`` external pose sensor ``(x, y, Phi)`` [m, m, rad]; rows without a sensor
            sample are NaN.
    """

    t: FloatArray
    encoders: FloatArray
    pose: FloatArray

    @property
    def n_casters(self) -> int:
        return self.encoders.shape[1] // 3

    @property
    def has_pose(self) -> np.ndarray:
        """``(T,)`` bool: rows that hold a sensor sample."""
        return ~np.isnan(self.pose[:, 0])

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


def log_columns(n_casters: int) -> list[str]:
    """The header of a log of ``n_casters`` casters, in the required order."""
    columns = ["t"]
    for i in range(n_casters):
        columns += [f"theta_L_{i}", f"theta_R_{i}", f"phi_{i}"]
    return columns + list(POSE_COLUMNS)


def check_log(
    log: CalibrationLog,
    source: str = "log",
    lines: Sequence[int] | None = None,
    columns: Sequence[str] | None = None,
    counts_per_rev: float = DEFAULT_COUNTS_PER_REV,
) -> None:
    """Check that a log can be replayed: shapes, finite encoders, increasing time, whole pose
    samples, readings a double can hold to one count, and enough rows (:data:`MIN_ENCODER_ROWS`,
    :data:`MIN_SENSOR_ROWS`).

    Args:
        log: the log to check.
        source: what to name in the error (the file name when read from disk).
        lines: file line number of each row, for the error; rows are named by index otherwise.
        columns: column names, for the error (the standard header by default).
        counts_per_rev: encoder resolution [counts/rev], for the largest reading accepted
            (:data:`RESOLVED_COUNTS`).

    Raises:
        LogFormatError: naming the first problem found.
    """
    t, enc, pose = (np.asarray(a, dtype=float) for a in (log.t, log.encoders, log.pose))
    if t.ndim != 1 or enc.ndim != 2 or pose.ndim != 2 or pose.shape[1] != 3:
        raise LogFormatError(f"{source}: t must be (T,), encoders (T, 3N) and pose (T, 3), got "
                             f"{t.shape}, {enc.shape}, {pose.shape}")
    if enc.shape[1] == 0 or enc.shape[1] % 3 or not t.shape[0] == enc.shape[0] == pose.shape[0]:
        raise LogFormatError(f"{source}: t must be (T,), encoders (T, 3N) with N >= 1 and pose "
                             f"(T, 3), got {t.shape}, {enc.shape}, {pose.shape}")
    columns = list(columns) if columns is not None else log_columns(enc.shape[1] // 3)

    def where(row: int, col: int) -> str:
        place = f"line {lines[row]}" if lines is not None else f"row {row}"
        return f"{source}, {place}, column {columns[col]!r}"

    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise LogFormatError(f"{where(bad[0], 0)}: t must be a finite number, got "
                             f"{float(t[bad[0]])!r}")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        k = bad[0] + 1
        raise LogFormatError(f"{where(k, 0)}: t = {float(t[k])!r} is not after the previous "
                             f"row's t = {float(t[k - 1])!r} (t must increase)")
    rows, cols = np.nonzero(~np.isfinite(enc))
    if rows.size:
        value = float(enc[rows[0], cols[0]])
        raise LogFormatError(f"{where(rows[0], cols[0] + 1)}: encoder reading is "
                             f"{'empty or NaN' if math.isnan(value) else repr(value)}; every row "
                             "needs all encoder readings")
    missing = np.isnan(pose)
    partial = np.flatnonzero(missing.any(axis=1) & ~missing.all(axis=1))
    if partial.size:
        k = partial[0]
        gap = int(np.flatnonzero(missing[k])[0])
        given = ", ".join(POSE_COLUMNS[j] for j in range(3) if not missing[k, j])
        raise LogFormatError(f"{where(k, len(columns) - 3 + gap)}: partial pose sample ({given} "
                             "given): a row has all of x, y, Phi or none")
    rows, cols = np.nonzero(np.isinf(pose))
    if rows.size:
        raise LogFormatError(f"{where(rows[0], len(columns) - 3 + cols[0])}: pose must be finite, "
                             f"got {float(pose[rows[0], cols[0]])!r}")
    largest = RESOLVED_COUNTS * 2.0 * math.pi / counts_per_rev  # [rad]
    rows, cols = np.nonzero(np.abs(enc) > largest)
    if rows.size:
        raise LogFormatError(f"{where(rows[0], cols[0] + 1)}: encoder reading "
                             f"{float(enc[rows[0], cols[0]]):.6g} rad is beyond {largest:.3g} rad, "
                             f"where a double no longer resolves one count: not a joint angle")
    bound = np.array([MAX_COORDINATE, MAX_COORDINATE, largest])
    rows, cols = np.nonzero(np.abs(pose) > bound)
    if rows.size:
        unit = "rad" if cols[0] == 2 else "m"
        raise LogFormatError(f"{where(rows[0], len(columns) - 3 + cols[0])}: pose "
                             f"{POSE_COLUMNS[cols[0]]} = {float(pose[rows[0], cols[0]]):.6g} "
                             f"{unit} is beyond {bound[cols[0]]:.3g} {unit}: not a pose in metres "
                             "and radians")
    if t.shape[0] < MIN_ENCODER_ROWS:
        raise LogFormatError(f"{source}: too short to estimate: {t.shape[0]} encoder rows, at "
                             f"least {MIN_ENCODER_ROWS} needed")
    n_sensor = int((~missing[:, 0]).sum())
    if n_sensor == 0:
        raise LogFormatError(f"{source}: no sensor rows (x, y, Phi are empty in every row); the "
                             "external pose sensor is needed")
    if n_sensor < MIN_SENSOR_ROWS:
        raise LogFormatError(f"{source}: too short to estimate: {n_sensor} sensor row, at least "
                             f"{MIN_SENSOR_ROWS} needed")


def read_log(
    path: str | os.PathLike[str],
    n_casters: int | None = None,
    *,
    angle_unit: str = "rad",
    counts_per_rev: float | None = None,
) -> CalibrationLog:
    """Read a calibration log (CSV, docs/design.md section 6) and check it with :func:`check_log`.

    Args:
        path: the CSV file.
        n_casters: the caster count the log must have (that of the geometry file); ``None``
            takes it from the header.
        angle_unit: ``"rad"`` or ``"deg"``: the unit of the angles in the file (joint angles
            unless given in counts, and ``Phi``); the log returned is in radians.
        counts_per_rev: the joint columns hold raw encoder counts of this many per revolution
            (``None``: they are angles in ``angle_unit``).

    Raises:
        LogFormatError: a one-line message naming the file, line and column of the problem.
    """
    if angle_unit not in ANGLE_UNITS:
        raise ValueError(f"angle_unit must be one of {', '.join(ANGLE_UNITS)}, got {angle_unit!r}")
    if counts_per_rev is not None and not (
            math.isfinite(counts_per_rev) and counts_per_rev > 0):
        raise ValueError(f"counts_per_rev must be a positive number, got {counts_per_rev!r}")
    source = str(path)
    text = _read_text(path)
    reader = csv.reader(text.splitlines(), skipinitialspace=True)
    header = [name.strip() for name in next(reader, [])]
    if not any(header):
        raise LogFormatError(f"{source}: empty file (expected a header row starting with 't')")
    columns = _check_header(source, header, n_casters)
    values: list[list[float]] = []
    lines: list[int] = []
    try:
        for row in reader:
            if not any(cell.strip() for cell in row):
                continue  # blank line
            if len(row) != len(columns):
                raise LogFormatError(f"{source}, line {reader.line_num}: {len(row)} cells, "
                                     f"expected {len(columns)} (one per header column)")
            values.append(_parse_row(source, reader.line_num, row, columns))
            lines.append(reader.line_num)
    except csv.Error as exc:  # a cell beyond csv.field_size_limit(), a NUL byte...
        raise LogFormatError(f"{source}, line {reader.line_num}: unreadable CSV ({exc})"
                             ) from None
    if not values:
        raise LogFormatError(f"{source}: no data rows after the header")
    table = np.array(values, dtype=float)
    joints, pose = table[:, 1:-3], table[:, -3:]
    if counts_per_rev is not None:
        joints = joints * (2.0 * math.pi / counts_per_rev)
    elif angle_unit == "deg":
        joints = np.radians(joints)
    if angle_unit == "deg":
        pose[:, 2] = np.radians(pose[:, 2])
    log = CalibrationLog(t=table[:, 0], encoders=joints, pose=pose)
    check_log(log, source, lines, columns,
              DEFAULT_COUNTS_PER_REV if counts_per_rev is None else counts_per_rev)
    return log


def unwrap_angles(
    log: CalibrationLog, wrap_range: float | None = None
) -> tuple[CalibrationLog, dict[str, int]]:
    """Undo joint angles that wrap: absolute encoders that report within one turn, counters
    that overflow.

    In one sample a wheel turns what its rate allows; a reading that jumps by about a multiple
    of the period (``2 pi``, or ``wrap_range``) does not move: it wrapped. A jump counts as a
    wrap when, less the nearest non-zero multiple of the period, it leaves the joint's rate
    (the previous sample's, unwrapped) changed by no more than :data:`UNWRAP_TOLERANCE` times
    the column's typical change of rate, and at least half a period is taken off (a column whose
    ordinary samples move an eighth of a period, or change rate by a quarter, is left as it is:
    there a wrap cannot be told from motion). A real jump
    (an encoder that skips 100 rad) leaves a remainder and is kept, for the fault checks to
    see. Steering angles may wrap by whole turns as they are (every use of them wraps their
    differences): only ``wrap_range`` is undone in them.

    Args:
        log: the log, angles in radians.
        wrap_range: another period the readings wrap over [rad] (e.g. a 16-bit counter's
            65536 counts), besides one turn.

    Returns:
        ``(log, unwrapped)``: the log with continuous joint angles, and the number of wraps
        undone per column name (columns without wraps left out).
    """
    periods = [2.0 * math.pi] + ([] if wrap_range is None else [float(wrap_range)])
    if wrap_range is not None and not (math.isfinite(wrap_range) and wrap_range > 0):
        raise ValueError(f"wrap_range must be a positive number of radians, got {wrap_range!r}")
    encoders = log.encoders.copy()
    names = log_columns(log.n_casters)[1:-3]
    unwrapped: dict[str, int] = {}
    quantum = 2.0 * math.pi / DEFAULT_COUNTS_PER_REV  # [rad] floor of the tolerance: counts
    for j, name in enumerate(names):
        steps = np.diff(encoders[:, j])
        column_periods = periods[1:] if j % 3 == 2 else periods
        if steps.size < 2 or not column_periods:
            continue
        period = min(column_periods)
        curvature = np.abs(np.diff(steps))
        # the typical change of rate, and the largest away from the jumps
        calm = np.abs(steps[1:]) + np.abs(steps[:-1]) < 0.5 * period
        largest = float(curvature[calm].max()) if calm.any() else 0.0
        tolerance = max(UNWRAP_TOLERANCE * 1.4826 * float(np.median(curvature)), 2.0 * largest,
                        2.0 * UNWRAP_TOLERANCE * quantum)
        if not np.any(np.abs(steps) > 0.5 * period) or (
                np.median(np.abs(steps)) > period / 8 or tolerance > period / 4):
            continue  # no jump; or a joint that moves a turn a sample: a wrap cannot be told
        count, previous = 0, 0.0
        fixed = steps.copy()
        for k, step in enumerate(steps.tolist()):
            for period in column_periods:
                turns = round((step - previous) / period)
                if turns and abs(step - previous - turns * period) <= tolerance and \
                        abs(turns * period) >= 0.5 * period:
                    step -= turns * period
                    count += 1
                    break
            fixed[k] = step
            previous = step
        if count:
            encoders[:, j] = encoders[0, j] + np.concatenate([[0.0], np.cumsum(fixed)])
            unwrapped[name] = count
    return CalibrationLog(t=log.t, encoders=encoders, pose=log.pose), unwrapped


def write_log(path: str | os.PathLike[str], log: CalibrationLog) -> None:
    """Write a calibration log so that :func:`read_log` gives it back exactly (repr floats).

    Rows without a sensor sample get empty ``x, y, Phi`` cells.
    """
    check_log(log)
    table = np.column_stack([log.t, log.encoders, log.pose]).tolist()
    with open(path, "w", newline="", encoding="utf-8") as out:
        out.write(",".join(log_columns(log.n_casters)) + "\n")
        for row in table:
            out.write(",".join("" if math.isnan(v) else repr(v) for v in row) + "\n")


def read_geometry(path: str | os.PathLike[str]) -> tuple[CasterGeometry, FloatArray]:
    """Read a geometry file (TOML, docs/design.md section 6).

    Returns:
        ``(geometry, nominal)``: the caster dimensions and the ``(N, 2)`` nominal positions [m].

    Raises:
        LogFormatError: invalid TOML (with its line), a missing or unknown key, a size that is not
            a positive number, ``link_angle`` within :data:`LINK_ANGLE_MARGIN` of 0 or pi/2 (or
            outside), ``nominal`` not ``N x 2`` numbers.
    """
    source = str(path)
    text = _read_text(path)
    if not text.strip():
        raise LogFormatError(f"{source}: empty file (expected {', '.join(GEOMETRY_KEYS)})")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise LogFormatError(f"{source}: invalid TOML: {str(exc).splitlines()[0]}") from None
    unknown = [key for key in data if key not in GEOMETRY_KEYS]
    if unknown:
        raise LogFormatError(f"{source}: unknown key {unknown[0]!r} (allowed: "
                             f"{', '.join(GEOMETRY_KEYS)})")
    missing = [key for key in GEOMETRY_KEYS if key not in data]
    if missing:
        raise LogFormatError(f"{source}: missing key {missing[0]!r}")
    try:
        geometry = CasterGeometry(data["wheel_radius"], data["link_length"], data["link_angle"])
        nominal = _nominal(data["nominal"])
    except ValueError as exc:
        raise LogFormatError(f"{source}: {exc}") from None
    alpha = float(geometry.link_angle)
    if alpha < LINK_ANGLE_MARGIN:
        raise LogFormatError(f"{source}: link_angle = {alpha!r} rad puts the wheels "
                             f"{2 * geometry.half_track:.3g} m apart (2 l sin(alpha)): the caster "
                             f"model (eq. (2)) is singular; link_angle must be at least "
                             f"{LINK_ANGLE_MARGIN:g} rad")
    if alpha > math.pi / 2 - LINK_ANGLE_MARGIN:
        raise LogFormatError(f"{source}: link_angle = {alpha!r} rad leaves the caster an offset of "
                             f"{geometry.offset:.3g} m (l cos(alpha)): the caster model (eq. (2)) "
                             f"is singular; link_angle must be at most pi/2 - "
                             f"{LINK_ANGLE_MARGIN:g} rad")
    return geometry, nominal


def write_geometry(
    path: str | os.PathLike[str], geometry: CasterGeometry, nominal: ArrayLike
) -> None:
    """Write a geometry file that :func:`read_geometry` gives back exactly (repr floats)."""
    pairs = _nominal(np.asarray(nominal, dtype=float).tolist()).tolist()
    listed = ", ".join(f"[{a!r}, {b!r}]" for a, b in pairs)
    with open(path, "w", encoding="utf-8") as out:
        out.write(f"wheel_radius = {float(geometry.wheel_radius)!r}  # r [m]\n"
                  f"link_length = {float(geometry.link_length)!r}  # l [m], steering axis to each "
                  "wheel contact\n"
                  f"link_angle = {float(geometry.link_angle)!r}  # alpha [rad]\n"
                  f"nominal = [{listed}]  # (a_i*, b_i*) [m]\n")


def _read_text(path: str | os.PathLike[str]) -> str:
    try:
        return Path(path).read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise LogFormatError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise LogFormatError(f"{path}: is a folder, not a file") from None
    except UnicodeDecodeError as exc:
        raise LogFormatError(f"{path}: not a UTF-8 text file (byte {exc.start})") from None


def _check_header(source: str, header: list[str], n_casters: int | None) -> list[str]:
    """Validate the header row (line 1); return the column names."""
    seen: dict[str, int] = {}
    log_n = 0
    for col, name in enumerate(header, start=1):
        if name in seen:
            raise LogFormatError(f"{source}, line 1, column {col}: duplicated column {name!r} "
                                 f"(also column {seen[name]})")
        seen[name] = col
        match = _CASTER_COLUMN.fullmatch(name)
        if match:
            log_n = max(log_n, int(match.group(2)) + 1)
        elif name not in ("t", *POSE_COLUMNS):
            raise LogFormatError(f"{source}, line 1, column {col}: unknown column {name!r} "
                                 "(expected t, theta_L_i, theta_R_i, phi_i, x, y, Phi)")
    if log_n == 0:
        raise LogFormatError(f"{source}, line 1: no caster columns (theta_L_0, theta_R_0, "
                             "phi_0, ...)")
    expected = log_columns(log_n)
    for name in expected:
        if name not in seen:
            raise LogFormatError(f"{source}, line 1: missing column {name!r}")
    if n_casters is not None and log_n != n_casters:
        raise LogFormatError(f"{source}, line 1: the log has columns for {log_n} casters but the "
                             f"geometry has {n_casters}")
    for col, (name, want) in enumerate(zip(header, expected, strict=True), start=1):
        if name != want:
            raise LogFormatError(f"{source}, line 1, column {col}: columns out of order: found "
                                 f"{name!r} where {want!r} belongs (order: t, then theta_L_i, "
                                 "theta_R_i, phi_i per caster, then x, y, Phi)")
    return header


def _parse_row(source: str, line: int, row: list[str], columns: list[str]) -> list[float]:
    """Cells of one data row as floats; empty cells (and ``nan``) become NaN."""
    try:
        return [float(cell) if cell.strip() else math.nan for cell in row]
    except ValueError:
        for col, cell in enumerate(row):
            try:
                float(cell or "nan")
            except ValueError:
                raise LogFormatError(f"{source}, line {line}, column {columns[col]!r}: not a "
                                     f"number: {cell.strip()!r}") from None
        raise


def _nominal(value: object) -> FloatArray:
    """``nominal`` as an ``(N, 2)`` finite float array, or ValueError naming the bad entry."""
    if not isinstance(value, (list, tuple)) or not value:
        raise ValueError(f"nominal must be a non-empty list of [a, b] pairs [m], got {value!r}")
    for i, pair in enumerate(value):
        if not isinstance(pair, (list, tuple)) or len(pair) != 2:
            raise ValueError(f"nominal[{i}] must be an [a, b] pair [m], got {pair!r}")
        for j, number in enumerate(pair):
            if isinstance(number, bool) or not isinstance(number, (int, float)):
                raise ValueError(f"nominal[{i}][{j}] must be a number, got {number!r}")
            if not math.isfinite(number):
                raise ValueError(f"nominal[{i}][{j}] must be finite, got {number!r}")
    return np.array(value, dtype=float)
