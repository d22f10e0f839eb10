"""The ring scene: the five neighbours and the state of every simulated vehicle, compiled.

:func:`scene_env` is :func:`trafficval.scene.find_neighbours` with ``ring_length_m``
(candidates with ghost copies one lap behind and ahead, positions as 0.1 mm ticks, ties
in ticks broken by the order by position, then row) followed by
:func:`trafficval.spaces.observe`. The neighbour search is written twice, for a good
reason: the ingest searches millions of rows of arbitrary groups with sorts and
``searchsorted``, a ring step searches 125 vehicles a few hundred times a second, for
which library sorts and their allocations are the cost. The classes are *not* written
twice: both call :func:`trafficval.spaces.distance_class`, :func:`~trafficval.spaces.motion_class`,
:func:`~trafficval.spaces.lane_position_class` and the state-id digits. The tests run
both searches on the same rings and require the same neighbours to the bit
(``tests/test_sim_kernels.py`` through the numpy reference simulator).

A ring's vehicles are kept grouped by lane (:func:`group_lanes`) and sorted by
position within a lane (:func:`sort_lane`, insertion sorts in place: a lane holds ~25
vehicles and the last step's order makes them nearly linear).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numba as nb
import numpy as np
import numpy.typing as npt

from trafficval.scene import SLOT_GEOMETRY
from trafficval.spaces import (
    N_SLOTS,
    Quantiser,
    Slot,
    distance_class,
    lane_digit,
    lane_position_class,
    motion_class,
    slot_digit,
    speed_class,
    speed_digit,
)

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

# (lane offset, ahead?) of the slots in Slot order, from the scene's own geometry
_OFFSETS = np.array([offset for _, offset, _ in SLOT_GEOMETRY], dtype=np.int64)
_AHEAD = np.array([ahead for _, _, ahead in SLOT_GEOMETRY])


class Observation(NamedTuple):
    """The scene of every vehicle at a decision instant, arrays of shape (B, N[, 5]).

    Slots in :class:`~trafficval.spaces.Slot` order; the compiled scene fills it in
    (env, vehicle) order.
    """

    states: IntArray
    """State id, (B, N)."""
    distance: IntArray
    """Distance class per slot, (B, N, 5)."""
    motion: IntArray
    """Motion class per slot, (B, N, 5)."""
    lane_position: IntArray
    """Lane position class, (B, N)."""
    gap_m: FloatArray
    """Gap per slot (NaN if absent), (B, N, 5)."""
    closing_mps: FloatArray
    """Closing speed per slot (NaN if absent), (B, N, 5)."""
    neighbour: IntArray
    """Vehicle index (within the env) of the neighbour in each slot, -1 if none."""

    @property
    def front(self) -> IntArray:
        """Vehicle index (within the env) of the front neighbour, -1 if none."""
        return self.neighbour[:, :, Slot.FRONT]

    @property
    def front_distance(self) -> IntArray:
        """Distance class of the front slot, (B, N)."""
        return self.distance[:, :, Slot.FRONT]


def empty_observation(n_envs: int, n_vehicles: int) -> Observation:
    """Uninitialised arrays of an :class:`Observation` of B rings x N vehicles."""
    per, slots = (n_envs, n_vehicles), (n_envs, n_vehicles, N_SLOTS)
    states, lane_position = np.empty((2, *per), np.int64)
    distance, motion, neighbour = np.empty((3, *slots), np.int64)
    gap_m, closing_mps = np.empty((2, *slots))
    return Observation(
        states=states, distance=distance, motion=motion, lane_position=lane_position,
        gap_m=gap_m, closing_mps=closing_mps, neighbour=neighbour,
    )  # fmt: skip


@nb.njit(cache=True, nogil=True)
def group_lanes(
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
def sort_lane(rows: np.ndarray, lo: int, hi: int, pos: np.ndarray) -> None:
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
def scene_env(
    b: int,
    y: np.ndarray,
    v: np.ndarray,
    lane: np.ndarray,
    prm: Any,
    qt: Quantiser,
    scene: Observation,
    hint: np.ndarray,
    order: np.ndarray,
) -> None:
    """Neighbours, classes and state id of every vehicle of ring ``b`` (outputs in place).

    ``hint``: any permutation of the rows (speed only; not ``order[b]`` itself);
    ``order[b]`` receives the rows by (lane, position), the next step's hint.
    """
    N = y.shape[1]
    n_lanes = qt.n_lanes
    ring_m, res_m = prm.ring_m, prm.resolution_m
    yq = np.empty(N)
    tick = np.empty(N, np.int64)
    for i in range(N):
        yy = y[b, i] % ring_m
        yq[i] = yy
        tick[i] = np.int64(np.rint(yy / res_m))
    rows = order[b]
    starts = np.empty(n_lanes + 3, np.int64)
    group_lanes(lane[b], n_lanes, hint, rows, starts)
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
        sort_lane(rows, lo, hi, yq)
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
    # the slots, classified by the quantisers the NGSIM ingest uses (trafficval.spaces)
    for i in range(N):
        li = lane[b, i]
        yi = yq[i]
        vi = v[b, i]
        lp = lane_position_class(li, qt)
        st = lane_digit(lp, qt) + speed_digit(speed_class(vi, qt), qt)
        for s in range(5):
            tl = li + _OFFSETS[s]
            a = ub[i, _OFFSETS[s] + 1]
            q = a if _AHEAD[s] else a - 1
            ok = a >= 0 and c_lo[tl] <= q < c_hi[tl] and cr[q] != i
            if ok:
                o = cr[q]
                g = abs(cy[q] - yi)
                vo = v[b, o]
                c = vi - vo if _AHEAD[s] else vo - vi
            else:
                o, g, c = -1, np.nan, np.nan
            dc = distance_class(g, qt)
            mc = motion_class(c, g, qt)
            scene.neighbour[b, i, s] = o
            scene.gap_m[b, i, s] = g
            scene.closing_mps[b, i, s] = c
            scene.distance[b, i, s] = dc
            scene.motion[b, i, s] = mc
            st += slot_digit(dc, mc, s)
        scene.lane_position[b, i] = lp
        scene.states[b, i] = st


@nb.njit(cache=True, nogil=True, parallel=True)
def ring_scene(
    y: np.ndarray,
    v: np.ndarray,
    lane: np.ndarray,
    prm: Any,
    qt: Quantiser,
    scene: Observation,
    order: np.ndarray,
) -> None:
    """The scene of every ring (:func:`scene_env`), parallel over the rings.

    ``y``, ``v``, ``lane``: (B, N); ``prm`` the :class:`~trafficval.sim.layout.StepParams`;
    ``scene`` receives the neighbours and classes, ``order`` (B, N) the rows by (lane,
    position).
    """
    for b in nb.prange(y.shape[0]):
        hint = np.arange(y.shape[1])
        scene_env(b, y, v, lane, prm, qt, scene, hint, order)
