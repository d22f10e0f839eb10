"""Compiled kernels of the batched core: one call per part of a step, not dozens of numpy calls.

A ring step of 12 x 125 vehicles is small work spread over ~300 numpy calls; each call
costs microseconds of overhead whatever its size, so the numpy version of the core was
bound by call overhead (~75 % of the training time, ``benchmarks/train.py``). These
kernels (numba, compiled once and cached on disk) do the same arithmetic in loops over
the vehicles of one environment, so a step costs a handful of calls.

Each kernel is the *same definition* as the numpy code it replaces, to the bit:

* :func:`ring_scene` is :func:`trafficval.scene.find_neighbours` with ``ring_length_m``
  (candidates with ghost copies one lap behind and ahead, positions as 0.1 mm ticks,
  ties broken by row) followed by :func:`trafficval.spaces.observe`; the tests compare
  the two on random and tied scenes, so the simulator and the NGSIM ingest still share
  one definition of a neighbour and a state;
* :func:`motion` is :func:`trafficval.spaces.sample_acceleration` (from the same
  draws), lane targets, :func:`trafficval.sim.core.advance` over one step,
  :func:`trafficval.spaces.classify_action` and the collision test; :func:`replace`
  the re-placement of colliders, both as documented in :mod:`trafficval.sim.core`,
  per (env, lane) instead of over one global sort;
* :func:`reward` is :func:`trafficval.sim.reward.reward_terms`, :func:`inverse_cdf`
  the sampling of :class:`trafficval.sim.core.PolicyDriver`.

Random numbers stay outside: the caller draws them from the per-environment
generators (:class:`trafficval.sim.core.BatchedGenerator`), the kernels only consume
them, so ``tests/numpy_core.py`` given the same draws gives the same run.
No kernel uses ``fastmath``, so every float operation is the IEEE one numpy does.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from trafficval.compiled import PARALLEL_LOCK
from trafficval.scene import SLOT_GEOMETRY
from trafficval.spaces import Action, Distance, LanePosition, Motion

_CLOSE, _NOMINAL, _FAR = int(Distance.CLOSE), int(Distance.NOMINAL), int(Distance.FAR)
_APPROACHING, _STABLE, _DISTANCING = (
    int(Motion.APPROACHING),
    int(Motion.STABLE),
    int(Motion.DISTANCING),
)
_LEFTMOST, _MIDDLE, _RIGHTMOST = (
    int(LanePosition.LEFTMOST),
    int(LanePosition.MIDDLE),
    int(LanePosition.RIGHTMOST),
)
_MAINTAIN, _ACC, _DEC = int(Action.MAINTAIN), int(Action.ACCELERATE), int(Action.DECELERATE)
_HACC, _HDEC = int(Action.HARD_ACCELERATE), int(Action.HARD_DECELERATE)
_LEFT, _RIGHT = int(Action.MOVE_LEFT), int(Action.MOVE_RIGHT)
_DIGIT = 9
_BASE = 9**5

# (lane offset, ahead?) of the slots in Slot order, from the scene's own geometry
_OFFSETS = np.array([offset for _, offset, _ in SLOT_GEOMETRY], dtype=np.int64)
_AHEAD = np.array([ahead for _, _, ahead in SLOT_GEOMETRY])
__all__ = ["PARALLEL_LOCK", "inverse_cdf", "motion", "replace", "reward", "ring_scene"]


@nb.njit(cache=True, nogil=True)
def _lane_rows(lane_b: np.ndarray, n_lanes: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows of one environment grouped by lane (row order within a lane) and lane starts."""
    n = lane_b.shape[0]
    counts = np.zeros(n_lanes + 2, np.int64)
    for i in range(n):
        counts[lane_b[i]] += 1
    starts = np.zeros(n_lanes + 3, np.int64)
    for ln in range(n_lanes + 2):
        starts[ln + 1] = starts[ln] + counts[ln]
    fill = starts[:-1].copy()
    rows = np.empty(n, np.int64)
    for i in range(n):
        ln = lane_b[i]
        rows[fill[ln]] = i
        fill[ln] += 1
    return rows, starts


