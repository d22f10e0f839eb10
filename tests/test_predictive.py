"""trafficval.predictive: held-out log-likelihood per step, with the empirical model."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from trafficval.predictive import PREDICTIVE_COLUMNS, held_out_loglik


def _steps(pmf: np.ndarray, n_drivers: int, per_driver: int, seed: int) -> pd.DataFrame:
    """Drivers whose actions are drawn from ``pmf[state]`` in uniformly drawn states."""
    rng = np.random.default_rng(seed)
    n = n_drivers * per_driver
    state = rng.integers(0, pmf.shape[0], n)
    cdf = pmf.cumsum(axis=1)[state]
    action = (rng.random(n)[:, None] > cdf).sum(axis=1).clip(0, 6)
    return pd.DataFrame({"vehicle_id": np.repeat(np.arange(n_drivers), per_driver),
                         "state": state, "action": action})  # fmt: skip


def test_the_empirical_model_beats_uniform_on_state_conditional_data() -> None:
    rng = np.random.default_rng(0)
    truth = rng.dirichlet(np.full(7, 0.3), size=20)  # peaked, state-dependent
    steps = _steps(truth, 150, 20, seed=1)
    res = held_out_loglik(steps, {"truth": truth, "wrong": truth[::-1]}, n_boot=300, seed=2)
    t = res.table.set_index("model")
    assert list(res.table.columns) == list(PREDICTIVE_COLUMNS)
    assert set(t.index) == {"truth", "wrong", "uniform", "empirical"}
    assert t.loc["empirical", "vs_uniform_low"] > 0.3  # nats per step, clearly better
    assert t.loc["uniform", "ll_per_step"] == pytest.approx(-np.log(7))
    # the true model is at least as good as the empirical one (it is not estimated)
    assert t.loc["truth", "vs_empirical"] > 0
    assert t.loc["wrong", "vs_empirical_high"] < 0
    for m in t.index:
        assert t.loc[m, "ci_low"] <= t.loc[m, "ll_per_step"] <= t.loc[m, "ci_high"]
    assert (t["n_steps"] == 3000).all() and (t["n_drivers"] == 150).all()
    assert res.step_loglik.shape == (3000, 4) and res.smoothing.shape == (5,)


def test_on_uniform_data_the_empirical_model_loses_almost_nothing() -> None:
    steps = _steps(np.full((20, 7), 1 / 7), 150, 20, seed=3)
    res = held_out_loglik(steps, {}, n_boot=300, seed=4)
    e = res.table.set_index("model").loc["empirical"]
    assert abs(e["vs_uniform"]) < 0.02
    assert e["vs_uniform_low"] < 0 < e["vs_uniform_high"] or abs(e["vs_uniform"]) < 0.01
    assert (res.smoothing >= 10).all()  # uniform data: the CV smooths hard


def test_a_driver_never_predicts_itself_and_unseen_states_get_the_marginal() -> None:
    """A state only one driver visits is new to every fold that predicts that driver:
    its steps get the marginal action distribution of the other folds' drivers."""
    base = _steps(np.full((3, 7), 1 / 7), 40, 10, seed=5)
    lone = pd.DataFrame({"vehicle_id": [999] * 5, "state": [7] * 5, "action": [3] * 5})
    steps = pd.concat([base, lone], ignore_index=True)
    res = held_out_loglik(steps, {}, n_boot=50, seed=6, floor=0.0)
    lp = res.step_loglik[-5:, -1]
    train = res.fold[: len(base)] != res.fold[-1]  # the folds that predict the lone driver
    others = base["action"].to_numpy()[train]
    marginal = (np.bincount(others, minlength=7)[3] + 1) / (others.size + 7)
    assert lp == pytest.approx(np.full(5, np.log(marginal)))


def test_sets_and_bad_inputs() -> None:
    steps = _steps(np.full((4, 7), 1 / 7), 20, 5, seed=7)
    mask = steps["state"].to_numpy() < 2
    res = held_out_loglik(steps, {}, sets={"all": np.ones(len(steps), bool), "low": mask},
                          n_boot=50, seed=0)  # fmt: skip
    low = res.table[res.table["set"] == "low"]
    assert (low["n_steps"] == mask.sum()).all()
    with pytest.raises(ValueError, match="reserved"):
        held_out_loglik(steps, {"uniform": np.full((4, 7), 1 / 7)})
    with pytest.raises(ValueError, match="shape"):
        held_out_loglik(steps, {"m": np.full((4, 6), 1 / 6)})
    with pytest.raises(ValueError, match="folds"):
        held_out_loglik(steps, {}, folds=1)
    with pytest.raises(ValueError, match="cannot be split"):
        held_out_loglik(steps.head(10), {}, folds=5)
    with pytest.raises(ValueError, match="smoothing_grid"):
        held_out_loglik(steps, {}, smoothing_grid=[0.0])
    with pytest.raises(ValueError, match="mask"):
        held_out_loglik(steps, {}, sets={"x": mask[:3]})
    with pytest.raises(ValueError, match="the models 4 states"):
        held_out_loglik(steps.assign(state=9), {"m": np.full((4, 7), 1 / 7)})
