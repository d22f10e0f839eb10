"""The report's general section builders (``ReportContext -> list[Section]``), in page order.

:func:`overview`, :func:`headline_tables`, :func:`per_n_limit`, :func:`data` and
:func:`provenance`; the training diagnostics (:mod:`trafficval.report.training`) and
the recovery of known drivers (:mod:`trafficval.report.recovery`) come between
:func:`data` and :func:`provenance` (:func:`trafficval.report.default_sections`).

References
----------
Albaba et al. (2019), Sec. V and Figs. 3-5; Conover (1972) for the p-values.
"""

from __future__ import annotations

import dataclasses
import platform

import numpy as np
import pandas as pd

from trafficval import __version__
from trafficval.config import SpacesConfig
from trafficval.report import figures as fg
from trafficval.report.model import (
    FigureItem,
    ReportContext,
    Section,
    TableItem,
    config_rows,
    figure_item,
)
from trafficval.spaces import ACTION_NAMES, N_ACTIONS, SLOT_NAMES
from trafficval.validate import (
    COMBINED,
    COMBINED_BONFERRONI,
    DRIVER_KEYS,
    decision_changes,
    other_method,
)


def _figure(ctx: ReportContext, name: str, caption: str, fig: fg.Figure) -> FigureItem:
    return figure_item(ctx.config, name, caption, fig)


def _vcfg(ctx: ReportContext) -> dict[str, object]:
    return dict(ctx.meta.get("config", {}).get("validate", {}))


_TEST_NAMES = {
    "exact": "the discrete Kolmogorov-Smirnov test (exact p-values)",
    "conover": "the discrete Kolmogorov-Smirnov test (Conover's p-values)",
    "prob": "the exact multinomial test (order-invariant)",
    "llr": "the exact likelihood-ratio test (order-invariant)",
    "chisq": "the exact Pearson X^2 test (order-invariant)",
}


def overview(ctx: ReportContext) -> list[Section]:
    v = _vcfg(ctx)
    n_drivers = len(ctx.results[list(DRIVER_KEYS)].drop_duplicates())
    levels = [m for m, lv in ctx.levels.items() if lv >= 1]
    paras = [
        f"{n_drivers:,} drivers; models: {', '.join(ctx.models)}; n_limit: "
        f"{', '.join(map(str, ctx.n_limits))}. For every driver, every state the driver "
        "visited and every model, the driver's 7 action counts in that state are tested "
        f"with {_TEST_NAMES.get(str(v.get('method', '?')), str(v.get('method', '?')))} "
        "against the model's action distribution; a state is successfully modelled when the "
        "test "
        f"does not reject at alpha = {v.get('alpha', '?')} (Albaba et al. 2019).",
        "A state is compared only if the driver was in it at least n_limit times and the "
        "model's distribution there is estimated from at least max(n_limit, "
        f"{v.get('min_model_visits', '?')}) visits (recorded steps of an observable model, "
        "training visits of a policy; the uniform baseline, 1/7 per action, has none, so only "
        "the driver's filter applies). Models: "
        + (
            "each level's observable action distribution (the level simulated, recorded "
            "through the observation window and the measurement model, ingested like the data)"
            if v.get("models", "observable") == "observable"
            else "the policy tables (chosen actions: the paper's literal procedure)"
        )
        + ". Action "
        f"probabilities below {v.get('floor', '?')} are raised to it and renormalised, for the "
        "model"
        + (
            " and for the driver (the paper's procedure)"
            if v.get("floor_driver", True)
            else " only (textbook test)"
        )
        + ".",
        "The like-for-like comparison, one test per state for each side on the same states, "
        "is a single level against the uniform baseline on the common set (states compared "
        "for every model): the headline box leads with it. "
        f"Level-k combined ('combined (any level)'): a state counts as modelled if at least "
        f"one of {', '.join(levels)} is not rejected, among the states compared for at least "
        f"one level. That gives it {len(levels)} chances against the baseline's one, so it "
        "is shown after the single levels. 'combined (any level at alpha/L, more lenient)' "
        f"({COMBINED_BONFERRONI} in the CSVs) tests each level at alpha / {len(levels)} "
        "(Bonferroni): a smaller alpha makes rejections rarer, so this percentage is at least "
        "the combined one; it bounds the chance of rejecting a true level anywhere in the "
        "family, it does not take away the extra chances, and it is no fair comparison.",
    ]
    shown, method = paras[:1], paras[1:]  # the filters and the combined model: folded
    if ctx.steps is None:
        shown.append(
            "The data figures (gaps, accelerations, action and state shares) need "
            "the decision-step table: run trafficval report with --steps."
        )
    return [Section("overview", "What is compared", shown, method=method)]


