"""The four parts of ``active-caster demo``, each a seeded computation returning its results:

1. the paper's simulation (its Figs. 2-3): the shared scale factors ``(delta_a, delta_b)`` of the
   paper's filter and the default estimator's per-caster ones converging to (0.3, 0.4);
2. the paper's experiment (its Figs. 7-11) in the pymunk world: the object pushed along a
   semicircle on passive casters, the caster positions found, and odometry with nominal vs
   estimated positions against the pose sensor;
3. every estimator on the same kinematic logs, error over time against the Cramer-Rao bound;
4. every registered controller on the same seeded episodes of ``ActiveCaster-v0``.

Everything is seeded (:class:`DemoSettings`); ``--quick`` runs fewer logs and episodes.
"""

from __future__ import annotations

import shlex
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.evaluation import EpisodeResult, evaluate, summarize
from agents.registry import agent_names
from caster_env.recording import Recording, record
from caster_env.shapes import default_nominal, named_shape
from estimation import defaults
from estimation.calibrate import CalibrationResult, calibrate, dead_reckon, odometry_rmse
from estimation.crlb import crlb_for_run
from estimation.factory import DEFAULT_ESTIMATOR, estimator_names, make_estimator
from estimation.kinematics import CasterGeometry, FloatArray
from estimation.logio import CalibrationLog
from estimation.simulate import SimulatedRun, displaced_positions, simulate_log
from train.experiments import DELTA_TRUE, PAPER_NOMINAL, paper_case_run, paper_filter

TOLERANCE_SIGMAS = 4.0
"""The paper-case check: the default estimator's delta within this many Cramer-Rao standard
deviations (of its coordinate, over the nominal coordinate) of (0.3, 0.4)."""
CRLB_STEP = 1.0  # [s] between the prefixes of a log whose bound is computed (part 3)
EXPERIMENT_ESTIMATORS = (DEFAULT_ESTIMATOR, "paper")  # part 2: the default one and the paper's
OBJECT = "rectangle"  # the outline of parts 2 and 3


@dataclass(frozen=True)
class DemoSettings:
    """The embedded defaults of one demo run (all seeds and sizes).

    Args:
        quick: the ``--quick`` variant.
        paper_duration: length of the paper-case log (part 1) [s].
        paper_seed: its seed.
        experiment_duration: length of the pushed semicircle (part 2) [s].
        experiment_seed: seed of the recording (placement, path, sensor noise).
        experiment_casters: casters under the object there.
        experiment_placement_error: largest offset of a true caster from nominal there [m].
        estimator_duration: length of each push-turning log of part 3 [s].
        estimator_seeds: seeds of those logs.
        estimator_placement_error: largest offset of a true caster from nominal there [m].
        episodes: episodes per controller (part 4).
        episode_seed: seed of the episode seeds.
    """

    quick: bool = False
    paper_duration: float = defaults.LOG_DURATION  # [s]
    paper_seed: int = 0
    experiment_duration: float = defaults.LOG_DURATION  # [s]
    experiment_seed: int = 0
    experiment_casters: int = defaults.N_CASTERS
    experiment_placement_error: float = defaults.PLACEMENT_ERROR  # [m]
    estimator_duration: float = defaults.LOG_DURATION  # [s]
    estimator_seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    estimator_placement_error: float = defaults.PLACEMENT_ERROR  # [m]
    episodes: int = 30
    episode_seed: int = 0

    @classmethod
    def for_run(cls, quick: bool) -> DemoSettings:
        """The full demo, or the ``--quick`` one (fewer and shorter estimator logs, fewer
        episodes)."""
        if quick:
            return cls(quick=True, estimator_duration=20.0, estimator_seeds=(0,), episodes=5)
        return cls()

    def command(self, out: Path) -> str:
        """The command line that regenerates this run into ``out``."""
        return f"active-caster demo --out {shlex.quote(str(out))}" + (
            " --quick" if self.quick else "")


