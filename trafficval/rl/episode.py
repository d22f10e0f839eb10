"""One training episode: the per-step loop that defines it, and the same loop compiled.

:func:`per_step_episode` is the definition: per global step, through the public API,

1. the learners' states and :meth:`JaakkolaLearner.act
   <trafficval.rl.jaakkola.JaakkolaLearner.act>` (one uniform per learner from the
   learner's generator);
2. :meth:`BatchedSim.step <trafficval.sim.core.BatchedSim.step>` with the learners'
   actions as the external ones;
3. :meth:`JaakkolaLearner.observe <trafficval.rl.jaakkola.JaakkolaLearner.observe>`;
4. the diagnostics of :func:`trafficval.rl.levelk.train_level`: the visit log of
   :class:`~trafficval.rl.diagnostics.TopStateTracker`, the sums of the learners'
   reward terms, the learner-neighbour count of
   :class:`~trafficval.rl.diagnostics.NeighbourCounter` every ``neighbour_every``
   steps and, optionally, the visits of the other vehicles (the level-0 policy file).

A global step of the default training (12 rings x 125 vehicles, 96 learners) costs
about 0.6 ms in its two parallel kernels (the simulator step and the learner's
observe); driven from Python, the same step paid another ~0.3 ms (kernel dispatches,
result objects, the loop's own slicing). :func:`run_episode` runs the whole episode in
one compiled call instead (:func:`_episode`), calling the *same* kernels in the same
order with the same draws, with the simulator's and the learner's arrays handed over as
named bundles (:meth:`BatchedSim.kernel_state
<trafficval.sim.core.BatchedSim.kernel_state>`, :meth:`JaakkolaLearner.kernel_tables
<trafficval.rl.jaakkola.JaakkolaLearner.kernel_tables>`). A level trained this way is
bit for bit the level the per-step loop trains (``tests/test_episode.py`` runs both),
and the simulator, learner and tracker are left exactly as the per-step loop leaves
them.

Caching: numba's disk cache of :func:`_episode` is keyed by this file only, not by
the kernels it calls from :mod:`trafficval.sim` and :mod:`trafficval.rl`. After editing
those, touch this file (or remove its ``__pycache__``) so that it is compiled again;
``tests/test_episode.py`` fails if the cached episode and the per-step loop disagree.
"""

from __future__ import annotations

import time
from typing import Any, NamedTuple

import numba as nb
import numpy as np
from numpy.typing import NDArray

from trafficval.compiled import PARALLEL_LOCK
from trafficval.rl import kernels as rk
from trafficval.rl.diagnostics import (
    NeighbourCounter,
    TopStateTracker,
    add_learner_terms,
    log_visits,
)
from trafficval.rl.jaakkola import JaakkolaLearner
from trafficval.rl.kernels import LearnerTables
from trafficval.sim import kernels as sk
from trafficval.sim.core import BatchedSim, step_error
from trafficval.sim.layout import (
    SimArrays,
    StepBlocks,
    StepParams,
    VehicleState,
    empty_blocks,
    step_views,
    views_of,
)
from trafficval.spaces import Quantiser

__all__ = ["EpisodeCounts", "EpisodeLog", "per_step_episode", "run_episode"]


class EpisodeCounts:
    """What an episode adds up besides the tables: reward-term sums and neighbour counts."""

    def __init__(self) -> None:
        self.sums = np.zeros(5)  # total, collision, speed, distance, effort over learners
        self.neighbours = np.zeros(2, dtype=np.int64)  # learner-occupied, occupied slots


def per_step_episode(
    sim: BatchedSim,
    learner: JaakkolaLearner,
    rng: np.random.Generator,
    n_steps: int,
    *,
    tracker: TopStateTracker,
    neighbours: NeighbourCounter,
    neighbour_every: int,
    counts: EpisodeCounts,
    others: NDArray[np.int64] | None = None,
    clock: dict[str, float] | None = None,
) -> None:
    """``n_steps`` global steps of training, one Python iteration each: the definition.

    The learners are ``sim``'s first L columns (all external); see :func:`run_episode`
    for the arguments. ``clock``, if given, accumulates the seconds spent in ``"act"``,
    ``"step"``, ``"observe"`` and ``"diagnostics"`` (``benchmarks/train.py``).
    """
    cols = sim.external_columns
    if cols is None or cols.shape[1] == 0:
        raise ValueError("an episode needs the same number (>= 1) of learners in every ring")
    B, L = cols.shape
    times = np.zeros(4)
    for j in range(n_steps):
        t0 = time.perf_counter()
        s = np.take_along_axis(sim.observation.states, cols, axis=1).reshape(-1)
        a = learner.act(s, rng)
        t1 = time.perf_counter()
        res = sim.step(external=a.reshape(B, L))
        t2 = time.perf_counter()
        learner.observe(s, a, np.take_along_axis(res.reward, cols, axis=1).reshape(-1))
        t3 = time.perf_counter()
        us, cnt, h = learner.last_visited
        tracker.record(us, cnt, learner.visits, h)
        tm = res.terms
        add_learner_terms(tm.total, tm.collision, tm.speed, tm.distance, tm.effort, L, counts.sums)
        if j % neighbour_every == 0:
            counts.neighbours += neighbours.count(sim)
        if others is not None:
            others += np.bincount(res.states[~sim.external], minlength=others.size)
        times += (t1 - t0, t2 - t1, t3 - t2, time.perf_counter() - t3)
    if clock is not None:
        for name, dt in zip(("act", "step", "observe", "diagnostics"), times, strict=True):
            clock[name] = clock.get(name, 0.0) + float(dt)


