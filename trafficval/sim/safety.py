"""What keeps vehicles apart: a safe-speed bound on every step and a gap check on lane changes.

A policy says what a driver *chooses*; the vehicle does what is physically safe. Without
this, drivers who decide once a second on quantised gaps (close is < 11 m) run into each
other: the level-0 rule alone collided in 3.9% of its vehicle-steps and the level
mixture in 4.9%, where US-101 has none in 45 minutes, and learners that face a
collision penalty of 1,000 learn to crawl (40% of vehicle-steps at the 10 km/h floor).
Real drivers brake for what is ahead whatever they had in mind, and do not merge into a
gap a car already fills. Two rules, applied after the actions are chosen
(``sim.safe_following``):

1. **Safe speed (Gipps 1981).** A vehicle ends the step no faster than the speed from
   which it can still stay ``min_gap_m`` behind its leader if the leader brakes at
   ``brake_mps2`` from now on (down to the speed floor, which on a ring every vehicle
   keeps); it brakes at most at ``brake_mps2`` itself, and no vehicle brakes harder than
   that. The bound is exact for the step's constant accelerations: braking at one rate
   from the end of the step, the gap is smallest once both vehicles are at the floor,
   so with ``w = u - v_min`` (end speed above the floor) the condition is
   ``g1 - s0 >= (w^2 - w_l^2) / (2 b)``, a quadratic in ``w``
   (:func:`safe_end_speed`). In steady traffic it asks for a gap of
   ``s0 + v - v_min``: about one second, the reaction time of the step.
2. **Lane-change gap check (the safety criterion of MOBIL, Kesting, Treiber & Helbing
   2007).** A lane change is made only if, in the target lane, the changer can follow
   the new leader and the new follower can follow the changer with braking no harder
   than ``lane_change_brake_mps2`` (2 m/s^2, highway-env's
   ``LANE_CHANGE_MAX_BRAKING_IMPOSED``). The target lane holds its own vehicles and
   every vehicle that wants to move into it, so two drivers heading for one gap from
   both sides both hold back; a refused change leaves the vehicle in its lane (like a
   change off the road: ``blocked``).

The leader of the safe-speed rule is the nearest vehicle ahead in the lane the vehicle
ends the step in (start positions), as the collision check counts a lane changer in
its target lane for the whole step. :func:`safe_motion` is the numpy definition over
all rings, :func:`safety_env` the same for one ring compiled; the tests require the
same trajectories from both, to the bit.

References
----------
Gipps, P. G. (1981). A behavioural car-following model for computer simulation.
Transportation Research Part B 15(2), 105-111.
Kesting, A., Treiber, M. & Helbing, D. (2007). General lane-changing model MOBIL for
car-following models. Transportation Research Record 1999, 86-94.
"""

from __future__ import annotations

import math
from typing import Any

import numba as nb
import numpy as np
import numpy.typing as npt

from trafficval.config import SimConfig
from trafficval.sim.motion import advance, advance_one
from trafficval.sim.scene import group_lanes, sort_lane
from trafficval.spaces import action_class

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def safe_end_speed(
    gap_m: npt.ArrayLike,
    v_mps: npt.ArrayLike,
    v_lead_mps: npt.ArrayLike,
    *,
    dt_s: float,
    v_min_mps: float,
    brake_mps2: float,
    min_gap_m: float,
) -> FloatArray:
    """The largest safe end-of-step speed of a follower (m/s; may be below ``v_min``).

    ``gap_m`` is the bumper-to-bumper gap at the start of the step. The leader is
    assumed to brake at ``brake_mps2`` from now down to ``v_min``; from the end of the
    step the follower brakes at the same rate. See the module docstring.
    """
    g = np.asarray(gap_m, dtype=np.float64)
    v = np.asarray(v_mps, dtype=np.float64)
    vl = np.asarray(v_lead_mps, dtype=np.float64)
    b, dt, vmin = brake_mps2, dt_s, v_min_mps
    d_l, v_l1 = advance(vl, np.full(vl.shape, -b), dt, vmin, np.inf)
    g0 = g + d_l - min_gap_m - v * dt / 2.0
    wl = v_l1 - vmin
    r = g0 - vmin * dt / 2.0 + wl * wl / (2.0 * b)
    root = np.sqrt(np.maximum(b * b * dt * dt / 4.0 + 2.0 * b * r, 0.0))
    u_q = np.where(r >= 0.0, vmin + (-b * dt / 2.0 + root), -np.inf)
    return np.where(u_q >= v_l1, u_q, 2.0 * g0 / dt)


