"""The report's headline box, the held-out predictive comparison and the spread over seeds.

* :func:`headline_box` (the first section, ``id="headline"``): per n_limit, each single
  level and uniform on the common set of states (every model compared on the same
  states, one test per state each), with driver-bootstrap intervals
  (:func:`trafficval.uncertainty.headline_intervals`), the best level, the recovery
  verdict on synthetic data, the held-out log-likelihood against the empirical model,
  and the caveat that matters most;
* :func:`predictive_section`: the log-likelihood per step on held-out drivers of each
  level, uniform and the empirical state-conditional model of the other drivers
  (:func:`trafficval.predictive.held_out_loglik`), ``predictive.csv``;
* :func:`seeds_section`: with ``trafficval run --seeds N``, the headline of every
  training seed and its spread (``seeds.csv``, ``seed_spread.csv``).

The settings are the results' ``config.uncertainty`` (recorded by ``trafficval run``),
the defaults otherwise.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from trafficval.config import UncertaintyConfig, ValidateConfig
from trafficval.predictive import PREDICTIVE_NAME, HeldOut, held_out_loglik
from trafficval.report.model import ReportContext, Section, TableItem
from trafficval.uncertainty import headline_intervals
from trafficval.validate import COMBINED, DISPLAY_NAMES, DRIVER_KEYS, display_name

UNIFORM = "uniform"
LOW_POWER_PCT = 70.0
"""Uniform accepted in more states than this (common set): the n_limit has little power."""
FEW_DRIVERS = 30
"""Fewer drivers than this: the box says its intervals are rough (few resampling units)."""
SEEDS_COLUMNS: tuple[str, ...] = (
    "seed", "n_limit", "set", "model", "pct", "n_states", "drivers",
)  # fmt: skip
SPREAD_COLUMNS: tuple[str, ...] = (
    "n_limit", "set", "model", "seeds", "min", "median", "max", "mean", "sd",
)  # fmt: skip


def uncertainty_settings(meta: dict[str, Any]) -> UncertaintyConfig:
    """The uncertainty settings a results table was made with (defaults otherwise)."""
    u = meta.get("config", {}).get("uncertainty")
    if isinstance(u, dict):
        u = {k: tuple(v) if isinstance(v, list) else v for k, v in u.items()}
        return UncertaintyConfig(**u)
    return UncertaintyConfig()


def intervals(ctx: ReportContext) -> pd.DataFrame:
    """:func:`trafficval.uncertainty.headline_intervals` of the report's summary (once per
    report: kept on the context)."""
    cached = ctx.__dict__.get("_headline_intervals")
    if isinstance(cached, pd.DataFrame):
        return cached
    u = uncertainty_settings(ctx.meta)
    out = headline_intervals(ctx.summary, n_boot=u.n_boot, ci=u.ci, seed=u.seed)
    ctx.__dict__["_headline_intervals"] = out
    return out


def _single_levels(ctx: ReportContext) -> list[str]:
    return [m for m, lv in sorted(ctx.levels.items(), key=lambda kv: kv[1]) if lv >= 0]


def _ci(lo: float, hi: float, digits: int = 1) -> str:
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return "–"
    return f"[{lo:.{digits}f}, {hi:.{digits}f}]"


def predictive(ctx: ReportContext) -> HeldOut | None:
    """The held-out log-likelihood of the report's steps and models (once per report), or
    None without the decision steps or the models' files."""
    if "_predictive" in ctx.__dict__:
        cached = ctx.__dict__["_predictive"]
        return cached if isinstance(cached, HeldOut) else None
    ctx.__dict__["_predictive"] = None
    from trafficval.population import _model_probs
    from trafficval.report.population import settings
    from trafficval.report.recovery import policies_of

    pols = {k: p for k, p in policies_of(ctx.meta).items() if k >= 0}
    steps = ctx.steps
    if steps is None or not pols or len(steps) == 0:
        return None
    size = next(iter(pols.values())).probs.shape[0]
    if int(steps["state"].max()) >= size:
        return None
    pop, _ = settings(ctx.meta)
    v = ctx.meta.get("config", {}).get("validate", {})
    floor = float(v.get("floor", ValidateConfig.floor))
    min_visits = int(v.get("min_model_visits", ValidateConfig.min_model_visits))
    models = {p.label: _model_probs(p, pop.smoothing) for _, p in sorted(pols.items())}
    state = steps["state"].to_numpy(np.int64)
    common = np.ones(state.size, bool)
    for p in pols.values():
        if p.visit_filter:
            common &= p.visits[state] >= min_visits
    u = uncertainty_settings(ctx.meta)
    keys = [k for k in DRIVER_KEYS if k in steps.columns]
    n_drivers = len(steps[keys].drop_duplicates())
    if n_drivers < u.folds:
        return None
    res = held_out_loglik(
        steps, models, floor=floor, folds=u.folds, inner_folds=u.inner_folds,
        smoothing_grid=u.smoothing_grid, sets={"all": np.ones(state.size, bool),
        "common": common}, n_boot=u.n_boot, ci=u.ci, seed=u.seed,
    )  # fmt: skip
    ctx.__dict__["_predictive"] = res
    return res


