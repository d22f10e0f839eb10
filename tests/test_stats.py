"""Tests of the exact discrete Kolmogorov–Smirnov test (trafficval.stats).

The oracles in tests/data/oracles (exact enumeration for n <= 8, an exact recursion
for n up to 716) are the main reference.  Independent checks back them up where they
cannot be trusted in relative terms (tiny p-values), and where they do not reach
(n = 10,000): full enumeration written here, an unbanded binomial recursion written
here, 40-digit mpmath values, and binomial tails, which are exact for K = 2.
"""

from __future__ import annotations

import csv
import dataclasses
import doctest
import gzip
import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import stats as sps

import trafficval.stats as ks_module
from trafficval.stats import (
    TOL,
    DiscreteKSResult,
    discrete_ks,
    discrete_ks_batch,
    discrete_ks_sf,
)

# (oracle column, alternative, method)
PVALUE_COLUMNS = [
    ("p_two_sided", "two-sided", "exact"),
    ("p_greater", "greater", "exact"),
    ("p_less", "less", "exact"),
    ("p_conover", "two-sided", "conover"),
]
# Large-file references that are cancellation-limited: the oracle's recursion computes
# 1 - P(inside), so its absolute error is ~1e-15 and values below ~1e-9 carry no relative
# accuracy (case 7 even gives -1.55e-15).  They are checked absolutely against the oracle
# and relatively against the 40-digit values below and the unbanded recursion here.
CANCELLATION_LIMITED = {
    (3, "p_less"),
    (7, "p_two_sided"),
    (7, "p_greater"),
    (7, "p_conover"),
    (20, "p_two_sided"),
    (20, "p_less"),
    (20, "p_conover"),
}
# Direct (unbanded) absorbing recursion in mpmath with 40 significant digits, pmf read
# from the CSV as exact decimals: (case, alternative) -> P.
MPMATH_40 = {
    (3, "less"): 4.1452091157239e-10,
    (3, "two-sided"): 1.89103217515161e-8,
    (7, "two-sided"): 5.16588236905549e-65,
    (7, "greater"): 5.16588236905549e-65,
    (20, "two-sided"): 1.00619168502265e-17,
    (20, "less"): 1.00619168502265e-17,
    (29, "less"): 3.3887055502413e-6,
}


# ----------------------------------------------------------------------------- helpers


@pytest.fixture(scope="module")
def oracles(oracle_dir: Path) -> dict[str, list[dict[str, Any]]]:
    files = {
        "small": oracle_dir / "discrete_ks_small.csv.gz",
        "large": oracle_dir / "discrete_ks_large.csv",
    }
    out: dict[str, list[dict[str, Any]]] = {}
    for name, path in files.items():
        opener = gzip.open if path.suffix == ".gz" else open
        with opener(path, "rt", newline="") as fh:
            rows = list(csv.DictReader(fh))
        for r in rows:
            r["counts_arr"] = np.array([int(x) for x in r["counts"].split(";")])
            r["pmf_arr"] = np.array([float(x) for x in r["pmf"].split(";")])
        out[name] = rows
    assert len(out["small"]) == 300 and len(out["large"]) == 30  # as the oracles' README says
    return out


def stats_of(counts: np.ndarray, pmf: np.ndarray) -> tuple[float, float, float]:
    dev = np.cumsum(counts) / counts.sum() - np.cumsum(pmf)
    dp, dm = max(0.0, float(dev.max())), max(0.0, float((-dev).max()))
    return max(dp, dm), dp, dm


def close(got: float, ref: float, relative: bool) -> bool:
    """The oracle tolerance: absolute 1e-9, and relative 1e-6 below 1e-3."""
    if abs(got - ref) > 1e-9:
        return False
    return not (relative and ref < 1e-3) or abs(got - ref) <= 1e-6 * abs(ref)


