"""Figures of ``active-caster demo``: one function per figure, each returning a matplotlib Figure.

Each estimator keeps its colour across every figure (:func:`estimator_color`: its place in the
registry along :data:`ESTIMATOR_CYCLE`); the truth is black, the nominal layout grey, the pose
sensor light grey, odometry with nominal positions red. Controller figures are
``active-caster compare``'s own (:mod:`train.comparison`).
"""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse
from matplotlib.ticker import FuncFormatter, LogLocator

from estimation.factory import DEFAULT_ESTIMATOR, estimator_names
from estimation.kinematics import FloatArray, rotation
from train.comparison import png
from train.demo.parts import EstimatorComparison, Experiment, PaperSimulation

ESTIMATOR_CYCLE = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink",
                   "tab:olive", "tab:cyan")
"""Estimator colours in registry order: matplotlib's tab10 without the red and grey the other
lines of the figures use."""
TRUE_COLOR, NOMINAL_COLOR, SENSOR_COLOR, ODOMETRY_NOMINAL_COLOR = "k", "0.5", "0.7", "tab:red"
CASTER_STYLES = ("-", "--", ":", "-.")
ELLIPSE_SIGMAS = 3.0  # error ellipses at 3 standard deviations
SNAPSHOTS = 7  # outlines drawn along a trajectory


__all__ = ["estimator_color", "estimators_figure", "experiment_convergence_figure",
           "experiment_layout_figure", "experiment_odometry_figure", "paper_simulation_figure",
           "png"]


def estimator_color(name: str) -> str:
    """The colour of a registered estimator (or of any other name, after them) in every figure."""
    names = estimator_names()
    index = names.index(name) if name in names else len(names)
    return ESTIMATOR_CYCLE[index % len(ESTIMATOR_CYCLE)]


