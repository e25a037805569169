"""One register call makes a third-party estimator available everywhere estimators are offered:
the factory, the env, calibrate (library and command line), the agents and evaluate/compare."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import caster_env
from agents.registry import make_agent, resolve
from caster_env.config import EnvConfig, env_estimators
from estimation import estimator_names, factory, make_estimator, register_estimator
from estimation.calibrate import calibrate
from estimation.coupled import CoupledEstimator
from estimation.data import example_paths
from estimation.logio import read_geometry, read_log
from train.cli import main
from train.demo.figures import ESTIMATOR_CYCLE, estimator_color


class ThirdParty(CoupledEstimator):
    """A user's estimator (here the coupled filter, counting what it is fed)."""

    built = 0

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        type(self).built += 1


@pytest.fixture
def registry(monkeypatch: pytest.MonkeyPatch):
    """The registry as it is, restored after the test."""
    monkeypatch.setattr(factory, "_REGISTRY", dict(factory._REGISTRY))
    ThirdParty.built = 0


def test_one_call_registers_an_online_estimator_everywhere(registry, capsys) -> None:
    register_estimator("third-party", ThirdParty, online=True)

    assert "third-party" in estimator_names(online=True) and "third-party" in env_estimators()
    est = make_estimator("third-party", EnvConfig().geometry, [[0.5, 0.3], [-0.5, -0.3]])
    assert isinstance(est, ThirdParty)
    # the env runs it
    env = gym.make(caster_env.ENV_ID, config={"estimator": "third-party"})
    env.reset(seed=0)
    assert isinstance(env.unwrapped._estimator, ThirdParty)
    env.step(env.action_space.sample())
    # calibrate, as a library and on the command line
    log_path, geometry_path = example_paths()
    geometry, nominal = read_geometry(geometry_path)
    result = calibrate(read_log(log_path, n_casters=len(nominal)), geometry, nominal,
                       estimator="third-party")
    assert result.estimator == "third-party" and np.all(np.isfinite(result.positions))
    assert main(["calibrate", "--example", "--estimator", "third-party", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["estimator"] == "third-party"
    # the agents that learn online take it, and evaluate runs them with it
    assert "third-party" in resolve("resolved-rate/estimated").allowed_estimators()
    _, config = make_agent("resolved-rate/estimated", {"estimator": "third-party"})
    assert config.estimator == "third-party"
    built = ThirdParty.built
    assert main(["evaluate", "--agent", "resolved-rate/estimated", "--episodes", "1", "--json",
                 "--env-config", "estimator=third-party"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 1 and ThirdParty.built > built
    # the demo's figures give it a colour of its own
    assert estimator_color("third-party") not in [estimator_color(n) for n in
                                                  estimator_names() if n != "third-party"]
    assert estimator_color("third-party") in ESTIMATOR_CYCLE


def test_an_offline_estimator_is_offered_to_calibrate_only(registry, capsys) -> None:
    register_estimator("whole-log", "estimation.batch:BatchEstimator", online=False)
    assert "whole-log" in estimator_names(online=False)
    assert "whole-log" not in env_estimators()
    with pytest.raises(ValueError, match="estimator must be one of"):
        EnvConfig(estimator="whole-log")
    assert main(["calibrate", "--example", "--estimator", "whole-log", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["estimator"] == "whole-log"


def test_bad_registrations_say_what_is_wrong(registry) -> None:
    with pytest.raises(ValueError, match="'coupled' is already registered"):
        register_estimator("coupled", ThirdParty, online=True)
    with pytest.raises(ValueError, match="factory must be callable or 'module:attribute'"):
        register_estimator("x", "no colon", online=True)
    with pytest.raises(ValueError, match="online must be True or False"):
        register_estimator("x", ThirdParty, online="yes")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="estimator must be one of steering, coupled, paper"):
        make_estimator("nosuch", EnvConfig().geometry, [[0.5, 0.3]])


def test_the_registry_flags_agree_with_the_estimators_themselves() -> None:
    for name in estimator_names():
        est = make_estimator(name, EnvConfig().geometry, [[0.5, 0.3], [-0.5, -0.3]])
        assert est.online == (name in estimator_names(online=True)), name
