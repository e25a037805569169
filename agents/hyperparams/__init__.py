"""Hyperparameter files of :mod:`agents.training`: YAML keyed by env id, read without ``eval``.

A file (as in rl-baselines3-zoo) holds a ``default`` block and blocks keyed by env id; a block may
hold per-action-mode overrides under ``action_mode``. The resolved block is, key by key, the
first of: ``ENV_ID.action_mode.MODE``, ``ENV_ID``, ``default.action_mode.MODE``, ``default``,
:data:`RUN_DEFAULTS`::

    default:
      policy: MlpPolicy
      learning_rate: {linear: 3e-4}   # or a number
      policy_kwargs: {net_arch: {pi: [128, 128], vf: [128, 128]}, activation_fn: tanh}
    ActiveCaster-v0:
      n_timesteps: 1000000
      action_mode:
        twist: {n_timesteps: 500000}

Keys: those of the algorithm's constructor (``n_steps``, ``batch_size``, ``gamma``, ...; lists
become tuples, e.g. ``train_freq: [1, step]``) and the run keys :data:`RUN_DEFAULTS` and
:data:`BUDGET_KEYS` (``residual: s`` with ``s > 0`` trains a correction of scale ``s`` on top
of the resolved-rate controller, :mod:`agents.residual`). Values are plain YAML: schedules
(``learning_rate``, ``clip_range``,
``clip_range_vf``) a number or ``{linear: start}`` (from ``start`` down to 0 at the end of
training); ``policy_kwargs.activation_fn`` a name from :data:`ACTIVATIONS`; ``net_arch`` a list
of layer sizes or a mapping of them. ``3e-4`` reads as a number (YAML 1.2), not as a string.
"""

from __future__ import annotations

import difflib
import inspect
import os
import re
from collections.abc import Mapping
from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

import torch
import yaml
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.utils import LinearSchedule

from agents.residual import check_residual_scale
from caster_env.config import ACTION_MODES

ALGORITHMS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC}
ACTIVATIONS: dict[str, type[torch.nn.Module]] = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}
SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf")
RUN_DEFAULTS: dict[str, Any] = {
    "policy": "MlpPolicy",
    "normalize": True,  # VecNormalize: True, False or its keywords (NORMALIZE_KEYS)
    "eval_freq": 50_000,  # [timesteps] between evaluations on held-out episodes
    "n_eval_episodes": 20,
    "checkpoint_freq": 50_000,  # [timesteps] between checkpoints
    "residual": 0.0,  # > 0: the policy corrects the resolved-rate controller (agents.residual)
}
"""Keys of the run rather than of the algorithm, with their defaults."""
BUDGET_KEYS = ("n_timesteps", "n_envs")
"""Defaults of ``--timesteps`` and ``--n-envs`` (kept at the top of ``config.yml``)."""
_COUNT_KEYS = ("eval_freq", "n_eval_episodes", "checkpoint_freq", *BUDGET_KEYS)
NORMALIZE_KEYS = ("norm_obs", "norm_reward", "clip_obs", "clip_reward")
# constructor arguments the run sets itself, or that take Python objects
_NOT_FROM_FILE = {"self", "policy", "env", "seed", "device", "verbose", "tensorboard_log",
                  "_init_setup_model", "action_noise", "rollout_buffer_class",
                  "replay_buffer_class"}
_FLOAT_1_2 = re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9][0-9_]*)[eE][-+]?[0-9]+$")


class YamlLoader(yaml.SafeLoader):
    """PyYAML's safe loader, reading ``3e-4`` and ``1e6`` as numbers as YAML 1.2 does."""


YamlLoader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_1_2, list("-+0123456789."))


def default_hyperparameters(algo: str) -> Traversable:
    """The packaged hyperparameter file of ``algo``: ``agents/hyperparams/ALGO.yaml``."""
    check_algo(algo)
    return files(__name__) / f"{algo}.yaml"


def check_algo(algo: str) -> None:
    """Raise ``ValueError`` unless ``algo`` is one of :data:`ALGORITHMS`."""
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algo {algo!r}; known: {', '.join(ALGORITHMS)}")