def paper_simulation_figure(part: PaperSimulation) -> Figure:
    """Figs. 2-3 of the paper: the trajectory (left), then ``delta_a`` and ``delta_b`` over time
    for the paper's filter (shared pair, +-1 std band) and the default estimator (one pair per
    caster), each with an inset on the second half at the scale of the tolerance."""
    run, nominal = part.run, part.nominal
    fig = Figure(figsize=(14, 7.6), layout="constrained")
    axes = fig.subplot_mosaic([["traj", "a"], ["traj", "b"]], width_ratios=[1.0, 1.25])
    corners = np.vstack([nominal, run.true_positions])
    outline = _box(corners.min(axis=0) - 0.1, corners.max(axis=0) + 0.1)
    ax = axes["traj"]
    _draw_snapshots(ax, run.true_pose, outline, run.true_positions)
    sensor = run.log.pose[run.log.has_pose]
    ax.plot(sensor[:, 0], sensor[:, 1], ".", color=SENSOR_COLOR, ms=3, label="pose sensor, 10 Hz")
    ax.plot(run.true_pose[:, 0], run.true_pose[:, 1], color=TRUE_COLOR, lw=1.2,
            label="true path of the reference point")
    ax.plot(*run.true_pose[0, :2], "k^", ms=7, label="start")
    ax.set(xlabel="x [m]", ylabel="y [m]", aspect="equal",
           title=f"Fig. 2: the object driven along the paper's trajectory\n"
                 f"({run.log.duration:g} s; outline and casters every "
                 f"{run.log.duration / (SNAPSHOTS - 1):g} s)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    for j, key in enumerate("ab"):
        ax = axes[key]
        truth = part.delta_true[j]
        insets = ax.inset_axes([0.40, 0.36, 0.57, 0.56])
        for target in (ax, insets):
            _draw_deltas(target, part, j)
            target.axhline(truth, color=TRUE_COLOR, ls="--", lw=1.0, label="true value")
            target.grid(alpha=0.3)
        tol = float(part.tolerance[:, j].max())
        insets.set(xlim=(run.log.duration / 2, run.log.duration),
                   ylim=(truth - 4 * tol, truth + 4 * tol))
        insets.axhspan(truth - tol, truth + tol, color=TRUE_COLOR, alpha=0.08, lw=0)
        insets.set_title(f"second half; shaded: {DEFAULT_ESTIMATOR}'s tolerance +-{tol:.4f}",
                         fontsize=8)
        insets.tick_params(labelsize=7)
        ax.set(xlabel="t [s]", ylabel=f"delta_{key} = {key}_i / {key}_i*", ylim=(0.0, 1.25),
               title=f"Fig. 3: estimated delta_{key} (true {truth:g})")
    fig.legend(*axes["a"].get_legend_handles_labels(), loc="outside lower center", ncols=5,
               fontsize=9)
    return fig


def experiment_layout_figure(part: Experiment) -> Figure:
    """Fig. 7 of the paper: outline, nominal ("imaginary") and true caster positions and the
    estimates; per caster a wide zoom (everything, 3-sigma ellipses) and a close one (truth and
    the default estimator), both in millimetres from the true position."""
    rec = part.recording
    n = rec.nominal.shape[0]
    fig = Figure(figsize=(4.6 + 2.6 * n, 5.8), layout="constrained")
    mosaic = [["layout"] + [f"{row}{i}" for i in range(n)] for row in ("wide", "close")]
    axes = fig.subplot_mosaic(mosaic, width_ratios=[2.2] + [1.0] * n)
    ax = axes["layout"]
    closed = np.vstack([part.vertices, part.vertices[:1]])
    ax.plot(closed[:, 0], closed[:, 1], color="0.3", lw=1.0, label="object outline")
    ax.plot(*rec.nominal.T, "o", mfc="none", color=NOMINAL_COLOR, ms=9,
            label="nominal (imaginary) position")
    ax.plot(*rec.true_positions.T, "o", color=TRUE_COLOR, ms=4, label="true position")
    for name, result in part.results.items():
        ax.plot(*result.positions.T, "x", color=estimator_color(name), ms=8, mew=1.5,
                label=f"estimated ({name})")
    for i, (p, q) in enumerate(zip(rec.nominal, rec.true_positions, strict=True)):
        ax.annotate("", q, p, arrowprops=dict(arrowstyle="->", color=NOMINAL_COLOR, lw=0.8))
        ax.annotate(f"{i}", p, textcoords="offset points", xytext=(6, 6), fontsize=9)
    ax.set(xlabel="a [m]", ylabel="b [m]", aspect="equal",
           title="Fig. 7: caster positions in the object frame")
    ax.legend(loc="center", fontsize=8)
    default = next(iter(part.results))
    for i in range(n):
        _zoom(axes[f"wide{i}"], part, i, list(part.results), close=False)
        _zoom(axes[f"close{i}"], part, i, [default], close=True)
        axes[f"wide{i}"].set_title(f"caster {i}: all ({ELLIPSE_SIGMAS:g}-std ellipses)",
                                   fontsize=9)
        axes[f"close{i}"].set_title(f"caster {i}: {default} close up", fontsize=9)
        axes[f"close{i}"].set_xlabel("a - a_true [mm]", fontsize=8)
    axes["wide0"].set_ylabel("b - b_true [mm]", fontsize=8)
    axes["close0"].set_ylabel("b - b_true [mm]", fontsize=8)
    return fig


def experiment_convergence_figure(part: Experiment) -> Figure:
    """Fig. 9 of the paper, as distances: each estimator's caster position error over the push
    (RMS over the casters, thick; each caster, thin), against the nominal layout's error."""
    rec = part.recording
    fig = Figure(figsize=(8.5, 4.6), layout="constrained")
    ax = fig.subplots()
    nominal_rms = _rms(np.linalg.norm(rec.nominal - rec.true_positions, axis=1))
    ax.axhline(1e3 * nominal_rms, color=NOMINAL_COLOR, ls=":", lw=1.5,
               label=f"nominal positions: {1e3 * nominal_rms:.1f} mm RMS")
    for name, result in part.results.items():
        hist = result.history
        error = 1e3 * np.linalg.norm(hist.positions - rec.true_positions, axis=2)  # [mm]
        color = estimator_color(name)
        ax.plot(hist.t, error, color=color, lw=0.6, alpha=0.45)
        final = 1e3 * _rms(np.linalg.norm(result.positions - rec.true_positions, axis=1))
        ax.plot(hist.t, np.sqrt(np.mean(error**2, axis=1)), color=color, lw=2.0,
                label=f"{name}: {final:.2f} mm RMS at the end")
    ax.set(yscale="log", xlabel="t [s]", ylabel="|estimated - true| [mm]",
           title="Fig. 9: caster position error while pushed (thin: each caster)")
    _plain_log(ax)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return fig


def experiment_odometry_figure(part: Experiment) -> Figure:
    """Figs. 8, 10 and 11 of the paper: the sensor track against odometry with the nominal
    positions (Fig. 10) and with the estimated ones (Fig. 11), and each odometry's distance from
    the sensor over time (the true positions: what the model reaches in this world)."""
    rec = part.recording
    log = rec.log
    rows = log.has_pose
    sensor = log.pose[rows]
    first = next(iter(part.results.values()))  # the nominal track is the same in every result
    tracks = [("nominal", first.track_nominal, ODOMETRY_NOMINAL_COLOR, first.odometry_rmse_nominal)]
    tracks += [(name, r.track_estimated, estimator_color(name), r.odometry_rmse_estimated)
               for name, r in part.results.items()]
    tracks.append(("true", part.track_true, TRUE_COLOR, part.rmse_true))
    fig = Figure(figsize=(14, 5.4), layout="constrained")
    axes = fig.subplots(1, 3, width_ratios=[1, 1, 1.6])
    panels = ((axes[0], tracks[:1], "Fig. 10: odometry with\nun-estimated positions"),
              (axes[1], tracks[1:-1], "Fig. 11: odometry with\nestimated positions"))
    for ax, chosen, title in panels:
        ax.plot(sensor[:, 0], sensor[:, 1], ".", color=SENSOR_COLOR, ms=4,
                label="pose sensor (Fig. 8)")
        for label, track, color, rmse in chosen:
            ax.plot(track[:, 0], track[:, 1], color=color, lw=1.4,
                    label=f"{label}: {1e3 * rmse:.1f} mm RMS")
        ax.plot(*sensor[0, :2], "k^", ms=7, label="start")
        ax.set(xlabel="x [m]", ylabel="y [m]", aspect="equal", title=title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="center left")
    ax = axes[2]
    for label, track, color, _ in tracks:
        gap = np.linalg.norm(track[rows, :2] - sensor[:, :2], axis=1)
        style = ":" if label == "true" else "-"
        ax.plot(log.t[rows], 1e3 * gap, style, color=color, lw=1.2, label=f"{label} positions")
    ax.set(xlabel="t [s]", ylabel="|odometry - sensor| [mm]",
           title="distance of each odometry from the pose sensor\n"
                 "(true positions: the model's floor in this world)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def estimators_figure(part: EstimatorComparison) -> Figure:
    """Every estimator's RMS caster error over time against the Cramer-Rao bound (left) and
    the final errors with the bound and each estimator's cost (right)."""
    fig = Figure(figsize=(13, 4.8), layout="constrained")
    left, right = fig.subplots(1, 2, width_ratios=[1.8, 1.0])
    for name, times in part.times.items():
        style = dict(marker="o", ms=4) if times.size < 20 else {}
        left.plot(times, 1e3 * part.rms_error[name], color=estimator_color(name), lw=1.6,
                  label=name, **style)
    left.plot(part.crlb_times, 1e3 * part.crlb_rms, "k--", lw=1.4,
              label="Cramer-Rao bound, sqrt(trace / N)")
    left.set(yscale="log", xlabel="t [s]", ylabel="RMS caster position error [mm]",
             title="estimators on the same logs: error over time")
    _plain_log(left)
    left.grid(alpha=0.3, which="both")
    left.legend(fontsize=8)
    names = list(part.final_rms)
    values = [1e3 * part.final_rms[n] for n in names]
    bars = right.bar(range(len(names)), values, color=[estimator_color(n) for n in names])
    right.bar_label(bars, [f"{v:.2f} mm\n{part.seconds[n]:.1f} s" for v, n in zip(values, names,
                                                                              strict=True)],
                    fontsize=8)
    right.axhline(1e3 * part.crlb_rms[-1], color="k", ls="--", lw=1.2,
                  label=f"bound {1e3 * part.crlb_rms[-1]:.2f} mm")
    right.set(yscale="log", ylim=(0.5e3 * part.crlb_rms[-1], 3e3 * max(part.final_rms.values())),
              ylabel="final RMS error [mm]",
              title="at the end (label: error, seconds per log)")
    right.set_xticks(range(len(names)), names)
    _plain_log(right)
    right.legend(fontsize=8, loc="upper right")
    return fig


def _zoom(ax: Axes, part: Experiment, i: int, names: list[str], close: bool) -> None:
    """Caster ``i`` in millimetres from its true position: the truth, the estimates of ``names``
    with their ellipses, and (unless ``close``) the nominal position. A close view frames the
    ellipses too; a wide one frames the points and names the ellipses too big for it."""
    rec = part.recording
    true = rec.true_positions[i]
    points, too_big = [np.zeros(2)], []
    if not close:
        points.append(1e3 * (rec.nominal[i] - true))
        ax.plot(*points[-1], "o", mfc="none", color=NOMINAL_COLOR, ms=9)
    reach = []
    for m in names:
        centre = 1e3 * (part.results[m].positions[i] - true)
        cov = 1e6 * part.covariances[m][2 * i:2 * i + 2, 2 * i:2 * i + 2]  # [mm^2]
        _ellipse(ax, centre, cov, estimator_color(m))
        ax.plot(*centre, "x", color=estimator_color(m), ms=8, mew=1.5)
        points.append(centre)
        reach.append((m, np.abs(centre) + ELLIPSE_SIGMAS * np.sqrt(np.diag(cov))))
    ax.plot(0, 0, "o", color=TRUE_COLOR, ms=4)
    extent = np.abs(np.array(points)).max()
    if close:
        extent = max(extent, max(r.max() for _, r in reach))
    half = 1.3 * max(extent, 0.5)
    for m, r in reach:
        if r.max() > half:
            std = 1e3 * part.results[m].position_std[i]
            too_big.append(f"{m}: std {std[0]:.0f} x {std[1]:.0f} mm")
    if too_big:
        ax.text(0.03, 0.03, "off frame:\n" + "\n".join(too_big), transform=ax.transAxes,
                fontsize=7, va="bottom", color="0.25")
    ax.set(xlim=(-half, half), ylim=(-half, half), aspect="equal")
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=7)


def _draw_deltas(ax: Axes, part: PaperSimulation, j: int) -> None:
    """``delta`` (coordinate ``j``) over time: the paper's shared one with a band, the default
    estimator's per caster."""
    for name, result in part.results.items():
        hist = result.history
        delta = hist.positions[:, :, j] / part.nominal[:, j]
        std = hist.std[:, :, j] / np.abs(part.nominal[:, j])
        color = estimator_color(name)
        if name == "paper":  # one shared pair: every caster's ratio is the same
            ax.fill_between(hist.t, delta[:, 0] - std[:, 0], delta[:, 0] + std[:, 0],
                            color=color, alpha=0.25, lw=0)
            ax.plot(hist.t, delta[:, 0], color=color, lw=1.8, label="paper filter (shared), +-std")
            continue
        for i in range(delta.shape[1]):
            ax.plot(hist.t, delta[:, i], color=color, lw=1.2,
                    ls=CASTER_STYLES[i % len(CASTER_STYLES)], label=f"{name}, caster {i}")


def _draw_snapshots(ax: Axes, poses: FloatArray, outline: FloatArray, casters: FloatArray) -> None:
    """The outline and the true casters at :data:`SNAPSHOTS` poses along the path."""
    closed = np.vstack([outline, outline[:1]])
    for n, k in enumerate(np.linspace(0, poses.shape[0] - 1, SNAPSHOTS).astype(int)):
        turn = rotation(poses[k, 2])
        shape = closed @ turn.T + poses[k, :2]
        wheels = casters @ turn.T + poses[k, :2]
        first = n == 0
        ax.plot(shape[:, 0], shape[:, 1], color="0.6", lw=0.8,
                label="object (drawn: the casters' box + 0.1 m)" if first else None)
        ax.plot(wheels[:, 0], wheels[:, 1], "s", mfc="none", color="tab:brown", ms=4,
                label="casters (true positions)" if first else None)


def _ellipse(ax: Axes, centre: FloatArray, cov: FloatArray, color: str) -> None:
    """The :data:`ELLIPSE_SIGMAS` ellipse of a 2 x 2 covariance."""
    eig, vec = np.linalg.eigh(cov)
    angle = float(np.degrees(np.arctan2(vec[1, 1], vec[0, 1])))
    width, height = 2 * ELLIPSE_SIGMAS * np.sqrt(np.maximum(eig[::-1], 0.0))
    ax.add_patch(Ellipse(tuple(centre), width, height, angle=angle, fill=False, color=color,
                         lw=1.2))


def _plain_log(ax: Axes) -> None:
    """Label a log y-axis with plain numbers (0.5, 2, 10) instead of powers of ten."""
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
    ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}"))


def _box(low: FloatArray, high: FloatArray) -> FloatArray:
    return np.array([[low[0], low[1]], [high[0], low[1]], [high[0], high[1]], [low[0], high[1]]])


def _rms(values: FloatArray) -> float:
    return float(np.sqrt(np.mean(np.square(values))))
