"""The report's headline box, intervals, held-out prediction and spread over seeds."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.validation import make_policy, onehot, report_rows, write_policies, write_step_file

from trafficval.cli.validate import main as validate_main
from trafficval.dataset import read_steps
from trafficval.report import build_report, default_sections, make_context
from trafficval.report import sections as rs
from trafficval.report import verdict as rh
from trafficval.validate import read_results


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, pd.DataFrame, dict]:
    d = tmp_path_factory.mktemp("headline")
    steps = write_step_file(d / "steps.parquet", report_rows())
    states = range(1, 13)
    pols = [
        make_policy(1, {s: [0.8 if a == s % 3 else 0.2 / 6 for a in range(7)] for s in states},
                    {s: 50 for s in states}),
        make_policy(2, {s: onehot(s % 3) for s in states}, {s: 50 for s in states}),
    ]  # fmt: skip
    write_policies(d / "policies", pols)
    res = d / "results.parquet"
    assert (
        validate_main(
            [
                "--steps",
                str(steps),
                "--policies",
                str(d / "policies"),
                "--out",
                str(res),
                "--set",
                "validate.min_model_visits=0",
                "--quiet",
            ]
        )
        == 0
    )
    results, meta = read_results(res)
    meta["config"]["uncertainty"] = {"n_boot": 300, "seed": 1}  # fewer replicates: fast
    meta["seeds"] = {"seeds": [7, 1007], "rows": [
        {"seed": s, "n_limit": 1, "set": "common", "model": m, "pct": p, "n_states": 100,
         "drivers": 40}
        for s, m, p in ((7, "level-1", 60.0), (1007, "level-1", 50.0), (7, "uniform", 70.0),
                        (1007, "uniform", 70.0))]}  # fmt: skip
    table, steps_meta = read_steps(steps)
    ctx = make_context(results, meta, steps=table, steps_meta=steps_meta)
    out = d / "report"
    # the sections of this module (the default page's figures take ~15 s to draw), in the
    # default page's order
    ours = {rh.headline_box, rs.overview, rs.headline_tables, rh.predictive_section,
            rh.seeds_section}  # fmt: skip
    build_report(ctx, out, sections=[b for b in default_sections() if b in ours])
    return out, results, meta


def test_the_headline_box_comes_first_in_the_page_and_in_summary_md(report) -> None:
    assert default_sections()[0] is rh.headline_box
    out, _, _ = report
    page = (out / "index.html").read_text()
    assert 'id="headline"' in page
    assert page.index('id="headline"') < page.index('id="overview"')
    box = page[page.index('id="headline"') : page.index('id="overview"')]
    assert "level-1" in box and "uniform" in box and "best level" in box
    assert "common set" in box and "interval" in box
    md = (out / "summary.md").read_text()
    assert md.index("## Headline\n") < md.index("## What is compared")
    assert "best level" in md.split("## What is compared")[0]


def test_headline_csv_carries_driver_bootstrap_intervals(report) -> None:
    out, _, _ = report
    head = pd.read_csv(out / "headline.csv")
    for c in ("ci_low", "ci_high", "diff_uniform_pp", "diff_low", "diff_high"):
        assert c in head.columns
    ok = head.dropna(subset=["ci_low"])
    assert len(ok) == len(head)
    assert (ok["ci_low"] <= ok["pooled_pct"] + 1e-9).all()
    assert (ok["pooled_pct"] <= ok["ci_high"] + 1e-9).all()
    assert (ok["ci_high"] > ok["ci_low"]).any()
    assert "headline.csv" in (out / "README.txt").read_text()


def test_human_names_and_the_bonferroni_variant_out_of_the_fair_comparisons(report) -> None:
    out, _, _ = report
    page = (out / "index.html").read_text()
    assert "combined (any level)" in page
    assert "combined (any level at alpha/L, more lenient)" in page
    tables = page[page.index('id="headline-tables"') :]
    tables = tables[: tables.index("</section>")]
    fair = tables[tables.index("Model - uniform, per driver") :]
    assert "alpha/L" not in fair and "combined_bonferroni" not in fair
    # the all/common tables per n_limit are folded (the box above has the common set)
    folded = re.findall(r'<details class="table"><summary>n_limit = (\d+): every model', tables)
    assert folded == ["1", "3", "5"][: len(folded)] and folded


def test_predictive_csv_levels_uniform_and_empirical(report) -> None:
    out, _, _ = report
    pred = pd.read_csv(out / "predictive.csv")
    assert set(pred["model"]) == {"level-1", "level-2", "uniform", "empirical"}
    assert set(pred["set"]) == {"all", "common"}
    a = pred[pred["set"] == "all"].set_index("model")
    assert a.loc["uniform", "ll_per_step"] == pytest.approx(-np.log(7))
    # the drivers play the action (state + 1) % 3 80% of the time: the empirical model
    # of the other drivers predicts them far better than uniform
    assert a.loc["empirical", "vs_uniform_low"] > 0.3
    assert (a["ci_low"] <= a["ll_per_step"]).all() and (a["ll_per_step"] <= a["ci_high"]).all()
    assert "Prediction of held-out drivers" in (out / "index.html").read_text()
    assert "predictive.csv" in (out / "README.txt").read_text()


def test_the_seeds_section_shows_the_spread(report) -> None:
    out, _, _ = report
    seeds = pd.read_csv(out / "seeds.csv")
    assert sorted(seeds["seed"].unique()) == [7, 1007]
    spread = pd.read_csv(out / "seed_spread.csv").set_index("model")
    assert spread.loc["level-1", "min"] == 50.0 and spread.loc["level-1", "max"] == 60.0
    assert spread.loc["level-1", "seeds"] == 2
    assert spread.loc["uniform", "sd"] == 0.0
    assert "Training seeds" in (out / "index.html").read_text()


def test_the_caveat_of_a_powerless_n_limit() -> None:
    """Uniform accepted in most states of the common set: the box says the n_limit has
    little power."""
    s = pd.DataFrame({"vehicle_id": np.repeat(np.arange(30), 2), "n_limit": 1,
                      "set": "common", "model": ["level-1", "uniform"] * 30,
                      "compared": 10, "modelled": [6, 9] * 30})  # fmt: skip
    s["model"] = pd.Categorical(s["model"], categories=["level-1", "uniform"])
    from trafficval.config import ReportConfig
    from trafficval.report.model import ReportContext

    results = pd.DataFrame({"model": pd.Categorical(["level-1", "uniform"]), "level": [1, -1]})
    ctx = ReportContext(results=results, meta={"config": {"uncertainty": {"n_boot": 200}}},
                        summary=s, headline=pd.DataFrame(), comparisons=pd.DataFrame(),
                        config=ReportConfig())  # fmt: skip
    (sec,) = rh.headline_box(ctx)
    text = " ".join(sec.paragraphs)
    assert "n_limit 1 has little power: uniform (1/7 per action) is accepted in 90%" in text
    assert "worse than uniform" in text