def _side_by_side(df: pd.DataFrame, keys: list[str], cols: dict[str, str]) -> pd.DataFrame:
    """One row per ``keys``; the columns of set 'all' then of set 'common'."""
    parts = []
    for set_ in ("all", "common"):
        sub = df[df["set"] == set_].set_index(keys)[list(cols)]
        parts.append(sub.rename(columns={c: f"{set_}: {n}" for c, n in cols.items()}))
    out = parts[0].join(parts[1], how="outer").reset_index()
    for c in out.columns:  # counts stay integers (the outer join made them float)
        if str(c).endswith((": drivers", ": states")):
            out[c] = out[c].astype("Int64")
    if "model" in out:
        order = {m: i for i, m in enumerate(df["model"].cat.categories)}
        out = out.sort_values(
            [k for k in keys if k != "model"] + ["model"],
            key=lambda c: c.map(order) if c.name == "model" else c,
        )
    return out.reset_index(drop=True)


def headline_tables(ctx: ReportContext) -> list[Section]:
    from trafficval.report.verdict import display_name, intervals, uncertainty_settings

    iv = intervals(ctx)
    u = uncertainty_settings(ctx.meta)
    ci_name = f"{100 * u.ci:g}% interval"
    head = ctx.headline.merge(
        iv[["n_limit", "set", "model", "ci_low", "ci_high", "diff_uniform_pp", "diff_low",
            "diff_high"]].astype({"model": str, "set": str}),
        how="left",
        on=["n_limit", "set", "model"],
    ) if not iv.empty else ctx.headline.assign(ci_low=np.nan, ci_high=np.nan)  # fmt: skip
    head["model"] = pd.Categorical(head["model"].astype(str),
                                   categories=ctx.headline["model"].cat.categories)  # fmt: skip
    head["set"] = pd.Categorical(head["set"].astype(str), categories=["all", "common"])
    head["interval"] = [
        "-" if not (np.isfinite(a) and np.isfinite(b)) else f"[{a:.1f}, {b:.1f}]"
        for a, b in zip(head["ci_low"], head["ci_high"], strict=True)
    ]
    cols = {
        "drivers": "drivers",
        "compared_states": "states",
        "pooled_pct": "pooled %",
        "interval": ci_name,
        "mean_pct": "mean %",
        "median_pct": "median %",
    }
    per = []
    for lim in ctx.n_limits:
        sub = _side_by_side(head[head["n_limit"] == lim], ["model"], cols)
        sub["model"] = sub["model"].astype(str).map(display_name)
        # folded: the headline box above has the common set's numbers; these are the detail
        per.append(TableItem(f"headline_n{lim}",
                             f"n_limit = {lim}: every model on all and on common states",
                             sub, csv=False, collapsed=True))  # fmt: skip
    fair = ctx.comparisons[ctx.comparisons["model"].astype(str) != COMBINED_BONFERRONI]
    comp = fair.assign(better=100 * fair["better"], worse=100 * fair["worse"])
    comp_t = _side_by_side(
        comp,
        ["n_limit", "model"],
        {
            "drivers": "drivers",
            "mean_diff_pct": "mean diff (pp)",
            "better": "better (% drivers)",
            "worse": "worse (% drivers)",
        },
    )
    comp_t["model"] = comp_t["model"].astype(str).map(display_name)
    paras = [
        "Per n_limit and model: drivers with at least one compared state, compared states, "
        f"the pooled percentage modelled (all states together) with its {ci_name} (the "
        f"drivers resampled {u.n_boot:,} times: a driver's states are dependent), and the "
        "mean and median of the drivers' percentages. 'common': only states compared for "
        "every model, where one level against uniform is the like-for-like comparison; "
        "'all': each model's own compared states. 'combined (any level)' has one chance per "
        "level against uniform's one, and 'combined (any level at alpha/L, more lenient)' is "
        "more lenient still. All rows, with modelled-state counts, the intervals and each "
        "model's paired difference from uniform, are in headline.csv; the per-driver "
        "numbers in summary.csv.",
        "Model - uniform: per-driver differences of the percentages in percentage points "
        "(pp), over drivers compared with both, and the shares of drivers for which the "
        "model is better or worse (comparisons.csv). A single level on 'common' is the "
        "like-for-like comparison; combined on 'all' is the paper's, with its extra chances.",
    ]
    comp_item = TableItem("comparisons_wide", "Model - uniform, per driver", comp_t, csv=False)
    csv = [
        TableItem(
            "headline",
            "Per n_limit, set (all, common) and model: drivers, compared "
            "and modelled states, pooled, mean and median % modelled, the pooled %'s "
            "driver-bootstrap interval and the paired difference from uniform",
            head.drop(columns=["interval"]),
        ),
        TableItem(
            "comparisons",
            "Each model against uniform per driver: mean difference "
            "(pp), shares of drivers better and worse",
            ctx.comparisons,
        ),
        TableItem(
            "summary",
            "Per driver, n_limit and model: compared and modelled states and the % modelled",
            ctx.summary,
        ),
    ]
    return [
        Section("headline-tables", "Headline tables", paras, tables=[*per, comp_item],
                extra_csv=csv)
    ]  # fmt: skip


