"""``bench control`` runs end to end: the table, the ratios, every target with PASS / FAIL, the
command that reproduces it, and strict JSON."""

import argparse
import json

import pytest

from train import bench_control


def bench_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bench_control.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_report_names_every_target_and_the_command(capsys: pytest.CaptureFixture[str]) -> None:
    status = bench_control.run(bench_args("--episodes", "2", "--workers", "1", "--seed", "4"))
    out = capsys.readouterr().out
    checks = [line for line in out.splitlines() if line.startswith(("PASS", "FAIL"))]
    assert len(checks) == 4
    assert status == (0 if all(c.startswith("PASS") for c in checks) else 1)
    for name in (bench_control.TRUE, bench_control.ESTIMATED, bench_control.NOMINAL):
        assert any(line.startswith(name) for line in out.splitlines())
    assert "reproduce: active-caster bench control --episodes 2 --seed 4 --workers 1" in out


def test_json_is_strict(capsys: pytest.CaptureFixture[str]) -> None:
    bench_control.run(bench_args("--episodes", "1", "--workers", "1", "--json"))
    doc = json.loads(capsys.readouterr().out)
    assert set(doc["controllers"]) == {bench_control.TRUE, bench_control.ESTIMATED,
                                       bench_control.NOMINAL}
    assert len(doc["checks"]) == 4 and all(isinstance(c["passed"], bool) for c in doc["checks"])
    ratio = doc["ratios"][bench_control.NOMINAL]["time_ratio"]
    assert ratio is None or ratio > 0
