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
    """``run --demo`` with a short training: train -> synth -> ingest -> observable models ->
    validate -> report."""
    from trafficval.recovery import ACCEPTANCE_TARGET, recovery
    from trafficval.validate import read_results

    out = tmp_path / "demo"
    # a short training and short recordings: the mechanics of the whole run; the recovery
    # targets on the real-data path are tests/test_recovery.py's
    quick = ["--set", "train.episodes=8", "--set", "train.steps_per_episode=100",
             "--set", "train.n_envs=4", "--set", "synth.minutes=3", "--set", "synth.envs=2",
             "--set", "synth.model_envs=2", "--set", "synth.sensitivity_envs=1"]  # fmt: skip
    assert main(["run", "--demo", "--out", str(out), *quick]) == 0
    printed = capsys.readouterr().out
    assert "SYNTHETIC" in printed and str(out / "index.html") in printed
    results, meta = read_results(out / "results.parquet")
    assert meta["config"]["validate"]["method"] == "exact"
    assert meta["config"]["validate"]["models"] == "observable"
    rec = recovery(results, n_limit=1)
    assert rec.compared_states > 1000
    assert rec.acceptance >= ACCEPTANCE_TARGET
    # the secondary results: the policy tables and the models in the other traffic
    assert meta["chosen_actions"] and meta["model_traffic_sensitivity"]["traffic"] == "previous"
    # realism: the data's steps against the models' recording, in the results and the report
    realism = {r["quantity"]: r for r in meta["realism"]}
    assert realism["speed"]["metric"] == "W1" and realism["speed"]["distance"] >= 0.0
    assert 0.0 <= realism["collisions per vehicle-step"]["simulation"] < 1.0
    assert (out / "realism.csv").is_file() and (out / "realism.png").is_file()
    page = (out / "index.html").read_text()
    assert "SYNTHETIC" in page and "Recovery of known drivers" in page
    # the headline box first, with the recovery verdict and the held-out prediction
    box = page[page.index('id="headline"') : page.index('id="overview"')]
    assert "Recovery (SYNTHETIC data" in box and "Held-out prediction" in box
    assert (out / "predictive.csv").is_file() and "ci_low" in (out / "headline.csv").read_text()
    # who is which level: population.csv beside the report, with the settings recorded
    import pandas as pd

    population = pd.read_csv(out / "population.csv")
    assert list(population.columns) == ["level", "share", "ci_low", "ci_high"]
    assert population["level"].tolist() == [*(f"level-{k}" for k in range(4)), "uniform"]
    assert population["share"].sum() == pytest.approx(1.0)
    assert meta["config"]["population"]["bootstrap"] == 1000
    assert (out / "population_posteriors.csv").is_file() and "Dynamic level-k" in page
    # the folder: its files listed, the synthetic recording gzipped, no absolute paths
    assert "synthetic/" in (out / "README.txt").read_text()
    assert [p.name for p in (out / "synthetic").glob("synthetic-us101.txt*")] == [
        "synthetic-us101.txt.gz"
    ]
    assert str(tmp_path) not in (out / "summary.md").read_text()
    # a second run reuses the trained policies and gives bit-identical results
    assert main(["run", "--demo", "--out", str(out), *quick]) == 0
    assert "reused" in capsys.readouterr().out
    again, _ = read_results(out / "results.parquet")
    assert results.equals(again)
