"""A simulated run as an FHWA NGSIM trajectory file (18 columns, no header, feet).

Simulated traffic must look to the ingest exactly like real traffic, so that the
same ``ingest -> steps -> validate`` path runs on both and a synthetic run with
known drivers can test the whole pipeline. The export writes what the ingest
reads (``trafficval.ingest.read_source`` + ``trafficval.steps.decision_steps``)
and the round trip recovers the simulator's own states and (observed) actions.

Frames
    10 Hz, on the kinematics of the core within each 1 s step
    (:func:`trafficval.sim.motion.advance`, the definition the core steps with,
    speed clamp included). Step k covers frames ``first_frame + 10 k + j``,
    ``j = 0..9``; its end frame is the start frame of step k+1; a last frame
    closes the last step. ``first_frame`` is a multiple of 10, so the decision
    frames fall on the ingest's global grid.
Lane changes
    ``Lane_ID`` switches at ``j = 5`` (half-way, strictly inside the step) and
    ``Local_X`` moves linearly from the old lane centre to the new one, crossing
    the lane line exactly then. The ingest sees the old lane at the start frame
    and the new one at the end frame: a lane change, as simulated.
The ring
    NGSIM roads are open, the simulator's ring is not. Each environment is cut at
    y = 0 and written with ``Local_Y = offset_b + M + (y mod L)``, M = sight range
    + one vehicle length. With ``seam="ghosts"`` (default) every vehicle within M
    of the seam also gets, at decision frames only, a ghost row one lap ahead or
    behind (``Local_Y +- L``) with a Vehicle_ID of its own (from
    :data:`GHOST_ID_BASE` up, one per row): the ingest then finds the same
    neighbours across the seam as the ring does, and a ghost, a one-frame track,
    never forms a decision step of its own (nor counts as excluded). With
    ``seam="cut"`` no ghosts are written and neighbours across the seam are lost:
    a boundary effect on the states of vehicles within the sight range of it.
    Environments are laid end to end, ``offset_b = b * (L + 2 M + 100 m)``, so no
    two ever see each other.
Collisions
    A collider is re-placed elsewhere by the core. By default
    (``collider_ids="keep"``) it keeps its Vehicle_ID, so a synthetic driver stays
    one driver with one track, and the last frame of its collision step is left
    out: the ingest then sees a step with a missing frame (counted as
    ``missing_frames``), never a step across the jump. With ``"new"`` its track
    ends with the last frame before the step's end (the ingest counts a
    ``partial_last``) and the re-placed vehicle continues under a new Vehicle_ID
    from the next decision frame.
Columns
    ``Global_X/Y`` repeat ``Local_X/Y`` (no geo-reference); ``v_Class`` 2;
    ``v_Length`` = the simulator's length, ``v_Width`` 1.8 m; ``v_Acc`` is the
    instantaneous acceleration (0 once a speed bound is reached); Preceding,
    Following, Space_Headway (front-bumper gap) and Time_Headway (gap / own
    speed) come from the same-lane neighbours on the ring at every frame
    (0, 0, 0, 9999.99 if none, as in NGSIM); ghosts carry none.

Files are written atomically (temp file + rename): the trajectories, a
``<stem>.meta.json`` sidecar (config, seed, counts, provenance) and, when the
drivers are mixed, ``<stem>.truth.csv`` (vehicle id -> driver level).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pacsv

from trafficval.artifacts import atomic_path, provenance, write_text_atomic
from trafficval.config import FEET_TO_M, FRAME_S
from trafficval.scene import find_neighbours
from trafficval.sim.core import BatchedSim
from trafficval.sim.motion import advance
from trafficval.spaces import Slot

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

GHOST_ID_BASE = 900_000_000
SEAMS = ("ghosts", "cut")
COLLIDER_IDS = ("keep", "new")
ENV_SEPARATION_M = 100.0
WIDTH_M = 1.8
BASE_TIME_MS = 1_600_000_000_000  # Global_Time of frame 0 (arbitrary, 2020-09-13 UTC)
NO_HEADWAY_S = 9999.99
# Positions and speeds carry 1e-9 ft (3e-10 m): the ingest then sees the simulator's
# gaps and speed differences to ~1e-10, so a class flips at a threshold only for a
# value within that of it (6 decimals, 3e-7 m, did flip 2 of 146,000 states).
# decimals of the 18 FHWA columns as written (None: an integer column); the writer
# prints each rounded value in its shortest round-trip form (Arrow's CSV writer)
_DECIMALS: tuple[int | None, ...] = (
    None, None, None, None, 9, 9, 9, 9, 4, 4, None, 9, 9, None, None, None, 9, 4,
)  # fmt: skip
_WRITE_OPTIONS = pacsv.WriteOptions(include_header=False, delimiter=" ", quoting_style="none")


def _write_rows(fh: Any, rows: FloatArray) -> None:
    """Rows (n x 18 floats) as FHWA whitespace lines, in one vectorised Arrow call."""
    cols = []
    for k, dec in enumerate(_DECIMALS):
        c = rows[:, k]
        cols.append(pa.array(c.astype(np.int64) if dec is None else np.round(c, dec)))
    table = pa.Table.from_arrays(cols, names=[f"c{k}" for k in range(len(cols))])
    pacsv.write_csv(table, fh, write_options=_WRITE_OPTIONS)


@dataclass
class Run:
    """What a run did, step by step: arrays of shape (T, B, N) (the compact record)."""

    y: FloatArray
    v: FloatArray
    lane: IntArray
    accel: FloatArray
    lane_end: IntArray
    states: IntArray
    actions: IntArray
    observed: IntArray
    collided: npt.NDArray[np.bool_]
    clamped: npt.NDArray[np.bool_]
    blocked: npt.NDArray[np.bool_]
    final_y: FloatArray
    final_v: FloatArray
    final_lane: IntArray
    levels: IntArray  # (B, N) driver level of each vehicle slot

    @property
    def n_steps(self) -> int:
        return int(self.y.shape[0])


def simulate(sim: BatchedSim, n_steps: int, *, on_step: Callable[[int], None] | None = None) -> Run:
    """Step ``sim`` (drivers only, no external vehicles) ``n_steps`` times and record it."""
    if sim.external.any():
        raise ValueError("an exported run cannot have external (learner) vehicles")
    shape = (n_steps, sim.n_envs, sim.n_vehicles)
    rec: dict[str, np.ndarray] = {
        k: np.empty(shape, dtype=t)
        for k, t in (
            ("y", np.float64),
            ("v", np.float64),
            ("lane", np.int64),
            ("accel", np.float64),
            ("lane_end", np.int64),
            ("states", np.int64),
            ("actions", np.int64),
            ("observed", np.int64),
            ("collided", bool),
            ("clamped", bool),
            ("blocked", bool),
        )
    }
    for k in range(n_steps):
        r = sim.step()
        rec["y"][k], rec["v"][k], rec["lane"][k] = r.y_m, r.v_mps, r.lane
        rec["accel"][k], rec["lane_end"][k], rec["states"][k] = r.accel_mps2, r.lane_end, r.states
        rec["actions"][k], rec["observed"][k] = r.actions, r.observed_actions
        rec["collided"][k], rec["clamped"][k], rec["blocked"][k] = r.collided, r.clamped, r.blocked
        if on_step is not None:
            on_step(k)
    return Run(
        **rec,
        final_y=sim.y.copy(),
        final_v=sim.v.copy(),
        final_lane=sim.lane.copy(),
        levels=sim.levels.copy(),
    )  # type: ignore[arg-type]


def vehicle_ids(run: Run, collider_ids: str = "keep") -> IntArray:
    """Vehicle_ID of every slot at every step, shape (T + 1, B, N).

    Slots are ``1 + b N + i``. With ``collider_ids="keep"`` (the default) a collider
    keeps its id across its re-placement, so a synthetic driver stays one driver;
    with ``"new"`` its slot gets the next unused id from the step after its
    collision on (in step, env, vehicle order).
    """
    if collider_ids not in COLLIDER_IDS:
        raise ValueError(f"collider_ids must be one of {COLLIDER_IDS}, got {collider_ids!r}")
    T, B, N = run.y.shape
    ids = np.empty((T + 1, B, N), dtype=np.int64)
    ids[0] = 1 + np.arange(B * N).reshape(B, N)
    if collider_ids == "keep":
        ids[1:] = ids[0]
        return ids
    nxt = B * N + 1
    for k in range(T):  # steps, not vehicles
        ids[k + 1] = ids[k]
        c = run.collided[k]
        m = int(c.sum())
        ids[k + 1][c] = nxt + np.arange(m)
        nxt += m
    return ids


@dataclass
class ExportSummary:
    """Counts of an export (what the CLI prints and the sidecar records)."""

    path: str
    steps: int
    envs: int
    vehicles: int
    rows: int = 0
    ghost_rows: int = 0
    vehicle_ids: int = 0
    seam: str = "ghosts"
    first_frame: int = 10
    collisions: int = 0  # vehicle-steps with C = -1 (their steps end their track)
    clamped: int = 0
    blocked: int = 0
    chosen_not_observed: int = 0  # steps whose data-classified action differs from the chosen
    truth_path: str | None = None
    meta_path: str = ""
    levels: dict[str, int] = field(default_factory=dict)

    def rows_for_print(self) -> list[tuple[str, Any]]:
        return [
            ("trajectories", self.path),
            ("steps x envs x vehicles", f"{self.steps:,} x {self.envs} x {self.vehicles}"),
            ("rows", f"{self.rows:,} ({self.ghost_rows:,} ghost rows at the seam)"),
            ("vehicle ids", f"{self.vehicle_ids:,}"),
            ("collisions (vehicle-steps)", f"{self.collisions:,}"),
            ("speed bound reached", f"{self.clamped:,} vehicle-steps"),
            ("lane change off the road", f"{self.blocked:,}"),
            ("data action != chosen action", f"{self.chosen_not_observed:,}"),
            ("truth", self.truth_path or "-"),
            ("metadata", self.meta_path),
        ]


def sim_steps_table(run: Run, ids: IntArray, first_frame: int, step_frames: int) -> pd.DataFrame:
    """The run's decision steps as the simulator saw them (one row per vehicle per step)."""
    T, B, N = run.y.shape
    k = np.repeat(np.arange(T), B * N)
    return pd.DataFrame(
        {
            "vehicle_id": ids[:T].ravel(),
            "frame": first_frame + step_frames * k,
            "step": k,
            "env": np.tile(np.repeat(np.arange(B), N), T),
            "vehicle": np.tile(np.arange(N), T * B),
            "level": np.tile(run.levels.ravel(), T),
            "lane": run.lane.ravel(),
            "y_m": run.y.ravel(),
            "state": run.states.ravel(),
            "action": run.actions.ravel(),
            "observed_action": run.observed.ravel(),
            "collided": run.collided.ravel(),
            "clamped": run.clamped.ravel(),
            "blocked": run.blocked.ravel(),
        }
    )


