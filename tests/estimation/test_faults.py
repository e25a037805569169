"""Encoder faults: the check that finds them, and every offline estimator surviving them or
refusing the log naming the caster and the time."""

from __future__ import annotations

import functools
import re

import numpy as np
import pytest

from estimation.calibrate import calibrate
from estimation.consistency import nees
from estimation.factory import make_estimator
from estimation.faults import (
    FAULTS,
    INCONSISTENT,
    MISSING_ROWS,
    gaps,
    inconsistent_yaw,
    inject_fault,
    screen_log,
)
from estimation.kinematics import CasterGeometry
from estimation.simulate import displaced_positions, simulate_log

GEOMETRY = CasterGeometry()
NOMINAL = np.array([[0.6, 0.4], [-0.6, 0.4], [-0.6, -0.4], [0.6, -0.4]])
START, CASTER = 8.0, 1
SETTINGS = {"step": {}, "spike": {}, "slip": {"duration": 3.0}, "frozen": {"duration": 3.0},
            "missing-rows": {"duration": 1.0}}


@functools.cache
def clean(seed: int = 0):
    true = displaced_positions(NOMINAL, 0.07, np.random.default_rng([seed, 12]))
    return simulate_log(GEOMETRY, true, duration=20.0, seed=seed)


def faulty(kind: str, joint: int = 0, seed: int = 0):
    return inject_fault(clean(seed).log, kind, caster=CASTER, joint=joint, start=START,
                        **SETTINGS[kind])


def test_the_faults_are_what_they_say() -> None:
    log = clean().log
    k = int(np.searchsorted(log.t, START))
    column = 3 * CASTER
    step = inject_fault(log, "step", caster=CASTER, start=START, size=100.0)
    np.testing.assert_array_equal(step.encoders[k:, column] - log.encoders[k:, column], 100.0)
    np.testing.assert_array_equal(step.encoders[:k], log.encoders[:k])
    spike = inject_fault(log, "spike", caster=CASTER, start=START, size=100.0)
    assert np.flatnonzero(np.any(spike.encoders != log.encoders, axis=1)).tolist() == [k]
    slip = inject_fault(log, "slip", caster=CASTER, start=START, duration=3.0, slip=0.5)
    during = (log.t[1:] > START) & (log.t[1:] < START + 3.0 - 0.01)
    np.testing.assert_allclose(np.diff(slip.encoders[:, column])[during],
                               0.5 * np.diff(log.encoders[:, column])[during])
    frozen = inject_fault(log, "frozen", caster=CASTER, start=START, duration=3.0)
    held = (log.t >= START) & (log.t < START + 3.0)
    assert np.all(frozen.encoders[held, column] == log.encoders[k, column])
    np.testing.assert_array_equal(frozen.encoders[~held], log.encoders[~held])
    missing = inject_fault(log, "missing-rows", start=START, duration=1.0)
    assert missing.t.size == log.t.size - 100 and gaps(missing.t).sum() == 1
    with pytest.raises(ValueError, match="kind must be one of"):
        inject_fault(log, "bump")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_clean_logs_have_no_faults(seed: int) -> None:
    assert screen_log(clean(seed).log, GEOMETRY) == []


@pytest.mark.parametrize("kind", FAULTS)
@pytest.mark.parametrize("joint", [0, 1, 2], ids=["theta_L", "theta_R", "phi"])
def test_the_screen_names_the_faulty_caster_and_the_time(kind: str, joint: int) -> None:
    found = screen_log(faulty(kind, joint), GEOMETRY)
    assert found
    if kind == "missing-rows":
        assert [(f.caster, f.reason) for f in found] == [(-1, MISSING_ROWS)]
        assert found[0].start == pytest.approx(START, abs=0.02)
        return
    assert {f.caster for f in found} == {CASTER} and {f.reason for f in found} == {INCONSISTENT}
    # the first span holds the fault's start (within the 0.1 s interval it falls in)
    assert found[0].start <= START + 1e-9 and found[0].end >= START
    assert f"caster {CASTER}'s encoders disagree" in found[0].describe()


def test_two_casters_that_disagree_cannot_tell_which_is_wrong() -> None:
    yaw = np.array([[0.01, 0.01, 0.01], [0.01, 0.2, 0.01], [0.01, 0.2, 0.3]])
    variance = np.full(yaw.shape, 1e-6)
    rejected, sigma = inconsistent_yaw(yaw, variance)
    assert rejected.tolist() == [[False] * 3, [False, True, False], [True] * 3]
    assert sigma[1, 1] == pytest.approx(0.19 / 1e-3)
    rejected, _ = inconsistent_yaw(yaw[:, :2], variance[:, :2])
    assert rejected.tolist() == [[False, False], [True, True], [True, True]]


def final(name: str, log, true: np.ndarray):
    est = make_estimator(name, GEOMETRY, NOMINAL)
    result = calibrate(log, GEOMETRY, NOMINAL, estimator=est, history_every=log.duration)
    return result, est, result.positions - true


@functools.cache
def clean_final(name: str):
    """:func:`final` of the clean log, made once for every fault (read, never changed)."""
    return final(name, clean().log, clean().true_positions)


@pytest.mark.parametrize("kind", FAULTS)
@pytest.mark.parametrize("name", ["coupled", "decentralized", "batch"])
def test_an_estimator_that_leaves_faults_out_stays_right_and_says_what_it_left_out(
    name: str, kind: str
) -> None:
    true = clean().true_positions
    log = faulty(kind)
    result, est, error = final(name, log, true)
    _, clean_est, clean_error = clean_final(name)
    # what a fault costs is a few seconds of one caster's data out of 20: the estimate stays
    # within its own stated uncertainty (4.5 sigma per coordinate, one coordinate in 10^5 of a
    # consistent estimator beyond it) and near the clean log's (within 3 times its error, or 3
    # of its standard deviations)
    assert np.all(np.abs(error) <= 4.5 * result.position_std)
    distance = np.linalg.norm(error, axis=1).max()
    assert distance <= max(3 * np.linalg.norm(clean_error, axis=1).max(),
                           3 * clean_est.position_std.max())
    assert nees(error.ravel(), est.position_covariance) / error.size <= 3.0
    # and it says so: the faulty caster (all of them for missing rows) around the fault's start
    spans = result.rejected_encoders
    casters = {r.caster for r in spans}
    assert casters == (set(range(4)) if kind == "missing-rows" else {CASTER})
    assert any(r.start <= START + 0.11 and r.end >= START for r in spans)
    assert result.to_json()["rejected"]["encoders"]


@pytest.mark.parametrize("kind", FAULTS)
def test_the_paper_estimator_refuses_a_faulty_log_naming_the_caster_and_the_time(
    kind: str
) -> None:
    with pytest.raises(ValueError) as info:
        calibrate(faulty(kind), GEOMETRY, NOMINAL, estimator="paper")
    message = str(info.value)
    assert ("no rows" if kind == "missing-rows" else f"caster {CASTER}'s encoders") in message
    # the span starts at the interval (0.1 s) or the row holding the fault's start
    first = float(re.search(r"from t = ([0-9.]+) s", message).group(1))
    assert START - 0.1 - 1e-9 <= first <= START
    assert "the paper estimator cannot leave faulty encoder readings out" in message
