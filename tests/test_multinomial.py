"""Order-invariant exact tests (trafficval.stats.multinomial_test) against the reference
enumeration of tests/data/oracles/exact_multinomial_small.csv.gz (160 cases, n = 1..12;
its conventions in tests/data/README.md, copied from the project's shared oracles)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from trafficval.stats import multinomial_test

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
