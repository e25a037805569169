"""Test-wide settings (headless rendering and plotting, one BLAS/torch thread per test process),
the ``slow`` tests' switch and the smallest training setup."""

import os
from collections.abc import Callable
from pathlib import Path

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
# Each pytest-xdist worker fills a core: a second thread per process only contends (torch's
# orthogonal weight init alone then takes a hundred times longer). Set before numpy and torch load.
for _threads in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_threads, "1")

SLOW_REASON = "an end-to-end run (slow): --run-slow or CI=true runs it"


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--run-slow", action="store_true",
                     help="also run the tests marked slow (end-to-end runs; CI=true does too)")


def run_slow(config: pytest.Config) -> bool:
    """Whether the ``slow`` tests run: asked for (``--run-slow``), on CI (``CI`` set, as CI
    services do, to anything but 0/false/no), or chosen by a ``-m`` marker expression."""
    ci = os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")
    return config.getoption("--run-slow") or ci or bool(config.getoption("markexpr"))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if run_slow(config):
        return
    skip = pytest.mark.skip(reason=SLOW_REASON)
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


# 128-step rollouts: 256 timesteps are 2 PPO updates (n_envs=1) or 1 (n_envs=2), each followed
# by a held-out evaluation and a checkpoint
TINY_HYPERPARAMETERS = """
default:
  n_steps: 128
  batch_size: 64
  n_epochs: 2
  eval_freq: 256
  n_eval_episodes: {episodes}
  checkpoint_freq: 256
"""


@pytest.fixture(scope="session")
def tiny_hyperparameters() -> Callable[..., Path]:
    """``write(folder, episodes=1) -> path``: a hyperparameter file for a PPO run that trains,
    evaluates on ``episodes`` held-out episodes and checkpoints every 256 timesteps."""

    def write(folder: Path, episodes: int = 1) -> Path:
        path = Path(folder) / "tiny.yaml"
        path.write_text(TINY_HYPERPARAMETERS.format(episodes=episodes))
        return path

    return write
