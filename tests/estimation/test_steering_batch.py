"""The batched form of ``steering``: env ``k`` gives what its single estimator gives."""

from __future__ import annotations

import numpy as np
import pytest

from caster_env.vector import ActiveCasterVectorEnv
from estimation.base import NoiseModel
from estimation.batched import BatchedEstimator, LoopedEstimators, batched_form
from estimation.steering import SteeringEstimator, SteeringModel
from estimation.steering_batch import BatchedSteeringEstimator

from .conftest import GEOMETRY, NOMINAL4
from .test_coupled_batch import TOLERANCE as COUPLED_TOLERANCE
from .test_coupled_driven import DRIVEN

# The batched sums and solves add in another order: rounding, 1e-16 relative of poses of metres
# and positions of decimetres, which the steering steps carry through their three Gauss-Newton
# solves of at most N rows with condition numbers far below 1e5: 1e-10 leaves a thousand times
# what that makes. A steering row gated, or a module held, in one form and not in the other moves
# the estimate by a share of one row's update (a position std of millimetres to centimetres,
# ~1e-4 m and more), far above. The pushed wheels' steps are the batched coupled form's, whose
# tolerance (test_coupled_batch.py) allows for its weakly observed states.
TOLERANCE = 1e-10
VIEWS = ("pose", "twist", "positions", "position_std")
COUNTS = ("slipped", "inconsistent", "fusions", "rejected", "restarts", "slid_together")
NOMINAL8 = np.concatenate([np.array(NOMINAL4), 0.5 * np.array(NOMINAL4)])


class _Lockstep(BatchedEstimator):
    """The batched form and K single estimators fed the same calls, compared after every
    update: the largest difference of the views and of the states (positions reported at the
    prior hide the state), and each env's counts, summed over its episodes."""

    def __init__(self, n_envs: int, n_casters: int, noise: NoiseModel, **options) -> None:
        self.n_envs, self.noise, self.options = n_envs, noise, options
        self.batch = BatchedSteeringEstimator(GEOMETRY, n_envs, n_casters, noise, **options)
        self.singles: list[SteeringEstimator | None] = [None] * n_envs
        self.totals = {name: np.zeros(n_envs, np.int64) for name in COUNTS}
        self.worst = 0.0

    def start(self, envs, nominal, initial_pose) -> None:
        for env in envs:
            self._count(env)
        self.batch.start(envs, nominal, initial_pose)
        for row, env in enumerate(envs):
            self.singles[env] = SteeringEstimator(
                GEOMETRY, nominal[row], self.noise,
                None if initial_pose is None else initial_pose[row], **self.options)

    def predict(self, encoders, dt, envs=slice(None)) -> None:
        self.batch.predict(encoders, dt, envs)
        for row, env in enumerate(np.arange(self.n_envs)[envs]):
            self.singles[env].predict(encoders[row], dt)

    def update(self, poses, arrived, envs=slice(None)) -> None:
        self.batch.update(poses, arrived, envs)
        for row, env in enumerate(np.arange(self.n_envs)[envs]):
            self.singles[env].update(poses[row] if arrived[row] else None)
        for name in VIEWS:
            single = np.array([getattr(est, name) for est in self.singles])
            both = np.isfinite(single)
            batched = getattr(self.batch, name)
            assert (np.isfinite(batched) == both).all(), name
            self.worst = max(self.worst, float(np.abs(batched[both] - single[both]).max()))
        started = np.array([est._started for est in self.singles])
        if started.any():
            x = np.array([est.x for est, go in zip(self.singles, started, strict=True) if go])
            self.worst = max(self.worst, float(np.abs(self.batch.x[started] - x).max()))

    def finish(self) -> None:
        """Check the counts of the episodes still running and add them to the totals."""
        for env in range(self.n_envs):
            self._count(env)
            self.singles[env] = None

    def _count(self, env: int) -> None:
        """The counts of env ``env``'s episode, which must agree, into the totals."""
        est = self.singles[env]
        if est is None:
            return
        for name in COUNTS:
            assert getattr(self.batch, name)[env] == getattr(est, name), (env, name)
            self.totals[name][env] += getattr(est, name)

    def views(self):
        return self.batch.views()

    pose = property(lambda self: self.batch.pose)
    twist = property(lambda self: self.batch.twist)
    positions = property(lambda self: self.batch.positions)
    position_std = property(lambda self: self.batch.position_std)


