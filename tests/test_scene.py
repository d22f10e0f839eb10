"""Neighbour search on scenes where every answer is known by construction."""

from __future__ import annotations

import numpy as np
import pytest

from trafficval.config import SpacesConfig
from trafficval.scene import find_neighbours
from trafficval.spaces import Slot, observe

F, FL, FR, RL, RR = (int(s) for s in Slot)


def scene(rows: list[tuple[int, int, float, float]]):
    g, lane, y, v = (np.array(c) for c in zip(*rows, strict=True))
    return find_neighbours(g, lane, y.astype(float), v.astype(float))


def test_five_slots_gaps_and_closing_speeds() -> None:
    # ego in lane 3 at y=100, v=20; one vehicle in each slot
    nb = scene(
        [
            (0, 3, 100.0, 20.0),  # 0 ego
            (0, 3, 120.0, 15.0),  # 1 front: gap 20, closing 20-15 = +5
            (0, 2, 105.0, 25.0),  # 2 front-left: gap 5, closing -5
            (0, 4, 130.0, 20.0),  # 3 front-right: gap 30, closing 0
            (0, 2, 90.0, 30.0),  # 4 rear-left: gap 10, closing 30-20 = +10
            (0, 4, 99.0, 10.0),  # 5 rear-right: gap 1, closing -10
            (0, 3, 50.0, 40.0),  # 6 same lane behind: not a slot
        ]
    )
    assert nb.index[0].tolist() == [1, 2, 3, 4, 5]
    assert nb.gap_m[0].tolist() == [20.0, 5.0, 30.0, 10.0, 1.0]
    assert nb.closing_mps[0].tolist() == [5.0, -5.0, 0.0, 10.0, -10.0]


def test_nearest_candidate_wins_and_groups_are_separate() -> None:
    nb = scene(
        [
            (0, 1, 0.0, 10.0),
            (0, 1, 30.0, 10.0),
            (0, 1, 10.0, 10.0),  # the nearest ahead of row 0
            (1, 1, 5.0, 10.0),  # another frame: invisible to group 0
        ]
    )
    assert nb.index[0, F] == 2 and nb.gap_m[0, F] == 10.0
    assert nb.index[2, F] == 1
    assert nb.index[1, F] == -1  # nobody ahead
    assert (nb.index[3] == -1).all()


def test_lane_edges_have_no_outer_neighbours() -> None:
    nb = scene([(0, 1, 0.0, 10.0), (0, 2, 5.0, 10.0), (0, 5, 0.0, 10.0), (0, 4, -5.0, 10.0)])
    assert nb.index[0, FL] == -1 and nb.index[0, RL] == -1 and nb.index[0, FR] == 1
    assert nb.index[2, FR] == -1 and nb.index[2, RR] == -1 and nb.index[2, RL] == 3
    assert np.isnan(nb.gap_m[0, FL]) and np.isnan(nb.closing_mps[0, RL])


def test_ties_are_documented() -> None:
    nb = scene(
        [
            (0, 2, 0.0, 10.0),  # 0 ego
            (0, 1, 0.0, 12.0),  # 1 adjacent lane, same position: behind (rear-left, gap 0)
            (0, 3, 8.0, 10.0),  # 2 two candidates ahead at the same position:
            (0, 3, 8.0, 10.0),  # 3   the lower row index is the front-right
            (0, 2, 0.0, 10.0),  # 4 same lane, same position: neither ahead nor a slot
        ]
    )
    assert nb.index[0, FL] == -1 and nb.index[0, RL] == 1 and nb.gap_m[0, RL] == 0.0
    assert nb.index[0, FR] == 2
    assert nb.index[0, F] == -1
    # rear slots take the highest row index among equal positions
    nb2 = scene([(0, 2, 10.0, 10.0), (0, 1, 0.0, 10.0), (0, 1, 0.0, 10.0)])
    assert nb2.index[0, RL] == 2


def test_beyond_sight_range_is_far_and_distancing() -> None:
    cfg = SpacesConfig(own_speed=False)
    nb = scene([(0, 2, 0.0, 30.0), (0, 2, 46.0, 10.0), (0, 1, 44.0, 10.0)])
    d, m, _, _ = observe(nb.gap_m, nb.closing_mps, np.array([2, 2, 1]), cfg)
    assert nb.index[0, F] == 1  # it is found, but it cannot be seen
    assert d[0, F] == 2 and m[0, F] == 2  # far / distancing (approaching at 20 m/s unseen)
    assert d[0, FL] == 2 and m[0, FL] == 0  # 44 m: far, but visible and approaching


def test_ring_road_wraps_across_the_seam() -> None:
    g = np.zeros(3, dtype=int)
    nb = find_neighbours(
        g, np.array([1, 1, 2]), np.array([595.0, 5.0, 1190.0]), np.array([20.0, 10.0, 10.0]),
        ring_length_m=600.0,
    )  # fmt: skip
    assert nb.index[0, F] == 1 and nb.gap_m[0, F] == pytest.approx(10.0)
    assert nb.index[1, F] == 0 and nb.gap_m[1, F] == pytest.approx(590.0)
    # row 2 sits at 1190 = 590 (mod 600) in lane 2: rear-right of row 1 across the seam
    assert nb.index[1, FR] == 2 and nb.gap_m[1, FR] == pytest.approx(585.0)
    assert nb.index[1, RR] == 2 and nb.gap_m[1, RR] == pytest.approx(15.0)
    alone = find_neighbours(np.zeros(1, int), np.array([3]), np.array([1.0]), np.array([9.0]),
                            ring_length_m=600.0)  # fmt: skip
    assert (alone.index == -1).all()  # a lone vehicle never sees its own ghost


def test_query_mask_limits_lookups_not_candidates() -> None:
    g = np.zeros(2, dtype=int)
    nb = find_neighbours(g, np.array([1, 1]), np.array([0.0, 10.0]), np.array([1.0, 1.0]),
                         query=np.array([True, False]))  # fmt: skip
    assert nb.index[0, F] == 1 and (nb.index[1] == -1).all()


def test_bad_arrays_are_rejected() -> None:
    with pytest.raises(ValueError, match="same length"):
        find_neighbours(np.zeros(2), np.zeros(3), np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        find_neighbours(np.zeros(1), np.ones(1), np.array([np.nan]), np.zeros(1))


def test_matches_a_brute_force_search_on_random_scenes() -> None:
    rng = np.random.default_rng(3)
    n = 400
    g = rng.integers(0, 4, n)
    lane = rng.integers(1, 6, n)
    y = np.round(rng.uniform(0, 200, n), 1)  # rounding makes ties common
    v = rng.uniform(5, 30, n)
    nb = find_neighbours(g, lane, y, v)
    for i in range(n):
        for slot, off, ahead in ((F, 0, True), (FL, -1, True), (FR, 1, True),
                                 (RL, -1, False), (RR, 1, False)):  # fmt: skip
            same = (g == g[i]) & (lane == lane[i] + off)
            cand = np.flatnonzero(same & ((y > y[i]) if ahead else (y <= y[i])))
            cand = cand[cand != i]
            if cand.size == 0:
                assert nb.index[i, slot] == -1
                continue
            best = np.min(y[cand]) if ahead else np.max(y[cand])
            at = cand[y[cand] == best]
            assert nb.index[i, slot] == (at.min() if ahead else at.max())
            assert nb.gap_m[i, slot] == pytest.approx(abs(best - y[i]))
