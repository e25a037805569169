"""The ``active-caster`` command line as a whole: every mistake is one line and exit status 2."""

from __future__ import annotations

import pytest

from train import cli


@pytest.mark.parametrize("argv, names", [
    (["train", "--residual", "abc"], ["active-caster train", "--residual", "'abc'"]),
    (["bench", "estimators", "--casters", "x"], ["active-caster bench estimators", "--casters"]),
    (["evaluate", "--episodes"], ["active-caster evaluate", "--episodes"]),
    (["nosuch"], ["invalid choice", "'nosuch'"]),
    ([], ["COMMAND"]),
])
def test_argument_errors_are_one_line_naming_the_option(argv, names, capsys):
    assert cli.main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert all(name in lines[0] for name in names), lines[0]
    assert "--help" in lines[0] and captured.out == ""


def test_help_still_prints_the_usage(capsys):
    assert cli.main(["calibrate", "--help"]) == 0
    assert "usage: active-caster calibrate" in capsys.readouterr().out
