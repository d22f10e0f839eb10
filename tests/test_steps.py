"""Decision steps on a hand-built US-101 file: every state, action and exclusion is known.

The hand-made tracks test the mechanics of the literal procedure (``CONFIG``:
:func:`support.ngsim.literal_config`, no censored edges, the file's speeds, the
authors' 0.1 m/s stable band); the tests after them show what the defaults add:
censored edge slots and Savitzky-Golay kinematics.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.ngsim import Track, literal_config, raw_table, write_whitespace

from trafficval.config import FEET_TO_M, load_config
from trafficval.ingest import combine, read_source
from trafficval.spaces import Action, Distance, Motion
from trafficval.steps import decision_steps

# the literal procedure: with the defaults' censored edges vehicles 1, 2, 7 and 8 (at
# the ends of this road) would lose their steps (test_the_defaults_censor_the_road_ends)
CONFIG = literal_config()
DEFAULTS, _ = load_config()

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
        "censored_edge": 0,  # not censored in the literal procedure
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
    cfg = literal_config("ingest.accel_source='v_acc'")  # v_acc is read with raw kinematics
    table, _ = decision_steps(combine([frames], ["x"]), cfg)
    ref, _ = decision_steps(combine([frames], ["x"]), CONFIG)
    assert table.action.tolist() == ref.action.tolist()


def test_unsorted_frame_table_is_rejected(steps, tmp_path: Path) -> None:
    path = write_whitespace(raw_table(TRACKS[:1]), tmp_path / "x.txt")
    frames, _ = read_source(path)
    with pytest.raises(ValueError, match="sorted"):
        decision_steps(frames.iloc[::-1].reset_index(drop=True), CONFIG)


@pytest.mark.parametrize("config", [CONFIG, DEFAULTS], ids=["literal", "defaults"])
def test_steps_by_period_equal_the_whole_table(tmp_path: Path, config) -> None:
    """Periods are independent: computing them apart (in two threads) changes nothing,
    the road's ends of the censored edge slots included (they are per instant of a period)."""
    from concurrent.futures import ThreadPoolExecutor

    from trafficval.steps import decision_steps_by_period

    tables, labels = [], []
    for period in ("0750am-0805am", "0805am-0820am"):
        path = write_whitespace(raw_table(TRACKS), tmp_path / f"trajectories-{period}.txt")
        tables.append(read_source(path)[0])
        labels.append(str(path))
    both = combine(tables, labels)
    whole, whole_stats = decision_steps(both, config)
    with ThreadPoolExecutor(2) as pool:
        split, split_stats = decision_steps_by_period(both, config, pool)
    pd.testing.assert_frame_equal(split, whole)
    assert split_stats == whole_stats
    assert split_stats.decision_steps > 0 and whole["period"].nunique() == 2


# ------------------------------------------------------------------ what the defaults add


def steps_of(tmp_path: Path, raw: pd.DataFrame, config) -> tuple[pd.DataFrame, object]:
    path = write_whitespace(raw, tmp_path / "trajectories-0750am-0805am.txt")
    frames, _ = read_source(path)
    return decision_steps(combine([frames], [str(path)]), config)


def test_the_defaults_censor_the_road_ends(steps, tmp_path: Path) -> None:
    """TRACKS with the default config: the steps at this road's two ends are censored.

    Vehicles 1 and 2 are the rearmost of the road (their rear-left and rear-right slots
    are empty and 45 m behind them is before the road's recorded start), 7 and 8 the
    frontmost (slots ahead of them are empty and reach past the road's end): their
    5 + 5 + 2 + 2 = 14 steps are censored_edge. Vehicles 3-6 are between others
    (the road reaches 45 m beyond them both ways), so their steps stay, as in the
    literal procedure.
    """
    table, stats = steps_of(tmp_path, raw_table(TRACKS), DEFAULTS)
    assert table.groupby("vehicle_id").size().to_dict() == {3: 3, 4: 2, 5: 1, 6: 2}
    assert stats.excluded["censored_edge"] == 14
    literal, literal_stats = steps
    assert stats.decision_steps + 14 == literal_stats.decision_steps == len(literal)
    assert {k: v for k, v in stats.excluded.items() if k != "censored_edge"} == {
        k: v for k, v in literal_stats.excluded.items() if k != "censored_edge"
    }


ONE_STEP = range(0, 11)  # frames 0..10: one decision step, 0-10
EGO = Track(1, ONE_STEP, 3, 500.0, 10.0)  # lane 3: every slot is on a modelled lane
FRONT_LEFT = Track(2, ONE_STEP, 2, 510.0, 10.0)
FRONT_RIGHT = Track(3, ONE_STEP, 4, 510.0, 10.0)
REAR_LEFT = Track(4, ONE_STEP, 2, 490.0, 10.0)
REAR_RIGHT = Track(5, ONE_STEP, 4, 490.0, 10.0)
FOLLOWER = Track(6, ONE_STEP, 3, 400.0, 10.0)  # 100 m behind: the road starts at 400 m
LEADER_BEYOND_SIGHT = Track(7, ONE_STEP, 3, 600.0, 10.0)  # 100 m ahead, beyond 45 m
# the ego has every slot filled but the front; the road ends at 510 m < 500 + 45 m
NO_LEADER = [EGO, FRONT_LEFT, FRONT_RIGHT, REAR_LEFT, REAR_RIGHT, FOLLOWER]


def test_an_empty_front_slot_near_the_road_end_is_censored(tmp_path: Path) -> None:
    table, stats = steps_of(tmp_path, raw_table(NO_LEADER), DEFAULTS)
    assert EGO.vehicle_id not in set(table.vehicle_id)
    # nobody is kept: the follower's rear slots reach before the road's start, the
    # others' front slots past its end (510 m)
    assert len(table) == 0 and stats.excluded["censored_edge"] == 6


