"""``active-caster train`` as a user runs it: a tiny PPO run in a subprocess killed after its
first checkpoint and resumed in another, its folder whole, the trained model loaded and driving
the env, and one line with exit status 2 (no traceback, no run folder) for every bad input."""

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

import caster_env
from agents.evaluation import run_episode
from agents.registry import load_policy
from agents.run_folder import latest_checkpoint
from caster_env.config import EnvConfig
from train.cli import main

ROOT = Path(__file__).resolve().parents[2]
def command(*args: str) -> list[str]:
    return [sys.executable, "-m", "train.cli", "train", *args]


def run(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy"}
    return subprocess.run(command(*args), cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=120)


def timesteps_of(folder: Path) -> list[int]:
    with (folder / "eval.csv").open(newline="") as file:
        return [int(row["timesteps"]) for row in csv.DictReader(file)]


@pytest.fixture(scope="module")
def killed_run(tmp_path_factory: pytest.TempPathFactory, tiny_hyperparameters):
    """``train --algo ppo`` in twist mode in a subprocess, killed (SIGKILL) once its first
    checkpoint is written, then resumed in another for 256 more timesteps: ``(folder, timesteps
    of the last checkpoint before the kill, eval.csv timesteps that were kept)``."""
    folder = tmp_path_factory.mktemp("cli")
    out = folder / "run"
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy"}
    process = subprocess.Popen(
        command("--algo", "ppo", "--timesteps", "100000", "--seed", "4", "--env-config",
                "action_mode=twist", "--config", str(tiny_hyperparameters(folder)), "--out",
                str(out)),
        cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 90
    while latest_checkpoint(out) is None and process.poll() is None:
        assert time.monotonic() < deadline, "no checkpoint within 90 s"
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert not (out / "model.zip").exists()  # killed long before the end
    done, _ = latest_checkpoint(out)
    kept = [t for t in timesteps_of(out) if t <= done]
    resumed = run("--resume", str(out), "--timesteps", str(done + 256))
    assert resumed.returncode == 0, resumed.stderr
    assert "Traceback" not in resumed.stderr
    return out, done, kept


@pytest.mark.slow  # the fixture runs training in subprocesses
def test_a_killed_run_resumes_from_its_last_checkpoint(killed_run) -> None:
    out, done, kept = killed_run
    steps = timesteps_of(out)
    assert steps[:len(kept)] == kept and steps == sorted(set(steps))  # continued, no repeats
    assert steps[-1] == latest_checkpoint(out)[0] >= done + 256
    assert steps == list(range(256, done + 257, 256))  # every eval_freq, before and after
    config = yaml.safe_load((out / "config.yml").read_text())
    assert (config["algo"], config["timesteps"], config["n_envs"], config["seed"]) == \
        ("ppo", done + 256, 1, 4)
    assert config["env_config"]["action_mode"] == "twist"
    lines = (out / "command.txt").read_text().splitlines()
    assert len(lines) == 2 and "train --algo ppo --timesteps 100000 --seed 4" in lines[0]
    assert "--resume" in lines[1]


@pytest.mark.slow
def test_the_run_folder_is_whole_and_its_model_drives_the_env(killed_run) -> None:
    out, _, _ = killed_run
    assert {"config.yml", "command.txt", "model.zip", "vecnormalize.pkl", "eval.csv",
            "checkpoints", "logs", "learning_curve.png"} <= {p.name for p in out.iterdir()}
    assert (out / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    env_config = EnvConfig(action_mode="twist")
    agent = load_policy(out / "model.zip", env_config)
    assert agent.normalizer is not None  # vecnormalize.pkl was found beside the model
    env = gym.make(caster_env.ENV_ID, config=env_config)
    obs, _ = env.reset(seed=0)
    action, _ = agent.predict(obs)
    assert action.shape == (3,) and np.all(np.abs(action) <= 1.0)
    assert run_episode(agent, env, seed=0).steps >= 1


@pytest.mark.slow
def test_the_model_evaluates_from_the_command_line(killed_run,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    out, _, _ = killed_run
    status = main(["evaluate", "--agent", str(out / "model.zip"), "--episodes", "1",
                   "--json", "--env-config", "action_mode=twist"])
    assert status == 0 and '"success_rate"' in capsys.readouterr().out


def bad_inputs(tmp_path: Path, good: str) -> list[list[str]]:
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("default:\n  n_steps: 64\n n_epochs: [\n")
    not_run = tmp_path / "not-a-run"
    not_run.mkdir()
    (not_run / "notes.txt").write_text("x")
    out = ["--out", str(tmp_path / "new")]
    return [
        ["--algo", "dqn", *out],
        ["--algo", "ppo", "--config", str(bad_yaml), *out],
        ["--algo", "ppo", "--config", good, "--env-config", "action_mod=twist", *out],
        ["--algo", "ppo", "--config", good, "--env-config", "action_mode=legs", *out],
        ["--algo", "ppo", "--config", good, "--timesteps", "0", *out],
        ["--algo", "ppo", "--config", good, "--residual", "-0.5", *out],
        ["--algo", "ppo", "--config", good, "--residual", "nan", *out],
        ["--resume", str(not_run)],
        ["--algo", "ppo", "--config", good, "--out", str(not_run)],
    ]


def test_bad_input_is_one_line_and_leaves_no_folder(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str],
                                                    tiny_hyperparameters) -> None:
    for args in bad_inputs(tmp_path, str(tiny_hyperparameters(tmp_path))):
        before = sorted(tmp_path.rglob("*"))
        status = main(["train", *args])
        out, err = capsys.readouterr()
        assert status == 2, args
        assert err.startswith("active-caster train: error: ") and err.count("\n") == 1, err
        assert out == "" and sorted(tmp_path.rglob("*")) == before, args


@pytest.mark.slow
def test_a_resume_with_a_conflicting_option_is_refused(killed_run,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    out, _, _ = killed_run
    before = (out / "config.yml").read_text(), (out / "command.txt").read_text()
    status = main(["train", "--resume", str(out), "--timesteps", "4096", "--seed", "5"])
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1
    assert "--seed 5 (the run's is 4) conflicts with the run's config" in err
    assert ((out / "config.yml").read_text(), (out / "command.txt").read_text()) == before