def _jumped(encoders: np.ndarray, caster: int, row: int, size: float) -> np.ndarray:
    """The encoders with caster ``caster``'s steering reading turned by ``size`` [rad] over three
    rows from ``row`` on, and kept there (an axle swung sideways, which the steering encoder
    reads and the module's kinematics do not explain)."""
    out = encoders.copy()
    out[row:row + 3, 3 * caster + 2] += np.linspace(0.0, size, 4)[1:]
    out[row + 3:, 3 * caster + 2] += size
    return out


def _without(run, rows: slice):
    """The run's ``(t, encoders, pose)`` with ``rows`` lost (a gap)."""
    keep = np.ones(len(run.log.t), bool)
    keep[rows] = False
    return run.log.t[keep], run.log.encoders[keep], run.log.pose[keep]


def _drive(streams, noise, nominal, restart=None, initial=None, **options) -> _Lockstep:
    """Feed env ``k`` stream ``k`` ``(t, encoders, pose)`` row by row (envs whose sample
    intervals differ in separate calls); ``restart = (row, envs)``: those envs start a new
    episode at that row, from their stream's first row."""
    k = len(streams)
    lock = _Lockstep(k, nominal.shape[0], noise, **options)
    nominals = np.repeat(nominal[None], k, axis=0)
    lock.start(list(range(k)), nominals, initial)
    begun = np.zeros(k, np.int64)  # the row at which each env's stream started
    for row in range(max(len(t) for t, _, _ in streams) + (0 if restart is None else restart[0])):
        if restart is not None and row == restart[0]:
            envs = list(restart[1])
            lock.start(envs, nominals[envs], None if initial is None else initial[envs])
            begun[envs] = row
        local = row - begun
        live = [env for env in range(k) if local[env] < len(streams[env][0])]
        steps: dict[float, list[int]] = {}
        for env in live:
            t = streams[env][0]
            dt = float(t[local[env]] - t[local[env] - 1]) if local[env] else 0.0
            steps.setdefault(dt, []).append(env)
        for dt, envs in steps.items():
            ids = slice(None) if len(envs) == k else np.array(envs)
            encoders = np.array([streams[env][1][local[env]] for env in envs])
            poses = np.array([streams[env][2][local[env]] for env in envs])
            arrived = np.isfinite(poses[:, 0])
            lock.predict(encoders, dt, ids)
            lock.update(np.where(arrived[:, None], poses, 0.0), arrived, ids)
    lock.finish()
    return lock


def test_vector_envs_run_the_steering_estimator_batched():
    assert batched_form("steering") is BatchedSteeringEstimator
    envs = ActiveCasterVectorEnv(2, {"estimator": "steering"})
    assert isinstance(envs._estimators, BatchedSteeringEstimator)
    late = ActiveCasterVectorEnv(2, {"estimator": "steering", "pose_latency": 0.05})
    assert isinstance(late._estimators, LoopedEstimators)


def test_sliding_axles_a_gap_and_a_restart_give_each_env_its_single_estimate(sim):
    """Driven wheels: an axle swung sideways (its row left out, then held), two at once (no
    majority: the whole interval slides), rows lost (a gap), and an env started again mid-log
    while the others go on."""
    runs = [sim(0), sim(1), sim(2), sim(1)]
    streams = [(run.log.t, run.log.encoders, run.log.pose) for run in runs[:3]]
    streams[1] = (streams[1][0], _jumped(streams[1][1], 0, 500, 0.6), streams[1][2])
    both = _jumped(_jumped(streams[2][1], 0, 500, 0.5), 1, 500, 0.5)
    streams[2] = (streams[2][0], both, streams[2][2])
    streams.append(_without(runs[3], slice(700, 740)))
    lock = _drive(streams, DRIVEN, np.array(NOMINAL4), restart=(900, [3]))
    assert lock.worst <= TOLERANCE
    totals = lock.totals
    assert totals["slipped"][1] >= 1 and totals["inconsistent"][1] == 0  # left out alone
    assert totals["slipped"][2] >= 4 and totals["inconsistent"][2] >= 1  # no majority
    assert totals["inconsistent"][3] >= 2  # the gap, before and after the restart
    assert totals["slipped"][0] == 0 and totals["fusions"].min() >= 150


