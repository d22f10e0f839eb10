"""Synthetic traffic recorded as NGSIM records a road: the 640 m window, passages, the file.

What a camera over ``[0, window_m)`` of the ring sees (trafficval/sim/window.py): a
new vehicle id per passage, nothing outside the window, the simulated motion exactly
(before the measurement model), and an FHWA file the ingest reads back to the same
frame table and the same decision steps.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from trafficval.config import load_config
from trafficval.ingest import read_source
from trafficval.observable import agreement, ingest_recording, record, synthetic_config
from trafficval.sim.export import BASE_TIME_MS, simulate
from trafficval.sim.window import window_frames, write_fhwa
from trafficval.steps import decision_steps
from trafficval.synth import mixture_sim

# clean recordings: no noise, and the file's exact kinematics (the raw speeds are the sim's)
CLEAN, _ = load_config(overrides=["synth.noise='none'", "ingest.kinematics='raw'"])
WINDOW_M = CLEAN.synth.window_m


@pytest.fixture(scope="module")
def rec():
    return record({0: None}, CLEAN, envs=2, minutes=2.0, seed=5)


def test_only_the_window_is_recorded_and_each_passage_has_its_own_id(rec) -> None:
    f = rec.frames
    assert f["y_m"].between(0.0, WINDOW_M, inclusive="left").all()
    # one passage = consecutive frames of one vehicle slot, inside the window
    per_id = f.groupby("vehicle_id")["frame"].agg(["min", "max", "size"])
    assert (per_id["max"] - per_id["min"] + 1 == per_id["size"]).all()  # no gaps
    assert rec.window.passages == len(per_id) == len(rec.truth)
    # a passage crosses the window at most once: its track spans at most the window
    span = f.groupby("vehicle_id")["y_m"].agg(lambda y: y.max() - y.min())
    assert (span < WINDOW_M).all()
    # the slot of every passage is one simulated vehicle, at the level it drives
    truth = rec.truth.set_index("vehicle_id")
    assert (truth["level"] == 0).all()
    assert set(truth["env"]) == {0, 1}


def test_the_frames_lie_on_the_simulated_motion(rec) -> None:
    """At decision frames the recorded positions and speeds are the simulator's own."""
    f = rec.frames[rec.frames["frame"] % 10 == 0]
    tr = rec.truth.set_index("vehicle_id")
    env = tr["env"].reindex(f["vehicle_id"]).to_numpy()
    veh = tr["vehicle"].reindex(f["vehicle_id"]).to_numpy()
    w = rec.window
    k = (f["frame"].to_numpy() - w.first_frame - env * w.ring_frames) // 10
    inside = k < rec.run.n_steps
    assert inside.mean() > 0.99
    y = rec.run.y[k[inside], env[inside], veh[inside]]
    v = rec.run.v[k[inside], env[inside], veh[inside]]
    np.testing.assert_allclose(f["y_m"].to_numpy()[inside], y, atol=1e-9)
    np.testing.assert_allclose(f["v_mps"].to_numpy()[inside], v, atol=1e-12)


def test_clean_ingest_recovers_every_state_and_action_it_keeps(rec) -> None:
    """Censored edge slots are what the window hides: excluded, every other step exact."""
    steps, stats = ingest_recording(rec, CLEAN)
    a = agreement(steps)
    assert a.steps > 5_000
    assert a.state == 1.0 and a.action == 1.0
    assert stats.excluded["censored_edge"] > 0
    # without the censoring the hidden neighbours are taken as absent: states go wrong
    literal = replace(CLEAN, ingest=replace(CLEAN.ingest, censor_edges=False))
    steps_lit, stats_lit = ingest_recording(rec, literal)
    assert stats_lit.excluded["censored_edge"] == 0
    assert len(steps_lit) == len(steps) + stats.excluded["censored_edge"]
    assert agreement(steps_lit).state < 0.99


def test_the_file_reads_back_to_the_same_decision_steps(rec, tmp_path: Path) -> None:
    path = tmp_path / "synthetic-us101.txt.gz"
    rows = write_fhwa(rec.frames, path, base_time_ms=BASE_TIME_MS)
    assert rows == len(rec.frames)
    back, _ = read_source(path)
    assert len(back) == len(rec.frames)
    np.testing.assert_allclose(back["y_m"], rec.frames["y_m"], atol=0.001 * 0.3048)
    mem, _ = decision_steps(rec.frames, CLEAN)
    disk, _ = decision_steps(back, CLEAN)
    keys = ["vehicle_id", "frame"]
    pd.testing.assert_frame_equal(
        mem[keys].reset_index(drop=True), disk[keys].reset_index(drop=True)
    )
    # the file has NGSIM's precision (0.001 ft): a class flips only within that of a threshold
    for col in ("state", "action"):
        assert (mem[col].to_numpy() == disk[col].to_numpy()).mean() > 0.999
    # reproducible bytes: no time or name in the gzip header
    again = tmp_path / "again.txt.gz"
    write_fhwa(rec.frames, again, base_time_ms=BASE_TIME_MS)
    assert again.read_bytes() == path.read_bytes()


def test_a_ring_too_short_for_the_window_is_refused() -> None:
    cfg = synthetic_config(CLEAN)
    sim, _, _ = mixture_sim({0: None}, replace(cfg, synth=CLEAN.synth), envs=1, seed=1)
    run = simulate(sim, 2)
    with pytest.raises(ValueError, match="longer than the window"):
        window_frames(run, sim, window_m=cfg.sim.road_length_m - 10.0)
    with pytest.raises(ValueError, match="window_m must be > 0"):
        window_frames(run, sim, window_m=0.0)


def test_the_synthetic_ring_keeps_the_training_density() -> None:
    cfg = synthetic_config(CLEAN)
    dens = CLEAN.sim.n_vehicles / CLEAN.sim.road_length_m
    assert cfg.sim.road_length_m == CLEAN.synth.ring_m
    assert abs(cfg.sim.n_vehicles / cfg.sim.road_length_m - dens) < 1e-3


def test_the_synth_command_writes_the_window_or_the_whole_ring(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from trafficval.cli import main

    args = ["--levels", "0", "--minutes", "1", "--envs", "1", "--quiet"]
    assert main(["synth", "--out", str(tmp_path / "w"), "--noise", "none", *args]) == 0
    files = sorted(p.name for p in (tmp_path / "w").iterdir())
    assert files == ["synthetic-us101.meta.json", "synthetic-us101.txt.gz", "truth.csv"]
    import json

    meta = json.loads((tmp_path / "w" / "synthetic-us101.meta.json").read_text())
    assert meta["synth"]["window_m"] == 640.0 and meta["synth"]["noise"] == "none"
    # a clean window, smoothed by the default kinematics: only the smoothing's blur of the
    # 1 s steps changes a class (the noise is what costs ~20 points: test_observable.py)
    assert 0.95 < meta["summary"]["agreement"]["action"] < 1.0
    assert main(["synth", "--out", str(tmp_path / "r"), "--window", "0", *args]) == 0
    assert (tmp_path / "r" / "synthetic-us101.txt").is_file()
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        main(["synth", "--out", str(tmp_path / "x"), "--window", "-5", *args])
    assert exit_.value.code == 2
    assert "must be a length >= 0 m" in capsys.readouterr().err
