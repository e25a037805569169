"""Late pose samples: the estimator fuses each at its capture time and reports the pose of now."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from estimation.calibrate import at_capture_times, calibrate, odometry_rmse
from estimation.factory import make_estimator, with_pose_latency
from estimation.latency import DelayedPose, estimate_latency
from estimation.logio import CalibrationLog
from estimation.simulate import SensorSpec

GEOMETRY_NOMINAL = ((0.5, 0.3), (-0.5, 0.3), (-0.5, -0.3), (0.5, -0.3))  # conftest's NOMINAL4


def lagged(log: CalibrationLog, rows: int) -> CalibrationLog:
    """The log as a sensor ``rows`` encoder rows late writes it: each sample in the row it arrives
    in; the last ``rows`` rows' samples never arrive."""
    pose = np.full_like(log.pose, np.nan)
    pose[rows:] = log.pose[:-rows]
    return replace(log, pose=pose)


def arriving(log: CalibrationLog, rows: int) -> CalibrationLog:
    """The same samples at their capture rows, without the ones that never arrive."""
    pose = log.pose.copy()
    pose[-rows:] = np.nan
    return replace(log, pose=pose)


def late(run, latency: float) -> CalibrationLog:
    """The log as a sensor ``latency`` late writes it, each row's sample showing the (true) pose
    of ``latency`` before that row, with the sample's own noise."""
    t, true = run.log.t, run.true_pose.copy()
    true[:, 2] = np.unwrap(true[:, 2])
    rows = np.flatnonzero(run.log.has_pose)
    noise = run.log.pose[rows] - run.true_pose[rows]
    noise[:, 2] = (noise[:, 2] + np.pi) % (2 * np.pi) - np.pi
    pose = np.full_like(run.log.pose, np.nan)
    captured = np.maximum(t[rows] - latency, t[0])
    pose[rows] = np.column_stack([np.interp(captured, t, true[:, c]) for c in range(3)]) + noise
    return replace(run.log, pose=pose)


def test_a_sample_late_by_whole_rows_is_fused_exactly_where_it_was_captured(sim):
    # the lagging filter sees the same numbers in the same order as one given every sample at
    # its own row: the same estimate to rounding
    run, rows = sim(0), 7
    dt = float(run.log.t[1] - run.log.t[0])
    late = make_estimator("coupled", run_geometry(), GEOMETRY_NOMINAL, pose_latency=rows * dt)
    reference = make_estimator("coupled", run_geometry(), GEOMETRY_NOMINAL)
    a = calibrate(lagged(run.log, rows), run_geometry(), GEOMETRY_NOMINAL, estimator=late)
    b = calibrate(arriving(run.log, rows), run_geometry(), GEOMETRY_NOMINAL, estimator=reference)
    np.testing.assert_allclose(a.positions, b.positions, atol=1e-12)
    np.testing.assert_allclose(a.position_std, b.position_std, atol=1e-12)


def test_an_uncompensated_latency_biases_the_positions_and_a_known_one_does_not(sim):
    # 100 ms at ~0.25 m/s puts every sample ~25 mm behind: five sensor sigmas
    run, rows = sim(1), 10
    dt = float(run.log.t[1] - run.log.t[0])
    log = lagged(run.log, rows)
    naive = calibrate(log, run_geometry(), GEOMETRY_NOMINAL, "coupled")
    known = calibrate(log, run_geometry(), GEOMETRY_NOMINAL,
                      make_estimator("coupled", run_geometry(), GEOMETRY_NOMINAL,
                                     pose_latency=rows * dt))
    error = np.abs(known.positions - run.true_positions)
    assert np.all(error <= 4 * known.position_std)
    assert np.abs(naive.positions - run.true_positions).max() > 3 * error.max()


def test_a_latency_between_rows_is_carried_over_by_the_twist(sim):
    # 55 ms: each sample lands 5 ms before a row and is carried forward with the filter's twist;
    # the result must be as good as with the latency a whole number of rows
    run, latency = sim(2), 0.055
    est = make_estimator("coupled", run_geometry(), GEOMETRY_NOMINAL, pose_latency=latency)
    result = calibrate(late(run, latency), run_geometry(), GEOMETRY_NOMINAL, est)
    assert np.all(np.abs(result.positions - run.true_positions) <= 4 * result.position_std)


def test_the_pose_is_brought_to_the_present(sim):
    # stop half way, while the object moves: the inner filter is 200 ms behind, the reported
    # pose is not
    run, rows = sim(0), 20
    dt = float(run.log.t[1] - run.log.t[0])
    half = run.log.t.size // 2
    short = lagged(run.log, rows)
    short = CalibrationLog(t=short.t[:half], encoders=short.encoders[:half],
                           pose=short.pose[:half])
    est = make_estimator("coupled", run_geometry(), GEOMETRY_NOMINAL, pose_latency=rows * dt)
    for k in range(half):
        est.predict(short.encoders[k], dt)
        est.update(None if np.isnan(short.pose[k, 0]) else short.pose[k])
    now, behind = run.true_pose[half - 1], run.true_pose[half - 1 - rows]
    assert np.hypot(*(now[:2] - behind[:2])) > 0.015  # it moved 2 cm meanwhile
    # within the filter's own pose error (~1 mm after 10 s of fusing a 5 mm sensor at 10 Hz)
    assert np.hypot(*(est.pose[:2] - now[:2])) < 0.002
    assert np.hypot(*(est.inner.pose[:2] - behind[:2])) < 0.002
    # one row's odometry twist: encoder quantisation over 10 ms, ~2 mm/s and ~5 mrad/s
    np.testing.assert_allclose(est.twist, run.true_twist[half - 1], atol=0.01)