def _recovery_line(ctx: ReportContext) -> str | None:
    from trafficval.recovery import ACCEPTANCE_TARGET, has_truth, recovery

    if not has_truth(ctx.results):
        return None
    lim = 3 if 3 in ctx.n_limits else ctx.n_limits[-1]
    rec = recovery(ctx.results, n_limit=lim)
    ok = rec.acceptance >= ACCEPTANCE_TARGET
    return (
        f"Recovery (SYNTHETIC data, known drivers): at n_limit = {lim} the generating level "
        f"is accepted in {100 * rec.acceptance:.1f}% of {rec.compared_states:,} compared "
        f"states (target >= {100 * ACCEPTANCE_TARGET:.0f}%: "
        + ("met" if ok else "NOT met")
        + "); the full verdict is in 'Recovery of known drivers'."
    )


def headline_box(ctx: ReportContext) -> list[Section]:
    """The first screen: each level against uniform on the common set, with intervals."""
    iv = intervals(ctx)
    if iv.empty:
        return []
    u = uncertainty_settings(ctx.meta)
    singles = [*_single_levels(ctx), UNIFORM]
    common = iv[(iv["set"] == "common") & iv["model"].isin(singles)]
    own = iv[(iv["set"] == "all") & iv["model"].isin(singles)]
    ci_pct = f"{100 * u.ci:g}%"
    paras = [
        "Each single level and the uniform baseline on the common set of states (states "
        "compared for every model: all count the same states, one test per state each): "
        f"the % of states not rejected, with {ci_pct} intervals from {u.n_boot:,} bootstrap "
        "resamples of the drivers (a driver's steps are dependent, so drivers, not steps, "
        "are resampled), and each level minus uniform (paired, percentage points)."
    ]
    tables: list[pd.DataFrame] = []
    caveats: list[str] = []
    for lim in ctx.n_limits:
        sub, set_name = common[common["n_limit"] == lim], "common set"
        if sub.empty:  # some model was compared nowhere: no state is compared for all
            sub, set_name = own[own["n_limit"] == lim], "each model's own states"
            never = sorted(set(singles) - set(sub["model"]))
            caveats.append(
                f"n_limit {lim} has no common set: "
                + (f"{', '.join(never)} compared in no state (too few model visits), so "
                   if never else "")
                + "each model is shown on its own states, which differ"
            )  # fmt: skip
        if sub.empty:
            continue
        rows = pd.DataFrame({
            "n_limit": lim, "set": "common" if set_name == "common set" else "own",
            "model": sub["model"].to_numpy(),
            "% not rejected": sub["pct"].to_numpy(),
            f"{ci_pct} interval": [_ci(a, b) for a, b in zip(sub["ci_low"], sub["ci_high"],
                                                            strict=True)],
            "minus uniform (pp)": sub["diff_uniform_pp"].to_numpy(),
            "interval (pp)": [_ci(a, b) for a, b in zip(sub["diff_low"], sub["diff_high"],
                                                       strict=True)],
            "states": sub["n_states"].to_numpy(),
            "drivers": sub["n_drivers"].to_numpy(),
        })  # fmt: skip
        tables.append(rows)
        levels = sub[sub["model"] != UNIFORM]
        base = sub[sub["model"] == UNIFORM]
        if levels.empty or base.empty:
            continue
        best = levels.iloc[int(np.argmax(levels["pct"].to_numpy()))]
        b = base.iloc[0]
        if best["diff_low"] > 0:
            verdict = "better than uniform"
        elif best["diff_high"] < 0:
            verdict = "worse than uniform (and so is every other level)"
        else:
            verdict = "not distinguishable from uniform"
        paras.append(
            f"n_limit = {lim}: best level {best['model']} {best['pct']:.1f}% "
            f"{_ci(best['ci_low'], best['ci_high'])}, uniform {b['pct']:.1f}% "
            f"{_ci(b['ci_low'], b['ci_high'])}: the best level is {verdict} "
            f"({best['diff_uniform_pp']:+.1f} pp {_ci(best['diff_low'], best['diff_high'])})"
            + (
                f"; only {int(best['n_drivers'])} drivers: a bootstrap over so few is rough."
                if best["n_drivers"] < FEW_DRIVERS
                else "."
            )
        )
        if b["pct"] > LOW_POWER_PCT:
            caveats.append(
                f"n_limit {lim} has little power: uniform (1/7 per action) is accepted in "
                f"{b['pct']:.0f}% of the common states"
            )
    pred = predictive(ctx)
    if pred is not None:
        by: dict[str, dict[str, Any]] = {
            str(r["model"]): {str(k): v for k, v in r.items()}
            for r in pred.table[pred.table["set"] == "all"].to_dict("records")
        }
        lv = [m for m in _single_levels(ctx) if m in by]
        if lv and "empirical" in by and UNIFORM in by:
            best_m = max(lv, key=lambda m: float(by[m]["ll_per_step"]))
            r, e = by[best_m], by["empirical"]
            paras.append(
                f"Held-out prediction (log-likelihood per step, nats, all {int(r['n_steps']):,} "
                f"steps): best level {best_m} {float(r['ll_per_step']):.3f}, uniform "
                f"{float(by[UNIFORM]['ll_per_step']):.3f}, the empirical model of the other "
                f"drivers {float(e['ll_per_step']):.3f}; {best_m} minus empirical "
                f"{float(r['vs_empirical']):+.3f} "
                f"{_ci(float(r['vs_empirical_low']), float(r['vs_empirical_high']), 3)}"
                " (section 'Prediction of held-out drivers')."
            )
    rec = _recovery_line(ctx)
    if rec:
        paras.append(rec)
    if caveats:  # the one that matters most: an n_limit without power, else no common set
        weak = [c for c in caveats if "little power" in c]
        paras.append("Caveat: " + (weak or caveats)[0] + ".")
    elif not tables:
        paras.append("No state was compared for any single level and uniform.")
    trained = [m for m, lv in ctx.levels.items() if lv >= 1]
    if trained:
        paras.append(
            f"'{display_name(COMBINED)}' (a state counts if any of {len(trained)} levels is not "
            f"rejected) has {len(trained)} chances against uniform's one; it is shown after, in "
            "'Headline tables', and is no like-for-like comparison."
        )
    items = (
        [
            TableItem(
                "headline_box",
                "Each level and uniform, per n_limit (headline.csv)",
                pd.concat(tables, ignore_index=True),
                csv=False,
            )
        ]
        if tables
        else []
    )
    return [Section("headline", "Headline", paras, tables=items)]  # fmt: skip


