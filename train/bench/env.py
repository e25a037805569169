"""``active-caster bench env``: how fast ``ActiveCaster-v0`` runs, against LunarLander-v3.

In one run, one process (no rendering, seeded random actions, episodes reset as they end, reset
time included):

* the native vector env ``gym.make_vec("ActiveCaster-v0", num_envs=K)`` for each K (default 1,
  16, 64, 256; N = 4 casters, the default estimator), in env-steps per second, beside the
  physics-only baseline of the same K worlds (:class:`~caster_env.physics.CasterWorlds` stepped
  with the same commands and nothing else) and LunarLander-v3's single env;
* the single env ``gym.make("ActiveCaster-v0")`` for each N (default 1, 4, 8), beside its
  physics alone (:func:`measure_physics`);
* SB3 PPO in ``active-caster train`` (:func:`agents.training.train`, the packaged PPO
  hyperparameters, their ``n_envs``) with the native vector env and with the former setup of
  single envs in ``SubprocVecEnv`` (``DummyVecEnv`` for one), in env-steps per second of the
  training loop, with the part of its time spent collecting rollouts (the rest is the gradient
  updates, which no env speed shortens);
* the same PPO loop over an env that costs nothing: SB3's own share, which bounds the ratio of
  the other two (:data:`PPO_RUNS`);
* ``--workers`` processes, each stepping its own native vector env, against one such process
  (the first round's pair where there are rounds).

The figures the targets compare are measured again in ``--rounds`` rounds, the figures of a
ratio back to back within a round, LunarLander-v3 before and after the others
(:func:`measure_rounds`, :func:`measure_worker_rounds`): the machine's speed drifts over the
minutes of a run (clock boost, other load), so a ratio of two figures taken minutes apart
measures the drift as well. Each check takes the median over the rounds of the round's ratio.

Steps/s are wall-clock; the CPU time of the stepping thread is shown beside them, as on a
machine shared with other work the wall clock also counts their load. The targets of the issue
are judged PASS / FAIL (:func:`speed_checks`). LunarLander-v3 needs Box2D (``pip install swig
box2d``), not a dependency of this project: without it its comparisons are n/a and fail.

``--profile N`` adds where the time of one single-env step goes at N casters, and of one
vector step at the largest K.
"""

from __future__ import annotations

import contextlib
import inspect
import math
import multiprocessing
import os
import shlex
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from unittest import mock

import gymnasium as gym
import numpy as np
import yaml

import caster_env
from caster_env import env as env_module
from caster_env import physics, sensors
from caster_env import vector as vector_module
from estimation.factory import DEFAULT_ESTIMATOR
from train.bench.common import check, check_lines

DEFAULT_CASTERS = (1, 4, 8)
DEFAULT_ENVS = (1, 16, 64, 256)
DEFAULT_STEPS = 5000
DEFAULT_PPO_TIMESTEPS = 8192  # four PPO rollouts of the packaged hyperparameters
DEFAULT_WORKERS = 2
VECTOR_CASTERS = 4
REFERENCE_ENV = "LunarLander-v3"
JUDGED_K = 64  # the vector env the targets are judged at
DEFAULT_ROUNDS = 3  # rounds of the judged figures
ENV_STEPS = 20_000  # at least this many env-steps per vector env measurement


@dataclass(frozen=True)
class Throughput:
    """One measured env: ``steps`` env-steps (all envs together) in ``seconds``."""

    label: str
    steps: int
    seconds: float  # wall time of the loop [s]
    cpu_seconds: float  # the loop's thread CPU time [s]: what other processes' load leaves out
    rollout_seconds: float | None = None  # of a training loop: the part collecting rollouts [s]

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.seconds

    @property
    def cpu_steps_per_second(self) -> float:
        return self.steps / self.cpu_seconds


def measure(env_id: str, steps: int, seed: int = 0, **make_kwargs: object) -> Throughput:
    """Steps per second of ``gym.make(env_id, **make_kwargs)`` under seeded random actions."""
    env = gym.make(env_id, **make_kwargs)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    env.reset(seed=seed)
    start, cpu_start = time.perf_counter(), time.thread_time()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    cpu_seconds, seconds = time.thread_time() - cpu_start, time.perf_counter() - start
    env.close()
    return Throughput(env_id, steps, seconds, cpu_seconds)


