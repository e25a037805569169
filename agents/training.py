"""Training Stable-Baselines3 agents on ``ActiveCaster-v0`` into a run folder
(:mod:`agents.run_folder`) that a killed run resumes from.

:func:`train` builds the training envs (by default ``ActiveCaster-v0``'s native vector env,
:class:`caster_env.vector.ActiveCasterVectorEnv`, through :func:`agents.vec.to_sb3`; or single
envs in SB3's ``SubprocVecEnv``, ``DummyVecEnv`` for one), their ``VecNormalize``
and the algorithm from a hyperparameter file (:mod:`agents.hyperparams`), evaluates on held-out
episodes every ``eval_freq`` timesteps (SB3's ``EvalCallback``; a row of ``eval.csv``),
checkpoints every ``checkpoint_freq`` timesteps (SB3's ``CheckpointCallback``, into the run
folder's layout), logs through SB3's logger (TensorBoard only if it is installed) and shows a
progress bar on request; or continues a run from its newest checkpoint (``ALGO.load`` and
``VecNormalize.load``). Evaluations and checkpoints happen between rollouts, where the model has
learnt from every step counted (PPO has updated on its rollout, an off-policy algorithm has
stored its transitions and trained on them).

Seeding: SB3 is seeded with the run's seed (``seed=``: python, numpy, torch, the action space);
training env ``i`` of a segment that starts at ``T`` timesteps is reset once with ``base + i``,
``base = 2**32 + SeedSequence([seed, T])`` (:func:`segment_seeds`), and its later episodes follow
its own random stream (the same episodes whichever way the envs are vectorised). Evaluation
episode ``k`` is reset with ``agents.evaluation.episode_seeds(seed, n_eval_episodes)[k]``, a
32-bit number: no training reset seed is ever an evaluation seed, and the rows of ``eval.csv``
are the episodes of
``active-caster evaluate --agent RUN/model.zip --seed SEED --episodes N``.
"""

from __future__ import annotations

import importlib.util
import math
import multiprocessing
import shutil
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    EvalCallback,
    EventCallback,
    ProgressBarCallback,
)
from stable_baselines3.common.logger import configure
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    SubprocVecEnv,
    VecEnv,
    VecMonitor,
    VecNormalize,
)
from tqdm import tqdm

import caster_env
from agents.evaluation import episode_seeds
from agents.hyperparams import (
    ALGORITHMS,
    BUDGET_KEYS,
    algorithm_kwargs,
    check_algo,
    default_hyperparameters,
    read_hyperparams,
)
from agents.registry import VECNORMALIZE_FILE
from agents.residual import ResidualVectorWrapper, ResidualWrapper, check_residual_scale
from agents.run_folder import (
    MODEL_FILE,
    REPLAY_FILE,
    Checkpoints,
    RunConfig,
    latest_checkpoint,
    one_line,
    read_eval,
    start_segment,
    write_atomically,
    write_eval,
)
from agents.vec import to_sb3
from caster_env.config import EnvConfig

Log = Callable[[str], None]


@dataclass(frozen=True)
class TrainSummary:
    """What a call of :func:`train` did.

    Args:
        folder: the run folder.
        start: timesteps done before this call.
        timesteps: timesteps done after it.
        seconds: wall time of the training loop [s], evaluations and checkpoints excluded.
        eval_seconds: wall time of the evaluations [s].
        last_eval: the last row of ``eval.csv``.
        rollout_seconds: the part of ``seconds`` spent collecting rollouts (the envs' steps
            and the policy's actions) [s]; the rest went to the gradient updates.
    """

    folder: Path
    start: int
    timesteps: int
    seconds: float
    eval_seconds: float
    last_eval: dict[str, float]
    rollout_seconds: float = math.nan

    @property
    def steps_per_second(self) -> float:
        """Env steps per second of the training loop (all envs together) [1/s]."""
        return (self.timesteps - self.start) / self.seconds if self.seconds > 0 else math.nan