def predictive_section(ctx: ReportContext) -> list[Section]:
    """Held-out log-likelihood per step of each level, uniform and the empirical model."""
    pred = predictive(ctx)
    if pred is None:
        return []
    u = uncertainty_settings(ctx.meta)
    t = pred.table
    shown = pd.DataFrame({
        "set": t["set"], "model": t["model"],
        "nats per step": t["ll_per_step"],
        "interval": [_ci(a, b, 3) for a, b in zip(t["ci_low"], t["ci_high"], strict=True)],
        "minus uniform": t["vs_uniform"],
        "uniform interval": [_ci(a, b, 3) for a, b in
                             zip(t["vs_uniform_low"], t["vs_uniform_high"], strict=True)],
        "minus empirical": t["vs_empirical"],
        "empirical interval": [_ci(a, b, 3) for a, b in
                               zip(t["vs_empirical_low"], t["vs_empirical_high"], strict=True)],
        "steps": t["n_steps"], "drivers": t["n_drivers"],
    })  # fmt: skip
    grid = ", ".join(f"{a:g}" for a in u.smoothing_grid)
    chosen = ", ".join(f"{a:g}" for a in pred.smoothing)
    paras = [
        "How probable does each model make the actions of drivers it has not seen? The mean "
        "log-likelihood per decision step (nats; uniform is -log 7 = -1.946) on held-out "
        f"drivers: the drivers are split into {u.folds} folds, and each fold is predicted by "
        "every level's observable model, by uniform, and by the empirical model: the other "
        "folds' action counts in each state, smoothed toward their marginal action "
        "distribution with alpha pseudo-steps (a state they never visited gets the "
        f"marginal). alpha is chosen from {{{grid}}} by {u.inner_folds}-fold cross-validation "
        f"over the other folds' drivers (chosen per fold: {chosen}). The levels are fixed "
        "before the data are seen, so they are only evaluated. Every pmf is floored as the "
        "validation floors it.",
        "A level that predicts worse than the empirical model leaves structure in the data "
        "that a table of frequencies of other drivers captures. 'all': every step; 'common': "
        "the steps in states every level's model was estimated from enough visits in. "
        f"Intervals: {100 * u.ci:g}%, {u.n_boot:,} bootstrap resamples of the drivers, "
        f"differences paired ({PREDICTIVE_NAME}).",
    ]
    item = TableItem("predictive_wide", "Held-out log-likelihood per step (nats)", shown,
                     digits=3, csv=False)  # fmt: skip
    csv = TableItem(
        PREDICTIVE_NAME.removesuffix(".csv"),
        "Held-out log-likelihood per step of each level, uniform and the empirical model, "
        "with driver-bootstrap intervals and paired differences",
        t,
    )
    return [Section("predictive", "Prediction of held-out drivers", paras, tables=[item],
                    extra_csv=[csv])]  # fmt: skip