def _wide(ctx: ReportContext, lim: int, set_: str) -> pd.DataFrame:
    s = ctx.summary[(ctx.summary["n_limit"] == lim) & (ctx.summary["set"] == set_)]
    return s.set_index([*DRIVER_KEYS, "model"])["pct"].unstack("model")


def per_n_limit(ctx: ReportContext) -> list[Section]:
    out = []
    levels = [m for m, lv in sorted(ctx.levels.items(), key=lambda kv: kv[1]) if lv >= 0]
    for lim in ctx.n_limits:
        wide, common = _wide(ctx, lim, "all"), _wide(ctx, lim, "common")
        figs = [
            _figure(
                ctx,
                f"levels_n{lim}",
                f"n_limit = {lim}: per-driver percentage of compared states successfully "
                "modelled, for each level; each line is the drivers sorted by their "
                "percentage.",
                fg.sorted_percentages(wide, levels, f"Each level, n_limit = {lim}"),
            ),
            _figure(
                ctx,
                f"uniform_n{lim}",
                f"n_limit = {lim}: the same for the uniform baseline (level-k combined, thin, "
                "for reference).",
                fg.sorted_percentages(
                    wide,
                    ["uniform", COMBINED],
                    f"Uniform baseline, n_limit = {lim}",
                    reference=COMBINED,
                ),
            ),
        ]
        diffs = []
        if COMBINED in wide and "uniform" in wide:
            diffs.append(
                (
                    "combined − uniform (all states)",
                    wide[COMBINED] - wide["uniform"],
                    fg.model_color(COMBINED),
                )
            )
        if COMBINED in common and "uniform" in common:
            diffs.append(
                (
                    "combined − uniform (common set)",
                    common[COMBINED] - common["uniform"],
                    "0.25",
                )
            )
        figs.append(
            _figure(
                ctx,
                f"difference_n{lim}",
                f"n_limit = {lim}: per-driver difference of the percentages, level-k combined "
                "minus uniform (filled: blue, hatched // where combined is better; orange, "
                "dotted where it is worse), and the same on the "
                "common set of states (dashed).",
                fg.difference(diffs, f"Combined − uniform, n_limit = {lim}"),
            )
        )
        figs.append(
            _figure(
                ctx,
                f"histogram_n{lim}",
                f"n_limit = {lim}: distribution of the drivers' percentages, level-k combined "
                "and uniform.",
                fg.histogram(wide, [COMBINED, "uniform"], f"Drivers' percentages, n_limit = {lim}"),
            )
        )
        out.append(Section(f"n-limit-{lim}", f"n_limit = {lim}", figures=figs))
    return out


