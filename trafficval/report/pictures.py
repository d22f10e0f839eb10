"""Section builders of the report's pictures: the paper's figure and where models fail.

:func:`paper_section` draws the figure a paper prints (one panel per n_limit, every level,
the combined model and the uniform baseline in each), at ``report.width_in`` inches with
every text at ``report.font_pt`` points. :func:`failures_section` shows where the models
fail, for people who would rather look than read: the cells compared and modelled per
n_limit, the p-values per model and n_limit, the share modelled by the front vehicle's
distance and motion class, and the drivers' and models' action distributions in the most
visited states. Both are in :func:`trafficval.report.default_sections`.

References
----------
Albaba et al. (2019), Figs. 3-5: per-driver percentages of successfully modelled states.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd

from trafficval.config import SpacesConfig
from trafficval.policy import Policy
from trafficval.report import figures as fg
from trafficval.report.model import FigureItem, ReportContext, Section, figure_item
from trafficval.report.sections import _vcfg, _wide
from trafficval.spaces import N_ACTIONS, StateSpace
from trafficval.validate import COMBINED, COMBINED_BONFERRONI, COUNT_COLUMNS, DRIVER_KEYS

PRINT_DPI = 300
"""Resolution of the paper figure's PNG at least (the common minimum for colour images;
bitmapped line art wants ~1000 dpi, so print from the vector SVG or PDF)."""

TOP_STATES = 4
"""States drawn in the action-distribution figure (the most visited)."""


def _levels(ctx: ReportContext, lowest: int = 0) -> list[str]:
    return [m for m, lv in sorted(ctx.levels.items(), key=lambda kv: kv[1]) if lv >= lowest]


def paper_section(ctx: ReportContext) -> list[Section]:
    """The paper's figure: one panel per n_limit (shared y axis), every level, the combined
    model and the uniform baseline in each, ready for one journal column."""
    models = [*_levels(ctx), COMBINED, "uniform"]
    panels = [(lim, _wide(ctx, lim, "all")) for lim in ctx.n_limits]
    cfg = ctx.config
    fig = fg.paper_figure(panels, models, width_in=cfg.width_in, font_pt=cfg.font_pt)
    printed = dataclasses.replace(cfg, dpi=max(cfg.dpi, PRINT_DPI))
    caption = (
        "Per-driver percentage of compared states successfully modelled, one panel per "
        "n_limit: each line is the drivers sorted by their percentage, for every level, "
        f"{fg.model_title(COMBINED)} and the uniform baseline ({cfg.width_in:g} in wide, "
        f"text at {cfg.font_pt:g} pt; PNG at {printed.dpi} dpi"
        + (f", also {', '.join(f for f in cfg.formats if f != 'png')}" if
           any(f != "png" for f in cfg.formats) else "")
        + ")."
    )  # fmt: skip
    paras = [
        "The figure for a paper, at one journal column (report.width_in, report.font_pt; "
        "report.formats adds SVG and PDF). Every model has one colour, line style and "
        "marker in every figure of this report (the Okabe-Ito palette, colour-blind safe)."
    ]
    item = figure_item(printed, "paper_figure", caption, fig)
    return [Section("paper-figure", "The paper's figure", paras, figures=[item])]


def _cells(ctx: ReportContext) -> pd.DataFrame:
    """One row per compared (driver, state, n_limit, model) with ``modelled``; the
    combined model's rows added (modelled when any level >= 1 is not rejected)."""
    res = ctx.results
    keys = [*DRIVER_KEYS, "state", "n_limit"]
    base = res[[*keys, "model", "level", "pvalue"]].assign(
        model=res["model"].astype(str), modelled=~res["rejected"].to_numpy(bool)
    )
    lv = base[base["level"] >= 1]
    if lv.empty:
        return base
    comb = lv.groupby(keys, observed=True, sort=False)["modelled"].any().reset_index()
    comb = comb.assign(model=COMBINED, level=-2, pvalue=np.nan)
    return pd.concat([base, comb[base.columns]], ignore_index=True)


def _counts(cells: pd.DataFrame) -> pd.DataFrame:
    g = cells.groupby(["n_limit", "model"], observed=True)["modelled"]
    return g.agg(compared="size", modelled="sum").reset_index()


