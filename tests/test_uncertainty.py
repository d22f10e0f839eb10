"""trafficval.uncertainty: the driver-level (block) bootstrap of the headline percentages."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from trafficval.uncertainty import HEADLINE_CI_COLUMNS, bootstrap_ratio, headline_intervals


def _drivers(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    compared = rng.integers(1, 12, n)
    modelled = rng.binomial(compared, rng.uniform(0.2, 0.9, n))
    return modelled, compared


def test_interval_contains_the_estimate_and_narrows_with_more_drivers() -> None:
    widths = []
    for n in (30, 300, 3000):
        num, den = _drivers(n, seed=n)
        res = bootstrap_ratio(num, den, n_boot=1000, seed=1)
        assert res.estimate[0] == pytest.approx(num.sum() / den.sum())
        assert res.low[0] <= res.estimate[0] <= res.high[0]
        assert res.replicates.shape == (1000, 1) and res.n_units == n
        widths.append(res.high[0] - res.low[0])
    assert widths[0] > 2 * widths[1] > 4 * widths[2]  # ~ 1 / sqrt(n)


def test_coverage_of_a_known_ratio() -> None:
    """Across data sets drawn from one population, the 90% interval covers its ratio in
    about 90% of them."""
    rng = np.random.default_rng(7)
    hits = 0
    for _ in range(200):
        den = rng.integers(1, 8, 80)
        num = rng.binomial(den, 0.6)
        res = bootstrap_ratio(num, den, n_boot=400, ci=0.9, seed=rng)
        hits += bool(res.low[0] <= 0.6 <= res.high[0])
    assert 0.8 <= hits / 200 <= 0.97


def test_a_duplicated_driver_widens_the_block_bootstrap_not_the_naive_one() -> None:
    """Twenty copies of one driver who is modelled nowhere, among drivers modelled
    everywhere: resampling drivers sees one block, resampling states sees 20x independent
    evidence, so the naive interval is too narrow."""
    one = np.zeros(10)  # one driver: 10 states, none modelled
    others = np.ones((30, 10))  # 30 drivers: 10 states each, all modelled
    per_state_num = np.concatenate([np.tile(one, 20), others.ravel()])
    driver = np.concatenate([np.repeat(np.arange(20), 10), 20 + np.repeat(np.arange(30), 10)])
    # block: the 20 copies are one driver (a driver's states are its block)
    block_id = np.where(driver < 20, 0, driver - 19)
    num_b = np.bincount(block_id, weights=per_state_num)
    den_b = np.bincount(block_id).astype(float)
    block = bootstrap_ratio(num_b, den_b, n_boot=2000, seed=0)
    naive = bootstrap_ratio(per_state_num, np.ones_like(per_state_num), n_boot=2000, seed=0)
    assert block.estimate[0] == pytest.approx(naive.estimate[0])
    assert (block.high - block.low)[0] > 2 * (naive.high - naive.low)[0]


def test_bad_inputs_are_refused_precisely() -> None:
    with pytest.raises(ValueError, match="no units"):
        bootstrap_ratio(np.zeros(0), np.zeros(0))
    with pytest.raises(ValueError, match="same rows"):
        bootstrap_ratio(np.ones(3), np.ones(4))
    with pytest.raises(ValueError, match="non-negative"):
        bootstrap_ratio(np.ones(3), -np.ones(3))
    with pytest.raises(ValueError, match="n_boot"):
        bootstrap_ratio(np.ones(3), np.ones(3), n_boot=0)
    with pytest.raises(ValueError, match="ci must be"):
        bootstrap_ratio(np.ones(3), np.ones(3), ci=1.0)
    with pytest.raises(ValueError, match="finite"):
        bootstrap_ratio(np.array([1.0, np.nan]), np.ones(2))
    with pytest.raises(ValueError, match="no column"):
        headline_intervals(pd.DataFrame({"vehicle_id": [1]}))


def test_headline_intervals_match_the_pooled_percentages_and_pair_the_differences() -> None:
    rng = np.random.default_rng(3)
    rows = []
    for v in range(200):
        comp = int(rng.integers(1, 9))
        for model, p in (("level-1", 0.7), ("uniform", 0.5)):
            rows.append((v, 1, "common", model, comp, int(rng.binomial(comp, p))))
    s = pd.DataFrame(rows, columns=["vehicle_id", "n_limit", "set", "model", "compared",
                                    "modelled"])  # fmt: skip
    s["model"] = pd.Categorical(s["model"], categories=["level-1", "uniform"])
    h = headline_intervals(s, n_boot=500, seed=0)
    assert list(h.columns) == list(HEADLINE_CI_COLUMNS)
    h = h.set_index("model")
    for m in ("level-1", "uniform"):
        sub = s[s["model"] == m]
        assert h.loc[m, "pct"] == pytest.approx(100 * sub["modelled"].sum() / sub["compared"].sum())
        assert h.loc[m, "ci_low"] <= h.loc[m, "pct"] <= h.loc[m, "ci_high"]
        assert h.loc[m, "n_drivers"] == 200
    d = h.loc["level-1"]
    assert d["diff_uniform_pp"] == pytest.approx(h.loc["level-1", "pct"] - h.loc["uniform", "pct"])
    assert d["diff_low"] > 0  # 70% against 50% on 200 drivers: clearly better
    # paired: the difference's interval is narrower than the two intervals' spread
    assert d["diff_high"] - d["diff_low"] < (d["ci_high"] - d["ci_low"]) + (
        h.loc["uniform", "ci_high"] - h.loc["uniform", "ci_low"]
    )
    assert np.isnan(h.loc["uniform", "diff_uniform_pp"])