class EpisodeLog(NamedTuple):
    """What the compiled episode writes besides the tables (all updated in place).

    The tracker's visit-log buffers; ``others`` (S,) the other vehicles' state visits
    (empty: not counted); the reward-term ``sums`` and ``neighbours`` counts of
    :class:`EpisodeCounts`; ``counters`` = [t, epoch, first live epoch, visit-log length,
    distinct states of the last step, simulator steps done]; ``G`` = [Π γ of the
    current epoch].
    """

    visit_states: NDArray[np.int64]
    visit_counts: NDArray[np.int64]
    visit_entropy: NDArray[np.float64]
    others: NDArray[np.int64]
    sums: NDArray[np.float64]
    neighbours: NDArray[np.int64]
    counters: NDArray[np.int64]
    G: NDArray[np.float64]


@nb.njit(cache=True, nogil=True)
def _episode(
    n_steps: int,
    neighbour_every: int,
    sight_m: float,
    cap_visits: int,
    theta: float,
    lrng: np.random.Generator,
    gammas: np.ndarray,
    sim: SimArrays,
    streams: Any,
    p: StepParams,
    qt: Quantiser,
    blocks0: StepBlocks,
    blocks1: StepBlocks,
    lt: LearnerTables,
    log: EpisodeLog,
) -> int:
    """``n_steps`` global steps of :func:`per_step_episode`; 0, or the code of the first
    invalid step: the simulator step's (> 0) or the learner's (< 0, as
    :func:`trafficval.rl.kernels.observe_step`). Nothing of that step is applied, except
    a simulator step the learner refused. The state before the episode is in
    ``blocks1`` (positions, speeds, lanes, states); even steps write ``blocks0`` from
    ``blocks1``, odd steps the other way round."""
    ext_cols = sim.ext_cols
    B, L = ext_cols.shape
    T = B * L
    A = lt.pi.shape[1]
    counters, scal = log.counters, log.G
    s = np.empty(T, np.int64)
    a = np.empty(T, np.int64)
    r = np.empty(T)
    u = np.empty(T)
    ext = np.empty((B, L), np.int64)
    out0, scene0 = step_views(blocks0)
    out1, scene1 = step_views(blocks1)
    for j in range(n_steps):
        if j % 2 == 0:
            cur_blocks, cur, cur_scene, prev, prev_scene = blocks0, out0, scene0, out1, scene1
        else:
            cur_blocks, cur, cur_scene, prev, prev_scene = blocks1, out1, scene1, out0, scene0
        states0 = prev_scene.states
        # 1. the learners act (JaakkolaLearner.act)
        for b in range(B):
            for i in range(L):
                s[b * L + i] = states0[b, ext_cols[b, i]]
        for i in range(T):
            u[i] = lrng.random()
        if rk.sample_actions(lt.pi, s, u, a) >= 0:
            return -1  # observe's code for a state outside the table
        for b in range(B):
            for i in range(L):
                ext[b, i] = a[b * L + i]
        # 2. the simulator step (BatchedSim.step)
        start = VehicleState(prev.y_m, prev.v_mps, prev.lane, states0)
        status = sk.step(sim.no_actions, ext, sim, streams, start, p, qt, cur_blocks)
        if status:
            return status
        counters[5] += 1
        total = cur.total
        for b in range(B):
            for i in range(L):
                r[b * L + i] = total[b, ext_cols[b, i]]
        # 3. the learner learns (JaakkolaLearner.observe)
        t = counters[0] + 1
        gamma = gammas[j]
        G = scal[0]
        n = rk.observe_step(s, a, r, gamma, G, counters[1], lt)
        if n < 0:
            return n
        counters[0] = t
        counters[4] = n
        G = G * gamma
        if G < theta:  # JaakkolaLearner._close_epoch (room reserved by the caller)
            counters[2] = rk.close_epoch(lt.P, lt.M, lt.W, G, counters[2], counters[1])
            counters[1] += 1
            G = 1.0
        scal[0] = G
        # 4. diagnostics (TopStateTracker.record, the term sums, NeighbourCounter.count)
        counters[3] = log_visits(
            lt.last_s[:n], lt.last_c[:n], lt.k[:, A], lt.last_h[:n], cap_visits,
            log.visit_states, log.visit_counts, log.visit_entropy, counters[3],
        )  # fmt: skip
        add_learner_terms(total, cur.collision, cur.speed, cur.distance, cur.effort, L, log.sums)
        if j % neighbour_every == 0:  # on the new scene
            idx, gap = cur_scene.neighbour, cur_scene.gap_m
            for b in range(B):
                for i in range(L):
                    for q in range(idx.shape[2]):
                        if idx[b, i, q] >= 0 and gap[b, i, q] <= sight_m:
                            log.neighbours[1] += 1
                            if idx[b, i, q] < L:
                                log.neighbours[0] += 1
        if log.others.shape[0] > 0:  # the other vehicles' states before the step
            for b in range(B):
                for i in range(states0.shape[1]):
                    if not sim.external[b, i]:
                        log.others[states0[b, i]] += 1
    return 0