def _front_classes(
    cells: pd.DataFrame, spaces: SpacesConfig, model: str, lim: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    sub = cells[(cells["model"] == model) & (cells["n_limit"] == lim)]
    d, m, _ = StateSpace(spaces).decode(sub["state"].to_numpy(np.int64))
    k = d[:, 0] * 3 + m[:, 0]  # the front slot (the first digit)
    n = np.bincount(k, minlength=9).reshape(3, 3)
    ok = np.bincount(k, weights=sub["modelled"].to_numpy(np.float64), minlength=9).reshape(3, 3)
    return 100.0 * ok / np.maximum(n, 1), n.astype(np.int64)


def _driver_counts(ctx: ReportContext) -> pd.DataFrame:
    """Pooled action counts of all drivers per state (from the steps, else the results)."""
    if ctx.steps is not None and len(ctx.steps):
        st = ctx.steps
        table = pd.crosstab(st["state"], st["action"]).reindex(
            columns=range(N_ACTIONS), fill_value=0
        )
        return table
    res = ctx.results[ctx.results["n_limit"] == min(ctx.n_limits)]
    first = res[res["model"] == res["model"].iloc[0]]
    table = first.groupby("state")[list(COUNT_COLUMNS)].sum()
    table.columns = list(range(N_ACTIONS))
    return table


def _policies(ctx: ReportContext) -> dict[int, Policy]:
    """The compared models (level >= 0) by level, from the paths the results record: as
    recorded, else relative to the report inputs' folder or one of its parents (a path is
    recorded relative to where ``trafficval validate`` ran). ``{}`` if one is unreadable."""
    from trafficval.policy import PolicyError, load_policy

    bases = [b for p in ctx.inputs for b in Path(p).resolve().parents]
    out: dict[int, Policy] = {}
    for item in ctx.meta.get("inputs", {}).get("policies", []):
        path = Path(str(item.get("path", "")))
        if path.suffix != ".npz":
            continue
        tries = [path] if path.is_absolute() else [path, *(b / path for b in bases)]
        found = next((t for t in tries if t.is_file()), None)
        if found is None:
            return {}
        try:
            pol = load_policy(found.with_suffix(""))
        except (PolicyError, OSError, ValueError):
            return {}
        out[pol.level] = pol
    return out


def _top(counts: pd.DataFrame) -> list[int]:
    """The :data:`TOP_STATES` states with the most driver steps, most first."""
    totals = counts.sum(axis=1).sort_values(ascending=False, kind="stable")
    return [int(s) for s in totals.index[:TOP_STATES]]


def _action_panels(
    ctx: ReportContext,
) -> list[tuple[str, npt.NDArray[np.float64], dict[str, npt.NDArray[np.float64]],
                dict[str, str]]]:  # fmt: skip
    counts = _driver_counts(ctx)
    if counts.empty:
        return []
    pols = _policies(ctx)
    spaces = ctx.spaces or SpacesConfig()
    space = StateSpace(spaces)
    lim = min(ctx.n_limits)
    res = ctx.results[ctx.results["n_limit"] == lim]
    top = _top(counts)
    res = res[res["state"].isin(top)]  # a few states' rows: cheap to compare as strings
    res = res.assign(model=res["model"].astype(str))
    models = [m for m in _levels(ctx) if ctx.levels[m] in pols] + ["uniform"]
    panels = []
    for state in top:
        c = counts.loc[state].to_numpy(np.float64)
        pmfs: dict[str, npt.NDArray[np.float64]] = {}
        text: dict[str, str] = {}
        for m in models:
            if m == "uniform":
                pmfs[m] = np.full(N_ACTIONS, 1.0 / N_ACTIONS)
            else:
                pol = pols[ctx.levels[m]]
                if int(state) >= pol.probs.shape[0]:
                    continue
                pmfs[m] = np.asarray(pol.probs[int(state)], dtype=np.float64)
            rows = res[(res["model"] == m) & (res["state"] == state)]
            if len(rows):
                p = rows["pvalue"].to_numpy(np.float64)
                kept = 100 * np.mean(~rows["rejected"].to_numpy(bool))
                text[m] = f"median p {np.median(p):.2g}, {kept:.0f} % of {len(rows):,} not rejected"
            else:
                text[m] = "not compared"
        name = _wrap(_short_name(space, int(state)))
        title = f"state {int(state)}: {int(c.sum()):,} steps\n{name}"
        panels.append((title, c / max(c.sum(), 1.0), pmfs, text))
    return panels


_SLOT_ABBR = ("F", "FL", "FR", "RL", "RR")
_DIST_ABBR = ("close", "nom.", "far")
_MOTION_ABBR = ("appr.", "stable", "dist.")


def _short_name(space: StateSpace, state: int) -> str:
    """``F close/appr., FL far/dist., ...``: a state's name that fits a panel title."""
    try:
        d, m, lp = space.decode(np.array([state]))
    except ValueError:
        return f"state {state}"
    parts = [f"{_SLOT_ABBR[k]} {_DIST_ABBR[d[0, k]]}/{_MOTION_ABBR[m[0, k]]}"
             for k in range(len(_SLOT_ABBR))]  # fmt: skip
    if space.config.lane_position:
        parts.append(f"lane {('leftmost', 'middle', 'rightmost')[lp[0]]}")
    return ", ".join(parts)


def _wrap(text: str, width: int = 62) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(text, width))