def decision_changes_section(ctx: ReportContext) -> list[Section]:
    """Cells whose decision differs between the configured test and the other family's
    (:func:`trafficval.validate.decision_changes`); nothing for results without
    ``pvalue_other``."""
    method = str(_vcfg(ctx).get("method", "exact"))
    other = str(ctx.meta.get("other_method") or other_method(method))
    alpha = float(str(_vcfg(ctx).get("alpha", 0.05)))
    table = decision_changes(ctx.results, alpha=alpha, method=method, other=other)
    if table.empty:
        return []
    shown = pd.DataFrame({
        "n_limit": table["n_limit"], "model": table["model"].astype(str),
        "cells": table["cells"],
        f"rejected by {method} (%)": 100.0 * table["rejected"] / table["cells"],
        f"rejected by {other} (%)": 100.0 * table["rejected_other"] / table["cells"],
        f"only {method}": table["only_method"], f"only {other}": table["only_other"],
        "changed (%)": table["changed_pct"],
    })  # fmt: skip
    ks = method in ("exact", "conover")
    paras = [
        "The Kolmogorov-Smirnov test runs over the actions in the order "
        f"{', '.join(ACTION_NAMES)}, which is no natural order: relabelling the actions "
        "changes its decisions. The exact multinomial test (prob), and the exact tests "
        "ordering the outcomes by the likelihood ratio (llr) or Pearson's X^2 (chisq), do "
        "not depend on the order (trafficval.stats.multinomial_test; they test the raw "
        "counts).",
        f"On the same cells, per n_limit and model: the cells rejected at alpha = {alpha:g} "
        f"by the test used here ({method}) and by "
        + (f"the exact multinomial test ({other})" if ks else f"the exact KS test ({other})")
        + ", the cells rejected by one only, and the share of cells whose decision differs "
        "(decision_changes.csv).",
    ]
    item = TableItem("decision_changes_wide", "Decisions that change", shown, csv=False)
    csv = TableItem(
        "decision_changes",
        f"Per n_limit and model: cells rejected by {method}, by {other}, by one only",
        table,
    )
    title = f"Decisions that change: {method} against {other}"
    return [Section("decision-changes", title, paras[1:], method=paras[:1], tables=[item],
                    extra_csv=[csv])]  # fmt: skip