@nb.njit(cache=True, nogil=True)
def _sort_by_position(rows: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """``rows`` ordered by ``pos[rows]``, ties in the given (row) order."""
    keys = np.empty(rows.shape[0])
    for j in range(rows.shape[0]):
        keys[j] = pos[rows[j]]
    return rows[np.argsort(keys, kind="mergesort")]


@nb.njit(cache=True, nogil=True, parallel=True)
def ring_scene(
    y: np.ndarray,
    v: np.ndarray,
    lane: np.ndarray,
    n_lanes: int,
    ring_m: float,
    res_m: float,
    sight_m: float,
    far_m: float,
    close_m: float,
    stable_mps: float,
    with_lane_position: bool,
    index: np.ndarray,
    gap: np.ndarray,
    closing: np.ndarray,
    distance: np.ndarray,
    motion: np.ndarray,
    lane_pos: np.ndarray,
    state: np.ndarray,
) -> None:
    """Neighbours, classes and state ids of every vehicle of B rings (outputs in place).

    ``y``, ``v``, ``lane``: (B, N). Outputs: ``index`` (B, N, 5) vehicle index within the
    env or -1, ``gap``/``closing`` (B, N, 5) NaN when absent, ``distance``/``motion``
    (B, N, 5), ``lane_pos`` and ``state`` (B, N).
    """
    B, N = y.shape
    for b in nb.prange(B):
        yq = np.empty(N)
        tick = np.empty(N, np.int64)
        for i in range(N):
            yy = y[b, i] % ring_m
            yq[i] = yy
            tick[i] = np.int64(np.rint(yy / res_m))
        rows, starts = _lane_rows(lane[b], n_lanes)
        # candidates per lane: the rows with copies one lap behind (0), as is (1), one lap
        # ahead (2), sorted by (tick, row, copy) as scene.find_neighbours' lexsort does
        ct = np.empty(3 * N, np.int64)
        cr = np.empty(3 * N, np.int64)
        cc = np.empty(3 * N, np.int64)
        cy = np.empty(3 * N)
        for ln in range(1, n_lanes + 1):
            lo, hi = starts[ln], starts[ln + 1]
            k = hi - lo
            if k == 0:
                continue
            srt = _sort_by_position(rows[lo:hi], yq)
            rows[lo:hi] = srt
            base = 3 * lo
            for copy in range(3):
                for j in range(k):
                    r = srt[j]
                    p = base + copy * k + j
                    if copy == 1:
                        cy[p] = yq[r]
                        ct[p] = tick[r]
                    else:
                        yy = yq[r] + ring_m if copy == 2 else yq[r] - ring_m
                        cy[p] = yy
                        ct[p] = np.int64(np.rint(yy / res_m))
                    cr[p] = r
                    cc[p] = copy
            # insertion sort by (tick, row, copy): the three blocks are already sorted by
            # position, so this only fixes rare ties and the seam (near linear)
            for p in range(base + 1, base + 3 * k):
                t0, r0, c0, y0 = ct[p], cr[p], cc[p], cy[p]
                q = p - 1
                while q >= base and (
                    ct[q] > t0 or (ct[q] == t0 and (cr[q] > r0 or (cr[q] == r0 and cc[q] > c0)))
                ):
                    ct[q + 1], cr[q + 1], cc[q + 1], cy[q + 1] = ct[q], cr[q], cc[q], cy[q]
                    q -= 1
                ct[q + 1], cr[q + 1], cc[q + 1], cy[q + 1] = t0, r0, c0, y0
        # first candidate with tick > the vehicle's own, in the lanes left, same, right:
        # vehicles of a lane in position order, one pointer per target lane (a merge)
        ub = np.full((N, 3), -1, np.int64)
        for ln in range(1, n_lanes + 1):
            for d in range(3):
                tl = ln + d - 1
                if tl < 1 or tl > n_lanes or starts[tl + 1] == starts[tl]:
                    continue
                p = 3 * starts[tl]
                end = 3 * starts[tl + 1]
                for j in range(starts[ln], starts[ln + 1]):
                    r = rows[j]
                    tq = tick[r]
                    while p < end and ct[p] <= tq:
                        p += 1
                    ub[r, d] = p
        for i in range(N):
            li = lane[b, i]
            st = 0
            for s in range(5):
                tl = li + _OFFSETS[s]
                found = -1
                a = ub[i, _OFFSETS[s] + 1]
                if a >= 0:
                    lo, hi = 3 * starts[tl], 3 * starts[tl + 1]
                    p = a if _AHEAD[s] else a - 1
                    if lo <= p < hi and cr[p] != i:
                        found = p
                if found < 0:
                    index[b, i, s] = -1
                    gap[b, i, s] = np.nan
                    closing[b, i, s] = np.nan
                    distance[b, i, s] = _FAR
                    motion[b, i, s] = _DISTANCING
                    st += (3 * _FAR + _DISTANCING) * _DIGIT**s
                    continue
                o = cr[found]
                g = abs(cy[found] - yq[i])
                c = v[b, i] - v[b, o] if _AHEAD[s] else v[b, o] - v[b, i]
                index[b, i, s] = o
                gap[b, i, s] = g
                closing[b, i, s] = c
                dc = _FAR
                mc = _STABLE
                if g <= sight_m:
                    if g < close_m:
                        dc = _CLOSE
                    elif g <= far_m:
                        dc = _NOMINAL
                    if c > stable_mps:
                        mc = _APPROACHING
                    elif c < -stable_mps:
                        mc = _DISTANCING
                else:
                    mc = _DISTANCING
                distance[b, i, s] = dc
                motion[b, i, s] = mc
                st += (3 * dc + mc) * _DIGIT**s
            lp = _MIDDLE
            if li >= n_lanes:
                lp = _RIGHTMOST
            elif li <= 1:
                lp = _LEFTMOST
            lane_pos[b, i] = lp
            if with_lane_position:
                st += lp * _BASE
            state[b, i] = st


@nb.njit(cache=True, nogil=True)
def motion(
    act: np.ndarray,
    normals: np.ndarray,
    uniform: np.ndarray,
    accel_params: np.ndarray,
    y0: np.ndarray,
    v0: np.ndarray,
    lane0: np.ndarray,
    n_lanes: int,
    ring_m: float,
    dt: float,
    v_min: float,
    v_max: float,
    maintain_mps2: float,
    hard_mps2: float,
    length_m: float,
    accel: np.ndarray,
    lane1: np.ndarray,
    blocked: np.ndarray,
    disp: np.ndarray,
    v1: np.ndarray,
    clamped: np.ndarray,
    y1: np.ndarray,
    observed: np.ndarray,
    collided: np.ndarray,
) -> None:
    """The motion of one step: acceleration, lanes, kinematics, observed action, collisions.

    ``normals`` (B, N, 2) and ``uniform`` (B, N) are the draws of
    :func:`trafficval.spaces.sample_acceleration` (``accel_params``: maintain sd, soft
    low, soft high, hard base, hard sd), turned into the same accelerations; the
    kinematics are :func:`trafficval.sim.core.advance` over one step, the observed
    action :func:`trafficval.spaces.classify_action`, then :func:`_collide_env`.
    """
    B, N = act.shape
    sd_m, low, high, hard_base, hard_sd = (
        accel_params[0],
        accel_params[1],
        accel_params[2],
        accel_params[3],
        accel_params[4],
    )
    span = high - low
    for b in range(B):  # serial: at ~1,500 vehicles threads cost more than they give
        for i in range(N):
            a_id = act[b, i]
            if a_id == _MAINTAIN:
                acc = normals[b, i, 0] * sd_m
            elif a_id == _ACC:
                acc = uniform[b, i] * span + low
            elif a_id == _DEC:
                acc = -(uniform[b, i] * span + low)
            elif a_id == _HACC:
                acc = hard_base + abs(normals[b, i, 1]) * hard_sd
            elif a_id == _HDEC:
                acc = -(hard_base + abs(normals[b, i, 1]) * hard_sd)
            else:
                acc = 0.0
            accel[b, i] = acc
            ln = lane0[b, i]
            target = ln + (1 if a_id == _RIGHT else 0) - (1 if a_id == _LEFT else 0)
            blk = target < 1 or target > n_lanes
            l1 = ln if blk else target
            lane1[b, i] = l1
            blocked[b, i] = blk
            v = v0[b, i]
            bound = v_max if acc > 0 else v_min
            t_hit = (bound - v) / acc if acc != 0 else np.inf
            t_free = min(max(t_hit, 0.0), dt)
            v_end = min(max(v + acc * t_free, v_min), v_max)
            d = v * t_free + 0.5 * acc * t_free * t_free + v_end * (dt - t_free)
            disp[b, i] = d
            v1[b, i] = v_end
            vr = v + acc * dt
            clamped[b, i] = vr > v_max or vr < v_min
            yy = y0[b, i] + d
            y1[b, i] = yy - ring_m if yy >= ring_m else yy
            dl = l1 - ln
            if dl < 0:
                obs = _LEFT
            elif dl > 0:
                obs = _RIGHT
            else:
                a_obs = (v_end - v) / dt
                mag = abs(a_obs)
                obs = _MAINTAIN
                if mag >= hard_mps2:
                    obs = _HACC if a_obs > 0 else (_HDEC if a_obs < 0 else _MAINTAIN)
                elif mag >= maintain_mps2:
                    obs = _ACC if a_obs > 0 else (_DEC if a_obs < 0 else _MAINTAIN)
            observed[b, i] = obs
        _collide_env(b, y1, disp, lane1, n_lanes, ring_m, length_m, collided)


@nb.njit(cache=True, nogil=True)
def _collide_env(
    b: int,
    y1: np.ndarray,
    disp: np.ndarray,
    lane1: np.ndarray,
    n_lanes: int,
    ring_m: float,
    length_m: float,
    out: np.ndarray,
) -> None:
    """Vehicles of env ``b`` that overlap at the end of the step or passed through another.

    Per (env, end lane): the rows by end position, doubled with a copy one lap ahead;
    overlapping neighbours (closer than a vehicle length) and inversions of the start
    positions in the end frame (prefix max / suffix min) are hits.
    """
    N = y1.shape[1]
    rows, starts = _lane_rows(lane1[b], n_lanes)
    for i in range(N):
        out[b, i] = False
    for ln in range(1, n_lanes + 1):
        lo, hi = starts[ln], starts[ln + 1]
        k = hi - lo
        if k == 0:
            continue
        srt = _sort_by_position(rows[lo:hi], y1[b])
        n2 = 2 * k
        Y = np.empty(n2)
        W = np.empty(n2)
        V = np.empty(n2, np.int64)
        for j in range(k):
            r = srt[j]
            Y[j] = y1[b, r]
            W[j] = y1[b, r] - disp[b, r]
            Y[j + k] = Y[j] + ring_m
            W[j + k] = W[j] + ring_m
            V[j] = r
            V[j + k] = r
        hit = np.zeros(n2, np.bool_)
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


@nb.njit(cache=True, nogil=True)
def replace(
    collided: np.ndarray,
    y: np.ndarray,
    v: np.ndarray,
    lane: np.ndarray,
    vbar: np.ndarray,
    want: np.ndarray,
    n_lanes: int,
    ring_m: float,
    two_len_m: float,
) -> None:
    """Re-place colliders in place: middle of the largest gap of a drawn lane.

    ``want``: the drawn lane (0-based) of every collider, env-major and in vehicle order
    within an env. A collider goes to the largest gap of its lane, or of the whole
    environment if that one is shorter than ``two_len_m``, at the env's mean speed
    ``vbar``; the gap is split in two halves. Ties go to the first gap in
    (lane, rank) order, as numpy's argmax.
    """
    B, N = y.shape
    w_at = 0
    for b in range(B):
        n_col = 0
        for i in range(N):
            if collided[b, i]:
                n_col += 1
        if n_col == 0:
            continue
        keep_lane = np.empty(N, np.int64)
        for i in range(N):
            keep_lane[i] = 0 if collided[b, i] else lane[b, i]  # lane 0: not kept
        rows, starts = _lane_rows(keep_lane, n_lanes)
        cap = N + n_col + 1
        G = np.full((n_lanes, cap), -np.inf)
        R = np.zeros((n_lanes, cap))
        fill = np.ones(n_lanes, np.int64)
        for ln in range(1, n_lanes + 1):
            lo, hi = starts[ln], starts[ln + 1]
            k = hi - lo
            if k == 0:
                G[ln - 1, 0] = ring_m  # an empty lane is one gap of a whole lap
                continue
            srt = _sort_by_position(rows[lo:hi], y[b])
            for j in range(k):
                yj = y[b, srt[j]]
                if k == 1:
                    glen = ring_m
                else:
                    d = y[b, srt[(j + 1) % k]] - yj
                    glen = d + ring_m if d < 0 else d
                G[ln - 1, j] = glen
                R[ln - 1, j] = yj
            fill[ln - 1] = k
        for i in range(N):
            if not collided[b, i]:
                continue
            wl = want[w_at]
            w_at += 1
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
            v[b, i] = vbar[b]
            G[li, si] = half
            f = fill[li]
            G[li, f] = half
            R[li, f] = pos
            fill[li] = f + 1


@nb.njit(cache=True, nogil=True)
def reward(
    collided: np.ndarray,
    v1: np.ndarray,
    vbar: np.ndarray,
    front_distance: np.ndarray,
    act: np.ndarray,
    effort_table: np.ndarray,
    weights: np.ndarray,
    collision: np.ndarray,
    speed: np.ndarray,
    distance: np.ndarray,
    effort: np.ndarray,
    total: np.ndarray,
) -> None:
    """The terms and the total of :func:`trafficval.sim.reward.reward_terms`, same order.

    ``weights``: collision, speed, distance, effort; ``vbar`` (B,) the env mean speed.
    """
    B, N = v1.shape
    wc, ws, wd, we = weights[0], weights[1], weights[2], weights[3]
    for b in range(B):
        vb = vbar[b]
        for i in range(N):
            c = -1.0 if collided[b, i] else 0.0
            s = -abs(v1[b, i] - vb) / vb
            d = float(front_distance[b, i] - _NOMINAL)
            e = effort_table[act[b, i]]
            collision[b, i] = c
            speed[b, i] = s
            distance[b, i] = d
            effort[b, i] = e
            total[b, i] = wc * c + ws * s + wd * d + we * e


@nb.njit(cache=True, nogil=True)
def inverse_cdf(cdf: np.ndarray, states: np.ndarray, u: np.ndarray, out: np.ndarray) -> None:
    """``out = #{j : cdf[state, j] <= u}`` elementwise (flat arrays): a ~ π(·|s) by inverse CDF.

    ``cdf`` (S, A-1) holds the cumulative probabilities without the last column.
    """
    n_cols = cdf.shape[1]
    for i in range(states.shape[0]):
        st = states[i]
        x = u[i]
        n = 0
        for j in range(n_cols):
            if cdf[st, j] <= x:
                n += 1
        out[i] = n
