"""Agent names -> factories, and the env each agent runs in.

Built-in names:

* ``resolved-rate/true``: :class:`~agents.resolved_rate.ResolvedRateAgent` in an env whose
  estimator is ``"oracle"`` (the true positions are in the observation);
* ``resolved-rate/estimated``: the same controller, reading the env's online estimate (the
  estimator is the env config's, the default one unless ``--env-config estimator=...`` names
  another registered online estimator, :func:`online_estimators`);
* ``resolved-rate/nominal``: the same controller in an env with estimator ``"none"`` (the nominal
  positions);
* ``random``: uniformly random actions (:class:`~agents.random_agent.RandomAgent`) with the env's
  online estimate, the harshest driver an estimator meets;
* ``ppo``, ``ppo/residual-wheels``, ``ppo/twist``, ``ppo/wheels``: the policies shipped in
  ``agents/policies/`` (each folder holds the model, its normalisation statistics, the run's
  ``config.yml``, ``command.txt``, ``eval.csv`` and hyperparameter file; see
  :data:`SHIPPED_POLICIES`), registered when their folder is installed;
* a path to a ``.zip`` saved by Stable-Baselines3 (any algorithm), with optional normalisation
  statistics ``vecnormalize.pkl`` beside it (:func:`load_policy`); when the training run's
  ``config.yml`` is beside it too, the policy runs in its action mode and, for a residual run,
  on top of the resolved-rate controller (:mod:`agents.residual`).

Every env parameter other than the estimator is the caller's, so all agents of a comparison run on
the same episodes (the env draws its episode parameters the same way whatever the estimator).
Other modules add names with :func:`register`.
"""

from __future__ import annotations

import pickle
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import partial
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from agents.base import Agent
from agents.observation import ObservationLayout
from agents.random_agent import RandomAgent
from agents.residual import ResidualAgent, check_residual_scale
from agents.resolved_rate import ResolvedRateAgent
from caster_env.config import EnvConfig
from estimation.factory import DEFAULT_ESTIMATOR, estimator_names

VECNORMALIZE_FILE = "vecnormalize.pkl"
MODEL_FILE = "model.zip"
RUN_CONFIG_FILE = "config.yml"


@dataclass(frozen=True)
class AgentSpec:
    """How to build one named agent and the env it runs in.

    Args:
        name: the name users type.
        description: one line for listings.
        build: factory of the agent for the (final) env config.
        estimators: env estimators the agent may run with, the first being its default, or a
            function giving them when asked (for a list that grows as estimators are
            registered); empty means any (and the caller's config decides).
        fixed: env settings the agent needs (a trained policy's ``action_mode``): set when the
            caller gives none, an error when the caller gives another value.
        controller: whether the agent tries to reach the goal (``False`` for a reference
            driver such as ``random``, left out of the controller comparisons).
    """

    name: str
    description: str
    build: Callable[[EnvConfig], Agent]
    estimators: tuple[str, ...] | Callable[[], tuple[str, ...]] = ()
    fixed: Mapping[str, Any] = field(default_factory=dict)
    controller: bool = True

    def allowed_estimators(self) -> tuple[str, ...]:
        """The env estimators this agent may run with, its default first (empty: any)."""
        return self.estimators() if callable(self.estimators) else self.estimators

    def env_config(self, overrides: Mapping[str, Any] | None = None) -> EnvConfig:
        """The env config of this agent: the caller's ``overrides`` plus the agent's estimator
        and fixed settings.

        Raises:
            ValueError: an unknown or invalid key, or an estimator or a fixed setting this agent
                cannot run with.
        """
        settings = dict(overrides or {})
        for key, value in self.fixed.items():
            chosen = settings.setdefault(key, value)
            if chosen != value:
                raise ValueError(f"agent {self.name} runs with {key}={value}, not {chosen!r}")
        allowed = self.allowed_estimators()
        if allowed:
            chosen = settings.setdefault("estimator", allowed[0])
            if chosen not in allowed:
                raise ValueError(f"agent {self.name} runs with estimator "
                                 f"{' or '.join(allowed)}, not {chosen!r}")
        return EnvConfig.from_mapping(settings)


_AGENTS: dict[str, AgentSpec] = {}


def online_estimators() -> tuple[str, ...]:
    """The estimators that learn the positions online, the default first: every registered
    online estimator (:func:`estimation.estimator_names`)."""
    names = estimator_names(online=True)
    return (DEFAULT_ESTIMATOR, *(n for n in names if n != DEFAULT_ESTIMATOR))