def run_episode(
    sim: BatchedSim,
    learner: JaakkolaLearner,
    rng: np.random.Generator,
    n_steps: int,
    *,
    tracker: TopStateTracker,
    neighbours: NeighbourCounter,
    neighbour_every: int,
    counts: EpisodeCounts,
    others: NDArray[np.int64] | None = None,
) -> None:
    """Run ``n_steps`` global steps of training in one compiled call.

    The learners are ``sim``'s external vehicles (the same number in every ring, trace
    ``b * L + i`` = ring b's i-th external column, as ``states[:, :L].reshape(-1)``
    gives with the learners in columns ``0..L-1``). ``counts`` accumulates the
    reward-term sums and the neighbour counts; ``others``, if given, the visits of
    the other vehicles' states (before each step).

    Raises
    ------
    ValueError
        As :meth:`BatchedSim.step` or :meth:`JaakkolaLearner.observe` would for the
        first invalid step. The steps before it are applied; if the learner refused
        a step, the simulator has done it (as in the per-step loop).
    """
    cols = sim.external_columns
    if cols is None or cols.shape[1] == 0:
        raise ValueError("run_episode needs the same number (>= 1) of learners in every ring")
    if cols.size != learner.n_traces:
        raise ValueError(f"{cols.size} learners in the simulator, {learner.n_traces} traces")
    state = sim.kernel_state()
    blocks0, blocks1 = (empty_blocks(sim.n_envs, sim.n_vehicles) for _ in range(2))
    out0, scene0 = views_of(blocks0)
    out1, scene1 = views_of(blocks1)
    out1.y_m[:], out1.v_mps[:], out1.lane[:] = sim.y, sim.v, sim.lane
    scene1.states[:] = sim.observation.states
    lt = learner.kernel_tables(room_steps=n_steps)
    G, epoch, lo = learner.epoch_scalars
    (log_s, log_k, log_h), n_log = tracker.log_room(n_steps * learner.n_traces)
    log = EpisodeLog(
        visit_states=log_s, visit_counts=log_k, visit_entropy=log_h,
        others=others if others is not None else np.zeros(0, dtype=np.int64),
        sums=counts.sums, neighbours=counts.neighbours,
        counters=np.array([learner.t, epoch, lo, n_log, 0, 0], dtype=np.int64),
        G=np.array([G]),
    )  # fmt: skip
    with PARALLEL_LOCK:
        status = _episode(
            n_steps, neighbour_every, neighbours.sight_m, tracker.cap_visits,
            learner.rebase_threshold, rng, learner.discounts(n_steps), state, sim.streams,
            sim.params, sim.quantiser, blocks0, blocks1, lt, log,
        )  # fmt: skip
    c = log.counters
    done = int(c[5])  # simulator steps applied, whatever happened after them
    learner.after_episode(t=int(c[0]), G=float(log.G[0]), epoch=int(c[1]), lo=int(c[2]),
                          n_last=int(c[4]))  # fmt: skip
    tracker.set_log_length(int(c[3]))
    if done:
        last, last_scene = (out0, scene0) if (done - 1) % 2 == 0 else (out1, scene1)
        sim.adopt(last.y_m, last.v_mps, last.lane, last_scene, steps=done)
    if status > 0:
        raise step_error(int(status))
    if status < 0:
        raise learner.observe_error(int(status))
