"""``trafficval calibrate``: the search on a local Ray with 2 CPUs, tiny settings, real data.

The trials train with a tiny budget (4 episodes of 100 steps on 2 rings, levels 1-2)
and record 2 simulated minutes on one ring for the observable models: the mechanics of
the whole search (Optuna ask/tell, Ray tasks, resume, failures, the files), not the
quality of a calibration. The data are the real US-101 scenes bundled with the tests
(489 drivers, split into two halves). The slow tests join a Ray cluster started with
``ray start`` and recover a known traffic density from synthetic data.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest

from trafficval.calibration.search import (
    COMPLETE,
    FAILED,
    TRIAL_COLUMNS,
    TrialTask,
    run_trial,
    search,
    settings_toml,
)
from trafficval.calibration.space import overrides
from trafficval.cli import main
from trafficval.config import Config, load_config

ray = pytest.importorskip("ray")

SCENES = Path(__file__).parent / "data" / "ngsim" / "us101_commonroad_scenes.txt.gz"
SPACE = '["reward.w_speed=0.5:8:log", "sim.n_vehicles=60:120:int"]'
TINY = [
    "train.episodes=4", "train.steps_per_episode=100", "train.n_envs=2", "train.levels=2",
    "synth.model_envs=1", "synth.model_minutes=2", f"calibrate.params={SPACE}",
    "calibrate.startup_trials=2",
]  # fmt: skip
"""Settings of a trial of a few seconds (what the tests' trials run)."""


def tiny(*more: str) -> Config:
    return load_config(overrides=[*TINY, *more])[0]


def sets(*more: str) -> list[str]:
    return [a for s in [*TINY, *more] for a in ("--set", s)]


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One cache for the module: the scenes are ingested once, not once per test."""
    return tmp_path_factory.mktemp("calibrate-cache")


@pytest.fixture
def shared_cache(cache: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("TRAFFICVAL_CACHE", str(cache))
    return cache


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    """A local Ray with 2 CPUs for the module; the searches use it (and leave it running)."""
    if not ray.is_initialized():
        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
                 configure_logging=False)  # fmt: skip
    yield
    ray.shutdown()


def _settings(toml: str) -> str:
    """A settings file without its comment lines."""
    return "\n".join(x for x in toml.splitlines() if not x.startswith("#")).strip()


def test_resume_runs_only_the_rest_of_the_budget(
    tmp_path: Path, local_ray: None, shared_cache: Path
) -> None:
    out = tmp_path / "calib"
    config = tiny()
    first = search([SCENES], out, config, budget=2, workers=2, seed=5)
    assert (first.ran, first.complete, first.failed) == (2, 2, 0)
    table = pd.read_parquet(out / "trials.parquet")
    assert list(table.columns) == [*TRIAL_COLUMNS, "reward.w_speed", "sim.n_vehicles"]
    assert list(table["number"]) == [0, 1] and set(table["status"]) == {COMPLETE}
    # both splits scored, the breakdown and the worker recorded
    for c in ("calib_score", "heldout_score", "wall_s", "train_s", "models_s", "score_s"):
        assert table[c].notna().all(), c
    assert (table["calib_drivers"] + table["heldout_drivers"] == 489).all()
    assert table["worker"].str.len().gt(0).all()

    again = search([SCENES], out, config, budget=3, workers=2, seed=5)
    assert again.ran == 1 and len(again.trials) == 3
    table = pd.read_parquet(out / "trials.parquet")
    assert list(table["number"]) == [0, 1, 2]
    # the resumed sampler does not repeat the first run's points
    assert table[["reward.w_speed", "sim.n_vehicles"]].drop_duplicates().shape[0] == 3
    # a third call with the budget spent runs nothing
    assert search([SCENES], out, config, budget=3, workers=2, seed=5).ran == 0

    # best.toml: the best trial's settings, loadable with --config, and a round trip
    best = again.best
    assert best is not None
    assert best["calib_score"] == table["calib_score"].max()
    loaded, origin = load_config(out / "best.toml")
    # the whole settings: the base's with the best parameters (and the budget searched)
    assert replace(loaded, calibrate=config.calibrate) == overrides(config, best["params"])
    assert loaded.calibrate.budget == 3
    assert origin["reward.w_speed"] == str(out / "best.toml")
    assert _settings(settings_toml(loaded)) == _settings((out / "best.toml").read_text())
    assert (out / "calibration.json").is_file()
    page = (out / "report" / "index.html").read_text()
    assert "Search progress" in page and "data:image/png;base64," in page
    assert "Held-out" in page and "src=\"http" not in page  # offline


def test_a_failing_trial_is_recorded_with_its_error(
    tmp_path: Path, local_ray: None, shared_cache: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A trial that raises in its Ray task is a row with status failed and the error."""
    out = tmp_path / "calib"
    out.mkdir()
    (out / "trials").write_text("a file where the trials' folder should be\n")
    result = search([SCENES], out, tiny(), budget=2, workers=2, seed=1)
    assert (result.ran, result.complete, result.failed) == (2, 0, 2)
    table = pd.read_parquet(out / "trials.parquet")
    assert list(table["status"]) == [FAILED, FAILED]
    assert table["error"].str.contains("trials").all()
    assert table["worker"].str.len().gt(0).all()  # it ran in a worker, and failed there
    assert result.best is None and not (out / "best.toml").exists()
    # the command says so and exits 1
    code = main(["calibrate", "--data", str(SCENES), "--out", str(out), "--budget", "3",
                 "--workers", "2", "--seed", "1", "--quiet", *sets()])  # fmt: skip
    assert code == 1 and "no trial completed" in capsys.readouterr().err
    assert len(pd.read_parquet(out / "trials.parquet")) == 3


def test_settings_that_fail_only_together_fail_the_trial_not_the_search() -> None:
    """Each value is valid alone (checked when the space is parsed); together they are not."""
    config = tiny("calibrate.params=[\"sim.n_vehicles=60|200\", \"sim.road_length_m=200|600\"]")
    task = TrialTask(number=7, params={"sim.n_vehicles": 200, "sim.road_length_m": 200.0},
                     config=config.to_dict(), trial_dir="unused", cpus=1)  # fmt: skip
    rec = run_trial(task, None)
    assert rec["status"] == FAILED and rec["number"] == 7
    assert "does not fit" in rec["error"] and rec["wall_s"] >= 0


def test_bad_input_is_one_line_and_exit_2(
    tmp_path: Path, shared_cache: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = str(tmp_path / "calib")
    cmd = ["calibrate", "--out", out, "--quiet"]
    assert main([*cmd, "--data", str(tmp_path / "missing.txt")]) == 2
    assert "missing.txt: data file not found" in capsys.readouterr().err
    assert main([*cmd, "--data", str(SCENES), "--set", "calibrate.budget=many"]) == 2
    assert "calibrate.budget: expected an integer" in capsys.readouterr().err
    bad_space = 'calibrate.params=["reward.nope=1:2"]'
    assert main([*cmd, "--data", str(SCENES), "--set", bad_space]) == 2
    assert "unknown setting reward.nope" in capsys.readouterr().err
    assert main([*cmd, "--data", str(SCENES), "--set", "nosection"]) == 2
    assert "expected section.key=value" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        main([*cmd, "--data", str(SCENES), "--budget", "0"])
    assert exit_.value.code == 2
    # an out folder holding the study of another search: refused before any trial
    first = tmp_path / "first"
    import optuna

    db = first / "study.db"
    first.mkdir()
    optuna.create_study(study_name="trafficval-calibrate", storage=f"sqlite:///{db}")
    study = optuna.load_study(study_name="trafficval-calibrate", storage=f"sqlite:///{db}")
    for k, v in {"space_digest": "x", "data": [], "seed": 0, "settings_digest": "y"}.items():
        study.set_user_attr(k, v)
    code = main(["calibrate", "--out", str(first), "--data", str(SCENES), "--quiet", *sets()])
    err = capsys.readouterr().err
    assert code == 2 and f"{db}: the study there was made with another" in err
    assert not (first / "trials").exists()
    # --out a file
    afile = tmp_path / "file.txt"
    afile.write_text("x")
    assert main(["calibrate", "--out", str(afile), "--data", str(SCENES), "--quiet"]) == 2
    assert "is not a folder" in capsys.readouterr().err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.slow
def test_calibrate_joins_a_ray_cluster_by_address(
    tmp_path: Path, shared_cache: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``ray start --head --num-cpus 2`` in a subprocess, then ``--address 127.0.0.1:P``.

    The cluster runs in the foreground (``--block``) in a process group of its own, and
    is stopped by signalling that group: ``ray stop`` would stop every Ray of the machine.
    """
    if ray.is_initialized():  # this process's local Ray of the fast tests
        ray.shutdown()
    exe = shutil.which("ray") or str(Path(sys.executable).with_name("ray"))
    port = _free_port()
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    log = (tmp_path / "ray-start.log").open("w")
    # a temp dir of its own (short: Ray's socket paths must stay < 108 bytes), so the
    # cluster's address file is not left in /tmp/ray for the next ray.init() to join
    temp = tempfile.mkdtemp(prefix="tvray-", dir="/tmp")
    head = subprocess.Popen(
        [exe, "start", "--head", "--block", "--num-cpus", "2", "--port", str(port),
         "--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={temp}"],
        stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while "Ray runtime started" not in (tmp_path / "ray-start.log").read_text():
            assert head.poll() is None, (tmp_path / "ray-start.log").read_text()
            assert time.monotonic() < deadline, "ray start did not come up in 120 s"
            time.sleep(0.5)
        out = tmp_path / "calib"
        code = main(["calibrate", "--data", str(SCENES), "--out", str(out), "--budget", "2",
                     "--address", f"127.0.0.1:{port}", *sets()])  # fmt: skip
        printed = capsys.readouterr().out
        assert code == 0, printed
        assert "2 complete, 0 failed" in printed
        table = pd.read_parquet(out / "trials.parquet")
        assert set(table["status"]) == {COMPLETE} and table["node"].str.len().gt(0).all()
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
            head.wait(timeout=30)
        log.close()
        shutil.rmtree(temp, ignore_errors=True)


TRUE_VEHICLES = 150
"""The synthetic traffic's density: not the default (125), the middle of the 3-point grid."""


@pytest.mark.slow
def test_calibration_recovers_a_known_density_on_a_grid(
    tmp_path: Path, shared_cache: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Synthetic data made with sim.n_vehicles = 150 (default 125); the grid 100 | 150 | 200
    (calibrate.grid_points = 3 on 100:200) must rank 150 first: the grid's resolution,
    +-25 vehicles on the 600 m training ring (and proportionally on synth.ring_m)."""
    if ray.is_initialized():
        ray.shutdown()
    data = tmp_path / "synth"
    space = "calibrate.params=[\"sim.n_vehicles=100:200:int\"]"
    base = [*TINY[:-2], space, "calibrate.grid_points=3", "synth.minutes=3", "synth.envs=2"]
    truth = [*base, f"sim.n_vehicles={TRUE_VEHICLES}"]
    assert main(["synth", "--out", str(data), "--levels", "0", "1", "2", "--quiet",
                 *[a for s in truth for a in ("--set", s)]]) == 0  # fmt: skip
    files = [data / "synthetic-us101.txt.gz"]
    config = load_config(overrides=base)[0]
    result = search(files, tmp_path / "calib", config, budget=3, workers=2, seed=0)
    assert result.complete == 3
    assert sorted(result.trials["sim.n_vehicles"]) == [100, 150, 200]
    assert result.best is not None
    assert result.best["params"]["sim.n_vehicles"] == TRUE_VEHICLES, result.trials
    # the held-out drivers agree
    held = result.trials.set_index("sim.n_vehicles")["heldout_score"]
    assert held.idxmax() == TRUE_VEHICLES