def test_the_views_are_the_inner_estimators():
    inner = make_estimator("paper", run_geometry(), GEOMETRY_NOMINAL)
    est = DelayedPose(inner, 0.05)
    assert est.positions is not None and est.name == "paper" and est.n_casters == 4
    np.testing.assert_array_equal(est.P, inner.P)
    assert est.rejected == 0 and est.online


def test_no_latency_is_the_estimator_itself_and_a_bad_one_is_refused():
    inner = make_estimator("coupled", run_geometry(), GEOMETRY_NOMINAL)
    assert with_pose_latency(inner, 0.0) is inner
    for bad in (-0.01, float("nan"), float("inf"), True, "0.1"):
        with pytest.raises(ValueError, match="pose latency"):
            make_estimator("coupled", run_geometry(), GEOMETRY_NOMINAL, pose_latency=bad)


def run_geometry():
    from estimation.kinematics import CasterGeometry

    return CasterGeometry()


def test_offline_a_whole_row_latency_puts_each_sample_back_in_its_capture_row(sim):
    run, rows = sim(0), 7
    dt = float(run.log.t[1] - run.log.t[0])
    shifted, dropped = at_capture_times(lagged(run.log, rows), rows * dt)
    reference = arriving(run.log, rows)
    assert dropped == 0
    np.testing.assert_array_equal(shifted.t, reference.t)
    np.testing.assert_array_equal(shifted.encoders, reference.encoders)
    np.testing.assert_array_equal(shifted.pose, reference.pose)


def test_offline_a_latency_between_rows_adds_interpolated_rows_and_finds_the_casters(sim):
    run, latency = sim(1), 0.055
    dt = float(run.log.t[1] - run.log.t[0])
    log = late(run, latency)
    shifted, dropped = at_capture_times(log, latency)
    # every sample was captured 5 ms before a row: one new row each; the one of row 0 was
    # captured before the log began
    new = np.setdiff1d(shifted.t, log.t)
    assert dropped == 1 and new.size == int(shifted.has_pose.sum()) == log.has_pose.sum() - 1
    np.testing.assert_allclose(np.diff(shifted.t).min(), 0.5 * dt)  # halfway between rows
    # a reading between two rows lies between them
    inside = np.flatnonzero(np.isin(shifted.t, new))
    low, high = shifted.encoders[inside - 1], shifted.encoders[inside + 1]
    np.testing.assert_allclose(shifted.encoders[inside][:, 0::3], 0.5 * (low + high)[:, 0::3],
                               atol=1e-12)
    result = calibrate(shifted, run_geometry(), GEOMETRY_NOMINAL)
    assert np.all(np.abs(result.positions - run.true_positions) <= 4 * result.position_std)
    # compared at the capture times, odometry with the true positions is back to the sensor's
    # noise, as on the log without latency
    on_time = calibrate(run.log, run_geometry(), GEOMETRY_NOMINAL)
    assert odometry_rmse(shifted, run_geometry(), run.true_positions) == pytest.approx(
        odometry_rmse(run.log, run_geometry(), run.true_positions), rel=0.3)
    assert on_time.odometry_rmse_nominal > 2 * result.odometry_rmse_estimated


def test_offline_samples_captured_before_the_log_are_counted_and_steering_wraps():
    # one caster; its steering crosses +-pi between the first two rows
    nan = np.nan
    log = CalibrationLog(
        t=np.array([0.0, 0.01, 0.02, 0.03]),
        encoders=np.array([[0.0, 0.0, np.pi - 0.01], [0.1, 0.2, -np.pi + 0.03],
                           [0.2, 0.4, -np.pi + 0.05], [0.3, 0.6, -np.pi + 0.07]]),
        pose=np.array([[0.0, 0.0, 0.0], [nan, nan, nan], [1.0, 2.0, 0.5], [nan, nan, nan]]))
    shifted, dropped = at_capture_times(log, 0.015)
    # row 0's sample was captured before the log; row 2's at 5 ms, halfway into a new row
    assert dropped == 1
    np.testing.assert_allclose(shifted.t, [0.0, 0.005, 0.01, 0.02, 0.03])
    np.testing.assert_allclose(shifted.encoders[1], [0.05, 0.1, -np.pi + 0.01])  # through pi
    np.testing.assert_array_equal(shifted.has_pose, [False, True, False, False, False])
    np.testing.assert_array_equal(shifted.pose[1], [1.0, 2.0, 0.5])
    assert at_capture_times(log, 0.0) == (log, 0)
    with pytest.raises(ValueError, match="pose latency"):
        at_capture_times(log, -0.1)


@pytest.mark.parametrize("latency", [0.0, 0.037, 0.1])
@pytest.mark.parametrize("trajectory", ["push-turning", "paper"])
def test_the_latency_is_found_from_the_headings_alone(sim, latency, trajectory):
    # 300 heading samples of 0.3 deg against the encoders' heading, yaw rate changing by
    # ~0.2 rad/s: about 1 ms; the stated std must cover the error
    run = sim(3, trajectory=trajectory, duration=30.0,
              sensors=SensorSpec(outlier_probability=0.02))
    found = estimate_latency(late(run, latency), run_geometry())
    assert found.std < 0.002
    assert abs(found.latency - latency) <= 4 * found.std
    assert found.used >= run.log.has_pose.sum() - run.outliers.size - 3  # outliers set aside
    assert found.heading_rms == pytest.approx(np.radians(0.3), rel=0.2)


def test_a_steady_turn_cannot_tell_a_latency_from_a_heading_offset(sim):
    # the semicircle turns at one rate: a delay is a constant heading offset, and the std says so
    found = estimate_latency(late(sim(0, trajectory="semicircle", duration=30.0), 0.05),
                             run_geometry())
    assert found.std > 0.01
