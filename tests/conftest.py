"""Test-wide settings (headless rendering and plotting, one BLAS/torch thread per test process)
and the smallest training setup."""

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
