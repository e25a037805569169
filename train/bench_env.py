"""``active-caster bench env``: ActiveCaster-v0 steps/s for N = 1, 4, 8 next to LunarLander-v3.

Both envs are made with ``gym.make`` (so both carry Gymnasium's default wrappers), stepped with
seeded random actions, no rendering, reset when an episode ends (reset time included), in the
same process. LunarLander-v3 needs Box2D (``pip install swig box2d``), which is not a dependency
of this project: without it the comparison is skipped with a message.

``--profile`` adds a cProfile breakdown of one N: time per step in the physics, the sensors, the
estimator, the observation and the info dict.
"""

from __future__ import annotations

import argparse
import cProfile
import inspect
import pstats
import shlex
import sys
import time
from dataclasses import dataclass

import gymnasium as gym

DEFAULT_CASTERS = (1, 4, 8)
REFERENCE_ENV = "LunarLander-v3"

# profile component -> (file, function) pairs whose cumulative times add up to it; "{estimator}"
# is the file of the estimator class in use
_COMPONENTS: dict[str, tuple[tuple[str, str], ...]] = {
    "physics (CasterWorld.step)": (("caster_env/physics.py", "step"),),
    "sensors (encoders, pose)": (("caster_env/sensors.py", "read"),
                                 ("caster_env/sensors.py", "sample")),
    "estimator predict": (("{estimator}", "predict"),),
    "estimator update": (("{estimator}", "update"),),
    "observation": (("caster_env/env.py", "_observation"),),
    "info dict": (("caster_env/env.py", "_info"),),
    "reward": (("caster_env/rewards.py", "reward_terms"),
               ("caster_env/rewards.py", "total_reward")),
    "action -> wheel commands": (("caster_env/env.py", "_set_action"),
                                 ("caster_env/env.py", "_wheel_commands")),
}


@dataclass(frozen=True)
class Throughput:
    """One measured env."""

    label: str
    steps: int
    seconds: float  # wall time of the loop [s]

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.seconds


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the benchmark's options."""
    parser.add_argument("--steps", type=int, default=5000, help="env steps per measurement")
    parser.add_argument("--casters", type=int, nargs="+", default=list(DEFAULT_CASTERS),
                        help="numbers of casters to measure (default: 1 4 8)")
    parser.add_argument("--estimator", default="coupled", help="estimator inside the env")
    parser.add_argument("--seed", type=int, default=0, help="seed of resets and actions")
    parser.add_argument("--profile", type=int, metavar="N", default=None,
                        help="also profile the env with N casters and print where the time goes")


def measure(env_id: str, steps: int, seed: int = 0, **make_kwargs: object) -> Throughput:
    """Steps per second of ``gym.make(env_id, **make_kwargs)`` under seeded random actions."""
    env = gym.make(env_id, **make_kwargs)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    env.reset(seed=seed)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    seconds = time.perf_counter() - start
    env.close()
    return Throughput(env_id, steps, seconds)


def figures(
    steps: int = 5000, casters: tuple[int, ...] = DEFAULT_CASTERS, estimator: str = "coupled",
    seed: int = 0,
) -> tuple[list[Throughput], Throughput | None]:
    """The benchmark's numbers: ActiveCaster-v0 for each N and the reference (None: no Box2D)."""
    import caster_env  # noqa: F401  (registers the env)

    rows = []
    for n in casters:
        result = measure("ActiveCaster-v0", steps, seed,
                         config={"n_casters": n, "estimator": estimator})
        rows.append(Throughput(f"ActiveCaster-v0 N={n}", result.steps, result.seconds))
    try:
        reference = measure(REFERENCE_ENV, steps, seed, continuous=True)
    except gym.error.DependencyNotInstalled:
        reference = None
    return rows, reference


def breakdown(
    n_casters: int, steps: int, estimator: str = "coupled", seed: int = 0
) -> dict[str, float]:
    """cProfile of the env loop: microseconds per env step in each component (and ``total``).

    Profiling slows small Python functions more than large C calls, so the shares are indicative;
    ``total`` is the profiled loop's time per step.
    """
    import caster_env  # noqa: F401

    env = gym.make("ActiveCaster-v0", config={"n_casters": n_casters, "estimator": estimator})
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    env.reset(seed=seed)
    profiler = cProfile.Profile()
    start = time.perf_counter()
    profiler.enable()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    profiler.disable()
    total = time.perf_counter() - start
    estimator_file = inspect.getfile(type(env.unwrapped._estimator)).replace("\\", "/")
    env.close()
    cumulative: dict[tuple[str, str], float] = {}
    for (path, _, name), entry in pstats.Stats(profiler).stats.items():  # type: ignore[attr-defined]
        key = (path.replace("\\", "/"), name)
        cumulative[key] = cumulative.get(key, 0.0) + entry[3]
    out = {"total": 1e6 * total / steps}
    for label, pairs in _COMPONENTS.items():
        wanted = [(estimator_file if f == "{estimator}" else f, func) for f, func in pairs]
        seconds = sum(t for (path, name), t in cumulative.items()
                      if any(path.endswith(f) and name == func for f, func in wanted))
        out[label] = 1e6 * seconds / steps
    return out


def run(args: argparse.Namespace) -> int:
    """Print the throughput table, the ratio to the reference, and the command."""
    if args.steps < 1 or any(n < 1 or n > 8 for n in args.casters):
        raise ValueError("--steps must be >= 1 and every --casters value in 1..8")
    rows, reference = figures(args.steps, tuple(args.casters), args.estimator, args.seed)
    print(f"{'env':<28} {'steps/s':>10} {'us/step':>9}")
    for row in [*rows, *([reference] if reference else [])]:
        print(f"{row.label:<28} {row.steps_per_second:>10.0f} {1e6 / row.steps_per_second:>9.1f}")
    if reference is None:
        print(f"{REFERENCE_ENV} skipped: Box2D is not installed (pip install swig box2d)")
    else:
        for row in rows:
            ratio = row.steps_per_second / reference.steps_per_second
            print(f"ratio {row.label} / {REFERENCE_ENV}: {ratio:.2f}")
    if args.profile is not None:
        parts = breakdown(args.profile, args.steps, args.estimator, args.seed)
        total = parts.pop("total")
        print(f"\nprofile, N={args.profile}, {args.estimator} estimator (cProfile on): "
              f"{total:.1f} us/step")
        for label, us in parts.items():
            print(f"  {label:<28} {us:>8.1f} us  {100 * us / total:>5.1f} %")
    command = ["active-caster", "bench", "env", "--steps", str(args.steps), "--casters",
               *map(str, args.casters), "--estimator", args.estimator, "--seed", str(args.seed)]
    if args.profile is not None:
        command += ["--profile", str(args.profile)]
    print(f"\ncommand: {shlex.join(command)}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run as ``python -m train.bench_env``."""
    parser = argparse.ArgumentParser(prog="python -m train.bench_env", description=__doc__)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
