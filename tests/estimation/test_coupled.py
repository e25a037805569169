"""The default estimator: encoders as measurements, so the redundancy between casters is used."""

from __future__ import annotations

import numpy as np
import pytest

LAYOUTS = {
    3: ((0.5, 0.3), (-0.5, 0.3), (0.0, -0.35)),
    5: ((0.5, 0.3), (-0.5, 0.3), (-0.5, -0.3), (0.5, -0.3), (0.0, 0.0)),
    6: ((0.5, 0.3), (0.0, 0.35), (-0.5, 0.3), (-0.5, -0.3), (0.0, -0.35), (0.5, -0.3)),
}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_largest_caster_error_within_3_mm(make, sim, replay_log, seed):
    # target of the project (20 s push-turning, 7 cm placement error). The common offset is
    # set by the pose sensor: 5 mm / sqrt(200 samples) over a heading spread of ~0.3-0.5 rad
    # gives ~0.7-1.4 mm per coordinate; 3 mm is >= 2 sigma of the worst of these layouts.
    run = sim(seed)
    est = make("coupled")
    replay_log(est, run)
    assert np.abs(est.positions - run.true_positions).max() <= 0.003


@pytest.mark.parametrize("seed", [0, 1])
def test_relative_positions_come_from_the_encoders_to_sub_millimetre(make, sim, replay_log, seed):
    # the relative layout follows from the encoders while the object turns: per interval the
    # pivot-velocity noise is ~1.2 mm/s against |w| ~ 0.3 rad/s over 2000 intervals
    run = sim(seed)
    est = make("coupled")
    replay_log(est, run)
    error = est.positions - run.true_positions
    relative = error - error.mean(axis=0)
    assert np.abs(relative).max() <= 0.002


@pytest.mark.parametrize("n", sorted(LAYOUTS))
def test_other_caster_counts(make, sim, replay_log, n):
    run = sim(0, nominal=LAYOUTS[n])
    est = make("coupled", nominal=LAYOUTS[n])
    replay_log(est, run)
    error = np.abs(est.positions - run.true_positions)
    assert error.max() <= 0.004  # as for 4 casters (test above), one more mm for layout
    assert np.all(error <= 4.5 * est.position_std)


@pytest.mark.parametrize("seed", [0, 1])
def test_at_least_ten_times_more_accurate_than_the_paper_filter(make, sim, replay_log, seed):
    run = sim(seed)
    errors = {}
    for name in ("coupled", "paper"):
        est = make(name)
        replay_log(est, run)
        errors[name] = np.abs(est.positions - run.true_positions).max()
    assert errors["coupled"] * 10 <= errors["paper"]


def test_full_position_covariance_shows_the_common_offset(make, sim, replay_log):
    run = sim(0)
    est = make("coupled")
    replay_log(est, run)
    cov = est.position_covariance
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    std = np.sqrt(np.diag(cov))
    corr = cov / np.outer(std, std)
    # the pose sensor pins the offset common to all casters, the encoders their differences:
    # the a's (and the b's) of different casters are strongly positively correlated
    assert corr[0, 2] > 0.5 and corr[1, 3] > 0.5


def _with_slip(run, caster: int, start: int, rows: int, extra: float):
    """The log with one wheel of ``caster`` spinning ``extra`` [rad/s] faster for ``rows``."""
    encoders = run.log.encoders.copy()
    spin = np.clip(np.arange(len(encoders)) - start, 0, rows) * extra / 100.0
    encoders[:, 3 * caster] += spin
    return type(run.log)(t=run.log.t, encoders=encoders, pose=run.log.pose)


def test_wheel_slip_is_detected_and_dropped(make, sim, replay_log):
    run = sim(1)
    # 0.5 s of a wheel spinning 3 rad/s too fast: 37 mm/s of false pivot velocity, 30 sigma
    slipped = type(run)(
        log=_with_slip(run, 2, 800, 50, 3.0),
        true_positions=run.true_positions,
        true_pose=run.true_pose,
        true_twist=run.true_twist,
    )
    est = make("coupled")
    replay_log(est, slipped)
    # the 0.5 s of slip lie in 5 fusion intervals (0.1 s, the pose period), give or take one at
    # either edge; one module is left out of each, the others still place the casters
    assert 4 <= est.slipped <= 7
    assert est.inconsistent == 0
    assert np.abs(est.positions - run.true_positions).max() <= 0.003
    blind = make("coupled", slip_check=False)
    replay_log(blind, slipped)
    assert np.abs(blind.positions - run.true_positions).max() > np.abs(
        est.positions - run.true_positions
    ).max()