def enumerate_pvalues(counts: np.ndarray, pmf: np.ndarray) -> dict[str, float]:
    """Every multinomial outcome, with the oracle's reach-within-TOL convention."""
    n, k = int(counts.sum()), len(pmf)
    d, dp, dm = stats_of(counts, pmf)
    out = dict.fromkeys(("two", "greater", "less", "plus_at_d", "minus_at_d"), 0.0)
    for cut in itertools.combinations(range(n + k - 1), k - 1):  # stars and bars
        edges = (-1, *cut, n + k - 1)
        y = np.array([edges[i + 1] - edges[i] - 1 for i in range(k)])
        prob = math.factorial(n) * math.prod(
            pmf[i] ** y[i] / math.factorial(int(y[i])) for i in range(k)
        )
        yd, yp, ym = stats_of(y, pmf)
        out["two"] += prob * (yd >= d - TOL)
        out["greater"] += prob * (yp >= dp - TOL)
        out["less"] += prob * (ym >= dm - TOL)
        out["plus_at_d"] += prob * (yp >= d - TOL)
        out["minus_at_d"] += prob * (ym >= d - TOL)
    for key, stat in (("two", d), ("greater", dp), ("less", dm)):
        if stat <= TOL:
            out[key] = 1.0
    if d <= TOL:
        out["plus_at_d"] = out["minus_at_d"] = 1.0
    out["conover"] = min(1.0, out["plus_at_d"] + out["minus_at_d"])
    return out


def chain_tail(counts: np.ndarray, pmf: np.ndarray, d: float, up: bool, low: bool) -> float:
    """Unbanded absorbing recursion: full (n+1)^2 binomial transitions, no Poisson view,
    no tail recurrences; every term positive, so relatively accurate for tiny values."""
    n, h = int(counts.sum()), np.cumsum(pmf)
    if d <= TOL:
        return 1.0
    tail = np.cumsum(pmf[::-1])[::-1]
    m = np.arange(n + 1)
    mass = np.zeros(n + 1)
    mass[0] = 1.0
    absorbed = 0.0
    for k in range(len(pmf) - 1):
        q = min(1.0, pmf[k] / tail[k]) if tail[k] > 0 else 0.0
        trans = sps.binom.pmf(m[None, :] - m[:, None], (n - m)[:, None], q)
        new = mass @ trans
        dev = m / n - h[k]
        hit = (up & (dev >= d - TOL)) | (low & (-dev >= d - TOL))
        absorbed += float(new[hit].sum())
        mass = np.where(hit, 0.0, new)
    return absorbed


def chain_pvalue(counts: np.ndarray, pmf: np.ndarray, alternative: str, method: str) -> float:
    d, dp, dm = stats_of(counts, pmf)
    if alternative == "greater":
        return chain_tail(counts, pmf, dp, True, False)
    if alternative == "less":
        return chain_tail(counts, pmf, dm, False, True)
    if method == "exact":
        return chain_tail(counts, pmf, d, True, True)
    return min(
        1.0, chain_tail(counts, pmf, d, True, False) + chain_tail(counts, pmf, d, False, True)
    )


# ----------------------------------------------------------------------------- oracles


@pytest.mark.parametrize("name", ["small", "large"])
@pytest.mark.parametrize(("column", "alternative", "method"), PVALUE_COLUMNS)
def test_oracle_pvalues(
    oracles: dict[str, list[dict[str, Any]]], name: str, column: str, alternative: str, method: str
) -> None:
    rows = oracles[name]
    counts = np.array([r["counts_arr"] for r in rows])
    pmf = np.array([r["pmf_arr"] for r in rows])
    batch = discrete_ks_batch(counts, pmf, alternative=alternative, method=method)
    bad = []
    for i, r in enumerate(rows):
        ref = float(r[column])
        relative = (int(r["case"]), column) not in CANCELLATION_LIMITED or name == "small"
        scalar = discrete_ks(r["counts_arr"], r["pmf_arr"], alternative=alternative, method=method)
        for form, got in (("batch", float(batch.pvalue[i])), ("scalar", scalar.pvalue)):
            if not close(got, ref, relative):
                bad.append((r["case"], form, got, ref))
    assert not bad, f"{name}/{column}: (case, form, got, oracle) {bad[:10]}"


@pytest.mark.parametrize("name", ["small", "large"])
def test_oracle_statistics(oracles: dict[str, list[dict[str, Any]]], name: str) -> None:
    rows = oracles[name]
    batch = discrete_ks_batch(
        np.array([r["counts_arr"] for r in rows]), np.array([r["pmf_arr"] for r in rows])
    )
    for i, r in enumerate(rows):
        scalar = discrete_ks(r["counts_arr"], r["pmf_arr"])
        assert scalar.n == batch.n[i] == int(r["n"])
        for col, attr in (
            ("D", "statistic"),
            ("D_plus", "statistic_plus"),
            ("D_minus", "statistic_minus"),
        ):
            ref = float(r[col])
            assert abs(getattr(scalar, attr) - ref) <= 1e-9, (r["case"], col)
            assert abs(getattr(batch, attr)[i] - ref) <= 1e-9, (r["case"], col)