def test_a_recorded_leader_beyond_sight_makes_the_front_slot_observable(tmp_path: Path) -> None:
    table, stats = steps_of(tmp_path, raw_table([*NO_LEADER, LEADER_BEYOND_SIGHT]), DEFAULTS)
    ego = table[table.vehicle_id == EGO.vehicle_id]
    assert len(ego) == 1
    # a leader recorded 100 m ahead: the road covers the sight range, the slot is seen
    # empty within 45 m, so far and distancing
    assert (ego.front_distance.item(), ego.front_motion.item()) == (
        Distance.FAR, Motion.DISTANCING,
    )  # fmt: skip
    assert ego.front_gap_m.item() == pytest.approx(100.0)
    # only the two vehicles at the road's ends are left out: the follower (rear slots)
    # and the leader (front slot)
    assert sorted(table.vehicle_id) == [1, 2, 3, 4, 5]
    assert stats.excluded["censored_edge"] == 2


def test_an_empty_rear_slot_near_the_road_start_is_censored(tmp_path: Path) -> None:
    # the ego's rear-left is empty; its follower at 480 m is the road's rearmost vehicle,
    # so 45 m behind the ego (455 m) lies before the recorded road
    near = Track(6, ONE_STEP, 3, 480.0, 10.0)
    scene = [EGO, FRONT_LEFT, FRONT_RIGHT, REAR_RIGHT, near, LEADER_BEYOND_SIGHT]
    table, _ = steps_of(tmp_path, raw_table(scene), DEFAULTS)
    assert EGO.vehicle_id not in set(table.vehicle_id)
    # a vehicle recorded 200 m behind on lane 2 (beyond sight) makes the slot observable
    far_rear_left = Track(4, ONE_STEP, 2, 300.0, 10.0)
    table, _ = steps_of(tmp_path, raw_table([*scene, far_rear_left]), DEFAULTS)
    ego = table[table.vehicle_id == EGO.vehicle_id]
    assert len(ego) == 1
    assert (ego.rear_left_distance.item(), ego.rear_left_motion.item()) == (
        Distance.FAR, Motion.DISTANCING,
    )  # fmt: skip
    assert (ego.rear_right_distance.item(), ego.rear_right_motion.item()) == (
        Distance.CLOSE, Motion.STABLE,
    )  # fmt: skip


def test_without_censoring_an_empty_slot_at_the_road_end_is_absent(tmp_path: Path) -> None:
    config, _ = load_config(overrides=["ingest.censor_edges=false"])  # only this changed
    table, stats = steps_of(tmp_path, raw_table(NO_LEADER), config)
    assert stats.excluded["censored_edge"] == 0 and len(table) == 6
    ego = table[table.vehicle_id == EGO.vehicle_id]
    assert (ego.front_distance.item(), ego.front_motion.item()) == (
        Distance.FAR, Motion.DISTANCING,
    )  # fmt: skip
    assert np.isnan(ego.front_gap_m.item())  # absent, not a vehicle beyond sight


def test_savgol_kinematics_give_the_exact_acceleration_of_a_cubic_track(tmp_path: Path) -> None:
    """Speeds and accelerations from the positions: a polynomial track of degree <= 3 is
    reproduced exactly by the cubic Savitzky-Golay fit (edges included), whatever the
    file's speed column says."""
    jerk = 1.0  # m/s^3, vehicle 3: a(t) = t, mean over step k is (2k + 1) / 2
    tracks = [
        Track(1, range(0, 41), 3, 100.0, 20.0, 1.0),  # accelerate
        Track(2, range(0, 31), 3, 400.0, 15.0, -4.0),  # hard decelerate
        Track(3, range(0, 41), 3, 900.0, 10.0),  # cubic: Local_Y replaced below
    ]
    raw = raw_table(tracks)
    cubic = raw.Vehicle_ID == 3
    t = raw.loc[cubic, "Frame_ID"] * 0.1
    raw.loc[cubic, "Local_Y"] = (900.0 + 10.0 * t + jerk * t**3 / 6.0) / FEET_TO_M
    raw["v_Vel"] = 15.0 / FEET_TO_M  # a file speed that contradicts every position
    savgol, _ = load_config(overrides=["ingest.censor_edges=false"])  # lone vehicles
    table, _ = steps_of(tmp_path, raw, savgol)
    accel = {v: g.accel_mps2.tolist() for v, g in table.groupby("vehicle_id")}
    np.testing.assert_allclose(accel[1], [1.0] * 4, atol=1e-8)
    np.testing.assert_allclose(accel[2], [-4.0] * 3, atol=1e-8)
    np.testing.assert_allclose(accel[3], [0.5, 1.5, 2.5, 3.5], atol=1e-8)
    assert actions(table, 1) == [Action.ACCELERATE] * 4
    assert actions(table, 2) == [Action.HARD_DECELERATE] * 3
    assert actions(table, 3) == [Action.ACCELERATE] * 3 + [Action.HARD_ACCELERATE]
    # the step's speed is the fitted one: 20 + 1 m/s^2 x (0, 1, 2, 3) s
    np.testing.assert_allclose(
        table.loc[table.vehicle_id == 1, "v_mps"], [20.0, 21.0, 22.0, 23.0], atol=1e-8
    )
    # the same file with the file's speeds: a constant 15 m/s is "maintain" everywhere
    raw_kin, _ = load_config(overrides=["ingest.censor_edges=false", "ingest.kinematics='raw'"])
    table, _ = steps_of(tmp_path, raw, raw_kin)
    assert set(table.action) == {Action.MAINTAIN} and len(table) == 11
