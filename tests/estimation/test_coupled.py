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
    # set by the pose sensor: 5 mm / sqrt(200 samples) over a heading spread (std) of
    # 0.65-0.9 rad gives sqrt(CRLB) 0.5-0.85 mm per coordinate; 3 mm is > 3.5 sigma.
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


def _with_slip(run, casters: tuple[int, ...], start: int, rows: int, extra: float):
    """The run with the left wheel of each of ``casters`` spinning ``extra`` [rad/s] faster for
    ``rows`` rows from ``start``."""
    encoders = run.log.encoders.copy()
    spin = np.clip(np.arange(len(encoders)) - start, 0, rows) * extra / 100.0
    for caster in casters:
        encoders[:, 3 * caster] += spin
    log = type(run.log)(t=run.log.t, encoders=encoders, pose=run.log.pose)
    return type(run)(log=log, true_positions=run.true_positions, true_pose=run.true_pose,
                     true_twist=run.true_twist)


def test_wheel_slip_is_detected_and_dropped(make, sim, replay_log):
    run = sim(1)
    # 0.5 s of a wheel spinning 3 rad/s too fast: 37 mm/s of false pivot velocity, 30 sigma
    slipped = _with_slip(run, (2,), 800, 50, 3.0)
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


def test_pose_and_twist_between_fusions_follow_the_encoders(make, sim):
    # fusions every 0.1 s; in between, the pose moves with the encoders: the filter's own pose
    # std after 5 s is below 1 mm, and 0.1 s of dead reckoning adds ~0.02 mm, so the pose stays
    # within one pose-sensor std (5 mm) at every row. The twist is the mean since the last
    # fusion: one 10 ms sample's yaw is quantised to 1.5 mrad per module (0.04 rad/s over
    # sqrt(N)), its pivot velocity to ~1 mm/s.
    run, est = sim(0), make("coupled")
    log = run.log
    pose_error, twist_error = [], []
    for k in range(len(log.t)):
        est.predict(log.encoders[k], float(log.t[k] - log.t[k - 1]) if k else 0.0)
        est.update(None if np.isnan(log.pose[k, 0]) else log.pose[k])
        if log.t[k] >= 5.0:
            pose_error.append(np.hypot(*(est.pose[:2] - run.true_pose[k, :2])))
            twist_error.append(est.twist - run.true_twist[k])
    rms = np.sqrt(np.mean(np.square(twist_error), axis=0))
    assert max(pose_error) <= 0.005
    assert rms[0] <= 0.005 and rms[1] <= 0.005 and rms[2] <= 0.04


def test_modules_that_all_disagree_update_no_position(make, sim, replay_log):
    # two casters spinning a wheel 3 rad/s too fast for 1 s: no module can be blamed alone, so
    # the 10 intervals of 0.1 s update no position (they move only through the pose's
    # correlation with them, by less than their std) and the pose keeps following the sensor
    run = sim(1)
    slipped = _with_slip(run, (0, 2), 800, 100, 3.0)
    est = make("coupled")
    log = slipped.log
    for k in range(len(log.t)):
        est.predict(log.encoders[k], float(log.t[k] - log.t[k - 1]) if k else 0.0)
        est.update(None if np.isnan(log.pose[k, 0]) else log.pose[k])
        if k == 800:
            before, std = est.positions, est.position_std
        if k == 905:
            during = est.positions
    assert 10 <= est.inconsistent <= 11  # 1 s of slip, give or take the edge intervals
    assert np.all(np.abs(during - before) <= std)
    assert est.rejected == 0 and est.restarts == 0
    error = np.abs(est.positions - run.true_positions)
    assert np.all(error <= 4.5 * est.position_std)


def test_a_module_misplaced_by_an_undetected_slip_is_placed_again(make, sim):
    # corrupt caster 0's estimate by (2, -1) cm at t = 10 s, keeping its small variance (what
    # an undetected slip would leave): every clean interval then leaves it out; after
    # restart_after of them its prior variance comes back and the encoders place it again
    run, est = sim(1), make("coupled")
    log = run.log
    for k in range(len(log.t)):
        est.predict(log.encoders[k], float(log.t[k] - log.t[k - 1]) if k else 0.0)
        est.update(None if np.isnan(log.pose[k, 0]) else log.pose[k])
        if k == 1000:
            est.x[3:5] += (0.02, -0.01)
    error = np.abs(est.positions - run.true_positions)
    assert est.position_restarts >= 1
    assert error.max() <= 0.004  # as for a clean log (test_estimator_interface)
    assert np.all(error <= 4.5 * est.position_std)


@pytest.mark.parametrize("nominal", [((0.0, 0.0),), ((0.5, 0.0),), ((0.5, 0.2), (-0.5, -0.2))])
def test_one_or_two_casters(make, sim, replay_log, nominal):
    # one caster: no differences, its position comes from the pose sensor through the dead
    # reckoning (the paper's information); two: 3 difference equations and no leave-one-out
    run = sim(0, nominal=nominal)
    est = make("coupled", nominal=nominal)
    result = replay_log(est, run)
    error = np.abs(est.positions - run.true_positions)
    assert np.all(error <= 4.5 * est.position_std)
    assert 2.0 <= result.nis.mean() <= 4.0  # as for N = 4 (test_estimator_interface)


@pytest.mark.parametrize("value", [0.0, -0.1, float("nan"), "0.1", True])
def test_bad_fusion_interval_names_it(make, value):
    with pytest.raises(ValueError, match="fusion_interval"):
        make("coupled", fusion_interval=value)


@pytest.mark.parametrize("interval", [0.01, 0.05])
def test_other_fusion_intervals(make, sim, replay_log, interval):
    # fusing more often (0.01 s: every sample) uses the same readings in more intervals of the
    # same end-reading noise each: never better, still honest and within the target
    run = sim(0)
    est = make("coupled", fusion_interval=interval)
    replay_log(est, run)
    error = np.abs(est.positions - run.true_positions)
    assert error.max() <= 0.003 and np.all(error <= 4.5 * est.position_std)
    assert est.fusions == pytest.approx(run.log.t[-1] / interval, rel=0.01)


@pytest.mark.parametrize("name", ["coupled", "steering"])  # steering: coupled's steps, pushed
@pytest.mark.parametrize(("trajectory", "seed"), [("paper", 0), ("push-turning", 0),
                                                  ("push-turning", 2), ("semicircle", 3)])
def test_casters_30_to_40_cm_off_are_found_within_5_s_of_turning(make, sim, trajectory, seed,
                                                                   name):
    # the paper's case, true positions (0.3 a*, 0.4 b*): 39 cm off for the 1.2 m x 0.8 m
    # corners, four times the default prior std (where the filter's linearisation does not
    # reach, every module agrees on the yaw and none on the positions, and after
    # restart_after intervals the positions are placed again from those intervals alone); by 5 s
    # of motion the largest error is within 10 mm
    run = sim(seed, trajectory=trajectory, scale=(0.3, 0.4), duration=6.0)
    est = make(name)
    log = run.log
    for k in np.flatnonzero(log.t <= 5.0):
        est.predict(log.encoders[k], float(log.t[k] - log.t[k - 1]) if k else 0.0)
        est.update(None if np.isnan(log.pose[k, 0]) else log.pose[k])
    error = np.linalg.norm(est.positions - run.true_positions, axis=1)
    assert error.max() <= 0.010
