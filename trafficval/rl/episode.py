"""One training episode as one compiled call: act, simulator step, learn, diagnostics.

A global step of the default training (12 rings x 125 vehicles, 96 learners) costs
about 0.6 ms in its two parallel kernels (the simulator step and the learner's
observe). Driven from Python, the same step paid another ~0.3 ms (0.89 against
0.54 ms in ``benchmarks/train.py``): five kernel dispatches with some 80 arguments
to unbox, the step's result objects and the loop's own slicing. :func:`run_episode` runs
the whole episode in one compiled loop instead, calling the *same* kernels in the
same order with the same draws as the per-step path through the public API:

1. the learners' states and :meth:`JaakkolaLearner.act <trafficval.rl.jaakkola.JaakkolaLearner.act>`
   (one uniform per learner from the learner's generator, drawn by numba from the
   same bit generator: the same values as ``rng.random(T)``);
2. :meth:`BatchedSim.step <trafficval.sim.core.BatchedSim.step>` with the learners'
   actions as the external ones (:func:`trafficval.sim.kernels.step`);
3. :meth:`JaakkolaLearner.observe <trafficval.rl.jaakkola.JaakkolaLearner.observe>`
   (:func:`trafficval.rl.kernels.observe_step` with the discounts of
   :meth:`~trafficval.rl.jaakkola.JaakkolaConfig.gamma`, the epoch closure
   :func:`trafficval.rl.kernels.close_epoch`);
4. the diagnostics of :func:`trafficval.rl.levelk.train_level`: the visit log of
   :class:`~trafficval.rl.diagnostics.TopStateTracker`, the sums of the learners'
   reward terms, the learner-neighbour count of
   :class:`~trafficval.rl.diagnostics.NeighbourCounter` every ``neighbour_every``
   steps and, optionally, the visits of the other vehicles (the level-0 policy file).

A level trained this way is bit for bit the level the per-step loop trains
(``tests/test_episode.py`` runs both). The simulator, learner and tracker are left
exactly as the per-step path would leave them.

Caching: numba's disk cache of :func:`_episode` is keyed by this file only, not by
the kernels it calls from :mod:`trafficval.sim.kernels` and
:mod:`trafficval.rl.kernels`. After editing those, touch this file (or remove its
``__pycache__``) so that it is compiled again; ``tests/test_episode.py`` fails if
the cached episode and the per-step path disagree.
"""

from __future__ import annotations

from typing import Any

import numba as nb
import numpy as np
from numpy.typing import NDArray

from trafficval.rl import kernels as rk
from trafficval.rl.diagnostics import NeighbourCounter, TopStateTracker
from trafficval.rl.jaakkola import JaakkolaLearner
from trafficval.sim import core
from trafficval.sim import kernels as sk
from trafficval.sim.core import BatchedSim
from trafficval.sim.reward import EFFORT
from trafficval.spaces import N_SLOTS

__all__ = ["EpisodeCounts", "run_episode"]


class EpisodeCounts:
    """What an episode adds up besides the tables: reward-term sums and neighbour counts."""

    def __init__(self) -> None:
        self.sums = np.zeros(5)  # total, collision, speed, distance, effort over learners
        self.neighbours = np.zeros(2, dtype=np.int64)  # learner-occupied, occupied slots


