"""One filter per caster module, sharing only the pose sensor."""

from __future__ import annotations

import numpy as np

from estimation.base import DrivenWheels, NoiseModel
from estimation.decentralized import reference_pose, reference_pose_jacobian


def test_reference_pose_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    state = rng.normal(size=5)
    H = reference_pose_jacobian(state)
    eps = 1e-6
    for j, unit in enumerate(np.eye(5) * eps):
        numeric = (reference_pose(state + unit) - reference_pose(state - unit)) / (2 * eps)
        np.testing.assert_allclose(H[:, j], numeric, atol=1e-8)


def test_modules_are_independent_filters(make, sim, replay_log):
    est = make("decentralized")
    replay_log(est, sim(0, duration=5.0))
    P = est.P
    for i in range(4):
        for j in range(4):
            if i != j:
                assert not P[5 * i : 5 * i + 5, 5 * j : 5 * j + 5].any()


def test_every_module_restarts_on_the_first_sample(make):
    est = make("decentralized")
    sample = np.array([0.4, -0.2, 2.0])
    est.update(sample)
    for kf in est.modules:
        np.testing.assert_allclose(reference_pose(kf.x), sample, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(kf.P) > 0)


def test_fused_pose_and_twist_follow_the_truth(make, sim, replay_log):
    run = sim(1)
    est = make("decentralized")
    replay_log(est, run)
    # the last sample's noise (5 mm, 0.3 deg) dominates the pose error
    assert np.abs(est.pose[:2] - run.true_pose[-1, :2]).max() <= 0.015
    # twist of the last encoder interval: the object is at rest at the end of the log;
    # per-interval quantisation noise ~1.2 mm/s on pivot velocities, ~0.07 rad/s on w per module
    np.testing.assert_allclose(est.twist, run.true_twist[-1], atol=0.1)


def test_a_module_the_pose_sensor_denies_restarts_without_fusing(make, sim, replay_log):
    from estimation.faults import inject_fault

    run = sim(0, duration=10.0)
    log = inject_fault(run.log, "step", caster=2, start=4.0)  # caster 2's wheel jumps 100 rad
    est = make("decentralized")
    replay_log(est, type(run)(log=log, true_positions=run.true_positions,
                              true_pose=run.true_pose, true_twist=run.true_twist))
    # its interval up to the next sample is left out, its mounting estimate kept honest
    assert [(r.caster, r.reason) for r in est.rejected_encoders] == [
        (2, "disagrees with the pose sensor")]
    span = est.rejected_encoders[0]
    assert span.start <= 4.0 <= span.end and span.end - span.start <= 0.1 + 1e-9
    error = np.abs(est.positions - run.true_positions)
    assert np.all(error <= 4.5 * est.position_std)


def test_rows_missing_restart_every_pivot_from_the_next_sample(make, sim, replay_log):
    from estimation.faults import inject_fault

    run = sim(1, duration=10.0)
    log = inject_fault(run.log, "missing-rows", start=4.0, duration=1.0)
    keep = np.isin(run.log.t, log.t)
    est = make("decentralized")
    replay_log(est, type(run)(log=log, true_positions=run.true_positions,
                              true_pose=run.true_pose[keep], true_twist=run.true_twist[keep]))
    assert sorted(r.caster for r in est.rejected_encoders) == [0, 1, 2, 3]
    assert {r.reason for r in est.rejected_encoders} == {"missing rows"}
    assert est.rejected == 0  # nothing the sensor said was refused
    assert np.all(np.abs(est.positions - run.true_positions) <= 4.5 * est.position_std)


def test_a_module_alone_reports_its_shift_once_its_variance_is_a_quarter_of_the_prior(make):
    # driven wheels: a module cannot check its wheels against the others', so a caster whose
    # data have not cut its std to module_report_after of the prior stays at its nominal position
    noise = NoiseModel(wheel_rate_std=2.0, position_prior_std=0.03, driven=DrivenWheels())
    est = make("decentralized", noise=noise)
    prior = noise.position_prior_std
    shift = np.array([0.02, -0.01])
    ratios = [1.0, noise.driven.report_after, 0.55, 0.45]  # the std each module reached
    for kf, ratio in zip(est.modules, ratios, strict=True):
        kf.x[3:5] += shift
        kf.P[3:5, 3:5] = np.eye(2) * (ratio * prior) ** 2
    reported = [i for i in range(4) if np.any(est.positions[i] != est.nominal[i])]
    assert reported == [3]
    np.testing.assert_allclose(est.positions[3], est.nominal[3] + shift)
    np.testing.assert_allclose(est.position_std[:3], prior)
    np.testing.assert_allclose(est.position_std[3], 0.45 * prior)
