"""``active-caster demo``: the main job on embedded defaults, as a Markdown report with figures.

::

    active-caster demo [--out DIR] [--quick]

Writes ``DIR/report.md`` (default ``demo-report``), its PNG figures and ``summary.json`` (every
number of the report, SI units), in four parts:

1. the paper's simulation (its Figs. 2-3): the shared scale factors ``(delta_a, delta_b)`` of the
   paper's filter and the default estimator's per-caster ones converging to (0.3, 0.4);
2. the paper's experiment (its Figs. 7-11) in the pymunk world: the object pushed along a
   semicircle on passive casters, the caster positions found, and odometry with nominal vs
   estimated positions against the pose sensor;
3. every estimator on the same kinematic logs, error over time against the Cramer-Rao bound;
4. every registered controller on the same seeded episodes of ``ActiveCaster-v0``.

Everything is seeded (:class:`DemoSettings`); ``--quick`` runs fewer logs and episodes. Every file
is rendered in memory first and written only once all four parts succeed, each through
:func:`train.outputs.atomic_path`, ``report.md`` last.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from train.cli import UsageError

if TYPE_CHECKING:
    from agents.evaluation import EpisodeResult
    from estimation.calibrate import CalibrationResult
    from estimation.kinematics import FloatArray
    from estimation.simulate import SimulatedRun
    from train.record_cmd import Recording

DEFAULT_OUT = "demo-report"
REPORT = "report.md"
SUMMARY = "summary.json"
TOLERANCE_SIGMAS = 4.0
"""The paper-case check: the default estimator's delta within this many Cramer-Rao standard
deviations (of its coordinate, over the nominal coordinate) of (0.3, 0.4)."""
CRLB_STEP = 1.0  # [s] between the prefixes of a log whose bound is computed (part 3)
EXPERIMENT_ESTIMATORS = ("coupled", "paper")  # part 2: the default one and the paper's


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
    paper_duration: float = 30.0  # [s]
    paper_seed: int = 0
    experiment_duration: float = 30.0  # [s]
    experiment_seed: int = 0
    experiment_casters: int = 4
    experiment_placement_error: float = 0.06  # [m]
    estimator_duration: float = 30.0  # [s]
    estimator_seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    estimator_placement_error: float = 0.06  # [m]
    episodes: int = 30
    episode_seed: int = 0

    @classmethod
    def for_run(cls, quick: bool) -> DemoSettings:
        """The full demo, or the ``--quick`` one (fewer and shorter estimator logs, fewer
        episodes)."""
        if quick:
            return cls(quick=True, estimator_duration=20.0, estimator_seeds=(0, 1), episodes=10)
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


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``demo`` on the ``active-caster`` command line."""
    parser = subparsers.add_parser(
        "demo", help="reproduce the paper and compare estimators and controllers (a report)",
        description="Run the paper's simulation and experiment (in the simulated world), every "
        "estimator against the Cramer-Rao bound and every controller on the same episodes, on "
        "embedded seeded defaults; write a Markdown report with figures.",
    )
    parser.add_argument("--out", default=DEFAULT_OUT, type=Path, metavar="DIR",
                        help=f"output folder, created if missing (default {DEFAULT_OUT})")
    parser.add_argument("--quick", action="store_true",
                        help="fewer logs and episodes: the same report in less time")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Check ``--out``, run the four parts with a progress bar, write the report, say where."""
    from tqdm import tqdm

    from train.demo_report import render

    out = Path(args.out)
    check_out(out)
    settings = DemoSettings.for_run(args.quick)
    parts: list[tuple[str, Callable[[DemoSettings], object]]] = [
        ("1/4 paper's simulation", paper_simulation),
        ("2/4 paper's experiment", lambda s: experiment(s, out)),
        ("3/4 estimators", compare_estimators),
        ("4/4 controllers", compare_controllers),
    ]
    done, seconds = [], []
    start = time.perf_counter()
    with tqdm(total=len(parts), unit="part", file=sys.stderr, dynamic_ncols=True) as bar:
        for label, part in parts:
            bar.set_description(label)
            begin = time.perf_counter()
            done.append(part(settings))
            seconds.append(time.perf_counter() - begin)
            bar.update()
    files = render(settings, out, *done, seconds=seconds, start=start)
    write_files(out, files)
    figures = [name for name in files if name.endswith(".png")]
    print(f"wrote {out / REPORT} with {len(figures)} figures and {SUMMARY} into {out}/ "
          f"in {time.perf_counter() - start:.0f} s")
    return 0


def check_out(out: Path) -> None:
    """Refuse, before any work, an ``--out`` that cannot become a writable folder.

    Raises:
        UsageError: ``out`` is a file, lies under a file, or its nearest existing folder refuses
            a new file (tried with a temporary file, removed at once).
    """
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a folder")
    existing = out
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(f"--out {out}: {existing} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write in {existing} ({exc.strerror})") from None


def write_files(out: Path, files: dict[str, bytes]) -> None:
    """Write ``files`` (name -> content) into ``out`` (created), each through ``atomic_path``;
    :data:`REPORT` last, so a report on disk always has its figures beside it."""
    from train.outputs import atomic_path

    out.mkdir(parents=True, exist_ok=True)
    for name in sorted(files, key=lambda n: n == REPORT):
        with atomic_path(out / name) as tmp:
            tmp.write_bytes(files[name])


def paper_simulation(settings: DemoSettings) -> PaperSimulation:
    """Part 1: the paper's case (true = (0.3 a*, 0.4 b*), its trajectory), on the paper's filter
    (delta parameterisation, its fictitious noise S) and the default estimator.

    The layout and S are those of ``active-caster bench estimators``
    (:data:`train.bench_estimators.PAPER_NOMINAL`, :data:`~train.bench_estimators.PAPER_DRIFT`).
    """
    import numpy as np

    from estimation.base import NoiseModel
    from estimation.calibrate import calibrate
    from estimation.crlb import crlb_for_run
    from estimation.factory import DEFAULT_ESTIMATOR, make_estimator
    from estimation.kinematics import CasterGeometry
    from estimation.simulate import simulate_log
    from train.bench_estimators import DELTA_TRUE, PAPER_DRIFT, PAPER_NOMINAL

    geometry, nominal = CasterGeometry(), np.array(PAPER_NOMINAL)
    run = simulate_log(geometry, nominal * DELTA_TRUE, duration=settings.paper_duration,
                       trajectory="paper", seed=settings.paper_seed)
    paper = make_estimator("paper", geometry, nominal,
                           noise=NoiseModel(position_drift_std=PAPER_DRIFT),
                           parameterisation="delta")
    results = {name: calibrate(run.log, geometry, nominal, estimator=est)
               for name, est in (("paper", paper), (DEFAULT_ESTIMATOR, DEFAULT_ESTIMATOR))}
    crlb_std = np.sqrt(np.diag(crlb_for_run(run, geometry))).reshape(nominal.shape)
    return PaperSimulation(run=run, nominal=nominal, delta_true=DELTA_TRUE, results=results,
                           crlb_std=crlb_std,
                           tolerance=TOLERANCE_SIGMAS * crlb_std / np.abs(nominal))


def experiment(settings: DemoSettings, out: Path) -> Experiment:
    """Part 2: ``active-caster record`` (push-semicircle) calibrated by each estimator of
    :data:`EXPERIMENT_ESTIMATORS`; odometry with the nominal, estimated and true positions."""
    from caster_env.shapes import named_shape
    from estimation.calibrate import calibrate, dead_reckon, odometry_rmse
    from estimation.factory import make_estimator
    from train.record_cmd import RecordArgs, record

    recording = record(RecordArgs(out=out, seed=settings.experiment_seed,
                                  scenario="push-semicircle",
                                  duration=settings.experiment_duration,
                                  n_casters=settings.experiment_casters,
                                  placement_error=settings.experiment_placement_error))
    log, geometry, nominal = recording.log, recording.geometry, recording.nominal
    results, covariances = {}, {}
    for name in EXPERIMENT_ESTIMATORS:
        est = make_estimator(name, geometry, nominal)
        results[name] = calibrate(log, geometry, nominal, estimator=est)
        covariances[name] = est.position_covariance.copy()
    return Experiment(recording=recording, vertices=named_shape("rectangle"), results=results,
                      covariances=covariances,
                      track_true=dead_reckon(log, geometry, recording.true_positions),
                      rmse_true=odometry_rmse(log, geometry, recording.true_positions))


def compare_estimators(settings: DemoSettings) -> EstimatorComparison:
    """Part 3: every estimator of :data:`estimation.factory.ESTIMATORS` on the same push-turning
    logs (the default rectangle, 4 casters, the kinematic model exact so the bound applies)."""
    import numpy as np

    from caster_env.shapes import default_nominal, named_shape
    from estimation.calibrate import calibrate
    from estimation.crlb import crlb_for_run
    from estimation.factory import ESTIMATORS
    from estimation.kinematics import CasterGeometry
    from estimation.simulate import displaced_positions, simulate_log

    geometry = CasterGeometry()
    nominal = default_nominal(named_shape("rectangle"), 4)
    crlb_times = np.arange(CRLB_STEP, settings.estimator_duration + 1e-9, CRLB_STEP)
    squared: dict[str, list[tuple[FloatArray, FloatArray]]] = {name: [] for name in ESTIMATORS}
    final: dict[str, list[FloatArray]] = {name: [] for name in ESTIMATORS}
    seconds: dict[str, float] = dict.fromkeys(ESTIMATORS, 0.0)
    bound = np.zeros(crlb_times.size)
    for seed in settings.estimator_seeds:
        rng = np.random.default_rng(seed)
        true = displaced_positions(nominal, settings.estimator_placement_error, rng)
        run = simulate_log(geometry, true, duration=settings.estimator_duration,
                           trajectory="push-turning", seed=seed)
        for name in ESTIMATORS:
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
    from estimation.logio import CalibrationLog
    from estimation.simulate import SimulatedRun

    log = run.log
    return SimulatedRun(
        log=CalibrationLog(t=log.t[:rows], encoders=log.encoders[:rows], pose=log.pose[:rows]),
        true_positions=run.true_positions, true_pose=run.true_pose[:rows],
        true_twist=run.true_twist[:rows], outliers=run.outliers[run.outliers < rows],
    )


def compare_controllers(settings: DemoSettings) -> ControllerComparison:
    """Part 4: every name of :func:`agents.registry.agent_names` on the same seeded episodes of
    ``ActiveCaster-v0`` with its default config (as ``active-caster compare`` runs them)."""
    from agents.evaluation import evaluate, summarize
    from agents.registry import agent_names

    results = evaluate(list(agent_names()), episodes=settings.episodes,
                       seed=settings.episode_seed)
    return ControllerComparison(results=results,
                                summaries={n: summarize(r) for n, r in results.items()})
