"""How vehicles move: accelerations, kinematics, collisions and re-placement.

One decision step of ``dt`` seconds, per vehicle (DESIGN.md):

1. the chosen action samples an acceleration (:func:`sample_acceleration`); a lane
   change keeps the speed (a = 0) and the lane id changes within the step; a lane change
   off the road (left of lane 1, right of the last lane) does nothing: the vehicle keeps
   its lane (its reward is still charged E = -1);
2. kinematics ``x += v dt + a dt^2/2``, ``v += a dt``, with the speed clamped to
   ``[v_min, v_max]`` *consistently*: if the bound is reached at ``t* < dt`` the vehicle
   accelerates until ``t*`` and cruises at the bound afterwards (:func:`advance`), so
   position and speed never disagree and the NGSIM export can interpolate the same
   motion frame by frame;
3. collisions (:func:`collisions`) and the re-placement of the colliders
   (:func:`replace_colliders`).

Each part is written twice, side by side: with numpy over all rings at once (the
readable definition, which the NGSIM export and the numpy reference simulator of the
tests use) and compiled for one ring (:func:`acceleration`, :func:`advance_one`,
:func:`motion_env`, :func:`collide_env`, :func:`replace_env`), which the step runs.
The tests require identical trajectories from both, to the bit. No kernel uses
``fastmath``, so every float operation is the IEEE one numpy does.
"""

from __future__ import annotations

from typing import Any

import numba as nb
import numpy as np
import numpy.typing as npt

from trafficval.config import SpacesConfig
from trafficval.sim.scene import group_lanes, sort_lane
from trafficval.sim.streams import BatchedGenerator
from trafficval.spaces import Action, Quantiser, action_class

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_MAINTAIN, _ACC, _DEC = int(Action.MAINTAIN), int(Action.ACCELERATE), int(Action.DECELERATE)
_HACC, _HDEC = int(Action.HARD_ACCELERATE), int(Action.HARD_DECELERATE)
_LEFT, _RIGHT = int(Action.MOVE_LEFT), int(Action.MOVE_RIGHT)


def sample_acceleration(actions: npt.ArrayLike, rng: Any, config: SpacesConfig) -> FloatArray:
    """Acceleration (m/s^2) the simulator applies for each action over one step.

    maintain N(0, sd); (de)accelerate U[low, high] with sign; hard +-(base + |N(0, sd)|);
    lane changes keep the speed (0). Every vehicle takes one standard normal z (maintain
    uses z, hard |z|: a vehicle takes one action, so one draw serves both) and one
    uniform, whatever its action: the random streams do not depend on the action mix,
    so changing one vehicle's action leaves every other vehicle's draws as they were.
    """
    act = np.asarray(actions, dtype=np.int64)
    n = act.shape
    normal = rng.standard_normal(n)
    uniform = rng.uniform(config.accel_low_mps2, config.accel_high_mps2, n)
    hard = config.hard_base_mps2 + np.abs(normal) * config.hard_sd_mps2
    out = np.zeros(n, dtype=np.float64)
    out = np.where(act == Action.MAINTAIN, normal * config.maintain_sd_mps2, out)
    out = np.where(act == Action.ACCELERATE, uniform, out)
    out = np.where(act == Action.DECELERATE, -uniform, out)
    out = np.where(act == Action.HARD_ACCELERATE, hard, out)
    out = np.where(act == Action.HARD_DECELERATE, -hard, out)
    return out


