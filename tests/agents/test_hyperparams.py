"""Hyperparameter files: the packaged ones build their algorithm, blocks resolve in the documented
order, values are plain YAML (no string is evaluated), and a bad file is one line naming it."""

from importlib.resources import files
from pathlib import Path

import gymnasium as gym
import pytest
import torch
import yaml
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import DummyVecEnv

import caster_env
from agents.hyperparams import (
    ALGORITHMS,
    RUN_DEFAULTS,
    algorithm_kwargs,
    read_hyperparams,
)


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "hyper.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("algo,name", [("ppo", "ppo"), ("sac", "sac"), ("ppo", "ppo_residual")])
@pytest.mark.parametrize("mode", ["twist", "wheels"])
def test_packaged_files_build_their_algorithm(algo: str, name: str, mode: str) -> None:
    source = files("agents.hyperparams") / f"{name}.yaml"
    hyper = read_hyperparams(source, algo, mode)
    doc = yaml.safe_load(source.read_text())
    for key, value in (doc[caster_env.ENV_ID].get("action_mode", {}).get(mode) or {}).items():
        assert hyper[key] == value  # the mode's override wins
    kwargs = algorithm_kwargs(algo, hyper, str(source))
    policy = kwargs.pop("policy")
    if "buffer_size" in kwargs:
        kwargs["buffer_size"] = 1000  # keep the test's memory small
    env = DummyVecEnv([lambda: gym.make(caster_env.ENV_ID, config={"action_mode": mode})])
    model = ALGORITHMS[algo](policy, env, device="cpu", **kwargs)
    assert model.action_space.shape == ((3,) if mode == "twist" else (8,))
    env.close()


def test_blocks_resolve_from_the_most_specific(tmp_path: Path) -> None:
    path = write(tmp_path, """
default:
  gamma: 0.9
  n_steps: 64
  batch_size: 32
  action_mode: {twist: {n_steps: 128, batch_size: 16}}
ActiveCaster-v0:
  batch_size: 48
  action_mode: {twist: {gamma: 0.95}}
other-env-v0:
  gamma: 0.1
""")
    twist = read_hyperparams(path, "ppo", "twist")
    assert (twist["gamma"], twist["n_steps"], twist["batch_size"]) == (0.95, 128, 48)
    wheels = read_hyperparams(path, "ppo", "wheels")
    assert (wheels["gamma"], wheels["n_steps"], wheels["batch_size"]) == (0.9, 64, 48)
    for key, value in RUN_DEFAULTS.items():  # the run keys get their defaults
        assert twist[key] == value


def test_values_are_plain_yaml(tmp_path: Path) -> None:
    path = write(tmp_path, """
default:
  learning_rate: {linear: 3e-4}
  buffer_size: 1e5
  train_freq: [4, step]
  n_timesteps: 2e5
  policy_kwargs: {net_arch: {pi: [64], qf: [64, 64]}, activation_fn: relu}
""")
    hyper = read_hyperparams(path, "sac", "wheels")
    assert hyper["n_timesteps"] == 200_000 and isinstance(hyper["n_timesteps"], int)
    kwargs = algorithm_kwargs("sac", hyper, str(path))
    schedule = kwargs["learning_rate"]
    assert isinstance(schedule, LinearSchedule)  # picklable, so the saved model keeps it
    # SB3 calls it with the remaining progress: 1 at the start, 0 at the end
    assert schedule(1.0) == pytest.approx(3e-4) and schedule(0.5) == pytest.approx(1.5e-4)
    assert schedule(0.0) == 0.0
    assert kwargs["buffer_size"] == 100_000 and isinstance(kwargs["buffer_size"], int)
    assert kwargs["train_freq"] == (4, "step")
    assert kwargs["policy_kwargs"] == {"net_arch": {"pi": [64], "qf": [64, 64]},
                                       "activation_fn": torch.nn.ReLU}
    assert kwargs["policy"] == "MlpPolicy"


BAD_FILES = [
    ("default: {n_stepz: 64}",
     r"unknown hyperparameter 'n_stepz' for PPO \(did you mean 'n_steps'"),
    ("default: {policy_kwargs: {activation_fn: torch.nn.Tanh}}",
     "policy_kwargs.activation_fn must be one of tanh, relu, got 'torch.nn.Tanh'"),
    ("default: {policy_kwargs: {activation_fn: \"__import__('os')\"}}",
     "activation_fn must be one of tanh, relu"),
    ("default: {learning_rate: {cosine: 1e-3}}", r"learning_rate must be a number or \{linear"),
    ("default: {learning_rate: '1e-3 * 2'}", r"learning_rate must be a number or \{linear"),
    ("default: {policy_kwargs: {net_arch: [64, big]}}", "net_arch must be a list of layer sizes"),
    ("default: {normalize: {norm_obz: true}}", "normalize: unknown key 'norm_obz'"),
    ("default: {eval_freq: 0}", "eval_freq must be an integer >= 1, got 0"),
    ("ActiveCaster-v0: {action_mode: {legs: {gamma: 0.9}}}",
     "ActiveCaster-v0.action_mode: unknown mode 'legs'"),
    ("other-env-v0: {gamma: 0.9}", "no ActiveCaster-v0 or default block"),
    ("- gamma\n- 0.9\n", "must be a mapping, got list"),
    ("default:\n  gamma: 0.9\n gamma: [", r"not valid YAML \(.* at line 3\)"),
]


@pytest.mark.parametrize(("text", "message"), BAD_FILES)
def test_a_bad_file_is_one_line_naming_it(tmp_path: Path, text: str, message: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ValueError, match=message) as err:
        read_hyperparams(path, "ppo", "wheels")
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)


def test_missing_file_and_unknown_algo(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="missing.yaml: cannot read"):
        read_hyperparams(tmp_path / "missing.yaml", "ppo", "wheels")
    with pytest.raises(ValueError, match="unknown algo 'dqn'; known: ppo, sac"):
        read_hyperparams(write(tmp_path, "default: {}"), "dqn", "wheels")
