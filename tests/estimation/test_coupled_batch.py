"""The batched form of ``coupled``: env ``k`` gives what its single estimator gives."""

from __future__ import annotations

import numpy as np
import pytest

from estimation.base import CasterEstimator, DrivenWheels, NoiseModel
from estimation.batched import BATCHED_FORMS, batched_form
from estimation.coupled import CoupledEstimator
from estimation.coupled_batch import BatchedCoupledEstimator
from estimation.kinematics import CasterGeometry
from estimation.simulate import SensorSpec

GEOMETRY = CasterGeometry()
NOMINAL4 = np.array(((0.5, 0.3), (-0.5, 0.3), (-0.5, -0.3), (0.5, -0.3)))
# the batched sums and solves add in another order: rounding (1e-16 relative), which a filter
# amplifies where a state is weakly observed (one caster's position, seen through the pose
# sensor alone, to ~1e-9 m); a branch taken differently would move the estimate by ~1e-3
TOLERANCE = 1e-7


def _slipped(run, caster: int, start: int, rows: int, extra: float) -> np.ndarray:
    """The run's encoders with one left wheel ``extra`` [rad/s] too fast for ``rows`` rows."""
    encoders = run.log.encoders.copy()
    encoders[:, 3 * caster] += np.clip(np.arange(len(encoders)) - start, 0, rows) * extra / 100.0
    return encoders


def _lockstep(runs, encoders, noise, initial, corrupt=None, **options):
    """Feed env ``k`` of a batched estimator and a single one the same rows; the largest
    difference of their views and both estimators."""
    k, n = len(runs), runs[0].true_positions.shape[0]
    nominal = np.repeat(NOMINAL4[None, :n], k, axis=0)
    batch = BatchedCoupledEstimator(GEOMETRY, k, n, noise, **options)
    singles = [CoupledEstimator(GEOMETRY, nominal[i], noise, initial[i], **options)
               for i in range(k)]
    batch.start(range(k), nominal, None if initial[0] is None else np.array(initial))
    worst = 0.0
    t = runs[0].log.t
    for row in range(len(t)):
        if corrupt is not None and row == corrupt[0]:  # what an undetected slip would leave
            for i, est in enumerate(singles):
                est.x[3:5] += corrupt[1]
                batch.x[i, 3:5] += corrupt[1]
        dt = float(t[row] - t[row - 1]) if row else 0.0
        poses = np.array([run.log.pose[row] for run in runs])
        arrived = np.isfinite(poses[:, 0])
        batch.predict(np.array([enc[row] for enc in encoders]), dt)
        batch.update(np.where(arrived[:, None], poses, 0.0), arrived)
        for i, est in enumerate(singles):
            est.predict(encoders[i][row], dt)
            est.update(poses[i] if arrived[i] else None)
        for name in ("pose", "twist", "positions", "position_std"):
            single = np.array([getattr(est, name) for est in singles])
            both = np.isfinite(single)
            assert (np.isfinite(getattr(batch, name)) == both).all(), (row, name)
            worst = max(worst, float(np.abs(getattr(batch, name)[both] - single[both]).max()))
    return worst, batch, singles


def test_the_default_estimator_has_this_batched_form():
    assert batched_form("coupled") is BatchedCoupledEstimator
    assert "coupled" in BATCHED_FORMS and batched_form("paper") is None


def test_clean_and_slipping_logs_give_each_env_its_single_estimate(sim):
    """Push-turning logs, one with a slipping wheel (the leave-one-out trials), one with two
    (no two modules agree: the rigid fit of the pivots), given the start pose or not."""
    runs = [sim(0), sim(1), sim(1), sim(2)]
    encoders = [runs[0].log.encoders, runs[1].log.encoders,
                _slipped(runs[2], 2, 800, 50, 3.0), _slipped(runs[3], 0, 600, 100, 3.0)]
    encoders[3] = encoders[3] + (_slipped(runs[3], 2, 600, 100, 3.0) - runs[3].log.encoders)
    for initial in ([None] * 4, [run.true_pose[0] for run in runs]):
        worst, batch, singles = _lockstep(runs, encoders, NoiseModel(), initial)
        assert worst <= TOLERANCE
        for name in ("slipped", "inconsistent", "fusions", "rejected", "restarts"):
            assert getattr(batch, name).tolist() == [getattr(est, name) for est in singles]
    assert batch.slipped[2] >= 4 and batch.inconsistent[3] >= 9  # the branches were taken