def advance(
    v0: npt.ArrayLike, a: npt.ArrayLike, tau: npt.ArrayLike, v_min: float, v_max: float
) -> tuple[FloatArray, FloatArray]:
    """Displacement and speed after ``tau`` s of acceleration ``a`` from ``v0``, speed clamped.

    ``v(t) = clip(v0 + a t, v_min, v_max)`` and the displacement is its integral:
    the vehicle accelerates until the bound is reached at ``t*``, then cruises. This
    single function serves the core (``tau = dt``) and the NGSIM export (``tau`` on
    the 10 Hz frame grid), so the frames lie exactly on the simulated motion.
    """
    v = np.asarray(v0, dtype=np.float64)
    acc = np.asarray(a, dtype=np.float64)
    t = np.asarray(tau, dtype=np.float64)
    bound = np.where(acc > 0, v_max, v_min)
    t_hit = np.divide(
        bound - v, acc, out=np.full(np.broadcast(v, acc).shape, np.inf), where=acc != 0
    )
    t_free = np.minimum(np.maximum(t_hit, 0.0), t)
    v_end = np.clip(v + acc * t_free, v_min, v_max)
    disp = v * t_free + 0.5 * acc * t_free * t_free + v_end * (t - t_free)
    return disp, v_end


@nb.njit(cache=True, nogil=True)
def acceleration(action: int, z: float, u: float, p: Any) -> float:
    """The acceleration of one action from its draws: :func:`sample_acceleration`'s
    formulas (``z`` the standard normal, ``u`` the uniform; ``p`` the StepParams)."""
    if action == _MAINTAIN:
        return z * p.maintain_sd_mps2
    if action == _ACC:
        return u * (p.accel_high_mps2 - p.accel_low_mps2) + p.accel_low_mps2
    if action == _DEC:
        return -(u * (p.accel_high_mps2 - p.accel_low_mps2) + p.accel_low_mps2)
    if action == _HACC:
        return p.hard_base_mps2 + abs(z) * p.hard_sd_mps2
    if action == _HDEC:
        return -(p.hard_base_mps2 + abs(z) * p.hard_sd_mps2)
    return 0.0


@nb.njit(cache=True, nogil=True)
def advance_one(
    v: float, acc: float, tau: float, v_min: float, v_max: float
) -> tuple[float, float]:
    """:func:`advance` of one vehicle: ``(displacement, end speed)``."""
    bound = v_max if acc > 0 else v_min
    t_hit = (bound - v) / acc if acc != 0 else np.inf
    t_free = min(max(t_hit, 0.0), tau)
    v_end = min(max(v + acc * t_free, v_min), v_max)
    return v * t_free + 0.5 * acc * t_free * t_free + v_end * (tau - t_free), v_end


@nb.njit(cache=True, nogil=True)
def motion_env(
    b: int,
    normals: np.random.Generator,
    uniforms: np.random.Generator,
    start: Any,
    p: Any,
    qt: Quantiser,
    out: Any,
) -> None:
    """Acceleration, lanes, kinematics and observed action of ring ``b``.

    Vehicle i takes the i-th next normal (maintain, hard) and the i-th next uniform
    (soft), whatever its action: :func:`sample_acceleration`'s draws; the kinematics
    are :func:`advance` over one step, the observed action
    :func:`trafficval.spaces.action_class` (the ingest's classifier). ``start`` is the
    :class:`~trafficval.sim.layout.VehicleState`, ``out`` the
    :class:`~trafficval.sim.layout.StepBuffers` (``actions`` already chosen).
    """
    N = start.y_m.shape[1]
    ring_m, dt, v_min, v_max = p.ring_m, p.dt_s, p.v_min_mps, p.v_max_mps
    n_lanes = qt.n_lanes
    for i in range(N):
        a_id = out.actions[b, i]
        z = normals.standard_normal()
        u = uniforms.random()
        acc = acceleration(a_id, z, u, p)
        out.accel_mps2[b, i] = acc
        ln = start.lane[b, i]
        target = ln + (1 if a_id == _RIGHT else 0) - (1 if a_id == _LEFT else 0)
        blk = target < 1 or target > n_lanes
        l1 = ln if blk else target
        out.lane_end[b, i] = l1
        out.blocked[b, i] = blk
        v = start.v_mps[b, i]
        d, v_end = advance_one(v, acc, dt, v_min, v_max)
        out.disp_m[b, i] = d
        out.v_end_mps[b, i] = v_end
        vr = v + acc * dt
        out.clamped[b, i] = vr > v_max or vr < v_min
        yy = start.y_m[b, i] + d
        out.y_end_m[b, i] = yy - ring_m if yy >= ring_m else yy
        out.observed_actions[b, i] = action_class((v_end - v) / dt, l1 - ln, qt)


