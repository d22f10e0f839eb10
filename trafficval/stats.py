"""Exact goodness-of-fit tests of category counts against a discrete null.

The validation pipeline compares millions of small samples of discrete actions with a
model policy, so the p-values must be exact (the continuous-null formulas of
``scipy.stats.kstest`` are wrong for step CDFs), accurate in relative terms when tiny,
and cheap enough to run in bulk.  The one-sample Kolmogorov–Smirnov test
(:func:`discrete_ks`, :func:`discrete_ks_batch`) orders the categories; the exact
multinomial, likelihood-ratio and Pearson tests (:func:`multinomial_test`) do not.  One
implementation of each serves the scalar and the batch entry points: compiled (numba)
per-row kernels for the sizes validation meets, beside the readable or vectorised
definitions that tests hold them equal to.
"""

from __future__ import annotations

import itertools
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache

import numba as nb
import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import ArrayLike, NDArray
from scipy import special

__all__ = [
    "PMF_SUM_TOL",
    "TOL",
    "DiscreteKSBatchResult",
    "DiscreteKSResult",
    "MultinomialResult",
    "discrete_ks",
    "discrete_ks_batch",
    "discrete_ks_sf",
    "multinomial_test",
]

#: A path reaches a threshold ``t`` when its deviation is ``>= t - TOL``.  Ties between the
#: observed statistic and attainable values are the rule with discrete data, and the two
#: sides of a tie differ only by float rounding, so they must be compared with slack.
TOL = 1e-9
#: Largest accepted ``|sum(pmf) - 1|``; enough for pmfs printed with six decimals.
PMF_SUM_TOL = 1e-6

_ALTERNATIVES = ("two-sided", "greater", "less")
_METHODS = ("exact", "conover")
_LOG_TINY = float(np.log(1e-300))  # stands in for log(0): keeps products free of 0 * inf
_BUDGET = 1 << 18  # float64 elements per transition work array (2 MiB, cache sized)
_MAX_ROWS = 4096


@dataclass(frozen=True)
class DiscreteKSResult:
    """Result of :func:`discrete_ks`; ``pvalue`` refers to ``alternative`` and ``method``."""

    statistic: float
    statistic_plus: float
    statistic_minus: float
    pvalue: float
    n: int
    method: str
    alternative: str


@dataclass(frozen=True, eq=False)
class DiscreteKSBatchResult:
    """Result of :func:`discrete_ks_batch`: one entry per test, arrays are read-only."""

    statistic: NDArray[np.float64]
    statistic_plus: NDArray[np.float64]
    statistic_minus: NDArray[np.float64]
    pvalue: NDArray[np.float64]
    n: NDArray[np.int64]
    method: str
    alternative: str


def discrete_ks(
    counts: ArrayLike,
    pmf: ArrayLike,
    *,
    alternative: str = "two-sided",
    method: str = "exact",
) -> DiscreteKSResult:
    """Exact Kolmogorov–Smirnov test of category counts against a discrete null.

    Parameters
    ----------
    counts : array_like of int, shape (K,)
        Observed counts of ``K >= 2`` ordered categories; ``n = sum(counts) >= 1``.
    pmf : array_like of float, shape (K,)
        Hypothesised probabilities; non-negative, summing to 1 within ``PMF_SUM_TOL``.
    alternative : {"two-sided", "greater", "less"}
        ``"greater"`` tests with ``D+ = max(0, max(S - H))`` (empirical CDF ``S`` above the
        null CDF ``H``), ``"less"`` with ``D- = max(0, max(H - S))``, ``"two-sided"`` with
        ``D = max(D+, D-)``.
    method : {"exact", "conover"}
        ``"exact"`` gives ``P(D >= d)`` (or the one-sided analogue).  ``"conover"`` gives
        Conover's two-sided value ``min(1, P(D+ >= d) + P(D- >= d))`` at the common observed
        ``d``; for one-sided alternatives it equals the exact value.

    Returns
    -------
    DiscreteKSResult
        ``statistic`` (D), ``statistic_plus``, ``statistic_minus``, ``pvalue``, ``n``,
        ``method`` and ``alternative``.

    Raises
    ------
    ValueError
        On malformed input (shape, non-integer/negative/non-finite counts, ``n = 0``,
        invalid pmf) or an unknown ``alternative`` or ``method``.

    Notes
    -----
    Under the null the counts are multinomial.  Given the cumulative count ``m_k`` after
    category ``k``, the next count is ``Binomial(n - m_k, p_{k+1} / (1 - H_k))``, so the
    tail probability follows from a recursion over categories whose state is ``m_k``
    (Conover 1972; Gleser 1985).  Only the band of states whose deviation
    ``m_k / n - H_k`` has not reached the observed statistic is carried (reaching means
    ``>= d - TOL``); mass leaving it is absorbed at its first crossing, and the p-value is
    the sum of the absorbed masses.  Every term is positive, so tiny p-values keep their
    relative accuracy instead of drowning in the cancellation of ``1 - P(inside)``.

    The surviving mass is moved in the equivalent Poisson view (independent
    ``Poisson(n p_k)`` counts conditioned on a total of ``n``), where a step is a
    convolution and runs as a batched matrix product.  Two-sided band exits are binomial
    tails: one incomplete-beta value per step plus a cumulative sum of positive
    recurrence terms.  A one-sided band is as wide as ``n``; there the convolution covers
    all states and the mass beyond the boundary is absorbed with its Poisson weight.  The
    cost per test is about ``K (2 d n)^2`` (two-sided) or ``K n^2`` (one-sided) multiply-
    adds, with memory bounded by chunking, so ``n = 10,000`` takes a fraction of a
    second.  Rows with ``n <= 1000`` run the same recursion compiled, one row at a time
    and without padding (``_chain_exit``; about 3.5x the vectorised rate for the exact value
    and 5x for Conover's on the validation-like workload of ``benchmarks/stats_rate.py``),
    in row blocks on ``numba.get_num_threads()`` threads.
    p-values below about 1e-300 underflow to 0.

    The statistic uses the pmf as given, the null distribution its normalised version.
    A statistic of at most ``TOL`` has p-value 1: every path reaches it at the last
    support point, where the deviation is 0.

    Existing implementations get the shared reference cases wrong: R dgof 1.5.1
    (``ks.test(exact=TRUE)``, Arnold & Emerson 2011) is numerically unstable from about
    ``n = 27`` (wrong or NA two-sided values) and returns wrong one-sided (Conover) values,
    e.g. whenever a statistic is 0; ``scipy.stats.kstest`` assumes a continuous null and
    computes a different statistic and p-value.  This implementation matches the exact
    enumeration of all outcomes.

    References
    ----------
    .. [1] Conover, W. J. (1972). A Kolmogorov goodness-of-fit test for discontinuous
       distributions. JASA 67(339):591–596.
    .. [2] Gleser, L. J. (1985). Exact power of goodness-of-fit tests of Kolmogorov type
       for discontinuous distributions. JASA 80(392):954–958.
    .. [3] Arnold, T. B. & Emerson, J. W. (2011). Nonparametric goodness-of-fit tests for
       discrete null distributions. The R Journal 3(2):34–39.

    Examples
    --------
    Three draws, all in the first of three equally likely categories:

    >>> res = discrete_ks([3, 0, 0], [1/3, 1/3, 1/3])
    >>> round(res.statistic, 6), round(res.pvalue, 6)  # 2/27
    (0.666667, 0.074074)
    >>> round(discrete_ks([3, 0, 0], [1/3, 1/3, 1/3], alternative="greater").pvalue, 6)
    0.037037
    """
    _check_options(alternative, method)
    arr = _as_float_array(counts, "counts")
    parr = _as_float_array(pmf, "pmf")
    if arr.ndim != 1 or parr.ndim != 1:
        raise ValueError(
            f"counts and pmf must be 1-D, got shapes {arr.shape} and {parr.shape};"
            " use discrete_ks_batch for several tests"
        )
    res = discrete_ks_batch(arr[None, :], parr, alternative=alternative, method=method)
    return DiscreteKSResult(
        statistic=float(res.statistic[0]),
        statistic_plus=float(res.statistic_plus[0]),
        statistic_minus=float(res.statistic_minus[0]),
        pvalue=float(res.pvalue[0]),
        n=int(res.n[0]),
        method=method,
        alternative=alternative,
    )