def train(
    *,
    algo: str | None = None,
    timesteps: int | None = None,
    hyperparameters: Path | None = None,
    env_config: Mapping[str, Any] | None = None,
    n_envs: int | None = None,
    seed: int | None = None,
    out: Path | None = None,
    resume: Path | None = None,
    residual: float | None = None,
    command: str = "",
    progress: bool = False,
    log: Log = print,
    vectorization: str = "native",
) -> TrainSummary:
    """Train a new run into ``out``, or continue the run in ``resume`` from its last checkpoint.

    Everything the user gave is checked before anything is written: a bad option leaves no
    folder behind. A resumed run keeps its config; only ``timesteps`` (a new target) may differ.

    Args:
        algo: ``"ppo"`` or ``"sac"`` (required for a new run).
        timesteps: target env steps; default the hyperparameter file's ``n_timesteps``.
        hyperparameters: a hyperparameter YAML file (:mod:`agents.hyperparams`); default the
            packaged one of ``algo`` (:func:`agents.hyperparams.default_hyperparameters`).
        env_config: :class:`~caster_env.config.EnvConfig` fields to set.
        n_envs: parallel training envs; default the file's ``n_envs``, else 1.
        seed: the run's seed (default 0).
        out: the new run folder (must not exist or be empty); default
            ``runs/ALGO-ACTIONMODE-seedSEED-TIME``.
        resume: a run folder to continue.
        residual: learn a correction of this scale to the resolved-rate controller
            (:mod:`agents.residual`); default the file's ``residual`` (0: the policy acts alone).
        command: the command line, recorded in ``command.txt``.
        progress: show a progress bar on stderr.
        log: where progress lines go.
        vectorization: how the training envs run (:data:`VECTORIZATIONS`): ``"native"`` (the
            vector env, one process) or ``"processes"`` (single envs in subprocesses). The same
            episodes either way; only the speed differs, so it is not part of the run.

    Raises:
        ValueError: a bad option, file or folder, or an option conflicting with the resumed run.
    """
    if vectorization not in VECTORIZATIONS:
        raise ValueError(f"--vec-env must be one of {', '.join(VECTORIZATIONS)}, "
                         f"got {vectorization!r}")
    if resume is not None:
        given = {"algo": algo, "hyperparameters": hyperparameters, "env_config": env_config,
                 "n_envs": n_envs, "seed": seed, "out": out, "residual": residual}
        run, start, checkpoint = _resume_config(Path(resume), timesteps, given)
        folder = Path(resume)
    else:
        run = _new_config(algo, timesteps, hyperparameters,
                          env_config or {}, n_envs, seed, residual)
        start, checkpoint = 0, None
        folder = Path(out) if out is not None else _default_folder(run)
        if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
            raise ValueError(f"--out {folder}: exists and is not empty "
                             "(continue a run with --resume)")
    torch.set_num_threads(1)
    model = _build_model(run, start, checkpoint, vectorization)
    try:
        created = start_segment(folder, run, start, command)
        try:
            return _learn(model, folder, run, start, progress, log)
        except BaseException:
            if start == 0 and latest_checkpoint(folder) is None:  # nothing to resume from
                shutil.rmtree(folder, ignore_errors=True)
                if not created:
                    folder.mkdir()  # it was there, empty
            raise
    finally:
        model.env.close()


def segment_seeds(seed: int, start: int) -> tuple[int, int]:
    """``(generator seed, env reset seed base)`` of a training segment starting at ``start``
    timesteps: the run's own ``seed`` and ``base >= 2**32`` (env ``i`` resets with ``base + i``)."""
    state = np.random.SeedSequence([seed, start]).generate_state(2)
    return (seed if start == 0 else int(state[0])), 2**32 + int(state[1])


VECTORIZATIONS = ("native", "processes")
"""How :func:`make_vec_env` runs the training envs."""