@nb.njit(cache=True, nogil=True)
def safe_end_speed_one(
    gap_m: float, v: float, v_lead: float, dt: float, v_min: float, brake: float, min_gap: float
) -> float:
    """:func:`safe_end_speed` of one follower."""
    d_l, v_l1 = advance_one(v_lead, -brake, dt, v_min, np.inf)
    g0 = gap_m + d_l - min_gap - v * dt / 2.0
    wl = v_l1 - v_min
    r = g0 - v_min * dt / 2.0 + wl * wl / (2.0 * brake)
    if r >= 0.0:
        root = math.sqrt(max(brake * brake * dt * dt / 4.0 + 2.0 * brake * r, 0.0))
        u_q = v_min + (-brake * dt / 2.0 + root)
    else:
        u_q = -np.inf
    if u_q >= v_l1:
        return u_q
    return 2.0 * g0 / dt


def _ring_gap(ahead: FloatArray, behind: FloatArray, ring_m: float) -> FloatArray:
    """Distance along the ring from ``behind`` to ``ahead``, in [0, ring)."""
    d = ahead - behind
    return np.where(d < 0.0, d + ring_m, d)


def _neighbours(
    key: FloatArray, groups: IntArray
) -> tuple[IntArray, IntArray, IntArray]:
    """Sorted order of entries by (group, key) and, per sorted entry, the sorted index of
    the next and the previous entry of its group (cyclically; itself if alone)."""
    order = np.lexsort((key, groups))
    g = groups[order]
    n = order.size
    counts = np.bincount(g, minlength=int(g.max()) + 1 if n else 0)
    starts = np.cumsum(counts) - counts
    pos = np.arange(n) - starts[g]
    nxt = np.where(pos == counts[g] - 1, starts[g], np.arange(n) + 1)
    prv = np.where(pos == 0, starts[g] + counts[g] - 1, np.arange(n) - 1)
    return order, nxt, prv


def safe_motion(
    y_m: FloatArray,
    v_mps: FloatArray,
    lane0: IntArray,
    lane1: IntArray,
    accel_mps2: FloatArray,
    blocked: BoolArray,
    sim: SimConfig,
) -> tuple[FloatArray, IntArray, BoolArray]:
    """The accelerations, end lanes and refused changes after the two rules, (B, N) each.

    ``lane1``/``blocked`` are the lanes the chosen actions lead to (a change off the
    road already blocked), ``accel_mps2`` the sampled accelerations. Returns new arrays.
    """
    B, N = y_m.shape
    L, length, dt = sim.road_length_m, sim.vehicle_length_m, sim.step_s
    vmin, vmax, b = sim.v_min_mps, sim.v_max_mps, sim.brake_mps2
    kw = {"dt_s": dt, "v_min_mps": vmin, "brake_mps2": b, "min_gap_m": sim.min_gap_m}
    y, v = y_m.ravel(), v_mps.ravel()
    ring = np.repeat(np.arange(B, dtype=np.int64), N)
    n_lanes = int(max(lane0.max(), lane1.max()))
    # 2. the gap check: entries = every vehicle in its lane + every changer in its target
    changer = (lane1 != lane0).ravel()
    who = np.concatenate([np.arange(B * N), np.flatnonzero(changer)])
    ln = np.concatenate([lane0.ravel(), lane1.ravel()[changer]])
    order, nxt, prv = _neighbours(y[who], ring[who] * (n_lanes + 1) + ln)
    mine = np.empty(who.size, dtype=np.int64)
    mine[order] = np.arange(who.size)
    at = mine[B * N :]  # sorted index of each changer's entry in its target lane
    me = who[order[at]]
    lead, foll = who[order[nxt[at]]], who[order[prv[at]]]
    lc_floor = v[me] - sim.lane_change_brake_mps2 * dt
    gap_l = np.where(lead == me, L, _ring_gap(y[lead], y[me], L)) - length
    gap_f = np.where(foll == me, L, _ring_gap(y[me], y[foll], L)) - length
    own_ok = safe_end_speed(gap_l, v[me], v[lead], **kw) >= lc_floor
    foll_floor = v[foll] - sim.lane_change_brake_mps2 * dt
    foll_ok = safe_end_speed(gap_f, v[foll], v[me], **kw) >= foll_floor
    refused = np.zeros(B * N, dtype=bool)
    refused[me[~(own_ok & foll_ok)]] = True
    lane_end = np.where(refused, lane0.ravel(), lane1.ravel())
    blk = blocked.ravel() | refused
    # 1. the safe speed behind the leader in the end lane
    order, nxt, _ = _neighbours(y, ring * (n_lanes + 1) + lane_end)
    lead = np.empty(B * N, dtype=np.int64)
    lead[order] = order[nxt]
    alone = lead == np.arange(B * N)
    gap = np.where(alone, L, _ring_gap(y[lead], y, L)) - length
    u_max = safe_end_speed(gap, v, v[lead], **kw)
    a = np.maximum(accel_mps2.ravel(), -b)
    _, u_chosen = advance(v, a, dt, vmin, vmax)
    capped = u_chosen > u_max
    u = np.maximum(np.maximum(u_max, v - b * dt), vmin)
    a = np.where(capped, (u - v) / dt, a)
    return a.reshape(B, N), lane_end.reshape(B, N).astype(np.int64), blk.reshape(B, N)


