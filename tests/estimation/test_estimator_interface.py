"""Behaviour every online estimator shares (estimation.base.CasterEstimator), via the factory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimation.base import CasterEstimator, NoiseModel
from estimation.simulate import SensorSpec

PRIOR = NoiseModel().position_prior_std  # [m]

# Largest caster-position error after 20 s of push-turning, casters up to 7 cm off nominal.
# coupled / decentralized: the common offset of the casters is limited by the pose sensor
# (5 mm, ~200 samples, heading spread 0.65-0.9 rad: sqrt(CRLB) 0.5-0.85 mm per coordinate),
# so 4 mm is over 4.5 sigma of the worst layout (the decentralized filter is not efficient).
# paper: only the pose trajectory informs it (its odometry throws the caster redundancy
# away), measured 4-8 cm on these logs; it must at least not end worse than the 7 cm
# placement error plus its own 2 sigma.
BOUND = {"coupled": 0.004, "decentralized": 0.004, "steering": 0.004}
"""Largest final error [m] on the turning logs of the estimators that reach the CRLB's
millimetres; any other must end within its prior and twice its std."""


NOMINAL4 = np.array([[0.5, 0.3], [-0.5, 0.3], [-0.5, -0.3], [0.5, -0.3]])  # conftest's layout


def test_first_predict_only_stores_the_reading(make, online_name):
    est = make(online_name, initial_pose=(0.0, 0.0, 0.0))
    x0, P0 = est.x.copy(), est.P.copy()
    est.predict(np.ones(12), dt=123.0)  # dt is ignored on the first call
    np.testing.assert_array_equal(est.x, x0)
    np.testing.assert_array_equal(est.P, P0)


def test_views_have_documented_shapes(make, sim, replay_log, online_name):
    run = sim(0, duration=5.0)
    est = make(online_name)
    replay_log(est, run)
    n = 4
    assert est.positions.shape == (n, 2) and est.position_std.shape == (n, 2)
    assert est.pose.shape == (3,) and est.twist.shape == (3,)
    cov = est.position_covariance
    assert cov.shape == (2 * n, 2 * n)
    np.testing.assert_allclose(cov, cov.T, atol=1e-15)
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), est.position_std.ravel(), rtol=1e-9)
    assert est.P.shape == (est.x.size, est.x.size)


def test_pose_is_unknown_until_the_first_sample_then_taken_from_it(make, online_name):
    est = make(online_name)
    assert np.all(np.isnan(est.pose))
    sample = np.array([1.0, -2.0, 3.0])
    assert est.update(sample) is True
    np.testing.assert_allclose(est.pose, sample, atol=1e-12)


def test_update_none_is_a_skip(make, online_name):
    est = make(online_name, initial_pose=(0.0, 0.0, 0.0))
    x0 = est.x.copy()
    assert est.update(None) is False
    np.testing.assert_array_equal(est.x, x0)
    assert np.all(np.isnan(est.y)) and math.isnan(est.nis)


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda e: e.predict(np.zeros(11), 0.01), "encoders"),
        (lambda e: e.predict(np.r_[np.zeros(11), np.nan], 0.01), "encoders"),
        (lambda e: e.predict(np.zeros(12), 0.0), "dt"),
        (lambda e: e.predict(np.zeros(12), float("nan")), "dt"),
        (lambda e: e.predict(np.zeros(12), "0.01"), "dt"),
        (lambda e: e.update(np.zeros(2)), "pose"),
        (lambda e: e.update(np.array([0.0, np.inf, 0.0])), "pose"),
    ],
)
def test_bad_input_raises_value_error_naming_it_and_leaves_the_state(
    make, online_name, call, field
):
    est = make(online_name, initial_pose=(0.0, 0.0, 0.0))
    est.predict(np.zeros(12), 0.01)
    x0 = est.x.copy()
    with pytest.raises(ValueError, match=field):
        call(est)
    np.testing.assert_array_equal(est.x, x0)
    est.predict(np.full(12, 0.01), 0.01)  # still usable
    assert np.all(np.isfinite(est.x))


@pytest.mark.parametrize("seed", [0, 1])
def test_converges_on_a_turning_log(make, sim, replay_log, online_name, seed):
    run = sim(seed)
    est = make(online_name)
    replay_log(est, run)
    error = np.abs(est.positions - run.true_positions)
    initial = np.abs(np.array(NOMINAL4) - run.true_positions).max()
    # honest uncertainty: every coordinate within 4.5 of its reported standard deviations
    assert np.all(error <= 4.5 * est.position_std)
    if online_name in BOUND:
        assert error.max() <= BOUND[online_name]
    else:
        assert error.max() < initial + 2 * est.position_std.max()


def test_pure_translation_leaves_the_positions_at_the_prior(make, sim, replay_log, online_name):
    # w = 0: the joint rates do not depend on (a_i, b_i) (eq. (2)), nothing to learn
    run = sim(0, trajectory="translation", duration=10.0)
    est = make(online_name)
    replay_log(est, run)
    assert np.all(est.position_std >= 0.85 * PRIOR)
    # no divergence: within the prior spread of the nominal layout
    assert np.abs(est.positions - np.array(NOMINAL4)).max() <= 2 * PRIOR
    assert np.all(np.isfinite(est.pose))


def test_outlier_poses_are_gated_and_do_not_spoil_the_estimate(make, sim, replay_log, online_name):
    sensors = SensorSpec(outlier_probability=0.05)
    run = sim(0, sensors=sensors)
    est = make(online_name)
    replay_log(est, run)
    n_outliers = run.outliers.size
    assert n_outliers > 3
    # gross errors are >= 15 cm against a ~5 mm innovation spread: every one is refused,
    # and good samples are refused at the gate's false-alarm rate (1e-4) only
    assert n_outliers <= est.rejected <= n_outliers + 2
    clean = make(online_name)
    replay_log(clean, sim(0))
    # the outliers cost at most a few of the 200 samples: nearly the same estimate
    assert np.abs(est.positions - clean.positions).max() <= 2 * clean.position_std.max()


def test_dropouts_are_tolerated(make, sim, replay_log, online_name):
    run = sim(1, sensors=SensorSpec(dropout_probability=0.4))
    est = make(online_name)
    replay_log(est, run)
    assert np.all(np.abs(est.positions - run.true_positions) <= 4.5 * est.position_std)


def test_nis_of_pose_updates_averages_near_three(make, sim, replay_log, online_name):
    run = sim(2)
    result = replay_log(make(online_name), run)
    # chi-square with 3 dof if the filter is consistent; ~200 samples give the mean a
    # standard error of sqrt(6 / 200) = 0.17; the white-noise encoder model is pessimistic
    # (quantisation errors telescope), so the filter may sit a little below 3
    assert result.nis.size > 150
    assert 2.0 <= result.nis.mean() <= 4.0


def test_covariance_stays_symmetric_positive_definite_over_a_long_rough_log(
    make, sim, replay_log, online_name
):
    sensors = SensorSpec(outlier_probability=0.05, dropout_probability=0.2)
    run = sim(3, sensors=sensors, duration=30.0)
    result = replay_log(make(online_name), run, check_every=25)
    assert result.min_eigenvalue > 0.0
    assert result.max_asymmetry <= 1e-12


class PoseOnly(CasterEstimator):
    """The smallest estimator on the shared pose step: the state is the pose, each sample is
    taken as it is, and the hooks are recorded."""

    name = "pose-only"

    def __init__(self, geometry, nominal) -> None:
        super().__init__(geometry, nominal)
        self.x, self.P = np.zeros(3), np.eye(3) * 1e-6
        self.hooks: list[str] = []

    def predict(self, encoders, dt) -> None:
        self.encoder_step(encoders, dt)

    def _before_pose_update(self, z) -> None:
        self.hooks.append("before" if z is not None else "before, no sample")

    def _fuse_pose(self, z, y, S) -> None:
        self.hooks.append("fuse")
        self.x = z.copy()

    def _restart_pose(self, z) -> None:
        self.hooks.append("restart")
        self.x = z.copy()

    positions = property(lambda self: self.nominal.copy())
    position_std = property(lambda self: np.zeros_like(self.nominal))
    pose = property(lambda self: self.x.copy())
    twist = property(lambda self: np.zeros(3))


def test_the_shared_pose_step_starts_gates_and_restarts():
    from estimation.kinematics import CasterGeometry

    est = PoseOnly(CasterGeometry(), NOMINAL4)
    assert est.update(None) is False and est.hooks == ["before, no sample"]
    est.hooks.clear()
    assert est.update([1.0, 2.0, np.pi - 0.001]) is True and est.hooks == ["before", "restart"]
    np.testing.assert_array_equal(est.y, np.zeros(3))
    est.predict(np.zeros(12), 0.0)
    est.predict(np.zeros(12), 0.1)
    est.hooks.clear()
    # innovation with the heading wrapped: pi - 0.001 to -pi + 0.001 is a small turn
    assert est.update([1.001, 2.0, -np.pi + 0.001]) is True and est.hooks == ["before", "fuse"]
    assert est.y[2] == pytest.approx(0.002)
    # a sample 1 m off is an outlier: rejected, with the time on the estimator's clock
    est.hooks.clear()
    assert est.update([2.0, 2.0, -3.0]) is False and est.hooks == ["before"]
    assert est.rejected == 1 and est.rejected_pose_times == [pytest.approx(0.1)]
    # restart_after of them in a row: the filter, not the sensor, is wrong
    for _ in range(est.restart_after - 2):
        est.update([2.0, 2.0, -3.0])
    est.hooks.clear()
    assert est.update([2.0, 2.0, -3.0]) is True and est.hooks == ["before", "restart"]
    assert est.restarts == 1 and est.rejected == est.restart_after - 1


def test_rejected_encoder_spans_are_merged_per_caster_and_reason():
    from estimation.kinematics import CasterGeometry

    est = PoseOnly(CasterGeometry(), NOMINAL4)
    est.reject_encoders(1, 0.0, 0.1, "slip")
    est.reject_encoders(2, 0.0, 0.1, "slip")
    est.reject_encoders(1, 0.1, 0.2, "slip")  # continues caster 1's span
    est.reject_encoders(1, 0.5, 0.6, "slip")  # a new span
    est.reject_encoders(1, 0.6, 0.7, "other")  # another reason
    assert [tuple(r) for r in est.rejected_encoders] == [
        (1, 0.0, 0.2, "slip"), (2, 0.0, 0.1, "slip"), (1, 0.5, 0.6, "slip"),
        (1, 0.6, 0.7, "other")]


def test_the_clock_tells_a_gap():
    from estimation.kinematics import CasterGeometry

    est = PoseOnly(CasterGeometry(), NOMINAL4)
    for dt in [0.0] + [0.01] * 20 + [0.015, 0.02]:  # jitter and one dropped row: no gap
        est.predict(np.zeros(12), dt)
        assert not est.gap
    est.predict(np.zeros(12), 0.5)
    assert est.gap and est.clock == pytest.approx(0.735)
    est.predict(np.zeros(12), 0.01)
    assert not est.gap


def test_every_estimator_uses_the_shared_pose_step_or_its_own(make, online_name):
    est = make(online_name)
    uses_it = type(est).update is CasterEstimator.update
    # coupled keeps its own until it adopts the shared one; the others use it
    assert uses_it or online_name == "coupled"
