"""The bundles the compiled step reads and writes, by name.

The compiled step (:func:`trafficval.sim.kernels.step`) and the training episode
(:func:`trafficval.rl.episode.run_episode`) take a handful of named tuples instead of
dozens of positional arrays. numba compiles a named tuple as a struct, so a field is
read as cheaply as an argument; its parallel loops accept flat named tuples only (of
arrays, numbers and typed lists, not of other tuples), hence several flat bundles:

* :class:`StepParams`: the numbers of the motion, the scene and the reward (settings,
  made once per simulator by :func:`step_parameters`), with the effort table;
* :class:`~trafficval.spaces.Quantiser`: the thresholds of the quantisers, shared
  with the NGSIM ingest;
* :class:`SimArrays`: what a :class:`~trafficval.sim.core.BatchedSim` run holds fixed
  (the assignment, the external vehicles, the drivers as tables) and the lane order
  the kernels keep (:meth:`BatchedSim.kernel_state
  <trafficval.sim.core.BatchedSim.kernel_state>`);
* :class:`VehicleState`: positions, speeds, lanes and states at the start of a step;
* :class:`StepBuffers`: everything a step computes per vehicle, (B, N) arrays, and
  the scene of the state it leads to as an :class:`~trafficval.sim.scene.Observation`:
  named views (:func:`step_views`) of the few arrays of :class:`StepBlocks`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numba as nb
import numpy as np
import numpy.typing as npt

from trafficval.config import RewardConfig, SimConfig, SpacesConfig
from trafficval.scene import POSITION_RESOLUTION_M
from trafficval.sim.reward import effort_table
from trafficval.sim.scene import Observation
from trafficval.spaces import N_SLOTS

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


class StepParams(NamedTuple):
    """The settings of one step as numbers (units in the names)."""

    ring_m: float
    dt_s: float
    v_min_mps: float
    v_max_mps: float
    length_m: float
    maintain_sd_mps2: float
    accel_low_mps2: float
    accel_high_mps2: float
    hard_base_mps2: float
    hard_sd_mps2: float
    resolution_m: float
    w_collision: float
    w_speed: float
    w_distance: float
    w_effort: float
    desired_speed_mps: float  # 0: the ring's mean speed is the reference of S
    effort: FloatArray
    safe_following: bool
    brake_mps2: float
    min_gap_m: float
    lane_change_brake_mps2: float


def step_parameters(sim: SimConfig, spaces: SpacesConfig, reward: RewardConfig) -> StepParams:
    """The :class:`StepParams` of a simulator's settings."""
    return StepParams(
        ring_m=float(sim.road_length_m), dt_s=float(sim.step_s), v_min_mps=float(sim.v_min_mps),
        v_max_mps=float(sim.v_max_mps), length_m=float(sim.vehicle_length_m),
        maintain_sd_mps2=float(spaces.maintain_sd_mps2),
        accel_low_mps2=float(spaces.accel_low_mps2),
        accel_high_mps2=float(spaces.accel_high_mps2),
        hard_base_mps2=float(spaces.hard_base_mps2), hard_sd_mps2=float(spaces.hard_sd_mps2),
        resolution_m=POSITION_RESOLUTION_M, w_collision=float(reward.w_collision),
        w_speed=float(reward.w_speed), w_distance=float(reward.w_distance),
        w_effort=float(reward.w_effort), desired_speed_mps=float(reward.desired_speed_mps),
        effort=effort_table(reward),
        safe_following=bool(sim.safe_following), brake_mps2=float(sim.brake_mps2),
        min_gap_m=float(sim.min_gap_m),
        lane_change_brake_mps2=float(sim.lane_change_brake_mps2),
    )  # fmt: skip


class SimArrays(NamedTuple):
    """A simulator's fixed arrays for the compiled step, and the lane order it keeps.

    ``assignment`` (B, N) driver index or EXTERNAL; ``external`` (B, N) the vehicles
    the caller acts for, ``ext_cols`` (B, k) their columns (k the same in every ring,
    else (B, 0)); ``no_actions`` (B, N) of -1 (nothing imposed); the drivers as
    :class:`~trafficval.sim.drivers.DriverTables` fields; ``order`` (B, N) every ring's
    rows by (lane, position) after the last step, the next sorts' hint (speed only).

    The rings' random streams are not in it but passed beside it (typed lists, see
    :attr:`BatchedGenerator.compiled <trafficval.sim.streams.BatchedGenerator>`): numba
    recognises a tuple of arrays at a call in microseconds, one holding a typed list only
    through its slow path (~0.3 ms a call, measured).
    """

    assignment: IntArray
    external: BoolArray
    ext_cols: IntArray
    no_actions: IntArray
    kinds: IntArray
    slots: IntArray
    tables: IntArray
    cdfs: FloatArray
    order: IntArray


