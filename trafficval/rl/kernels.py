"""Compiled step of the lazy Jaakkola learner (:meth:`JaakkolaLearner.observe`).

One global step touches U <= B distinct states, each with A+1 entries (the pairs and the
state value) of B traces: O(U·(A+1)·B) arithmetic that numpy spread over ~40 calls and
several temporaries of that size per step. This kernel does it in one pass per touched
state, with the same formulas in the same order as the module docstring of
:mod:`trafficval.rl.jaakkola` (steps 2-5 and the store back in the scaled form of the
current epoch); the results agree with the literal dense update to rounding
(``tests/test_jaakkola.py``).
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np


class LearnerTables(NamedTuple):
    """The learner's live tables and fixed numbers, as :func:`observe_step` reads them
    (:meth:`JaakkolaLearner.kernel_tables <trafficval.rl.jaakkola.JaakkolaLearner.kernel_tables>`).

    The arrays are the learner's own and are updated in place; ``P`` and ``M`` grow (and
    the averaging tables appear), so a bundle is taken afresh before each use.
    """

    rsum: np.ndarray  # [Σ r, n]
    W: np.ndarray  # (B,) Σ G·δ_b of the current epoch
    val: np.ndarray  # (S, A+1) q̂ and v̂
    bh: np.ndarray  # (S, A+1, B) scaled traces
    k: np.ndarray  # (S, A+1) visit counts
    pi: np.ndarray  # (S, A)
    legal: np.ndarray  # (S, A)
    ep: np.ndarray  # (S,) epoch of the last touch
    P: np.ndarray  # epoch transfer factors
    M: np.ndarray
    avg_sum: np.ndarray  # (S, A) or empty: count·π of the acting policy
    avg_n: np.ndarray
    last_s: np.ndarray  # (B,) the last step's distinct states, counts, entropies
    last_c: np.ndarray
    last_h: np.ndarray
    eps: float
    tol: float
    avg_min: int  # a state's visits are averaged only once it has had more than this


@nb.njit(cache=True, nogil=True, parallel=True, fastmath={"reassoc", "nsz", "arcp", "contract"})
def observe_step(
    s: np.ndarray,
    a: np.ndarray,
    r: np.ndarray,
    gamma: float,
    G: float,
    epoch: int,
    tables: LearnerTables,
) -> int:
    """One global step for B traces, in place on the learner's tables.

    ``s``, ``a``, ``r``: per trace state, action and reward; ``gamma`` the discount of
    this step; ``G``, ``epoch``: the current epoch's Π γ *before* this step and its index;
    ``tables`` the learner's (:class:`LearnerTables`): ``rsum`` = [Σ r, n] of all rewards
    so far, updated here (step 1: R = Σ r / n after this step's rewards, and δ_b = r_b -
    R); ``W`` the epoch's Σ G·δ_b before this step; ``val`` (S, A+1) q̂ and v̂, ``bh`` (S,
    A+1, B) scaled traces, ``k`` (S, A+1) counts, ``pi`` (S, A), ``legal`` (S, A), ``ep``
    (S,) epoch of the last touch, ``P``/``M`` the epoch transfer factors. ``avg_sum`` (S,
    A) / ``avg_n`` (S,), unless empty, collect count·π(·|s) of the policy
    the traces acted by (π before this update), in states visited more than
    ``avg_min`` times so far (the converged part of π). Nothing is changed, and a negative code
    returned, if a state is outside the table (-1), an action outside [0, A) (-2) or a
    reward not finite (-3). Otherwise returns the number U of distinct
    states, written sorted to ``last_s[:U]`` with their counts in this step (``last_c``)
    and the entropy (nats) of π(·|s) after the update (``last_h``).
    """
    # the tables as local arrays: numba's parallel loops lose stores made through a
    # named tuple's field inside the loop body (and through arrays taken from a tuple
    # built in this function: hence a named tuple argument, not a plain tuple renamed)
    rsum, W, val, bh, k, pi = tables.rsum, tables.W, tables.val, tables.bh, tables.k, tables.pi
    legal, ep, P, M = tables.legal, tables.ep, tables.P, tables.M
    avg_sum, avg_n, avg_min = tables.avg_sum, tables.avg_n, tables.avg_min
    out_states, out_counts, out_entropy = tables.last_s, tables.last_c, tables.last_h
    eps, tol = tables.eps, tables.tol
    B = s.shape[0]
    S, A = pi.shape
    A1 = A + 1
    total = 0.0
    for b in range(B):
        if s[b] < 0 or s[b] >= S:
            return -1
        if a[b] < 0 or a[b] >= A:
            return -2
        total += r[b]
    if not np.isfinite(total):
        return -3
    rsum[0] += total
    rsum[1] += B
    R = rsum[0] / rsum[1]
    delta = np.empty(B)
    for b in range(B):
        delta[b] = r[b] - R
    order = np.argsort(s, kind="mergesort")
    G1 = G * gamma
    inv_G1 = 1.0 / G1
    W1 = np.empty(B)
    for b in range(B):
        W1[b] = W[b] + G1 * delta[b]
    # step 2: counts, all traces first (c = χ/K uses the count after this step)
    for b in range(B):
        k[s[b], a[b]] += 1
        k[s[b], A] += 1
    # the distinct states: group g holds the traces order[first[g]:first[g + 1]]
    first = np.empty(B + 1, np.int64)
    n_groups = 0
    for j in range(B):
        if j == 0 or s[order[j]] != s[order[j - 1]]:
            first[n_groups] = j
            n_groups += 1
    first[n_groups] = B
    # the states are independent from here on (their own rows of every table)
    for grp in nb.prange(n_groups):
        j0, j_end = first[grp], first[grp + 1]
        st = s[order[j0]]
        out_states[grp] = st
        out_counts[grp] = j_end - j0
        if avg_n.shape[0] > 0 and k[st, A] > avg_min:
            avg_n[st] += j_end - j0
            for x in range(A):
                avg_sum[st, x] += (j_end - j0) * pi[st, x]
        Z = np.empty(B)
        q = np.empty(A1)
        e0 = ep[st]
        Pu = P[e0]
        keep = Pu * G * gamma  # β(t) = keep·b of a trace that does not visit (s, x) now
        for b in range(B):
            Z[b] = M[e0, b] + Pu * W[b]
        for x in range(A1):
            # every trace as if it did not visit: three dot products with the stored b,
            # which becomes b·Pu (= β(t)/G1, the current epoch's scaled form)
            d_z = 0.0
            d_delta = 0.0
            d_w = 0.0
            row = bh[st, x]
            for b in range(B):
                old = row[b]
                d_z += old * Z[b]
                d_delta += old * delta[b]
                d_w += old * W1[b]
                row[b] = old * Pu
            sd = keep * d_delta
            sw = Pu * d_w
            cs = 0.0
            # the visiting traces: β ← (1 − c)·γ·β + c with c = 1/K (step 3)
            for jj in range(j0, j_end):
                b = order[jj]
                if x != A and x != a[b]:
                    continue
                cv = 1.0 / k[st, x]
                cs += cv
                beta0 = row[b] * G * gamma
                dbeta = cv * (1.0 - beta0)
                sd += dbeta * delta[b]
                sw += dbeta * inv_G1 * W1[b]
                row[b] = (beta0 + dbeta) * inv_G1
            qx = (val[st, x] + d_z) * (1.0 - cs) + sd  # step 4, from Q(t-1)
            q[x] = qx
            val[st, x] = qx - sw  # stored as q̂ of the current epoch
        # step 5: π moves ε toward the greedy policy in Q(s,·)
        mx = -np.inf
        for x in range(A):
            if legal[st, x] and q[x] > mx:
                mx = q[x]
        thr = mx - tol * max(1.0, abs(mx))
        n_ties = 0
        for x in range(A):
            if legal[st, x] and q[x] >= thr:
                n_ties += 1
        h = 0.0
        for x in range(A):
            greedy = 1.0 / n_ties if (legal[st, x] and q[x] >= thr) else 0.0
            p_new = (1.0 - eps) * pi[st, x] + eps * greedy
            pi[st, x] = p_new
            if p_new > 0.0:
                h -= p_new * np.log(p_new)
        out_entropy[grp] = h
        ep[st] = epoch
    for b in range(B):
        W[b] = W1[b]
    return n_groups


@nb.njit(cache=True, nogil=True)
def close_epoch(P: np.ndarray, M: np.ndarray, W: np.ndarray, G: float, lo: int, e: int) -> int:
    """The epoch closure of :meth:`JaakkolaLearner._close_epoch`: for the live epochs
    ``lo..e``, M(e0) += P(e0)·W, then P(e0) *= G; then epoch e + 1 starts (P = 1,
    M = 0, W = 0; the caller has room for it and sets G = 1). Returns the new first
    live epoch (``lo`` plus the epochs whose P became 0; P is nondecreasing in the
    epoch index).

    About a thousand epochs are live at a time (P halves per epoch until it underflows),
    so this is O(10^3·B) work; numpy spent most of its time on the (epochs, B)
    temporary.
    """
    n_zero = 0
    for j in range(lo, e + 1):
        p = P[j]
        for b in range(W.shape[0]):
            M[j, b] += p * W[b]
        p *= G
        P[j] = p
        if p == 0.0:
            n_zero += 1
    P[e + 1] = 1.0
    M[e + 1, :] = 0.0
    W[:] = 0.0
    return lo + n_zero


@nb.njit(cache=True, nogil=True)
def sample_actions(pi: np.ndarray, s: np.ndarray, u: np.ndarray, out: np.ndarray) -> int:
    """a_i ~ π(·|s_i) by inverse CDF with the uniform ``u_i`` (:meth:`JaakkolaLearner.act`).

    The running sum is numpy's cumsum (left to right); ``u·total`` is capped just below
    the total, so trailing zero-probability actions are unreachable. Returns -1, or the
    index of the first state outside the table (nothing is drawn then).
    """
    n_states, A = pi.shape
    for i in range(s.shape[0]):
        if s[i] < 0 or s[i] >= n_states:
            return i
    for i in range(s.shape[0]):
        st = s[i]
        tot = 0.0
        for x in range(A):
            tot += pi[st, x]
        x_u = u[i] * tot
        cap = np.nextafter(tot, 0.0)
        if x_u > cap:
            x_u = cap
        c = 0.0
        n = 0
        for x in range(A - 1):
            c += pi[st, x]
            if c <= x_u:
                n += 1
        out[i] = n
    return -1
