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
  (the assignment, the external vehicles, the drivers as tables, the random streams)
  and the lane order the kernels keep (:meth:`BatchedSim.kernel_state
  <trafficval.sim.core.BatchedSim.kernel_state>`);
* :class:`VehicleState`: positions, speeds, lanes and states at the start of a step;
* :class:`StepBuffers`: everything a step computes per vehicle, (B, N) arrays, and
  the scene of the state it leads to as an :class:`~trafficval.sim.scene.Observation`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from trafficval.config import RewardConfig, SimConfig, SpacesConfig
from trafficval.scene import POSITION_RESOLUTION_M
from trafficval.sim.reward import EFFORT
from trafficval.sim.scene import Observation, empty_observation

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
    effort: FloatArray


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
        w_effort=float(reward.w_effort), effort=EFFORT,
    )  # fmt: skip


class SimArrays(NamedTuple):
    """A simulator's fixed arrays for the compiled step, and the lane order it keeps.

    ``assignment`` (B, N) driver index or EXTERNAL; ``external`` (B, N) the vehicles
    the caller acts for, ``ext_cols`` (B, k) their columns (k the same in every ring,
    else (B, 0)); ``no_actions`` (B, N) of -1 (nothing imposed); the drivers as
    :class:`~trafficval.sim.drivers.DriverTables` fields; ``normals`` / ``uniforms`` the
    rings' streams as typed lists; ``order`` (B, N) every ring's rows by (lane,
    position) after the last step, the next sorts' hint (speed only).
    """

    assignment: IntArray
    external: BoolArray
    ext_cols: IntArray
    no_actions: IntArray
    kinds: IntArray
    slots: IntArray
    tables: IntArray
    cdfs: FloatArray
    normals: Any
    uniforms: Any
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


def empty_buffers(n_envs: int, n_vehicles: int) -> tuple[StepBuffers, Observation]:
    """Uninitialised :class:`StepBuffers` and the scene's :class:`Observation` arrays."""
    shape = (n_envs, n_vehicles)

    def f() -> FloatArray:
        return np.empty(shape)

    def i() -> IntArray:
        return np.empty(shape, np.int64)

    def b() -> BoolArray:
        return np.empty(shape, np.bool_)

    buffers = StepBuffers(
        actions=i(), accel_mps2=f(), disp_m=f(), v_end_mps=f(), y_end_m=f(), lane_end=i(),
        observed_actions=i(), blocked=b(), clamped=b(), collided=b(),
        vbar_mps=np.empty(n_envs), y_m=f(), v_mps=f(), lane=i(), collision=f(), speed=f(),
        distance=f(), effort=f(), total=f(),
    )  # fmt: skip
    return buffers, empty_observation(n_envs, n_vehicles)