def _component_table(steps: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for comp, suffix in (("distance", "distance"), ("motion", "motion")):
        for slot in SLOT_NAMES:
            v = steps[f"{slot}_{suffix}"].to_numpy(np.int64)
            rows.append((comp, slot, *(100.0 * np.bincount(v, minlength=3)[:3] / max(v.size, 1))))
    v = steps["lane_position"].to_numpy(np.int64)
    rows.append(
        ("lane position", "ego lane", *(100.0 * np.bincount(v, minlength=3)[:3] / max(v.size, 1)))
    )
    return pd.DataFrame(rows, columns=["component", "slot", "class_0", "class_1", "class_2"])


_CLASS_COLUMNS = {
    "class_0": "close / approaching / leftmost (%)",
    "class_1": "nominal / stable / middle (%)",
    "class_2": "far / distancing / rightmost (%)",
}
"""Readers' names of the state-component table's class columns."""


_INGEST_ROWS = {
    "rows_read": "rows read",
    "rows_other_locations": "rows of other locations (not used)",
    "vehicles": "vehicles",
    "frames": "frames",
    "decision_steps": "decision steps",
    "drivers": "drivers",
    "v_acc_clipped": "rows with v_Acc at the +-11.2 ft/s^2 clip",
    "frame_gaps": "gaps in vehicles' frames",
    "position_jumps": "position jumps kept (track continues)",
}


_EXCLUDED = {
    "rows_position_jump": "rows excluded: short position excursions (tracking glitches)",
    "partial_first": "steps excluded: partial first step of a track",
    "partial_last": "steps excluded: partial last step of a track",
    "missing_frames": "steps excluded: frames missing within the step",
    "off_mainline": "steps excluded: on or into a lane that is not modelled",
    "censored_edge": "steps excluded: a neighbour slot censored by the road's end",
}
"""Reader's labels of the ingest's exclusion reasons (rows of the file, or decision steps)."""


def _ingest_table(steps_meta: dict[str, object]) -> pd.DataFrame:
    """The ingest summary (counts, and every exclusion by reason) from the steps' metadata."""
    summary = steps_meta.get("summary")
    if not isinstance(summary, dict):
        return pd.DataFrame(columns=["what", "count"])
    rows = [(label, summary[k]) for k, label in _INGEST_ROWS.items() if k in summary]
    excluded = summary.get("excluded")
    if isinstance(excluded, dict):
        rows += [
            (_EXCLUDED.get(k, f"excluded: {k.replace('_', ' ')}"), v) for k, v in excluded.items()
        ]
    return pd.DataFrame(rows, columns=["what", "count"])


def data(ctx: ReportContext) -> list[Section]:
    if ctx.steps is None:
        return []
    steps = ctx.steps
    spaces = ctx.spaces
    if spaces is None:
        spaces = SpacesConfig()
    act = steps["action"].to_numpy(np.int64)
    shares = pd.Series(
        100.0 * np.bincount(act, minlength=N_ACTIONS) / max(act.size, 1), index=list(ACTION_NAMES)
    )
    comps = _component_table(steps)
    longitudinal = act < 5
    figs = [
        _figure(
            ctx,
            "front_gap",
            "Front gap at the start of each decision step, with the "
            f"distance classes (close < {spaces.close_m:g} m <= nominal <= "
            f"{spaces.far_m:g} m < far; absent or beyond {spaces.sight_m:g} m: far).",
            fg.front_gaps(steps["front_gap_m"].to_numpy(np.float64), spaces),
        ),
        _figure(
            ctx,
            "acceleration",
            "Mean acceleration over each decision step that is "
            "not a lane change, with the action-class boundaries.",
            fg.accelerations(steps["accel_mps2"].to_numpy(np.float64)[longitudinal], spaces),
        ),
        _figure(
            ctx,
            "speed",
            "Speed of the drivers at each decision step (the data's speed distribution), "
            "with its 10th, 50th and 90th percentile.",
            fg.speed_distribution(steps["v_mps"].to_numpy(np.float64), spaces),
        ),
        _figure(
            ctx,
            "actions",
            "Share of each action among all decision steps.",
            fg.action_shares(shares),
        ),
        _figure(
            ctx,
            "state_components",
            "Share of each class of each state component (numbers: %).",
            fg.state_components(comps.set_index(["component", "slot"])),
        ),
    ]
    act_t = pd.DataFrame(
        {
            "action": list(ACTION_NAMES),
            "steps": np.bincount(act, minlength=7),
            "share (%)": shares.to_numpy(),
        }
    )
    paras = [
        f"{len(steps):,} decision steps of "
        f"{len(steps[list(DRIVER_KEYS)].drop_duplicates()):,} drivers."
    ]
    ingest = _ingest_table(ctx.steps_meta or {})
    return [
        Section(
            "data",
            "The data",
            paras,
            figures=figs,
            tables=[
                *(
                    [TableItem("ingest", "What the ingest read, kept and left out", ingest)]
                    if len(ingest)
                    else []
                ),
                TableItem("actions", "Actions", act_t),
                TableItem(
                    "state_components",
                    "State components (% of steps in each class)",
                    comps.rename(columns=_CLASS_COLUMNS),
                ),
            ],
        )
    ]


def _recording_of(ctx: ReportContext) -> pd.DataFrame | None:
    """The observable models' recorded steps, beside the models the results name."""
    from pathlib import Path

    from trafficval.artifacts import read_parquet

    for item in ctx.meta.get("inputs", {}).get("policies", []):
        path = Path(str(item.get("path", ""))).parent / "recording.parquet"
        if path.is_file():
            try:
                return read_parquet(path)[0]
            except (OSError, ValueError):
                return None
    return None


def _realism_figure(data: pd.DataFrame, sim: pd.DataFrame) -> fg.Figure:
    from trafficval.realism import QUANTITIES, values

    fig = fg.new_figure(7.0, 5.0)
    cont = [q for q in QUANTITIES if q.kind == "continuous"]
    for i, q in enumerate(cont):
        ax = fig.add_subplot(2, 2, i + 1)
        d, s_ = values(data, q.name), values(sim, q.name)
        both = np.concatenate([d, s_]) if d.size + s_.size else np.zeros(1)
        lo, hi = np.nanquantile(both, [0.005, 0.995])
        bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 41)
        for vals, label, style in ((d, "data", "-"), (s_, "simulation", "--")):
            if vals.size:
                ax.hist(np.clip(vals, bins[0], bins[-1]), bins=bins.tolist(), density=True,
                        histtype="step", linestyle=style, linewidth=1.5,
                        color="#0072B2" if label == "data" else "#D55E00", label=label)  # fmt: skip
        ax.set_xlabel(f"{q.name} ({q.unit})")
        ax.set_ylabel("density")
        if i == 0:
            ax.legend(fontsize="small", frameon=False)
    fig.suptitle("Data and simulated traffic (the observable models' recording)")
    return fig


