"""Cramer-Rao bound on the caster positions for a given motion, sensing schedule and noise model.

The Fisher information is that of the batch residual model (:mod:`estimation.batch_model`, the
same whitened Jacobian the batch estimator uses): the filters' interval measurements
(:mod:`estimation.intervals`), the readings at the interval boundaries shared by the two intervals
they separate, and the pose samples. It is evaluated at the truth, with the nuisance (the pose at
every boundary and the boundary readings' errors) eliminated by the banded Schur complement. Any
unbiased estimator under that noise model has a position covariance at least this large; the ratio
of an estimator's error to ``sqrt(crlb)`` states how close to the limit it gets.
``shared_readings=False`` gives the bound of the model a filter fusing each interval on its own
assumes (intervals independent), which is larger. The information about ``(a_i, b_i)`` is
proportional to the yaw: a log without turning carries none (docs/design.md sec. 3), and the bound
then falls back to the prior.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from estimation.base import NoiseModel
from estimation.batch_model import build_problem, marginalise, whitened_system
from estimation.intervals import FUSION_INTERVAL
from estimation.kinematics import CasterGeometry, FloatArray, integrate_pose, wrap_angle
from estimation.simulate import SimulatedRun
from estimation.steering import SteeringEstimator, SteeringModel


def position_information(
    geometry: CasterGeometry,
    true_positions: ArrayLike,
    true_poses: ArrayLike,
    encoders: ArrayLike,
    t: ArrayLike,
    pose_rows: ArrayLike,
    noise: NoiseModel | None = None,
    include_prior: bool = True,
    fusion_interval: float = FUSION_INTERVAL,
    shared_readings: bool = True,
) -> FloatArray:
    """Fisher information about the positions with the nuisance marginalised (Schur complement).

    Args:
        geometry: caster dimensions.
        true_positions: ``(N, 2)`` caster positions [m].
        true_poses: ``(T, 3)`` pose at every row (heading not wrapped).
        encoders: ``(T, 3N)`` encoder readings [rad]: they set the link angles and the
            sensitivities of the interval measurements to each reading.
        t: ``(T,)`` increasing sample times [s].
        pose_rows: rows holding a pose sample.
        noise: the noise model (defaults when ``None``).
        include_prior: add the prior ``position_prior_std`` on every coordinate.
        fusion_interval: longest encoder interval [s].
        shared_readings: model the readings shared by consecutive intervals (``False``: the
            intervals are independent, as in a filter fusing one interval at a time).

    Returns:
        ``(2N, 2N)`` information matrix of ``positions.ravel()`` [1/m^2].
    """
    positions = np.asarray(true_positions, float)
    problem = build_problem(geometry, positions, encoders, t, pose_rows, noise,
                            fusion_interval=fusion_interval, shared_readings=shared_readings)
    poses = np.asarray(true_poses, float)[problem.rows]
    system = whitened_system(problem, positions, poses, prior=include_prior)
    return marginalise(system).information


def crlb(
    geometry: CasterGeometry,
    true_positions: ArrayLike,
    true_twists: ArrayLike,
    encoders: ArrayLike,
    dt: ArrayLike,
    pose_rows: ArrayLike,
    noise: NoiseModel | None = None,
    include_prior: bool = True,
    fusion_interval: float = FUSION_INTERVAL,
    shared_readings: bool = True,
) -> FloatArray:
    """Cramer-Rao bound on the caster positions for a motion given by its per-sample twists.

    Args:
        geometry: caster dimensions.
        true_positions: ``(N, 2)`` caster positions [m].
        true_twists: ``(K, 3)`` object-frame twist of every encoder sample interval.
        encoders: ``(K + 1, 3N)`` encoder readings [rad].
        dt: ``(K,)`` or scalar sample intervals [s].
        pose_rows: rows (0..K) holding a pose sample.
        noise: the noise model (defaults when ``None``).
        include_prior: include the prior on the positions (the batch estimator's own model).
            Without it the bound of an unexcited log is infinite and a ``ValueError`` is raised.
        fusion_interval, shared_readings: see :func:`position_information`.

    Returns:
        ``(2N, 2N)`` covariance bound of ``positions.ravel()`` [m^2].
    """
    twists = np.asarray(true_twists, float)
    steps = np.broadcast_to(np.asarray(dt, float), (twists.shape[0],))
    # The bound does not depend on where the motion starts: integrate from the origin.
    poses = np.zeros((twists.shape[0] + 1, 3))
    for k, (twist, step) in enumerate(zip(twists, steps, strict=True)):
        poses[k + 1] = integrate_pose(poses[k], twist, float(step))
    t = np.concatenate([[0.0], np.cumsum(steps)])
    info = position_information(geometry, true_positions, poses, encoders, t, pose_rows, noise,
                                include_prior, fusion_interval, shared_readings)
    return _inverse(info)


def crlb_for_run(
    run: SimulatedRun,
    geometry: CasterGeometry,
    noise: NoiseModel | None = None,
    include_prior: bool = True,
    fusion_interval: float = FUSION_INTERVAL,
    shared_readings: bool = True,
) -> FloatArray:
    """Cramer-Rao bound for a simulated log: its true poses and positions, its encoder readings,
    and its pose samples except the injected outliers (whose rows then cut intervals only through
    ``fusion_interval``: the same intervals as with them when the sensor period is no longer).

    Returns:
        ``(2N, 2N)`` covariance bound of ``run.true_positions.ravel()`` [m^2].
    """
    log = run.log
    true_poses = run.true_pose.copy()
    true_poses[:, 2] = np.unwrap(true_poses[:, 2])
    rows = np.setdiff1d(np.flatnonzero(log.has_pose), run.outliers)
    info = position_information(geometry, run.true_positions, true_poses, log.encoders, log.t,
                                rows, noise, include_prior, fusion_interval, shared_readings)
    return _inverse(info)


def information_bound(
    geometry: CasterGeometry,
    positions: ArrayLike,
    poses: ArrayLike,
    encoders: ArrayLike,
    t: ArrayLike,
    pose_rows: ArrayLike,
    noise: NoiseModel | None = None,
) -> tuple[FloatArray, FloatArray]:
    """The bound on each coordinate's standard deviation for a log's motion, with the prior and
    from the data alone: what :func:`estimation.calibrate.calibrate` turns into excitation
    advice.

    Args:
        geometry, positions, poses, encoders, t, pose_rows, noise: as for
            :func:`position_information` (``positions`` and ``poses``: the best available, an
            estimate and its dead reckoning).

    Returns:
        ``(with_prior, data_only)``: ``(2N,)`` standard deviations [m]; ``data_only`` is
        ``inf`` where the log carries no information (no turning).
    """
    info = position_information(geometry, positions, poses, encoders, t, pose_rows, noise,
                                include_prior=False)
    noise = noise if noise is not None else NoiseModel()
    prior = np.eye(info.shape[0]) / noise.position_prior_std**2
    with_prior = np.sqrt(np.diag(_inverse(info + prior)))
    eig = np.linalg.eigvalsh(info)
    if eig[0] <= 1e-12 * max(eig[-1], 0.0) or eig[0] <= 0:
        return with_prior, np.full(info.shape[0], np.inf)
    return with_prior, np.sqrt(np.maximum(np.diag(_inverse(info)), 0.0))


class EpisodeBound(NamedTuple):
    """The Cramer-Rao bound of one driven episode (:func:`episode_bound`).

    Attributes:
        white, rolling, steering: ``sqrt`` of the largest caster's covariance trace [m], with
            the driven wheels' rates white within the slip allowance, as if the wheels had
            rolled, and under the steering model (NaN for wheels not declared driven).
        steering_covariance: ``(2N, 2N)`` the positions' covariance under the steering model
            [m^2] (NaN where ``steering`` is), what an efficient estimator's error spreads by
            (:func:`efficient_errors`).
    """

    white: float
    rolling: float
    steering: float
    steering_covariance: FloatArray


def episode_bound(
    geometry: CasterGeometry,
    true_positions: ArrayLike,
    true_poses: ArrayLike,
    encoders: ArrayLike,
    t: ArrayLike,
    pose_rows: ArrayLike,
    noise: NoiseModel,
    model: SteeringModel | None = None,
) -> EpisodeBound:
    """The bound on the largest caster error of an episode driven by motors, three ways.

    A driven wheel's encoder reads its command; how much it says of the ground depends on how
    well the wheel rolls, which the data cannot settle. The first bound takes ``noise`` as it
    is (each wheel rate within the slip allowance ``wheel_rate_std``, white); the second lets
    the wheels roll as pushed ones do (``NoiseModel().wheel_rate_std``) and the axles hold
    sideways, the most the encoders could say; the third is that of
    :func:`steering_covariance`, the wheel rows echoes and the axles' side slips modelled.

    Args:
        geometry, true_positions, encoders, t, pose_rows: as for :func:`position_information`.
        true_poses: ``(T, 3)`` the true pose at every row (the heading is unwrapped here).
        noise: the estimator's noise model, its prior included.
        model: the steering model of the third bound (its defaults when ``None``).

    Returns:
        The three bounds and the steering model's covariance.
    """
    poses = np.array(true_poses, float)
    poses[:, 2] = np.unwrap(poses[:, 2])
    rolling = replace(noise, wheel_rate_std=NoiseModel.wheel_rate_std, driven=None)
    bounds = []
    for wheels in (noise, rolling):
        info = position_information(geometry, true_positions, poses, encoders, t, pose_rows,
                                    wheels)
        bounds.append(_largest_caster(np.diag(_inverse(info))))
    n = 2 * np.asarray(true_positions).shape[0]
    covariance = np.full((n, n), math.nan) if noise.driven is None else steering_covariance(
        geometry, true_positions, poses, encoders, t, pose_rows, noise, model)
    return EpisodeBound(*bounds, _largest_caster(np.diag(covariance)), covariance)


def steering_covariance(
    geometry: CasterGeometry,
    true_positions: ArrayLike,
    true_poses: ArrayLike,
    encoders: ArrayLike,
    t: ArrayLike,
    pose_rows: ArrayLike,
    noise: NoiseModel,
    model: SteeringModel | None = None,
) -> FloatArray:
    """The bound on the caster positions' covariance of a driven episode under the steering
    model.

    The wheel rows of driven wheels echo their commands; what an episode holds about the
    positions is then the compromise motion the pose sensor sees and the steering rows, whose
    side slips (a persistent part and a part growing with each module's slip speed,
    :class:`~estimation.steering.SteeringModel`) look, over a turn, like misplaced casters. The
    bound is the posterior covariance of :class:`~estimation.steering.SteeringEstimator`
    carried along the truth: every fusion linearised at the true pose and positions (each one
    put back after every fusion), the sensor's samples the true poses. Its noise model is the
    estimator's, the slip speeds and gates those of the episode's own readings; the recursion
    is the posterior Cramer-Rao bound of that model where its noise is additive.

    Args:
        geometry, true_positions, true_poses, encoders, t, pose_rows, noise: as for
            :func:`episode_bound` (``noise`` must declare the wheels driven).
        model: the steering model (its defaults when ``None``).

    Returns:
        ``(2N, 2N)`` the covariance of ``positions.ravel()`` [m^2].
    """
    if noise.driven is None:
        raise ValueError("the steering bound is that of driven wheels: noise.driven is None")
    positions = np.asarray(true_positions, float)
    poses, readings = np.asarray(true_poses, float), np.asarray(encoders, float)
    t = np.asarray(t, float)
    sampled = np.zeros(t.size, bool)
    sampled[np.asarray(pose_rows, dtype=np.int64)] = True
    est = SteeringEstimator(geometry, positions, noise, model=model)
    n = positions.shape[0]
    placed = slice(3, 3 + 2 * n)  # the positions in the state
    for k in range(t.size):
        fused = est.fusions
        est.predict(readings[k], float(t[k] - t[k - 1]) if k else 0.0)
        est.update(poses[k] if sampled[k] else None)
        if est.fusions > fused or k == 0:  # the state now stands at row k: back to the truth
            est.x[:2] = poses[k, :2]
            est.x[2] += wrap_angle(poses[k, 2] - est.x[2])  # on the estimator's own branch
            est.x[placed] = positions.ravel()
    return est.P[placed, placed].copy()


def efficient_errors(covariances: ArrayLike, draws: int,
                     rng: np.random.Generator) -> FloatArray:
    """The largest caster error of an estimator that attains the bound, over episodes.

    Such an estimator's error is Gaussian with the bound's covariance. The largest caster
    error is the maximum of several casters' error norms, so its median or 95th percentile
    over episodes is not the bound's own (it depends on how the casters' covariances compare):
    these draws are what an estimator's figures compare with.

    Args:
        covariances: ``(E, 2N, 2N)`` each episode's covariance of the positions [m^2].
        draws: how many errors to draw per episode.
        rng: the draws' generator.

    Returns:
        ``(draws, E)`` the largest caster error of each draw and episode [m].
    """
    covariances = np.asarray(covariances, float)
    e, m = covariances.shape[0], covariances.shape[1]
    # a singular direction (a coordinate the data pinned to rounding) draws no error
    w, v = np.linalg.eigh(0.5 * (covariances + np.swapaxes(covariances, 1, 2)))
    root = v * np.sqrt(np.maximum(w, 0.0))[:, None, :]
    error = np.einsum("eij,dej->dei", root, rng.standard_normal((draws, e, m)))
    return np.sqrt((error.reshape(draws, e, m // 2, 2) ** 2).sum(axis=-1)).max(axis=-1)


def _largest_caster(variances: FloatArray) -> float:
    """``sqrt`` of the largest caster's covariance trace, from the ``(2N,)`` variances of the
    positions [m]."""
    return float(np.sqrt(variances.reshape(-1, 2).sum(axis=1).max()))


def _inverse(info: FloatArray) -> FloatArray:
    eig = np.linalg.eigvalsh(info)
    if eig[0] <= 1e-12 * max(eig[-1], 0.0):
        raise ValueError("caster positions are unobservable from this log (singular information: "
                         "the object must turn)")
    cov = np.linalg.inv(info)
    return 0.5 * (cov + cov.T)