def _segment_base(n_envs: int, n_vehicles: int, n_lanes: int) -> IntArray:
    """(ring, lane 1) segment code of each vehicle, (B, N): the base of the sort key."""
    env = np.repeat(np.arange(n_envs, dtype=np.int64), n_vehicles)
    return env.reshape(n_envs, n_vehicles) * n_lanes


def lane_order(y: FloatArray, lane: IntArray, n_lanes: int, ring_m: float) -> IntArray:
    """Flat indices of (B, N) vehicles sorted (stably) by ring, lane and position."""
    B, N = y.shape
    key = (_segment_base(B, N, n_lanes) + (lane - 1)) * (2.0 * ring_m) + y
    return np.argsort(key, axis=None, kind="stable")


def collisions(
    y1: FloatArray,
    disp: FloatArray,
    lane1: IntArray,
    *,
    n_lanes: int,
    ring_m: float,
    length_m: float,
) -> BoolArray:
    """Vehicles (B, N) that overlap at the end of the step or passed through another.

    Two vehicles collide if they end the step in the same lane and overlap (front-bumper
    distance < ``length_m``) or passed through each other (their order along the lane
    differs between start ``y1 - disp`` and end ``y1``, a lane changer counted in its
    target lane ``lane1`` for the whole step). All rings at once: one stable sort by
    (ring, lane, position), each lane doubled with a copy one lap ahead; overlapping
    neighbours and inversions of the start positions in the end order (running max
    from the left, running min from the right) are hits. :func:`collide_env` is the
    same for one ring, compiled.
    """
    B, N = y1.shape
    order = lane_order(y1, lane1, n_lanes, ring_m)
    L, length = ring_m, length_m
    n = order.size
    seg = (_segment_base(B, N, n_lanes) + (lane1 - 1)).ravel()[order]
    ys = y1.ravel()[order]
    ws = ys - disp.ravel()[order]
    counts = np.bincount(seg, minlength=B * n_lanes)
    starts = np.cumsum(counts) - counts
    orig = np.arange(n) + starts[seg]
    ghost = orig + counts[seg]
    Y, W = np.empty(2 * n), np.empty(2 * n)
    S, V = np.empty(2 * n, dtype=np.int64), np.empty(2 * n, dtype=np.int64)
    Y[orig], Y[ghost] = ys, ys + L
    W[orig], W[ghost] = ws, ws + L
    S[orig] = S[ghost] = seg
    V[orig] = V[ghost] = order
    close = (S[1:] == S[:-1]) & (Y[1:] - Y[:-1] < length)
    Wo = W + S * (4.0 * L)
    passed_ahead = np.maximum.accumulate(Wo)[:-1] > Wo[1:]
    passed_behind = np.minimum.accumulate(Wo[::-1])[::-1][1:] < Wo[:-1]
    hit = np.zeros(2 * n, dtype=bool)
    hit[1:] |= close | passed_ahead
    hit[:-1] |= close | passed_behind
    out = np.zeros(n, dtype=bool)
    out[V[hit]] = True
    return out.reshape(B, N)


