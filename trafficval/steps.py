"""Decision steps: a frame table resampled into 1 s steps per driver.

A decision step of ``step_frames`` frames (10 frames = 1 s, the simulator's policy
period) runs on the global frame clock, from frame ``k * step_frames`` to
``(k + 1) * step_frames``, so all drivers decide in the same instants, as the
simulated ones do. For each step the *state* is quantised from the scene at the
start frame and the *action* is classified from what the driver did over the step:
a lane change if the lane id differs between the end and the start (to a lower id:
left), otherwise the mean acceleration over the step, ``(v_end - v_start) / 1 s``.
Positions and speeds are, by default (``ingest.kinematics = "savgol"``), those of a
local cubic fit of the positions (:func:`trafficval.kinematics.smooth_positions`):
NGSIM's frame noise would otherwise decide many action and motion classes. With
``"raw"`` they are the file's own, and ``ingest.accel_source = "v_acc"`` takes the
mean of the frames' ``v_Acc`` instead (clipped by NGSIM at +-11.2 ft/s^2).

A step is used only if the driver has every frame of it and stays on a modelled
lane (1-5 on US-101) throughout. Excluded steps are counted by reason:

* ``partial_first`` / ``partial_last``: the part of a track before its first /
  after its last step boundary (one per track that has such a part);
* ``missing_frames``: a step whose frames are not all present;
* ``off_mainline``: the ego is on a lane that is not modelled (US-101 lanes 6-8:
  auxiliary lane, on-ramp, off-ramp) at some frame of the step, i.e. it is
  there or enters or leaves it. Vehicles on those lanes are not neighbours either;
* ``censored_edge`` (``ingest.censor_edges``): a neighbour slot at the step's start
  is empty while its sight range reaches past the recorded road's end
  (:func:`trafficval.scene.censored_slots`): the state is unknown, not "absent".
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from itertools import pairwise

import numpy as np
import pandas as pd

from trafficval.config import FRAME_S, Config
from trafficval.scene import censored_slots, find_neighbours, section_edges
from trafficval.spaces import SLOT_NAMES, classify_action, observe

STEP_COLUMNS: tuple[str, ...] = (
    "location", "period", "vehicle_id", "t_s", "frame", "lane", "lane_position",
    *(f"{s}_{k}" for s in SLOT_NAMES for k in ("distance", "motion")),
    "state", "accel_mps2", "action", "v_mps", "front_gap_m", "front_closing_mps",
)  # fmt: skip
EXCLUSION_REASONS: tuple[str, ...] = (
    "partial_first", "partial_last", "missing_frames", "off_mainline", "censored_edge",
)  # fmt: skip


@dataclass
class StepStats:
    """Counts of used and excluded decision steps (the ingest summary)."""

    decision_steps: int = 0
    drivers: int = 0
    vehicles: int = 0  # tracks (a vehicle id within one location and period)
    frames: int = 0  # distinct (location, period, frame) instants
    frame_rows: int = 0
    excluded: dict[str, int] = field(default_factory=lambda: dict.fromkeys(EXCLUSION_REASONS, 0))

    def add(self, other: StepStats) -> None:
        """Add the counts of another table's steps (periods and files are disjoint)."""
        self.decision_steps += other.decision_steps
        self.drivers += other.drivers
        self.vehicles += other.vehicles
        self.frames += other.frames
        self.frame_rows += other.frame_rows
        for k, v in other.excluded.items():
            self.excluded[k] += v


def _codes(column: pd.Series) -> tuple[np.ndarray, pd.Index]:
    """Codes of a column against its sorted distinct values (``pd.factorize(sort=True)``).

    The readers give categoricals: their codes are used directly when the categories
    are sorted and all used, which skips a hash pass over millions of rows.
    """
    if isinstance(column.dtype, pd.CategoricalDtype):
        cats = column.cat.categories
        codes = column.cat.codes.to_numpy().astype(np.int64)
        if cats.is_monotonic_increasing and codes.min() >= 0:
            used = np.bincount(codes, minlength=len(cats)) > 0
            if used.all():
                return codes, cats
            return (np.cumsum(used) - 1)[codes], cats[used]  # drop unused categories
        column = column.astype(object)
    codes, uniques = pd.factorize(column, sort=True)
    return codes, pd.Index(uniques)


