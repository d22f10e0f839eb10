"""Decision steps on a hand-built US-101 file: every state, action and exclusion is known."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.ngsim import Track, raw_table, write_whitespace

from trafficval.config import load_config
from trafficval.ingest import combine, read_source
from trafficval.spaces import Action, Distance, Motion
from trafficval.steps import decision_steps

CONFIG, _ = load_config()

TRACKS = [
    # 1: lane 3, accelerating at 1 m/s^2 from frame 5 (partial first step 5-10)
    Track(1, range(5, 61), 3, 100.0, 20.0, 1.0),
    # 2: 20 m ahead of 1 with the same motion: front of 1 is nominal and stable
    Track(2, range(5, 61), 3, 120.0, 20.0, 1.0),
    # 3: lane 2 -> 1 at frame 25 (move left in step 20-30), far from everyone
    Track(3, range(10, 41), [2] * 15 + [1] * 16, 400.0, 15.0),
    # 4: lane 4 -> 5 at frame 15 (move right in step 10-20), ends at 33 (partial last)
    Track(4, range(10, 34), [4] * 5 + [5] * 19, 700.0, 15.0),
    # 5: frame 20 missing: steps 10-20 and 20-30 incomplete, 30-40 used
    Track(5, [*range(10, 20), *range(21, 41)], 1, 1000.0, 15.0),
    # 6: lane 5 then onto lane 6 (auxiliary) at frame 33: steps 30-40, 40-50 off the mainline
    Track(6, range(10, 51), [5] * 23 + [6] * 18, 1300.0, 15.0),
    # 7: hard braking at -4 m/s^2, 8 m behind 8 in lane 4 (close, approaching)
    Track(7, range(0, 21), 4, 1600.0, 25.0, -4.0),
    Track(8, range(0, 21), 4, 1608.0, 10.0, 0.0),
    # 9: a vehicle on lane 6 right of 7: never a neighbour
    Track(9, range(0, 21), 6, 1605.0, 10.0, 0.0),
]


@pytest.fixture(scope="module")
def steps(tmp_path_factory: pytest.TempPathFactory) -> tuple[pd.DataFrame, object]:
    path = tmp_path_factory.mktemp("steps") / "trajectories-0750am-0805am.txt"
    write_whitespace(raw_table(TRACKS), path)
    frames, _ = read_source(path)
    return decision_steps(combine([frames], [str(path)]), CONFIG)


def actions(steps: pd.DataFrame, vid: int) -> list[int]:
    return steps.loc[steps.vehicle_id == vid, "action"].tolist()


def test_steps_per_vehicle_and_exclusions(steps) -> None:
    table, stats = steps
    counts = table.groupby("vehicle_id").size().to_dict()
    assert counts == {1: 5, 2: 5, 3: 3, 4: 2, 5: 1, 6: 2, 7: 2, 8: 2}
    assert stats.excluded == {
        "partial_first": 2,  # vehicles 1 and 2 start at frame 5
        "partial_last": 1,  # vehicle 4 ends at frame 33
        "missing_frames": 2,  # vehicle 5
        "off_mainline": 4,  # vehicle 6 (2 steps) and vehicle 9 (2 steps)
    }
    assert stats.decision_steps == len(table) == 22
    assert stats.drivers == 8
    assert set(table.period) == {"0750am-0805am"} and set(table.location) == {"us-101"}
    assert table.t_s.tolist()[:5] == [1.0, 2.0, 3.0, 4.0, 5.0]


def test_actions(steps) -> None:
    table, _ = steps
    assert actions(table, 1) == [Action.ACCELERATE] * 5
    assert actions(table, 3) == [Action.MAINTAIN, Action.MOVE_LEFT, Action.MAINTAIN]
    assert actions(table, 4) == [Action.MOVE_RIGHT, Action.MAINTAIN]
    assert actions(table, 7) == [Action.HARD_DECELERATE] * 2
    np.testing.assert_allclose(table.loc[table.vehicle_id == 1, "accel_mps2"], 1.0, atol=1e-9)


def test_states(steps) -> None:
    table, _ = steps
    v1 = table[table.vehicle_id == 1].iloc[0]
    assert (v1.front_distance, v1.front_motion) == (Distance.NOMINAL, Motion.STABLE)
    assert v1.front_gap_m == pytest.approx(20.0)
    assert v1.lane_position == 1  # lane 3: middle
    for slot in ("front_left", "front_right", "rear_left", "rear_right"):
        assert (v1[f"{slot}_distance"], v1[f"{slot}_motion"]) == (Distance.FAR, Motion.DISTANCING)
    v2 = table[table.vehicle_id == 2].iloc[0]
    assert (v2.front_distance, v2.front_motion) == (Distance.FAR, Motion.DISTANCING)
    v7 = table[table.vehicle_id == 7].iloc[0]
    assert (v7.front_distance, v7.front_motion) == (Distance.CLOSE, Motion.APPROACHING)
    assert v7.front_closing_mps == pytest.approx(15.0)
    # lane 6 next to vehicle 7 is not modelled: rear-right/front-right stay absent
    assert v7.front_right_distance == Distance.FAR and v7.rear_right_motion == Motion.DISTANCING
    v3 = table[table.vehicle_id == 3]
    assert v3.lane_position.tolist() == [1, 1, 0]  # lane 2, 2, then 1 = leftmost
    v4 = table[table.vehicle_id == 4]
    assert v4.lane_position.tolist() == [1, 2]  # lane 4, then 5 = rightmost


def test_v_acc_source_gives_the_same_actions_here(tmp_path: Path) -> None:
    path = write_whitespace(raw_table(TRACKS), tmp_path / "x.txt")
    frames, _ = read_source(path)
    cfg, _ = load_config(overrides=["ingest.accel_source='v_acc'"])
    table, _ = decision_steps(combine([frames], ["x"]), cfg)
    ref, _ = decision_steps(combine([frames], ["x"]), CONFIG)
    assert table.action.tolist() == ref.action.tolist()


def test_unsorted_frame_table_is_rejected(steps, tmp_path: Path) -> None:
    path = write_whitespace(raw_table(TRACKS[:1]), tmp_path / "x.txt")
    frames, _ = read_source(path)
    with pytest.raises(ValueError, match="sorted"):
        decision_steps(frames.iloc[::-1].reset_index(drop=True), CONFIG)


def test_steps_by_period_equal_the_whole_table(tmp_path: Path) -> None:
    """Periods are independent: computing them apart (in two threads) changes nothing."""
    from concurrent.futures import ThreadPoolExecutor

    from trafficval.steps import decision_steps_by_period

    tables, labels = [], []
    for period in ("0750am-0805am", "0805am-0820am"):
        path = write_whitespace(raw_table(TRACKS), tmp_path / f"trajectories-{period}.txt")
        tables.append(read_source(path)[0])
        labels.append(str(path))
    both = combine(tables, labels)
    whole, whole_stats = decision_steps(both, CONFIG)
    with ThreadPoolExecutor(2) as pool:
        split, split_stats = decision_steps_by_period(both, CONFIG, pool)
    pd.testing.assert_frame_equal(split, whole)
    assert split_stats == whole_stats
    assert split_stats.decision_steps > 0 and whole["period"].nunique() == 2