def make_vec_env(config: EnvConfig, n_envs: int, residual: float = 0.0,
                 vectorization: str = "native") -> VecEnv:
    """``n_envs`` training envs recording episode statistics: the native vector env
    (``"native"``) or single envs in subprocesses (``"processes"``; in this process for one);
    with ``residual > 0`` their action is a correction of that scale to the resolved-rate
    controller (:mod:`agents.residual`)."""
    if vectorization == "native":
        envs = gym.make_vec(f"caster_env:{caster_env.ENV_ID}", num_envs=n_envs, config=config)
        if residual > 0:
            envs = ResidualVectorWrapper(envs, residual)
        # SB3 reads is_success (evaluation, success rates); the rest of the info is not used
        return VecMonitor(to_sb3(envs, info_keys=("is_success",)))
    fns = [_EnvFactory(config, residual) for _ in range(n_envs)]
    if n_envs == 1:
        return VecMonitor(DummyVecEnv(fns))
    # the fork server imports this module (torch, SB3, the env) once for all its workers
    multiprocessing.set_forkserver_preload([__name__])
    return VecMonitor(SubprocVecEnv(fns, start_method="forkserver"))


class HeldOutEpisodes(gym.Wrapper[np.ndarray, np.ndarray, np.ndarray, np.ndarray]):
    """An env whose resets go through the held-out episode seeds in turn.

    A reset given a seed (SB3's ``VecEnv.seed`` before an evaluation) starts the list again, so
    every evaluation runs the same episodes whatever the auto-resets between them.

    Args:
        env: the evaluation env.
        seeds: reset seed of each held-out episode.
    """

    def __init__(self, env: gym.Env, seeds: list[int]) -> None:
        super().__init__(env)
        self.seeds, self._next = list(seeds), 0

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset with the next held-out seed (the first one when ``seed`` is given)."""
        if seed is not None:
            self._next = 0
        episode_seed = self.seeds[self._next % len(self.seeds)]
        self._next += 1
        return self.env.reset(seed=episode_seed, options=options)


# ---- the run config --------------------------------------------------------------------------


def _new_config(algo: str | None, timesteps: int | None, hyperparameters: Path | None,
                env_config: Mapping[str, Any],
                n_envs: int | None, seed: int | None, residual: float | None) -> RunConfig:
    if algo is None:
        raise ValueError(f"--algo is required for a new run ({' or '.join(ALGORITHMS)})")
    check_algo(algo)
    try:
        config = EnvConfig.from_mapping(env_config)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"--env-config: {one_line(exc)}") from None
    source = hyperparameters if hyperparameters is not None else default_hyperparameters(algo)
    hyper = read_hyperparams(source, algo, config.action_mode)
    budget = {key: hyper.pop(key) for key in BUDGET_KEYS if key in hyper}
    if residual is not None:
        hyper["residual"] = check_residual_scale(residual, "--residual")
    if timesteps is None and "n_timesteps" not in budget:
        raise ValueError(f"give --timesteps ({source} has no n_timesteps)")
    timesteps = budget["n_timesteps"] if timesteps is None else timesteps
    run = RunConfig(algo=algo, seed=0 if seed is None else seed, timesteps=timesteps,
                    n_envs=budget.get("n_envs", 1) if n_envs is None else n_envs,
                    env_config=config, hyperparameters=hyper, hyperparameters_file=str(source))
    _check_count("--timesteps", run.timesteps, 1)
    _check_count("--n-envs", run.n_envs, 1)
    _check_count("--seed", run.seed, 0)
    return run


def _resume_config(folder: Path, timesteps: int | None,
                   given: Mapping[str, Any]) -> tuple[RunConfig, int, Path]:
    """The resumed run's config (with its new target), the timesteps done and the checkpoint."""
    run = RunConfig.read(folder)
    conflict = _conflict(run, folder, given)
    if conflict:
        raise ValueError(f"--resume {folder}: {conflict} conflicts with the run's config")
    found = latest_checkpoint(folder)
    if found is None:
        raise ValueError(f"--resume {folder}: no checkpoint to resume from")
    done, checkpoint = found
    target = run.timesteps if timesteps is None else timesteps
    _check_count("--timesteps", target, 1)
    if target <= done:
        raise ValueError(f"--resume {folder}: {done} timesteps done already, target {target}; "
                         "give a larger --timesteps to continue")
    return replace(run, timesteps=target), done, checkpoint