def decision_steps(frames: pd.DataFrame, config: Config) -> tuple[pd.DataFrame, StepStats]:
    """Decision-step table (one row per driver per used step) of a frame table.

    ``frames`` must be sorted by location, period, vehicle and frame (as the readers
    return it) with unique frames per vehicle.
    """
    step = config.ingest.step_frames
    stats = StepStats()
    n = len(frames)
    if n == 0:
        return pd.DataFrame({c: pd.Series(dtype="float64") for c in STEP_COLUMNS}), stats
    loc_codes, loc_uniques = _codes(frames["location"])
    per_codes, per_uniques = _codes(frames["period"])
    vid = frames["vehicle_id"].to_numpy(np.int64)
    frame = frames["frame"].to_numpy(np.int64)
    lane = frames["lane"].to_numpy(np.int64)
    v = frames["v_mps"].to_numpy(np.float64)
    y = frames["y_m"].to_numpy(np.float64)
    lp_code = loc_codes.astype(np.int64) * len(per_uniques) + per_codes
    # track boundaries: rows sorted by (location, period, vehicle, frame)
    new_track = np.ones(n, dtype=bool)
    new_track[1:] = (lp_code[1:] != lp_code[:-1]) | (vid[1:] != vid[:-1])
    track_id = np.cumsum(new_track) - 1
    stats.vehicles = int(track_id[-1]) + 1
    stats.frame_rows = n
    # distinct (location, period, frame): a presence table, cheaper than np.unique
    f_lo, f_hi = int(frame.min()), int(frame.max())
    seen = np.zeros((int(lp_code.max()) + 1) * (f_hi - f_lo + 1), dtype=bool)
    seen[lp_code * (f_hi - f_lo + 1) + (frame - f_lo)] = True
    stats.frames = int(np.count_nonzero(seen))
    order_ok = np.all((np.diff(frame) > 0) | new_track[1:])
    if not order_ok:
        raise ValueError("frame table must be sorted by location, period, vehicle and frame")
    if config.ingest.kinematics == "savgol":
        from trafficval.kinematics import smooth_positions

        kin = smooth_positions(
            track_id, frame, y, window_frames=config.ingest.smooth_window_frames,
            order=config.ingest.smooth_order, v_fallback_mps=v,
        )  # fmt: skip
        y, v = kin.y_m, kin.v_mps

    lane_table = np.zeros(max(int(lane.max()), *config.ingest.modelled_lanes) + 1, dtype=bool)
    lane_table[list(config.ingest.modelled_lanes)] = True
    modelled = lane_table[np.maximum(lane, 0)] & (lane >= 0)
    off = np.concatenate([[0], np.cumsum(~modelled)])  # off[i] = off-mainline rows before i

    # track-level partial steps
    first_idx = np.flatnonzero(new_track)
    last_idx = np.concatenate([first_idx[1:] - 1, [n - 1]])
    stats.excluded["partial_first"] = int((frame[first_idx] % step != 0).sum())
    stats.excluded["partial_last"] = int((frame[last_idx] % step != 0).sum())
    grid_first = -(-frame[first_idx] // step)  # ceil
    grid_last = frame[last_idx] // step
    n_grid = np.maximum(grid_last - grid_first, 0)  # full grid intervals inside each track

    start = np.flatnonzero(frame % step == 0)
    end = start + step
    in_range = end < n
    end_c = np.where(in_range, end, 0)
    complete = (
        in_range & (track_id[end_c] == track_id[start]) & (frame[end_c] == frame[start] + step)
    )
    start, end = start[complete], end[complete]
    stats.excluded["missing_frames"] = int(n_grid.sum() - start.size)
    mainline = (off[end + 1] - off[start]) == 0
    stats.excluded["off_mainline"] = int((~mainline).sum())
    start, end = start[mainline], end[mainline]

    # scene at decision-step frames only: candidates are modelled-lane rows of those frames
    cand = np.flatnonzero((frame % step == 0) & modelled)
    group = lp_code[cand] * (int(frame.max()) + 1) + frame[cand]
    is_query = np.zeros(cand.size, dtype=bool)
    pos_in_cand = np.searchsorted(cand, start)
    is_query[pos_in_cand] = True
    nb = find_neighbours(group, lane[cand], y[cand], v[cand], query=is_query)
    gap = nb.gap_m[pos_in_cand]
    closing = nb.closing_mps[pos_in_cand]
    if config.ingest.censor_edges:
        at_decision = np.flatnonzero(frame % step == 0)  # every lane: the road's extent
        lo, hi = section_edges(
            lp_code[at_decision] * (int(frame.max()) + 1) + frame[at_decision], y[at_decision]
        )
        pos_dec = np.searchsorted(at_decision, start)
        y_start = y[start]
        cut = censored_slots(
            nb.index[pos_in_cand], y_start, lo[pos_dec], hi[pos_dec], config.spaces.sight_m,
            lane=lane[start], n_lanes=max(config.ingest.modelled_lanes),
        ).any(axis=1)  # fmt: skip
        stats.excluded["censored_edge"] = int(cut.sum())
        start, end = start[~cut], end[~cut]
        gap, closing = gap[~cut], closing[~cut]
    d, m, lpos, state = observe(gap, closing, lane[start], config.spaces, speed_mps=v[start])

    dt = step * FRAME_S
    if config.ingest.accel_source == "velocity" or config.ingest.kinematics == "savgol":
        accel = (v[end] - v[start]) / dt
    else:
        csum = np.concatenate([[0.0], np.cumsum(frames["a_mps2"].to_numpy(np.float64))])
        accel = (csum[end] - csum[start]) / step
    action = classify_action(accel, lane[end] - lane[start], config.spaces)

    cols: dict[str, object] = {
        "location": pd.Categorical.from_codes(loc_codes[start], categories=loc_uniques),
        "period": pd.Categorical.from_codes(per_codes[start], categories=per_uniques),
        "vehicle_id": vid[start],
        "t_s": frame[start] * FRAME_S,
        "frame": frame[start],
        "lane": lane[start].astype(np.int16),
        "lane_position": lpos.astype(np.int8),
    }
    for k, name in enumerate(SLOT_NAMES):
        cols[f"{name}_distance"] = d[:, k].astype(np.int8)
        cols[f"{name}_motion"] = m[:, k].astype(np.int8)
    cols.update(
        state=state.astype(np.int64),
        accel_mps2=accel,
        action=action.astype(np.int8),
        v_mps=v[start],
        front_gap_m=gap[:, 0],
        front_closing_mps=closing[:, 0],
    )
    out = pd.DataFrame(cols)
    stats.decision_steps = len(out)
    tracks = track_id[start]  # sorted: count the changes
    stats.drivers = int(tracks.size and 1 + np.count_nonzero(tracks[1:] != tracks[:-1]))
    return out, stats


def stack_steps(tables: Sequence[pd.DataFrame]) -> pd.DataFrame:
    """Step tables one under the other; ``location``/``period`` stay categoricals
    (of the union of their values, sorted)."""
    if len(tables) == 1:
        return tables[0]
    out = pd.concat(tables, ignore_index=True)
    for col in ("location", "period"):
        values = sorted(set().union(*(t[col].unique() for t in tables)))
        out[col] = out[col].astype(pd.CategoricalDtype(values))
    return out


def decision_steps_by_period(
    frames: pd.DataFrame, config: Config, executor: Executor | None = None
) -> tuple[pd.DataFrame, StepStats]:
    """:func:`decision_steps` of each (location, period) block, in ``executor`` if given.

    Periods never see each other (a neighbour lives in one frame of one period), so
    the blocks are independent and the result is that of :func:`decision_steps` on
    the whole table; an export holding three periods uses both cores this way.
    """
    if executor is None or len(frames) == 0:
        return decision_steps(frames, config)
    loc, _ = _codes(frames["location"])
    per, per_names = _codes(frames["period"])
    key = loc * max(len(per_names), 1) + per
    cuts = np.flatnonzero(key[1:] != key[:-1]) + 1
    if cuts.size == 0:
        return decision_steps(frames, config)
    bounds = [0, *cuts.tolist(), len(frames)]
    blocks = [frames.iloc[a:b] for a, b in pairwise(bounds)]
    results = list(executor.map(lambda f: decision_steps(f, config), blocks))
    stats = StepStats()
    for _, st in results:
        stats.add(st)
    return stack_steps([r[0] for r in results]), stats
