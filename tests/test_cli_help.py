"""Every command's ``--help`` ends with examples of its use."""

from __future__ import annotations

import pytest

from trafficval.cli import COMMANDS, main


def _help(command: str, capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.MonkeyPatch.context() as mp, pytest.raises(SystemExit) as exit_:
        mp.setenv("COLUMNS", "80")
        main([command, "--help"])
    assert exit_.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_help_ends_with_examples(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    text = _help(command, capsys)
    assert "\nexamples:\n" in text, f"trafficval {command} --help has no examples"
    examples = text.split("\nexamples:\n", 1)[1].splitlines()
    assert any(line.startswith(f"  trafficval {command}") for line in examples)


WRAPPED = sorted(COMMANDS)


@pytest.mark.parametrize("command", WRAPPED)
def test_help_description_is_wrapped(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    """The examples keep their layout; the description above them is wrapped."""
    text = _help(command, capsys)
    assert max(len(line) for line in text.split("\nexamples:\n")[0].splitlines()) <= 100


def test_demo_says_it_switches_no_test(capsys: pytest.CaptureFixture[str]) -> None:
    text = " ".join(_help("run", capsys).split())
    assert "switches no test" in text and "exact KS test" in text