def _conflict(run: RunConfig, folder: Path, given: Mapping[str, Any]) -> str:
    """The first given option that differs from the run's config ('' if none)."""
    for key, option in (("algo", "--algo"), ("n_envs", "--n-envs"), ("seed", "--seed")):
        if given[key] is not None and given[key] != getattr(run, key):
            return f"{option} {given[key]} (the run's is {getattr(run, key)})"
    if given["residual"] is not None and given["residual"] != run.residual:
        return f"--residual {given['residual']:g} (the run's is {run.residual:g})"
    if given["out"] is not None and Path(given["out"]).resolve() != folder.resolve():
        return f"--out {given['out']}"
    for key, value in (given["env_config"] or {}).items():
        try:
            changed = EnvConfig.from_mapping({**asdict(run.env_config), key: value})
        except (TypeError, ValueError) as exc:
            raise ValueError(f"--env-config: {one_line(exc)}") from None
        if changed != run.env_config:
            return f"--env-config {key}={value} (the run's is {getattr(run.env_config, key)!r})"
    if given["hyperparameters"] is not None:
        hyper = read_hyperparams(given["hyperparameters"], run.algo, run.env_config.action_mode)
        ours = {k: v for k, v in run.hyperparameters.items() if k != "residual"}  # its own option
        if {k: v for k, v in hyper.items() if k not in (*BUDGET_KEYS, "residual")} != ours:
            return f"--config {given['hyperparameters']} (other hyperparameters)"
    return ""


def _default_folder(run: RunConfig) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    mode = run.env_config.action_mode + ("-residual" if run.residual else "")
    return Path("runs") / f"{run.algo}-{mode}-seed{run.seed}-{stamp}"


# ---- model, files, loop ----------------------------------------------------------------------


def _build_model(run: RunConfig, start: int, checkpoint: Path | None,
                 vectorization: str = "native") -> BaseAlgorithm:
    """The algorithm over fresh training envs, new or from ``checkpoint``, with the segment's
    seeds set (its envs are reset when learning starts)."""
    cls = ALGORITHMS[run.algo]
    kwargs = algorithm_kwargs(run.algo, run.hyperparameters, run.hyperparameters_file)
    policy, normalize = kwargs.pop("policy"), run.hyperparameters["normalize"]
    venv = make_vec_env(run.env_config, run.n_envs, run.residual, vectorization)
    try:
        if checkpoint is None:
            if normalize:
                options = normalize if isinstance(normalize, Mapping) else {}
                venv = VecNormalize(venv, gamma=kwargs.get("gamma", 0.99), **options)
            try:
                model = cls(policy, venv, seed=run.seed, device="cpu", verbose=0, **kwargs)
            except (TypeError, ValueError, AssertionError, KeyError) as exc:
                raise ValueError(f"{run.hyperparameters_file}: bad hyperparameters for "
                                 f"{cls.__name__} ({one_line(exc)})") from None
        else:
            if (checkpoint / VECNORMALIZE_FILE).is_file():
                venv = VecNormalize.load(str(checkpoint / VECNORMALIZE_FILE), venv)
            model = cls.load(checkpoint / MODEL_FILE, env=venv, device="cpu")
            if isinstance(model, OffPolicyAlgorithm) and (checkpoint / REPLAY_FILE).is_file():
                model.load_replay_buffer(checkpoint / REPLAY_FILE)
    except BaseException:
        venv.close()
        raise
    generator_seed, env_base = segment_seeds(run.seed, start)
    if start:
        model.set_random_seed(generator_seed)
    model.env.seed(env_base)
    return model