def failures_section(ctx: ReportContext) -> list[Section]:
    """Where models fail: cells compared and modelled per n_limit, p-value histograms, %
    modelled by the front vehicle's class, actions in the most visited states."""
    cells = _cells(ctx)
    if cells.empty:
        return []
    alpha = float(str(_vcfg(ctx).get("alpha", 0.05)))
    present = set(cells["model"])
    order = [*_levels(ctx), COMBINED, COMBINED_BONFERRONI, "uniform"]
    models = [m for m in order if m in present] + sorted(present - set(order))
    tested = [m for m in models if m != COMBINED]
    figs: list[FigureItem] = [
        figure_item(ctx.config, "states_compared",
                    "Driver states (cells) compared (outline) and successfully modelled "
                    "(filled) per n_limit and model; the combined model counts a cell compared "
                    "for any level once.",
                    fg.states_compared(_counts(cells), models)),
    ]  # fmt: skip
    tested_cells = cells[cells["model"] != COMBINED]
    pvals: dict[tuple[str, int], npt.NDArray[np.float64]] = {}
    for m in tested:
        for lim in ctx.n_limits:
            sel = (tested_cells["model"] == m) & (tested_cells["n_limit"] == lim)
            pvals[(m, lim)] = tested_cells.loc[sel, "pvalue"].to_numpy(np.float64)
    figs.append(figure_item(
        ctx.config, "pvalues",
        "Histograms of the cells' p-values, a panel per n_limit and a line per model; the "
        f"mass left of the dotted line (alpha = {alpha:g}) is the rejected cells. A model "
        "the drivers follow puts little there.",
        fg.pvalue_histograms(pvals, tested, ctx.n_limits, alpha)))  # fmt: skip
    spaces = ctx.spaces or SpacesConfig()
    heat_models = [m for m in [*_levels(ctx), COMBINED, "uniform"] if m in present]
    try:
        tables = [(lim, m, *_front_classes(cells, spaces, m, lim))
                  for lim in ctx.n_limits for m in heat_models]  # fmt: skip
    except ValueError:  # state ids of another state space than the recorded one
        tables = []
    if tables:
        figs.append(figure_item(
            ctx.config, "front_classes",
            "Share of compared cells successfully modelled by the front vehicle's distance "
            "(rows) and motion (columns) class, per n_limit (panel rows) and model (panel "
            "columns; cells compared in brackets). Dark cells are where a model fails.",
            fg.class_heatmaps(tables)))  # fmt: skip
    panels = _action_panels(ctx)
    if panels:
        figs.append(figure_item(
            ctx.config, "top_state_actions",
            f"The {len(panels)} states the drivers visit most: the drivers' pooled action "
            "distribution (grey) and each model's; per model the median p-value of the "
            f"drivers' cells in the state at n_limit = {min(ctx.n_limits)} and the share "
            "not rejected.",
            fg.action_distributions(panels)))  # fmt: skip
    paras = [
        "Where the models fail. A cell is one driver's state at one n_limit; it is compared "
        "when the driver visited it at least n_limit times (and the model is estimated "
        "there), and successfully modelled when the test does not reject it."
    ]
    return [Section("failures", "Where the models fail", paras, figures=figs)]


__all__ = ["PRINT_DPI", "TOP_STATES", "failures_section", "paper_section"]