@pytest.mark.parametrize("nominal", [np.array(NOMINAL4[:3]), NOMINAL8], ids=["3", "8"])
def test_three_and_eight_casters(sim, nominal):
    runs = [sim(seed, nominal=tuple(map(tuple, nominal))) for seed in (0, 1)]
    streams = [(run.log.t, run.log.encoders, run.log.pose) for run in runs]
    streams[1] = (streams[1][0], _jumped(streams[1][1], 2, 600, 0.8), streams[1][2])
    initial = np.array([run.true_pose[0] for run in runs])
    lock = _drive(streams, DRIVEN, nominal, initial=initial)
    assert lock.worst <= TOLERANCE
    assert lock.totals["slipped"][1] >= 1


@pytest.mark.parametrize("n, noise", [(4, NoiseModel()), (2, DRIVEN)], ids=["pushed", "two"])
def test_pushed_wheels_and_two_casters_take_the_coupled_steps(sim, n, noise):
    """As the single estimator falls through to the coupled estimator's steps."""
    nominal = np.array(NOMINAL4[:n])
    runs = [sim(seed, nominal=tuple(map(tuple, nominal))) for seed in (0, 1)]
    streams = [(run.log.t, run.log.encoders, run.log.pose) for run in runs]
    encoders = streams[1][1].copy()  # a left wheel 3 rad/s too fast for 0.8 s
    encoders[:, 0] += np.clip(np.arange(len(encoders)) - 500, 0, 80) * 0.03
    streams[1] = (streams[1][0], encoders, streams[1][2])
    lock = _drive(streams, noise, nominal)
    assert not lock.batch.steers and lock.batch.dim_x == 3 + 2 * n
    assert lock.worst <= COUPLED_TOLERANCE
    assert lock.totals["slipped"][1] >= 1


def test_options_reach_every_env(sim):
    """A longer fusion interval and another side-slip model."""
    runs = [sim(0), sim(2)]
    streams = [(run.log.t, _jumped(run.log.encoders, 3, 800, 0.7), run.log.pose)
               for run in runs]
    model = SteeringModel(bias_std=0.02, side_slip_ratio=0.1, motion_scale=2.0)
    lock = _drive(streams, DRIVEN, np.array(NOMINAL4), fusion_interval=0.25, model=model)
    assert lock.batch.model is not None and lock.batch.model == model
    assert lock.worst <= TOLERANCE
    assert lock.totals["fusions"].min() >= 70


@pytest.mark.parametrize("mode", ["twist", "wheels"])
def test_driven_episodes_in_the_world(mode):
    """The vector env's own streams (the physics world, motors driving the casters at random
    wheel rates or twists, whose modules slide), with episodes that end, and one env reset on
    its own."""
    k = 4
    envs = ActiveCasterVectorEnv(k, {"estimator": "steering", "action_mode": mode},
                                 max_episode_steps=120)
    lock = _Lockstep(k, envs.config.n_casters, envs.config.noise_model)
    envs._estimators = lock
    envs.reset(seed=3)
    rng = np.random.default_rng(0)
    for step in range(300):
        envs.step(rng.uniform(-1.0, 1.0, (k, envs.single_action_space.shape[0])))
        if step == 50:
            envs.reset(options={"reset_mask": np.arange(k) == 1})
    lock.finish()
    assert lock.worst <= TOLERANCE
    assert lock.totals["fusions"].min() >= 50
    if mode == "twist":  # more acceleration than the grip gives: axles slide, the object lags
        assert (lock.totals["slipped"] >= 1).all() and lock.totals["inconsistent"].sum() >= 1
        assert lock.totals["slid_together"].sum() >= 1