def test_a_misplacement_restart_and_gated_poses_match(sim):
    """Caster 0's estimate corrupted by 2 cm (the misplacement restart), and a pose sensor
    with outliers and dropouts (the chi-square gate, its rejections and a lost lock)."""
    sensors = SensorSpec(outlier_probability=0.05, dropout_probability=0.1)
    runs = [sim(1), sim(1), sim(3, sensors=sensors), sim(4, sensors=sensors)]
    encoders = [run.log.encoders for run in runs]
    initial = [run.true_pose[0] for run in runs]
    worst, batch, singles = _lockstep(runs, encoders, NoiseModel(), initial,
                                      corrupt=(1000, (0.02, -0.01)))
    assert worst <= TOLERANCE
    assert batch.position_restarts.tolist() == [est.position_restarts for est in singles]
    assert batch.position_restarts[0] >= 1 and batch.rejected[2:].sum() >= 1


@pytest.mark.parametrize("n", [1, 2, 4])
def test_driven_wheels_and_other_caster_counts(sim, n):
    """The env's noise model (driven wheels: the yaw check against the pose, the turn rate, the
    slip hold, the positions reported at the prior) for one, two and four casters."""
    noise = NoiseModel(wheel_rate_std=2.0, driven=DrivenWheels())
    nominal = tuple(map(tuple, NOMINAL4[:n]))
    runs = [sim(seed, nominal=nominal) for seed in (0, 1, 2)]
    encoders = [run.log.encoders for run in runs]
    if n >= 2:
        encoders[1] = _slipped(runs[1], n - 1, 500, 80, 3.0)
    worst, batch, singles = _lockstep(runs, encoders, noise, [run.true_pose[0] for run in runs])
    assert worst <= TOLERANCE
    assert batch.slipped.tolist() == [est.slipped for est in singles]


# the majority rule of the yaw consensus counts all modules in coupled.py from its estimator clock
# on (estimation.base.CasterEstimator.advance_clock); the batched form follows that version
@pytest.mark.skipif(not hasattr(CasterEstimator, "advance_clock"),
                    reason="needs coupled.py with the estimator clock, which the batched form "
                    "follows")
def test_a_module_held_out_while_another_slips(sim):
    """Driven wheels, a second module slipping while the first is still held out after its own
    slip: the yaw consensus then has fewer candidates than modules (its majority rule)."""
    noise = NoiseModel(wheel_rate_std=2.0, driven=DrivenWheels())
    runs = [sim(seed) for seed in (0, 1, 2)]
    encoders = []
    for i, run in enumerate(runs):
        first = _slipped(run, 3, 400 + 40 * i, 60, 3.0)
        encoders.append(first + _slipped(run, 1, 480 + 40 * i, 50, 3.0) - run.log.encoders)
    worst, batch, singles = _lockstep(runs, encoders, noise, [run.true_pose[0] for run in runs])
    assert worst <= TOLERANCE
    assert batch.slipped.tolist() == [est.slipped for est in singles]
    assert batch.inconsistent.tolist() == [est.inconsistent for est in singles]


def test_options_and_a_restarted_env(sim):
    """``slip_check=False`` and a longer fusion interval; an env started again mid-log is a new
    estimator, the others go on."""
    runs = [sim(0), sim(1)]
    encoders = [run.log.encoders for run in runs]
    initial = [run.true_pose[0] for run in runs]
    worst, batch, _ = _lockstep(runs, encoders, NoiseModel(), initial, slip_check=False,
                                fusion_interval=0.25)
    assert worst <= TOLERANCE
    before = batch.positions[0]
    batch.start([1], NOMINAL4[None], np.zeros((1, 3)))
    assert np.array_equal(batch.positions[1], NOMINAL4)
    assert np.array_equal(batch.positions[0], before)
    assert np.array_equal(batch.pose[1], np.zeros(3))
