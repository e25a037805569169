"""``bench policies`` runs end to end on the shipped policies: every one in the table with its
training record, the three targets of ``ppo`` with PASS / FAIL, the command, and strict JSON."""

import json
import math

import pytest

from agents.registry import SHIPPED_POLICIES
from train.bench import policies as bench_policies
from train.cli import main


def test_report_lists_every_policy_and_target(capsys: pytest.CaptureFixture[str]) -> None:
    main(["bench", "policies", "--episodes", "2", "--workers", "1", "--seed", "4"])
    out = capsys.readouterr().out
    lines = out.splitlines()
    checks = [line for line in lines if line.startswith(("PASS", "FAIL"))]
    assert len(checks) == 3
    for name in (bench_policies.TRUE, bench_policies.ESTIMATED, *SHIPPED_POLICIES):
        assert any(line.startswith(name) for line in lines), name
        if name in SHIPPED_POLICIES:  # its training record: budget and the command
            assert any(line.startswith(f"  {name} (") and "active-caster train" in line
                       for line in lines), name
    assert "reproduce: active-caster bench policies --episodes 2 --seed 4 --workers 1" in out


def test_json_is_strict_and_the_training_time_is_the_runs_own(
        capsys: pytest.CaptureFixture[str]) -> None:
    main(["bench", "policies", "--episodes", "1", "--workers", "1", "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert set(doc["agents"]) == {bench_policies.TRUE, bench_policies.ESTIMATED, *SHIPPED_POLICIES}
    assert len(doc["checks"]) == 3 and all(isinstance(c["passed"], bool) for c in doc["checks"])
    seconds = doc["training"]["ppo"]["seconds"]
    assert seconds is not None and 0 < seconds < math.inf
    assert doc["training"]["ppo"]["residual"] > 0 and doc["seed"] == bench_policies.DEFAULT_SEED
