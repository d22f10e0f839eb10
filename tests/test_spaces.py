"""The state and action vocabulary: encodings, class boundaries, sampling."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from trafficval.config import SpacesConfig
from trafficval.sim.motion import sample_acceleration
from trafficval.spaces import (
    Action,
    Distance,
    LanePosition,
    Motion,
    Speed,
    StateSpace,
    classify_action,
    classify_distance,
    classify_motion,
    lane_position,
    observe,
    own_speed_class,
)

CFG = SpacesConfig(own_speed=False)  # the paper's state (the own-speed tests set it)


@pytest.mark.parametrize("lane_pos, size", [(True, 177_147), (False, 59_049)])
def test_decode_encode_is_identity_over_the_whole_space(lane_pos: bool, size: int) -> None:
    space = StateSpace(SpacesConfig(lane_position=lane_pos, own_speed=False))
    assert space.size == size
    ids = np.arange(space.size)
    d, m, lp = space.decode(ids)
    assert np.array_equal(space.encode(d, m, lp), ids)
    # every class combination appears exactly once
    assert len({tuple(r) for r in np.column_stack([d, m, lp])}) == size


@pytest.mark.parametrize("lane_pos, size", [(True, 531_441), (False, 177_147)])
def test_own_speed_triples_the_space_and_decodes(lane_pos: bool, size: int) -> None:
    space = StateSpace(SpacesConfig(lane_position=lane_pos, own_speed=True))
    assert space.size == size
    ids = np.arange(space.size)
    d, m, lp = space.decode(ids)
    sp = space.decode_speed(ids)
    assert np.array_equal(space.encode(d, m, lp, sp), ids)
    assert len({tuple(r) for r in np.column_stack([d, m, lp, sp])}) == size
    # the speed digit is the most significant: the paper's space is its SLOW block
    assert (sp[: size // 3] == Speed.SLOW).all() and (sp[-(size // 3) :] == Speed.FAST).all()
    with pytest.raises(ValueError, match="speed classes"):
        space.encode(d[:1], m[:1], lp[:1])
    assert space.name(size - 1).endswith("speed=fast")


def test_own_speed_class_boundaries_and_observe() -> None:
    cfg = SpacesConfig(own_speed=True, slow_mps=8.0, fast_mps=16.0)
    v = np.array([0.0, 7.999, 8.0, 12.0, 16.0, 16.001, 30.0, np.nan])
    want = [0, 0, 1, 1, 1, 2, 2, 1]
    assert own_speed_class(v, cfg).tolist() == want
    gap = np.full((v.size, 5), np.nan)
    lane = np.full(v.size, 3)
    with pytest.raises(ValueError, match="speed_mps"):
        observe(gap, gap, lane, cfg)
    d, m, lp, state = observe(gap, gap, lane, cfg, speed_mps=v)
    space = StateSpace(cfg)
    assert space.decode_speed(state).tolist() == want
    assert np.array_equal(state, space.encode(d, m, lp, np.array(want)))
    # without the component the same scene has one state whatever the speed
    _, _, _, plain = observe(gap, gap, lane, CFG, speed_mps=v)
    assert len(set(plain.tolist())) == 1
    with pytest.raises(Exception, match="slow_mps <= fast_mps"):
        SpacesConfig(slow_mps=20.0, fast_mps=10.0)


@given(
    st.lists(st.integers(0, 2), min_size=5, max_size=5),
    st.lists(st.integers(0, 2), min_size=5, max_size=5),
    st.integers(0, 2),
)
def test_encode_decode_round_trip(d: list[int], m: list[int], lp: int) -> None:
    space = StateSpace(CFG)
    s = space.encode(np.array([d]), np.array([m]), np.array([lp]))
    d2, m2, lp2 = space.decode(s)
    assert d2.tolist() == [d] and m2.tolist() == [m] and lp2.tolist() == [lp]


def test_state_id_digits_are_documented_mixed_radix() -> None:
    space = StateSpace(CFG)
    d = np.array([[Distance.CLOSE, Distance.NOMINAL, Distance.FAR, 0, 0]])
    m = np.array([[Motion.STABLE, 0, 0, 0, Motion.DISTANCING]])
    s = space.encode(d, m, np.array([LanePosition.RIGHTMOST]))
    assert s[0] == (0 * 3 + 1) + (1 * 3 + 0) * 9 + (2 * 3) * 81 + 2 * 9**4 + 2 * 9**5
    assert space.name(int(s[0])).startswith("front=close/stable front_left=nominal/approaching")
    assert space.name(int(s[0])).endswith("lane=rightmost")


def test_encode_rejects_bad_shapes_and_classes() -> None:
    space = StateSpace(CFG)
    with pytest.raises(ValueError, match="shape"):
        space.encode(np.zeros((2, 4)), np.zeros((2, 4)), np.zeros(2))
    with pytest.raises(ValueError, match=r"0\.\.2"):
        space.encode(np.full((1, 5), 3), np.zeros((1, 5)), np.zeros(1))
    with pytest.raises(ValueError, match="state ids"):
        space.decode(np.array([space.size]))


def test_distance_class_boundaries() -> None:
    gaps = np.array([0.0, 10.999, 11.0, 27.0, 27.001, 44.9, 45.0, 45.001, np.nan])
    expected = [0, 0, 1, 1, 2, 2, 2, 2, 2]
    assert classify_distance(gaps, CFG).tolist() == expected


def test_motion_class_boundaries_and_invisible_neighbours() -> None:
    # the paper's band: the boundaries at 0.1 m/s
    authors = SpacesConfig(stable_mps=0.1, own_speed=False)
    c = np.array([0.2, 0.1, 0.0, -0.1, -0.11, 5.0, np.nan])
    gap = np.array([5.0, 5.0, 5.0, 5.0, 5.0, 50.0, np.nan])
    # beyond sight (50 m) or absent: distancing, like an absent vehicle
    assert classify_motion(c, gap, authors).tolist() == [0, 1, 1, 1, 2, 2, 2]


def test_the_default_stable_band_is_half_a_metre_per_second() -> None:
    """The default (0.5 m/s, above NGSIM's closing-speed noise): the band is closed, so
    +-0.5 m/s is stable, and what the authors' 0.1 m/s band calls approaching or
    distancing (0.2, -0.11) is stable here."""
    assert CFG.stable_mps == 0.5
    c = np.array([0.51, 0.5, 0.2, 0.0, -0.11, -0.5, -0.51, 5.0, np.nan])
    gap = np.array([5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 50.0, np.nan])
    assert classify_motion(c, gap, CFG).tolist() == [0, 1, 1, 1, 1, 1, 2, 2, 2]


def test_lane_position() -> None:
    assert lane_position([1, 2, 3, 4, 5], CFG).tolist() == [0, 1, 1, 1, 2]


def test_action_classification_table() -> None:
    a = np.array([0.0, 0.249, 0.25, -0.25, 2.99, 3.0, -3.0, -10.0, 1.0, 1.0])
    dl = np.array([0, 0, 0, 0, 0, 0, 0, 0, -1, 2])
    expected = [
        Action.MAINTAIN, Action.MAINTAIN, Action.ACCELERATE, Action.DECELERATE,
        Action.ACCELERATE, Action.HARD_ACCELERATE, Action.HARD_DECELERATE,
        Action.HARD_DECELERATE, Action.MOVE_LEFT, Action.MOVE_RIGHT,
    ]  # fmt: skip
    assert classify_action(a, dl, CFG).tolist() == [int(e) for e in expected]


_LONGITUDINAL_ORDER = {
    Action.HARD_DECELERATE: 0, Action.DECELERATE: 1, Action.MAINTAIN: 2,
    Action.ACCELERATE: 3, Action.HARD_ACCELERATE: 4,
}  # fmt: skip


@given(st.lists(st.floats(-20, 20, allow_nan=False), min_size=2, max_size=50))
def test_classification_is_monotone_in_acceleration(values: list[float]) -> None:
    a = np.sort(np.array(values))
    act = classify_action(a, np.zeros(a.size, dtype=int), CFG)
    rank = [_LONGITUDINAL_ORDER[Action(int(x))] for x in act]
    assert rank == sorted(rank)


def test_sampled_accelerations_classify_back_to_their_action() -> None:
    rng = np.random.default_rng(7)
    actions = np.repeat(np.arange(5), 20_000)
    acc = sample_acceleration(actions, rng, CFG)
    back = classify_action(acc, np.zeros_like(actions), CFG)
    # maintain N(0, 0.075) exceeds 0.25 with probability 2*(1-Phi(3.33)) = 0.00086
    assert np.mean(back[actions == 0] == 0) > 0.998
    for a in range(1, 5):
        assert np.all(back[actions == a] == a)
    assert np.all((acc[actions == 1] >= 0.5) & (acc[actions == 1] <= 2.5))
    assert np.all(acc[actions == 4] <= -3.5)
    assert np.all(sample_acceleration(np.array([5, 6]), rng, CFG) == 0.0)


def _numpy_classes(gap: np.ndarray, c: np.ndarray, lane: np.ndarray) -> tuple[np.ndarray, ...]:
    """DESIGN.md's class definitions written as numpy masks (the quantisers' old form)."""
    visible = gap <= CFG.sight_m  # False for NaN
    d = np.full(gap.shape, int(Distance.FAR))
    d[visible & (gap <= CFG.far_m)] = Distance.NOMINAL
    d[visible & (gap < CFG.close_m)] = Distance.CLOSE
    m = np.full(gap.shape, int(Motion.STABLE))
    m[c > CFG.stable_mps] = Motion.APPROACHING
    m[c < -CFG.stable_mps] = Motion.DISTANCING
    m[~visible | np.isnan(c)] = Motion.DISTANCING
    lp = np.full(lane.shape, int(LanePosition.MIDDLE))
    lp[lane <= 1] = LanePosition.LEFTMOST
    lp[lane >= CFG.n_lanes] = LanePosition.RIGHTMOST
    return d, m, lp


def test_the_one_compiled_quantiser_is_the_definition_on_random_scenes() -> None:
    """observe (the ingest's and, per vehicle, the simulator's quantiser) against the
    class definitions as masks, with absent neighbours, NaN closing speeds and exact
    boundary values."""
    rng = np.random.default_rng(11)
    n = 4000
    edges = np.array([CFG.close_m, CFG.far_m, CFG.sight_m, 0.0])
    gap = np.where(rng.random((n, 5)) < 0.2, rng.choice(edges, (n, 5)), rng.uniform(0, 60, (n, 5)))
    gap[rng.random((n, 5)) < 0.1] = np.nan
    c = rng.choice([-CFG.stable_mps, CFG.stable_mps, 0.0, 3.0, -3.0], (n, 5))
    c = np.where(rng.random((n, 5)) < 0.5, rng.normal(0, 1, (n, 5)), c)
    c[np.isnan(gap) | (rng.random((n, 5)) < 0.05)] = np.nan
    lane = rng.integers(1, CFG.n_lanes + 1, n)
    d, m, lp, state = observe(gap, c, lane, CFG)
    d0, m0, lp0 = _numpy_classes(gap, c, lane)
    assert np.array_equal(d, d0) and np.array_equal(m, m0) and np.array_equal(lp, lp0)
    assert np.array_equal(state, StateSpace(CFG).encode(d0, m0, lp0))
    assert np.array_equal(classify_distance(gap, CFG), d0)
    assert np.array_equal(classify_motion(c, gap, CFG), m0)
    assert np.array_equal(lane_position(lane, CFG), lp0)