@nb.njit(cache=True, nogil=True)
def _nearest(
    b: int, i: int, target: int, y: np.ndarray, lane0: np.ndarray, lane1: np.ndarray,
    ring_m: float,
) -> tuple[int, float, int, float]:  # fmt: skip
    """Nearest vehicle ahead and behind ``i`` in lane ``target`` of ring ``b`` (its own
    vehicles and those moving into it) and their ring distances; ``i`` itself at
    ``ring_m`` if there is none. A vehicle level with ``i`` is ahead at 0 (a refusal)."""
    N = y.shape[1]
    yi = y[b, i]
    best_a, da = i, ring_m
    best_b, db = i, ring_m
    for j in range(N):
        if j == i or not (lane0[b, j] == target or lane1[b, j] == target):
            continue
        d = y[b, j] - yi
        if d < 0.0:
            d += ring_m
        if d < da:
            best_a, da = j, d
        back = ring_m - d
        if d > 0.0 and back < db:
            best_b, db = j, back
    return best_a, da, best_b, db


@nb.njit(cache=True, nogil=True)
def safety_env(
    b: int, start: Any, p: Any, qt: Any, out: Any, rows: np.ndarray, starts: np.ndarray,
    hint: np.ndarray,
) -> None:  # fmt: skip
    """:func:`safe_motion` for ring ``b`` of the compiled step, in place on ``out``.

    ``out`` holds the motion of the chosen actions (:func:`trafficval.sim.motion.motion_env`);
    the vehicles the rules change get their acceleration, lane and kinematics anew.
    ``rows``/``starts``/``hint`` are scratch and the last lane order (speed only).
    """
    N = start.y_m.shape[1]
    ring_m, length, dt = p.ring_m, p.length_m, p.dt_s
    vmin, vmax, brake, s0 = p.v_min_mps, p.v_max_mps, p.brake_mps2, p.min_gap_m
    y, v, lane0 = start.y_m, start.v_mps, start.lane
    lane1 = out.lane_end
    refused = np.zeros(N, np.bool_)
    for i in range(N):
        if lane1[b, i] == lane0[b, i]:
            continue
        ia, da, ib, db = _nearest(b, i, lane1[b, i], y, lane0, lane1, ring_m)
        gl = (ring_m if ia == i else da) - length
        gf = (ring_m if ib == i else db) - length
        own = safe_end_speed_one(gl, v[b, i], v[b, ia], dt, vmin, brake, s0)
        fol = safe_end_speed_one(gf, v[b, ib], v[b, i], dt, vmin, brake, s0)
        ok = own >= v[b, i] - p.lane_change_brake_mps2 * dt and (
            fol >= v[b, ib] - p.lane_change_brake_mps2 * dt
        )
        refused[i] = not ok
    for i in range(N):
        if refused[i]:
            lane1[b, i] = lane0[b, i]
            out.blocked[b, i] = True
    group_lanes(lane1[b], qt.n_lanes, hint, rows, starts)
    for ln in range(1, qt.n_lanes + 1):
        lo, hi = starts[ln], starts[ln + 1]
        k = hi - lo
        if k == 0:
            continue
        sort_lane(rows, lo, hi, y[b])
        for j in range(k):
            i = rows[lo + j]
            lead = rows[lo + (j + 1) % k]
            if lead == i:
                gap = ring_m - length
            else:
                d = y[b, lead] - y[b, i]
                if d < 0.0:
                    d += ring_m
                gap = d - length
            u_max = safe_end_speed_one(gap, v[b, i], v[b, lead], dt, vmin, brake, s0)
            a = max(out.accel_mps2[b, i], -brake)
            _, u_chosen = advance_one(v[b, i], a, dt, vmin, vmax)
            if u_chosen > u_max:
                u = max(max(u_max, v[b, i] - brake * dt), vmin)
                a = (u - v[b, i]) / dt
            if a == out.accel_mps2[b, i] and not refused[i]:
                continue
            out.accel_mps2[b, i] = a
            disp, v_end = advance_one(v[b, i], a, dt, vmin, vmax)
            out.disp_m[b, i] = disp
            out.v_end_mps[b, i] = v_end
            vr = v[b, i] + a * dt
            out.clamped[b, i] = vr > vmax or vr < vmin
            yy = y[b, i] + disp
            out.y_end_m[b, i] = yy - ring_m if yy >= ring_m else yy
            out.observed_actions[b, i] = action_class(
                (v_end - v[b, i]) / dt, lane1[b, i] - lane0[b, i], qt
            )