@nb.njit(cache=True, nogil=True)
def collide_env(
    b: int,
    y1: np.ndarray,
    disp: np.ndarray,
    lane1: np.ndarray,
    n_lanes: int,
    ring_m: float,
    length_m: float,
    out: np.ndarray,
    hint: np.ndarray,
    rows: np.ndarray,
    starts: np.ndarray,
) -> int:
    """Vehicles of env ``b`` that overlap at the end of the step or passed through another.

    Per (env, end lane): the rows by end position, doubled with a copy one lap ahead;
    overlapping neighbours (closer than a vehicle length) and inversions of the start
    positions in the end frame (prefix max / suffix min) are hits. Returns their number;
    ``rows``/``starts`` keep the rows by (end lane, end position) (from ``hint`` order).
    """
    N = y1.shape[1]
    group_lanes(lane1[b], n_lanes, hint, rows, starts)
    for i in range(N):
        out[b, i] = False
    Y = np.empty(2 * N)
    W = np.empty(2 * N)
    V = np.empty(2 * N, np.int64)
    hit = np.empty(2 * N, np.bool_)
    y1b = y1[b]
    for ln in range(1, n_lanes + 1):
        lo, hi = starts[ln], starts[ln + 1]
        k = hi - lo
        if k == 0:
            continue
        sort_lane(rows, lo, hi, y1b)
        n2 = 2 * k
        for j in range(k):
            r = rows[lo + j]
            Y[j] = y1[b, r]
            W[j] = y1[b, r] - disp[b, r]
            Y[j + k] = Y[j] + ring_m
            W[j + k] = W[j] + ring_m
            V[j] = r
            V[j + k] = r
        for p in range(n2):
            hit[p] = False
        run_max = W[0]
        for p in range(n2 - 1):
            if Y[p + 1] - Y[p] < length_m:
                hit[p] = True
                hit[p + 1] = True
            if W[p] > run_max:
                run_max = W[p]
            if run_max > W[p + 1]:
                hit[p + 1] = True
        run_min = W[n2 - 1]
        for p in range(n2 - 2, -1, -1):
            if W[p + 1] < run_min:
                run_min = W[p + 1]
            if run_min < W[p]:
                hit[p] = True
        for p in range(n2):
            if hit[p]:
                out[b, V[p]] = True
    n_hit = 0
    for i in range(N):
        if out[b, i]:
            n_hit += 1
    return n_hit


