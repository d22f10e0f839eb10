"""NGSIM export: the ingest of an exported run recovers the simulator's states and actions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from trafficval.cli.sim import main as sim_main
from trafficval.config import FEET_TO_M, Config, IngestConfig, SimConfig, SpacesConfig
from trafficval.ingest import WHITESPACE_COLUMNS, read_source
from trafficval.policy import Policy, save_policy
from trafficval.sim.core import BatchedSim
from trafficval.sim.drivers import PolicyDriver, mixture_assignment
from trafficval.sim.export import (
    GHOST_ID_BASE,
    export_run,
    sim_steps_table,
    simulate,
    vehicle_ids,
    write_ngsim,
)
from trafficval.sim.level0 import Level0Driver, level0_probs
from trafficval.sim.motion import advance
from trafficval.spaces import Action, StateSpace
from trafficval.steps import decision_steps

SP = SpacesConfig()
# The literal physics (no safety rules): uniform actions collide, so the export's handling
# of colliders is exercised.
RING = SimConfig(n_vehicles=125, safe_following=False)
N_VEHICLES = RING.n_vehicles
# Only the spaces and ingest sections are used here. The round trip proves that the ingest
# recovers the simulator's exact states and actions from a noise-free whole-ring export, so
# it reads the file's own speeds (kinematics "raw": a Savitzky-Golay fit of the positions
# would smooth the kinematics the simulator applied) and takes the literal procedure at the
# road's ends (censor_edges false): with ghost rows at the seam every neighbour of the ring
# is recorded, and the cut seam's test is about exactly the states that censoring excludes.
# Censoring on the cut seam is tested on its own below; spaces are the sim's own (SP), so
# stable_mps needs no change.
CONFIG = Config(ingest=IngestConfig(censor_edges=False, kinematics="raw"), learner=None)


def soft_level0(eps: float, level: int) -> Policy:
    """Level-0 mixed with uniform: lane changes, hard actions and collisions happen."""
    probs = (1 - eps) * level0_probs(SP) + eps / 7
    return Policy(level=level, probs=probs, visits=np.zeros(len(probs), np.int64), spaces=SP)


def mixed_sim(n_envs: int = 2, seed: int = 5) -> BatchedSim:
    drivers = [Level0Driver(SP), PolicyDriver(soft_level0(0.3, 1))]
    asg = mixture_assignment(n_envs, N_VEHICLES, [0.6, 0.4], np.random.default_rng(seed))
    return BatchedSim(n_envs, drivers=drivers, assignment=asg, seed=seed, sim=RING)


def round_trip(
    tmp_path: Path, seam: str, steps: int = 40, collider_ids: str = "keep"
) -> tuple[pd.DataFrame, object]:
    sim = mixed_sim()
    path = tmp_path / f"{seam}-{collider_ids}.txt"
    summary, table = export_run(
        sim, steps, path, seam=seam, keep_steps=True, collider_ids=collider_ids
    )
    frames, _ = read_source(path)
    ingested, stats = decision_steps(frames, CONFIG)
    assert table is not None
    merged = table.merge(
        ingested[["vehicle_id", "frame", "state", "action"]],
        on=["vehicle_id", "frame"],
        how="outer",
        suffixes=("", "_ingest"),
        indicator=True,
    )
    return merged, (summary, stats)


@pytest.mark.parametrize("collider_ids", ["keep", "new"])
def test_round_trip_recovers_every_state_and_action(tmp_path: Path, collider_ids: str) -> None:
    merged, (summary, stats) = round_trip(tmp_path, "ghosts", collider_ids=collider_ids)
    assert (merged["_merge"] != "right_only").all()  # no step the simulator did not make
    lost = merged[merged["_merge"] == "left_only"]
    # the only steps lost are collision steps: with kept ids they miss their last frame,
    # with new ids the old track ends there
    assert lost["collided"].all() and len(lost) == summary.collisions > 0
    lost_as = "missing_frames" if collider_ids == "keep" else "partial_last"
    other = "partial_last" if collider_ids == "keep" else "missing_frames"
    assert stats.excluded[lost_as] == summary.collisions
    assert stats.excluded[other] == 0
    got = merged[merged["_merge"] == "both"]
    assert len(got) == 2 * N_VEHICLES * 40 - summary.collisions
    np.testing.assert_array_equal(got["state"], got["state_ingest"])
    np.testing.assert_array_equal(got["observed_action"], got["action_ingest"])
    assert (got["action_ingest"] >= Action.MOVE_LEFT).sum() > 50  # lane changes were exported
    drivers = merged["vehicle_id"].nunique()
    assert drivers == 2 * N_VEHICLES if collider_ids == "keep" else drivers > 2 * N_VEHICLES


def test_chosen_and_recovered_actions_differ_only_by_documented_effects(tmp_path: Path) -> None:
    merged, (summary, _) = round_trip(tmp_path, "ghosts")
    got = merged[merged["_merge"] == "both"]
    diff = got[got["action"] != got["action_ingest"]]
    maintain_tail = (diff["action"] == Action.MAINTAIN) & ~diff["clamped"]
    explained = diff["clamped"] | diff["blocked"] | maintain_tail
    assert explained.all()
    # a sampled maintain N(0, 0.075) exceeds |a| = 0.25 with probability ~ 0.09 %
    n_maintain = int((got["action"] == Action.MAINTAIN).sum())
    assert int(maintain_tail.sum()) <= max(5, 0.005 * n_maintain)
    assert summary.chosen_not_observed >= len(diff)


def test_cut_seam_loses_only_neighbours_near_the_seam(tmp_path: Path) -> None:
    merged, _ = round_trip(tmp_path, "cut")
    got = merged[merged["_merge"] == "both"]
    bad = got[got["state"] != got["state_ingest"]]
    sight = SP.sight_m
    assert len(bad) > 0
    assert ((bad["y_m"] < sight) | (bad["y_m"] > SimConfig().road_length_m - sight)).all()
    np.testing.assert_array_equal(got["observed_action"], got["action_ingest"])


def test_censored_edges_exclude_the_states_the_cut_seam_misreads(tmp_path: Path) -> None:
    # One ring: environments laid end to end read as one road whose ends are the file's,
    # so only a single ring's seam coincides with the recorded road's ends.
    sim = mixed_sim(n_envs=1)
    path = tmp_path / "cut.txt"
    _, table = export_run(sim, 40, path, seam="cut", keep_steps=True)
    assert table is not None
    frames, _ = read_source(path)
    keys = ["vehicle_id", "frame"]
    literal, _ = decision_steps(frames, CONFIG)
    censored, stats = decision_steps(
        frames, Config(ingest=IngestConfig(censor_edges=True, kinematics="raw"), learner=None)
    )
    lit = table.merge(literal[[*keys, "state"]], on=keys, suffixes=("", "_ingest"))
    misread = lit.loc[lit["state"] != lit["state_ingest"], keys]
    assert len(misread) > 0  # the literal procedure misreads states at the seam
    got = table.merge(censored[[*keys, "state"]], on=keys, suffixes=("", "_ingest"))
    np.testing.assert_array_equal(got["state"], got["state_ingest"])  # none is kept misread
    # every step the literal procedure misread is excluded, and counted as censored
    assert misread.merge(censored[keys], on=keys).empty
    assert len(literal) - len(censored) == stats.excluded["censored_edge"] >= len(misread)


def test_file_layout_units_and_interpolation(tmp_path: Path) -> None:
    sim = BatchedSim(
        1, sim=SimConfig(n_vehicles=30), seed=8, drivers=[PolicyDriver(soft_level0(0.5, 1))]
    )
    run = simulate(sim, 5)
    summary = write_ngsim(run, sim, tmp_path / "run.txt", first_frame=20)
    table = sim_steps_table(run, vehicle_ids(run), 20, 10)
    raw = pd.read_csv(tmp_path / "run.txt", sep=r"\s+", header=None, names=list(WHITESPACE_COLUMNS))
    assert raw.shape[1] == 18 and len(raw) == summary.rows
    assert raw["Frame_ID"].min() == 20 and raw["Frame_ID"].max() == 20 + 50
    np.testing.assert_array_equal(raw["Global_Time"] - 100 * raw["Frame_ID"], 1_600_000_000_000)
    assert (raw["v_Class"] == 2).all()
    assert raw["v_Length"].iloc[0] == pytest.approx(4.5 / FEET_TO_M, abs=1e-4)
    real = raw[raw["Vehicle_ID"] < GHOST_ID_BASE]
    ghosts = raw[raw["Vehicle_ID"] >= GHOST_ID_BASE]
    assert len(ghosts) == summary.ghost_rows and (ghosts["Frame_ID"] % 10 == 0).all()
    counts = real.groupby("Vehicle_ID").size()
    np.testing.assert_array_equal(real.groupby("Vehicle_ID")["Total_Frames"].first(), counts)
    # the frames of step 0 of vehicle 1 lie on the core's kinematics
    rows = real[(real["Vehicle_ID"] == 1) & (real["Frame_ID"] < 30)].sort_values("Frame_ID")
    tau = (rows["Frame_ID"].to_numpy() - 20) * 0.1
    disp, v = advance(run.v[0, 0, 0], run.accel[0, 0, 0], tau, sim.sim.v_min_mps, sim.sim.v_max_mps)
    margin = SP.sight_m + sim.sim.vehicle_length_m
    y_ft = (margin + np.mod(run.y[0, 0, 0] + disp, sim.sim.road_length_m)) / FEET_TO_M
    np.testing.assert_allclose(rows["Local_Y"], y_ft, atol=1e-5)
    np.testing.assert_allclose(rows["v_Vel"], v / FEET_TO_M, atol=1e-5)
    assert (rows["Lane_ID"].iloc[0], len(rows)) == (run.lane[0, 0, 0], 10)
    # lane changers switch Lane_ID at the 5th frame of the step
    changers = table[(table["observed_action"] >= Action.MOVE_LEFT) & ~table["collided"]]
    assert len(changers) > 0
    for _, r in changers.head(5).iterrows():
        track = real[
            (real["Vehicle_ID"] == r.vehicle_id) & (real["Frame_ID"].between(r.frame, r.frame + 10))
        ]
        lanes = track.sort_values("Frame_ID")["Lane_ID"].to_numpy()
        assert (lanes[:5] == lanes[0]).all() and (lanes[5:] == lanes[-1]).all()
        assert lanes[-1] - lanes[0] == (1 if r.observed_action == Action.MOVE_RIGHT else -1)
    # the same-lane leader and its gap
    pre = real[real["Preceding"] > 0].iloc[0]
    lead = real[(real["Vehicle_ID"] == pre["Preceding"]) & (real["Frame_ID"] == pre["Frame_ID"])]
    assert lead["Lane_ID"].item() == pre["Lane_ID"]
    gap = np.mod(lead["Local_Y"].item() - pre["Local_Y"], sim.sim.road_length_m / FEET_TO_M)
    assert gap == pytest.approx(pre["Space_Headway"], abs=1e-3)


def test_truth_and_metadata_are_written_and_atomic(tmp_path: Path) -> None:
    sim = mixed_sim(n_envs=1, seed=2)
    summary, _ = export_run(sim, 5, tmp_path / "mix.txt")
    assert summary.truth_path is not None
    truth = pd.read_csv(summary.truth_path)
    assert set(truth["level"]) == {0, 1} and truth["vehicle_id"].is_unique
    first = truth.set_index("vehicle").loc[range(N_VEHICLES)]
    np.testing.assert_array_equal(first.groupby(level=0)["level"].first(), sim.levels[0])
    meta = Path(summary.meta_path).read_text()
    assert '"kind": "sim-ngsim-export"' in meta and '"ghost_id_base"' in meta
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "mix.meta.json",
        "mix.truth.csv",
        "mix.txt",
    ]
    single, _ = export_run(
        BatchedSim(1, sim=SimConfig(n_vehicles=20), seed=1), 2, tmp_path / "one.txt"
    )
    assert single.truth_path is None


def test_same_seed_same_file(tmp_path: Path) -> None:
    for name in ("a", "b"):
        export_run(BatchedSim(1, sim=SimConfig(n_vehicles=40), seed=4), 6, tmp_path / f"{name}.txt")
    assert (tmp_path / "a.txt").read_bytes() == (tmp_path / "b.txt").read_bytes()


def test_cli_writes_an_ingestable_file_and_reports_errors(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    pol = save_policy(soft_level0(0.2, 2), tmp_path / "pol" / "level-2")
    out = tmp_path / "run.txt"
    argv = [
        "--policy",
        str(pol),
        "--out",
        str(out),
        "--minutes",
        "0.25",
        "--vehicles",
        "40",
        "--seed",
        "3",
        "--quiet",
    ]
    assert sim_main(argv) == 0
    frames, _ = read_source(out)
    steps, _ = decision_steps(frames, CONFIG)
    assert len(steps) > 0.9 * 15 * 40
    assert steps["state"].max() < StateSpace(SP).size
    assert sim_main(["--out", str(out), "--minutes", "0.1", "--quiet"]) == 0  # the rule
    assert sim_main(["--policy", str(tmp_path / "nope"), "--out", str(out), "--minutes", "1"]) == 2
    with pytest.raises(SystemExit) as exit_:  # a usage error, before any work
        sim_main(["--out", str(out), "--minutes", "0"])
    assert exit_.value.code == 2
    assert sim_main(["--out", str(out), "--minutes", "1", "--vehicles", "5000"]) == 2
    err = capsys.readouterr().err
    assert err.count("trafficval: error:") == 2
    assert "argument --minutes: must be in (0, " in err  # argparse's usage error
