"""The default estimator with driven wheels (``NoiseModel.driven``): wheel encoders that report
commands, not the ground.

A velocity-servoed wheel turns at its command; where the command was computed from wrong
positions the wheels cannot all roll, and their readings describe rigid motion at the commanded
positions. These logs are built from the true motion (kinematic, as in ``estimation.simulate``)
with the wheel readings replaced by what such commands make them read; the steering encoders and
the pose sensor still see the real motion.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimation.base import DrivenWheels, NoiseModel
from estimation.coupled import CoupledEstimator
from estimation.kinematics import inverse_jacobian, wrap_angle
from estimation.logio import CalibrationLog

from .conftest import GEOMETRY, NOMINAL4, replay

DRIVEN = NoiseModel(position_prior_std=0.035, wheel_rate_std=2.0, driven=DrivenWheels())
"""The env's noise model for its default placement (up to 7 cm: 3.5 cm prior std here)."""


def _commanded(run, commanded_positions: np.ndarray, share: float = 1.0):
    """The run with wheel readings that follow commands computed at ``commanded_positions`` by
    ``share`` of the way from the real rolling (per sample, eq. (2) rows 1-2 at the true and at
    the commanded positions, the true twist and the true link angles, which the steering
    encoders read as they are), floored to counts like the encoders."""
    log = run.log
    q = 2.0 * math.pi / NoiseModel().counts_per_rev
    n = commanded_positions.shape[0]
    steering = log.encoders[:, 2::3]
    wheels = np.zeros((len(log.t), n, 2))
    true_wheels = np.zeros((len(log.t), n, 2))  # unquantised, accumulated
    for k in range(len(log.t) - 1):
        dt = log.t[k + 1] - log.t[k]
        phi = steering[k] + 0.5 * wrap_angle(steering[k + 1] - steering[k])
        twist = 0.5 * (run.true_twist[k] + run.true_twist[k + 1])
        rates = [(inverse_jacobian(GEOMETRY, p[:, 0], p[:, 1], phi) @ twist)[:, :2]
                 for p in (run.true_positions, commanded_positions)]
        true_wheels[k + 1] = true_wheels[k] + (rates[0] + share * (rates[1] - rates[0])) * dt
    wheels = np.floor(true_wheels / q) * q
    encoders = log.encoders.copy()
    encoders[:, 0::3], encoders[:, 1::3] = wheels[:, :, 0], wheels[:, :, 1]
    return CalibrationLog(t=log.t, encoders=encoders, pose=log.pose)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_readings_that_follow_commands_from_wrong_positions_are_not_believed(sim, seed):
    # the commands come from the nominal layout (what resolved-rate/nominal does) while the
    # casters sit up to 7 cm off it, and the wheel readings follow the commands half of the way
    # from the real rolling (creep and slides). The estimate must not follow them to nominal:
    # it ends closer to the truth than to the commanded layout, with an honest std
    run = sim(seed)
    commanded = np.array(NOMINAL4)
    log = _commanded(run, commanded, share=0.5)
    driven = type(run)(log=log, true_positions=run.true_positions, true_pose=run.true_pose,
                       true_twist=run.true_twist)
    est = CoupledEstimator(GEOMETRY, NOMINAL4, DRIVEN)
    replay(est, driven)
    error = np.linalg.norm(est.positions - run.true_positions, axis=1)
    followed = np.linalg.norm(est.positions - commanded, axis=1)
    assert error.max() < 0.5 * followed.max()
    assert np.all(np.abs(est.positions - run.true_positions) <= 4.5 * est.position_std)


def test_the_prior_is_kept_when_every_wheel_row_is_corrupted(sim):
    # every wheel of every module slides at random (a random walk of up to a few rad/s on top
    # of its motion): no module's yaw agrees with another's, nothing can be learnt from the
    # wheels, and the reported positions are the prior, with the prior's std
    run = sim(0)
    rng = np.random.default_rng(5)
    encoders = run.log.encoders.copy()
    drift = np.cumsum(rng.normal(0.0, 0.05, (len(encoders), encoders.shape[1] // 3, 2)), axis=0)
    encoders[:, 0::3] += drift[:, :, 0]
    encoders[:, 1::3] += drift[:, :, 1]
    log = CalibrationLog(t=run.log.t, encoders=encoders, pose=run.log.pose)
    corrupted = type(run)(log=log, true_positions=run.true_positions, true_pose=run.true_pose,
                          true_twist=run.true_twist)
    est = CoupledEstimator(GEOMETRY, NOMINAL4, DRIVEN)
    replay(est, corrupted)
    assert np.array_equal(est.positions, np.array(NOMINAL4))
    assert np.all(est.position_std == DRIVEN.position_prior_std)
    assert est.inconsistent >= 0.9 * est.fusions
    # the pose still follows the pose sensor (5 mm): within a few of its std at the end
    assert np.hypot(*(est.pose[:2] - run.true_pose[-1, :2])) <= 4 * DRIVEN.pose_position_std


def test_rolling_driven_wheels_place_the_casters(sim):
    # the same log with the wheels reading the true motion (commands at the true positions:
    # every wheel rolls): the driven model learns the positions from them, honestly
    run = sim(1)
    est = CoupledEstimator(GEOMETRY, NOMINAL4, DRIVEN)
    replay(est, run)
    error = np.abs(est.positions - run.true_positions)
    assert error.max() <= 0.005
    assert np.all(error <= 4.5 * est.position_std)