def replace_colliders(
    collided: BoolArray,
    y: FloatArray,
    v: FloatArray,
    lane: IntArray,
    vbar: FloatArray,
    rng: BatchedGenerator,
    *,
    n_lanes: int,
    ring_m: float,
    length_m: float,
) -> None:
    """Re-place the colliders (in place): the middle of the largest gap of a drawn lane.

    Collider j of ring b (in vehicle order) draws its lane ``floor(u * n_lanes)`` with
    the j-th of ring b's uniforms this step; it goes to the middle of that lane's
    largest gap, or of the whole ring's largest gap if that one is shorter than two
    vehicle lengths, at the ring's mean speed ``vbar[b]``; the gap is then split in two
    halves for the colliders after it. Ties go to the first gap in (lane, rank) order
    (numpy's argmax). :func:`replace_env` is the same for one ring, compiled.
    """
    B, N = y.shape
    nl, L, two_len = n_lanes, ring_m, 2 * length_m
    order = lane_order(y, lane, n_lanes, ring_m)
    keep = order[~collided.ravel()[order]]
    seg = (_segment_base(B, N, n_lanes) + (lane - 1)).ravel()[keep]
    ys = y.ravel()[keep]
    counts = np.bincount(seg, minlength=B * nl)
    starts = np.cumsum(counts) - counts
    rank = np.arange(keep.size) - starts[seg]
    nxt = np.arange(keep.size) + 1
    wrap = rank == counts[seg] - 1
    nxt[wrap] = starts[seg[wrap]]
    glen = np.mod(ys[nxt] - ys, L)
    glen[counts[seg] == 1] = L
    n_col = collided.sum(axis=1)
    cap = int(counts.max()) + int(n_col.max()) + 1
    G = np.full((B, nl, cap), -np.inf)
    R = np.zeros((B, nl, cap))
    G2, R2 = G.reshape(B * nl, cap), R.reshape(B * nl, cap)
    G2[seg, rank], R2[seg, rank] = glen, ys
    G2[counts == 0, 0] = L
    fill = np.maximum(counts, 1).reshape(B, nl)
    cb, ci = np.nonzero(collided)
    r_in_env = np.arange(cb.size) - (np.cumsum(n_col) - n_col)[cb]
    drawn = {
        b: np.minimum((u * nl).astype(np.int64), nl - 1)
        for b, u in enumerate(rng.random_ragged(n_col))
    }
    for r in range(int(n_col.max())):
        sel = r_in_env == r
        eb, ei = cb[sel], ci[sel]
        k = np.arange(eb.size)
        want = np.array([drawn[b][r] for b in eb], dtype=np.int64)
        Ge = G[eb]
        in_lane = Ge[k, want].argmax(axis=1)
        best = Ge.reshape(eb.size, -1).argmax(axis=1)
        use_env = Ge[k, want, in_lane] < two_len
        li = np.where(use_env, best // cap, want)
        si = np.where(use_env, best % cap, in_lane)
        half = 0.5 * G[eb, li, si]
        pos = R[eb, li, si] + half
        pos = np.where(pos >= L, pos - L, pos)
        y[eb, ei], lane[eb, ei], v[eb, ei] = pos, li + 1, vbar[eb]
        G[eb, li, si] = half
        f = fill[eb, li]
        G[eb, li, f], R[eb, li, f] = half, pos
        fill[eb, li] += 1


@nb.njit(cache=True, nogil=True)
def replace_env(
    b: int,
    n_col: int,
    collided: np.ndarray,
    y: np.ndarray,
    v: np.ndarray,
    lane: np.ndarray,
    vbar: float,
    uniforms: np.random.Generator,
    n_lanes: int,
    ring_m: float,
    two_len_m: float,
    rows1: np.ndarray,
    starts1: np.ndarray,
) -> None:
    """Re-place the ``n_col`` colliders of env ``b`` in place: middle of a drawn lane's
    largest gap.

    Collider j (in vehicle order) draws lane ``floor(u * n_lanes)`` with the j-th next
    uniform; it goes to that lane's largest gap, or the whole environment's if that
    one is shorter than ``two_len_m``, at the env's mean speed ``vbar``; the gap is split
    in two halves. Ties go to the first gap in (lane, rank) order, as numpy's argmax.
    ``rows1``/``starts1``: the rows by (lane, position) before, from :func:`collide_env`
    (the vehicles that stay have not moved, so they are still in order).
    """
    N = y.shape[1]
    rows = np.empty(N, np.int64)
    starts = np.zeros(n_lanes + 3, np.int64)
    p = 0
    for ln in range(1, n_lanes + 1):
        starts[ln] = p
        for j in range(starts1[ln], starts1[ln + 1]):
            r = rows1[j]
            if not collided[b, r]:
                rows[p] = r
                p += 1
    starts[n_lanes + 1] = p
    cap = N + n_col + 1
    G = np.full((n_lanes, cap), -np.inf)
    R = np.zeros((n_lanes, cap))
    fill = np.ones(n_lanes, np.int64)
    yb = y[b]
    for ln in range(1, n_lanes + 1):
        lo, hi = starts[ln], starts[ln + 1]
        k = hi - lo
        if k == 0:
            G[ln - 1, 0] = ring_m  # an empty lane is one gap of a whole lap
            continue
        for j in range(k):
            yj = yb[rows[lo + j]]
            if k == 1:
                glen = ring_m
            else:
                d = yb[rows[lo + (j + 1) % k]] - yj
                glen = d + ring_m if d < 0 else d
            G[ln - 1, j] = glen
            R[ln - 1, j] = yj
        fill[ln - 1] = k
    for i in range(N):
        if not collided[b, i]:
            continue
        wl = int(uniforms.random() * n_lanes)
        if wl > n_lanes - 1:
            wl = n_lanes - 1
        in_lane = 0
        for s in range(1, fill[wl]):
            if G[wl, s] > G[wl, in_lane]:
                in_lane = s
        li, si = wl, in_lane
        if G[wl, in_lane] < two_len_m:
            bl, bs = 0, 0
            for ln in range(n_lanes):
                for s in range(fill[ln]):
                    if G[ln, s] > G[bl, bs]:
                        bl, bs = ln, s
            li, si = bl, bs
        half = 0.5 * G[li, si]
        pos = R[li, si] + half
        if pos >= ring_m:
            pos -= ring_m
        y[b, i] = pos
        lane[b, i] = li + 1
        v[b, i] = vbar
        G[li, si] = half
        f = fill[li]
        G[li, f] = half
        R[li, f] = pos
        fill[li] = f + 1
