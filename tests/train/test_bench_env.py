"""The env benchmark runs end to end and prints its figures (speed is shown, never asserted)."""

import json
import time

import pytest

from train.bench import env as bench_env
from train.cli import main


def test_bench_env_prints_throughput_ratio_breakdown_and_command(capsys):
    assert main(["bench", "env", "--steps", "30", "--casters", "1", "2", "--profile", "2"]) == 0
    out = capsys.readouterr().out
    assert "ActiveCaster-v0 N=1" in out and "ActiveCaster-v0 N=2" in out
    assert "cpu us/step" in out and "load average" in out  # what a shared machine's reader needs
    # LunarLander-v3 needs Box2D, which is not a dependency: either compared or skipped, said so
    assert "ratio ActiveCaster-v0 N=2 / LunarLander-v3" in out or "LunarLander-v3 skipped" in out
    assert "physics: CasterWorld.step" in out and "estimator predict" in out and "other" in out
    assert "all but the estimator" in out
    assert "command: active-caster bench env --steps 30 --casters 1 2" in out


def test_breakdown_parts_add_up_to_the_total():
    parts = bench_env.breakdown(1, 20)
    total = parts.pop("total")
    assert all(value >= 0 for name, value in parts.items() if name != "other")
    assert sum(parts.values()) == pytest.approx(total)


def test_bench_env_json_holds_the_printed_figures(capsys):
    assert main(["bench", "env", "--steps", "20", "--casters", "1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    (row,) = doc["envs"]
    assert row["label"] == "ActiveCaster-v0 N=1" and row["steps"] == 20
    assert row["steps_per_second"] == pytest.approx(row["steps"] / row["seconds"])
    assert doc["command"] == "active-caster bench env --steps 20 --casters 1 --estimator coupled " \
        "--seed 0"


def test_bench_env_rejects_bad_arguments(capsys):
    assert main(["bench", "env", "--casters", "9"]) == 2
    assert "argument --casters: must be an integer in [1, 8], got '9'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--casters value in 1..8"):
        bench_env.run_env_bench(casters=[9])


def test_timers_count_a_nested_call_in_its_own_component_only():
    class Probe:
        def outer(self):
            time.sleep(0.002)
            return self.inner() + 1

        def inner(self):
            time.sleep(0.003)
            return 1

    components = {"outer": [(Probe, "outer")], "inner": [(Probe, "inner")]}
    with bench_env._timers(components) as seconds:
        start = time.perf_counter()
        assert Probe().outer() == 2
        wall = time.perf_counter() - start
    # exclusive times: each at least its own sleep, together no more than the call took
    assert seconds["outer"] >= 0.002 and seconds["inner"] >= 0.003
    assert seconds["outer"] + seconds["inner"] <= wall
    assert Probe.outer.__name__ == "outer"  # the originals are back
