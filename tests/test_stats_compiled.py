"""The compiled per-row KS chain (trafficval.stats._chain_exit, rows with n <= _CHAIN_MAX_N)
equals the vectorised recursion it replaced for those rows (still used beyond), on random
rows of every alternative and method, including tiny p-values and zero-probability
categories."""

from __future__ import annotations

import numpy as np
import pytest

from trafficval import stats


def random_rows(seed: int, rows: int, n_max: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pmf = rng.dirichlet(np.full(7, 0.8), size=rows)
    pmf[rng.random(pmf.shape) < 0.08] = 0.0
    pmf[pmf.sum(axis=1) == 0, 3] = 1.0
    pmf /= pmf.sum(axis=1, keepdims=True)
    n = rng.integers(1, n_max + 1, size=rows)
    tilt = np.exp(rng.normal(0.0, 1.0, size=(rows, 1)) * np.linspace(-1, 1, 7))
    draw = pmf * tilt
    draw /= draw.sum(axis=1, keepdims=True)  # some far from the null: small p-values
    return rng.multinomial(n, draw), pmf


@pytest.mark.parametrize(
    ("alternative", "method"),
    [("two-sided", "exact"), ("two-sided", "conover"), ("greater", "exact"), ("less", "exact")],
)
def test_compiled_chain_equals_the_vectorised_recursion(
    alternative: str, method: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    counts, pmf = random_rows(11, 400, 300)
    got = stats.discrete_ks_batch(counts, pmf, alternative=alternative, method=method)
    monkeypatch.setattr(stats, "_CHAIN_MAX_N", 0)  # every row to the vectorised recursion
    ref = stats.discrete_ks_batch(counts, pmf, alternative=alternative, method=method)
    assert (ref.pvalue < 1e-6).sum() >= 20  # tiny values are in the comparison
    np.testing.assert_allclose(got.pvalue, ref.pvalue, rtol=1e-9, atol=1e-300)
