"""``active-caster bench env``: ActiveCaster-v0 steps/s for N = 1, 4, 8 next to LunarLander-v3.

Both envs are made with ``gym.make`` (so both carry Gymnasium's default wrappers), stepped with
seeded random actions, no rendering, reset when an episode ends (reset time included), in the
same process. Steps/s are wall-clock; the CPU time of the stepping thread is shown beside it, as
on a machine shared with other work the wall clock also counts their load. LunarLander-v3 needs
Box2D (``pip install swig box2d``), which is not a dependency of this project: without it the
comparison is skipped with a message.

``--profile N`` adds where the time of one env step goes (physics, sensors, estimator,
observation, info, reward, action), measured with timers around those functions.
"""

from __future__ import annotations

import contextlib
import inspect
import os
import shlex
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass

import gymnasium as gym

import caster_env
from caster_env import env as env_module
from caster_env import physics, sensors
from estimation.factory import DEFAULT_ESTIMATOR

DEFAULT_CASTERS = (1, 4, 8)
DEFAULT_STEPS = 5000
REFERENCE_ENV = "LunarLander-v3"

@dataclass(frozen=True)
class Throughput:
    """One measured env."""

    label: str
    steps: int
    seconds: float  # wall time of the loop [s]
    cpu_seconds: float  # the loop's thread CPU time [s]: what other processes' load leaves out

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


def figures(
    steps: int = DEFAULT_STEPS, casters: tuple[int, ...] = DEFAULT_CASTERS,
    estimator: str = DEFAULT_ESTIMATOR, seed: int = 0,
) -> tuple[list[Throughput], Throughput | None]:
    """The benchmark's numbers: ActiveCaster-v0 for each N and the reference (None: no Box2D)."""
    rows = []
    for n in casters:
        result = measure(caster_env.ENV_ID, steps, seed,
                         config={"n_casters": n, "estimator": estimator})
        rows.append(Throughput(f"ActiveCaster-v0 N={n}", result.steps, result.seconds,
                               result.cpu_seconds))
    try:
        reference = measure(REFERENCE_ENV, steps, seed, continuous=True)
    except gym.error.DependencyNotInstalled:
        reference = None
    return rows, reference


def breakdown(
    n_casters: int, steps: int, estimator: str = DEFAULT_ESTIMATOR, seed: int = 0
) -> dict[str, float]:
    """Where an env step's time goes: microseconds per step in each component.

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
    world_reads = ["pose", "joint_angle_floats", "slip", "internal_force"]  # what the env reads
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


def run_env_bench(steps: int = DEFAULT_STEPS, casters: Sequence[int] = DEFAULT_CASTERS,
                  estimator: str = DEFAULT_ESTIMATOR, seed: int = 0,
                  profile: int | None = None) -> dict:
    """Measure the throughputs (and the breakdown of one env with ``profile`` casters); a
    JSON-ready summary with the load average of the machine at the end and the command."""
    if steps < 1 or any(n < 1 or n > physics.MAX_CASTERS for n in casters):
        raise ValueError(f"--steps must be >= 1 and every --casters value in "
                         f"1..{physics.MAX_CASTERS}")
    rows, reference = figures(steps, tuple(casters), estimator, seed)
    summary = {
        "envs": [{**asdict(row), "steps_per_second": row.steps_per_second,
                  "cpu_steps_per_second": row.cpu_steps_per_second} for row in rows],
        "reference": None if reference is None else {
            **asdict(reference), "steps_per_second": reference.steps_per_second,
            "cpu_steps_per_second": reference.cpu_steps_per_second},
        "load_average": list(os.getloadavg()), "cores": os.cpu_count(),
        "breakdown": None if profile is None else breakdown(profile, steps, estimator, seed),
        "profile": profile,
    }
    command = ["active-caster", "bench", "env", "--steps", str(steps), "--casters",
               *map(str, casters), "--estimator", estimator, "--seed", str(seed)]
    if profile is not None:
        command += ["--profile", str(profile)]
    summary["command"] = shlex.join(command)
    summary["checks"] = []  # speed is reported, its targets are judged on an idle machine
    return summary


def format_report(summary: dict) -> str:
    """The throughput table, the ratio to the reference, the breakdown and the command."""
    rows = [Throughput(**{k: row[k] for k in ("label", "steps", "seconds", "cpu_seconds")})
            for row in summary["envs"]]
    ref = summary["reference"]
    reference = None if ref is None else Throughput(
        **{k: ref[k] for k in ("label", "steps", "seconds", "cpu_seconds")})
    lines = [f"{'env':<28} {'steps/s':>10} {'us/step':>9} {'cpu us/step':>12}"]
    for row in [*rows, *([reference] if reference else [])]:
        lines.append(f"{row.label:<28} {row.steps_per_second:>10.0f} "
                     f"{1e6 / row.steps_per_second:>9.1f} {1e6 / row.cpu_steps_per_second:>12.1f}")
    if reference is None:
        lines.append(f"{REFERENCE_ENV} skipped: Box2D is not installed (pip install swig box2d)")
    else:
        for row in rows:
            ratio = row.steps_per_second / reference.steps_per_second
            cpu = row.cpu_steps_per_second / reference.cpu_steps_per_second
            lines.append(f"ratio {row.label} / {REFERENCE_ENV}: {ratio:.2f} (cpu time: {cpu:.2f})")
    load = ", ".join(f"{v:.2f}" for v in summary["load_average"])
    lines.append(f"load average (1, 5, 15 min) at the end: {load} on {summary['cores']} cores")
    if summary["breakdown"] is not None:
        parts = dict(summary["breakdown"])
        total = parts.pop("total")
        lines.append(f"\nwhere the time goes, N={summary['profile']}, timers on: "
                     f"{total:.1f} us/step")
        for label, us in parts.items():
            lines.append(f"  {label:<40} {us:>8.1f} us  {100 * us / total:>5.1f} %")
        rest = sum(us for label, us in parts.items() if not label.startswith("estimator"))
        lines.append(f"  {'all but the estimator (world + env loop)':<40} {rest:>8.1f} us")
    lines.append(f"\ncommand: {summary['command']}")
    return "\n".join(lines)