def discrete_ks_batch(
    counts: ArrayLike,
    pmf: ArrayLike,
    *,
    alternative: str = "two-sided",
    method: str = "exact",
) -> DiscreteKSBatchResult:
    """Vectorised :func:`discrete_ks` over many tests.

    Parameters
    ----------
    counts : array_like of int, shape (T, K)
        One row of category counts per test; every row needs ``n >= 1``.
    pmf : array_like of float, shape (T, K) or (K,)
        Null pmf per test, or one pmf shared by all tests.
    alternative, method
        As in :func:`discrete_ks`.

    Returns
    -------
    DiscreteKSBatchResult
        Arrays of shape (T,) for ``statistic``, ``statistic_plus``, ``statistic_minus``,
        ``pvalue`` and ``n``.

    Notes
    -----
    Tests are grouped by the width of their band of allowed states (not by ``n``, which is
    a per-row parameter of the recursion), so one pass of array operations per category
    serves thousands of tests with little padding; Python loops run only over categories
    and groups.
    """
    _check_options(alternative, method)
    c, p = _validate(counts, pmf)
    cum = np.cumsum(c, axis=1)
    n = cum[:, -1]
    dev = cum / n[:, None] - np.cumsum(p, axis=1)
    d_plus = np.maximum(dev.max(axis=1), 0.0)
    d_minus = np.maximum((-dev).max(axis=1), 0.0)
    d = np.maximum(d_plus, d_minus)
    stat = {"greater": d_plus, "less": d_minus}.get(alternative, d)
    pval = _sf(stat, n, p, alternative, method)
    for a in (d, d_plus, d_minus, pval, n):
        a.flags.writeable = False
    return DiscreteKSBatchResult(d, d_plus, d_minus, pval, n, method, alternative)


def discrete_ks_sf(
    d: ArrayLike,
    n: ArrayLike,
    pmf: ArrayLike,
    *,
    alternative: str = "two-sided",
    method: str = "exact",
) -> NDArray[np.float64]:
    """Null tail probability of the statistic, for statistics computed elsewhere.

    For callers whose statistic is not ``max |S - H|`` of raw counts (a smoothed
    empirical pmf, say) but whose null is still the multinomial one; the p-values of
    :func:`discrete_ks_batch` are this function at the observed statistics.

    Parameters
    ----------
    d : array_like of float, shape (T,) or scalar
        Statistic values ``>= 0``: D, D+ or D- as ``alternative`` says.
    n : array_like of int, shape (T,) or scalar
        Sample sizes ``>= 1``.
    pmf : array_like of float, shape (T, K) or (K,)
        Null pmf per row, or one for all rows.
    alternative, method
        As in :func:`discrete_ks`; ``"conover"`` sums the two one-sided tails at ``d``.

    Returns
    -------
    ndarray of float, shape (T,)
        ``P(D >= d)`` (``P(D+ >= d)``, ``P(D- >= d)``) under the null; 1 where ``d <= TOL``.
    """
    _check_options(alternative, method)
    dd, nn = np.broadcast_arrays(_as_float_array(d, "d"), _as_float_array(n, "n"))
    dd, nn = np.atleast_1d(dd), np.atleast_1d(nn)
    if dd.ndim != 1:
        raise ValueError(f"d and n must be scalars or 1-D, got shape {dd.shape}")
    if not (np.isfinite(dd).all() and (dd >= 0).all()):
        raise ValueError("d must be finite and non-negative")
    if not np.isfinite(nn).all() or (nn != np.round(nn)).any() or (nn < 1).any():
        raise ValueError("n must hold integers >= 1")
    p = _check_pmf(_as_float_array(pmf, "pmf"), dd.size)
    return _sf(dd.astype(np.float64), nn.astype(np.int64), p, alternative, method)


def _check_options(alternative: str, method: str) -> None:
    if alternative not in _ALTERNATIVES:
        raise ValueError(f"alternative must be one of {_ALTERNATIVES}, got {alternative!r}")
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")


def _sf(
    d: NDArray[np.float64],
    n: NDArray[np.int64],
    p: NDArray[np.float64],
    alternative: str,
    method: str,
) -> NDArray[np.float64]:
    """Dispatch to :func:`_tail_prob`; Conover's two tails go through in one pass."""
    t = d.size
    yes, no = np.ones(t, dtype=bool), np.zeros(t, dtype=bool)
    if alternative == "greater":
        return _tail_prob(n, p, d, yes, no)
    if alternative == "less":
        return _tail_prob(n, p, d, no, yes)
    if method == "exact":
        return _tail_prob(n, p, d, yes, yes)
    both = _tail_prob(
        np.concatenate([n, n]),
        np.concatenate([p, p]),
        np.concatenate([d, d]),
        np.concatenate([yes, no]),
        np.concatenate([no, yes]),
    )
    return np.minimum(both[:t] + both[t:], 1.0)


def _as_float_array(x: ArrayLike, name: str) -> NDArray[np.float64]:
    """Convert to float64, turning conversion failures into the promised ValueError."""
    arr = np.asarray(x)
    if arr.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be numeric, got dtype {arr.dtype}")
    return arr.astype(np.float64)


