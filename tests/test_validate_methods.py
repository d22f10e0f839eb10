"""validate.method's order-invariant tests (prob, llr, chisq) and the decisions that change
between them and the KS test (trafficval.validate.decision_changes), on hand-made drivers
and models (tests/support/validation.py)."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.validation import SPACES, make_policy, make_steps, write_policies, write_step_file

from trafficval.cli.validate import main as validate_main
from trafficval.config import ConfigError, ValidateConfig, load_config
from trafficval.policy import Policy, uniform_policy
from trafficval.report import build_report, make_context
from trafficval.report.sections import decision_changes_section
from trafficval.stats import discrete_ks_batch, multinomial_test
from trafficval.validate import (
    DECISION_COLUMNS,
    OTHER_PVALUE,
    compare,
    decision_changes,
    floor_pmf,
    other_method,
    read_results,
    validate,
)

S1, S2, S3 = 11, 22, 33
PMF = {
    S1: [0.40, 0.25, 0.15, 0.08, 0.06, 0.04, 0.02],
    S2: [0.05, 0.05, 0.30, 0.30, 0.20, 0.05, 0.05],
    S3: [0.70, 0.10, 0.05, 0.05, 0.04, 0.03, 0.03],
}
# (vehicle, state, action) rows: counts that fit, counts that do not, and ones in between
ROWS = (
    [(1, S1, a) for a in (0, 0, 0, 1, 1, 2, 3)]
    + [(1, S2, a) for a in (6, 6, 6, 5, 0)]
    + [(1, S3, a) for a in (0, 0, 1, 6)]
    + [(2, S1, a) for a in (6, 6, 5, 4, 4, 3)]
    + [(2, S2, a) for a in (2, 3, 3, 4)]
    + [(2, S3, a) for a in (0,) * 9 + (4, 5)]
    + [(3, S1, a) for a in (0, 2)]
    + [(3, S3, a) for a in (3, 3, 3)]
)
CFG = {"min_model_visits": 0, "n_limits": (1, 3)}
METHODS = ("exact", "conover", "prob", "llr", "chisq")


def level(probs: dict[int, list[float]], lv: int = 1) -> Policy:
    return make_policy(lv, probs, {s: 100 for s in probs})


def models() -> list[Policy]:
    shifted = {s: list(np.roll(p, 2)) for s, p in PMF.items()}
    return [level(PMF, 1), level(shifted, 2), uniform_policy(SPACES)]


@pytest.fixture(scope="module")
def steps() -> pd.DataFrame:
    return make_steps(ROWS)


def cell_arrays(res: pd.DataFrame, mods: list[Policy]) -> tuple[np.ndarray, np.ndarray]:
    counts = res[[f"count_{a}" for a in range(7)]].to_numpy(np.int64)
    probs = {m.label: m.probs for m in mods}
    pmf = np.stack([probs[str(m)][s] for m, s in zip(res["model"], res["state"], strict=True)])
    return counts, floor_pmf(pmf, 0.01)


@pytest.mark.parametrize("method", METHODS)
def test_every_method_runs_end_to_end_with_the_other_family_beside(
    steps: pd.DataFrame, method: str
) -> None:
    val = validate(steps, models(), ValidateConfig(method=method, **CFG))
    res = val.results
    assert OTHER_PVALUE in res and len(res) > 0 and not val.headline.empty
    assert val.metadata["other_method"] == other_method(method)
    assert val.metadata["config"]["validate"]["method"] == method
    counts, pmf = cell_arrays(res, models())
    mn = multinomial_test(counts, pmf, statistic=method if method in ("llr", "chisq") else "prob")
    ks = discrete_ks_batch(counts, pmf, method=method if method == "conover" else "exact")
    want, want_other = (ks.pvalue, mn.pvalue) if method in ("exact", "conover") else (
        mn.pvalue, ks.pvalue
    )  # fmt: skip
    np.testing.assert_allclose(res["pvalue"], want, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(res[OTHER_PVALUE], want_other, rtol=1e-12, atol=1e-300)
    if method in ("prob", "llr", "chisq"):  # the statistic column holds the test's own
        np.testing.assert_allclose(res["D"], mn.statistic, rtol=1e-12)
    assert (res["rejected"] == (res["pvalue"] <= 0.05)).all()


def test_decision_changes_counts_a_constructed_case() -> None:
    # model a: 4 cells at n_limit 1 (2 flip: one each way), 2 at n_limit 3 (1 flips)
    res = pd.DataFrame({
        "n_limit": [1, 1, 1, 1, 3, 3, 1, 1],
        "model": pd.Categorical(["a"] * 6 + ["b"] * 2, categories=["a", "b"]),
        "pvalue": [0.01, 0.20, 0.03, 0.50, 0.01, 0.70, 0.04, 0.04],
        OTHER_PVALUE: [0.02, 0.01, 0.30, 0.60, 0.30, 0.90, 0.04, 0.05],
    })  # fmt: skip
    res["rejected"] = res["pvalue"] <= 0.05
    out = decision_changes(res, alpha=0.05, method="exact")
    assert list(out.columns) == list(DECISION_COLUMNS)
    got = out.set_index(["n_limit", "model"])
    assert (got["other_method"] == "prob").all() and (got["method"] == "exact").all()
    a1, a3, b1 = got.loc[(1, "a")], got.loc[(3, "a")], got.loc[(1, "b")]
    assert (a1["cells"], a1["rejected"], a1["rejected_other"]) == (4, 2, 2)
    assert (a1["only_method"], a1["only_other"], a1["changed"]) == (1, 1, 2)
    assert a1["changed_pct"] == 50.0
    assert (a3["cells"], a3["only_method"], a3["only_other"], a3["changed"]) == (2, 1, 0, 1)
    assert (b1["cells"], b1["changed"], b1["changed_pct"]) == (2, 0, 0.0)
    assert decision_changes(res.drop(columns=OTHER_PVALUE), alpha=0.05, method="exact").empty


def test_decision_changes_on_a_validation_equal_a_direct_count(steps: pd.DataFrame) -> None:
    res = compare(steps, models(), ValidateConfig(method="exact", **CFG))
    out = decision_changes(res, alpha=0.05, method="exact")
    flip = res["rejected"] != (res[OTHER_PVALUE] <= 0.05)
    assert out["changed"].sum() == flip.sum() > 0  # the scenario has decisions that flip
    assert out["cells"].sum() == len(res)
    for (lim, model), row in out.set_index(["n_limit", "model"]).iterrows():
        sel = (res["n_limit"] == lim) & (res["model"] == model)
        assert row["changed"] == flip[sel].sum()


def relabelled(steps: pd.DataFrame, mods: list[Policy], order: tuple[int, ...]) -> tuple:
    """Action a becomes order[a], in the data and in every model."""
    new = steps.copy()
    new["action"] = np.asarray(order, dtype=np.int8)[steps["action"].to_numpy()]
    inv = np.argsort(order)
    out = [dataclasses.replace(m, probs=m.probs[:, inv]) for m in mods]
    return new, out


def test_relabelling_the_actions_keeps_the_invariant_decisions_but_not_the_ks_ones(
    steps: pd.DataFrame,
) -> None:
    key = ["vehicle_id", "state", "model", "n_limit"]
    base = {
        m: compare(steps, models(), ValidateConfig(method=m, **CFG)).set_index(key).sort_index()
        for m in ("prob", "llr", "chisq")
    }
    ks_changed = 0
    perms = list(itertools.permutations(range(7)))
    for order in perms[1 :: len(perms) // 4]:  # four relabellings
        new_steps, new_models = relabelled(steps, models(), order)
        for m, want in base.items():
            got = compare(new_steps, new_models, ValidateConfig(method=m, **CFG))
            got = got.set_index(key).sort_index()
            np.testing.assert_allclose(got["pvalue"], want["pvalue"], rtol=1e-9, atol=1e-300)
            assert (got["rejected"] == want["rejected"]).all()
            # beside an invariant method, pvalue_other is the KS p-value: it moves
            ks_changed += int((got[OTHER_PVALUE] <= 0.05).ne(want[OTHER_PVALUE] <= 0.05).sum())
    assert ks_changed > 0


def test_monte_carlo_cells_repeat_from_validate_seed() -> None:
    rows = [(1, S2, a) for a in np.random.default_rng(1).choice(7, 130, p=PMF[S2])]
    steps = make_steps(rows)
    mods = [level(PMF)]

    def run(seed: int) -> float:
        cfg = ValidateConfig(method="chisq", seed=seed, **CFG)
        return float(compare(steps, mods, cfg)["pvalue"].iloc[0])

    first = run(7)
    assert run(7) == first and run(8) != first  # n = 130: Monte Carlo, seeded
    assert 0.0 < first < 1.0


def test_settings_of_the_methods_are_checked() -> None:
    for m in METHODS:
        assert load_config(overrides=[f"validate.method={m}"])[0].validate.method == m
    with pytest.raises(ConfigError, match=r"validate\.method.*'ks'"):
        ValidateConfig(method="ks")
    with pytest.raises(ConfigError, match=r"floor_driver.*raw counts"):
        ValidateConfig(method="prob", floor_driver=True)
    with pytest.raises(ConfigError, match=r"validate\.seed"):
        load_config(overrides=["validate.seed=-1"])
    ValidateConfig(method="exact", floor_driver=True)  # the KS test may floor the driver


def test_cli_validate_with_an_order_invariant_method(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    steps = write_step_file(tmp_path / "steps.parquet", ROWS)
    pol = write_policies(tmp_path / "pol", models()[:2])
    out = tmp_path / "res.parquet"
    args = ["--steps", str(steps), "--policies", str(pol), "--out", str(out), "--method", "llr"]
    rc = validate_main([*args, "--set", "validate.min_model_visits=0"])
    assert rc == 0 and "llr p-values" in capsys.readouterr().out
    res, meta = read_results(out)
    assert meta["config"]["validate"]["method"] == "llr" and meta["other_method"] == "exact"
    assert OTHER_PVALUE in res.columns and res[OTHER_PVALUE].notna().all()


def test_report_shows_the_decisions_that_change(steps: pd.DataFrame, tmp_path: Path) -> None:
    val = validate(steps, models(), ValidateConfig(method="exact", **CFG))
    ctx = make_context(val.results, val.metadata)
    files = build_report(ctx, tmp_path / "rep", sections=[decision_changes_section])
    page = files.html.read_text(encoding="utf-8")
    assert "Decisions that change: exact against prob" in page
    csv = pd.read_csv(tmp_path / "rep" / "decision_changes.csv")
    want = decision_changes(val.results, alpha=0.05, method="exact")
    assert list(csv.columns) == list(DECISION_COLUMNS)
    np.testing.assert_array_equal(csv["changed"], want["changed"])
    np.testing.assert_array_equal(csv["cells"], want["cells"])
    old = make_context(val.results.drop(columns=OTHER_PVALUE), val.metadata)
    assert decision_changes_section(old) == []  # results made before pvalue_other
