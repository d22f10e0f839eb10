"""Order-invariant exact tests (trafficval.stats.multinomial_test) against the reference
enumeration of tests/data/oracles/exact_multinomial_small.csv.gz (160 cases, n = 1..12;
its conventions in tests/data/README.md, copied from the project's shared oracles)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from trafficval.stats import _multinomial_reference, multinomial_test

ORACLE = Path(__file__).parent / "data" / "oracles" / "exact_multinomial_small.csv.gz"
CASES = pd.read_csv(ORACLE)
X = CASES[[f"x{i}" for i in range(7)]].to_numpy()
P = CASES[[f"p{i}" for i in range(7)]].to_numpy()


@pytest.mark.parametrize("statistic", ["prob", "llr", "chisq"])
def test_batch_equals_the_reference_enumeration(statistic: str) -> None:
    res = multinomial_test(X, P, statistic=statistic)
    assert res.method == "exact" and (res.standard_error == 0).all()
    np.testing.assert_allclose(res.pvalue, CASES[f"p_{statistic}"], rtol=1e-9, atol=1e-15)


def test_single_tests_equal_the_batch_and_hand_values() -> None:
    for i in (0, 3, 77):
        one = multinomial_test(X[i], P[i], statistic="llr")
        assert one.pvalue == pytest.approx(CASES["p_llr"][i], rel=1e-9)
    # one category of seven equally likely: the 7 one-category outcomes, 7 (1/7)^n
    res = multinomial_test([4, 0, 0, 0, 0, 0, 0], [1 / 7] * 7)
    assert res.pvalue == pytest.approx(7 * (1 / 7) ** 4, rel=1e-12)
    assert res.statistic == pytest.approx((1 / 7) ** 4, rel=1e-12)


@pytest.mark.parametrize("statistic", ["prob", "llr", "chisq"])
def test_relabelling_the_actions_changes_nothing(statistic: str) -> None:
    x, p = X[5], P[5]
    base = multinomial_test(x, p, statistic=statistic).pvalue
    for order in itertools.islice(itertools.permutations(range(7)), 1, 400, 7):
        o = list(order)
        assert multinomial_test(x[o], p[o], statistic=statistic).pvalue == pytest.approx(
            base, rel=1e-12, abs=1e-15
        )


def test_monte_carlo_beyond_the_enumeration_agrees_within_its_error() -> None:
    x = np.array([6, 4, 3, 2, 3, 1, 3])  # n = 22: 376,740 outcomes
    p = np.array([0.3, 0.2, 0.1, 0.1, 0.1, 0.1, 0.1])
    exact = multinomial_test(x, p, statistic="chisq", max_outcomes=10**6)
    mc = multinomial_test(x, p, statistic="chisq", max_outcomes=10, n_resamples=50_000,
                          rng=np.random.default_rng(3))  # fmt: skip
    assert exact.method == "exact" and mc.method == "monte-carlo"
    assert 0 < mc.standard_error < 0.01
    assert abs(mc.pvalue - exact.pvalue) < 4 * mc.standard_error


def test_bad_input_is_a_precise_value_error() -> None:
    with pytest.raises(ValueError, match="statistic must be one of"):
        multinomial_test([1, 2], [0.5, 0.5], statistic="ks")
    with pytest.raises(ValueError, match="sum to 1"):
        multinomial_test([1, 2], [0.5, 0.6])
    with pytest.raises(ValueError, match="non-negative"):
        multinomial_test([1, -2], [0.5, 0.5])
    with pytest.raises(ValueError, match="n = sum"):
        multinomial_test([0, 0], [0.5, 0.5])


def _random_batch(rng: np.random.Generator, rows: int, k: int, n_max: int) -> tuple:
    pmf = rng.dirichlet(np.full(k, 0.7), size=rows)
    pmf[rng.random(pmf.shape) < 0.1] = 0.0  # some impossible categories
    pmf[pmf.sum(axis=1) == 0, 0] = 1.0
    pmf /= pmf.sum(axis=1, keepdims=True)
    n = rng.integers(1, n_max + 1, size=rows)
    counts = rng.multinomial(n, 0.7 * pmf + 0.3 / k)  # a few counts where p = 0
    return counts, pmf


@pytest.mark.parametrize("statistic", ["prob", "llr", "chisq"])
@pytest.mark.parametrize("k", [2, 3, 7])
def test_compiled_equals_the_readable_enumeration_on_random_batches(statistic: str, k: int) -> None:
    rng = np.random.default_rng(100 + k)
    counts, pmf = _random_batch(rng, 150, k, 9 if k == 7 else 25)
    res = multinomial_test(counts, pmf, statistic=statistic)
    stat, pval = _multinomial_reference(counts, pmf, statistic)
    assert res.method == "exact"
    np.testing.assert_allclose(res.pvalue, pval, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(res.statistic, stat, rtol=1e-9, atol=1e-300)
    impossible = ((counts > 0) & (pmf == 0)).any(axis=1)
    assert impossible.any() and (res.pvalue[impossible] == 0).all()


@pytest.mark.slow
def test_compiled_equals_the_readable_enumeration_at_n_20() -> None:  # 5 s
    rng = np.random.default_rng(7)
    pmf = np.maximum(rng.dirichlet(np.ones(7), size=2), 0.01)
    pmf /= pmf.sum(axis=1, keepdims=True)
    counts = rng.multinomial([20, 19], pmf)
    counts[1] = rng.multinomial(19, np.full(7, 1 / 7))  # far from the null: a small p-value
    for statistic in ("prob", "llr", "chisq"):
        res = multinomial_test(counts, pmf, statistic=statistic)
        _, pval = _multinomial_reference(counts, pmf, statistic)
        np.testing.assert_allclose(res.pvalue, pval, rtol=1e-9, atol=1e-15)


def test_monte_carlo_is_reproducible_from_the_generator() -> None:
    x = np.array([[9, 4, 3, 2, 3, 1, 3], [30, 20, 0, 0, 1, 0, 0]])
    p = np.array([0.3, 0.2, 0.1, 0.1, 0.1, 0.1, 0.1])
    kw = {"statistic": "llr", "max_outcomes": 10, "n_resamples": 20_000}
    a = multinomial_test(x, p, rng=np.random.default_rng(5), **kw)
    b = multinomial_test(x, p, rng=np.random.default_rng(5), **kw)
    c = multinomial_test(x, p, rng=np.random.default_rng(6), **kw)
    assert a.method == "monte-carlo"
    np.testing.assert_array_equal(a.pvalue, b.pvalue)
    assert not np.array_equal(a.pvalue, c.pvalue)
    exact = multinomial_test(x, p, statistic="llr")  # n = 25 and 51: exact by default
    assert exact.method == "exact"
    assert (np.abs(a.pvalue - exact.pvalue) < 4 * a.standard_error + 1e-12).all()
    with pytest.raises(TypeError, match="Generator"):
        multinomial_test(x, p, rng=np.random.RandomState(1), **kw)  # type: ignore[arg-type]


@pytest.mark.slow
def test_exact_values_up_to_n_100_agree_with_monte_carlo() -> None:  # 5 s
    rng = np.random.default_rng(3)
    p = np.maximum(rng.dirichlet(np.ones(7), size=6), 0.01)
    p /= p.sum(axis=1, keepdims=True)
    x = rng.multinomial([60, 80, 100, 100, 40, 90], 0.8 * p + 0.2 / 7)
    for statistic in ("prob", "llr", "chisq"):
        exact = multinomial_test(x, p, statistic=statistic)  # the default: exact to n = 100
        mc = multinomial_test(x, p, statistic=statistic, max_outcomes=1, n_resamples=200_000,
                              rng=np.random.default_rng(1))  # fmt: skip
        assert exact.method == "exact" and mc.method == "monte-carlo"
        assert (np.abs(mc.pvalue - exact.pvalue) < 4 * mc.standard_error).all()
