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


@pytest.mark.slow
def test_demo_runs_end_to_end_and_recovers_the_known_drivers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``run --demo`` with a short training: synth -> ingest -> train -> validate -> report."""
    from trafficval.recovery import ACCEPTANCE_TARGET, recovery
    from trafficval.validate import read_results

    out = tmp_path / "demo"
    quick = ["--set", "train.episodes=8", "--set", "train.steps_per_episode=100",
             "--set", "train.n_envs=4"]  # fmt: skip
    assert main(["run", "--demo", "--out", str(out), *quick]) == 0
    printed = capsys.readouterr().out
    assert "SYNTHETIC" in printed and str(out / "index.html") in printed
    results, meta = read_results(out / "results.parquet")
    assert meta["config"]["validate"]["method"] == "exact"
    rec = recovery(results, n_limit=5)
    assert rec.acceptance >= ACCEPTANCE_TARGET
    assert rec.uniform_rejection > 5 * rec.true_rejection
    assert rec.identified > 0.5
    page = (out / "index.html").read_text()
    assert "SYNTHETIC" in page and "Recovery of known drivers" in page
    # a second run reuses the trained policies and gives bit-identical results
    assert main(["run", "--demo", "--out", str(out), *quick]) == 0
    assert "reused" in capsys.readouterr().out
    again, _ = read_results(out / "results.parquet")
    assert results.equals(again)
