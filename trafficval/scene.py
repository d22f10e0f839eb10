"""Who is around me: the five neighbours of every vehicle in every frame.

One vectorised implementation serves the NGSIM ingest and the simulator. A
"group" is one instant of one road (a location/period/frame of the data, or an
environment at a decision step of the simulator); neighbours are searched only
within a group. The search is a single sort of all vehicles by (group, lane,
position) and five ``searchsorted`` calls, never a loop over frames or vehicles.

Conventions (DESIGN.md): lane ids are 1-based, lane 1 leftmost; "left" is lane
``- 1``. "Ahead" means a strictly larger front-bumper position ``y``; a vehicle
at exactly the same position in an adjacent lane is behind (rear, gap 0). Ties
among candidates at one position go to the lowest row index for front slots and
to the highest for rear slots, so results do not depend on input order beyond
that. The gap is the absolute difference of front-bumper positions (NGSIM's
``Space_Headway`` convention) and the closing speed ``c = -d(gap)/dt`` is
computed from the two speeds: ``v_ego - v_other`` for a vehicle ahead and
``v_other - v_ego`` for one behind.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from trafficval.spaces import N_SLOTS, Slot

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

POSITION_RESOLUTION_M = 1e-4  # positions equal to 0.1 mm are ties (NGSIM gives 0.001 ft)

# (slot, lane offset, ahead?) in Slot order; the simulator's kernel reads it too
SLOT_GEOMETRY: tuple[tuple[Slot, int, bool], ...] = (
    (Slot.FRONT, 0, True),
    (Slot.FRONT_LEFT, -1, True),
    (Slot.FRONT_RIGHT, +1, True),
    (Slot.REAR_LEFT, -1, False),
    (Slot.REAR_RIGHT, +1, False),
)


@dataclass(frozen=True)
class Neighbours:
    """Neighbour table, arrays of shape (n, 5) in :class:`~trafficval.spaces.Slot` order.

    ``index`` is the row of the neighbour in the input (-1 when absent); ``gap_m``
    and ``closing_mps`` are NaN when absent.
    """

    index: IntArray
    gap_m: FloatArray
    closing_mps: FloatArray

    @property
    def present(self) -> npt.NDArray[np.bool_]:
        return self.index >= 0


def find_neighbours(
    group: npt.ArrayLike,
    lane: npt.ArrayLike,
    y_m: npt.ArrayLike,
    v_mps: npt.ArrayLike,
    *,
    ring_length_m: float | None = None,
    query: npt.ArrayLike | None = None,
) -> Neighbours:
    """Front, front-left, front-right, rear-left and rear-right neighbour of each vehicle.

    Parameters
    ----------
    group : array of int, shape (n,)
        Which instant of which road each row belongs to; rows of different groups
        never see each other.
    lane : array of int, shape (n,)
        Lane ids, 1 = leftmost. Rows whose lane is not modelled should be removed
        by the caller (they would be seen as neighbours otherwise).
    y_m, v_mps : array of float, shape (n,)
        Front-bumper position along the road and speed.
    ring_length_m : float, optional
        For a periodic road (the simulator's ring) of this length: positions are
        taken modulo the length and neighbours are found across the seam.
    query : array of bool, shape (n,), optional
        Only rows with ``True`` are looked up (all rows are still candidates);
        other rows get absent neighbours. The ingest only needs decision-step
        frames, a tenth of all frames.

    Returns
    -------
    Neighbours
    """
    g = np.asarray(group, dtype=np.int64)
    ln = np.asarray(lane, dtype=np.int64)
    y = np.asarray(y_m, dtype=np.float64)
    v = np.asarray(v_mps, dtype=np.float64)
    n = g.shape[0]
    if not (ln.shape == y.shape == v.shape == (n,)) or g.ndim != 1:
        raise ValueError("group, lane, y_m and v_mps must be 1-D arrays of the same length")
    q = np.ones(n, dtype=bool) if query is None else np.asarray(query, dtype=bool)
    index = np.full((n, N_SLOTS), -1, dtype=np.int64)
    gap = np.full((n, N_SLOTS), np.nan)
    closing = np.full((n, N_SLOTS), np.nan)
    if n == 0:
        return Neighbours(index, gap, closing)
    if not np.all(np.isfinite(y)) or not np.all(np.isfinite(v)):
        raise ValueError("y_m and v_mps must be finite")

    rows = np.arange(n, dtype=np.int64)
    cand_y = y.copy()
    if ring_length_m is not None:
        cand_y = np.mod(cand_y, ring_length_m)
        y_q = cand_y
        # ghost copies one lap behind and one lap ahead make the seam invisible
        rows = np.concatenate([rows, rows, rows])
        cand_y = np.concatenate([cand_y - ring_length_m, cand_y, cand_y + ring_length_m])
    else:
        y_q = y
    cand_g = g[rows]
    cand_l = ln[rows]

    # exact integer keys: (group, lane) code, then position in 0.1 mm ticks
    ticks = np.round(cand_y / POSITION_RESOLUTION_M).astype(np.int64)
    t0 = int(ticks.min())
    span = int(ticks.max()) - t0 + 3
    lane_min = int(ln.min()) - 1
    n_lane_codes = int(ln.max()) - lane_min + 2
    g0 = int(g.min())
    n_groups = int(g.max()) - g0 + 1
    if n_groups * n_lane_codes * span >= 2**62:
        raise ValueError("position range too large for the exact neighbour key")

    def lane_code(gg: IntArray, ll: IntArray) -> IntArray:
        return (gg - g0) * n_lane_codes + (ll - lane_min)

    key = lane_code(cand_g, cand_l) * span + (ticks - t0 + 1)
    order = np.lexsort((rows, key))
    key_sorted = key[order]
    rows_sorted = rows[order]
    y_sorted = cand_y[order]

    qi = np.flatnonzero(q)
    q_ticks = np.round(y_q[qi] / POSITION_RESOLUTION_M).astype(np.int64) - t0 + 1
    for slot, offset, ahead in SLOT_GEOMETRY:
        code = lane_code(g[qi], ln[qi] + offset)
        probe = code * span + q_ticks
        if ahead:
            pos = np.searchsorted(key_sorted, probe, side="right")
            lo, hi = code * span, (code + 1) * span
            valid = pos < key_sorted.size
            pos_c = np.minimum(pos, key_sorted.size - 1)
            valid &= (key_sorted[pos_c] >= lo) & (key_sorted[pos_c] < hi)
        else:
            pos = np.searchsorted(key_sorted, probe, side="right") - 1
            lo = code * span
            valid = pos >= 0
            pos_c = np.maximum(pos, 0)
            valid &= key_sorted[pos_c] >= lo
            # the ego itself is never in an adjacent lane, so no self-exclusion needed
        other = rows_sorted[pos_c]
        valid &= other != qi  # on a ring a lone vehicle would see its own ghost
        dy = y_sorted[pos_c] - y_q[qi]
        sel = qi[valid]
        index[sel, slot] = other[valid]
        gap[sel, slot] = np.abs(dy[valid])
        if ahead:
            closing[sel, slot] = v[sel] - v[other[valid]]
        else:
            closing[sel, slot] = v[other[valid]] - v[sel]
    return Neighbours(index, gap, closing)


def section_edges(group: npt.ArrayLike, y_m: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """The recorded road's ends at each row's instant: the first and last position in its group.

    A trajectory file shows a road only as far as its vehicles: at an instant, nothing
    is known beyond the rearmost and the frontmost recorded vehicle (of any lane).
    On a full NGSIM file that is the study section, to within a vehicle spacing; on
    a short scene, the scene.
    """
    g = np.asarray(group, dtype=np.int64)
    y = np.asarray(y_m, dtype=np.float64)
    if g.shape != y.shape or g.ndim != 1:
        raise ValueError("group and y_m must be 1-D arrays of the same length")
    if g.size == 0:
        return np.empty(0), np.empty(0)
    codes, inverse = np.unique(g, return_inverse=True)
    lo = np.full(codes.size, np.inf)
    hi = np.full(codes.size, -np.inf)
    np.minimum.at(lo, inverse, y)
    np.maximum.at(hi, inverse, y)
    return lo[inverse], hi[inverse]


def censored_slots(
    index: npt.ArrayLike,
    y_m: npt.ArrayLike,
    lo_m: npt.ArrayLike,
    hi_m: npt.ArrayLike,
    sight_m: float,
    *,
    lane: npt.ArrayLike,
    n_lanes: int,
) -> npt.NDArray[np.bool_]:
    """Slots that cannot be observed, shape (n, 5): empty, and the sight range leaves the road.

    An empty slot means "nobody within sight" only where the recorded road covers the
    sight range; past the section's end a neighbour may be there unrecorded, so its
    distance and motion classes are unknown. A slot with a recorded vehicle (at any
    gap) is never censored: the road reaches at least that far; nor is a slot on a lane
    that is not there (left of lane 1, right of lane ``n_lanes``): it is empty by
    construction, wherever the ego is.

    Parameters
    ----------
    index : array of int, shape (n, 5)
        :attr:`Neighbours.index` (-1: no vehicle recorded in the slot).
    lane : array of int, shape (n,), keyword-only
        The ego's lane (1 = leftmost); ``n_lanes`` the modelled lanes.
    y_m, lo_m, hi_m : array of float, shape (n,)
        The ego's position and the road's recorded ends at its instant
        (:func:`section_edges`).
    sight_m : float
        The sight range of the state space.
    """
    idx = np.asarray(index, dtype=np.int64)
    y = np.asarray(y_m, dtype=np.float64)
    ln = np.asarray(lane, dtype=np.int64)
    offset = np.array([o for _, o, _ in SLOT_GEOMETRY])
    side = ln[:, None] + offset[None, :]
    empty = (idx < 0) & (side >= 1) & (side <= n_lanes)
    ahead = np.array([a for _, _, a in SLOT_GEOMETRY])
    front_cut = (y + sight_m > np.asarray(hi_m, dtype=np.float64))[:, None]
    rear_cut = (y - sight_m < np.asarray(lo_m, dtype=np.float64))[:, None]
    out: npt.NDArray[np.bool_] = empty & np.where(ahead[None, :], front_cut, rear_cut)
    return out
