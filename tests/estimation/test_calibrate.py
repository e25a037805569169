"""The calibration runner: how it replays a log, what it reports, the log-level odometry and the
excitation verdict, and the bundled example."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import ArrayLike

from estimation.base import CasterEstimator, NoiseModel
from estimation.calibrate import (
    ACCURACY,
    EXCITATION_WINDOW,
    HISTORY_SAMPLES,
    MIN_EXCITATION,
    OFFLINE_SNAPSHOTS,
    POORLY_EXCITED,
    calibrate,
    dead_reckon,
    excitation,
    noise_floor,
    odometry_rmse,
    plot,
)
from estimation.data import example_paths, example_truth
from estimation.data.make_example import make_example
from estimation.factory import estimator_names
from estimation.kinematics import CasterGeometry, FloatArray
from estimation.logio import CalibrationLog, read_geometry, read_log
from estimation.simulate import SensorSpec, SimulatedRun, simulate_log

GEOMETRY = CasterGeometry()
NOMINAL = np.array([[0.5, 0.3], [-0.5, 0.3], [-0.5, -0.3], [0.5, -0.3]])
TRUE = NOMINAL * 1.06  # a 6 % layout scale error: the yaw rate from nominal odometry is 6 % off
QUANTUM = 2 * math.pi / SensorSpec().counts_per_rev  # encoder resolution [rad]
EXACT_POSE = SensorSpec(encoder_rate=50.0, pose_position_std=1e-12, pose_heading_std=1e-12)


class FixedAnswer(CasterEstimator):
    """Test double: reports a given answer, with a std shrinking as 1/sqrt(pose samples), and
    records how it was driven. The pose is the last sensor sample."""

    name = "fixed"

    def __init__(self, geometry: CasterGeometry, nominal: ArrayLike, answer: ArrayLike) -> None:
        super().__init__(geometry, nominal)
        self.answer = np.asarray(answer, dtype=float)
        self.calls: list[tuple[str, object]] = []
        self.poses_used = 0
        self.queries = 0  # reads of positions
        self._pose = np.full(3, np.nan)

    def predict(self, encoders: ArrayLike, dt: float) -> None:
        self.encoder_step(encoders, dt)
        self.calls.append(("predict", dt))

    def update(self, pose: ArrayLike | None) -> bool:
        self.calls.append(("update", None if pose is None else self.check_pose(pose).copy()))
        if pose is None:
            return False
        self._pose = self.check_pose(pose)
        self.poses_used += 1
        return True

    @property
    def positions(self) -> FloatArray:
        self.queries += 1
        return self.answer.copy()

    @property
    def position_std(self) -> FloatArray:
        return np.full_like(self.answer, 0.1 / math.sqrt(1 + self.poses_used))

    @property
    def pose(self) -> FloatArray:
        return self._pose.copy()

    @property
    def twist(self) -> FloatArray:
        return np.zeros(3)


@pytest.fixture(scope="module")
def run() -> SimulatedRun:
    return simulate_log(GEOMETRY, TRUE, duration=20.0, sensors=EXACT_POSE, seed=5)


def path_length(run: SimulatedRun) -> float:
    return float(np.hypot(*np.diff(run.true_pose[:, :2], axis=0).T).sum())


def test_replay_predicts_then_updates_every_row(run: SimulatedRun) -> None:
    est = FixedAnswer(GEOMETRY, NOMINAL, TRUE)
    calibrate(run.log, GEOMETRY, NOMINAL, estimator=est)
    log = run.log
    assert [c[0] for c in est.calls] == ["predict", "update"] * log.t.size
    dts = [c[1] for c in est.calls[2::2]]  # the first dt is ignored by contract
    assert np.allclose(dts, np.diff(log.t), rtol=0, atol=1e-12)
    poses = [c[1] for c in est.calls[1::2]]
    assert [p is not None for p in poses] == log.has_pose.tolist()
    assert all(np.array_equal(p, log.pose[k]) for k, p in enumerate(poses) if p is not None)


def test_history_is_sparse_and_covers_the_log(run: SimulatedRun) -> None:
    log = run.log
    hist = calibrate(log, GEOMETRY, NOMINAL, estimator=FixedAnswer(GEOMETRY, NOMINAL, TRUE)).history
    assert hist.positions.shape == hist.std.shape == (hist.t.size, 4, 2)
    # One snapshot per duration / HISTORY_SAMPLES (rounded up to whole rows), plus the last row.
    assert HISTORY_SAMPLES / 2 <= hist.t.size <= HISTORY_SAMPLES + 2
    assert hist.t[0] == log.t[np.flatnonzero(log.has_pose)[0]] and hist.t[-1] == log.t[-1]
    assert np.all(np.diff(hist.t) > 0)
    # The double's std falls as 1/sqrt(pose samples): the history must show it falling.
    assert np.all(np.diff(hist.std[:, 0, 0]) <= 0) and hist.std[-1, 0, 0] < hist.std[0, 0, 0]
    every = calibrate(log, GEOMETRY, NOMINAL, estimator=FixedAnswer(GEOMETRY, NOMINAL, TRUE),
                      history_every=2.0).history
    gaps = np.diff(every.t[:-1])  # the last snapshot is the last row, whenever it falls
    row = float(np.max(np.diff(log.t)))
    assert np.all(gaps >= 2.0 - 1e-9) and np.all(gaps < 2.0 + row + 1e-9)


class OfflineAnswer(FixedAnswer):
    """The double, declared offline: every query would cost a whole solve."""

    online = False


def test_offline_estimator_is_queried_sparingly(run: SimulatedRun) -> None:
    est = OfflineAnswer(GEOMETRY, NOMINAL, TRUE)
    hist = calibrate(run.log, GEOMETRY, NOMINAL, estimator=est).history
    # Snapshots at doubling times ending with the whole log: the sum of the solved prefixes is
    # under twice the log, whatever its length.
    assert hist.t.size == OFFLINE_SNAPSHOTS and hist.t[-1] == run.log.t[-1]
    span = run.log.duration
    targets = span * 2.0 ** -np.arange(OFFLINE_SNAPSHOTS - 1, -1, -1.0)
    row = float(np.max(np.diff(run.log.t)))
    assert np.all(np.abs((hist.t - run.log.t[0]) - targets) <= row + 1e-9)  # next row at/after
    assert est.queries == OFFLINE_SNAPSHOTS + 1  # and once for the final answer


class GatingAnswer(FixedAnswer):
    """The double, refusing every other pose sample as an outlier."""

    def update(self, pose: ArrayLike | None) -> bool:
        if pose is not None and (self.poses_used + self.rejected) % 2:
            self.rejected += 1
            return False
        return super().update(pose)


class PickyOffline(OfflineAnswer):
    """Offline double that cannot solve a prefix of under 5 s (raises, as a solver may)."""

    elapsed = 0.0  # [s] of log seen

    def predict(self, encoders: ArrayLike, dt: float) -> None:
        self.elapsed += dt if self.calls else 0.0
        super().predict(encoders, dt)

    @property
    def positions(self) -> FloatArray:
        if self.elapsed < 5.0:
            raise ValueError("too little data")
        return super().positions


def test_unsolvable_prefix_of_an_offline_estimator_leaves_a_gap(run: SimulatedRun) -> None:
    hist = calibrate(run.log, GEOMETRY, NOMINAL, estimator=PickyOffline(GEOMETRY, NOMINAL, TRUE),
                     history_every=1.0).history
    assert hist.t[0] >= run.log.t[0] + 5.0 - 1e-9 and hist.t[-1] == run.log.t[-1]
    assert np.all(np.diff(hist.t) > 0) and hist.t.size == hist.positions.shape[0]


def test_many_rejected_poses_are_reported(run: SimulatedRun) -> None:
    result = calibrate(run.log, GEOMETRY, NOMINAL, estimator=GatingAnswer(GEOMETRY, NOMINAL, TRUE))
    sensor_rows = int(run.log.has_pose.sum())
    assert result.rejected_poses == sensor_rows // 2
    assert any(f"{sensor_rows // 2} of {sensor_rows} pose samples rejected" in w
               for w in result.warnings)
    assert result.to_json()["rejected_poses"] == sensor_rows // 2


def test_result_json_has_the_documented_shape() -> None:
    nominal = np.array([[0.5, 0.0], [-0.5, 0.3], [0.0, -0.3]])  # zero coordinates: no delta
    answer = np.array([[0.52, 0.01], [-0.49, 0.33], [0.02, -0.27]])
    sim = simulate_log(GEOMETRY, answer, duration=10.0, sensors=EXACT_POSE, seed=1)
    result = calibrate(sim.log, GEOMETRY, nominal, estimator=FixedAnswer(GEOMETRY, nominal, answer))
    doc = json.loads(json.dumps(result.to_json(), allow_nan=False))
    assert list(doc)[:6] == ["estimator", "positions", "position_std", "delta", "odometry_rmse",
                             "excitation"]
    assert doc["estimator"] == "fixed"
    assert np.array_equal(doc["positions"], answer)
    assert np.array_equal(doc["position_std"], result.position_std)
    assert doc["delta"] == [[0.52 / 0.5, None], [-0.49 / -0.5, 0.33 / 0.3], [None, -0.27 / -0.3]]
    assert set(doc["odometry_rmse"]) == {"nominal", "estimated", "noise_floor"}
    assert doc["odometry_rmse"]["estimated"] == odometry_rmse(sim.log, GEOMETRY, answer)
    assert doc["odometry_rmse"]["nominal"] == odometry_rmse(sim.log, GEOMETRY, nominal)
    assert doc["odometry_rmse"]["noise_floor"] == result.odometry_floor
    assert doc["excitation"] == excitation(sim.log, GEOMETRY)
    assert doc["rejected"] == {"encoders": [], "poses": []} and doc["rejected_poses"] == 0
    assert doc["missing_rows"] == [] and doc["unwrapped"] == {}
    assert np.array_equal(doc["position_bound"], result.position_bound)
    assert doc["accuracy"] == ACCURACY and doc["well_excited"] == result.well_excited


def test_dead_reckoning_with_true_positions_follows_the_truth(run: SimulatedRun) -> None:
    track = dead_reckon(run.log, GEOMETRY, TRUE)
    # The simulated encoders floor to a count, so the steering angle reads q/2 low on average:
    # the velocity direction is biased by up to q and the track drifts sideways by up to
    # q * path length. 1 mm covers the one-step midpoint integration at 50 Hz.
    bound = QUANTUM * path_length(run) + 1e-3
    assert np.max(np.hypot(*(track[:, :2] - run.true_pose[:, :2]).T)) < bound
    assert odometry_rmse(run.log, GEOMETRY, TRUE) < bound
    assert odometry_rmse(run.log, GEOMETRY, NOMINAL) > odometry_rmse(run.log, GEOMETRY, TRUE)


def test_dead_reckoning_given_a_start_passes_through_it() -> None:
    sim = simulate_log(GEOMETRY, TRUE, duration=3.0, sensors=EXACT_POSE, seed=2)
    pose = sim.log.pose.copy()
    pose[:7] = np.nan  # the sensor comes up late
    log = CalibrationLog(t=sim.log.t, encoders=sim.log.encoders, pose=pose)
    first = np.flatnonzero(log.has_pose)[0]
    start = np.array([1.0, -2.0, 0.5])
    track = dead_reckon(log, GEOMETRY, TRUE, start=start)
    np.testing.assert_allclose(track[first], start, atol=1e-12)
    # dead-reckoned before the first sample too, and the same motion as the fitted track
    fitted = dead_reckon(log, GEOMETRY, TRUE)
    assert np.all(np.isfinite(track)) and np.all(np.isfinite(fitted))
    np.testing.assert_allclose(np.diff(track[:, 2]), np.diff(fitted[:, 2]), atol=1e-12)
    steps = np.hypot(*np.diff(track[:, :2], axis=0).T)
    np.testing.assert_allclose(steps, np.hypot(*np.diff(fitted[:, :2], axis=0).T), atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_odometry_with_better_positions_is_never_judged_worse(seed: int) -> None:
    # Three casters, one nominal coordinate 0, random turning: the positions that are closer to
    # the truth (here the truth itself) must dead-reckon no worse against the sensor than the
    # nominal ones, whatever the sensor's noise did to its first sample; placement errors of
    # 3-7 cm move the nominal track by centimetres, beyond the sensor's 5 mm.
    nominal = np.array([[0.6, 0.0], [-0.6, 0.4], [-0.6, -0.4]])
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0, 2 * np.pi, 3)
    true = nominal + rng.uniform(0.03, 0.07, 3)[:, None] * np.column_stack([np.cos(angle),
                                                                              np.sin(angle)])
    sim = simulate_log(GEOMETRY, true, duration=30.0, trajectory="swerving", seed=seed)
    result = calibrate(sim.log, GEOMETRY, nominal, estimator=FixedAnswer(GEOMETRY, nominal, true))
    assert result.odometry_rmse_estimated <= result.odometry_rmse_nominal
    # what is left is the sensor: within 20 % of its floor (4 standard errors of the floor's
    # robust estimate from ~300 samples; the true positions' dead reckoning drifts by encoder
    # quantisation only, well under a millimetre here)
    assert result.odometry_rmse_estimated <= 1.2 * result.odometry_floor


def test_noise_floor_is_the_sensors_noise() -> None:
    sigma = 0.004  # [m] per axis
    sim = simulate_log(GEOMETRY, TRUE, duration=30.0, seed=6,
                       sensors=SensorSpec(pose_position_std=sigma, outlier_probability=0.03))
    rows = np.setdiff1d(np.flatnonzero(sim.log.has_pose), sim.outliers)
    track = dead_reckon(sim.log, GEOMETRY, TRUE, rows=rows)
    m = rows.size
    expected = sigma * math.sqrt((2 * m - 3) / m)
    # the robust (MAD) spread of ~600 differences has a relative standard error of ~5 %; the
    # outliers (3 %) must not move it
    assert noise_floor(sim.log, track, rows) == pytest.approx(expected, rel=0.2)
    assert noise_floor(sim.log, track) == pytest.approx(expected, rel=0.2)


def test_a_log_with_gaps_is_placed_segment_by_segment(run: SimulatedRun) -> None:
    log = run.log
    keep = (log.t < 8.0) | (log.t >= 9.0)  # one second of rows missing
    gapped = CalibrationLog(t=log.t[keep], encoders=log.encoders[keep], pose=log.pose[keep])
    track = dead_reckon(gapped, GEOMETRY, TRUE)
    truth = run.true_pose[keep]
    bound = QUANTUM * path_length(run) + 1e-3  # as for the whole log
    assert np.max(np.hypot(*(track[:, :2] - truth[:, :2]).T)) < bound
    result = calibrate(gapped, GEOMETRY, NOMINAL, estimator=LeavingOut(GEOMETRY, NOMINAL, TRUE))
    assert result.missing_rows == ((pytest.approx(7.98), pytest.approx(9.0)),)
    assert "rows missing from t = 7.98 s to 9.00 s" in result.report("log.csv")
    # an estimator that would dead-reckon across the gap is refused the log, naming it
    with pytest.raises(ValueError, match=r"no rows from t = 7\.98 s to 9\.00 s: the fixed "):
        calibrate(gapped, GEOMETRY, NOMINAL, estimator=FixedAnswer(GEOMETRY, NOMINAL, TRUE))


class LeavingOut(FixedAnswer):
    """The double, declaring that it leaves faulty encoder readings out on its own."""

    leaves_out_faults = True


def test_excitation_measures_turning_and_flags_translation() -> None:
    for trajectory in ("push-turning", "semicircle", "paper"):
        sim = simulate_log(GEOMETRY, TRUE, duration=20.0, trajectory=trajectory,
                           sensors=EXACT_POSE, seed=4)
        w, dt = sim.true_twist[:, 2], np.diff(sim.log.t)
        truth = float(np.sum(np.abs(w[:-1]) * dt))
        # Turning summed per window loses at most |dw/dt| W^2 / 4 where w changes sign inside
        # a window; each window's encoder increments are off by at most (r/d + 1) q per module.
        crossings = int(np.sum(np.diff(np.sign(w[np.abs(w) > 0])) != 0))
        w_dot = float(np.max(np.abs(np.diff(w) / dt)))
        windows = math.ceil(sim.log.duration / EXCITATION_WINDOW)
        slack = (crossings * w_dot * EXCITATION_WINDOW**2 / 4
                 + windows * (GEOMETRY.wheel_radius / GEOMETRY.half_track + 1) * QUANTUM)
        assert abs(excitation(sim.log, GEOMETRY) - truth) <= slack, trajectory
        result = calibrate(sim.log, GEOMETRY, NOMINAL,
                           estimator=FixedAnswer(GEOMETRY, NOMINAL, TRUE))
        assert result.well_excited and not result.warnings, trajectory
    sim = simulate_log(GEOMETRY, TRUE, duration=20.0, trajectory="translation", sensors=EXACT_POSE,
                       seed=4)
    result = calibrate(sim.log, GEOMETRY, NOMINAL, estimator=FixedAnswer(GEOMETRY, NOMINAL, TRUE))
    assert result.excitation < MIN_EXCITATION and not result.well_excited
    assert any(POORLY_EXCITED in warning for warning in result.warnings)
    assert result.to_json()["warnings"] == list(result.warnings)
    # no turning, no information: the bound is the prior and no amount of this motion helps
    assert result.turning_needed == math.inf
    np.testing.assert_allclose(result.position_bound, NoiseModel().position_prior_std, rtol=0.02)


def test_excitation_advice_asks_for_enough_turning() -> None:
    def swerve(t: float) -> FloatArray:  # forward with a turn that comes and goes
        return np.array([0.2, 0.0, 0.05 + 0.15 * math.sin(0.7 * t)])

    short = simulate_log(GEOMETRY, TRUE, duration=6.0, trajectory=swerve, seed=3)
    first = calibrate(short.log, GEOMETRY, NOMINAL, estimator=FixedAnswer(GEOMETRY, NOMINAL, TRUE))
    accuracy = 0.4 * float(np.max(first.position_bound))
    result = calibrate(short.log, GEOMETRY, NOMINAL, estimator=FixedAnswer(GEOMETRY, NOMINAL, TRUE),
                       accuracy=accuracy)
    assert not result.well_excited and result.turning_needed > result.excitation
    assert any(w.startswith(f"poorly excited for {1e3 * accuracy:.2f} mm") and
               f"about {result.turning_needed:.3g} rad of turning" in w for w in result.warnings)
    # the information about the positions grows at least as fast as the turning (the heading
    # spread that pins their common offset grows too): the advised turning is enough
    longer = 1.3 * short.log.duration * result.turning_needed / result.excitation  # ramps
    more = simulate_log(GEOMETRY, TRUE, duration=longer, trajectory=swerve, seed=3)
    advised = calibrate(more.log, GEOMETRY, NOMINAL, estimator=FixedAnswer(GEOMETRY, NOMINAL, TRUE),
                        accuracy=accuracy)
    assert advised.excitation >= 0.95 * result.turning_needed
    assert np.max(advised.position_bound) <= accuracy and advised.well_excited


def test_bad_arguments(run: SimulatedRun) -> None:
    with pytest.raises(ValueError, match=r"nominal must have shape \(4, 2\)"):
        calibrate(run.log, GEOMETRY, NOMINAL[:3])
    with pytest.raises(ValueError, match="estimator must be one of"):
        calibrate(run.log, GEOMETRY, NOMINAL, estimator="kalman")
    with pytest.raises(ValueError, match="history_every"):
        calibrate(run.log, GEOMETRY, NOMINAL, estimator=FixedAnswer(GEOMETRY, NOMINAL, TRUE),
                  history_every=-1.0)
    short = CalibrationLog(t=run.log.t[:5], encoders=run.log.encoders[:5], pose=run.log.pose[:5])
    with pytest.raises(ValueError, match="too short"):
        calibrate(short, GEOMETRY, NOMINAL, estimator=FixedAnswer(GEOMETRY, NOMINAL, TRUE))


def test_plot_writes_an_image(tmp_path: Path, run: SimulatedRun) -> None:
    result = calibrate(run.log, GEOMETRY, NOMINAL, estimator=FixedAnswer(GEOMETRY, NOMINAL, TRUE))
    png, svg = tmp_path / "cal.png", tmp_path / "cal.data"
    plot(result, run.log, png)
    plot(result, run.log, svg, format="svg")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"<svg" in svg.read_bytes()[:400]


def test_bundled_example_is_what_the_generator_makes(tmp_path: Path) -> None:
    log_path, geometry_path = example_paths()
    make_example(tmp_path)
    for path in (log_path, geometry_path, log_path.with_name("example_truth.json")):
        assert (tmp_path / path.name).read_bytes() == path.read_bytes(), path.name
    geometry, nominal = read_geometry(geometry_path)
    log = read_log(log_path, n_casters=nominal.shape[0])
    truth = example_truth()
    offsets = np.hypot(*(np.array(truth["true_positions"]) - nominal).T)
    assert np.all(offsets <= truth["placement_error"]) and np.all(offsets > 0)
    assert np.array_equal(truth["nominal"], nominal) and geometry == GEOMETRY
    assert log.n_casters == 4 and math.isclose(log.duration, 30.0)
    assert excitation(log, geometry) > MIN_EXCITATION
    assert sum(p.stat().st_size for p in (log_path, geometry_path)) < 1_000_000


@pytest.mark.parametrize("name", estimator_names())
def test_every_estimator_calibrates_the_example(name: str) -> None:
    log_path, geometry_path = example_paths()
    geometry, nominal = read_geometry(geometry_path)
    log = read_log(log_path, n_casters=nominal.shape[0])
    truth = np.array(example_truth()["true_positions"])
    result = calibrate(log, geometry, nominal, estimator=name)
    assert result.estimator == name and result.well_excited and not result.warnings
    # Within the estimator's own stated uncertainty: 5 sigma (a consistent estimator misses once
    # in ~10^6 coordinates) plus 1 mm for the encoders' floor-quantisation bias no estimator
    # models (q/2 on every steering angle, see the dead-reckoning test).
    assert np.all(np.abs(result.positions - truth) < 5 * result.position_std + 1e-3)
    # The example's casters sit up to 4 cm off nominal: an estimate must beat the nominal
    # positions both in position and in the paper's odometry check (Figs. 10 vs 11).
    assert np.linalg.norm(result.positions - truth) < np.linalg.norm(nominal - truth)
    assert result.odometry_rmse_estimated < result.odometry_rmse_nominal