def test_oracle_tiny_values_against_mpmath(oracles: dict[str, list[dict[str, Any]]]) -> None:
    rows = {int(r["case"]): r for r in oracles["large"]}
    for (case, alternative), ref in MPMATH_40.items():
        r = rows[case]
        got = discrete_ks(r["counts_arr"], r["pmf_arr"], alternative=alternative).pvalue
        assert got == pytest.approx(ref, rel=1e-9), (case, alternative)


def test_oracle_small_pvalues_against_unbanded_recursion(
    oracles: dict[str, list[dict[str, Any]]],
) -> None:
    """Every large-file p-value below 1e-3 (oracle or ours), recomputed independently."""
    checked = 0
    for r in oracles["large"]:
        for column, alternative, method in PVALUE_COLUMNS:
            got = discrete_ks(
                r["counts_arr"], r["pmf_arr"], alternative=alternative, method=method
            ).pvalue
            if min(got, float(r[column])) >= 1e-3:
                continue
            ref = chain_pvalue(r["counts_arr"], r["pmf_arr"], alternative, method)
            assert got == pytest.approx(ref, rel=1e-6, abs=1e-300), (r["case"], column)
            checked += 1
    assert checked >= 10


# ----------------------------------------------------------------------------- README cases

HAND_CASES = [
    # counts, pmf, D, exact two-sided p, P(D+ >= D) or None
    ((3, 0, 0), (1 / 3,) * 3, 2 / 3, 2 / 27, 1 / 27),
    ((3, 0, 0, 0, 0, 0, 0), (1 / 7,) * 7, 6 / 7, 2 / 343, None),
    (
        (6, 0, 0, 0, 0, 0, 0),
        (0.7, 0.1, 0.1, 0.025, 0.025, 0.025, 0.025),
        0.3,
        0.2465361875,
        0.117649,
    ),
    ((0, 0, 0, 0, 0, 0, 4), (0.94, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01), 0.99, 1.0e-8, None),
    ((74, 43, 21, 20, 27, 6, 9), (0.4, 0.2, 0.1, 0.1, 0.1, 0.05, 0.05), 0.03, 0.786975, None),
]


@pytest.mark.parametrize(("counts", "pmf", "d", "p", "p_plus"), HAND_CASES)
def test_hand_checkable_cases(
    counts: tuple[int, ...], pmf: tuple[float, ...], d: float, p: float, p_plus: float | None
) -> None:
    res = discrete_ks(counts, pmf)
    assert res.statistic == pytest.approx(d, abs=1e-12)
    # the README prints the last case to 6 digits
    assert res.pvalue == pytest.approx(p, rel=1e-6 if p > 0.5 else 1e-9)
    if p_plus is not None:
        assert res.statistic_plus == pytest.approx(d, abs=1e-12)
        assert discrete_ks(counts, pmf, alternative="greater").pvalue == pytest.approx(
            p_plus, rel=1e-9
        )


# ----------------------------------------------------------------------------- properties

pmf_strategy = st.lists(
    st.one_of(st.just(0.0), st.floats(0.001, 1.0)), min_size=2, max_size=5
).filter(lambda v: sum(v) > 0)


@st.composite
def small_problems(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    raw = np.array(draw(pmf_strategy))
    pmf = raw / raw.sum()
    counts = np.array(draw(st.lists(st.integers(0, 4), min_size=len(pmf), max_size=len(pmf))))
    if counts.sum() == 0:
        counts[draw(st.integers(0, len(pmf) - 1))] = 1
    return counts, pmf


PROPERTY_SETTINGS = settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)


@PROPERTY_SETTINGS
@given(small_problems())
def test_matches_enumeration(problem: tuple[np.ndarray, np.ndarray]) -> None:
    counts, pmf = problem
    ref = enumerate_pvalues(counts, pmf)
    for key, alternative, method in (
        ("two", "two-sided", "exact"),
        ("greater", "greater", "exact"),
        ("less", "less", "exact"),
        ("conover", "two-sided", "conover"),
    ):
        got = discrete_ks(counts, pmf, alternative=alternative, method=method).pvalue
        assert got == pytest.approx(ref[key], rel=1e-9, abs=1e-12), key