def register(spec: AgentSpec) -> None:
    """Make ``spec.name`` known to :func:`resolve` (a name is registered once)."""
    if spec.name in _AGENTS:
        raise ValueError(f"agent {spec.name!r} is already registered")
    _AGENTS[spec.name] = spec


def agent_names(controllers: bool = False) -> tuple[str, ...]:
    """The registered names, in registration order; ``controllers``: only the agents that try
    to reach the goal (:attr:`AgentSpec.controller`)."""
    return tuple(name for name, spec in _AGENTS.items() if spec.controller or not controllers)


def resolve(name: str) -> AgentSpec:
    """The spec of a registered name or of an SB3 ``.zip`` path.

    Raises:
        ValueError: an unknown name or a missing ``.zip`` (one line, listing the known names).
    """
    if name in _AGENTS:
        return _AGENTS[name]
    if name.endswith(".zip"):
        path = Path(name)
        if not path.is_file():
            raise ValueError(f"agent {name}: no such file")
        return AgentSpec(name, f"Stable-Baselines3 policy {path}",
                         lambda config: load_policy(path, config), fixed=policy_settings(path))
    raise ValueError(f"unknown agent {name!r}; known: {', '.join(_AGENTS)} "
                     "or the path of an SB3 .zip")


def make_agent(name: str, env_config: Mapping[str, Any] | None = None) -> tuple[Agent, EnvConfig]:
    """The agent called ``name`` and the config of the env it runs in."""
    spec = resolve(name)
    config = spec.env_config(env_config)
    return spec.build(config), config


class PolicyAgent(Agent):
    """A trained SB3 policy behind the agent interface, with the observation normalisation it was
    trained with.

    Args:
        policy: an SB3 ``BasePolicy``.
        normalizer: the training run's ``VecNormalize`` (statistics only; no env needed), or None.
    """

    def __init__(self, policy: Any, normalizer: Any = None) -> None:
        self.policy = policy
        self.normalizer = normalizer

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """The policy's action for the (normalised) observation."""
        if self.normalizer is not None:
            observation = self.normalizer.normalize_obs(observation)
        action, state = self.policy.predict(observation, state, episode_start, deterministic)
        return np.asarray(action, dtype=np.float32), state


def load_policy(path: str | Path, config: EnvConfig | None = None) -> Agent:
    """Load the policy of a Stable-Baselines3 ``.zip`` (SB3's ``ALGO.load``), with the
    ``vecnormalize.pkl`` beside it.

    When the training run's ``config.yml`` is beside the ``.zip`` it names the algorithm, and
    when it says the run was residual the policy is returned on top of the resolved-rate
    controller of ``config`` (of the run's env when ``config`` is None). Without it, the
    algorithm is the first of SB3's (PPO, A2C, SAC, TD3, DDPG, DQN) that uses the file's
    policy class and loads it.

    Args:
        path: the ``.zip`` written by ``model.save``.
        config: when given, the policy's spaces must fit an env of this config.

    Raises:
        ValueError: the file is not a model of a known algorithm, its spaces do not fit
            ``config``, or the ``config.yml`` beside it is unreadable.
    """
    # Stable-Baselines3 and torch load only when a policy is: the controllers start fast
    from stable_baselines3 import A2C, DDPG, DQN, PPO, SAC, TD3
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
    from stable_baselines3.common.save_util import load_from_zip_file

    path = Path(path)
    try:
        data, _, _ = load_from_zip_file(path, device="cpu", load_data=True)
    except (ValueError, KeyError, OSError, RuntimeError) as exc:
        raise ValueError(f"{path}: not a Stable-Baselines3 model ({exc})") from None
    if not data or "policy_class" not in data:
        raise ValueError(f"{path}: not a Stable-Baselines3 model (no policy in it)")
    env_config, residual, algo = _run_record(path)
    known = {cls.__name__.lower(): cls for cls in (PPO, A2C, SAC, TD3, DDPG, DQN)}
    candidates = [known[algo]] if algo in known else [
        cls for cls in known.values() if data["policy_class"] in cls.policy_aliases.values()]
    obs_space, act_space = data["observation_space"], data["action_space"]
    if config is not None:
        layout = ObservationLayout.from_config(config)
        if obs_space.shape != (layout.size,) or act_space.shape != (layout.action_size,):
            raise ValueError(f"{path}: policy for observations {obs_space.shape} and actions "
                             f"{act_space.shape}, the env has ({layout.size},) and "
                             f"({layout.action_size},)")
    model, problem = None, "no algorithm uses its policy class"
    for cls in candidates:
        small = {"buffer_size": 1} if issubclass(cls, OffPolicyAlgorithm) else {}  # no replay
        try:
            model = cls.load(path, device="cpu", **small)
            break
        except (AttributeError, KeyError, TypeError, ValueError, RuntimeError) as exc:
            problem = f"{cls.__name__}: {str(exc).splitlines()[0] if str(exc) else exc!r}"
    if model is None:
        raise ValueError(f"{path}: not a loadable Stable-Baselines3 model ({problem})")
    model.policy.set_training_mode(False)
    normalizer = None
    stats = path.with_name(VECNORMALIZE_FILE)
    if stats.is_file():
        with stats.open("rb") as file:  # VecNormalize.load, without the env it would wrap
            normalizer = pickle.load(file)
        mean = getattr(getattr(normalizer, "obs_rms", None), "mean", None)
        if np.shape(mean) != obs_space.shape:
            raise ValueError(f"{stats}: not the VecNormalize statistics of this policy's "
                             f"observations {obs_space.shape}")
    agent: Agent = PolicyAgent(model.policy, normalizer)
    if residual:
        if config is None:
            config = EnvConfig.from_mapping(env_config)
        agent = ResidualAgent.from_config(config, agent, residual)
    return agent