def write_ngsim(
    run: Run,
    sim: BatchedSim,
    path: str | Path,
    *,
    seam: str = "ghosts",
    first_frame: int = 10,
    chunk_rows: int = 200_000,
    on_chunk: Callable[[int], None] | None = None,
    metadata: dict[str, Any] | None = None,
    truth_path: str | Path | None = None,
    collider_ids: str = "keep",
) -> ExportSummary:
    """Write ``run`` (recorded from ``sim``) as an NGSIM whitespace file; see the module doc."""
    cfg = sim.sim
    if seam not in SEAMS:
        raise ValueError(f"seam must be one of {SEAMS}, got {seam!r}")
    step_frames = round(cfg.step_s / FRAME_S)
    if abs(step_frames * FRAME_S - cfg.step_s) > 1e-9:
        raise ValueError(f"sim.step_s = {cfg.step_s} is not a whole number of 0.1 s frames")
    if first_frame % step_frames:
        raise ValueError(f"first_frame must be a multiple of {step_frames}, got {first_frame}")
    T, B, N = run.y.shape
    L = cfg.road_length_m
    margin = sim.spaces.sight_m + cfg.vehicle_length_m
    spacing = L + 2 * margin + ENV_SEPARATION_M
    offset = (np.arange(B, dtype=np.float64) * spacing + margin)[:, None]  # (B, 1)
    ids = vehicle_ids(run, collider_ids)
    total = np.bincount(ids[:T].ravel(), minlength=int(ids.max()) + 1) * step_frames
    total += np.bincount(ids[T].ravel(), minlength=total.size)
    if collider_ids == "keep":  # the dropped last frame of each collision step
        total -= np.bincount(ids[:T][run.collided], minlength=total.size)
    out = Path(path)
    summary = ExportSummary(
        path=str(out), steps=T, envs=B, vehicles=N, seam=seam, first_frame=first_frame
    )
    ghost_next = GHOST_ID_BASE
    chunk_steps = max(1, chunk_rows // (step_frames * B * N))  # bounded memory
    with atomic_path(out) as tmp, open(tmp, "wb") as fh:
        for k0 in range(0, T + 1, chunk_steps):
            k1 = min(k0 + chunk_steps, T + 1)
            rows, ghost_next = _chunk_rows(
                run,
                sim,
                ids,
                total,
                k0,
                k1,
                offset,
                margin,
                step_frames,
                first_frame,
                seam,
                ghost_next,
                drop_collision_frame=collider_ids == "keep",
            )
            if rows.size:
                _write_rows(fh, rows)
            summary.rows += rows.shape[0]
            if on_chunk is not None:
                on_chunk(k1 - k0)
    summary.ghost_rows = ghost_next - GHOST_ID_BASE
    summary.vehicle_ids = int(ids.max())
    summary.collisions = int(run.collided.sum())
    summary.clamped = int(run.clamped.sum())
    summary.blocked = int(run.blocked.sum())
    summary.chosen_not_observed = int((run.actions != run.observed).sum())
    levels, counts = np.unique(run.levels, return_counts=True)
    summary.levels = {str(int(lv)): int(c) for lv, c in zip(levels, counts, strict=True)}
    stem = out.with_suffix("") if out.suffix else out
    if truth_path is None and levels.size > 1:
        truth_path = stem.with_name(stem.name + ".truth.csv")
    if truth_path is not None:
        _write_truth(run, sim, ids, Path(truth_path))
        summary.truth_path = str(truth_path)
    meta_path = stem.with_name(stem.name + ".meta.json")
    summary.meta_path = str(meta_path)
    meta = provenance(
        kind="sim-ngsim-export",
        seed=_jsonable(sim.seed),
        ghost_id_base=GHOST_ID_BASE,
        env_offsets_m=[float(o) for o in offset[:, 0] - margin],
        seam_margin_m=margin,
        sim=asdict(cfg),
        spaces=asdict(sim.spaces),
        reward=asdict(sim.reward_config),
        drivers=[getattr(d, "name", repr(d)) for d in sim.drivers],
        summary=asdict(summary),
        **(metadata or {}),
    )
    write_text_atomic(meta_path, json.dumps(meta, indent=2, sort_keys=True, default=str))
    return summary


def _jsonable(seed: Any) -> Any:
    return [int(s) for s in seed] if isinstance(seed, (list, tuple)) else int(seed)


def _write_truth(run: Run, sim: BatchedSim, ids: IntArray, path: Path) -> None:
    T, B, N = run.y.shape
    slot_env = np.broadcast_to(np.arange(B)[:, None], (B, N))
    slot_veh = np.broadcast_to(np.arange(N)[None, :], (B, N))
    uid, first = np.unique(ids.reshape(T + 1, -1), return_index=True)
    col = first % (B * N)
    names = np.array([getattr(d, "name", repr(d)) for d in sim.drivers] + ["external"])
    table = pd.DataFrame(
        {
            "vehicle_id": uid,
            "level": run.levels.ravel()[col],
            "driver": names[sim.assignment.ravel()[col]],
            "env": slot_env.ravel()[col],
            "vehicle": slot_veh.ravel()[col],
        }
    )
    write_text_atomic(path, table.to_csv(index=False))


@dataclass(frozen=True)
class ChunkMotion:
    """The 10 Hz motion of decision steps ``k0..k1-1`` (step T: the closing frame only).

    Arrays of shape (K, J, B, N): step, frame in the step, ring, vehicle, on the
    core's own kinematics (:func:`~trafficval.sim.motion.advance`); ``y_m`` is the
    position on the ring, ``a_mps2`` the instantaneous acceleration (0 at a bound).
    """

    ks: IntArray  # the chunk's steps
    last: npt.NDArray[np.bool_]  # per step: the closing frame (ks == T)
    kk: IntArray  # ks clipped to T - 1 (a placeholder step for the closing frame)
    j: IntArray  # frames within a step
    y_m: FloatArray
    v_mps: FloatArray
    lane: IntArray
    x_m: FloatArray
    a_mps2: FloatArray

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(self.y_m.shape)


def chunk_motion(run: Run, sim: BatchedSim, k0: int, k1: int, step_frames: int) -> ChunkMotion:
    """Every frame of steps ``k0..k1-1`` of ``run``: lane changes switch ``Lane_ID`` half-way
    and move ``Local_X`` linearly across the step (the module docstring)."""
    cfg = sim.sim
    T = run.y.shape[0]
    L, dt, w = cfg.road_length_m, cfg.step_s, cfg.lane_width_m
    ks = np.arange(k0, k1)
    last = ks == T
    kk = np.minimum(ks, T - 1)  # placeholder kinematics for the closing frame
    j = np.arange(step_frames)
    # per (step, frame-in-step, env, vehicle)
    y0 = np.where(last[:, None, None], run.final_y[None], run.y[kk])[:, None]
    v0 = np.where(last[:, None, None], run.final_v[None], run.v[kk])[:, None]
    l0 = np.where(last[:, None, None], run.final_lane[None], run.lane[kk])[:, None]
    a = np.where(last[:, None, None], 0.0, run.accel[kk])[:, None]
    l1 = np.where(last[:, None, None], l0[:, 0], run.lane_end[kk])[:, None]
    tau = (j * FRAME_S)[None, :, None, None]
    disp, v = advance(v0, a, tau, cfg.v_min_mps, cfg.v_max_mps)
    shape = disp.shape  # (K, J, B, N)
    y = np.mod(y0 + disp, L)
    lane = np.where(j[None, :, None, None] < step_frames // 2, l0, l1)
    frac = tau / dt
    x = np.broadcast_to((l0 - 0.5 + (l1 - l0) * frac) * w, shape)
    a_inst = np.where((v0 + a * tau > cfg.v_max_mps) | (v0 + a * tau < cfg.v_min_mps), 0.0, a)
    return ChunkMotion(ks, last, kk, j, y, v, lane, x, np.broadcast_to(a_inst, shape))


def front_columns(
    nb: Any, vid: IntArray, v_mps: FloatArray
) -> tuple[IntArray, IntArray, FloatArray, FloatArray]:
    """NGSIM's Preceding, Following, Space_Headway (m) and Time_Headway (s) of every row,
    from its same-lane neighbours (:func:`~trafficval.scene.find_neighbours`): 0, 0, 0
    and 9999.99 without a vehicle ahead, as in NGSIM."""
    fidx = nb.index[:, Slot.FRONT]
    has = fidx >= 0
    prec = np.where(has, vid[np.maximum(fidx, 0)], 0)
    foll = np.zeros(vid.size, dtype=np.int64)
    foll[fidx[has]] = vid[has]
    gap = np.where(has, nb.gap_m[:, Slot.FRONT], 0.0)
    thw = np.where(has, gap / np.maximum(v_mps, 1e-9), NO_HEADWAY_S)
    return prec, foll, gap, thw


def _chunk_rows(
    run: Run,
    sim: BatchedSim,
    ids: IntArray,
    total: IntArray,
    k0: int,
    k1: int,
    offset: FloatArray,
    margin: float,
    step_frames: int,
    first_frame: int,
    seam: str,
    ghost_next: int,
    *,
    drop_collision_frame: bool = False,
) -> tuple[FloatArray, int]:
    """All rows of steps ``k0..k1-1`` (step T meaning the closing frame), frame-major."""
    cfg = sim.sim
    B = run.y.shape[1]
    L = cfg.road_length_m
    m = chunk_motion(run, sim, k0, k1, step_frames)
    ks, last, kk, j, shape = m.ks, m.last, m.kk, m.j, m.shape
    y, v, lane, x, a_inst = m.y_m, m.v_mps, m.lane, m.x_m, m.a_mps2
    vid = np.broadcast_to(ids[ks][:, None], shape)
    frame = np.broadcast_to(
        (first_frame + step_frames * ks[:, None] + j[None, :])[:, :, None, None], shape
    )
    keep = np.ones(shape, dtype=bool)
    keep[last, 1:] = False  # the closing frame only
    if drop_collision_frame:
        # a collider that keeps its id jumps to its new place at the next decision frame:
        # without its last frame the ingest sees a step with missing frames, not a jump
        keep[:, -1] &= ~(run.collided[kk] & ~last[:, None, None])
    # preceding/following on the ring at every frame
    K, J = shape[:2]
    grp = np.broadcast_to(
        (np.arange(K * J)[:, None] * B + np.arange(B)[None, :]).reshape(K, J, B, 1), shape
    ).ravel()
    nb = find_neighbours(grp, lane.ravel(), y.ravel(), v.ravel(), ring_length_m=L)
    vid_flat = vid.ravel()
    v_flat = v.ravel()
    prec, foll, gap, thw = front_columns(nb, vid_flat, v_flat)
    ly = (offset[None, None] + y).ravel()
    cols = [
        vid_flat,
        frame.ravel(),
        total[vid_flat],
        BASE_TIME_MS + 100 * frame.ravel(),
        x.ravel() / FEET_TO_M,
        ly / FEET_TO_M,
        x.ravel() / FEET_TO_M,
        ly / FEET_TO_M,
        np.full(vid_flat.size, cfg.vehicle_length_m / FEET_TO_M),
        np.full(vid_flat.size, WIDTH_M / FEET_TO_M),
        np.full(vid_flat.size, 2),
        v_flat / FEET_TO_M,
        a_inst.ravel() / FEET_TO_M,
        lane.ravel(),
        prec,
        foll,
        gap / FEET_TO_M,
        thw,
    ]
    rows = np.column_stack([np.asarray(c, dtype=np.float64) for c in cols])
    rows = rows[keep.ravel()]
    if seam == "ghosts":
        dec = np.zeros(shape, dtype=bool)
        dec[:, 0] = True
        ghosts = []
        yd = y.ravel()
        for near, shift in ((yd < margin, L), (yd >= L - margin, -L)):
            sel = np.flatnonzero(dec.ravel() & near)
            g = np.column_stack([np.asarray(c, dtype=np.float64)[sel] for c in cols])
            gy = (ly[sel] + shift) / FEET_TO_M
            g[:, 5] = g[:, 7] = gy
            g[:, 2] = 1
            g[:, 14:16] = 0
            g[:, 16] = 0.0
            g[:, 17] = NO_HEADWAY_S
            ghosts.append(g)
        g_all = np.concatenate(ghosts)
        g_all = g_all[np.lexsort((g_all[:, 0], g_all[:, 1]))]
        g_all[:, 0] = ghost_next + np.arange(g_all.shape[0])
        ghost_next += g_all.shape[0]
        rows = np.concatenate([rows, g_all])
    return rows, ghost_next


def export_run(
    sim: BatchedSim,
    n_steps: int,
    path: str | Path,
    *,
    seam: str = "ghosts",
    first_frame: int = 10,
    truth_path: str | Path | None = None,
    on_step: Callable[[int], None] | None = None,
    on_chunk: Callable[[int], None] | None = None,
    metadata: dict[str, Any] | None = None,
    keep_steps: bool = False,
    collider_ids: str = "keep",
) -> tuple[ExportSummary, pd.DataFrame | None]:
    """Simulate ``n_steps`` decision steps of ``sim`` and write them as NGSIM.

    Returns the summary and, with ``keep_steps``, the simulator's own decision-step
    table (:func:`sim_steps_table`), keyed like the ingest's by vehicle id and frame.
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    run = simulate(sim, n_steps, on_step=on_step)
    summary = write_ngsim(
        run,
        sim,
        path,
        seam=seam,
        first_frame=first_frame,
        on_chunk=on_chunk,
        metadata=metadata,
        truth_path=truth_path,
        collider_ids=collider_ids,
    )
    table = None
    if keep_steps:
        step_frames = round(sim.sim.step_s / FRAME_S)
        table = sim_steps_table(run, vehicle_ids(run, collider_ids), first_frame, step_frames)
    return summary, table
