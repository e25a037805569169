"""The env benchmark runs end to end and prints its figures (speed is shown and judged by the
benchmark, never asserted by a test); its checks are a pure function of the figures."""

import json
import math
import time

import pytest

from estimation.batched import batched_form
from estimation.factory import DEFAULT_ESTIMATOR
from train.bench import env as bench_env
from train.cli import main


def test_bench_env_prints_throughput_ratios_checks_breakdowns_and_command(capsys):
    assert main(["bench", "env", "--quick", "--casters", "1", "2", "--profile", "2"]) in (0, 1)
    out = capsys.readouterr().out
    assert "native K=1" in out and "native K=4" in out and "physics only/s" in out
    assert "single env N=1" in out and "single env N=2" in out
    assert "cpu us" in out and "load average" in out  # what a shared machine's reader needs
    # LunarLander-v3 needs Box2D, which is not a dependency: either compared or skipped, said so
    assert "ratio single env N=2 / LunarLander-v3" in out or "LunarLander-v3 skipped" in out
    assert out.count("PASS") + out.count("FAIL") == 5
    assert "physics: CasterWorld.step" in out and "physics: CasterWorlds.step" in out
    batched = batched_form(DEFAULT_ESTIMATOR).__name__
    assert f"estimator update ({batched})" in out and "all but the estimator" in out
    assert "command: active-caster bench env --quick --casters 1 2" in out


def test_breakdown_parts_add_up_to_the_total():
    for parts in (bench_env.breakdown(1, 20), bench_env.vector_breakdown(3, 12)):
        total = parts.pop("total")
        assert all(value >= 0 for name, value in parts.items() if name != "other")
        assert sum(parts.values()) == pytest.approx(total)


def test_bench_env_json_holds_the_printed_figures(capsys):
    main(["bench", "env", "--quick", "--casters", "1", "--json"])
    doc = json.loads(capsys.readouterr().out)
    (row,) = doc["envs"]
    assert row["label"] == "single env N=1" and row["steps"] == 200
    assert row["steps_per_second"] == pytest.approx(row["steps"] / row["seconds"])
    assert row["physics_steps_per_second"] > 0  # the single env's physics alone
    assert [r["k"] for r in doc["vector"]] == [1, 4]
    assert all(r["steps"] % r["k"] == 0 and r["physics_steps_per_second"] > 0
               for r in doc["vector"])
    assert doc["ppo"] is None and doc["workers"] is None and doc["rounds"] == []
    assert doc["command"] == ("active-caster bench env --quick --casters 1 "
                              f"--estimator {DEFAULT_ESTIMATOR} --seed 0")
    assert len(doc["checks"]) == 5


def _figures(native: float, physics: float, lunar: float | None, single: float,
             ppo: tuple[float, float], workers: tuple[float, float]) -> dict:
    rate = lambda value: {"steps_per_second": value}  # noqa: E731
    return {"vector": [{"k": 64, **rate(native), "physics_steps_per_second": physics}],
            "reference": None if lunar is None else rate(lunar),
            "envs": [{"n_casters": 4, **rate(single)}],
            "ppo": {"native": rate(ppo[0]), "processes": rate(ppo[1])},
            "workers": {"workers": 2, "k": 64, "many": rate(workers[0]), "one": rate(workers[1])}}


def test_the_checks_judge_each_target():
    passing = bench_env.speed_checks(_figures(30e3, 40e3, 25e3, 13e3, (3e3, 900), (34e3, 20e3)))
    assert [c["passed"] for c in passing] == [True] * 5
    assert [c["target"] for c in passing] == [">= 1", ">= 0.6", ">= 0.5", ">= 3", ">= 1.7"]
    assert passing[0]["value"] == pytest.approx(1.2) and passing[1]["value"] == 0.75
    failing = bench_env.speed_checks(_figures(20e3, 40e3, 25e3, 12e3, (2e3, 900), (30e3, 20e3)))
    assert [c["passed"] for c in failing] == [False] * 5
    missing = bench_env.speed_checks(_figures(30e3, 40e3, None, 13e3, (3e3, 900), (34e3, 20e3)))
    assert [c["passed"] for c in missing] == [False, True, False, True, True]
    assert missing[0]["value_text"] == "n/a"
    skipped = bench_env.speed_checks({**_figures(1, 1, 1, 1, (1, 1), (1, 1)), "ppo": None})
    assert skipped[3]["value"] is None and not skipped[3]["passed"]


