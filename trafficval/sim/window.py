"""A simulated run seen as NGSIM sees a road: a fixed observation window of an open section.

The US-101 study area is 640 m of road filmed for 45 minutes: a driver is recorded
while it crosses the section (tracks of ~16-50 s), neighbours beyond the ends are
not recorded, and a vehicle that leaves is never seen again. The simulator's ring
has none of that. This module cuts the ring's record (:class:`~trafficval.sim.export.Run`)
into what a camera over ``[0, window_m)`` of the ring would have recorded:

* one frame table per run, 10 Hz, the columns of the ingest's frame table
  (:func:`trafficval.ingest.read_source`), in SI units;
* a new vehicle id for every *passage* (entry into the window until exit); a
  collider's passage ends at its collision (the simulator re-places it elsewhere),
  so the collision step has no end frame and the ingest drops it;
* the rings recorded one after another on the frame clock (ring b's frames start
  at ``first_frame + b * ring_frames``), like the disjoint scenes of one NGSIM
  file: no instant holds two rings, so the section edges the ingest finds at each
  instant are the window's;
* the truth table: passage id -> level, driver, ring, vehicle slot.

The frames lie exactly on the simulated motion (:func:`trafficval.sim.motion.advance`,
the core's own kinematics). Measurement noise is applied afterwards
(:mod:`trafficval.measurement`), not here: this is what the vehicles did.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd

from trafficval.config import FRAME_S
from trafficval.sim.core import BatchedSim
from trafficval.sim.export import Run, chunk_motion

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

LOCATION = "us-101"
CLASS_AUTO = 2  # NGSIM v_Class: automobile


@dataclass(frozen=True)
class WindowedRun:
    """What the camera recorded: the frame table (sorted by period, vehicle, frame) and truth."""

    frames: pd.DataFrame
    truth: pd.DataFrame  # vehicle_id, level, driver, env, vehicle, first_frame
    window_m: float
    ring_m: float
    passages: int
    collisions_in_window: int
    ring_frames: int  # frames between the starts of two rings' recordings
    first_frame: int


PERIOD = "synthetic-us101"  # the period the reader gives synthetic-us101.txt(.gz)


def ring_frames(n_steps: int, step_frames: int) -> int:
    """Frames from one ring's first frame to the next ring's: its steps, the closing
    frame, and a minute of nothing (a whole number of steps)."""
    return step_frames * (n_steps + 1 + 60)


def window_frames(
    run: Run,
    sim: BatchedSim,
    *,
    window_m: float,
    first_frame: int = 10,
    chunk_steps: int = 60,
    on_chunk: Callable[[int], None] | None = None,
) -> WindowedRun:
    """The frames of ``run`` inside ``[0, window_m)`` of each ring, one id per passage.

    Parameters
    ----------
    run, sim : Run, BatchedSim
        A recorded run (:func:`trafficval.sim.export.simulate`) and its simulator.
    window_m : float
        Length of the observed section; the ring must be longer than the window plus
        twice the sight range, so that a driver at one end never sees the other end's
        vehicles through the unobserved part of the ring.
    first_frame : int
        Frame number of the first decision instant (a multiple of the step's frames,
        so decisions fall on the ingest's global grid).
    chunk_steps : int
        Decision steps per chunk (bounded memory).
    """
    cfg = sim.sim
    L = cfg.road_length_m
    step_frames = round(cfg.step_s / FRAME_S)
    if not 0 < window_m:
        raise ValueError(f"window_m must be > 0, got {window_m}")
    need = window_m + 2 * sim.spaces.sight_m
    if L <= need:
        raise ValueError(
            f"the ring ({L:g} m) must be longer than the window plus twice the sight range "
            f"({window_m:g} + 2 x {sim.spaces.sight_m:g} m)"
        )
    if first_frame % step_frames:
        raise ValueError(f"first_frame must be a multiple of {step_frames}, got {first_frame}")
    T, B, N = run.y.shape
    span = ring_frames(T, step_frames)
    carry_in = np.zeros((B, N), dtype=bool)  # in the window at the previous frame
    carry_id = np.full((B, N), -1, dtype=np.int64)
    next_id = 1
    parts: list[dict[str, np.ndarray]] = []
    truth: list[dict[str, np.ndarray]] = []
    for k0 in range(0, T + 1, chunk_steps):
        k1 = min(k0 + chunk_steps, T + 1)
        part, tr, carry_in, carry_id, next_id = _chunk(
            run,
            sim,
            k0,
            k1,
            window_m,
            step_frames,
            first_frame,
            span,
            carry_in,
            carry_id,
            next_id,
        )
        parts.append(part)
        truth.append(tr)
        if on_chunk is not None:
            on_chunk(k1 - k0)
    cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    order = np.lexsort((cols["frame"], cols["vehicle_id"]))
    cols = {k: v[order] for k, v in cols.items()}
    n = order.size
    frames = pd.DataFrame(
        {
            "location": pd.Categorical.from_codes(
                np.zeros(n, np.int64), categories=pd.Index([LOCATION])
            ),
            "period": pd.Categorical.from_codes(
                np.zeros(n, np.int64), categories=pd.Index([PERIOD])
            ),
            "vehicle_id": cols["vehicle_id"],
            "frame": cols["frame"],
            "t_s": cols["frame"] * FRAME_S,
            "lane": cols["lane"].astype(np.int16),
            "y_m": cols["y_m"],
            "x_m": cols["x_m"],
            "v_mps": cols["v_mps"],
            "a_mps2": cols["a_mps2"],
            "length_m": np.full(n, cfg.vehicle_length_m),
            "class": np.full(n, CLASS_AUTO, dtype=np.int8),
            "preceding": np.zeros(n, np.int64),
            "space_headway_m": np.full(n, np.nan),
        },
        copy=False,
    )
    t = {k: np.concatenate([p[k] for p in truth]) for k in truth[0]}
    driver_names = np.array([getattr(d, "name", repr(d)) for d in sim.drivers] + ["external"])
    truth_df = pd.DataFrame(
        {
            "vehicle_id": t["vehicle_id"],
            "level": run.levels[t["env"], t["vehicle"]],
            "driver": driver_names[sim.assignment[t["env"], t["vehicle"]]],
            "env": t["env"],
            "vehicle": t["vehicle"],
            "first_frame": t["frame"],
        }
    )
    in_window_collisions = int(
        (run.collided & (run.y < window_m)).sum()
    )  # at the step's start: the collisions a camera would have filmed (roughly)
    return WindowedRun(frames, truth_df, float(window_m), float(L), int(next_id - 1),
                       in_window_collisions, span, first_frame)  # fmt: skip


def _chunk(
    run: Run,
    sim: BatchedSim,
    k0: int,
    k1: int,
    window_m: float,
    step_frames: int,
    first_frame: int,
    span: int,
    carry_in: npt.NDArray[np.bool_],
    carry_id: IntArray,
    next_id: int,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], npt.NDArray[np.bool_], IntArray, int]:
    """Rows of steps ``k0..k1-1`` (step T: the closing frame) inside the window."""
    _, B, N = run.y.shape
    m = chunk_motion(run, sim, k0, k1, step_frames)
    ks, last, j, shape = m.ks, m.last, m.j, m.shape
    y, v, lane, x, a_inst = m.y_m, m.v_mps, m.lane, m.x_m, m.a_mps2
    frame = np.broadcast_to(
        (first_frame + step_frames * ks[:, None] + j[None, :])[:, :, None, None]
        + span * np.arange(B)[None, None, :, None],
        shape,
    )
    exists = np.ones(shape, dtype=bool)
    exists[last, 1:] = False  # the closing frame only
    inside = exists & (y < window_m)
    # a collider is re-placed at the next decision frame: a new passage from there
    jump = np.zeros(shape, dtype=bool)
    prev_collided = run.collided[np.maximum(ks - 1, 0)] & (ks > 0)[:, None, None]
    jump[:, 0] = prev_collided
    K, J = shape[:2]
    flat_in = inside.reshape(K * J, B, N)
    prev_in = np.concatenate([carry_in[None], flat_in[:-1]])
    # frames that do not exist (after the closing frame) are never inside, so they end nothing
    start = flat_in & (~prev_in | jump.reshape(K * J, B, N))
    n_new = int(start.sum())
    start_id = np.full(start.shape, -1, dtype=np.int64)
    start_id[start] = next_id + np.arange(n_new)  # frame-major, then ring, then vehicle
    cur = np.maximum.accumulate(np.where(start, start_id, -1), axis=0)
    cur = np.where(cur >= 0, cur, carry_id[None])
    keep = flat_in.ravel()
    env = np.broadcast_to(np.arange(B)[None, :, None], flat_in.shape)
    veh = np.broadcast_to(np.arange(N)[None, None, :], flat_in.shape)
    part = {
        "env": env.ravel()[keep],
        "vehicle_id": cur.ravel()[keep],
        "frame": frame.reshape(K * J, B, N).ravel()[keep],
        "lane": lane.reshape(K * J, B, N).ravel()[keep],
        "y_m": y.reshape(K * J, B, N).ravel()[keep],
        "x_m": x.reshape(K * J, B, N).ravel()[keep],
        "v_mps": v.reshape(K * J, B, N).ravel()[keep],
        "a_mps2": a_inst.reshape(K * J, B, N).ravel()[keep],
    }
    s = start.ravel()
    truth = {
        "vehicle_id": start_id.ravel()[s],
        "env": env.ravel()[s],
        "vehicle": veh.ravel()[s],
        "frame": frame.reshape(K * J, B, N).ravel()[s],
    }
    # carry: the state at the chunk's last existing frame of each slot
    last_frame = K * J - 1 if not last[-1] else (K - 1) * J
    return part, truth, flat_in[last_frame].copy(), cur[last_frame].copy(), next_id + n_new


_FHWA_DECIMALS: tuple[int | None, ...] = (
    None, None, None, None, 3, 3, 3, 3, 3, 3, None, 3, 3, None, None, None, 3, 2,
)  # fmt: skip
"""Decimals of the 18 FHWA columns (NGSIM's own precision, 0.001 ft): noised data need
no more, and a 10-minute, 4-ring file stays under 100 MB gzipped."""


def write_fhwa(
    frames: pd.DataFrame,
    path: str | Path,
    *,
    base_time_ms: int,
    chunk_rows: int = 500_000,
) -> int:
    """Write a frame table (SI, sorted) as an FHWA NGSIM file, gzip if ``path`` ends in .gz.

    ``Global_Time`` is ``base_time_ms`` + 100 ms per frame; Preceding, Following,
    Space_Headway and Time_Headway come from the same-lane neighbours among the
    recorded rows, as NGSIM's do. Written atomically. Returns the number of rows.
    """
    import gzip

    import pyarrow as pa
    import pyarrow.csv as pacsv

    from trafficval.artifacts import atomic_path
    from trafficval.config import FEET_TO_M
    from trafficval.scene import find_neighbours
    from trafficval.sim.export import WIDTH_M, front_columns

    n = len(frames)
    per = frames["period"].cat.codes.to_numpy().astype(np.int64)
    vid = frames["vehicle_id"].to_numpy(np.int64)
    frame = frames["frame"].to_numpy(np.int64)
    y = frames["y_m"].to_numpy(np.float64)
    v = frames["v_mps"].to_numpy(np.float64)
    lane = frames["lane"].to_numpy(np.int64)
    nb = find_neighbours(per * (int(frame.max()) + 1) + frame, lane, y, v)
    prec, foll, gap, thw = front_columns(nb, vid, v)
    new = np.ones(n, dtype=bool)
    new[1:] = (vid[1:] != vid[:-1]) | (per[1:] != per[:-1])
    track = np.cumsum(new) - 1
    total = np.bincount(track)[track]
    x = frames["x_m"].to_numpy(np.float64)
    cols = [
        vid, frame, total, base_time_ms + 100 * frame,
        x / FEET_TO_M, y / FEET_TO_M, x / FEET_TO_M, y / FEET_TO_M,
        frames["length_m"].to_numpy(np.float64) / FEET_TO_M, np.full(n, WIDTH_M / FEET_TO_M),
        frames["class"].to_numpy(np.int64), v / FEET_TO_M,
        frames["a_mps2"].to_numpy(np.float64) / FEET_TO_M, lane, prec, foll,
        gap / FEET_TO_M, thw,
    ]  # fmt: skip
    options = pacsv.WriteOptions(include_header=False, delimiter=" ", quoting_style="none")
    out = Path(path)
    with atomic_path(out) as tmp:
        raw = open(tmp, "wb")
        # no name, no time in the gzip header: the same run gives the same bytes
        fh = (
            gzip.GzipFile(filename="", fileobj=raw, mode="wb", compresslevel=1, mtime=0)
            if out.suffix == ".gz"
            else raw
        )
        try:
            for a in range(0, n, chunk_rows):
                b = min(a + chunk_rows, n)
                arrays = []
                for c, dec in zip(cols, _FHWA_DECIMALS, strict=True):
                    part = np.asarray(c[a:b])
                    arrays.append(
                        pa.array(
                            part.astype(np.int64)
                            if dec is None
                            else np.round(part.astype(np.float64), dec)
                        )
                    )
                table = pa.Table.from_arrays(arrays, names=[f"c{k}" for k in range(18)])
                pacsv.write_csv(table, fh, write_options=options)
        finally:
            if fh is not raw:
                fh.close()
            raw.close()
    return n