@dataclass(frozen=True)
class PaperSimulation:
    """Part 1: the paper's simulated case, replayed by the paper's filter and the default one.

    Attributes:
        run: the kinematic log and its truth.
        nominal: ``(N, 2)`` nominal layout ``(a_i*, b_i*)`` [m].
        delta_true: the true ``(delta_a, delta_b)``.
        results: estimator name -> its calibration (``paper`` with the delta parameterisation).
        crlb_std: ``(N, 2)`` Cramer-Rao standard deviation of every coordinate [m].
        tolerance: ``(N, 2)`` allowed deviation of the default estimator's delta,
            :data:`TOLERANCE_SIGMAS` x ``crlb_std / |nominal|``.
    """

    run: SimulatedRun
    nominal: FloatArray
    delta_true: tuple[float, float]
    results: dict[str, CalibrationResult]
    crlb_std: FloatArray
    tolerance: FloatArray


@dataclass(frozen=True)
class Experiment:
    """Part 2: a push along the semicircle in the pymunk world, calibrated.

    Attributes:
        recording: the log, geometry, nominal and true positions of the push.
        vertices: ``(M, 2)`` outline of the object [m].
        results: estimator name -> its calibration.
        covariances: estimator name -> ``(2N, 2N)`` covariance of its final positions [m^2].
        track_true: ``(T, 3)`` odometry with the true positions.
        rmse_true: its RMS distance to the sensor [m]: what the model can do in this world.
    """

    recording: Recording
    vertices: FloatArray
    results: dict[str, CalibrationResult]
    covariances: dict[str, FloatArray]
    track_true: FloatArray
    rmse_true: float


@dataclass(frozen=True)
class EstimatorComparison:
    """Part 3: every estimator on the same logs, against the Cramer-Rao bound.

    Errors are the RMS over logs and casters of ``|estimate - true|``; the bound is
    ``sqrt(mean over logs of trace(CRLB) / N)``, the same RMS of the per-caster bound
    ``sqrt(trace of its 2x2 block)``.

    Attributes:
        n_casters: casters per log.
        times: estimator name -> ``(H,)`` snapshot times [s].
        rms_error: estimator name -> ``(H,)`` RMS error at those times [m].
        final_rms: estimator name -> RMS error at the end [m].
        final_max: estimator name -> largest caster error at the end over the logs [m].
        seconds: estimator name -> mean wall time of one calibration [s].
        crlb_times: ``(K,)`` prefix lengths of the bound [s].
        crlb_rms: ``(K,)`` the bound at those lengths [m].
    """

    n_casters: int
    times: dict[str, FloatArray]
    rms_error: dict[str, FloatArray]
    final_rms: dict[str, float]
    final_max: dict[str, float]
    seconds: dict[str, float]
    crlb_times: FloatArray
    crlb_rms: FloatArray


@dataclass(frozen=True)
class ControllerComparison:
    """Part 4: every registered agent on the same episodes (:func:`agents.evaluation.evaluate`)."""

    results: dict[str, list[EpisodeResult]]
    summaries: dict[str, dict[str, float]]


def paper_simulation(settings: DemoSettings) -> PaperSimulation:
    """Part 1: the paper's case (true = (0.3 a*, 0.4 b*), its trajectory), on the paper's filter
    (delta parameterisation, its fictitious noise S) and the default estimator.

    The case and the paper's filter are those of ``active-caster bench estimators``
    (:mod:`train.experiments`).
    """
    geometry, nominal = CasterGeometry(), np.array(PAPER_NOMINAL)
    run = paper_case_run(settings.paper_duration, settings.paper_seed)
    paper = paper_filter(geometry)
    results = {name: calibrate(run.log, geometry, nominal, estimator=est)
               for name, est in (("paper", paper), (DEFAULT_ESTIMATOR, DEFAULT_ESTIMATOR))}
    crlb_std = np.sqrt(np.diag(crlb_for_run(run, geometry))).reshape(nominal.shape)
    return PaperSimulation(run=run, nominal=nominal, delta_true=DELTA_TRUE, results=results,
                           crlb_std=crlb_std,
                           tolerance=TOLERANCE_SIGMAS * crlb_std / np.abs(nominal))


