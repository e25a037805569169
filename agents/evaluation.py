"""Evaluation rollouts of named agents on ``ActiveCaster-v0``, and the metrics that compare them.

Every agent of one evaluation runs the same episodes: episode ``k`` is reset with seed
``episode_seeds(seed, n)[k]``, and the env draws the object, the caster placement, the start and
the goal from that seed identically whatever its estimator. The agent sees only its observation;
the metrics read the truth (``info`` and the env's world), which is what an evaluation is for.

Per episode (:class:`EpisodeResult`) and averaged per agent (:func:`summarize`):

=========================  =======  ===============================================================
metric                     unit     definition
=========================  =======  ===============================================================
``success_rate``           1        share of episodes ending in success (true pose within tolerance)
``mean_time_to_goal``      s        time of success, over the successful episodes only
``final_position_error``   m        true distance from the goal at the end
``final_heading_error``    rad      absolute true heading error at the end
``mean_slip``              m/s      wheel slip speed, averaged over wheels and steps
``mean_internal_force``    N        the wheels fighting each other, averaged over steps
``mean_energy``            J        motor energy of an episode (motor power x control step)
``final_estimator_error``  m        largest ``|estimated - true|`` caster position at the end
``final_estimator_nees``   1        ``((estimated - true) / position_std)^2`` at the end, mean
                                    over the coordinates (1 for an honest estimator; pooled over
                                    the episodes; NaN for a fixed estimate)
=========================  =======  ===============================================================

Episodes run in parallel processes when asked (``workers > 1``); each is seeded on its own, so the
results equal the serial run's.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import caster_env  # noqa: F401  (registers ActiveCaster-v0)
from agents.base import Agent
from agents.registry import make_agent
from estimation.crlb import episode_bound
from estimation.kinematics import FloatArray, wrap_angle_float
from estimation.steering import SteeringModel

METRICS: dict[str, str] = {
    "success_rate": "",
    "mean_time_to_goal": "s",
    "final_position_error": "m",
    "final_heading_error": "rad",
    "mean_slip": "m/s",
    "mean_internal_force": "N",
    "mean_energy": "J",
    "final_estimator_error": "m",
    "final_estimator_nees": "",
}
"""Metric name -> unit, in report order."""


@dataclass(frozen=True)
class EpisodeResult:
    """What happened in one episode (all judged on the truth).

    Args:
        agent: the agent's name.
        episode: index of the episode in the evaluation.
        seed: the env's reset seed.
        success: whether the episode ended in success.
        time_to_goal: time of success [s]; NaN without success.
        steps: control steps taken.
        final_position_error: true distance from the goal at the end [m].
        final_heading_error: absolute true heading error at the end [rad].
        mean_slip: wheel slip speed averaged over the wheels and steps [m/s].
        mean_internal_force: internal force averaged over the steps [N].
        energy: motor energy over the episode [J].
        final_estimator_error: largest ``|estimated - true|`` caster position at the end [m].
        final_estimator_nees: NEES per degree of freedom of the positions at the end, the mean of
            ``((estimated - true) / position_std)^2`` over the coordinates.
        trajectory: ``(steps + 1, 3)`` true world poses ``(x, y, Phi)`` from the start [m, m, rad].
        goal: ``(3,)`` goal pose.
        vertices: ``(M, 2)`` object outline in the object frame [m].
        estimate: ``(steps + 1, 2)`` the position estimate's course from the reset: the largest
            ``|estimated - true|`` caster error and the mean reported std [m].
        final_estimator_z: ``(2N,)`` ``(estimated - true) / position_std`` of every coordinate at
            the end (NaN for a fixed estimate).
        nominal_error: largest ``|nominal - true|`` caster position [m], what the estimate
            started from.
        bound: ``(3,)`` the Cramer-Rao bound on the largest caster error at the end [m]
            (``sqrt`` of the largest caster's covariance trace): with the driven wheels' rates
            within the slip allowance as white noise, as if the wheels had rolled, and under
            the steering model (:func:`estimation.crlb.episode_bound`); NaN unless ``bound``
            was asked for.
        bound_covariance: ``(2N, 2N)`` the positions' covariance under the steering model
            [m^2] (:func:`estimation.crlb.efficient_errors` draws from it); NaN like ``bound``.
    """

    agent: str
    episode: int
    seed: int
    success: bool
    time_to_goal: float
    steps: int
    final_position_error: float
    final_heading_error: float
    mean_slip: float
    mean_internal_force: float
    energy: float
    final_estimator_error: float
    final_estimator_nees: float
    trajectory: FloatArray
    goal: FloatArray
    vertices: FloatArray
    estimate: FloatArray
    final_estimator_z: FloatArray
    nominal_error: float
    bound: FloatArray = field(default_factory=lambda: np.full(3, math.nan))
    bound_covariance: FloatArray = field(default_factory=lambda: np.full((0, 0), math.nan))


def episode_seeds(seed: int, episodes: int) -> list[int]:
    """Reset seeds of ``episodes`` episodes drawn from ``seed`` (distinct streams per ``seed``)."""
    return [int(s) for s in np.random.SeedSequence(seed).generate_state(episodes)]


def run_episode(agent: Agent, env: gym.Env, seed: int, *, name: str = "", episode: int = 0,
                options: Mapping[str, Any] | None = None, bound: bool = False,
                bound_model: SteeringModel | None = None) -> EpisodeResult:
    """Run one episode of ``agent`` in ``env`` (made by ``gym.make``, with its time limit).

    Args:
        agent: the controller; it sees the observation only.
        env: an ``ActiveCaster-v0`` env.
        seed: reset seed of the episode.
        name: the agent's name, recorded in the result.
        episode: index recorded in the result.
        options: per-episode overrides passed to ``env.reset`` (``goal``, ``initial_phi``, ...).
        bound: also the Cramer-Rao bound of the episode's motion and sensing
            (:attr:`EpisodeResult.bound`).
        bound_model: the side slips that bound's steering model assumes (the estimator's
            defaults when ``None``).
    """
    agent.reset()
    obs, info = env.reset(seed=seed, options=None if options is None else dict(options))
    world = env.unwrapped.world
    dt = env.unwrapped.config.control_dt  # [s]
    poses, estimate = [info["pose"]], [_estimate_course(info)]
    encoders, times, sampled = [info["encoders"]], [info["time"]], [True]  # the initial pose
    state, start = None, np.ones(1, dtype=bool)
    slip = force = energy = 0.0
    steps, done = 0, False
    while not done:
        action, state = agent.predict(obs, state=state, episode_start=start, deterministic=True)
        start = np.zeros(1, dtype=bool)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        steps += 1
        poses.append(info["pose"])
        estimate.append(_estimate_course(info))
        if bound:
            encoders.append(info["encoders"])
            times.append(info["time"])
            sampled.append(info["pose_sample"])
        slip += float(info["slip"].mean())
        force += info["internal_force"]
        energy += world.motor_power * dt  # [J], power of the step's last substep
    pose, goal = info["pose"], info["goal"]
    trajectory = np.array(poses)
    n = 2 * info["true_positions"].shape[0]
    bounds, covariance = np.full(3, math.nan), np.full((n, n), math.nan)
    if bound:
        config = env.unwrapped.config
        *largest, covariance = episode_bound(
            config.geometry, info["true_positions"], trajectory, np.array(encoders),
            np.array(times), np.flatnonzero(sampled), config.noise_model, bound_model)
        bounds = np.array(largest)
    success = bool(info["is_success"])
    estimator_error = np.linalg.norm(info["estimated_positions"] - info["true_positions"], axis=1)
    return EpisodeResult(
        agent=name, episode=episode, seed=seed, success=success,
        time_to_goal=info["time"] if success else math.nan, steps=steps,
        final_position_error=math.hypot(goal[0] - pose[0], goal[1] - pose[1]),
        final_heading_error=abs(wrap_angle_float(goal[2] - pose[2])),
        mean_slip=slip / steps, mean_internal_force=force / steps, energy=energy,
        final_estimator_error=float(estimator_error.max()),
        final_estimator_nees=_nees_per_dof(info),
        trajectory=trajectory,
        goal=goal, vertices=np.array(world.spec.vertices, dtype=float),
        estimate=np.array(estimate), final_estimator_z=_z_scores(info),
        nominal_error=float(np.linalg.norm(info["nominal_positions"] - info["true_positions"],
                                           axis=1).max()),
        bound=bounds, bound_covariance=covariance,
    )


def _estimate_course(info: Mapping[str, Any]) -> tuple[float, float]:
    """The largest caster error and the mean reported std of one step's estimate [m]."""
    error = info["estimated_positions"] - info["true_positions"]
    return float(np.sqrt((error**2).sum(axis=1)).max()), float(info["position_std"].mean())