def test_the_checks_take_the_median_of_the_rounds_ratios():
    # the sweep says the targets pass; the rounds, each back to back, say what the checks take
    figures = _figures(30e3, 40e3, 25e3, 13e3, (3e3, 900), (34e3, 20e3))
    slow, fast = {"reference": 20e3, "single": 9e3}, {"reference": 30e3, "single": 16e3}
    figures["rounds"] = [{**slow, "native": 19e3, "physics": 30e3},
                         {**fast, "native": 27e3, "physics": 40e3},
                         {**slow, "native": 21e3, "physics": 30e3}]
    figures["workers"]["rounds"] = [{"one": 20e3, "many": 30e3}, {"one": 10e3, "many": 20e3},
                                    {"one": 20e3, "many": 32e3}]
    checks = bench_env.speed_checks(figures)
    values = [c["value"] for c in checks]
    assert values[0] == pytest.approx(0.95) and values[1] == pytest.approx(0.675)
    assert values[2] == pytest.approx(0.45) and values[4] == pytest.approx(1.6)
    assert [c["passed"] for c in checks] == [False, True, False, True, False]
    nan = float("nan")  # no Box2D: the comparisons with LunarLander-v3 are n/a
    figures["rounds"] = [{**row, "reference": nan} for row in figures["rounds"]]
    assert [c["value_text"] for c in bench_env.speed_checks(figures)][:3] == ["n/a", "0.68",
                                                                             "n/a"]


def test_bench_env_rejects_bad_arguments(capsys):
    assert main(["bench", "env", "--casters", "9"]) == 2
    assert "argument --casters: must be an integer in [1, 8], got '9'" in capsys.readouterr().err
    assert main(["bench", "env", "--envs", "0"]) == 2
    assert main(["bench", "env", "--rounds", "-1"]) == 2
    with pytest.raises(ValueError, match="--casters value in 1..8"):
        bench_env.run_env_bench(casters=[9])
    with pytest.raises(ValueError, match="--envs"):
        bench_env.run_env_bench(envs=[0])


@pytest.mark.slow
def test_ppo_and_worker_measurements_run():
    for vectorization in bench_env.PPO_RUNS[::2]:  # native and the env that costs nothing
        ppo = bench_env.measure_ppo(vectorization, 512)
        assert ppo.steps == 2048 and ppo.steps_per_second > 0  # one rollout of 4 x 512
        assert 0 < ppo.rollout_seconds < ppo.seconds
    many = bench_env.measure_workers(2, 2, 30)
    assert many.steps == 2 * 2 * 30 and many.seconds > 0
    (row,) = bench_env.measure_rounds(1, 20, k=2, vector=10)
    assert set(row) == {"reference", "single", "native", "physics"}
    assert all(value > 0 or math.isnan(value) for value in row.values())


def test_sb3_alone_bounds_the_ppo_ratio():
    rate = lambda value: {"steps_per_second": value}  # noqa: E731
    ppo = {"native": rate(1500.0), "processes": rate(900.0), "none": rate(2700.0)}
    assert bench_env.ppo_bound(ppo) == pytest.approx(3.0)
    assert math.isnan(bench_env.ppo_bound({"native": rate(1.0), "processes": rate(1.0)}))
    with pytest.raises(ValueError, match="vectorization must be one of"):
        bench_env.measure_ppo("threads", 512)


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
