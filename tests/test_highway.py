"""Level-k drivers in highway-env (:mod:`trafficval.highway`).

What is pinned: a :class:`LevelKVehicle` sees highway-env's road as the data are seen
(the five slots by the data's definitions, through the one quantiser: checked on a
hand-built road with exact gaps, and on every decision of 30 vehicles in ``highway-v0``
against a brute-force recomputation), chooses what its policy says (a deterministic
policy and the level-0 rule exactly, a stochastic one by an exact-in-distribution
multinomial test), moves by the acceleration it sampled and changes lane within the
step, and the errors of :func:`use_policies` name the folder or file.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-v0, merge-v0)
import numpy as np
import pytest
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

from trafficval import highway
from trafficval.config import SimConfig, SpacesConfig
from trafficval.highway import (
    LevelKVehicle,
    neighbour_table,
    ngsim_lane,
    observe_road,
    use_policies,
)
from trafficval.policy import Policy, PolicyError, save_policy
from trafficval.scene import SLOT_GEOMETRY
from trafficval.sim.drivers import PolicyDriver
from trafficval.sim.level0 import level0_actions
from trafficval.sim.motion import sample_acceleration
from trafficval.spaces import N_ACTIONS, Action, Slot, StateSpace, classify_action, observe
from trafficval.stats import multinomial_test

SPACES = SpacesConfig()
LEVELK = "trafficval.highway.LevelKVehicle"


@pytest.fixture(autouse=True)
def _no_traffic_left() -> Iterator[None]:
    """Each test sets its own traffic; none leaks into the next."""
    yield
    highway._TRAFFIC = None


# ------------------------------------------------------------------ the hand-built road
def _road(lanes: int = 5) -> Road:
    return Road(network=RoadNetwork.straight_road_network(lanes, speed_limit=30))


def _car(road: Road, x: float, lane_id: int, speed: float, length: float = 5.0) -> Vehicle:
    """A vehicle whose centre is at ``x`` on highway-env lane ``lane_id`` (lane 0 leftmost)."""
    v = Vehicle(road, [x, 4.0 * lane_id], heading=0.0, speed=speed)
    v.LENGTH = length  # an instance's own length: the gap is between front bumpers
    road.vehicles.append(v)
    return v


def _scene() -> tuple[Vehicle, np.ndarray, np.ndarray]:
    """An ego in NGSIM lane 3 and one neighbour of each kind, with their exact slots."""
    road = _road()
    ego = _car(road, 100.0, 2, 20.0)  # front bumper 102.5
    _car(road, 112.0, 2, 18.0)  # front: bumper 114.5, gap 12, closing 20 - 18
    _car(road, 130.0, 2, 10.0)  # further ahead: not the front slot
    _car(road, 110.0, 1, 20.0, length=10.0)  # front_left truck: bumper 115, gap 12.5, c 0
    _car(road, 90.0, 1, 25.0)  # rear_left: bumper 92.5, gap 10, closing 25 - 20
    _car(road, 60.0, 1, 30.0)  # further behind: not the rear slot
    _car(road, 160.0, 3, 20.0)  # front_right: gap 60, beyond the 45 m sight: absent
    _car(road, 100.0, 3, 19.0)  # rear_right: level with the ego is behind, gap 0, c -1
    _car(road, 101.0, 4, 0.0)  # two lanes over: nobody's neighbour
    gap = np.array([12.0, 12.5, np.nan, 10.0, 0.0])
    closing = np.array([2.0, 0.0, np.nan, 5.0, -1.0])
    return ego, gap, closing


def test_slots_on_a_hand_built_road_are_the_datas_definitions() -> None:
    ego, gap, closing = _scene()
    got_gap, got_closing, lane = neighbour_table(ego, SPACES)
    np.testing.assert_array_equal(got_gap, gap)
    np.testing.assert_array_equal(got_closing, closing)
    assert lane == 3


@pytest.mark.parametrize("own_speed", [False, True])
def test_the_state_is_spaces_observe_of_those_slots(own_speed: bool) -> None:
    spaces = SpacesConfig(own_speed=own_speed)
    ego, gap, closing = _scene()
    obs = observe_road(ego, spaces)
    d, m, lp, st = observe(gap[None], closing[None], [3], spaces, speed_mps=[20.0])
    assert obs.state == int(st[0])
    np.testing.assert_array_equal(obs.distance, d[0])
    np.testing.assert_array_equal(obs.motion, m[0])
    assert obs.lane_pos == int(lp[0]) and obs.speed_mps == 20.0
    # front nominal & approaching, front_right absent (far, distancing), rear_right close
    assert (obs.distance[Slot.FRONT], obs.motion[Slot.FRONT]) == (1, 0)
    assert (obs.distance[Slot.FRONT_RIGHT], obs.motion[Slot.FRONT_RIGHT]) == (2, 2)
    assert obs.distance[Slot.REAR_RIGHT] == 0


def test_edge_lanes_have_no_outer_slots_and_map_to_the_lane_positions() -> None:
    road = _road(4)
    ego = _car(road, 50.0, 0, 20.0)
    _car(road, 60.0, 1, 20.0)
    gap, _, lane = neighbour_table(ego, SPACES)
    assert lane == 1 and np.isnan(gap[[Slot.FRONT, Slot.FRONT_LEFT, Slot.REAR_LEFT]]).all()
    assert gap[Slot.FRONT_RIGHT] == 10.0
    # the state knows leftmost / middle / rightmost on any width
    assert [ngsim_lane(k, 4, 5) for k in range(4)] == [1, 2, 3, 5]
    assert [ngsim_lane(k, 5, 5) for k in range(5)] == [1, 2, 3, 4, 5]
    assert [ngsim_lane(k, 7, 5) for k in range(7)] == [1, 2, 3, 4, 4, 4, 5]
    assert ngsim_lane(0, 1, 5) == 1


# ----------------------------------------------------------------- 30 vehicles, highway-v0
def _brute_force_states(env: Any, spaces: SpacesConfig) -> dict[int, int]:
    """Every level-k vehicle's state, recomputed from scratch on the straight road of
    highway-v0 (lane id + 1, front bumper = x + length / 2, speed along x)."""
    road = env.unwrapped.road
    cars = [
        (v, v.lane_index[2] + 1, v.position[0] + v.LENGTH / 2, v.speed * math.cos(v.heading))
        for v in road.vehicles
    ]
    out = {}
    for v, lane, y, sp in cars:
        if not isinstance(v, LevelKVehicle) or v.crashed:
            continue
        gap, closing = np.full(5, np.nan), np.full(5, np.nan)
        for slot, dl, ahead in SLOT_GEOMETRY:
            near = None
            for o, lo, yo, so in cars:
                if o is v or lo != lane + dl or (yo > y) != ahead:
                    continue
                if near is None or abs(yo - y) < abs(near[0] - y):
                    near = (yo, so)
            if near is not None and abs(near[0] - y) <= spaces.sight_m:
                gap[slot] = abs(near[0] - y)
                closing[slot] = sp - near[1] if ahead else near[1] - sp
        st = observe(gap[None], closing[None], [lane], spaces, speed_mps=[v.speed])[3]
        out[id(v)] = int(st[0])
    return out


def _deterministic(spaces: SpacesConfig) -> Policy:
    """One action per state (any of the seven), spread over the state ids."""
    size = StateSpace(spaces).size
    probs = np.zeros((size, N_ACTIONS))
    probs[np.arange(size), (np.arange(size) * 7919) % N_ACTIONS] = 1.0
    return Policy(1, probs, np.zeros(size, np.int64), spaces, metadata={"trainer": "test"})


PMF = {  # level 2's rows by the front slot's distance class: close, nominal, far
    0: [0.05, 0.05, 0.45, 0.0, 0.3, 0.1, 0.05],
    1: [0.3, 0.2, 0.3, 0.0, 0.05, 0.1, 0.05],
    2: [0.25, 0.45, 0.05, 0.05, 0.0, 0.1, 0.1],
}


def _stochastic(spaces: SpacesConfig) -> Policy:
    space = StateSpace(spaces)
    d, _, _ = space.decode(np.arange(space.size))
    probs = np.array([PMF[k] for k in range(3)])[d[:, Slot.FRONT]]
    return Policy(2, probs, np.zeros(space.size, np.int64), spaces, metadata={"trainer": "test"})


def _highway(n_vehicles: int = 30, **extra: Any) -> Any:
    config = {
        "lanes_count": 5, "vehicles_count": n_vehicles, "duration": 100,
        "simulation_frequency": 5, "policy_frequency": 1, "other_vehicles_type": LEVELK,
        **extra,
    }  # fmt: skip
    return gym.make("highway-v0", config=config)


def test_thirty_level_k_vehicles_in_highway_v0_follow_their_policies(tmp_path: Path) -> None:
    folder = tmp_path / "policies"
    save_policy(_deterministic(SPACES), folder / "level-1")
    save_policy(_stochastic(SPACES), folder / "level-2")
    traffic = use_policies(folder, weights=[1, 1, 2], seed=7)  # levels 0 (the rule), 1, 2
    assert traffic.levels == (0, 1, 2) and traffic.sim == SimConfig()
    env = _highway()
    env.reset(seed=3)
    cars = [v for v in env.unwrapped.road.vehicles if isinstance(v, LevelKVehicle)]
    assert len(cars) == 30 and {v.level for v in cars} == {0, 1, 2}
    expected: dict[tuple[int, int], int] = {}  # (vehicle, decision) -> state recomputed
    for step in range(30):
        for key, state in _brute_force_states(env, SPACES).items():
            expected[key, step] = state
        env.step(1)  # the ego keeps its lane and speed (IDLE)
    by_id = {id(v): v for v in cars}
    # one decision per 1 s step (the 5 Hz simulation acts 5 times a step), on the state
    # the data's definitions give
    checked = 0
    for (key, step), state in expected.items():
        assert by_id[key].decisions[step].state == state
        checked += 1
    assert checked >= 25 * 30
    rows = [(v, d) for v in cars for d in v.decisions]
    # level 0 is the rule and level 1 its deterministic table, decision by decision
    for v, d in rows:
        if v.level == 0:
            assert d.action == int(level0_actions([d.state], SPACES)[0])
        elif v.level == 1:
            assert d.action == (d.state * 7919) % N_ACTIONS
    # level 2 draws from its rows: one multinomial test per row
    space = StateSpace(SPACES)
    counts = np.zeros((3, N_ACTIONS), dtype=np.int64)
    for v, d in rows:
        if v.level == 2:
            front = int(space.decode(np.array([d.state]))[0][0, Slot.FRONT])
            counts[front, d.action] += 1
    rng = np.random.default_rng(0)
    tested = 0
    for k in range(3):
        if counts[k].sum() >= 30:
            res = multinomial_test(counts[k], PMF[k], statistic="llr", n_resamples=20_000, rng=rng)
            assert res.pvalue > 0.001, (k, counts[k].tolist(), res)
            tested += int(counts[k].sum())
    assert tested >= 150
    busiest = int(counts.sum(axis=1).argmax())  # and the test has power: a wrong row fails
    wrong = multinomial_test(counts[busiest], PMF[(busiest + 1) % 3], statistic="llr",
                             n_resamples=20_000, rng=rng)  # fmt: skip
    assert wrong.pvalue < 0.001
    # the draws are the simulator's, replayed from the seed: the k-th vehicle created has
    # stream k of the root (stream 0 draws the levels; gym.make resets once, so this
    # episode's vehicles are the last 30), and per decision a policy's uniform (none for
    # the rule), then sample_acceleration's normal and uniform
    first = traffic.created - len(cars) + 1
    for j, v in enumerate(cars):
        replay = np.random.default_rng(np.random.SeedSequence(7, spawn_key=(first + j,)))
        for d in v.decisions:
            if v.level != 0:
                replay.random((1,))
            assert sample_acceleration([d.action], replay, SPACES)[0] == d.sampled_mps2
    # the sampled accelerations are sample_acceleration's, the applied ones move the car
    lane_changes = 0
    for v in cars:
        for d, nxt in zip(v.decisions, v.decisions[1:], strict=False):
            a = d.sampled_mps2
            if d.action == Action.MAINTAIN:
                assert abs(a) < 0.5
            elif d.action in (Action.MOVE_LEFT, Action.MOVE_RIGHT):
                assert a == 0.0
            else:
                assert classify_action(a, 0, SPACES) == d.action
            assert d.accel_mps2 <= a + 1e-12 and d.accel_mps2 >= -SimConfig().brake_mps2 - 1e-9
            end = d.speed_mps + d.accel_mps2
            sim = SimConfig()
            if not v.crashed and sim.v_min_mps < end < sim.v_max_mps:
                assert nxt.speed_mps == pytest.approx(end, abs=1e-9)
            if d.moved:  # a lane change completes within the step
                assert nxt.lane == d.lane + d.moved
                lane_changes += 1
            if (d.action == Action.MOVE_LEFT and d.lane == 1) or (
                d.action == Action.MOVE_RIGHT and d.lane == 5
            ):
                assert d.moved == 0  # off the road: refused
    assert lane_changes >= 10


def test_seeded_traffic_repeats_itself_and_recording_changes_nothing() -> None:
    """Two runs with the same seeds make the same decisions, the second with highway-env's
    trajectory recording on (it copies every vehicle every frame with ``create_from``)."""
    runs = []
    for show in (False, True):
        use_policies({0: None, 2: _stochastic(SPACES)}, seed=11)
        env = _highway(10, show_trajectories=show)
        env.reset(seed=5)
        for _ in range(4):
            env.step(1)
        cars = [v for v in env.unwrapped.road.vehicles if isinstance(v, LevelKVehicle)]
        runs.append([(v.level, d.state, d.action, d.accel_mps2) for v in cars for d in v.decisions])
    assert runs[0] == runs[1] and len(runs[0]) == 40
    assert len(cars[0].history) > 0 and cars[0].history[0].level == cars[0].level
    twin = copy.deepcopy(cars[0])  # an environment's deep copy shares the policies' tables
    assert twin.traffic is cars[0].traffic and twin.rng is not cars[0].rng


@pytest.mark.filterwarnings("ignore:.*merge-v0 is out of date")
def test_merge_v0_and_other_frequencies() -> None:
    """merge-v0's roads of 2 and 3 lanes and a ramp; a 10 Hz simulation with a 2 Hz ego:
    the traffic still decides once per second of its own clock."""
    use_policies(None, levels=[0], seed=1)
    env = gym.make(
        "merge-v0",
        config={"other_vehicles_type": LEVELK, "simulation_frequency": 10, "policy_frequency": 2},
    )
    env.reset(seed=0)
    for _ in range(6):  # 3 s
        env.step(1)
    cars = [v for v in env.unwrapped.road.vehicles if isinstance(v, LevelKVehicle)]
    assert len(cars) == 4
    for v in cars:
        assert [round(d.time_s, 6) for d in v.decisions] == [0.0, 1.0, 2.0]
        assert all(d.lane in (1, 2, SPACES.n_lanes) for d in v.decisions)  # 2 or 3 lanes, a ramp


# ----------------------------------------------------------------------------- errors
def test_use_policies_errors_name_the_folder_or_file(tmp_path: Path) -> None:
    with pytest.raises(PolicyError, match="nowhere: policy directory not found"):
        use_policies(tmp_path / "nowhere")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(PolicyError, match="empty: no trained policies"):
        use_policies(empty)
    folder = tmp_path / "policies"
    save_policy(_stochastic(SPACES), folder / "level-2")
    with pytest.raises(PolicyError, match=r"policies: no policy for level\(s\) \[3\]"):
        use_policies(folder, levels=[0, 3])
    with pytest.raises(ValueError, match="1 weight"):
        use_policies(folder, weights=[1])
    (folder / "level-2.npz").write_bytes(b"not a zip")
    with pytest.raises(PolicyError, match=r"level-2\.npz: not a readable npz"):
        use_policies(folder)
    with pytest.raises(ValueError, match="only the level-0 rule"):
        use_policies(None, levels=[1])
    with pytest.raises(RuntimeError, match="use_policies"):
        LevelKVehicle(_road(), [0.0, 0.0])


@pytest.mark.slow
def test_a_trained_folder_drives_highway_v0_as_its_tables_say(tmp_path: Path) -> None:
    """Policies from ``trafficval train`` (their own state space and sim settings, read
    from the files), 30 vehicles for 120 s: in every (level, state) visited >= 15 times
    the chosen actions pass the exact multinomial test against the policy's row."""
    from trafficval.cli import main

    folder = tmp_path / "policies"
    args = ["train", "--levels", "2", "--out", str(folder), "--envs", "2", "--learners", "2",
            "--vehicles", "30", "--episodes", "3", "--set", "train.steps_per_episode=20",
            "--set", "sim.road_length_m=200", "--quiet"]  # fmt: skip
    assert main(args) == 0
    traffic = use_policies(folder, seed=2)
    assert traffic.levels == (0, 1, 2) and traffic.sim.road_length_m == 200.0
    env = _highway()
    env.reset(seed=1)
    for _ in range(120):
        env.step(1)
    cars = [v for v in env.unwrapped.road.vehicles if isinstance(v, LevelKVehicle)]
    drivers = {k: traffic.driver(k) for k in (1, 2)}
    assert all(isinstance(d, PolicyDriver) for d in drivers.values())
    tables = {k: d.policy.probs for k, d in drivers.items() if isinstance(d, PolicyDriver)}
    cells: dict[tuple[int, int], np.ndarray] = {}
    for v in cars:
        for d in v.decisions:
            if v.level == 0:
                assert d.action == int(level0_actions([d.state], traffic.spaces)[0])
            else:
                cells.setdefault((v.level, d.state), np.zeros(N_ACTIONS, np.int64))[d.action] += 1
    rng = np.random.default_rng(0)
    pvalues = [
        multinomial_test(c, tables[k][s], n_resamples=20_000, rng=rng).pvalue
        for (k, s), c in cells.items()
        if c.sum() >= 15
    ]
    assert len(pvalues) >= 5
    assert sum(p < 0.01 for p in pvalues) <= max(1, 0.05 * len(pvalues)), sorted(pvalues)[:5]