def seed_spread(rows: pd.DataFrame) -> pd.DataFrame:
    """Per n_limit, set and model: the number of seeds and the min, median, max, mean and
    standard deviation of the pooled percentage across them."""
    g = rows.groupby(["n_limit", "set", "model"], observed=True, sort=False)["pct"]
    out = g.agg(seeds="size", min="min", median="median", max="max", mean="mean",
                sd=lambda x: float(np.std(x, ddof=1)) if len(x) > 1 else np.nan)  # fmt: skip
    return out.reset_index()[list(SPREAD_COLUMNS)]


def seeds_section(ctx: ReportContext) -> list[Section]:
    """The headline of every training seed of ``run --seeds N`` and its spread."""
    recorded = ctx.meta.get("seeds")
    if not isinstance(recorded, dict) or not recorded.get("rows"):
        return []
    rows = pd.DataFrame(recorded["rows"])[list(SEEDS_COLUMNS)]
    spread = seed_spread(rows)
    seeds = sorted({int(s) for s in rows["seed"]})
    shown = spread.assign(model=spread["model"].map(display_name))
    paras = [
        f"The levels trained with {len(seeds)} training seeds ({', '.join(map(str, seeds))}; "
        "the report's other sections use the first), each made into observable models and "
        "validated against the same drivers: the spread of the pooled % of states not "
        "rejected across seeds, per n_limit, set and model (seed_spread.csv; every seed's "
        "numbers in seeds.csv). The bootstrap intervals elsewhere are over drivers for one "
        "training; this is the training's own variability."
    ]
    return [Section("seeds", "Training seeds: the spread of the headline", paras,
                    tables=[TableItem("seed_spread_wide", "Across training seeds (%)", shown,
                                      csv=False)],
                    extra_csv=[TableItem("seeds", "Per training seed, n_limit, set and model: "
                                         "pooled % of states not rejected", rows),
                               TableItem("seed_spread", "Per n_limit, set and model: min, "
                                         "median, max, mean and sd of the pooled % across "
                                         "training seeds", spread)])]  # fmt: skip


__all__ = [
    "DISPLAY_NAMES",
    "SEEDS_COLUMNS",
    "SPREAD_COLUMNS",
    "display_name",
    "headline_box",
    "intervals",
    "predictive",
    "predictive_section",
    "seed_spread",
    "seeds_section",
    "uncertainty_settings",
]