def _learn(model: BaseAlgorithm, folder: Path, run: RunConfig, start: int, progress: bool,
           log: Log) -> TrainSummary:
    """Train to the run's target with evaluations and checkpoints, then publish the model."""
    steps = f"from {start} to {run.timesteps}" if start else f"target {run.timesteps}"
    mode = run.env_config.action_mode + (f", residual {run.residual:g}" if run.residual else "")
    log(f"run {folder}: {run.algo} on {run.env_id} ({mode}), {steps} "
        f"timesteps, {run.n_envs} env{'s' if run.n_envs > 1 else ''}, seed {run.seed}")
    logger = _logger(folder, start, log)
    model.set_logger(logger)
    hyper = run.hyperparameters
    rows = _EvalRows(folder, run, log)
    eval_env = _evaluation_env(run, model.get_env())
    evaluation = _BetweenRollouts(EvalCallback(
        eval_env, callback_after_eval=rows, n_eval_episodes=hyper["n_eval_episodes"],
        eval_freq=1, log_path=str(folder / "logs" / f"from_{start:09d}"), deterministic=True,
        verbose=0, warn=False), hyper["eval_freq"], start)
    checkpoints = _BetweenRollouts(Checkpoints(folder), hyper["checkpoint_freq"], start)
    rollouts = _RolloutClock()  # last: its clock starts after the evaluations and checkpoints
    callbacks: list[BaseCallback] = [evaluation, checkpoints]
    if progress:
        callbacks.append(_progress_bar())
    callbacks.append(rollouts)
    try:
        began = time.perf_counter()
        model.learn(run.timesteps - start, callback=CallbackList(callbacks),
                    reset_num_timesteps=start == 0)
        seconds = time.perf_counter() - began - evaluation.seconds - checkpoints.seconds
        if not rows.rows or int(rows.rows[-1]["timesteps"]) != model.num_timesteps:
            evaluation.trigger()
    finally:
        eval_env.close()
        logger.close()
    checkpoints.trigger()
    final = checkpoints.callback.last
    for name in (MODEL_FILE, VECNORMALIZE_FILE):
        if (final / name).is_file():
            write_atomically(folder / name, (final / name).read_bytes())
    summary = TrainSummary(folder, start, model.num_timesteps, seconds, evaluation.seconds,
                           {k: float(v) for k, v in rows.rows[-1].items()}, rollouts.seconds)
    log(f"trained {summary.timesteps - start} timesteps in {seconds:.1f} s: "
        f"{summary.steps_per_second:.0f} env steps/s, {rollouts.seconds:.1f} s of it collecting "
        f"rollouts ({evaluation.seconds:.1f} s of evaluation not counted); "
        f"model {folder / MODEL_FILE}")
    return summary


def _evaluation_env(run: RunConfig, training_env: VecEnv) -> VecEnv:
    """The held-out episodes' env: the training env's kind (residual, normalised with the
    training statistics, which ``EvalCallback`` copies in before each evaluation)."""
    seeds = episode_seeds(run.seed, run.hyperparameters["n_eval_episodes"])
    factory = _EnvFactory(run.env_config, run.residual)
    venv: VecEnv = VecMonitor(DummyVecEnv([lambda: HeldOutEpisodes(factory(), seeds)]))
    if isinstance(training_env, VecNormalize):
        venv = VecNormalize(venv, training=False, norm_obs=training_env.norm_obs,
                            norm_reward=False, clip_obs=training_env.clip_obs,
                            gamma=training_env.gamma, epsilon=training_env.epsilon)
    return venv


class _RolloutClock(BaseCallback):
    """Wall time spent inside rollouts (``seconds``): the env steps and the policy's actions,
    not the gradient updates between them."""

    def __init__(self) -> None:
        super().__init__()
        self.seconds = 0.0
        self._began = math.nan

    def _on_rollout_start(self) -> None:
        self._began = time.perf_counter()

    def _on_rollout_end(self) -> None:
        self.seconds += time.perf_counter() - self._began

    def _on_step(self) -> bool:
        return True


class _BetweenRollouts(EventCallback):
    """Run ``callback`` (its own frequency 1) once ``every`` more timesteps are done, at the start
    of a rollout; :meth:`trigger` runs it now (after training). ``seconds`` is its wall time."""

    callback: BaseCallback

    def __init__(self, callback: BaseCallback, every: int, start: int) -> None:
        super().__init__(callback)
        self.every = every
        self.next = _next_multiple(start, every)
        self.seconds = 0.0

    def _on_rollout_start(self) -> None:
        if self.num_timesteps >= self.next:
            self.trigger()
            self.next = _next_multiple(self.num_timesteps, self.every)

    def trigger(self) -> None:
        """Run the callback now."""
        began = time.perf_counter()
        if isinstance(self.callback, EvalCallback):
            self.callback.eval_env.seed(0)  # HeldOutEpisodes: the held-out episodes from the first
        self._on_event()
        self.seconds += time.perf_counter() - began