def _validate(counts: ArrayLike, pmf: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Check inputs up front, so that the recursion can assume well-formed rows."""
    c = _as_float_array(counts, "counts")
    if c.ndim != 2:
        raise ValueError(f"counts must have shape (T, K), got {c.shape}")
    if c.shape[1] < 2:
        raise ValueError(f"need K >= 2 categories, got K = {c.shape[1]}")
    p = _check_pmf(_as_float_array(pmf, "pmf"), c.shape[0], c.shape[1])
    if not np.isfinite(c).all():
        raise ValueError("counts must be finite (no NaN or inf)")
    if (c < 0).any():
        raise ValueError("counts must be non-negative")
    if (c != np.round(c)).any():
        raise ValueError("counts must be integers")
    ci = c.astype(np.int64)
    zero = ci.sum(axis=1) == 0
    if zero.any():
        raise ValueError(f"every test needs n = sum(counts) >= 1; row {int(np.argmax(zero))} is 0")
    return ci, p


def _check_pmf(p: NDArray[np.float64], t: int, k: int | None = None) -> NDArray[np.float64]:
    """The pmf as a (t, K) array, after the checks every caller needs."""
    if p.ndim not in (1, 2):
        raise ValueError(f"pmf must be 1-D or 2-D, got shape {p.shape}")
    kk = p.shape[-1] if k is None else k
    if p.ndim == 1:
        p = np.broadcast_to(p, (t, p.shape[0]))
    if p.shape != (t, kk):
        raise ValueError(f"pmf must have shape ({kk},) or ({t}, {kk}), got {p.shape}")
    if kk < 2:
        raise ValueError(f"need K >= 2 categories, got K = {kk}")
    if not np.isfinite(p).all():
        raise ValueError("pmf must be finite (no NaN or inf)")
    if (p < 0).any():
        raise ValueError("pmf must be non-negative")
    bad_sum = np.abs(p.sum(axis=1) - 1.0) > PMF_SUM_TOL
    if bad_sum.any():
        i = int(np.argmax(bad_sum))
        raise ValueError(
            f"pmf must sum to 1 within {PMF_SUM_TOL:g}; row {i} sums to {p[i].sum()!r}"
        )
    return np.ascontiguousarray(p)


def _tail_prob(
    n: NDArray[np.int64],
    pmf: NDArray[np.float64],
    d: NDArray[np.float64],
    upper: NDArray[np.bool_],
    lower: NDArray[np.bool_],
) -> NDArray[np.float64]:
    """P(some interior deviation reaches ``d``) per row, for the boundaries switched on."""
    out = np.ones(pmf.shape[0])
    h_last = pmf.sum(axis=1)
    thr = d - TOL
    # The last support point has deviation 1 - H_K (0 up to rounding): if it reaches the
    # threshold, so does every path.
    trivial = (d <= TOL) | (upper & (1.0 - h_last >= thr)) | (lower & (h_last - 1.0 >= thr))
    rows = np.flatnonzero(~trivial)
    if rows.size == 0:
        return out
    n, pmf, thr = n[rows], pmf[rows], thr[rows, None]
    upper, lower = upper[rows], lower[rows]
    nc = n[:, None]
    nf = nc.astype(np.float64)
    h = np.cumsum(pmf, axis=1)[:, :-1]
    # First state reaching the upper boundary / last reaching the lower one, per step; the
    # float guesses are corrected with the exact comparison used for the statistic.
    hi = np.ceil(nf * (h + thr)).astype(np.int64)
    hi = np.where((hi - 1) / nf - h >= thr, hi - 1, hi)
    hi = np.where(hi / nf - h < thr, hi + 1, hi)
    hi = np.where(upper[:, None], np.clip(hi, 0, nc + 1), nc + 1)
    lo = np.floor(nf * (h - thr)).astype(np.int64)
    lo = np.where(h - (lo + 1) / nf >= thr, lo + 1, lo)
    lo = np.where(h - lo / nf < thr, lo - 1, lo)
    lo = np.where(lower[:, None], np.clip(lo, -1, nc), -1)
    res = np.empty(rows.size)
    small = n <= _CHAIN_MAX_N
    if small.any():
        # A lower boundary alone runs as the upper one of the reversed categories: the
        # chain skips its last step, which is then the widest band, not the narrowest.
        i = np.flatnonzero(small)
        rev = (lower[i] & ~upper[i])[:, None]
        pm = np.ascontiguousarray(np.where(rev, pmf[i, ::-1], pmf[i]))
        lo_i = np.where(rev, -1, lo[i])
        hi_i = np.where(rev, nc[i] - lo[i, ::-1], hi[i])
        res[i] = _chain_exit_rows(n[i], pm, np.ascontiguousarray(lo_i), np.ascontiguousarray(hi_i))
    one = (upper != lower) & ~small
    if one.any():
        # A lower boundary is the upper one of the reversed categories (m -> n - m).
        i = np.flatnonzero(one)
        rev = lower[i]
        pm = np.where(rev[:, None], pmf[i, ::-1], pmf[i])
        bound = np.where(rev[:, None], nc[i] - lo[i, ::-1], hi[i])
        res[i] = _one_sided(n[i], pm, bound)
    i = np.flatnonzero(~one & ~small)
    if i.size:
        res[i] = _two_sided(n[i], pmf[i], lo[i], hi[i])
    out[rows] = np.clip(res, 0.0, 1.0)
    return out


#: A growing recurrence started from a denormal value would carry its few bits of
#: precision into normal values: below this, a term is recomputed from its definition.
_RESEED = 1e-280
#: The compiled chain drops states of multinomial mass below _PRUNE from the band's
#: edges and keeps the result if their total is at most _PRUNE_REL of the p-value.
_PRUNE = 1e-20
_PRUNE_REL = 1e-12
#: Rows up to this n take the compiled per-row chain (:func:`_chain_exit`); larger ones the
#: vectorised Poisson-view recursion, whose batched matrix products win for wide bands.
_CHAIN_MAX_N = 1000


@nb.njit(cache=True, nogil=True)
def _binomial_pmf(lg: NDArray[np.float64], x: int, r: int, lq: float, lq1: float) -> float:
    """``P(Binomial(r, q) = x)`` for ``0 <= x <= r``, given ``log q`` and ``log(1 - q)``
    (``0 < q < 1``)."""
    return math.exp(lg[r] - lg[x] - lg[r - x] + x * lq + (r - x) * lq1)


@nb.njit(cache=True, nogil=True)
def _poisson_range(
    out: NDArray[np.float64],
    lg: NDArray[np.float64],
    inv: NDArray[np.float64],
    lam: float,
    ya: int,
    yb: int,
) -> None:
    """``out[y] = P(Poisson(lam) = y)`` for ya <= y <= yb: one exp at the point of the
    range nearest the mode, ratios outward (the terms fall away from it, so an underflow
    never grows back)."""
    if lam <= 0.0:
        for y in range(ya, yb + 1):
            out[y] = 1.0 if y == 0 else 0.0
        return
    c = min(max(int(lam), ya), yb)
    t = math.exp(c * math.log(lam) - lam - lg[c])
    out[c] = t
    for y in range(c, yb):
        t *= lam * inv[y + 1]
        out[y + 1] = t
    t = out[c]
    ilam = 1.0 / lam
    for y in range(c, ya, -1):
        t *= y * ilam
        out[y - 1] = t


@nb.njit(cache=True, nogil=True)
def _binomial_sum(
    lg: NDArray[np.float64],
    inv: NDArray[np.float64],
    r: int,
    q: float,
    q1: float,
    lq: float,
    lq1: float,
    x0: int,
    x1: int,
) -> float:
    """``P(x0 <= Binomial(r, q) <= x1)`` for ``0 < q < 1``: terms from the point of the
    range nearest the mode outward, each direction stopped once the log-concave rest is
    provably below 1e-17 of the sum (its terms fall at least geometrically)."""
    c = min(max(int((r + 1) * q), x0), x1)
    t = _binomial_pmf(lg, c, r, lq, lq1)
    acc = t
    ratio, iratio = q / q1, q1 / q
    tc = t
    for x in range(c, x1):  # up: b(x + 1) / b(x) = (r - x) / (x + 1) q / q1, falling
        rho = (r - x) * inv[x + 1] * ratio
        t *= rho
        acc += t
        if rho < 1.0 and t * rho < 1e-17 * acc * (1.0 - rho):
            break
    t = tc
    for x in range(c, x0, -1):  # down: b(x - 1) / b(x) = x / (r - x + 1) q1 / q, falling
        rho = x * inv[r - x + 1] * iratio
        t *= rho
        acc += t
        if rho < 1.0 and t * rho < 1e-17 * acc * (1.0 - rho):
            break
    return acc


@nb.njit(cache=True, nogil=True, fastmath=True)
def _convolve(
    f: NDArray[np.float64],
    kern: NDArray[np.float64],
    g: NDArray[np.float64],
    m0: int,
    m1: int,
    t0: int,
    t1: int,
) -> None:
    """``g[j] = sum(f[m] kern[j - m] for m0 <= m <= min(m1, j))`` for t0 <= j <= t1
    (``t0 >= m0``). Fast-math lets the compiler reorder each sum of positive finite
    terms into vector lanes (3x faster; the rounding differs in the last bits)."""
    for j in range(t0, min(t1, m1) + 1):  # two loops: a min() bound stops vectorising
        acc = 0.0
        for m in range(m0, j + 1):
            acc += f[m] * kern[j - m]
        g[j] = acc
    for j in range(max(t0, m1 + 1), t1 + 1):
        acc = 0.0
        for m in range(m0, m1 + 1):
            acc += f[m] * kern[j - m]
        g[j] = acc


#: Rows per thread below which :func:`_chain_exit_rows` stays on one thread.
_ROWS_PER_THREAD = 5000


def _chain_exit_rows(
    n: NDArray[np.int64],
    pmf: NDArray[np.float64],
    lo: NDArray[np.int64],
    hi: NDArray[np.int64],
) -> NDArray[np.float64]:
    """:func:`_chain_exit` over row blocks on ``numba.get_num_threads()`` threads.

    The kernel releases the GIL and every row is computed alone, so the blocks give the
    same values to the bit as one call. The thread count is numba's, which
    ``trafficval calibrate`` sets to a trial's CPU share.
    """
    threads = min(nb.get_num_threads(), n.size // _ROWS_PER_THREAD)
    if threads <= 1:
        return _chain_exit(n, pmf, lo, hi)
    cuts = np.linspace(0, n.size, threads + 1).astype(np.int64)
    with ThreadPoolExecutor(max_workers=threads) as pool:
        parts = list(pool.map(lambda a, b: _chain_exit(n[a:b], pmf[a:b], lo[a:b], hi[a:b]),
                              cuts[:-1], cuts[1:]))  # fmt: skip
    return np.concatenate(parts)


@nb.njit(cache=True, nogil=True)
def _chain_exit(
    n: NDArray[np.int64],
    pmf: NDArray[np.float64],
    lo: NDArray[np.int64],
    hi: NDArray[np.int64],
) -> NDArray[np.float64]:
    """P(M_k <= lo_k or M_k >= hi_k for some interior k) per row, compiled.

    :func:`_absorbed` for one row at a time, without its padding: ``f[m]`` is the
    Poisson-view probability of ``m`` draws in the categories so far without leaving the
    band, ``c(m) = f[m] Pois(n - m; n P(category >= k)) / Pois(n; n)`` its multinomial
    mass. Step k sends ``Binomial(n - m, q_k)`` draws into category k: the mass landing
    outside the band, ``c(m) U(m)`` above and ``c(m) L(m)`` below, is absorbed, with the
    binomial tails ``U(m) = P(m + X >= hi)`` and ``L(m) = P(m + X <= lo)`` carried
    across the states by their positive recurrences (one binomial row per step and
    boundary to start them); the mass inside moves on by a convolution with
    ``Pois(n p_k)``. Every term is positive, so tiny p-values keep their relative
    accuracy (values below ~1e-300 underflow). About ``K * w^2 / 2`` multiply-adds per
    row for a band of width ``w``, plus ``O(K n)``.

    States at the edges of the band whose multinomial mass is below ``_PRUNE`` leave it,
    and their mass is counted: the p-value can only miss (part of) it, so the row is
    kept when that mass is at most ``_PRUNE_REL`` of the p-value and recomputed without
    pruning otherwise (only rows with p below ~1e-6 can need it).
    """
    t_rows, k_all = pmf.shape
    nmax = 1
    for i in range(t_rows):
        nmax = max(nmax, n[i])
    lg, inv = np.empty(nmax + 2), np.zeros(nmax + 2)
    for x in range(nmax + 2):
        lg[x] = math.lgamma(x + 1.0)
        if x > 0:
            inv[x] = 1.0 / x
    f, g, cm = np.zeros(nmax + 1), np.zeros(nmax + 1), np.zeros(nmax + 1)
    kern, prow = np.empty(nmax + 1), np.empty(nmax + 1)
    tail = np.empty(k_all + 1)
    out = np.empty(t_rows)
    for i in range(t_rows):
        nn = n[i]
        tail[k_all] = 0.0
        for k in range(k_all - 1, -1, -1):
            tail[k] = tail[k + 1] + pmf[i, k]
        scale = nn / tail[0]
        ipn = 1.0 / math.exp(nn * math.log(nn) - nn - lg[nn])  # 1 / Pois(n; n)
        for attempt in range(2):  # pruned, then (rarely) exact
            eps = _PRUNE if attempt == 0 else 0.0
            f[0] = 1.0
            m0, m1 = 0, 0  # live states m0..m1
            absorbed = dropped = 0.0
            for s in range(k_all - 1):
                lo_s, hi_s = lo[i, s], hi[i, s]
                if tail[s] > 0.0:
                    q, q1 = pmf[i, s] / tail[s], tail[s + 1] / tail[s]
                else:
                    q, q1 = 0.0, 1.0
                lq = math.log(q) if q > 0.0 else -np.inf
                lq1 = math.log(q1) if q1 > 0.0 else -np.inf
                _poisson_range(prow, lg, inv, scale * tail[s], nn - m1, nn - m0)
                for m in range(m0, m1 + 1):
                    cm[m] = f[m] * prow[nn - m] * ipn
                while m0 < m1 and cm[m0] < eps:  # negligible edge states leave, counted
                    dropped += cm[m0]
                    f[m0] = 0.0
                    m0 += 1
                while m1 > m0 and cm[m1] < eps:
                    dropped += cm[m1]
                    f[m1] = 0.0
                    m1 -= 1
                part = 0.0
                if hi_s <= nn:  # U(m) = P(Bin(n - m, q) >= hi - m), 1 <= hi - m <= n - m
                    if q1 <= 0.0 or q <= 0.0:
                        for m in range(m0, m1 + 1):
                            part += cm[m] if q1 <= 0.0 else 0.0
                    else:
                        r0, iq = nn - m0, 1.0 / q
                        u = _binomial_sum(lg, inv, r0, q, q1, lq, lq1, hi_s - m0, r0)
                        part += cm[m0] * u
                        e = _binomial_pmf(lg, hi_s - m0 - 1, r0 - 1, lq, lq1) if m1 > m0 else 0.0
                        for m in range(m0, m1):  # U(m + 1) = U(m) + (1 - q) b(hi-m-1; n-m-1)
                            u += q1 * e
                            part += cm[m + 1] * u
                            if m + 1 < m1:
                                e *= (hi_s - m - 1) * inv[nn - m - 1] * iq
                                if e < _RESEED:  # (near) underflow: restart the recurrence
                                    e = _binomial_pmf(lg, hi_s - m - 2, nn - m - 2, lq, lq1)
                if lo_s >= m0:  # L(m) = P(Bin(n - m, q) <= lo - m) for m <= lo
                    mt = min(lo_s, m1)
                    if lo_s >= nn or q1 <= 0.0 or q <= 0.0:
                        for m in range(m0, mt + 1):
                            if lo_s >= nn or q <= 0.0:
                                part += cm[m]  # all of it lands at or below lo
                    else:
                        r = nn - mt
                        lsum = _binomial_sum(lg, inv, r, q, q1, lq, lq1, 0, lo_s - mt)
                        part += cm[mt] * lsum
                        # b(lo - m; n - m - 1) at m = mt - 1
                        d = _binomial_pmf(lg, lo_s - mt + 1, r, lq, lq1) if mt > m0 else 0.0
                        for m in range(mt - 1, m0 - 1, -1):  # L(m) = L(m + 1) + (1 - q) d_m
                            lsum += q1 * d
                            part += cm[m] * lsum
                            d *= (nn - m) * q * inv[lo_s - m + 1]
                            if d < _RESEED and m > m0:
                                d = _binomial_pmf(lg, lo_s - m + 1, nn - m + 1, lq, lq1)
                absorbed += part
                if s == k_all - 2:  # the last interior point: what stays is not needed
                    break
                t0, t1 = max(lo_s + 1, m0), min(hi_s - 1, nn)
                if t0 <= t1:  # the mass staying inside moves on: g = f * Pois(n p_k)
                    _poisson_range(kern, lg, inv, scale * pmf[i, s], max(t0 - m1, 0), t1 - m0)
                    _convolve(f, kern, g, m0, m1, t0, t1)
                for m in range(m0, m1 + 1):
                    f[m] = 0.0
                if t0 > t1:
                    m0, m1 = 1, 0
                    break
                for j in range(t0, t1 + 1):
                    f[j] = g[j]
                m0, m1 = t0, t1
            for m in range(m0, m1 + 1):
                f[m] = 0.0
            if dropped <= _PRUNE_REL * absorbed:
                break
        out[i] = absorbed
    return out


def _log_factorials(nmax: int, pad: int) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """``log x!`` at ``off + x``: ``+inf`` for ``x < 0`` so that impossible moves get
    probability 0 without masks, and a finite twin for factorials with a plus sign."""
    off = nmax + pad
    lfx = np.full(2 * off + nmax + 1, np.inf)
    lfx[off : off + nmax + 1] = special.gammaln(np.arange(nmax + 1, dtype=np.float64) + 1.0)
    return lfx, np.where(np.isinf(lfx), 0.0, lfx), off


def _poisson_rates(pmf: NDArray[np.float64], n: NDArray[np.int64]) -> NDArray[np.float64]:
    """Rates ``n p_k`` and remaining rates ``n P(category >= k)`` of the Poisson view, with
    their logs (floored: log 0 would turn 0 * log 0 into NaN), stacked as (4, T, K)."""
    tail = np.cumsum(pmf[:, ::-1], axis=1)[:, ::-1]
    scale = n[:, None] / tail[:, :1]
    lam, rest = scale * pmf, scale * tail
    with np.errstate(divide="ignore"):
        logs = [np.maximum(np.log(v), _LOG_TINY) for v in (lam, rest)]
    return np.stack([lam, rest, *logs])


def _blocks(key: NDArray[np.int64], w: NDArray[np.int64]) -> list[tuple[NDArray[np.intp], int]]:
    """Rows grouped by ``key``, split so that a (rows, w, w) array stays within budget."""
    order = np.argsort(key, kind="stable")
    out = []
    for grp in np.split(order, np.flatnonzero(np.diff(key[order])) + 1):
        width = int(w[grp].max())
        size = int(np.clip(_BUDGET // (width * width), 1, _MAX_ROWS))
        out += [(grp[s : s + size], width) for s in range(0, grp.size, size)]
    return out


def _bucket(w: NDArray[np.int64]) -> NDArray[np.int64]:
    """Round widths up to 8 steps per octave: <= 12.5 % padding, few distinct groups."""
    step = np.left_shift(1, np.maximum(np.floor(np.log2(w)).astype(np.int64) - 3, 0))
    return -(-w // step) * step


def _one_sided(
    n: NDArray[np.int64], pmf: NDArray[np.float64], hi: NDArray[np.int64]
) -> NDArray[np.float64]:
    """P(m_k >= hi_k for some interior k), rows in absolute state coordinates 0..n.

    With one boundary, every state below it is alive, so the band is as wide as ``n``;
    instead of binomial tails, the Poisson convolution is carried over all targets up to
    ``n`` and the mass beyond the boundary is absorbed with its weight
    ``Pois(n - m; rest) / Pois(n; n)``: a sum of positive terms, no tails needed.
    """
    lam, rest, llam, lrest = _poisson_rates(pmf, n)
    w = _bucket(n + 1)
    lfx, _, off = _log_factorials(int(n.max()), 2 * int(w.max()) + 4)
    res = np.empty(n.size)
    for b, wb in _blocks(w, w):
        res[b] = _one_sided_block(n[b], lam[b], llam[b], rest[b], lrest[b], hi[b], wb, lfx, off)
    return res


def _one_sided_block(
    n: NDArray[np.int64],
    lam: NDArray[np.float64],
    llam: NDArray[np.float64],
    rest: NDArray[np.float64],
    lrest: NDArray[np.float64],
    hi: NDArray[np.int64],
    w: int,
    lfx: NDArray[np.float64],
    off: int,
) -> NDArray[np.float64]:
    """One block of :func:`_one_sided`; column ``j`` is the state ``m = j``."""
    t, steps = hi.shape
    cols = np.arange(w)
    nc = n[:, None]
    lpn = n * np.log(n) - n - lfx[off + n]  # log Pois(n; n)
    f = np.zeros((t, w))
    f[:, 0] = 1.0
    absorbed = np.zeros(t)
    for s in range(steps):
        live = np.flatnonzero(f.any(axis=0))
        if live.size == 0:
            break
        i1 = int(live[-1]) + 1
        # new[j] = sum_{i < i1} f[i] Pois(j - i; lam) via a sliding window over the kernel.
        kern = np.zeros((t, w + i1 - 1))
        kern[:, i1 - 1 :] = np.exp(cols * llam[:, s, None] - lam[:, s, None] - lfx[off + cols])
        view = sliding_window_view(kern, w, axis=1)[:, ::-1, :]  # view[t, i, j]
        g = np.zeros((t, w))
        # Source chunks reach only targets j >= c0: a few chunks skip most of the zero
        # lower triangle of the transition.
        chunk = int(np.clip(-(-i1 // 4), 16, max(16, _BUDGET // (t * w))))
        for c0 in range(0, i1, chunk):
            c1 = min(c0 + chunk, i1)
            g[:, c0:] += np.matmul(f[:, None, c0:c1], view[:, c0:c1, c0:])[:, 0, :]
        his = hi[:, s, None]
        h0 = max(int(his.min()), 0)
        r = nc - cols[h0:]
        lw = r * lrest[:, s + 1, None] - (rest[:, s + 1] + lpn)[:, None] - lfx[off + r]
        out = g[:, h0:] * np.exp(lw) * (cols[h0:] >= his)
        absorbed += out.sum(axis=1)
        f = g * (cols < his)
    return absorbed


def _two_sided(
    n: NDArray[np.int64], pmf: NDArray[np.float64], lo: NDArray[np.int64], hi: NDArray[np.int64]
) -> NDArray[np.float64]:
    """P(m_k <= lo_k or m_k >= hi_k for some interior k), by the banded recursion."""
    # Binomial view (band exits): q = p_k / P(category >= k), with 1 - q from the tail sums
    # so that it stays accurate when q is close to 1.
    tail = np.cumsum(pmf[:, ::-1], axis=1)[:, ::-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.where(tail[:, :-1] > 0, pmf[:, :-1] / tail[:, :-1], 0.0).clip(0.0, 1.0)
        q1 = np.where(tail[:, :-1] > 0, tail[:, 1:] / tail[:, :-1], 1.0).clip(0.0, 1.0)
        lq, l1q = (np.maximum(np.log(v), _LOG_TINY) for v in (q, q1))
    lam, rest, llam, lrest = _poisson_rates(pmf, n)
    par = np.stack([q, q1, lq, l1q, llam[:, :-1], lrest[:, :-1], lam[:, :-1], rest[:, :-1]])
    w = _bucket(np.maximum(np.clip(hi - lo - 1, 0, None).max(axis=1), 1))
    lfx, lfp, off = _log_factorials(int(n.max()), 2 * int(w.max()) + 4)
    res = np.empty(n.size)
    for b, wb in _blocks(w, w):
        res[b] = _absorbed(n[b], par[:, b], lo[b], hi[b], wb, (lfx, lfp, off))
    return res


def _absorbed(
    n: NDArray[np.int64],
    par: NDArray[np.float64],
    lo: NDArray[np.int64],
    hi: NDArray[np.int64],
    w: int,
    tables: tuple[NDArray[np.float64], NDArray[np.float64], int],
) -> NDArray[np.float64]:
    """Run the banded recursion for one block of rows whose bands are at most ``w`` wide.

    Column ``i`` of row ``t`` stands for the state ``m = base[t] + i``.  The surviving mass
    is kept as the Poisson-process probability ``f(m)`` because a Poisson step is a
    convolution with one kernel per row, which a sliding-window view turns into a batched
    matrix product with no per-entry arithmetic; the multinomial mass is
    ``f(m) Pois(n - m; rest) / Pois(n; n)``.  ``lfx`` holds ``log x!`` at ``off + x`` and
    ``+inf`` for ``x < 0``, so impossible moves get probability 0 without masks (``lfp``
    is its finite twin for factorials with a plus sign); garbage in padded columns stays
    finite and meets zero mass.
    """
    lfx, lfp, off = tables
    t, steps = lo.shape
    q, q1, lq, l1q, llam, lrest, lam, rest = par
    cols = np.arange(w)
    rows = np.arange(t)
    nc = n[:, None]
    lpn = n * np.log(n) - n - lfx[off + n]  # log Pois(n; n)
    f = np.zeros((t, w))
    f[:, 0] = 1.0
    base = np.zeros(t, dtype=np.int64)
    width = np.ones(t, dtype=np.int64)
    absorbed = np.zeros(t)
    for s in range(steps):
        live = np.flatnonzero(f.any(axis=0))
        if live.size == 0:
            break
        i0, i1 = int(live[0]), int(live[-1]) + 1
        m = base[:, None] + cols[i0:i1]
        lqs, l1qs, his, los = lq[:, s, None], l1q[:, s, None], hi[:, s, None], lo[:, s, None]
        r = nc - m
        ms = f[:, i0:i1] * np.exp(
            r * lrest[:, s, None] - (rest[:, s] + lpn)[:, None] - lfx[off + r]
        )
        tails = np.zeros_like(ms)
        up = his[:, 0] <= n
        if up.any():
            # U(m) = P(m + X >= hi) grows with m by (1 - q) b(hi - m - 1; n - m - 1, q).
            a = np.where(up, np.maximum(his[:, 0] - m[:, 0], 1), 1)
            u0 = special.betainc(a, np.where(up, n - his[:, 0] + 1, 1), q[:, s]) * up
            x = his - m - 1
            inc = (
                lfp[off + r - 1]
                - lfx[off + x]
                - lfx[off + nc - his]
                + x * lqs
                + (nc - his + 1) * l1qs
            )
            inc = np.exp(np.minimum(inc, 0.0)) * up[:, None]
            tails[:, 0] += u0
            tails[:, 1:] += u0[:, None] + np.cumsum(inc[:, :-1], axis=1)
        if (los >= m[:, :1]).any():
            # L(m) = P(m + X <= lo) grows as m falls by (1 - q) b(lo - m + 1; n - m, q),
            # starting from the top live state of each row.
            itop = np.clip(width - 1 - i0, 0, i1 - i0 - 1)
            mt = m[rows, itop]
            jj, rr = los[:, 0] - mt, n - mt
            mid = (jj >= 0) & (jj < rr)
            lt = special.betainc(np.where(mid, rr - jj, 1), np.where(mid, jj + 1, 1), q1[:, s])
            lt = np.where(mid, lt, (jj >= rr).astype(np.float64))
            x = los - m + 1
            inc = (
                lfp[off + r] - lfx[off + x] - lfx[off + nc - los - 1] + x * lqs + (nc - los) * l1qs
            )
            inc = np.exp(np.minimum(inc, 0.0)) * (cols[i0:i1] <= itop[:, None] + i0)
            cl = np.cumsum(inc[:, ::-1], axis=1)[:, ::-1]
            tails[:, -1] += lt
            tails[:, :-1] += lt[:, None] + cl[:, 1:]
        absorbed += np.einsum("ij,ij->i", ms, tails)
        # Poisson step into the next band: new[j] = sum_i f[i] Pois(shift + j - i; lam), for
        # j < tw and i0 <= i < i1, i.e. kernel offsets y = j - i in [1 - i1, tw - 1 - i0].
        nbase = los[:, 0] + 1
        nwidth = np.clip(his[:, 0] - nbase, 0, w)
        tw = int(nwidth.max())
        if tw == 0:
            break
        shift = nbase - base
        ya = max(1 - i1, -int(shift.max()))  # below ya every kernel entry is 0
        kern = np.zeros((t, tw + i1 - i0 - 1))
        x = shift[:, None] + np.arange(ya, tw - i0)
        kern[:, ya + i1 - 1 :] = np.exp(x * llam[:, s, None] - lam[:, s, None] - lfx[off + x])
        view = sliding_window_view(kern, tw, axis=1)[:, ::-1, :]  # view[t, i - i0, j]
        new = np.zeros((t, w))
        chunk = max(1, _BUDGET // (t * tw))
        for c0 in range(0, i1 - i0, chunk):
            c1 = min(c0 + chunk, i1 - i0)
            new[:, :tw] += np.matmul(f[:, None, i0 + c0 : i0 + c1], view[:, c0:c1])[:, 0, :]
        new *= cols < nwidth[:, None]
        f, base, width = new, nbase, nwidth
    return absorbed


# ------------------------------------------------------------------ order-invariant tests
_STATISTICS = ("prob", "llr", "chisq")
#: Relative slack of "at least as extreme" (the reference enumeration's convention).
_REL_TIE = 1e-7
_ABS_TIE = 1e-12
#: Outcomes summed exactly at most per sample size; beyond, Monte Carlo. C(n + 6, 6) for
#: K = 7: every n <= 100 is exact (1,705,904,746 outcomes at n = 100, which the pruned
#: enumeration of :func:`multinomial_test` sums in a few milliseconds).
MAX_OUTCOMES = math.comb(106, 6)


@dataclass(frozen=True)
class MultinomialResult:
    """Result of :func:`multinomial_test` (one test, or arrays of a batch)."""

    statistic: float | NDArray[np.float64]
    pvalue: float | NDArray[np.float64]
    method: str  # "exact" (enumeration) or "monte-carlo"
    standard_error: float | NDArray[np.float64]  # 0 for exact values


# The readable definition: every outcome listed, its statistic computed, the extreme ones
# summed. The compiled kernels below must equal it (tests/test_multinomial.py).
@lru_cache(maxsize=32)
def _outcomes(n: int, k: int) -> NDArray[np.float64]:
    """Every vector of ``k`` non-negative integers summing to ``n`` (stars and bars), as
    floats for the statistics; read-only, shared by every test of that ``n``."""
    bars = np.array(list(itertools.combinations(range(n + k - 1), k - 1)), dtype=np.int64)
    bars = bars.reshape(-1, k - 1)
    ends = np.full((bars.shape[0], 1), -1, np.int64), np.full((bars.shape[0], 1), n + k - 1)
    table = (np.diff(np.hstack([ends[0], bars, ends[1]]), axis=1) - 1).astype(np.float64)
    table.setflags(write=False)
    return table


def _statistics(
    y: NDArray[np.float64], p: NDArray[np.float64], statistic: str
) -> NDArray[np.float64]:
    """The ordering statistic of outcomes ``y`` (M, K) under ``p`` (K,): larger is more extreme."""
    n = y.sum(axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        logp = np.log(p)
        if statistic == "prob":  # minus the log-probability: larger is less likely
            terms = np.where(y > 0, y * logp, 0.0)
            return -(special.gammaln(n[:, 0] + 1) - special.gammaln(y + 1).sum(axis=1)
                     + terms.sum(axis=1))  # fmt: skip
        e = n * p
        if statistic == "llr":
            return 2.0 * np.where(y > 0, y * np.log(y / e), 0.0).sum(axis=1)
        return np.where(e > 0, (y - e) ** 2 / e, np.where(y > 0, np.inf, 0.0)).sum(axis=1)


def _extreme(
    s: NDArray[np.float64], s_obs: NDArray[np.float64], statistic: str
) -> NDArray[np.bool_]:
    """``s`` at least as extreme as ``s_obs``, ties within the reference's slack."""
    if statistic == "prob":  # P(y) <= P(x) (1 + 1e-7): -log P(y) >= -log P(x) - log(1 + 1e-7)
        return s >= s_obs - np.log1p(_REL_TIE)
    return s >= s_obs * (1.0 - _REL_TIE) - _ABS_TIE


def _multinomial_reference(
    counts: NDArray[np.int64], pmf: NDArray[np.float64], statistic: str
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Statistic and exact p-value per row by listing every outcome (slow; for the tests)."""
    stat, pval = np.empty(len(counts)), np.empty(len(counts))
    for i, (x, p) in enumerate(zip(counts, pmf, strict=True)):
        table = _outcomes(int(x.sum()), x.size)
        s_obs = _statistics(x.astype(np.float64)[None, :], p, statistic)
        minus_logp = _statistics(table, p, "prob")
        s = minus_logp if statistic == "prob" else _statistics(table, p, statistic)
        pval[i] = min(1.0, float(np.exp(-minus_logp)[_extreme(s, s_obs, statistic)].sum()))
        stat[i] = float(np.exp(-s_obs[0])) if statistic == "prob" else float(s_obs[0])
    return stat, pval


# The compiled kernels. An outcome's statistic is a sum over categories of one term per
# category, ``s_k(y_k)``, so per row a table of ``s_k(y)`` and of the log-probability terms
# ``y log p_k - log y!`` for y = 0..n is all they need.
@nb.njit(cache=True, nogil=True)
def _mn_prepare(
    x: NDArray[np.int64],
    p: NDArray[np.float64],
    kind: int,
    lg: NDArray[np.float64],
    s: NDArray[np.float64],
    lp: NDArray[np.float64],
    pa: NDArray[np.float64],
    order: NDArray[np.int64],
) -> tuple[int, int, float, float, bool]:
    """Tables of one row over its categories of positive probability, sorted by ``p``
    ascending (fewest straddling subtrees first): ``s[j, y]``, ``lp[j, y]``, ``pa[j]``
    (the normalised pmf); ``order`` is work space. Returns (categories, n, observed
    statistic sum, observed log-term sum, impossible: a count in a category of
    probability 0)."""
    n = 0
    tot = 0.0
    for k in range(x.size):
        n += x[k]
        tot += p[k]
    for k in range(x.size):  # insertion sort: np.argsort allocates, 1 us a row
        v, j = p[k], k
        while j > 0 and p[order[j - 1]] > v:
            order[j] = order[j - 1]
            j -= 1
        order[j] = k
    m = 0
    s_obs = 0.0
    l_obs = 0.0
    impossible = False
    for kk in range(x.size):
        k = order[kk]
        q = p[k] / tot
        if q <= 0.0:
            if x[k] > 0:
                impossible = True
            continue
        pa[m] = q
        lq = math.log(q)
        e = n * q
        for y in range(n + 1):
            lp[m, y] = y * lq - lg[y]
            if kind == 0:
                s[m, y] = -lp[m, y]
            elif kind == 1:
                s[m, y] = 2.0 * y * math.log(y / e) if y > 0 else 0.0
            else:
                s[m, y] = (y - e) * (y - e) / e
        s_obs += s[m, x[k]]
        l_obs += lp[m, x[k]]
        m += 1
    return m, n, s_obs, l_obs, impossible


@nb.njit(cache=True, nogil=True)
def _mn_threshold(kind: int, s_obs: float) -> float:
    """Smallest statistic sum counted as at least as extreme (the reference's ties)."""
    if kind == 0:  # -log P(y) >= -log P(x) - log(1 + 1e-7)
        return s_obs - math.log1p(_REL_TIE)
    return s_obs * (1.0 - _REL_TIE) - _ABS_TIE


@nb.njit(cache=True, nogil=True, inline="always")
def _mn_below(
    s: NDArray[np.float64], t: NDArray[np.float64], j: int, r: int, m: int, thr: float
) -> tuple[int, int]:
    """The interval [a, b] where ``f(y) = s[j, y] + t[j + 1, r - y] < thr`` (a > b: none),
    for ``f`` convex on 0..r with minimum at ``m``: two binary searches."""
    if s[j, m] + t[j + 1, r - m] >= thr:
        return 1, 0
    lo, hi = 0, m
    while lo < hi:
        mid = (lo + hi) // 2
        if s[j, mid] + t[j + 1, r - mid] < thr:
            hi = mid
        else:
            lo = mid + 1
    a = lo
    lo, hi = m, r
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if s[j, mid] + t[j + 1, r - mid] < thr:
            lo = mid
        else:
            hi = mid - 1
    return a, lo


@nb.njit(cache=True, nogil=True)
def _mn_binomial_row(
    low: NDArray[np.float64],
    up: NDArray[np.float64],
    lg: NDArray[np.float64],
    pa: NDArray[np.float64],
    tot: NDArray[np.float64],
    j: int,
    r: int,
) -> None:
    """Cumulative sums from below and from above of Binomial(r, pa[j] / tot[j]): the
    shares of a subtree's mass falling to each count of category j. Terms by the ratio
    recurrence outward from the mode (one exp per row)."""
    q, q1 = pa[j] / tot[j], tot[j + 1] / tot[j]
    ratio = q / q1
    mode = min(r, int((r + 1) * q))
    tm = math.exp(lg[r] - lg[mode] - lg[r - mode] + mode * math.log(q) + (r - mode) * math.log(q1))
    t = tm
    up[j, r, mode] = tm
    for y in range(mode, r):
        t *= (r - y) / (y + 1.0) * ratio
        up[j, r, y + 1] = t
    t = tm
    for y in range(mode, 0, -1):
        t *= y / ((r - y + 1.0) * ratio)
        up[j, r, y - 1] = t
    acc = 0.0
    for y in range(r + 1):
        acc += up[j, r, y]
        low[j, r, y] = acc
    acc = 0.0
    for y in range(r, -1, -1):
        acc += up[j, r, y]
        up[j, r, y] = acc


@nb.njit(cache=True, nogil=True)
def _mn_exact(
    counts: NDArray[np.int64],
    pmf: NDArray[np.float64],
    kind: int,
    stat: NDArray[np.float64],
    pval: NDArray[np.float64],
) -> None:
    """Exact p-values of every row by a pruned enumeration of the outcomes.

    The outcomes of a row form a tree: depth j fixes the count of category j, a node at
    depth j with ``r`` draws left holds every outcome with that prefix, and its mass is
    ``n! / (prod y_k! r!) prod p_k^y_k T_j^r`` (``T_j`` the probability of categories
    >= j). ``mn[j, r]`` and ``mx[j, r]`` are the least and largest statistic sum of the
    categories >= j over the compositions of ``r`` (a dynamic programme): a child whose
    least sum reaches the threshold is extreme as a whole (its mass is added), one whose
    largest does not is not (skipped), only the others are opened. Each term ``s_k`` is
    convex in its count and so are ``mn`` and ``mx`` in ``r`` (an infimal convolution
    of convex terms; a maximum at a vertex), so the children of each kind form
    intervals, found by binary search, and the mass of the wholly extreme ones is read
    from cumulative binomial sums. Every added mass is positive: tiny p-values keep their
    relative accuracy. A row of n outcomes visits about ``n^3.5 / 50`` nodes instead of
    ``C(n + 6, 6)`` outcomes (n = 100: ~30,000 instead of 1.7e9).
    """
    t_rows, k_all = counts.shape
    nmax = 0
    for i in range(t_rows):
        n = 0
        for k in range(k_all):
            n += counts[i, k]
        nmax = max(nmax, n)
    w = nmax + 1
    lg = np.empty(w)
    for y in range(w):
        lg[y] = math.lgamma(y + 1.0)
    s, lp = np.empty((k_all, w)), np.empty((k_all, w))
    tail, mn, mx = np.empty((k_all, w)), np.empty((k_all, w)), np.empty((k_all, w))
    amn, amx = np.zeros((k_all, w), np.int64), np.zeros((k_all, w), np.int64)
    low, up = np.empty((k_all, w, w)), np.empty((k_all, w, w))
    done = np.zeros((k_all, w), np.bool_)
    pa, tot = np.empty(k_all), np.empty(k_all + 1)
    order, rem = np.empty(k_all, np.int64), np.empty(k_all, np.int64)
    cur, end1 = np.empty(k_all, np.int64), np.empty(k_all, np.int64)
    beg2, end2 = np.empty(k_all, np.int64), np.empty(k_all, np.int64)
    ssum, lsum = np.empty(k_all), np.empty(k_all)
    for i in range(t_rows):
        m, n, s_obs, l_obs, impossible = _mn_prepare(counts[i], pmf[i], kind, lg, s, lp, pa, order)
        if kind == 0:
            stat[i] = 0.0 if impossible else math.exp(lg[n] + l_obs)
        else:
            stat[i] = np.inf if impossible else s_obs
        if impossible:
            pval[i] = 0.0
            continue
        if m == 1:
            pval[i] = 1.0
            continue
        thr = _mn_threshold(kind, s_obs)
        tot[m] = 0.0
        for j in range(m - 1, -1, -1):
            tot[j] = tot[j + 1] + pa[j]
        for j in range(m):
            lt = math.log(tot[j])
            for r in range(n + 1):
                tail[j, r] = r * lt - lg[r]
                done[j, r] = False
        for r in range(n + 1):
            mn[m - 1, r] = s[m - 1, r]
            mx[m - 1, r] = s[m - 1, r]
        for j in range(m - 2, -1, -1):
            for r in range(n + 1):
                vmin, vmax, wmin = np.inf, -np.inf, np.inf
                imin, iw = 0, 0
                for y in range(r + 1):
                    v = s[j, y] + mn[j + 1, r - y]
                    if v < vmin:
                        vmin, imin = v, y
                    v = s[j, y] + mx[j + 1, r - y]
                    vmax = max(vmax, v)
                    if v < wmin:
                        wmin, iw = v, y
                mn[j, r], mx[j, r], amn[j, r], amx[j, r] = vmin, vmax, imin, iw
        lgn = lg[n]
        acc = 0.0
        d = 0
        rem[0], ssum[0], lsum[0] = n, 0.0, 0.0
        enter = True
        while d >= 0:
            if enter:  # a node that straddles the threshold (or the root)
                enter = False
                r = rem[d]
                a, b = _mn_below(s, mn, d, r, amn[d, r], thr - ssum[d])
                if a > b:  # everything extreme (the root, or a rounding tie)
                    acc += math.exp(lsum[d] + lgn + tail[d, r])
                    d -= 1
                    continue
                if a > 0 or b < r:
                    if not done[d, r]:
                        _mn_binomial_row(low, up, lg, pa, tot, d, r)
                        done[d, r] = True
                    part = (low[d, r, a - 1] if a > 0 else 0.0) + (
                        up[d, r, b + 1] if b < r else 0.0
                    )
                    acc += math.exp(lsum[d] + lgn + tail[d, r]) * part
                if d == m - 2:  # the children are single outcomes: all decided
                    d -= 1
                    continue
                c, e = _mn_below(s, mx, d, r, amx[d, r], thr - ssum[d])
                cur[d] = a - 1
                if c > e:
                    end1[d], beg2[d], end2[d] = b, r + 1, r
                else:
                    end1[d], beg2[d], end2[d] = max(c, a) - 1, min(e, b) + 1, b
            y = cur[d] + 1
            if y > end1[d]:
                y = max(y, beg2[d])
                if y > end2[d]:
                    d -= 1
                    continue
            cur[d] = y
            rem[d + 1] = rem[d] - y
            ssum[d + 1] = ssum[d] + s[d, y]
            lsum[d + 1] = lsum[d] + lp[d, y]
            d += 1
            enter = True
        pval[i] = min(acc, 1.0)


@nb.njit(cache=True, nogil=True)
def _mn_monte_carlo(
    counts: NDArray[np.int64],
    pmf: NDArray[np.float64],
    kind: int,
    n_resamples: int,
    gen: np.random.Generator,
    stat: NDArray[np.float64],
    pval: NDArray[np.float64],
    err: NDArray[np.float64],
) -> None:
    """Monte Carlo p-values: ``n_resamples`` multinomial draws per row (sequential
    binomials from ``gen``, which they advance), the share at least as extreme."""
    t_rows, k_all = counts.shape
    for i in range(t_rows):
        n = 0
        for k in range(k_all):
            n += counts[i, k]
        lg = np.empty(n + 1)
        for y in range(n + 1):
            lg[y] = math.lgamma(y + 1.0)
        s, lp = np.empty((k_all, n + 1)), np.empty((k_all, n + 1))
        pa, order = np.empty(k_all), np.empty(k_all, np.int64)
        m, n, s_obs, l_obs, impossible = _mn_prepare(counts[i], pmf[i], kind, lg, s, lp, pa, order)
        if kind == 0:
            stat[i] = 0.0 if impossible else math.exp(lg[n] + l_obs)
        else:
            stat[i] = np.inf if impossible else s_obs
        if impossible or m == 1:
            pval[i], err[i] = (0.0 if impossible else 1.0), 0.0
            continue
        thr = _mn_threshold(kind, s_obs)
        cond = np.empty(m)
        rest = 1.0
        for j in range(m):
            cond[j] = min(1.0, pa[j] / rest) if rest > 0 else 1.0
            rest -= pa[j]
        hits = 0
        for _ in range(n_resamples):
            r = n
            v = 0.0
            for j in range(m - 1):
                y = gen.binomial(r, cond[j]) if r > 0 else 0
                v += s[j, y]
                r -= y
            v += s[m - 1, r]
            if v >= thr:
                hits += 1
        pv = hits / n_resamples
        pval[i] = pv
        err[i] = math.sqrt(max(pv * (1.0 - pv), 1.0 / n_resamples) / n_resamples)


def multinomial_test(
    counts: ArrayLike,
    pmf: ArrayLike,
    *,
    statistic: str = "prob",
    max_outcomes: int = MAX_OUTCOMES,
    n_resamples: int = 100_000,
    rng: np.random.Generator | None = None,
) -> MultinomialResult:
    """Goodness of fit of counts to a discrete pmf, independent of the categories' order.

    The KS test orders the categories; actions have no natural order, so its decisions
    change with an arbitrary relabelling. These tests rank outcomes by a symmetric
    statistic: ``"prob"`` the exact multinomial test (outcomes no more probable than the
    observed one), ``"llr"`` the likelihood-ratio statistic G = 2 sum x ln(x / (n p)),
    ``"chisq"`` Pearson's X^2. The p-value is exact, the sum of the probabilities of
    every outcome of the same n at least as extreme, while there are at most
    ``max_outcomes`` of them; beyond, a Monte Carlo value from ``n_resamples`` draws with
    its standard error.

    Parameters
    ----------
    counts : array_like of int, shape (K,) or (T, K)
        Observed counts (a batch: one test per row); every row needs ``n >= 1``.
    pmf : array_like, shape (K,) or (T, K)
        The null distribution (entries >= 0, summing to 1 within ``PMF_SUM_TOL``; it is
        normalised).
    statistic : {"prob", "llr", "chisq"}
        The ordering of the outcomes.
    max_outcomes : int
        Largest number of outcomes, ``C(n + K - 1, K - 1)``, of a sample size whose
        p-value is exact (the default makes every ``n <= 100`` exact for K = 7).
    n_resamples : int
        Monte Carlo draws per test where the outcomes are more.
    rng : numpy.random.Generator, optional
        The Monte Carlo stream: the draws advance it, so the same generator state gives
        the same p-values (default a fresh, unseeded one). Unused when every test is
        exact.

    Returns
    -------
    MultinomialResult
        ``statistic`` (the probability of the observed outcome for ``"prob"``, G or X^2
        otherwise), ``pvalue``, ``method`` (``"exact"``, or ``"monte-carlo"`` if any
        test is) and ``standard_error`` (0 for exact p-values); floats for one test,
        arrays for a batch.

    Raises
    ------
    ValueError
        On a bad statistic, counts or pmf (as :func:`discrete_ks`), or
        ``max_outcomes``/``n_resamples`` below 1.
    TypeError
        If ``rng`` is not a :class:`numpy.random.Generator`.

    Notes
    -----
    "At least as extreme" follows the reference enumeration (tests/data/README.md):
    ``P(y) <= P(x) (1 + 1e-7)`` for ``"prob"``, ``G(y) >= G(x) (1 - 1e-7) - 1e-12`` and
    likewise for X^2, so that ties up to rounding count. Categories of probability 0
    take no draws; a count in one makes the outcome impossible (p-value 0).

    The exact value is summed by a compiled, pruned enumeration: the outcomes form a
    tree over the categories, and a subtree whose least (largest) statistic already is
    (is not) extreme is added whole (skipped), its mass a binomial term; each statistic
    is a sum of convex per-category terms, so these subtrees come in intervals found by
    binary search. It visits a small fraction of the outcomes (for n = 100, K = 7 about
    30,000 nodes of 1.7e9 outcomes, a few ms), and every term is positive, so tiny
    p-values keep their relative accuracy. The Monte Carlo draws are made in compiled
    code from ``rng`` itself.

    References
    ----------
    .. [1] Read, T. R. C. and Cressie, N. A. C. (1988). Goodness-of-Fit Statistics for
           Discrete Multivariate Data. Springer.
    .. [2] Tate, M. W. and Hyer, L. A. (1973). Inaccuracy of the X^2 test of goodness of fit
           when expected frequencies are small. JASA 68, 836-841.

    Examples
    --------
    >>> from trafficval.stats import multinomial_test
    >>> res = multinomial_test([3, 0, 0, 0, 0, 0, 0], [1 / 7] * 7)
    >>> round(res.pvalue, 8)  # the seven one-category outcomes: 7 (1/7)^3
    0.02040816
    """
    if statistic not in _STATISTICS:
        raise ValueError(f"statistic must be one of {_STATISTICS}, got {statistic!r}")
    if max_outcomes < 1 or n_resamples < 1:
        raise ValueError("max_outcomes and n_resamples must be >= 1")
    if rng is not None and not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    c_in = np.asarray(counts)
    single = c_in.ndim == 1
    c, p = _validate(np.atleast_2d(c_in), pmf)
    t, k = c.shape
    kind = _STATISTICS.index(statistic)
    n_all = c.sum(axis=1)
    sizes, inv = np.unique(n_all, return_inverse=True)
    small = np.array([math.comb(int(v) + k - 1, k - 1) <= max_outcomes for v in sizes])
    exact = small[inv.ravel()]
    stat, pval, err = np.empty(t), np.empty(t), np.zeros(t)
    parts = [(np.flatnonzero(exact), True), (np.flatnonzero(~exact), False)]
    for rows, is_exact in parts:
        if rows.size == 0:
            continue
        cs, ps = np.ascontiguousarray(c[rows]), np.ascontiguousarray(p[rows])
        st, pv, se = np.empty(rows.size), np.empty(rows.size), np.zeros(rows.size)
        if is_exact:
            _mn_exact(cs, ps, kind, st, pv)
        else:
            gen = rng if rng is not None else np.random.default_rng()
            _mn_monte_carlo(cs, ps, kind, int(n_resamples), gen, st, pv, se)
        stat[rows], pval[rows], err[rows] = st, pv, se
    method = "exact" if exact.all() else "monte-carlo"
    if single:
        return MultinomialResult(float(stat[0]), float(pval[0]), method, float(err[0]))
    return MultinomialResult(stat, pval, method, err)
