"""``trafficval run``: the whole job in one command (small settings, real code paths)."""

from __future__ import annotations

from pathlib import Path

import pytest

from trafficval.cli import main


def test_without_data_it_says_how_to_get_them(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("TRAFFICVAL_DATA", str(tmp_path / "nothing-here"))
    assert main(["run", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "no NGSIM files in" in err and "trafficval download us101" in err
    assert "--demo" in err and "data/README.md" in err


def test_demo_and_data_exclude_each_other(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--demo", "--data", "x.txt"])
    assert exit_.value.code == 2