def _z_scores(info: Mapping[str, Any]) -> FloatArray:
    """``(estimated - true) / position_std`` per coordinate; NaN where the std is 0."""
    std = info["position_std"].ravel()
    error = (info["estimated_positions"] - info["true_positions"]).ravel()
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(std > 0, error / np.where(std > 0, std, 1.0), np.nan)


def _nees_per_dof(info: Mapping[str, Any]) -> float:
    """NEES per coordinate of the end estimate; NaN for a fixed estimate (std 0: ``none``,
    ``oracle``), which claims nothing to be judged on."""
    z = _z_scores(info)
    return math.nan if np.isnan(z).any() else float(np.mean(z**2))


def _nan_mean(values: Sequence[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return float(np.mean(finite)) if finite else math.nan


def summarize(results: Sequence[EpisodeResult]) -> dict[str, float]:
    """The :data:`METRICS` of one agent's episodes (``mean_time_to_goal`` is NaN without a
    success)."""
    if not results:
        raise ValueError("no episodes to summarize")
    times = [r.time_to_goal for r in results if r.success]
    return {
        "success_rate": float(np.mean([r.success for r in results])),
        "mean_time_to_goal": float(np.mean(times)) if times else math.nan,
        "final_position_error": float(np.mean([r.final_position_error for r in results])),
        "final_heading_error": float(np.mean([r.final_heading_error for r in results])),
        "mean_slip": float(np.mean([r.mean_slip for r in results])),
        "mean_internal_force": float(np.mean([r.mean_internal_force for r in results])),
        "mean_energy": float(np.mean([r.energy for r in results])),
        "final_estimator_error": float(np.mean([r.final_estimator_error for r in results])),
        "final_estimator_nees": _nan_mean([r.final_estimator_nees for r in results]),
    }


def evaluate(
    names: Sequence[str],
    *,
    episodes: int,
    seed: int = 0,
    env_config: Mapping[str, Any] | None = None,
    workers: int = 1,
    progress: bool = False,
    bound: bool = False,
    bound_model: SteeringModel | None = None,
) -> dict[str, list[EpisodeResult]]:
    """Run every named agent on the same ``episodes`` episodes.

    Args:
        names: agent names (:mod:`agents.registry`).
        episodes: episodes per agent, >= 1.
        seed: seed of the episode seeds (:func:`episode_seeds`).
        env_config: env settings shared by all agents (each agent adds its estimator).
        workers: processes to run episodes in (1: this process).
        progress: show a progress bar on stderr.
        bound: also each episode's Cramer-Rao bound (:attr:`EpisodeResult.bound`).
        bound_model: its steering model (:func:`run_episode`).

    Returns:
        name -> its results, in episode order.

    Raises:
        ValueError: a bad count, an unknown agent or env setting (before any episode runs).
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if not names:
        raise ValueError("no agents to evaluate")
    settings = dict(env_config or {})
    # every agent is built before anything runs (a bad name or setting fails first); a serial
    # run goes on with them
    built = {_cache_key(name, settings): make_agent(name, settings) for name in names}
    seeds = episode_seeds(seed, episodes)
    tasks = [(name, settings, k, s, bound, bound_model) for name in names
             for k, s in enumerate(seeds)]
    results: dict[str, list[EpisodeResult]] = {name: [] for name in names}
    for result in _progress(_run_tasks(tasks, workers, built), len(tasks), progress):
        results[result.agent].append(result)
    return results


def _run_tasks(tasks: list[tuple[str, dict[str, Any], int, int, bool, Any]], workers: int,
               built: Mapping[str, tuple[Agent, Any]]) -> Iterator[EpisodeResult]:
    """Results of the tasks, in task order, from this process (with the agents ``built``, by
    :func:`_cache_key`: ``(agent, env config)``) or a pool of ``workers``."""
    if workers == 1 or len(tasks) == 1:
        cache = {key: (agent, gym.make("ActiveCaster-v0", config=config))
                 for key, (agent, config) in built.items()}
        for task in tasks:
            yield _run_task(task, cache)
        return
    # spawn: a fresh interpreter per worker, the same on every platform (no forked torch state)
    with ProcessPoolExecutor(min(workers, len(tasks)), mp_context=get_context("spawn"),
                             initializer=_one_thread_per_worker) as pool:
        yield from pool.map(_run_task, tasks, chunksize=max(1, len(tasks) // (8 * workers)))


_WORKER_CACHE: dict[str, tuple[Agent, gym.Env]] = {}  # in a pool's worker process only


def _one_thread_per_worker() -> None:
    """Workers already fill the cores: one BLAS/torch thread each (else policies thrash)."""
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[name] = "1"


def _run_task(task: tuple[str, dict[str, Any], int, int, bool, Any],
              cache: dict[str, tuple[Agent, gym.Env]] | None = None) -> EpisodeResult:
    """One episode of one agent; ``cache`` keeps each agent and its env for the next episodes
    (a pool's worker, which lives for one :func:`evaluate` call, keeps them in a global)."""
    name, settings, episode, seed, bound, bound_model = task
    cache = _WORKER_CACHE if cache is None else cache
    key = _cache_key(name, settings)
    if key not in cache:
        agent, config = make_agent(name, settings)
        cache[key] = (agent, gym.make("ActiveCaster-v0", config=config))
    agent, env = cache[key]
    return run_episode(agent, env, seed, name=name, episode=episode, bound=bound,
                       bound_model=bound_model)


def _cache_key(name: str, settings: Mapping[str, Any]) -> str:
    return f"{name}|{sorted(settings.items())!r}"


def _progress(results: Iterator[EpisodeResult], total: int,
              show: bool) -> Iterator[EpisodeResult]:
    if not show:
        yield from results
        return
    with tqdm(total=total, unit="episode", file=sys.stderr, dynamic_ncols=True) as bar:
        for result in results:
            bar.set_postfix_str(result.agent, refresh=False)
            bar.update()
            yield result