def measure_physics(n_casters: int, steps: int, seed: int = 0) -> Throughput:
    """The single env's physics alone at N casters: the world of its first episode
    (:class:`~caster_env.physics.CasterWorld`) stepped with the wheel rates of :func:`measure`'s
    seeded random actions, no sensing, estimator or reward, as the vector env's baseline."""
    env = gym.make(caster_env.ENV_ID, config={"n_casters": n_casters})
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    env.reset(seed=seed)
    world, cfg = physics.CasterWorld(env.unwrapped.world.spec), env.unwrapped.config
    commands = [(a.reshape(-1, 2) * cfg.max_wheel_speed).tolist() for a in actions]
    env.close()
    start, cpu_start = time.perf_counter(), time.thread_time()
    for command in commands:
        world.step(command, cfg.n_substeps)
    return Throughput(f"physics only N={n_casters}", steps, time.perf_counter() - start,
                      time.thread_time() - cpu_start)


def measure_reference(steps: int, seed: int = 0) -> Throughput | None:
    """:func:`measure` of LunarLander-v3 (continuous actions); ``None`` without Box2D."""
    try:
        return measure(REFERENCE_ENV, steps, seed, continuous=True)
    except gym.error.DependencyNotInstalled:
        return None


def vector_steps(k: int) -> int:
    """Vector steps of a measurement at K envs: at least 1000 (two rounds of 500-step episodes,
    resets at their rate) and :data:`ENV_STEPS` env-steps."""
    return max(1000, -(-ENV_STEPS // k))


def measure_vector(k: int, steps: int, seed: int = 0, estimator: str = DEFAULT_ESTIMATOR
                   ) -> tuple[Throughput, Throughput]:
    """The native vector env of K envs and its physics-only baseline: the same K worlds (the
    env's first episodes) stepped with the same commands, no sensing, estimator or reward."""
    envs = gym.make_vec(caster_env.ENV_ID, num_envs=k,
                        config={"n_casters": VECTOR_CASTERS, "estimator": estimator})
    envs.action_space.seed(seed)
    actions = [envs.action_space.sample() for _ in range(steps)]
    envs.reset(seed=seed)
    worlds = physics.CasterWorlds(envs.unwrapped.worlds.specs)
    limit = envs.unwrapped.config.max_wheel_speed
    commands = [a.reshape(k, -1, 2).astype(float) * limit for a in actions]
    substeps = envs.unwrapped.config.n_substeps
    start, cpu_start = time.perf_counter(), time.thread_time()
    for action in actions:
        envs.step(action)
    native = Throughput(f"native K={k}", k * steps, time.perf_counter() - start,
                        time.thread_time() - cpu_start)
    start, cpu_start = time.perf_counter(), time.thread_time()
    for command in commands:
        worlds.step(command, substeps)
    baseline = Throughput(f"physics only K={k}", k * steps, time.perf_counter() - start,
                          time.thread_time() - cpu_start)
    envs.close()
    return native, baseline


def measure_spaces(k: int, steps: int = 30, repeats: int = 5,
                   seed: int = 0) -> dict[str, float]:
    """Chipmunk's own step of K worlds [us per env-step], in one Space and in a Space per world:
    the same worlds, stepped in turn, the least of ``repeats`` runs of each (the layout
    :class:`~caster_env.physics.CasterWorlds` uses is the faster)."""
    envs = gym.make_vec(caster_env.ENV_ID, num_envs=k, config={"n_casters": VECTOR_CASTERS})
    envs.reset(seed=seed)
    specs = envs.unwrapped.worlds.specs
    shared = physics.CasterWorlds(specs)
    alone = [physics.CasterWorlds([spec]) for spec in specs]
    substeps, dt = envs.unwrapped.config.n_substeps, specs[0].physics_dt
    layouts = {"one space": [shared._step_space],
               "a space per world": [world._step_space for world in alone]}
    best = dict.fromkeys(layouts, math.inf)
    for _ in range(repeats):
        for name, steppers in layouts.items():
            start = time.perf_counter()
            for _ in range(steps * substeps):
                for step_space in steppers:
                    step_space(dt)
            best[name] = min(best[name], 1e6 * (time.perf_counter() - start) / (steps * k))
    envs.close()
    return best


PPO_RUNS = ("native", "processes", "none")
"""The training envs of the PPO measurements: ``active-caster train``'s two vectorizations and
``"none"``, an env that costs nothing (:func:`_free_envs`): SB3's own share of the loop (the
policy's actions, the rollout buffer, normalisation, the gradient updates), the floor no env
speed goes below, so ``processes / none`` bounds the ratio the native env can reach."""


def measure_ppo(vectorization: str, timesteps: int, seed: int = 0) -> Throughput:
    """Env-steps per second of the training loop of ``active-caster train --algo ppo`` (the
    packaged hyperparameters, their ``n_envs``; one held-out episode at the end, not timed)
    with the training envs run as ``vectorization`` (one of :data:`PPO_RUNS`)."""
    from agents import training  # torch and SB3 load only for this measurement
    from agents.hyperparams import YamlLoader, default_hyperparameters

    if vectorization not in PPO_RUNS:
        raise ValueError(f"vectorization must be one of {PPO_RUNS}, got {vectorization!r}")
    doc = yaml.load(default_hyperparameters("ppo").read_text(), Loader=YamlLoader)
    doc["default"].update(n_eval_episodes=1, eval_freq=10 * timesteps,
                          checkpoint_freq=10 * timesteps)
    free = vectorization == "none"
    envs = mock.patch.object(training, "make_vec_env", _free_envs) if free else (
        contextlib.nullcontext())
    with tempfile.TemporaryDirectory() as folder, envs:
        path = Path(folder) / "ppo.yaml"
        path.write_text(yaml.safe_dump(doc))
        summary = training.train(algo="ppo", timesteps=timesteps, hyperparameters=path,
                                 seed=seed, out=Path(folder) / "run", log=lambda line: None,
                                 vectorization="native" if free else vectorization)
    label = "PPO, no env (SB3 alone)" if free else f"PPO, {vectorization}"
    # no CPU time: train() times its learning loop alone, without the evaluations, checkpoints
    # and setup around it, where a thread clock read here would count them all
    return Throughput(label, summary.timesteps, summary.seconds, math.nan,
                      summary.rollout_seconds)


def _free_envs(config: object, n_envs: int, residual: float = 0.0,
               vectorization: str = "native") -> object:
    """:func:`agents.training.make_vec_env`'s envs at no cost: SB3 ``VecEnv`` of
    ``n_envs`` envs with ``ActiveCaster-v0``'s spaces, zero observations and rewards, every env
    truncated at the env's time limit (so the loop resets and logs episodes at the same rate)."""
    from stable_baselines3.common.vec_env import VecEnv, VecMonitor

    single = gym.make(caster_env.ENV_ID, config=config)
    limit = single.spec.max_episode_steps
    single.close()

    class FreeVecEnv(VecEnv):
        def __init__(self) -> None:
            super().__init__(n_envs, single.observation_space, single.action_space)
            self._obs = np.zeros((n_envs, *single.observation_space.shape), dtype=np.float32)
            self._steps = 0

        def reset(self) -> np.ndarray:
            self._steps = 0
            return self._obs.copy()

        def step_async(self, actions: np.ndarray) -> None:
            pass

        def step_wait(self) -> tuple:
            self._steps += 1
            end = self._steps == limit
            infos: list[dict] = [{} for _ in range(n_envs)]
            if end:
                self._steps = 0
                for info in infos:
                    info.update(terminal_observation=self._obs[0].copy(),
                                **{"TimeLimit.truncated": True})
            return (self._obs.copy(), np.zeros(n_envs, dtype=np.float32),
                    np.full(n_envs, end), infos)

        def close(self) -> None:
            pass

        def seed(self, seed: int | None = None) -> list[None]:
            return [None] * n_envs

        def get_attr(self, attr_name: str, indices: object = None) -> list:
            return [getattr(single, attr_name)] * n_envs

        def set_attr(self, attr_name: str, value: object, indices: object = None) -> None:
            pass

        def env_method(self, method_name: str, *args: object, indices: object = None,
                       **kwargs: object) -> list:
            return [None] * n_envs

        def env_is_wrapped(self, wrapper_class: type, indices: object = None) -> list[bool]:
            return [False] * n_envs

    return VecMonitor(FreeVecEnv())


def _worker(k: int, steps: int, seed: int, ready: object, go: object,
            out: object) -> None:
    """One worker process of :func:`measure_workers`: its own vector env, stepped once all are
    built."""
    envs = gym.make_vec(caster_env.ENV_ID, num_envs=k, config={"n_casters": VECTOR_CASTERS})
    envs.action_space.seed(seed)
    actions = [envs.action_space.sample() for _ in range(steps)]
    envs.reset(seed=seed)
    ready.wait()  # type: ignore[attr-defined]
    go.wait()  # type: ignore[attr-defined]
    start = time.monotonic()
    for action in actions:
        envs.step(action)
    out.put((start, time.monotonic()))  # type: ignore[attr-defined]


def measure_workers(workers: int, k: int, steps: int, seed: int = 0) -> Throughput:
    """``workers`` processes stepping a native vector env of K envs each at once: all their
    env-steps over the time from the first start to the last end."""
    context = multiprocessing.get_context("spawn")
    ready, go, out = context.Barrier(workers + 1), context.Barrier(workers + 1), context.Queue()
    processes = [context.Process(target=_worker, args=(k, steps, seed + 1000 * i, ready, go, out))
                 for i in range(workers)]
    for process in processes:
        process.start()
    try:
        ready.wait()
        go.wait()
        spans = [out.get(timeout=600) for _ in processes]
    finally:
        for process in processes:
            process.join(timeout=60)
            if process.is_alive():
                process.kill()
    seconds = max(end for _, end in spans) - min(start for start, _ in spans)
    return Throughput(f"{workers} process{'es' if workers > 1 else ''} x native K={k}",
                      workers * k * steps, seconds, math.nan)


def measure_rounds(rounds: int, steps: int, seed: int = 0, estimator: str = DEFAULT_ESTIMATOR,
                   k: int = JUDGED_K, vector: int | None = None) -> list[dict[str, float]]:
    """The figures of the first three targets in ``rounds`` rounds, each round's back to back:
    steps/s of the single env at N = :data:`VECTOR_CASTERS` (``steps`` steps) and of the native
    vector env of K envs (``vector`` vector steps, default :func:`vector_steps`) with its
    physics-only baseline, between two runs of LunarLander-v3 of ``steps`` steps each, whose
    steps over their time together are the round's reference (NaN without Box2D). LunarLander
    is the quickest of the figures: run once, it would catch a moment of the round, where
    before and after it brackets the round's time."""
    vector = vector_steps(k) if vector is None else vector
    out = []
    for _ in range(rounds):
        before = measure_reference(steps, seed)
        single = measure(caster_env.ENV_ID, steps, seed,
                         config={"n_casters": VECTOR_CASTERS, "estimator": estimator})
        native, baseline = measure_vector(k, vector, seed, estimator)
        after = measure_reference(steps, seed)
        out.append({"reference": (math.nan if before is None or after is None else
                                  (before.steps + after.steps) / (before.seconds + after.seconds)),
                    "single": single.steps_per_second, "native": native.steps_per_second,
                    "physics": baseline.steps_per_second})
    return out


def measure_worker_rounds(rounds: int, workers: int, k: int, seed: int = 0
                          ) -> list[tuple[Throughput, Throughput]]:
    """:func:`measure_workers` with one process and with ``workers``, in turn, ``rounds``
    times: the two of each round."""
    return [(measure_workers(1, k, vector_steps(k), seed),
             measure_workers(workers, k, vector_steps(k), seed)) for _ in range(rounds)]


def breakdown(
    n_casters: int, steps: int, estimator: str = DEFAULT_ESTIMATOR, seed: int = 0
) -> dict[str, float]:
    """Where a single-env step's time goes: microseconds per step in each component.

    Each component's functions are wrapped in a ``perf_counter`` timer for the run (each wrapped
    call adds the timer's own cost, so the total is slightly above the unwrapped loop's). A
    component's time is exclusive: what a timed function spends in another component's functions
    counts there (the estimator's work inside a reset is the estimator's). ``other`` is the rest
    of the loop (the env's own glue, Gymnasium's wrappers).
    """
    env = gym.make(caster_env.ENV_ID, config={"n_casters": n_casters, "estimator": estimator})
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    env.reset(seed=seed)
    est_cls = type(env.unwrapped._estimator)
    world_reads = ["pose", "joint_angle_floats", "slip_floats", "slip", "internal_force"]
    views = ["pose", "twist", "positions", "position_std"]  # what the env takes from the estimator
    components = {
        "physics: CasterWorld.step": [(physics.CasterWorld, "step")],
        "physics: state reads": [(physics.CasterWorld, name) for name in world_reads],
        "sensors (encoders, pose)": [(sensors.Encoders, "read_floats"),
                                     (sensors.PoseSensor, "sample")],
        f"estimator predict ({est_cls.__name__})": [(est_cls, "predict")],
        f"estimator update ({est_cls.__name__})": [(est_cls, "update")],
        "estimator views (pose, twist, positions)": [(est_cls, name) for name in views],
        "observation": [(env_module.ActiveCasterEnv, "_observation")],
        "info dict": [(env_module.ActiveCasterEnv, "_info")],
        "reward": [(env_module, "reward_terms"), (env_module, "total_reward")],
        "action -> wheel commands": [(env_module.ActiveCasterEnv, "_set_action"),
                                     (env_module.ActiveCasterEnv, "_wheel_commands")],
        "reset (new world, estimator)": [(env_module.ActiveCasterEnv, "reset")],
    }
    with _timers(components) as seconds:
        start = time.perf_counter()
        for action in actions:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        total = time.perf_counter() - start
    env.close()
    return _per_step(total, seconds, steps, components)


def vector_breakdown(k: int, steps: int, estimator: str = DEFAULT_ESTIMATOR,
                     seed: int = 0) -> dict[str, float]:
    """Where a vector step's time goes at K envs, as :func:`breakdown` (microseconds per
    env-step)."""
    envs = gym.make_vec(caster_env.ENV_ID, num_envs=k,
                        config={"n_casters": VECTOR_CASTERS, "estimator": estimator})
    envs.action_space.seed(seed)
    actions = [envs.action_space.sample() for _ in range(steps)]
    envs.reset(seed=seed)
    est_cls = type(envs.unwrapped._estimators)
    vec = vector_module.ActiveCasterVectorEnv
    components = {
        "physics: CasterWorlds.step": [(physics.CasterWorlds, "step")],
        "pose sensors": [(sensors.PoseSensors, "sample")],
        f"estimator predict ({est_cls.__name__})": [(est_cls, "predict")],
        f"estimator update ({est_cls.__name__})": [(est_cls, "update")],
        "estimator views": [(est_cls, "views")],
        "encoders, sensing glue": [(vec, "_sense")],
        "observation": [(vec, "_observation")],
        "info dict": [(vec, "_info")],
        "reward": [(vector_module, "reward_terms"), (vector_module, "total_reward")],
        "action -> wheel commands": [(vec, "_set_actions"), (vec, "_wheel_commands")],
        "episode draws (autoreset)": [(vector_module, "draw_episode")],
        "new worlds (autoreset)": [(physics.CasterWorlds, "replace")],
        "new estimators (autoreset)": [(est_cls, "start")],
    }
    with _timers(components) as seconds:
        start = time.perf_counter()
        for action in actions:
            envs.step(action)
        total = time.perf_counter() - start
    envs.close()
    return _per_step(total, seconds, k * steps, components)


def _per_step(total: float, seconds: dict[str, float], steps: int,
              components: dict[str, list]) -> dict[str, float]:
    out = {"total": 1e6 * total / steps}
    out.update({label: 1e6 * seconds[label] / steps for label in components})
    out["other"] = out["total"] - sum(out[label] for label in components)
    return out


@contextlib.contextmanager
def _timers(
    components: dict[str, list[tuple[object, str]]],
) -> Iterator[dict[str, float]]:
    """Wrap each ``(owner, attribute)`` (function, method or property) in a timer adding its
    exclusive time (less that of timed calls inside it) to its component's seconds."""
    seconds = dict.fromkeys(components, 0.0)
    inner = [0.0]  # time of the timed calls inside the running one
    saved = []

    def timed(fn: Callable[..., object], label: str) -> Callable[..., object]:
        def wrapper(*args: object, **kwargs: object) -> object:
            outer, inner[0] = inner[0], 0.0
            begin = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                spent = time.perf_counter() - begin
                seconds[label] += spent - inner[0]
                inner[0] = outer + spent

        return wrapper

    for label, targets in components.items():
        for owner, name in targets:
            original = inspect.getattr_static(owner, name)
            saved.append((owner, name, original))
            if isinstance(original, property):
                setattr(owner, name, property(timed(original.fget, label)))
            elif isinstance(original, (int, float)):  # a plain attribute (time): not a call
                saved.pop()
            else:
                setattr(owner, name, timed(getattr(owner, name), label))
    try:
        yield seconds
    finally:
        for owner, name, original in reversed(saved):
            setattr(owner, name, original)


def speed_checks(summary: dict) -> list[dict]:
    """The issue's targets on the figures of :func:`run_env_bench`: the median over the rounds
    of each round's ratio where rounds were measured, else the ratio of the sweep's figures (a
    target whose figures were not measured, Box2D missing or the part skipped, fails as n/a)."""
    ref = summary["reference"]
    ref_rate = ref["steps_per_second"] if ref else math.nan
    native = {row["k"]: row for row in summary["vector"]}
    judged = native.get(JUDGED_K)
    single = {row["n_casters"]: row for row in summary["envs"]}.get(VECTOR_CASTERS)
    ppo = summary.get("ppo") or {}
    scaling = summary.get("workers") or {}

    def rate(row: dict | None, key: str = "steps_per_second") -> float:
        return math.nan if not row else row[key]

    def ratio(a: float, b: float) -> float:
        return a / b if b and not (math.isnan(a) or math.isnan(b)) else math.nan

    def paired(rows: list[dict], top: str, bottom: str, fallback: float) -> float:
        """The median over the rounds of ``top / bottom``; ``fallback`` with no rounds."""
        if not rows:
            return fallback
        return float(statistics.median(ratio(row[top], row[bottom]) for row in rows))

    rounds = summary.get("rounds") or []
    checks = [
        (f"native vector env K={JUDGED_K} / {REFERENCE_ENV} single env steps/s",
         paired(rounds, "native", "reference", ratio(rate(judged), ref_rate)), 1.0),
        (f"native vector env K={JUDGED_K} / physics-only baseline of the same worlds",
         paired(rounds, "native", "physics",
                ratio(rate(judged), rate(judged, "physics_steps_per_second"))), 0.6),
        (f"single env N={VECTOR_CASTERS} / {REFERENCE_ENV} steps/s",
         paired(rounds, "single", "reference", ratio(rate(single), ref_rate)), 0.5),
        ("SB3 PPO env-steps/s, native vector env / single envs in processes",
         ratio(rate(ppo.get("native")), rate(ppo.get("processes"))), 3.0),
        (f"{scaling.get('workers', DEFAULT_WORKERS)} worker processes / one, native K="
         f"{scaling.get('k', JUDGED_K)} each",
         paired(scaling.get("rounds") or [], "many", "one",
                ratio(rate(scaling.get("many")), rate(scaling.get("one")))), 1.7),
    ]
    return [check(name, value, f">= {target:g}", value >= target, "{:.2f}")
            for name, value, target in checks]


def run_env_bench(steps: int = DEFAULT_STEPS, casters: Sequence[int] = DEFAULT_CASTERS,
                  estimator: str = DEFAULT_ESTIMATOR, seed: int = 0,
                  profile: int | None = None, envs: Sequence[int] = DEFAULT_ENVS,
                  ppo_timesteps: int = DEFAULT_PPO_TIMESTEPS,
                  workers: int = DEFAULT_WORKERS, rounds: int = DEFAULT_ROUNDS,
                  quick: bool = False) -> dict:
    """Measure everything of the module docstring; a JSON-ready summary with the checks, the
    load average of the machine at the end and the command.

    Args:
        steps: single-env steps per measurement (LunarLander-v3 too).
        casters: the single env's numbers of casters.
        estimator: the env's estimator.
        seed: seed of resets and actions.
        profile: also the breakdowns (single env at this N, the vector env at the largest K).
        envs: the vector env's K.
        ppo_timesteps: timesteps of each PPO measurement (0: none).
        workers: worker processes of the scaling measurement (1: none).
        rounds: rounds of the judged figures (:func:`measure_rounds`; 0: the checks take the
            sweep's figures).
        quick: a smoke run (few steps, K = 1 and 4, no PPO, workers or rounds).
    """
    if quick:
        steps, envs, ppo_timesteps, workers, rounds = min(steps, 200), (1, 4), 0, 1, 0
    if steps < 1 or any(n < 1 or n > physics.MAX_CASTERS for n in casters):
        raise ValueError(f"--steps must be >= 1 and every --casters value in "
                         f"1..{physics.MAX_CASTERS}")
    if any(k < 1 for k in envs) or ppo_timesteps < 0 or workers < 1 or rounds < 0:
        raise ValueError("every --envs value must be >= 1, --ppo-timesteps >= 0, --workers >= 1, "
                         "--rounds >= 0")
    count = (lambda k: max(20, steps // (5 * k))) if quick else vector_steps
    rows = []
    for n in casters:
        result = measure(caster_env.ENV_ID, steps, seed,
                         config={"n_casters": n, "estimator": estimator})
        rows.append({**_row(Throughput(f"single env N={n}", result.steps, result.seconds,
                                       result.cpu_seconds)), "n_casters": n,
                     "physics_steps_per_second": measure_physics(n, steps, seed).steps_per_second})
    vector = []
    for k in envs:
        native, baseline = measure_vector(k, count(k), seed, estimator)
        vector.append({**_row(native), "k": k,
                       "physics_steps_per_second": baseline.steps_per_second,
                       "physics_cpu_steps_per_second": baseline.cpu_steps_per_second})
    judged = JUDGED_K if JUDGED_K in envs else max(envs)  # the sweep's K of the judged parts
    spaces = measure_spaces(judged, steps=5 if quick else 30, repeats=2 if quick else 5, seed=seed)
    lunar = measure_reference(steps, seed)
    reference = None if lunar is None else _row(lunar)
    ppo = None
    if ppo_timesteps:
        ppo = {mode: _row(measure_ppo(mode, ppo_timesteps, seed)) for mode in PPO_RUNS}
    scaling = None
    if workers > 1:
        pairs = measure_worker_rounds(max(rounds, 1), workers, judged, seed)  # shown: the first
        scaling = {"workers": workers, "k": judged, "one": _row(pairs[0][0]),
                   "many": _row(pairs[0][1]), "rounds": [
                       {"one": one.steps_per_second, "many": many.steps_per_second}
                       for one, many in pairs[:rounds]]}
    summary = {
        "envs": rows, "vector": vector, "reference": reference, "ppo": ppo, "workers": scaling,
        "rounds": measure_rounds(rounds, steps, seed, estimator),
        "spaces": {"k": judged, **spaces},
        "load_average": list(os.getloadavg()), "cores": os.cpu_count(), "profile": profile,
        "breakdown": None if profile is None else breakdown(profile, steps, estimator, seed),
        "vector_breakdown": None if profile is None else vector_breakdown(
            max(envs), count(max(envs)), estimator, seed),
    }
    command = ["active-caster", "bench", "env", "--steps", str(steps), "--casters",
               *map(str, casters), "--envs", *map(str, envs), "--estimator", estimator,
               "--seed", str(seed), "--ppo-timesteps", str(ppo_timesteps), "--workers",
               str(workers), "--rounds", str(rounds)]
    if quick:
        command = ["active-caster", "bench", "env", "--quick", "--casters", *map(str, casters),
                   "--estimator", estimator, "--seed", str(seed)]
    if profile is not None:
        command += ["--profile", str(profile)]
    summary["command"] = shlex.join(command)
    summary["checks"] = speed_checks(summary)
    return summary


def _row(result: Throughput) -> dict:
    row = asdict(result)
    if row["rollout_seconds"] is None:
        del row["rollout_seconds"]
    return {**row, "steps_per_second": result.steps_per_second,
            "cpu_steps_per_second": result.cpu_steps_per_second}


def ppo_bound(ppo: dict) -> float:
    """The most the PPO ratio native / processes can be: processes against SB3 alone (NaN
    where either was not measured)."""
    free, processes = ppo.get("none"), ppo.get("processes")
    if not free or not processes:
        return math.nan
    return free["steps_per_second"] / processes["steps_per_second"]


def format_report(summary: dict) -> str:
    """The throughput tables, the ratios, the checks, the breakdowns and the command."""
    ref = summary["reference"]
    ref_rate = ref["steps_per_second"] if ref else math.nan
    lines = [f"{'native vector env (N=' + str(VECTOR_CASTERS) + ')':<28} {'env-steps/s':>12} "
             f"{'us/env-step':>12} {'cpu us':>8} {'physics only/s':>15} {'env / physics':>14} "
             f"{'/ ' + REFERENCE_ENV:>18}"]
    for row in summary["vector"]:
        rate = row["steps_per_second"]
        lines.append(f"{row['label']:<28} {rate:>12.0f} {1e6 / rate:>12.1f} "
                     f"{1e6 / row['cpu_steps_per_second']:>8.1f} "
                     f"{row['physics_steps_per_second']:>15.0f} "
                     f"{rate / row['physics_steps_per_second']:>14.2f} "
                     f"{rate / ref_rate if ref else math.nan:>18.2f}")
    spaces = summary.get("spaces")
    if spaces:
        lines.append(f"Chipmunk alone, K={spaces['k']}: one space {spaces['one space']:.1f} "
                     f"us/env-step, a space per world {spaces['a space per world']:.1f} "
                     "(least of repeated runs)")
    lines.append("")
    lines.append(f"{'single env':<28} {'steps/s':>12} {'us/step':>12} {'cpu us':>8} "
                 f"{'physics only/s':>15}")
    for row in [*summary["envs"], *([ref] if ref else [])]:
        physics_rate = row.get("physics_steps_per_second")
        lines.append(f"{row['label']:<28} {row['steps_per_second']:>12.0f} "
                     f"{1e6 / row['steps_per_second']:>12.1f} "
                     f"{1e6 / row['cpu_steps_per_second']:>8.1f} "
                     + (f"{physics_rate:>15.0f}" if physics_rate else f"{'':>15}"))
    if ref is None:
        lines.append(f"{REFERENCE_ENV} skipped: Box2D is not installed (pip install swig box2d)")
    else:
        for row in summary["envs"]:
            lines.append(f"ratio {row['label']} / {REFERENCE_ENV}: "
                         f"{row['steps_per_second'] / ref_rate:.2f} (cpu time: "
                         f"{row['cpu_steps_per_second'] / ref['cpu_steps_per_second']:.2f}; "
                         f"its physics alone: {row['physics_steps_per_second'] / ref_rate:.2f})")
    if summary.get("ppo"):
        lines.append("")
        for row in summary["ppo"].values():
            split = ""
            if row.get("rollout_seconds") is not None:
                split = (f", {row['rollout_seconds']:.2f} s of {row['seconds']:.2f} s collecting "
                         "rollouts, the rest gradient updates")
            lines.append(f"{row['label']:<28} {row['steps_per_second']:>12.0f} env-steps/s "
                         f"({row['steps']} timesteps, the packaged hyperparameters{split})")
        bound = ppo_bound(summary["ppo"])
        if not math.isnan(bound):
            lines.append(f"SB3 alone bounds native / processes at {bound:.2f} with these "
                         "hyperparameters (the ratio with an env that costs nothing)")
    if summary.get("workers"):
        w = summary["workers"]
        lines.append("")
        for row in (w["one"], w["many"]):
            lines.append(f"{row['label']:<28} {row['steps_per_second']:>12.0f} env-steps/s")
    lines += _round_lines(summary)
    load = ", ".join(f"{v:.2f}" for v in summary["load_average"])
    lines.append(f"load average (1, 5, 15 min) at the end: {load} on {summary['cores']} cores")
    lines += ["", *check_lines(summary["checks"])]
    for key, title in (("breakdown", f"single env, N={summary['profile']}, us per step"),
                       ("vector_breakdown", "vector env, largest K, us per env-step")):
        if summary.get(key):
            parts = dict(summary[key])
            total = parts.pop("total")
            lines.append(f"\nwhere the time goes, {title}, timers on: {total:.1f}")
            for label, us in parts.items():
                lines.append(f"  {label:<42} {us:>8.2f}  {100 * us / total:>5.1f} %")
            if key == "breakdown":
                rest = sum(us for label, us in parts.items() if not label.startswith("estimator"))
                lines.append(f"  {'all but the estimator (world + env loop)':<42} {rest:>8.2f}")
    lines.append(f"\ncommand: {summary['command']}")
    return "\n".join(lines)


def _round_lines(summary: dict) -> list[str]:
    """The rounds of the judged figures, one line each, and the ratios the checks take."""
    rounds, scaling = summary.get("rounds") or [], summary.get("workers") or {}
    worker_rounds = scaling.get("rounds") or []
    lines = []
    if rounds:
        lines += ["", f"rounds, steps/s back to back: {REFERENCE_ENV} (run before and after "
                  f"the others), single env N={VECTOR_CASTERS}, native K={JUDGED_K}, its physics "
                  "only (the checks take the median of each ratio)"]
        for i, row in enumerate(rounds, 1):
            lines.append(f"  round {i}: {row['reference']:>8.0f} {row['single']:>8.0f} "
                         f"{row['native']:>8.0f} {row['physics']:>8.0f}   K={JUDGED_K} / "
                         f"{REFERENCE_ENV} {row['native'] / row['reference']:.2f}, / physics "
                         f"{row['native'] / row['physics']:.2f}, single / {REFERENCE_ENV} "
                         f"{row['single'] / row['reference']:.2f}")
    if worker_rounds:
        lines += ["", f"rounds, env-steps/s: 1 process, {scaling['workers']} processes "
                  f"(native K={scaling['k']} each)"]
        for i, row in enumerate(worker_rounds, 1):
            lines.append(f"  round {i}: {row['one']:>8.0f} {row['many']:>8.0f}   "
                         f"{row['many'] / row['one']:.2f}")
    return lines