class VehicleState(NamedTuple):
    """Front-bumper positions (m), speeds (m/s), lanes and state ids, (B, N) each."""

    y_m: FloatArray
    v_mps: FloatArray
    lane: IntArray
    states: IntArray


class StepBuffers(NamedTuple):
    """What one step computes, (B, N) arrays unless said (see :class:`StepResult
    <trafficval.sim.core.StepResult>` for their meaning)."""

    actions: IntArray
    accel_mps2: FloatArray
    disp_m: FloatArray
    v_end_mps: FloatArray
    y_end_m: FloatArray
    lane_end: IntArray
    observed_actions: IntArray
    blocked: BoolArray
    clamped: BoolArray
    collided: BoolArray
    vbar_mps: FloatArray  # (B,): mean end-of-motion speed per ring
    y_m: FloatArray  # after re-placement: the state the step leads to
    v_mps: FloatArray
    lane: IntArray
    collision: FloatArray  # the reward's terms and total
    speed: FloatArray
    distance: FloatArray
    effort: FloatArray
    total: FloatArray


class StepBlocks(NamedTuple):
    """The memory of one step's outputs: one block per kind, (k, B, N[, 5]).

    :func:`step_views` names the rows (:class:`StepBuffers`, :class:`Observation`). A step
    hands numba these seven arrays rather than the 26 named views: numba checks every
    array of every argument at each call, which for the views cost more than a ring step
    of 125 vehicles computes (measured: ~0.05 against ~0.04 ms).
    """

    floats: FloatArray  # (11, B, N)
    ints: IntArray  # (4, B, N)
    flags: BoolArray  # (3, B, N)
    vbar_mps: FloatArray  # (B,)
    per_vehicle: IntArray  # (2, B, N): states, lane positions
    slot_ints: IntArray  # (3, B, N, 5): distance, motion, neighbour
    slot_floats: FloatArray  # (2, B, N, 5): gap, closing speed


def empty_blocks(n_envs: int, n_vehicles: int) -> StepBlocks:
    """Uninitialised :class:`StepBlocks` of B rings x N vehicles."""
    per, slots = (n_envs, n_vehicles), (n_envs, n_vehicles, N_SLOTS)
    return StepBlocks(
        floats=np.empty((11, *per)), ints=np.empty((4, *per), np.int64),
        flags=np.empty((3, *per), np.bool_), vbar_mps=np.empty(n_envs),
        per_vehicle=np.empty((2, *per), np.int64), slot_ints=np.empty((3, *slots), np.int64),
        slot_floats=np.empty((2, *slots)),
    )  # fmt: skip


_N_OUT = len(StepBuffers._fields)


@nb.njit(cache=True, nogil=True)
def flat_views(blocks: StepBlocks) -> tuple[Any, ...]:
    """The rows of :class:`StepBlocks` in the field order of :class:`StepBuffers`, then of
    :class:`Observation`: the one place that says which row is which.

    A plain tuple, because numba's parallel loops capture a plain tuple made in the
    function, not a named one; :func:`step_views` names them.
    """
    f, i, b = blocks.floats, blocks.ints, blocks.flags
    pv, si, sf = blocks.per_vehicle, blocks.slot_ints, blocks.slot_floats
    return (
        i[0], f[0], f[1], f[2], f[3], i[1], i[2], b[0], b[1], b[2], blocks.vbar_mps, f[4],
        f[5], i[3], f[6], f[7], f[8], f[9], f[10],
        pv[0], si[0], si[1], pv[1], sf[0], sf[1], si[2],
    )  # fmt: skip


@nb.njit(cache=True, nogil=True)
def step_views(blocks: StepBlocks) -> tuple[StepBuffers, Observation]:
    """The named rows of :class:`StepBlocks` (:func:`flat_views`).

    Compiled for the kernels; from Python use :func:`views_of` (the same views as numpy
    rows, without boxing 26 arrays out of the compiled code).
    """
    v = flat_views(blocks)
    return StepBuffers(*v[:_N_OUT]), Observation(*v[_N_OUT:])


def views_of(blocks: StepBlocks) -> tuple[StepBuffers, Observation]:
    """:func:`step_views` in Python: numpy rows of ``blocks`` named by :func:`flat_views`."""
    views = flat_views.py_func(blocks)
    return StepBuffers(*views[:_N_OUT]), Observation(*views[_N_OUT:])


def empty_buffers(n_envs: int, n_vehicles: int) -> tuple[StepBuffers, Observation]:
    """Uninitialised :class:`StepBuffers` and :class:`Observation` (views of new blocks)."""
    return views_of(empty_blocks(n_envs, n_vehicles))