def realism(ctx: ReportContext) -> list[Section]:
    """Data and simulation side by side: does the simulated traffic look like the data?"""
    rows = ctx.meta.get("realism")
    if not rows:
        return []
    table = pd.DataFrame(rows)[["quantity", "unit", "data", "simulation", "distance", "metric"]]
    paras = [
        "Does the simulated traffic look like the data? The simulated side is the observable "
        "models' own recording: the levels simulated, recorded through the observation "
        "window and the measurement model and ingested by the data's code, so both sides are "
        "decision steps of one ingest. Continuous quantities: means and the 1-Wasserstein "
        "distance W1 (in the quantity's unit); classes: the total variation distance TV. A "
        "model that drives traffic unlike the data's is validated on states the data rarely "
        "visit."
    ]
    figs = []
    sim = _recording_of(ctx)
    if sim is not None and ctx.steps is not None and len(ctx.steps):
        figs.append(_figure(ctx, "realism", "Distributions of the data and of the simulated "
                            "traffic.", _realism_figure(ctx.steps, sim)))  # fmt: skip
    return [Section("realism", "Realism: data and simulated traffic", paras,
                    tables=[TableItem("realism", "Data and simulation side by side", table,
                                      digits=3)],
                    figures=figs)]  # fmt: skip


def model_choices(ctx: ReportContext) -> list[Section]:
    """Secondary results: the policy tables (chosen actions) and the other model traffic."""
    chosen = ctx.meta.get("chosen_actions")
    sens = ctx.meta.get("model_traffic_sensitivity")
    if not chosen and not sens:
        return []
    paras: list[str] = []
    tables: list[TableItem] = []

    def ordered(rows: list[dict[str, object]], cols: list[str], by: list[str]) -> pd.DataFrame:
        df = pd.DataFrame(rows)  # the metadata's JSON keeps no column order
        df = df[[c for c in cols if c in df.columns]]
        return df.sort_values([c for c in by if c in df.columns], kind="stable")

    result_cols = ["n_limit", "model", "states compared", "not rejected %",
                   "true level accepted %"]  # fmt: skip
    if chosen:
        paras.append(
            "Chosen actions, the paper's literal procedure: the same decision steps tested "
            "against the policy tables, i.e. the actions the level-k drivers choose, not the "
            "ones a trajectory file records of them (speed bounds, collisions, measurement "
            "noise and the section's edges come in between). It is not the headline because a "
            "correct model is rejected there for what the data cannot show."
        )
        tables.append(TableItem("chosen_actions", "Chosen actions: states not rejected "
                                "against the policy tables",
                                ordered(chosen, result_cols, ["n_limit", "model"])))  # fmt: skip
    if sens:
        paras.append(
            f"The traffic the observable models drive in is a choice: here "
            f"'{sens.get('used', '?')}' (an equal mix of all levels: 'mixture'; level-k "
            "drivers among level-(k-1) drivers, as in training: 'previous'). The models made "
            f"in '{sens.get('traffic', '?')}' traffic ({sens.get('rings', '?')} rings, another "
            "seed) are compared with them below: the total variation distance between the two "
            "distributions of each state both estimate from enough visits (a distance near 0 "
            "means the choice does not matter there), and the validation against them."
        )
        tables.append(TableItem("model_traffic_distance", "Observable models in the other "
                                "traffic: distance from the ones used",
                                ordered(sens.get("distance", []), ["level", "states", "mean TV",
                                        "90th percentile TV"], ["level"])))  # fmt: skip
        results = ordered(sens.get("results", []), result_cols, ["n_limit", "model"])
        tables.append(TableItem("model_traffic_results", "Validation against the models in "
                                "the other traffic", results))  # fmt: skip
    return [Section("model-choices", "Other models: chosen actions, other traffic", paras,
                    tables=tables)]  # fmt: skip