@PROPERTY_SETTINGS
@given(small_problems())
def test_pvalue_properties(problem: tuple[np.ndarray, np.ndarray]) -> None:
    counts, pmf = problem
    two = discrete_ks(counts, pmf)
    con = discrete_ks(counts, pmf, method="conover")
    greater = discrete_ks(counts, pmf, alternative="greater")
    less = discrete_ks(counts, pmf, alternative="less")
    for res in (two, con, greater, less):
        assert 0.0 <= res.pvalue <= 1.0
    assert two.pvalue <= con.pvalue + 1e-12
    # a one-sided tail at the common D is part of the two-sided tail
    if two.statistic_plus >= two.statistic - 1e-12:
        assert greater.pvalue <= two.pvalue + 1e-12
    if two.statistic_minus >= two.statistic - 1e-12:
        assert less.pvalue <= two.pvalue + 1e-12
    # Conover's value is exact when D > 0.5: both deviations cannot reach D then
    if two.statistic > 0.5 + TOL:
        assert con.pvalue == pytest.approx(two.pvalue, rel=1e-9, abs=1e-15)
    # one-sided methods coincide
    g_con = discrete_ks(counts, pmf, alternative="greater", method="conover")
    assert g_con.pvalue == greater.pvalue


@PROPERTY_SETTINGS
@given(st.lists(st.integers(0, 30), min_size=2, max_size=7).filter(lambda c: sum(c) > 0))
def test_zero_statistic_has_pvalue_one(counts_list: list[int]) -> None:
    counts = np.array(counts_list)
    pmf = counts / counts.sum()  # the empirical pmf itself: S = H up to rounding
    for alternative in ("two-sided", "greater", "less"):
        for method in ("exact", "conover"):
            res = discrete_ks(counts, pmf, alternative=alternative, method=method)
            assert res.statistic <= 1e-12
            assert res.pvalue == 1.0


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 40), st.integers(2, 7), st.integers(0, 2**32 - 1))
def test_batch_equals_scalar(n: int, k: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    pmf = rng.dirichlet(np.ones(k), size=6)
    counts = rng.multinomial(n, pmf)
    shared = pmf[0]
    for alternative in ("two-sided", "greater", "less"):
        for method in ("exact", "conover"):
            batch = discrete_ks_batch(counts, pmf, alternative=alternative, method=method)
            one = discrete_ks_batch(counts, shared, alternative=alternative, method=method)
            for i in range(len(counts)):
                s = discrete_ks(counts[i], pmf[i], alternative=alternative, method=method)
                assert s.pvalue == pytest.approx(batch.pvalue[i], rel=1e-12, abs=1e-300)
                assert s.statistic == batch.statistic[i]
                s1 = discrete_ks(counts[i], shared, alternative=alternative, method=method)
                assert s1.pvalue == pytest.approx(one.pvalue[i], rel=1e-12, abs=1e-300)


# ----------------------------------------------------------------------------- level

NULL_PMFS = {
    "uniform7": np.full(7, 1 / 7),
    "skewed7": np.array([0.45, 0.2, 0.12, 0.1, 0.07, 0.04, 0.02]),
    "sparse4": np.array([0.6, 0.0, 0.39, 0.01]),
}


@pytest.mark.parametrize("n", [5, 20, 60])
@pytest.mark.parametrize("pmf_name", sorted(NULL_PMFS))
def test_level_under_the_null(n: int, pmf_name: str) -> None:
    """P(p <= 0.05) <= 0.05 under the null, within Monte Carlo error.

    An exact p-value P(T >= t) satisfies P(p <= a) <= a for every a, and discreteness
    makes it conservative, so only sampling noise can push the observed rate above 5 %.
    With R draws the rate has standard error <= sqrt(0.05 * 0.95 / R); 3 standard errors
    (0.0065 for R = 10,000) make a false alarm about a 1-in-700 event for a valid test,
    and the seeded generator makes the outcome reproducible.
    """
    reps, alpha = 10_000, 0.05
    allowance = 3 * math.sqrt(alpha * (1 - alpha) / reps)
    pmf = NULL_PMFS[pmf_name]
    rng = np.random.default_rng([n, len(pmf), int(1000 * pmf[0])])
    counts = rng.multinomial(n, pmf, size=reps)
    for alternative, method in (("two-sided", "exact"), ("greater", "exact"), ("less", "exact")):
        p = discrete_ks_batch(counts, pmf, alternative=alternative, method=method).pvalue
        assert float(np.mean(p <= alpha)) <= alpha + allowance, (alternative, method)
    p = discrete_ks_batch(counts[:3000], pmf, method="conover").pvalue
    assert float(np.mean(p <= alpha)) <= alpha + 3 * math.sqrt(alpha * (1 - alpha) / 3000)


def test_size_is_exact_by_enumeration() -> None:
    """Stronger than simulation: with every outcome enumerated, P(p <= a) <= a exactly."""
    n, pmf = 6, np.array([0.5, 0.1, 0.3, 0.1])
    outcomes = [
        np.bincount(np.array(c, dtype=np.int64), minlength=4)
        for c in itertools.combinations_with_replacement(range(4), n)
    ]
    counts = np.array(outcomes)
    prob = sps.multinomial.pmf(counts, n, pmf)
    assert prob.sum() == pytest.approx(1.0)
    for alternative in ("two-sided", "greater", "less"):
        p = discrete_ks_batch(counts, pmf, alternative=alternative).pvalue
        for a in (0.01, 0.05, 0.1, 0.3):
            assert prob[p <= a].sum() <= a + 1e-12
        # attained p-values are exact: P(p <= p(x)) = p(x)
        for i in range(0, len(counts), 7):
            assert prob[p <= p[i] * (1 + 1e-9)].sum() == pytest.approx(p[i], rel=1e-9)


# ----------------------------------------------------------------------------- large n


@pytest.mark.parametrize(("p0", "c0"), [(0.3, 3100), (0.3, 2880), (0.5, 5230), (0.01, 130)])
def test_large_n_binomial_oracle(p0: float, c0: int) -> None:
    """K = 2 is a binomial test: D+ >= d iff count_0 >= ceil(n (H_0 + d) - n TOL)."""
    n = 10_000
    counts, pmf = np.array([c0, n - c0]), np.array([p0, 1 - p0])
    two = discrete_ks(counts, pmf)
    dp, dm, d = two.statistic_plus, two.statistic_minus, two.statistic

    def upper(t: float) -> float:
        return float(sps.binom.sf(math.ceil(n * (p0 + t) - n * TOL) - 1, n, p0))

    def lower(t: float) -> float:
        return float(sps.binom.cdf(math.floor(n * (p0 - t) + n * TOL), n, p0))

    refs = {
        ("greater", "exact"): upper(dp) if dp > TOL else 1.0,
        ("less", "exact"): lower(dm) if dm > TOL else 1.0,
        ("two-sided", "exact"): upper(d) + lower(d),
        ("two-sided", "conover"): min(1.0, upper(d) + lower(d)),
    }
    for (alternative, method), ref in refs.items():
        got = discrete_ks(counts, pmf, alternative=alternative, method=method).pvalue
        assert got == pytest.approx(ref, rel=1e-9, abs=1e-300), (alternative, method)
    # the same binomial problem spread over K = 7 categories with empty ones in between
    pmf7 = np.array([0.0, p0, 0.0, 0.0, 1 - p0 - 0.0, 0.0, 0.0])
    counts7 = np.array([0, c0, 0, 0, n - c0, 0, 0])
    for (alternative, method), ref in refs.items():
        got = discrete_ks(counts7, pmf7, alternative=alternative, method=method).pvalue
        assert got == pytest.approx(ref, rel=1e-9, abs=1e-300), ("K=7", alternative, method)


def test_large_n_general() -> None:
    n = 10_000
    rng = np.random.default_rng(7)
    pmf = np.maximum(rng.dirichlet(np.ones(7)), 0.01)
    pmf /= pmf.sum()
    near = rng.multinomial(n, pmf)
    off = rng.multinomial(n, 0.9 * pmf + 0.1 * np.roll(pmf, 1))
    low = rng.multinomial(n, 0.97 * pmf + 0.03 * np.eye(7)[0])  # S above H: D+ large
    counts = np.array([near, off, low])
    batch = discrete_ks_batch(counts, pmf)
    con = discrete_ks_batch(counts, pmf, method="conover")
    greater = discrete_ks_batch(counts, pmf, alternative="greater")
    for k in range(3):
        for p in (batch.pvalue[k], con.pvalue[k], greater.pvalue[k]):
            assert np.isfinite(p) and 0.0 <= p <= 1.0
        assert batch.pvalue[k] <= con.pvalue[k] + 1e-12
    assert batch.pvalue[0] > 1e-4 and 0.0 < batch.pvalue[1] < 1e-12
    # One-sided rows take the Poisson-absorption path; the banded two-sided path with its
    # lower boundary switched off must agree (a different algorithm on the same problem).
    assert greater.pvalue[2] < 1e-6
    rows = [k for k in range(3) if greater.statistic_plus[k] > TOL]
    assert len(rows) >= 2
    d = greater.statistic_plus[rows]
    hi = np.ceil(n * (np.cumsum(pmf)[None, :-1] + d[:, None] - TOL)).astype(np.int64)
    pm = np.tile(pmf, (len(rows), 1))
    banded = ks_module._two_sided(np.full(len(rows), n), pm, np.full_like(hi, -1), hi)
    assert banded == pytest.approx(greater.pvalue[rows], rel=1e-9)


# ----------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("counts", "pmf", "kwargs", "match"),
    [
        ([[1, 2]], [0.5, 0.5], {}, "1-D"),
        ([1, 2, 3], [0.5, 0.5], {}, r"pmf must have shape \(3,\)"),
        ([3], [1.0], {}, "K >= 2"),
        ([1, -1, 2], [0.2, 0.3, 0.5], {}, "non-negative"),
        ([1.5, 1, 2], [0.2, 0.3, 0.5], {}, "integers"),
        ([0, 0, 0], [0.2, 0.3, 0.5], {}, "n = sum"),
        ([np.nan, 1, 2], [0.2, 0.3, 0.5], {}, "counts must be finite"),
        ([np.inf, 1, 2], [0.2, 0.3, 0.5], {}, "counts must be finite"),
        ([1, 1, 2], [0.2, np.nan, 0.8], {}, "pmf must be finite"),
        ([1, 1, 2], [0.2, np.inf, 0.8], {}, "pmf must be finite"),
        ([1, 1, 2], [-0.2, 0.4, 0.8], {}, "pmf must be non-negative"),
        ([1, 1, 2], [0.2, 0.3, 0.6], {}, "sum to 1"),
        ([1, 1, 2], [0.2, 0.3, 0.5 + 2e-6], {}, "sum to 1"),
        (["a", "b"], [0.5, 0.5], {}, "numeric"),
        ([1, 1, 2], [0.2, 0.3, 0.5], {"alternative": "two_sided"}, "alternative"),
        ([1, 1, 2], [0.2, 0.3, 0.5], {"method": "asymptotic"}, "method"),
    ],
)
def test_validation_errors(counts: Any, pmf: Any, kwargs: dict[str, str], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        discrete_ks(counts, pmf, **kwargs)


@pytest.mark.parametrize(
    ("counts", "pmf", "match"),
    [
        ([1, 2], [0.5, 0.5], r"shape \(T, K\)"),
        ([[1, 2], [0, 0]], [0.5, 0.5], "row 1"),
        ([[1, 2], [3, 4]], [[0.5, 0.5]], r"pmf must have shape"),
        ([[1, 2], [3, 4]], [[0.5, 0.5], [0.5, 0.6]], "row 1 sums"),
    ],
)
def test_batch_validation_errors(counts: Any, pmf: Any, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        discrete_ks_batch(counts, pmf)


def test_pmf_tolerance_and_integral_floats() -> None:
    a = discrete_ks([2, 1, 1], [0.25, 0.25, 0.5 + 5e-7])  # within PMF_SUM_TOL
    b = discrete_ks(np.array([2.0, 1.0, 1.0]), [0.25, 0.25, 0.5])
    assert a.pvalue == pytest.approx(b.pvalue, abs=1e-5)


# ----------------------------------------------------------------------------- results


def test_results_are_frozen() -> None:
    res = discrete_ks([3, 0, 0], [1 / 3] * 3)
    assert isinstance(res, DiscreteKSResult)
    assert (res.method, res.alternative, res.n) == ("exact", "two-sided", 3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.pvalue = 0.5  # type: ignore[misc]
    batch = discrete_ks_batch([[3, 0, 0], [1, 1, 1]], [1 / 3] * 3, method="conover")
    assert (batch.method, batch.alternative) == ("conover", "two-sided")
    assert batch.pvalue.shape == batch.n.shape == (2,)
    with pytest.raises(ValueError, match="read-only"):
        batch.pvalue[0] = 0.0
    empty = discrete_ks_batch(np.zeros((0, 3), dtype=int), [1 / 3] * 3)
    assert empty.pvalue.shape == (0,)


@pytest.mark.parametrize(
    ("alternative", "method", "attr"),
    [
        ("two-sided", "exact", "statistic"),
        ("two-sided", "conover", "statistic"),
        ("greater", "exact", "statistic_plus"),
        ("less", "exact", "statistic_minus"),
    ],
)
def test_sf_reproduces_batch_pvalues(alternative: Any, method: Any, attr: str) -> None:
    rng = np.random.default_rng(11)
    pmf = rng.dirichlet(np.ones(7), size=50)
    counts = rng.multinomial(rng.integers(1, 60, size=50), pmf)
    res = discrete_ks_batch(counts, pmf, alternative=alternative, method=method)
    sf = discrete_ks_sf(getattr(res, attr), res.n, pmf, alternative=alternative, method=method)
    np.testing.assert_array_equal(sf, res.pvalue)
    # scalars broadcast against a shared pmf; statistics beyond 1 are unreachable
    one = discrete_ks_sf(0.5, 4, [0.25] * 4, alternative=alternative, method=method)
    assert one.shape == (1,)
    assert discrete_ks_sf([0.0, 1.5], 10, [0.5, 0.5]).tolist() == [1.0, 0.0]


@pytest.mark.parametrize(
    ("d", "n", "pmf", "match"),
    [
        ([-0.1], [3], [0.5, 0.5], "non-negative"),
        ([np.nan], [3], [0.5, 0.5], "finite"),
        ([0.1], [0], [0.5, 0.5], "integers >= 1"),
        ([0.1], [2.5], [0.5, 0.5], "integers >= 1"),
        ([0.1, 0.2], [3, 4, 5], [0.5, 0.5], "broadcast"),
        ([0.1], [3], [0.5, 0.6], "sum to 1"),
        ([0.1], [3], [1.0], "K >= 2"),
    ],
)
def test_sf_validation(d: Any, n: Any, pmf: Any, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        discrete_ks_sf(d, n, pmf)


def test_docstring_examples() -> None:
    assert doctest.testmod(ks_module).failed == 0


def test_row_blocks_on_threads_give_the_one_thread_values_to_the_bit(
    monkeypatch: pytest.MonkeyPatch, request: pytest.FixtureRequest
) -> None:
    """The compiled chain runs row blocks on numba's thread count: the same p-values."""
    import numba

    import trafficval.stats as st

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one core: numba has one thread, the blocks run in one call")
    before = numba.get_num_threads()  # an in-process calibration trial may have set 1
    numba.set_num_threads(2)
    request.addfinalizer(lambda: numba.set_num_threads(before))
    rng = np.random.default_rng(3)
    p = rng.dirichlet(np.ones(7), 12_000)
    c = np.array(
        [rng.multinomial(m, q) for m, q in zip(rng.integers(1, 300, 12_000), p, strict=True)]
    )
    calls: list[int] = []
    kernel = st._chain_exit
    monkeypatch.setattr(st, "_chain_exit", lambda n, *a: calls.append(n.size) or kernel(n, *a))
    monkeypatch.setattr(st, "_ROWS_PER_THREAD", 2_000)  # 2 threads: two blocks per call
    threaded = [st.discrete_ks_batch(c, p, method=m).pvalue for m in ("exact", "conover")]
    assert len(calls) == 4  # each of the two batches in two blocks
    monkeypatch.setattr(st, "_ROWS_PER_THREAD", 10**9)  # one call
    single = [st.discrete_ks_batch(c, p, method=m).pvalue for m in ("exact", "conover")]
    for a, b in zip(threaded, single, strict=True):
        np.testing.assert_array_equal(a, b)