class _EvalRows(BaseCallback):
    """After each evaluation (``EvalCallback``'s ``callback_after_eval``): a row of
    ``eval.csv``, written at once, and a line logged."""

    def __init__(self, folder: Path, run: RunConfig, log: Log) -> None:
        super().__init__()
        self.folder, self.log = folder, log
        self.control_dt = run.env_config.control_dt
        self.rows = read_eval(folder)
        # training seconds of the earlier segments (the last row of a resumed run)
        self.seconds_before = float(self.rows[-1].get("seconds", "nan")) if self.rows else 0.0
        self.began = time.perf_counter()

    def _on_training_start(self) -> None:
        self.began = time.perf_counter()

    def _on_step(self) -> bool:
        evaluation = self.parent
        assert isinstance(evaluation, EvalCallback)
        returns = np.array(evaluation.evaluations_results[-1], dtype=float)
        lengths = np.array(evaluation.evaluations_length[-1], dtype=float)
        success = np.array(evaluation.evaluations_successes[-1], dtype=bool)
        times = self.control_dt * lengths[success]
        row = {"timesteps": self.model.num_timesteps, "mean_reward": float(returns.mean()),
               "std_reward": float(returns.std()), "success_rate": float(success.mean()),
               "mean_episode_length": float(lengths.mean()),
               "mean_time_to_goal": float(times.mean()) if times.size else math.nan,
               # wall time of the run's learning so far [s], its evaluations and checkpoints
               # included (what the user waits for; the start-up of the envs excluded)
               "seconds": self.seconds_before + time.perf_counter() - self.began}
        self.rows.append({key: repr(value) for key, value in row.items()})
        write_eval(self.folder, self.rows)
        self.log(f"{row['timesteps']} timesteps: success {100 * row['success_rate']:.0f} %, "
                 f"mean reward {row['mean_reward']:.2f}, mean length "
                 f"{row['mean_episode_length']:.0f} steps, time to goal "
                 f"{row['mean_time_to_goal']:.2f} s")
        return True


class _TqdmBar(BaseCallback):
    """A plain tqdm progress bar of timesteps on stderr (SB3's own needs rich)."""

    def _on_training_start(self) -> None:
        total = self.locals["total_timesteps"] - self.model.num_timesteps
        self.bar = tqdm(total=total, unit="step", file=sys.stderr, dynamic_ncols=True)

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


def _progress_bar() -> BaseCallback:
    if importlib.util.find_spec("rich") is not None:
        return ProgressBarCallback()
    return _TqdmBar()


def _logger(folder: Path, start: int, log: Log) -> Any:
    """SB3's logger into ``logs/from_START``: csv and text, TensorBoard when it is installed."""
    tensorboard = importlib.util.find_spec("tensorboard") is not None
    formats = ["csv", "log"] + (["tensorboard"] if tensorboard else [])
    logger = configure(str(folder / "logs" / f"from_{start:09d}"), formats)
    if not tensorboard:
        note = "tensorboard is not installed: no TensorBoard logs (pip install tensorboard)"
        logger.log(note)
        log(note)
    return logger


class _EnvFactory:
    """A picklable factory of one training env (SubprocVecEnv workers import the registration
    through the ``caster_env:`` prefix), residual when ``residual > 0``."""

    def __init__(self, config: EnvConfig, residual: float = 0.0) -> None:
        self.config, self.residual = config, residual

    def __call__(self) -> gym.Env:
        env = gym.make(f"caster_env:{caster_env.ENV_ID}", config=self.config)
        return ResidualWrapper(env, self.residual) if self.residual > 0 else env


def _next_multiple(done: int, every: int) -> int:
    return (done // every + 1) * every


def _check_count(option: str, value: object, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{option} must be an integer >= {low}, got {value!r}")


