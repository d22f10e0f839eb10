"""The compiled step: the parts of :mod:`trafficval.sim` composed, parallel over the rings.

A ring step of 12 x 125 vehicles is small work; written as numpy calls it was ~300
calls of microseconds of overhead each, so a numpy step is bound by call overhead.
Here a step is one compiled call, parallel over the environments (they are
independent), each environment done by the one-ring functions of the modules that
define each part, beside their readable definitions:

1. actions: :func:`impose` (the caller's), :func:`trafficval.sim.drivers.choose_env`;
2. motion: :func:`trafficval.sim.motion.motion_env`, then what keeps vehicles apart
   (:func:`trafficval.sim.safety.safety_env`, with ``sim.safe_following``);
3. collisions: :func:`trafficval.sim.motion.collide_env`, the mean end speed, and the
   re-placement of colliders :func:`trafficval.sim.motion.replace_env`;
4. the scene of the new state: :func:`trafficval.sim.scene.scene_env`;
5. the reward: :func:`trafficval.sim.reward.reward_env`.

Random numbers are drawn inside, in a fixed order, from each environment's own child
generators (:mod:`trafficval.sim.streams`), so the draws are spread over the threads
with their rings.
"""

from __future__ import annotations

from typing import Any

import numba as nb
import numpy as np
from numba import typed

from trafficval.compiled import PARALLEL_LOCK
from trafficval.sim.drivers import DriverTables, choose_env
from trafficval.sim.layout import (
    SimArrays,
    StepBlocks,
    StepBuffers,
    StepParams,
    VehicleState,
    flat_views,
)
from trafficval.sim.motion import collide_env, motion_env, replace_env
from trafficval.sim.reward import reward_env
from trafficval.sim.safety import safety_env
from trafficval.sim.scene import Observation, scene_env
from trafficval.spaces import Action, Quantiser

__all__ = ["PARALLEL_LOCK", "impose", "step", "step_ring"]

_RIGHT = int(Action.MOVE_RIGHT)
_N_OUT = len(StepBuffers._fields)  # the StepBuffers part of flat_views


@nb.njit(cache=True, nogil=True)
def impose(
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


@nb.njit(cache=True, nogil=True, parallel=True)
def step(
    given: np.ndarray,
    ext: np.ndarray,
    sim: SimArrays | tuple[Any, ...],
    streams: typed.List,
    start: VehicleState | tuple[Any, ...],
    p: StepParams | tuple[Any, ...],
    qt: Quantiser | tuple[Any, ...],
    blocks: StepBlocks | tuple[Any, ...],
) -> int:
    """One decision step of every ring, parallel over the rings (outputs in place).

    ``given`` (B, N): imposed actions, -1 where the driver acts; ``ext`` (B, k) the
    actions of the external vehicles at columns ``sim.ext_cols``. ``blocks`` receive what
    the step computes and the scene of the state it leads to (named by
    :func:`~trafficval.sim.layout.step_views`),
    ``sim.order`` the rows by (lane, position). Returns :func:`impose`'s code: 0,
    or the reason nothing was done (and nothing drawn).

    The bundles may come as their named tuples or as plain tuples of the same fields:
    numba recognises a plain tuple's type at a call on its fast path and a named tuple's
    some microseconds slower each, which at a ring of 125 vehicles (~0.1 ms a step) is a
    tenth of the step; :class:`~trafficval.sim.core.BatchedSim` therefore passes plain
    tuples and the names are restored inside (``SimArrays(*sim)``, in the functions the
    parallel loop calls). The draws: per step and ring, N normals from
    ``streams[b]`` and, from ``streams[B + b]``, N uniforms per policy driver, N
    for the motion and one per collider.
    """
    views = flat_views(StepBlocks(*blocks))
    status = _impose_step(given, ext, sim, views)
    if status:
        return status
    B = start[0].shape[0]
    for b in nb.prange(B):
        # the whole body in a function: numba's parallel loops lose stores made through
        # a named tuple's field inside the loop body (and cannot capture named tuples
        # made in the function), not those made in a called function
        gn, gu = streams[np.int64(b)], streams[np.int64(B + b)]
        step_ring(b, sim, gn, gu, start, p, qt, views)
    return 0


@nb.njit(cache=True, nogil=True)
def _impose_step(given: np.ndarray, ext: np.ndarray, sim: Any, views: Any) -> int:
    """:func:`impose` on the step's bundles (names restored: see :func:`step`)."""
    s = SimArrays(*sim)
    return impose(given, ext, s.ext_cols, s.external, StepBuffers(*views[:_N_OUT]).actions)


@nb.njit(cache=True, nogil=True)
def step_ring(
    b: int,
    sim: Any,
    gn: np.random.Generator,
    gu: np.random.Generator,
    start: Any,
    p: Any,
    qt: Any,
    views: Any,
) -> None:
    """Ring ``b`` of :func:`step`, the actions imposed: choose, move, collide, re-place,
    observe, reward."""
    sim, start, p, qt = SimArrays(*sim), VehicleState(*start), StepParams(*p), Quantiser(*qt)
    out, scene = StepBuffers(*views[:_N_OUT]), Observation(*views[_N_OUT:])
    N = start.y_m.shape[1]
    n_lanes = qt.n_lanes
    ring_m, length_m = p.ring_m, p.length_m
    two_len_m = 2.0 * length_m
    drivers = DriverTables(sim.kinds, sim.slots, sim.tables, sim.cdfs)
    choose_env(b, sim.assignment, drivers, start.states, gu, out.actions)
    motion_env(b, gn, gu, start, p, qt, out)
    rows1 = np.empty(N, np.int64)
    starts1 = np.empty(n_lanes + 3, np.int64)
    if p.safe_following:
        safety_env(b, start, p, qt, out, rows1, starts1, sim.order[b])
    n_col = collide_env(
        b, out.y_end_m, out.disp_m, out.lane_end, n_lanes, ring_m, length_m, out.collided,
        sim.order[b], rows1, starts1,
    )  # fmt: skip
    total = 0.0
    for i in range(N):
        total += out.v_end_mps[b, i]
        out.y_m[b, i] = out.y_end_m[b, i]
        out.v_mps[b, i] = out.v_end_mps[b, i]
        out.lane[b, i] = out.lane_end[b, i]
    vb = total / N
    out.vbar_mps[b] = vb
    if n_col:
        replace_env(
            b, n_col, out.collided, out.y_m, out.v_mps, out.lane, vb, gu, n_lanes, ring_m,
            two_len_m, rows1, starts1,
        )  # fmt: skip
    scene_env(b, out.y_m, out.v_mps, out.lane, p, qt, scene, rows1, sim.order)
    reward_env(b, vb, p, scene, out)