def policy_settings(path: str | Path) -> dict[str, Any]:
    """The env settings a saved policy needs: its run's ``action_mode`` when the run's
    ``config.yml`` is beside the ``.zip`` (else none)."""
    mode = _run_record(Path(path))[0].get("action_mode")
    return {} if mode is None else {"action_mode": mode}


def _run_record(path: Path) -> tuple[dict[str, Any], float, str | None]:
    """``(env config fields, residual scale, algorithm)`` of the training run whose
    ``config.yml`` is beside the model ``path`` (``({}, 0.0, None)`` if there is none)."""
    record = path.with_name(RUN_CONFIG_FILE)
    if not record.is_file():
        return {}, 0.0, None
    try:
        doc = yaml.safe_load(record.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ValueError(f"{record}: unreadable run config ({str(exc).splitlines()[0]})") \
            from None
    if not isinstance(doc, dict) or not isinstance(doc.get("env_config", {}), dict) or \
            not isinstance(doc.get("hyperparameters", {}), dict):
        raise ValueError(f"{record}: not the config.yml of a training run")
    residual = doc.get("hyperparameters", {}).get("residual", 0.0)
    algo = doc.get("algo")
    return doc.get("env_config") or {}, check_residual_scale(
        residual, f"{record}: hyperparameters.residual"), None if algo is None else str(algo)


SHIPPED_POLICIES: dict[str, tuple[str, str]] = {
    "ppo": ("ppo", "PPO correcting resolved-rate control (twist, residual), shipped"),
    "ppo/residual-wheels": ("ppo-residual-wheels",
                            "PPO correcting resolved-rate control (wheels, residual), shipped"),
    "ppo/twist": ("ppo-twist", "PPO commanding the object twist through the estimate, shipped"),
    "ppo/wheels": ("ppo-wheels", "PPO commanding the wheel rates directly, shipped"),
}
"""Name -> (folder under ``agents/policies``, description) of the shipped policies."""


def shipped_policy_path(name: str) -> Path:
    """The ``model.zip`` of the shipped policy ``name`` (it may not be installed)."""
    folder, _ = SHIPPED_POLICIES[name]
    return Path(str(resources.files("agents") / "policies" / folder / MODEL_FILE))


register(AgentSpec("resolved-rate/true", "resolved-rate control with the true caster positions",
                   ResolvedRateAgent.from_config, ("oracle",)))
register(AgentSpec("resolved-rate/estimated",
                   "resolved-rate control with the env's online position estimate",
                   ResolvedRateAgent.from_config, online_estimators))
register(AgentSpec("resolved-rate/nominal", "resolved-rate control with the nominal positions",
                   ResolvedRateAgent.from_config, ("none",)))
register(AgentSpec("random", "uniformly random actions, the env's online estimate beside them "
                   "(the harshest driver of an estimator)", RandomAgent.from_config,
                   online_estimators, controller=False))
for _name, (_, _description) in SHIPPED_POLICIES.items():
    _path = shipped_policy_path(_name)
    if _path.is_file():
        register(AgentSpec(_name, _description, partial(load_policy, _path),
                           fixed=policy_settings(_path)))
