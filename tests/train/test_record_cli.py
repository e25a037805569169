"""``active-caster record``: the files it writes, their use by ``calibrate``, and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimation.logio import read_geometry, read_log
from train.cli import main

NOMINAL = [[0.5, 0.3], [-0.5, 0.3], [-0.5, -0.3], [0.5, -0.3]]


def _record(out, *extra: str) -> int:
    return main(["record", "--out", str(out), *extra])


@pytest.mark.parametrize(("scenario", "seed"), [("push-semicircle", "3"), ("push-random", "11")])
def test_calibrate_finds_the_true_positions_of_a_recorded_push(tmp_path, capsys, scenario, seed):
    out = tmp_path / "run"
    assert _record(out, "--scenario", scenario, "--seed", seed, "--duration", "30") == 0
    capsys.readouterr()
    assert main(["calibrate", str(out / "log.csv"), "--geometry", str(out / "geometry.toml"),
                 "--json"]) == 0
    estimated = np.array(json.loads(capsys.readouterr().out)["positions"])
    truth = np.array(json.loads((out / "truth.json").read_text())["true_positions"])
    # 5 mm: what the pose sensor (5 mm, 10 Hz) allows for the common offset over half a turn,
    # with margin; the casters sit up to 6 cm from their nominal places
    assert np.abs(estimated - truth).max() < 0.005
    assert np.abs(truth - NOMINAL).max() > 0.005  # there was something to find


def test_a_late_sensor_in_the_physics_world_is_calibrated_with_its_latency(tmp_path, capsys):
    # 80 ms late samples trail the object by ~2 cm; fused as current they bias the positions
    # (measured 6.6 mm on this push), at their capture times they meet the 5 mm target again,
    # and the latency is found from the log's own headings
    out = tmp_path / "run"
    assert _record(out, "--scenario", "push-random", "--seed", "1", "--pose-latency", "0.08") == 0
    truth = np.array(json.loads((out / "truth.json").read_text())["true_positions"])
    files = [str(out / "log.csv"), "--geometry", str(out / "geometry.toml"), "--json"]
    errors, found = {}, {}
    for latency in ("0", "0.08", "auto"):
        capsys.readouterr()
        assert main(["calibrate", *files, "--pose-latency", latency]) == 0
        doc = json.loads(capsys.readouterr().out)
        errors[latency] = np.abs(np.array(doc["positions"]) - truth).max()
        found[latency] = doc["pose_latency"], doc["pose_latency_std"]
    assert errors["0.08"] < 0.005 and errors["auto"] < 0.005
    assert errors["0"] > 4 * errors["0.08"]
    latency, std = found["auto"]
    assert std < 0.003 and abs(latency - 0.08) <= 4 * std


def test_record_writes_the_documented_formats(tmp_path, capsys):
    out = tmp_path / "new" / "folder"  # created if missing
    assert _record(out, "--duration", "2", "--n-casters", "3", "--placement-error", "0.02") == 0
    assert "log.csv" in capsys.readouterr().out
    geometry, nominal = read_geometry(out / "geometry.toml")
    log = read_log(out / "log.csv", n_casters=3)
    truth = np.array(json.loads((out / "truth.json").read_text())["true_positions"])
    assert geometry.wheel_radius == 0.025 and nominal.shape == (3, 2) == truth.shape
    assert np.hypot(*(truth - nominal).T).max() <= 0.02
    assert len(log.t) == 201 and np.diff(log.t) == pytest.approx(0.01)  # 100 Hz encoders
    assert log.has_pose.sum() == 21  # 10 Hz pose sensor
    counts = log.encoders / (2 * np.pi / 4096)
    assert counts == pytest.approx(np.round(counts), abs=1e-6)  # quantised to whole counts


def test_same_seed_same_log(tmp_path, capsys):
    for name in ("a", "b", "c"):
        seed = "1" if name != "c" else "2"
        assert _record(tmp_path / name, "--duration", "2", "--seed", seed) == 0
    text = {name: (tmp_path / name / "log.csv").read_text() for name in "abc"}
    assert text["a"] == text["b"] != text["c"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--duration", "0"], "--duration"),
        (["--n-casters", "9"], "--n-casters"),
        (["--placement-error", "-0.1"], "--placement-error"),
        (["--placement-error", "0.5"], "placement_error 0.5 m"),  # a caster off the object
        (["--pose-latency", "-0.02"], "--pose-latency"),
        (["--duration", "1e9"], "--duration"),  # refused, not a 745 GiB log in memory
        (["--scenario", "push-nowhere"], "scenario must be one of push-semicircle, push-random"),
    ],
)
def test_bad_arguments_exit_2_without_files(tmp_path, capsys, args, message):
    out = tmp_path / "run"
    assert _record(out, "--duration", "2", *args) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_out_that_is_a_file_is_refused(tmp_path, capsys):
    target = tmp_path / "taken"
    target.write_text("keep me")
    assert _record(target, "--duration", "2") == 2
    assert "--out" in capsys.readouterr().err
    assert target.read_text() == "keep me"
