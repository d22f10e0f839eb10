"""Compiled kernels of the batched core: a whole step of every ring in one call.

A ring step of 12 x 125 vehicles is small work; written as numpy calls it was ~300
calls of microseconds of overhead each, so the numpy version of the core was bound by
call overhead. Here a step is one compiled call, parallel over the environments (they
are independent), each environment done by loops over its vehicles sorted per lane
(insertion sorts in place: a lane holds ~25 vehicles, and library sorts allocate).

Each part is the *same definition* as the numpy code in ``tests/numpy_core.py``, to
the bit, and the tests require identical runs:

* :func:`_scene_env` is :func:`trafficval.scene.find_neighbours` with ``ring_length_m``
  (candidates with ghost copies one lap behind and ahead, positions as 0.1 mm ticks,
  ties in ticks broken by the order by position, then row) followed by
  :func:`trafficval.spaces.observe`, so the simulator and the NGSIM ingest share one
  definition of a neighbour and a state;
* :func:`_choose_env` is :meth:`trafficval.sim.core.BatchedSim.choose` for the level-0
  rule (a table of actions by state) and tabular policies (inverse CDF);
* :func:`_motion_env` is :func:`trafficval.spaces.sample_acceleration` (from the same
  draws), lane targets, :func:`trafficval.sim.core.advance` over one step and
  :func:`trafficval.spaces.classify_action`; :func:`_collide_env` the collision test and
  :func:`_replace_env` the re-placement of colliders, as :mod:`trafficval.sim.core`
  documents them;
* :func:`_reward_env` is :func:`trafficval.sim.reward.reward_terms`, :func:`inverse_cdf`
  the sampling of :class:`trafficval.sim.core.PolicyDriver`.

Random numbers are drawn inside the kernels, in a fixed order, from each
environment's own child generators (:class:`trafficval.sim.core.BatchedGenerator`
hands them over as numba typed lists of :class:`numpy.random.Generator`): numba's
``Generator.random`` and ``standard_normal`` advance the same bit generator and give
the same values as numpy's (``tests/test_sim_core.py`` checks it), so a stream is the
child's sequence whichever side draws from it, and the draws are spread over the
threads with their rings. No kernel uses ``fastmath``, so every float operation is
the IEEE one numpy does.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba import typed

from trafficval.compiled import PARALLEL_LOCK
from trafficval.scene import SLOT_GEOMETRY
from trafficval.spaces import Action, Distance, LanePosition, Motion, Slot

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
_FRONT = int(Slot.FRONT)
_DIGIT = 9
_BASE = 9**5
_POW = np.array([_DIGIT**s for s in range(5)], dtype=np.int64)

# (lane offset, ahead?) of the slots in Slot order, from the scene's own geometry
_OFFSETS = np.array([offset for _, offset, _ in SLOT_GEOMETRY], dtype=np.int64)
_AHEAD = np.array([ahead for _, _, ahead in SLOT_GEOMETRY])

# Layout of the float parameters ``fp`` (core.step_parameters builds it) ...
F_RING, F_DT, F_VMIN, F_VMAX, F_LENGTH = 0, 1, 2, 3, 4
F_MAINTAIN, F_HARD, F_SD, F_LOW, F_HIGH, F_HBASE, F_HSD = 5, 6, 7, 8, 9, 10, 11
F_RES, F_SIGHT, F_FAR, F_CLOSE, F_STABLE = 12, 13, 14, 15, 16
F_WC, F_WS, F_WD, F_WE = 17, 18, 19, 20
N_FP = 21
# ... and of the step's output blocks: floats (B, N), ints (B, N), flags (B, N)
O_ACCEL, O_DISP, O_V1, O_Y1, O_Y, O_V = 0, 1, 2, 3, 4, 5
O_COLLISION, O_SPEED, O_DISTANCE, O_EFFORT, O_TOTAL = 6, 7, 8, 9, 10
N_FOUT = 11
I_ACT, I_LANE1, I_OBSERVED, I_LANE, I_LANE_POS, I_STATE = 0, 1, 2, 3, 4, 5
N_IOUT = 6
B_BLOCKED, B_CLAMPED, B_COLLIDED = 0, 1, 2
N_BOUT = 3
# slot blocks: ints (3, B, N, 5) index/distance/motion, floats (2, B, N, 5) gap/closing
S_INDEX, S_DISTANCE, S_MOTION = 0, 1, 2
S_GAP, S_CLOSING = 0, 1
# driver kinds of :func:`step`
K_TABLE, K_CDF = 0, 1

__all__ = ["PARALLEL_LOCK", "generator_list", "inverse_cdf", "ring_scene", "step"]

_GENERATOR = nb.typeof(np.random.default_rng(0))


def generator_list(generators: list[np.random.Generator]) -> typed.List:
    """``generators`` as a numba typed list, the form :func:`step` draws from.

    The list refers to the same bit generators (not copies): draws in a kernel advance
    the Python objects' streams, which the caller keeps alive.
    """
    out = typed.List.empty_list(_GENERATOR)
    for g in generators:
        out.append(g)
    return out


@nb.njit(cache=True, nogil=True)
def _group_lanes(
    lane_b: np.ndarray, n_lanes: int, hint: np.ndarray, rows: np.ndarray, starts: np.ndarray
) -> None:
    """``rows``: the rows of one environment grouped by lane, in ``hint`` order within a
    lane; ``starts[ln]:starts[ln + 1]`` the group of lane ``ln`` (0 .. n_lanes + 1).

    ``hint`` is any permutation of the rows; the last step's order by (lane, position)
    makes the sorts that follow nearly linear.
    """
    n = lane_b.shape[0]
    for ln in range(n_lanes + 3):
        starts[ln] = 0
    for i in range(n):
        starts[lane_b[i] + 1] += 1
    for ln in range(n_lanes + 2):
        starts[ln + 1] += starts[ln]
    fill = starts[:-1].copy()
    for j in range(n):
        i = hint[j]
        ln = lane_b[i]
        rows[fill[ln]] = i
        fill[ln] += 1


@nb.njit(cache=True, nogil=True)
def _sort_lane(rows: np.ndarray, lo: int, hi: int, pos: np.ndarray) -> None:
    """Insertion sort of ``rows[lo:hi]`` by (``pos[row]``, row): whatever their order
    before, equal positions end in row order (a stable sort of rows in row order)."""
    for j in range(lo + 1, hi):
        r = rows[j]
        key = pos[r]
        q = j - 1
        while q >= lo and (pos[rows[q]] > key or (pos[rows[q]] == key and rows[q] > r)):
            rows[q + 1] = rows[q]
            q -= 1
        rows[q + 1] = r


@nb.njit(cache=True, nogil=True)
def _scene_env(
    b: int,
    y: np.ndarray,
    v: np.ndarray,
    lane: np.ndarray,
    n_lanes: int,
    with_lane_position: bool,
    fp: np.ndarray,
    sint: np.ndarray,
    sflt: np.ndarray,
    lane_pos: np.ndarray,
    state: np.ndarray,
    hint: np.ndarray,
    order: np.ndarray,
) -> None:
    """Neighbours, classes and state id of every vehicle of ring ``b`` (outputs in place).

    ``hint``: any permutation of the rows (speed only; not ``order[b]`` itself);
    ``order[b]`` receives the rows by (lane, position), the next step's hint.
    """
    N = y.shape[1]
    ring_m, res_m = fp[F_RING], fp[F_RES]
    sight_m, far_m, close_m, stable_mps = fp[F_SIGHT], fp[F_FAR], fp[F_CLOSE], fp[F_STABLE]
    yq = np.empty(N)
    tick = np.empty(N, np.int64)
    for i in range(N):
        yy = y[b, i] % ring_m
        yq[i] = yy
        tick[i] = np.int64(np.rint(yy / res_m))
    rows = order[b]
    starts = np.empty(n_lanes + 3, np.int64)
    _group_lanes(lane[b], n_lanes, hint, rows, starts)
    # candidates per lane: the rows (copy 1) and their ghosts one lap behind (copy 0) and
    # ahead (copy 2), sorted by (tick, rank, copy) as below.
    # Only the ghosts that can be a search result are laid out: every query tick lies in
    # [0, t_max] while copy-0 ticks are <= 0 and copy-2 ticks >= every query tick, so a
    # "last candidate <= tick" is a row or the greatest copy 0 (the ghosts of the lane's
    # last tick), and a "first candidate > tick" a row or the least copy 2 above t_max
    # (the ghosts of the lane's first ticks up to it). Exactly the full search's answers.
    t_max = 0
    for i in range(N):
        if tick[i] > t_max:
            t_max = tick[i]
    ct = np.empty(3 * N, np.int64)
    cr = np.empty(3 * N, np.int64)
    ck = np.empty(3 * N, np.int64)
    cc = np.empty(3 * N, np.int64)
    cy = np.empty(3 * N)
    c_lo = np.zeros(n_lanes + 2, np.int64)
    c_hi = np.zeros(n_lanes + 2, np.int64)
    p = 0
    for ln in range(1, n_lanes + 1):
        lo, hi = starts[ln], starts[ln + 1]
        c_lo[ln] = p
        if hi == lo:
            c_hi[ln] = p
            continue
        _sort_lane(rows, lo, hi, yq)
        # copy 0: the ghosts with the greatest tick (the last rows by position)
        j0 = hi - 1
        t_last = np.int64(np.rint((yq[rows[j0]] - ring_m) / res_m))
        while j0 > lo and np.int64(np.rint((yq[rows[j0 - 1]] - ring_m) / res_m)) == t_last:
            j0 -= 1
        for j in range(j0, hi):
            r = rows[j]
            yy = yq[r] - ring_m
            cy[p], ct[p], cr[p], ck[p], cc[p] = yy, np.int64(np.rint(yy / res_m)), r, j, 0
            p += 1
        for j in range(lo, hi):
            r = rows[j]
            cy[p], ct[p], cr[p], ck[p], cc[p] = yq[r], tick[r], r, j, 1
            p += 1
        # copy 2: the ghosts up to t_max and those tied with the first one above it
        t_stop = np.int64(-1)
        for j in range(lo, hi):
            r = rows[j]
            yy = yq[r] + ring_m
            t2 = np.int64(np.rint(yy / res_m))
            if t_stop >= 0 and t2 != t_stop:
                break
            if t2 > t_max:
                t_stop = t2
            cy[p], ct[p], cr[p], ck[p], cc[p] = yy, t2, r, j, 2
            p += 1
        c_hi[ln] = p
        # insertion sort by (tick, rank, copy), the rank being the row's place in the
        # lane by (position, row): the order of find_neighbours' lexsort on the rows
        # sorted by (env, lane, position), as the numpy core passes them. The three
        # blocks are already sorted by position: this only fixes ties and the seam.
        base = c_lo[ln]
        for q0 in range(base + 1, p):
            t0, r0, j0, k0, y0 = ct[q0], cr[q0], ck[q0], cc[q0], cy[q0]
            q = q0 - 1
            while q >= base and (
                ct[q] > t0 or (ct[q] == t0 and (ck[q] > j0 or (ck[q] == j0 and cc[q] > k0)))
            ):
                ct[q + 1], cr[q + 1], ck[q + 1] = ct[q], cr[q], ck[q]
                cc[q + 1], cy[q + 1] = cc[q], cy[q]
                q -= 1
            ct[q + 1], cr[q + 1], ck[q + 1], cc[q + 1], cy[q + 1] = t0, r0, j0, k0, y0
    # first candidate with tick > the vehicle's own, in the lanes left, same, right:
    # vehicles of a lane in position order, one pointer per target lane (a merge)
    ub = np.full((N, 3), -1, np.int64)
    for ln in range(1, n_lanes + 1):
        for d in range(3):
            tl = ln + d - 1
            if tl < 1 or tl > n_lanes or c_hi[tl] == c_lo[tl]:
                continue
            p = c_lo[tl]
            end = c_hi[tl]
            for j in range(starts[ln], starts[ln + 1]):
                r = rows[j]
                tq = tick[r]
                while p < end and ct[p] <= tq:
                    p += 1
                ub[r, d] = p
    # the slots, with selects instead of branches where the data decide (the classes):
    # close_m <= far_m <= sight_m (SpacesConfig checks it), so g < close_m and
    # g <= far_m imply g <= sight_m, and stable_mps >= 0
    for i in range(N):
        li = lane[b, i]
        yi = yq[i]
        vi = v[b, i]
        st = 0
        for s in range(5):
            tl = li + _OFFSETS[s]
            a = ub[i, _OFFSETS[s] + 1]
            p = a if _AHEAD[s] else a - 1
            ok = a >= 0 and c_lo[tl] <= p < c_hi[tl] and cr[p] != i
            q = p if ok else 0
            o = cr[q]
            g = abs(cy[q] - yi)
            vo = v[b, o]
            c = vi - vo if _AHEAD[s] else vo - vi
            dc = _FAR - (1 if g <= far_m else 0) - (1 if g < close_m else 0)
            trend = (1 if c < -stable_mps else 0) - (1 if c > stable_mps else 0)
            mc = _STABLE + trend if g <= sight_m else _DISTANCING
            if not ok:
                o, g, c, dc, mc = -1, np.nan, np.nan, _FAR, _DISTANCING
            sint[S_INDEX, b, i, s] = o
            sflt[S_GAP, b, i, s] = g
            sflt[S_CLOSING, b, i, s] = c
            sint[S_DISTANCE, b, i, s] = dc
            sint[S_MOTION, b, i, s] = mc
            st += (3 * dc + mc) * _POW[s]
        lp = _MIDDLE
        if li >= n_lanes:
            lp = _RIGHTMOST
        elif li <= 1:
            lp = _LEFTMOST
        lane_pos[b, i] = lp
        if with_lane_position:
            st += lp * _BASE
        state[b, i] = st


@nb.njit(cache=True, nogil=True, parallel=True)
def ring_scene(
    y: np.ndarray,
    v: np.ndarray,
    lane: np.ndarray,
    n_lanes: int,
    with_lane_position: bool,
    fp: np.ndarray,
    sint: np.ndarray,
    sflt: np.ndarray,
    lane_pos: np.ndarray,
    state: np.ndarray,
    order: np.ndarray,
) -> None:
    """The scene of every ring (:func:`_scene_env`), parallel over the rings.

    ``y``, ``v``, ``lane``: (B, N). Outputs: ``sint`` (3, B, N, 5) neighbour index within
    the env or -1, distance and motion classes; ``sflt`` (2, B, N, 5) gap and closing
    speed, NaN when absent; ``lane_pos`` and ``state`` (B, N); ``order`` (B, N) the rows
    by (lane, position).
    """
    for b in nb.prange(y.shape[0]):
        hint = np.arange(y.shape[1])
        _scene_env(
            b, y, v, lane, n_lanes, with_lane_position, fp, sint, sflt, lane_pos, state, hint,
            order,
        )  # fmt: skip


@nb.njit(cache=True, nogil=True)
def _impose(
    given: np.ndarray, ext: np.ndarray, ext_cols: np.ndarray, external: np.ndarray, act: np.ndarray
) -> int:
    """``act`` = ``given`` with ``ext[b, j]`` at column ``ext_cols[b, j]``; -1: the driver acts.

    Returns 0, or 1 if an action id is above the last action, 2 if an external vehicle
    has none (nothing else is changed then).
    """
    B, N = given.shape
    for b in range(B):
        for i in range(N):
            act[b, i] = given[b, i]
        for j in range(ext.shape[1]):
            act[b, ext_cols[b, j]] = ext[b, j]
    for b in range(B):
        for i in range(N):
            x = act[b, i]
            if x > _RIGHT:
                return 1
            if x < 0 and external[b, i]:
                return 2
    return 0


@nb.njit(cache=True, nogil=True)
def _choose_env(
    b: int,
    assignment: np.ndarray,
    kinds: np.ndarray,
    slots: np.ndarray,
    tables: np.ndarray,
    cdfs: np.ndarray,
    states: np.ndarray,
    uniforms: np.random.Generator,
    act: np.ndarray,
) -> None:
    """Ring ``b``'s actions: the imposed ones in ``act`` (>= 0), the drivers' where < 0.

    Driver k is a table of actions by state (``kinds[k] == K_TABLE``, no draws), a
    policy's CDF (``K_CDF``: N uniforms of the env per step, vehicle i taking the i-th,
    whether or not its action is imposed) or idle (any other kind: no vehicle is
    assigned to it).
    """
    N = act.shape[1]
    for k in range(kinds.shape[0]):
        if kinds[k] == K_TABLE:
            tab = tables[slots[k]]
            for i in range(N):
                if act[b, i] < 0 and assignment[b, i] == k:
                    act[b, i] = tab[states[b, i]]
        elif kinds[k] == K_CDF:
            cdf = cdfs[slots[k]]
            for i in range(N):
                u = uniforms.random()
                if act[b, i] < 0 and assignment[b, i] == k:
                    act[b, i] = _inverse_cdf_one(cdf, states[b, i], u)


@nb.njit(cache=True, nogil=True)
def _motion_env(
    b: int,
    normals: np.random.Generator,
    uniforms: np.random.Generator,
    y0: np.ndarray,
    v0: np.ndarray,
    lane0: np.ndarray,
    n_lanes: int,
    fp: np.ndarray,
    fout: np.ndarray,
    iout: np.ndarray,
    bout: np.ndarray,
) -> None:
    """Acceleration, lanes, kinematics and observed action of ring ``b``.

    Vehicle i takes the i-th next normal (maintain, hard) and the i-th next uniform
    (soft), whatever its action: :func:`trafficval.spaces.sample_acceleration`'s
    draws; the kinematics are :func:`trafficval.sim.core.advance` over one step, the
    observed action :func:`trafficval.spaces.classify_action`.
    """
    N = y0.shape[1]
    ring_m, dt, v_min, v_max = fp[F_RING], fp[F_DT], fp[F_VMIN], fp[F_VMAX]
    maintain_mps2, hard_mps2 = fp[F_MAINTAIN], fp[F_HARD]
    sd_m, low, high, hard_base, hard_sd = fp[F_SD], fp[F_LOW], fp[F_HIGH], fp[F_HBASE], fp[F_HSD]
    span = high - low
    for i in range(N):
        a_id = iout[I_ACT, b, i]
        z = normals.standard_normal()
        u = uniforms.random()
        if a_id == _MAINTAIN:
            acc = z * sd_m
        elif a_id == _ACC:
            acc = u * span + low
        elif a_id == _DEC:
            acc = -(u * span + low)
        elif a_id == _HACC:
            acc = hard_base + abs(z) * hard_sd
        elif a_id == _HDEC:
            acc = -(hard_base + abs(z) * hard_sd)
        else:
            acc = 0.0
        fout[O_ACCEL, b, i] = acc
        ln = lane0[b, i]
        target = ln + (1 if a_id == _RIGHT else 0) - (1 if a_id == _LEFT else 0)
        blk = target < 1 or target > n_lanes
        l1 = ln if blk else target
        iout[I_LANE1, b, i] = l1
        bout[B_BLOCKED, b, i] = blk
        v = v0[b, i]
        bound = v_max if acc > 0 else v_min
        t_hit = (bound - v) / acc if acc != 0 else np.inf
        t_free = min(max(t_hit, 0.0), dt)
        v_end = min(max(v + acc * t_free, v_min), v_max)
        d = v * t_free + 0.5 * acc * t_free * t_free + v_end * (dt - t_free)
        fout[O_DISP, b, i] = d
        fout[O_V1, b, i] = v_end
        vr = v + acc * dt
        bout[B_CLAMPED, b, i] = vr > v_max or vr < v_min
        yy = y0[b, i] + d
        fout[O_Y1, b, i] = yy - ring_m if yy >= ring_m else yy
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
        iout[I_OBSERVED, b, i] = obs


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
    _group_lanes(lane1[b], n_lanes, hint, rows, starts)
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
        _sort_lane(rows, lo, hi, y1b)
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


@nb.njit(cache=True, nogil=True)
def _replace_env(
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
    ``rows1``/``starts1``: the rows by (lane, position) before, from :func:`_collide_env`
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


@nb.njit(cache=True, nogil=True)
def _reward_env(
    b: int,
    vbar: float,
    fp: np.ndarray,
    effort_table: np.ndarray,
    sint: np.ndarray,
    fout: np.ndarray,
    iout: np.ndarray,
    bout: np.ndarray,
) -> None:
    """The terms and total of :func:`trafficval.sim.reward.reward_terms` for ring ``b``.

    D is taken from the front slot of the state the step leads to (``sint`` after the
    scene), S from the speed at the end of the motion against the env mean ``vbar``.
    """
    N = fout.shape[2]
    wc, ws, wd, we = fp[F_WC], fp[F_WS], fp[F_WD], fp[F_WE]
    for i in range(N):
        c = -1.0 if bout[B_COLLIDED, b, i] else 0.0
        s = -abs(fout[O_V1, b, i] - vbar) / vbar
        d = float(sint[S_DISTANCE, b, i, _FRONT] - _NOMINAL)
        e = effort_table[iout[I_ACT, b, i]]
        fout[O_COLLISION, b, i] = c
        fout[O_SPEED, b, i] = s
        fout[O_DISTANCE, b, i] = d
        fout[O_EFFORT, b, i] = e
        fout[O_TOTAL, b, i] = wc * c + ws * s + wd * d + we * e


@nb.njit(cache=True, nogil=True, parallel=True)
def step(
    given: np.ndarray,
    ext: np.ndarray,
    ext_cols: np.ndarray,
    external: np.ndarray,
    assignment: np.ndarray,
    kinds: np.ndarray,
    slots: np.ndarray,
    tables: np.ndarray,
    cdfs: np.ndarray,
    states: np.ndarray,
    normals: typed.List,
    uniforms: typed.List,
    y0: np.ndarray,
    v0: np.ndarray,
    lane0: np.ndarray,
    n_lanes: int,
    with_lane_position: bool,
    fp: np.ndarray,
    effort_table: np.ndarray,
    fout: np.ndarray,
    iout: np.ndarray,
    bout: np.ndarray,
    vbar: np.ndarray,
    sint: np.ndarray,
    sflt: np.ndarray,
    order: np.ndarray,
) -> int:
    """One decision step of every ring, parallel over the rings (outputs in place).

    Per ring, in the order of :meth:`trafficval.sim.core.BatchedSim.step`: actions
    (:func:`_impose`, :func:`_choose_env`), motion, collisions, the mean end speed
    ``vbar`` (summed in vehicle order), re-placement of colliders, the scene of the new
    state and the reward. ``given`` (B, N): imposed actions, -1 where the driver acts;
    ``ext`` (B, k) the actions of the external vehicles at columns ``ext_cols`` (B, k);
    ``external`` (B, N) the vehicles that must have one. Returns :func:`_impose`'s code:
    0, or the reason nothing was done (and nothing drawn). The draws: per step and
    ring, N normals from ``normals[b]`` and, from ``uniforms[b]``, N uniforms per
    policy driver, N for the motion and one per collider. Output blocks as the ``O_``,
    ``I_``, ``B_`` and ``S_`` constants lay them out.
    """
    B, N = y0.shape
    ring_m, length_m = fp[F_RING], fp[F_LENGTH]
    two_len_m = 2.0 * length_m
    status = _impose(given, ext, ext_cols, external, iout[I_ACT])
    if status:
        return status
    for b in nb.prange(B):
        gn, gu = normals[np.int64(b)], uniforms[np.int64(b)]
        _choose_env(b, assignment, kinds, slots, tables, cdfs, states, gu, iout[I_ACT])
        _motion_env(b, gn, gu, y0, v0, lane0, n_lanes, fp, fout, iout, bout)
        rows1 = np.empty(N, np.int64)
        starts1 = np.empty(n_lanes + 3, np.int64)
        n_col = _collide_env(
            b, fout[O_Y1], fout[O_DISP], iout[I_LANE1], n_lanes, ring_m, length_m,
            bout[B_COLLIDED], order[b], rows1, starts1,
        )  # fmt: skip
        total = 0.0
        for i in range(N):
            total += fout[O_V1, b, i]
            fout[O_Y, b, i] = fout[O_Y1, b, i]
            fout[O_V, b, i] = fout[O_V1, b, i]
            iout[I_LANE, b, i] = iout[I_LANE1, b, i]
        vb = total / N
        vbar[b] = vb
        if n_col:
            _replace_env(
                b, n_col, bout[B_COLLIDED], fout[O_Y], fout[O_V], iout[I_LANE], vb, gu,
                n_lanes, ring_m, two_len_m, rows1, starts1,
            )  # fmt: skip
        _scene_env(
            b, fout[O_Y], fout[O_V], iout[I_LANE], n_lanes, with_lane_position, fp, sint, sflt,
            iout[I_LANE_POS], iout[I_STATE], rows1, order,
        )  # fmt: skip
        _reward_env(b, vb, fp, effort_table, sint, fout, iout, bout)
    return 0


@nb.njit(cache=True, nogil=True)
def inverse_cdf(cdf: np.ndarray, states: np.ndarray, u: np.ndarray, out: np.ndarray) -> None:
    """``out = #{j : cdf[state, j] <= u}`` elementwise (flat arrays): a ~ π(·|s) by inverse CDF.

    ``cdf`` (S, A-1) holds the cumulative probabilities without the last column.
    """
    for i in range(states.shape[0]):
        out[i] = _inverse_cdf_one(cdf, states[i], u[i])


@nb.njit(cache=True, nogil=True)
def _inverse_cdf_one(cdf: np.ndarray, state: int, u: float) -> int:
    """``#{j : cdf[state, j] <= u}``: one draw of :func:`inverse_cdf`."""
    n = 0
    for j in range(cdf.shape[1]):
        if cdf[state, j] <= u:
            n += 1
    return n