def read_hyperparams(source: str | os.PathLike[str] | Traversable, algo: str, action_mode: str,
                     env_id: str = "ActiveCaster-v0") -> dict[str, Any]:
    """The resolved, checked block of a hyperparameter file for ``env_id`` in ``action_mode``.

    Raises:
        ValueError: naming the file and the key: unreadable, not YAML, no block for the env, an
            unknown key, a bad value.
    """
    check_algo(algo)
    path = Path(source) if isinstance(source, (str, os.PathLike)) else source
    try:
        doc = yaml.load(path.read_text(), Loader=YamlLoader)
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{source}: cannot read ({getattr(exc, 'strerror', None) or exc})") \
            from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ValueError(f"{source}: not valid YAML ({problem}{where})") from None
    doc = _mapping(doc, f"{source}")
    if env_id not in doc and "default" not in doc:
        raise ValueError(f"{source}: no {env_id} or default block")
    resolved = dict(RUN_DEFAULTS)
    for name in ("default", env_id):
        block = _mapping(doc.get(name) or {}, f"{source}: {name}")
        modes = _mapping(block.get("action_mode") or {}, f"{source}: {name}.action_mode")
        for mode in modes:
            if mode not in ACTION_MODES:
                raise ValueError(f"{source}: {name}.action_mode: unknown mode {mode!r}; "
                                 f"known: {', '.join(ACTION_MODES)}")
        resolved.update({k: v for k, v in block.items() if k != "action_mode"})
        resolved.update(_mapping(modes.get(action_mode) or {},
                                 f"{source}: {name}.action_mode.{action_mode}"))
    for key in set(_COUNT_KEYS) & set(resolved):
        resolved[key] = _value(resolved[key], 1)
    algorithm_kwargs(algo, resolved, str(source))
    return resolved


def algorithm_kwargs(algo: str, hyper: Mapping[str, Any], source: str) -> dict[str, Any]:
    """The constructor keywords of ``algo`` (``policy`` included) from a resolved block.

    Raises:
        ValueError: an unknown key or a bad value, naming ``source`` and the key.
    """
    check_algo(algo)
    cls = ALGORITHMS[algo]
    params = {name: p.default for name, p in inspect.signature(cls.__init__).parameters.items()
              if name not in _NOT_FROM_FILE}
    kwargs: dict[str, Any] = {}
    for key, value in hyper.items():
        where = f"{source}: {key}"
        if key in _COUNT_KEYS:
            _count(where, value, 1)
        elif key == "normalize":
            _normalize(where, value)
        elif key == "residual":
            check_residual_scale(value, where)
        elif key == "policy":
            if not isinstance(value, str):
                raise ValueError(f"{where} must be a policy name such as MlpPolicy, "
                                 f"got {value!r}")
            kwargs["policy"] = value
        elif key not in params:
            close = difflib.get_close_matches(str(key), [*params, *RUN_DEFAULTS, *BUDGET_KEYS], 1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"{source}: unknown hyperparameter {key!r} for "
                             f"{cls.__name__}{hint}")
        elif key in SCHEDULE_KEYS:
            kwargs[key] = _schedule(where, value)
        elif key == "policy_kwargs":
            kwargs[key] = _policy_kwargs(where, value)
        else:
            kwargs[key] = _value(value, params[key])
    kwargs.setdefault("policy", RUN_DEFAULTS["policy"])
    return kwargs


def _schedule(where: str, value: Any) -> Any:
    """A number, None, or ``{linear: start}`` -> SB3 ``LinearSchedule(start, 0, 1)``."""
    if value is None or _is_number(value):
        return value
    if isinstance(value, Mapping) and list(value) == ["linear"] and _is_number(value["linear"]):
        return LinearSchedule(float(value["linear"]), 0.0, 1.0)
    raise ValueError(f"{where} must be a number or {{linear: number}}, got {value!r}")


def _policy_kwargs(where: str, value: Any) -> dict[str, Any]:
    kwargs = dict(_mapping(value, where))
    if "activation_fn" in kwargs:
        name = kwargs["activation_fn"]
        if name not in ACTIVATIONS:
            raise ValueError(f"{where}.activation_fn must be one of {', '.join(ACTIVATIONS)}, "
                             f"got {name!r}")
        kwargs["activation_fn"] = ACTIVATIONS[name]
    if "net_arch" in kwargs:
        arch = kwargs["net_arch"]
        layers = arch.values() if isinstance(arch, Mapping) else [arch]
        for sizes in layers:
            if not isinstance(sizes, list) or not all(_is_count(s, 1) for s in sizes):
                raise ValueError(f"{where}.net_arch must be a list of layer sizes or a mapping "
                                 f"of such lists, got {arch!r}")
        kwargs["net_arch"] = dict(arch) if isinstance(arch, Mapping) else list(arch)
    return kwargs


def _normalize(where: str, value: Any) -> None:
    if isinstance(value, bool):
        return
    for key in _mapping(value, where):
        if key not in NORMALIZE_KEYS:
            raise ValueError(f"{where}: unknown key {key!r}; known: {', '.join(NORMALIZE_KEYS)}")


def _value(value: Any, default: Any) -> Any:
    """YAML lists -> tuples; ``1e6`` -> ``1000000`` where the algorithm's default is an int."""
    if isinstance(value, list):
        return tuple(value)
    if (isinstance(default, int) and not isinstance(default, bool) and isinstance(value, float)
            and value.is_integer()):
        return int(value)
    return value


def _count(where: str, value: Any, low: int) -> None:
    if not _is_count(value, low):
        raise ValueError(f"{where} must be an integer >= {low}, got {value!r}")


def _is_count(value: Any, low: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= low


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _mapping(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ValueError(f"{where} must be a mapping, got {type(value).__name__}")
    return value
