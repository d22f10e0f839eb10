"""The real NGSIM slices in tests/data/ngsim (tests/data/README.md says what they are)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.ngsim import literal_config

from trafficval.config import FEET_TO_M, load_config
from trafficval.dataset import build_steps
from trafficval.ingest import IngestError, combine, read_source
from trafficval.scene import find_neighbours
from trafficval.steps import decision_steps

CONFIG, _ = load_config()
LITERAL = literal_config()  # no censored edges, the file's speeds, 0.1 m/s stable band
SCENES = "us101_commonroad_scenes.txt.gz"
SIGHT_M = CONFIG.spaces.sight_m


@pytest.fixture(scope="module")
def scenes(ngsim_dir: Path) -> pd.DataFrame:
    frames, _ = read_source(ngsim_dir / SCENES)
    return combine([frames], [SCENES])


def test_scenes_ingest_end_to_end_with_every_vehicle(ngsim_dir: Path, scenes: pd.DataFrame):
    raw = pd.read_csv(ngsim_dir / SCENES, sep=r"\s+", header=None)
    assert len(scenes) == len(raw) == 46_233
    assert scenes.vehicle_id.nunique() == raw[0].nunique() == 681
    # feet become metres exactly; Lane_ID and v_Acc survive
    raw = raw.sort_values([0, 1]).reset_index(drop=True)
    assert np.array_equal(scenes.y_m.to_numpy(), raw[5].to_numpy() * FEET_TO_M)
    assert np.array_equal(scenes.a_mps2.to_numpy(), raw[12].to_numpy() * FEET_TO_M)
    assert np.array_equal(scenes.lane.to_numpy(), raw[13].to_numpy())
    assert sorted(scenes.lane.unique()) == [1, 2, 3, 4, 5, 6, 7, 8]
    # the literal procedure: 3,613 steps of 586 drivers; every track has a partial first
    # step (each starts one frame after a step boundary), 626 a partial last one, and
    # 129 steps are on or into lanes 6-8
    _, literal = decision_steps(scenes, LITERAL)
    assert (literal.decision_steps, literal.drivers, literal.vehicles) == (3_613, 586, 681)
    excluded = {"partial_first": 681, "partial_last": 626, "missing_frames": 0,
                "off_mainline": 129}  # fmt: skip
    assert literal.excluded == {**excluded, "censored_edge": 0}
    # the defaults: 1,011 steps censored at the scenes' edges (the scenes are 100-300 m
    # of road, so a 45 m sight range often leaves them), 2,602 steps of 489 drivers kept
    _, stats = decision_steps(scenes, CONFIG)
    assert (stats.decision_steps, stats.drivers, stats.vehicles) == (2_602, 489, 681)
    assert stats.excluded == {**excluded, "censored_edge": 1_011}
    assert stats.decision_steps + 1_011 == literal.decision_steps
    # the kinematics and the stable band change classes, not which steps are used: the
    # literal procedure with censored edges censors the same number
    _, censored_raw = decision_steps(scenes, literal_config("ingest.censor_edges=true"))
    assert censored_raw == stats


def test_front_neighbours_and_gaps_agree_with_the_files_own_headways(scenes: pd.DataFrame):
    main = (scenes.lane <= 5).to_numpy()
    nb = find_neighbours(scenes.frame, scenes.lane, scenes.y_m, scenes.v_mps, query=main)
    ids = scenes.vehicle_id.to_numpy()
    front = np.where(nb.index[:, 0] >= 0, ids[np.maximum(nb.index[:, 0], 0)], 0)
    pre = scenes.preceding.to_numpy()
    agree = front[main] == pre[main]
    assert agree.mean() > 0.999  # 18 of 44,681 rows differ (odd negative headways in the file)
    both = main & (pre > 0) & (front == pre)
    # Space_Headway is front bumper to front bumper, given to 0.01 ft
    gap_diff = np.abs(nb.gap_m[both, 0] - scenes.space_headway_m.to_numpy()[both])
    assert gap_diff.max() < 0.006 * FEET_TO_M


def test_most_mainline_steps_away_from_scene_ends_have_a_front_neighbour(scenes: pd.DataFrame):
    steps, _ = decision_steps(scenes, CONFIG)
    scene_no = steps.frame // 10_000  # scene k's frames are numbered k * 10000 + ...
    y_end = scenes.groupby(scenes.frame // 10_000).y_m.max()
    y_start = scenes.groupby(scenes.frame // 10_000).y_m.min()
    ego_y = scenes.set_index(["vehicle_id", "frame"]).y_m
    ego_y = ego_y.loc[list(zip(steps.vehicle_id, steps.frame, strict=True))].to_numpy()
    inner = (ego_y < y_end.loc[scene_no].to_numpy() - SIGHT_M) & (
        ego_y > y_start.loc[scene_no].to_numpy() + SIGHT_M
    )
    has_front = steps.front_gap_m.notna().to_numpy()
    assert inner.sum() > 1000
    assert has_front[inner].mean() > 0.9
    # and the front gaps are plausible congested-freeway gaps (metres)
    gaps = steps.front_gap_m[inner & has_front]
    assert 5.0 < gaps.median() < 30.0


def test_car_following_slice_us101_vehicles_give_the_expected_steps(ngsim_dir: Path):
    path = ngsim_dir / "us101_i80_carfollowing_slice.csv.gz"
    steps, _, summary = build_steps([path], LITERAL, use_cache=False)
    # 560: frames 2798-3300 -> steps starting 2800..3290 (50); 2330: 8430-8996 -> 8430..8980 (56)
    assert steps.groupby("vehicle_id").size().to_dict() == {560: 50, 2330: 56}
    assert summary.rows_other_locations == 3296  # the seven I-80 vehicles
    assert set(steps.period) == {"0805am-0820am", "0820am-0835am"}
    assert summary.excluded["partial_first"] == 1 and summary.excluded["partial_last"] == 1
    # the defaults: the slice has the followers only (README), each alone on its recorded
    # road, so all 50 + 56 = 106 steps are censored at the edges
    steps, _, summary = build_steps([path], CONFIG, use_cache=False)
    assert len(steps) == summary.decision_steps == 0
    assert summary.excluded["censored_edge"] == 106
    assert summary.excluded["partial_first"] == 1 and summary.excluded["partial_last"] == 1


def test_dot_export_sample_parses_despite_bom_and_quoted_thousands(ngsim_dir: Path):
    path = ngsim_dir / "dot_export_peachtree_first1000.csv"
    frames, stats = read_source(path, location="peachtree")
    assert len(frames) == stats.rows_read == 1000
    assert set(frames.location) == {"peachtree"}
    assert sorted(frames.lane.unique()) == [1, 2, 11]
    raw = pd.read_csv(path, encoding="utf-8-sig")
    # a plain reader sees text where the export has quoted thousands ("1,156", "9,999.99")
    assert raw.columns[0] == "Vehicle_ID" and not pd.api.types.is_numeric_dtype(raw.Time_Headway)
    assert (frames.space_headway_m.max() / FEET_TO_M) == pytest.approx(1067.21)  # "1,067.21"
    first = frames[(frames.vehicle_id == 352) & (frames.frame == 3380)].iloc[0]
    assert first.length_m == pytest.approx(15 * FEET_TO_M)
    assert first.v_mps == pytest.approx(33.96 * FEET_TO_M)
    with pytest.raises(IngestError, match="matches no rows"):
        read_source(path)  # the default us-101 filter