def provenance(ctx: ReportContext) -> list[Section]:
    m = ctx.meta
    rows = [
        ("report made by", f"trafficval {__version__} (Python {platform.python_version()})"),
        (
            "results made by",
            f"trafficval {m.get('trafficval_version', '?')} on "
            f"{m.get('created_utc', '?')} (Python {m.get('python', '?')}, numpy "
            f"{m.get('numpy', '?')}, scipy {m.get('scipy', '?')})",
        ),
    ]
    rows += [(f"validate.{k}", v) for k, v in config_rows(_vcfg(ctx))]
    for model in ctx.meta.get("models", []):
        md = model.get("metadata", {}) or {}
        seed = md.get("seed", md.get("synth", {}).get("seed") if md.get("synth") else None)
        if seed is None and not md:
            continue
        rows.append(
            (
                f"model {model.get('name')}",
                f"{md.get('kind', 'policy')}; seed {seed if seed is not None else '-'}; "
                f"trafficval {md.get('trafficval_version', '?')}; "
                f"settings digest {md.get('config_digest', '-')}",
            )
        )
    if ctx.spaces is not None:
        rows += [(f"spaces.{k}", v) for k, v in config_rows(dataclasses.asdict(ctx.spaces))]
    rows += [(f"report.{k}", v) for k, v in config_rows(ctx.config)]
    shown = ctx.shown_path
    files = [(shown(path), "SHA-256", sha) for path, sha in ctx.inputs.items()]
    inputs = m.get("inputs", {})
    if "steps" in inputs:
        st = inputs["steps"]
        sha = st.get("sha256")
        if sha is not None and any(row[2] == sha for row in files):  # the same step file
            files = [(f"{f} (the results' steps)" if h == sha else f, a, h) for f, a, h in files]
        elif st.get("path"):
            files.append((f"steps: {shown(st['path'])}", "SHA-256", sha))
        else:
            files.append(("steps: (in memory)", "", ""))
        for f in st.get("metadata", {}).get("inputs", []) or []:
            algo = "BLAKE2b-256" if "blake2b" in f else "SHA-256"  # older ingests: SHA-256
            files.append((f"  NGSIM: {f.get('name')}", algo, f.get("blake2b", f.get("sha256"))))
    for p in inputs.get("policies", []):
        files.append((f"policy: {shown(p.get('path', ''))}", "SHA-256", p.get("sha256")))
    if "truth" in inputs:
        t = inputs["truth"]
        files.append((f"truth: {shown(t.get('path', ''))}", "SHA-256", t.get("sha256")))
    if not files:
        files.append(("(no input files recorded)", "", ""))
    tables = [
        TableItem(
            "settings",
            "Settings and software",
            pd.DataFrame(rows, columns=["setting", "value"]),
            csv=False,
        ),
        TableItem(
            "inputs",
            "Inputs (content digests)",
            pd.DataFrame(files, columns=["file", "digest", "hex"]),
            csv=False,
        ),
    ]
    return [Section("provenance", "Settings, software and inputs", tables=tables)]
