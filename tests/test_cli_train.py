"""``trafficval train`` in-process: files, plots, summary, bad settings, and the report section."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.validation import write_step_file

from trafficval.cli import main
from trafficval.config import ValidateConfig
from trafficval.policy import find_policies, load_policy
from trafficval.report import build_report, make_context
from trafficval.report.training import (
    PLOT_NAMES,
    training_diagnostics,
    training_section,
    write_training_plots,
)
from trafficval.rl.diagnostics import find_diagnostics
from trafficval.validate import read_results, validate_files, write_results

SMALL = [
    "--envs", "2", "--learners", "2", "--vehicles", "30",
    "--set", "sim.road_length_m=200", "--set", "spaces.lane_position=false",
]  # fmt: skip
TINY = [*SMALL, "--episodes", "3", "--set", "train.steps_per_episode=12"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run") / "policies"
    assert main(["train", "--levels", "2", "--out", str(out), *TINY, "--quiet"]) == 0
    return out


def test_train_writes_policies_diagnostics_plots_and_a_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "pol"
    assert main(["train", "--levels", "2", "--out", str(out), *TINY, "--plots"]) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"trafficval train -> {out}")
    for word in ("level-1", "level-2", "learner steps", "vehicle steps", "final reward",
                 "entropy", "learner nbrs", "wall time", "learner steps/s", "plots"):  # fmt: skip
        assert word in text, word
    assert [p.name for p in find_policies(out)] == ["level-1", "level-2"]
    for k in (1, 2):
        for suffix in (".npz", ".json", ".diagnostics.csv", ".top-states.csv"):
            assert (out / f"level-{k}{suffix}").is_file()
    for name in PLOT_NAMES:
        assert (out / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    meta = json.loads((out / "level-1.json").read_text())
    assert meta["train"]["n_envs"] == 2 and meta["train"]["learners_per_env"] == 2
    assert meta["sim"]["n_vehicles"] == 30 and meta["episodes"] == 3
    assert not list(out.glob(".*"))  # no temporary files left


def test_quiet_prints_nothing_and_seed_flag_is_used(
    trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    capsys.readouterr()
    other = tmp_path / "other"
    assert main(["train", "--levels", "1", "--out", str(other), *TINY, "--seed", "5",
                 "--quiet"]) == 0  # fmt: skip
    assert capsys.readouterr().out == ""
    assert load_policy(other / "level-1").metadata["seed"] == 5
    a, b = load_policy(other / "level-1"), load_policy(trained / "level-1")
    assert not np.array_equal(a.visits, b.visits)


def test_settings_file_and_mixture_flag(tmp_path: Path) -> None:
    cfg = tmp_path / "s.toml"
    cfg.write_text("[train]\nlevels = 2\nepisodes = 2\nsteps_per_episode = 5\n")
    out = tmp_path / "pol"
    assert main(["train", "--out", str(out), "--config", str(cfg), "--mixture", *SMALL,
                 "--quiet"]) == 0  # fmt: skip
    meta = load_policy(out / "level-2").metadata
    assert meta["train"]["episodes"] == 2 and meta["train"]["steps_per_episode"] == 5
    assert meta["trained_against"] == {"levels": [0, 1], "mixture": True, "weights": [0.5, 0.5]}


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--set", "train.n_envs=0"], "train.n_envs must be > 0"),
        (["--envs", "0"], "train.n_envs must be > 0"),
        (["--levels", "0"], "train.levels must be > 0"),
        (["--set", "learner.epsilon=1.5"], "learner.epsilon must be in [0, 1], got 1.5"),
        (["--set", "train.average_fraction=2"], "train.average_fraction must be in [0, 1]"),
        (["--vehicles", "5000"], "sim.n_vehicles = 5000 does not fit on spaces.n_lanes = 5 lanes"),
        (["--learners", "30"], "train.learners_per_env = 30 must be < sim.n_vehicles = 30"),
        (["--set", "train.episodes=many"], "train.episodes: expected an integer"),
        (["--set", "sim.n_lanes=3"], "command line: sim.n_lanes is now spaces.n_lanes"),
        (["--config", "missing.toml"], "missing.toml: settings file not found"),
    ],
)
def test_bad_settings_exit_2_with_one_line(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "pol"
    assert main(["train", "--out", str(out), *TINY, *args]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert err.startswith("trafficval: error: ") and "\n" not in err, err
    assert message in err, err
    assert captured.out == "" and not out.exists()


def _results(trained: Path, tmp_path: Path, *, relative_to: Path | None = None) -> Path:
    steps = write_step_file(tmp_path / "steps.parquet", [(1, s, 0) for s in range(40)] * 3)
    policies: Path = trained if relative_to is None else Path("policies")
    val = validate_files(steps, policies, ValidateConfig())
    res = tmp_path / "results.parquet"
    write_results(val, res)
    return res


def test_report_section_finds_the_diagnostics_beside_the_policies(
    trained: Path, tmp_path: Path
) -> None:
    res = _results(trained, tmp_path)
    results, meta = read_results(res)
    ctx = make_context(results, meta, inputs={str(res): "x"})
    (section,) = training_diagnostics(ctx)
    assert section.key == "training" and [f.name for f in section.figures] == list(PLOT_NAMES)
    summary, top = section.tables
    assert summary.frame["level"].tolist() == ["level-1", "level-2"]
    assert set(top.frame["rank"]) == {1, 2}
    files = build_report(ctx, tmp_path / "report")
    assert {f"{n}.png" for n in PLOT_NAMES} <= {p.name for p in files.figures}
    assert "Training diagnostics" in files.html.read_text()
    assert (tmp_path / "report" / "training_summary.csv").is_file()


def test_report_section_with_relative_policy_paths_and_explicit_folder(
    trained: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(trained.parent)  # validate run beside the policies, paths relative
    res = _results(trained, trained.parent, relative_to=trained.parent)
    results, meta = read_results(res)
    assert meta["inputs"]["policies"][0]["path"].startswith("policies")
    monkeypatch.chdir(tmp_path)  # report run elsewhere: found relative to the results file
    ctx = make_context(results, meta, inputs={str(res): "x"})
    assert len(training_diagnostics(ctx)) == 1
    ctx_blind = make_context(results, {**meta, "inputs": {}}, inputs={})
    assert training_diagnostics(ctx_blind) == []
    assert len(training_section(trained)(ctx_blind)) == 1


def test_plots_of_a_folder_without_diagnostics_say_so(tmp_path: Path) -> None:
    paths = write_training_plots(tmp_path)
    assert [p.name for p in paths] == [f"{n}.png" for n in PLOT_NAMES]
    assert find_diagnostics(tmp_path) == []


def test_reward_legend_names_its_window(trained: Path) -> None:
    """Short runs (a window of one episode) draw one line per level and say so; longer
    ones name the rolling window beside the thin per-episode line."""
    from trafficval.report.training import reward_figure

    d = find_diagnostics(trained)[0]
    fig = reward_figure([d])
    top = fig.axes[0]
    assert [t.get_text() for t in top.get_legend().get_texts()] == ["level-1 (each episode)"]
    assert len(top.get_lines()) == 1
    long_ep = pd.concat([d.episodes] * 20, ignore_index=True)  # 60 episodes
    long_ep["episode"] = np.arange(1, len(long_ep) + 1)
    fig = reward_figure([dataclasses.replace(d, episodes=long_ep)])
    top = fig.axes[0]
    labels = [t.get_text() for t in top.get_legend().get_texts()]
    assert labels == ["level-1 (rolling mean of 3 episodes; thin: each episode)"]
    assert len(top.get_lines()) == 2