def experiment(settings: DemoSettings) -> Experiment:
    """Part 2: ``active-caster record`` (push-semicircle) calibrated by each estimator of
    :data:`EXPERIMENT_ESTIMATORS`; odometry with the nominal, estimated and true positions."""
    recording = record(seed=settings.experiment_seed, scenario="push-semicircle",
                       duration=settings.experiment_duration,
                       n_casters=settings.experiment_casters,
                       placement_error=settings.experiment_placement_error)
    log, geometry, nominal = recording.log, recording.geometry, recording.nominal
    results, covariances = {}, {}
    for name in EXPERIMENT_ESTIMATORS:
        est = make_estimator(name, geometry, nominal)
        results[name] = calibrate(log, geometry, nominal, estimator=est)
        covariances[name] = est.position_covariance.copy()
    return Experiment(recording=recording, vertices=named_shape(OBJECT), results=results,
                      covariances=covariances,
                      track_true=dead_reckon(log, geometry, recording.true_positions),
                      rmse_true=odometry_rmse(log, geometry, recording.true_positions))


def compare_estimators(settings: DemoSettings) -> EstimatorComparison:
    """Part 3: every registered estimator (:func:`estimation.estimator_names`) on the same
    push-turning logs (the default rectangle, 4 casters, the kinematic model exact so the bound
    applies)."""
    names = estimator_names()
    geometry = CasterGeometry()
    nominal = default_nominal(named_shape(OBJECT), 4)
    crlb_times = np.arange(CRLB_STEP, settings.estimator_duration + 1e-9, CRLB_STEP)
    squared: dict[str, list[tuple[FloatArray, FloatArray]]] = {name: [] for name in names}
    final: dict[str, list[FloatArray]] = {name: [] for name in names}
    seconds: dict[str, float] = dict.fromkeys(names, 0.0)
    bound = np.zeros(crlb_times.size)
    for seed in settings.estimator_seeds:
        rng = np.random.default_rng(seed)
        true = displaced_positions(nominal, settings.estimator_placement_error, rng)
        run = simulate_log(geometry, true, duration=settings.estimator_duration,
                           trajectory="push-turning", seed=seed)
        for name in names:
            begin = time.perf_counter()
            result = calibrate(run.log, geometry, nominal, estimator=name)
            seconds[name] += time.perf_counter() - begin
            error2 = np.sum((result.history.positions - true) ** 2, axis=2)  # (H, N) [m^2]
            squared[name].append((result.history.t, error2.mean(axis=1)))
            final[name].append(np.linalg.norm(result.positions - true, axis=1))
        for k, t_end in enumerate(crlb_times):
            rows = int(np.searchsorted(run.log.t, t_end + 1e-9))
            bound[k] += np.trace(crlb_for_run(prefix(run, rows), geometry)) / nominal.shape[0]
    runs = len(settings.estimator_seeds)
    times, rms_error = {}, {}
    for name, curves in squared.items():
        times[name] = curves[0][0]
        rms_error[name] = np.sqrt(np.mean([np.interp(times[name], t, e) for t, e in curves],
                                          axis=0))
    return EstimatorComparison(
        n_casters=nominal.shape[0], times=times, rms_error=rms_error,
        final_rms={n: float(np.sqrt(np.mean(np.square(f)))) for n, f in final.items()},
        final_max={n: float(np.max(f)) for n, f in final.items()},
        seconds={n: s / runs for n, s in seconds.items()},
        crlb_times=crlb_times, crlb_rms=np.sqrt(bound / runs),
    )


def prefix(run: SimulatedRun, rows: int) -> SimulatedRun:
    """The first ``rows`` rows of a simulated run, with its truth."""
    log = run.log
    return SimulatedRun(
        log=CalibrationLog(t=log.t[:rows], encoders=log.encoders[:rows], pose=log.pose[:rows]),
        true_positions=run.true_positions, true_pose=run.true_pose[:rows],
        true_twist=run.true_twist[:rows], outliers=run.outliers[run.outliers < rows],
    )


def compare_controllers(settings: DemoSettings) -> ControllerComparison:
    """Part 4: every controller of :func:`agents.registry.agent_names` on the same seeded
    episodes of ``ActiveCaster-v0`` with its default config (as ``active-caster compare`` runs
    them)."""
    results = evaluate(list(agent_names(controllers=True)), episodes=settings.episodes,
                       seed=settings.episode_seed)
    return ControllerComparison(results=results,
                                summaries={n: summarize(r) for n, r in results.items()})