@nb.njit(cache=True, nogil=True)
def _episode(
    n_steps: int,
    neighbour_every: int,
    sight_m: float,
    lrng: np.random.Generator,
    given: np.ndarray,
    ext_cols: np.ndarray,
    external: np.ndarray,
    assignment: np.ndarray,
    kinds: np.ndarray,
    slots: np.ndarray,
    tables: np.ndarray,
    cdfs: np.ndarray,
    normals: Any,
    uniforms: Any,
    n_lanes: int,
    with_lane_position: bool,
    fp: np.ndarray,
    effort: np.ndarray,
    order: np.ndarray,
    fouts: np.ndarray,
    iouts: np.ndarray,
    bouts: np.ndarray,
    vbars: np.ndarray,
    sints: np.ndarray,
    sflts: np.ndarray,
    rsum: np.ndarray,
    gammas: np.ndarray,
    theta: float,
    scal: np.ndarray,
    ints: np.ndarray,
    W: np.ndarray,
    eps: float,
    tol: float,
    val: np.ndarray,
    bh: np.ndarray,
    k: np.ndarray,
    pi: np.ndarray,
    legal: np.ndarray,
    ep: np.ndarray,
    P: np.ndarray,
    M: np.ndarray,
    avg_sum: np.ndarray,
    avg_n: np.ndarray,
    last_s: np.ndarray,
    last_c: np.ndarray,
    last_h: np.ndarray,
    cap_visits: int,
    log_s: np.ndarray,
    log_k: np.ndarray,
    log_h: np.ndarray,
    others: np.ndarray,
    sums: np.ndarray,
    neighbours: np.ndarray,
) -> int:
    """``n_steps`` global steps; 0, or the code of the first invalid step: the
    simulator step's (> 0) or the learner's (< 0, as
    :func:`trafficval.rl.kernels.observe_step`). Nothing of that step is applied,
    except a simulator step the learner refused. The state before the episode is in
    slot 1 of the double buffers ``fouts`` ... ``sflts`` (positions, speeds, lanes,
    states); step j writes slot ``j % 2`` from slot ``(j + 1) % 2``. ``scal`` = [G],
    ``ints`` = [t, epoch, first live epoch, visit-log length, distinct states of the
    last step, simulator steps done]: the learner's scalars and the counts, updated in
    place."""
    B, L = ext_cols.shape
    T = B * L
    A = pi.shape[1]
    s = np.empty(T, np.int64)
    a = np.empty(T, np.int64)
    r = np.empty(T)
    u = np.empty(T)
    ext = np.empty((B, L), np.int64)
    for j in range(n_steps):
        cur, prev = j % 2, (j + 1) % 2
        states0 = iouts[prev, sk.I_STATE]
        # 1. the learners act (JaakkolaLearner.act)
        for b in range(B):
            for i in range(L):
                s[b * L + i] = states0[b, ext_cols[b, i]]
        for i in range(T):
            u[i] = lrng.random()
        if rk.sample_actions(pi, s, u, a) >= 0:
            return -1  # observe's code for a state outside the table
        for b in range(B):
            for i in range(L):
                ext[b, i] = a[b * L + i]
        # 2. the simulator step (BatchedSim.step)
        fout, iout = fouts[cur], iouts[cur]
        status = sk.step(
            given, ext, ext_cols, external, assignment, kinds, slots, tables, cdfs, states0,
            normals, uniforms, fouts[prev, sk.O_Y], fouts[prev, sk.O_V],
            iouts[prev, sk.I_LANE], n_lanes, with_lane_position, fp, effort, fout, iout,
            bouts[cur], vbars[cur], sints[cur], sflts[cur], order,
        )  # fmt: skip
        if status:
            return status
        ints[5] += 1
        total = fout[sk.O_TOTAL]
        for b in range(B):
            for i in range(L):
                r[b * L + i] = total[b, ext_cols[b, i]]
        # 3. the learner learns (JaakkolaLearner.observe)
        t = ints[0] + 1
        gamma = gammas[j]
        G = scal[0]
        n = rk.observe_step(
            s, a, r, rsum, gamma, G, W, ints[1], eps, tol, val, bh, k, pi, legal, ep, P, M,
            avg_sum, avg_n, last_s, last_c, last_h,
        )  # fmt: skip
        if n < 0:
            return n
        ints[0] = t
        ints[4] = n
        G = G * gamma
        if G < theta:  # JaakkolaLearner._close_epoch (room reserved by the caller)
            ints[2] = rk.close_epoch(P, M, W, G, ints[2], ints[1])
            ints[1] += 1
            G = 1.0
        scal[0] = G
        # 4. diagnostics (train_level's loop)
        ints[3] = rk.log_visits(
            last_s[:n], last_c[:n], k[:, A], last_h[:n], cap_visits, log_s, log_k, log_h,
            ints[3],
        )  # fmt: skip
        rk.add_learner_terms(
            total, fout[sk.O_COLLISION], fout[sk.O_SPEED], fout[sk.O_DISTANCE],
            fout[sk.O_EFFORT], L, sums,
        )  # fmt: skip
        if j % neighbour_every == 0:  # NeighbourCounter.count on the new scene
            idx, gap = sints[cur, sk.S_INDEX], sflts[cur, sk.S_GAP]
            for b in range(B):
                for i in range(L):
                    for q in range(idx.shape[2]):
                        if idx[b, i, q] >= 0 and gap[b, i, q] <= sight_m:
                            neighbours[1] += 1
                            if idx[b, i, q] < L:
                                neighbours[0] += 1
        if others.shape[0] > 0:  # the other vehicles' states before the step
            for b in range(B):
                for i in range(states0.shape[1]):
                    if not external[b, i]:
                        others[states0[b, i]] += 1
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
        a step, the simulator has done it (as in the per-step path).
    """
    cols = sim._ext_cols
    if cols is None or cols.shape[1] == 0:
        raise ValueError("run_episode needs the same number (>= 1) of learners in every ring")
    if cols.size != learner.n_traces:
        raise ValueError(f"{cols.size} learners in the simulator, {learner.n_traces} traces")
    if not sim._drivers_compiled:
        raise ValueError("run_episode needs drivers the compiled step runs (level 0, policies)")
    B, N = sim.n_envs, sim.n_vehicles
    fouts = np.empty((2, sk.N_FOUT, B, N))
    iouts = np.empty((2, sk.N_IOUT, B, N), np.int64)
    bouts = np.empty((2, sk.N_BOUT, B, N), np.bool_)
    vbars = np.empty((2, B))
    sints = np.empty((2, 3, B, N, N_SLOTS), np.int64)
    sflts = np.empty((2, 2, B, N, N_SLOTS))
    fouts[1, sk.O_Y], fouts[1, sk.O_V] = sim.y, sim.v
    iouts[1, sk.I_LANE], iouts[1, sk.I_STATE] = sim.lane, sim.observation.states
    lt = learner.tables_for_episode(n_steps)
    log, n_log = tracker.log_room(n_steps * learner.n_traces)
    scal = np.array([lt["G"]])
    ints = np.array([learner.t, lt["epoch"], lt["lo"], n_log, 0, 0], dtype=np.int64)
    # the discounts of the episode's steps, from the learner's own schedule
    t0 = learner.t
    gammas = np.array([learner._gamma(t) for t in range(t0 + 1, t0 + n_steps + 1)])
    kinds, slots, tables, cdfs = sim._compiled
    normals, uniforms = sim._brng.compiled
    others_arr = others if others is not None else np.zeros(0, dtype=np.int64)
    with sk.PARALLEL_LOCK:
        status = _episode(
            n_steps, neighbour_every, neighbours.sight_m, rng, sim._given, cols,
            sim.external, sim.assignment, kinds, slots, tables, cdfs, normals, uniforms,
            sim.sim.n_lanes, sim.spaces.lane_position, sim._fp, EFFORT, sim._lane_order,
            fouts, iouts, bouts, vbars, sints, sflts, lt["rsum"], gammas,
            learner.rebase_threshold, scal, ints, lt["W"],
            lt["eps"], lt["tol"], lt["val"], lt["bh"], lt["k"], lt["pi"], lt["legal"],
            lt["ep"], lt["P"], lt["M"], lt["avg_sum"], lt["avg_n"], lt["last_s"],
            lt["last_c"], lt["last_h"], tracker.cap_visits, *log, others_arr, counts.sums,
            counts.neighbours,
        )  # fmt: skip
    done = int(ints[5])  # simulator steps applied, whatever happened after them
    learner.after_episode(t=int(ints[0]), G=float(scal[0]), epoch=int(ints[1]),
                          lo=int(ints[2]), n_last=int(ints[4]))  # fmt: skip
    tracker.set_log_length(int(ints[3]))
    if done:
        last = (done - 1) % 2
        sim.y, sim.v, sim.lane = fouts[last, sk.O_Y], fouts[last, sk.O_V], iouts[last, sk.I_LANE]
        sim.observation = core._observation(
            sints[last], sflts[last], iouts[last, sk.I_LANE_POS], iouts[last, sk.I_STATE]
        )
        sim.t += done
    if status > 0:
        raise core.step_error(int(status))
    if status < 0:
        raise learner._observe_error(int(status))
