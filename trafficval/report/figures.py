"""The report's figures: pure functions from tables to matplotlib figures.

Figures are built on :class:`matplotlib.figure.Figure` with the Agg canvas, never
through ``pyplot``, so drawing needs no display and leaves no global state. Each
model has one colour everywhere (:func:`model_color`). Per-driver figures never
draw one mark per driver: with thousands of drivers that is unreadable, so
drivers are sorted and drawn as one step line per model (x: the share of drivers,
y: the percentage), which reads as "x % of drivers have at least y % of their
states modelled".

References
----------
Albaba et al. (2019), Figs. 3-5: per-driver percentages of successfully modelled
states for level-1..3 and the uniform baseline, their difference and histograms.
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")

import numpy as np
import numpy.typing as npt
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from trafficval.config import SpacesConfig
from trafficval.spaces import (
    ACTION_NAMES,
    N_ACTIONS,
    SLOT_NAMES,
    classify_action,
    classify_distance,
)

_FIXED = {
    "level-0": "#7f7f7f",
    "level-1": "#1f77b4",
    "level-2": "#ff7f0e",
    "level-3": "#2ca02c",
    "uniform": "#9467bd",
    "combined": "#d62728",
    "combined_bonferroni": "#8c564b",
}
_EXTRA = ("#17becf", "#bcbd22", "#e377c2", "#393b79", "#637939")
CLASS_COLORS = ("#d95f02", "#7570b3", "#1b9e77")  # close/approaching, nominal/stable, far/dist.
PCT_LABEL = "states successfully modelled (% of compared)"
MODEL_TITLES = {"combined": "level-k combined", "combined_bonferroni": "combined (Bonferroni)"}


def model_color(name: str) -> str:
    """The one colour of a model in every figure."""
    if name in _FIXED:
        return _FIXED[name]
    digits = "".join(ch for ch in name if ch.isdigit())
    return _EXTRA[int(digits or 0) % len(_EXTRA)]


def model_title(name: str) -> str:
    return MODEL_TITLES.get(name, name)


def new_figure(width: float = 7.0, height: float = 4.0) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def to_png(fig: Figure, dpi: int) -> bytes:
    """PNG bytes of a figure (what is written to disk and embedded in the HTML)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _pct_axis(ax: matplotlib.axes.Axes) -> None:
    ax.set_ylim(-2, 102)
    ax.set_yticks(np.arange(0, 101, 20))
    ax.grid(True, alpha=0.3)


def _sorted_stairs(ax: matplotlib.axes.Axes, values: npt.ArrayLike, **kw: object) -> int:
    v = np.sort(np.asarray(values, dtype=np.float64))[::-1]
    if v.size == 0:
        return 0
    # one step per run of equal values: the same line, drawn from a few hundred segments
    # instead of one per driver (per-driver percentages take few distinct values)
    starts = np.concatenate([[0], np.flatnonzero(v[1:] != v[:-1]) + 1])
    edges = 100.0 * np.concatenate([starts, [v.size]]) / v.size
    ax.stairs(v[starts], edges, baseline=None, **kw)  # type: ignore[arg-type]
    return int(v.size)


def _no_data(ax: matplotlib.axes.Axes, text: str = "no compared states") -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")


def sorted_percentages(
    pct: pd.DataFrame, models: Sequence[str], title: str, *, reference: str | None = None
) -> Figure:
    """Per-driver percentages as sorted step lines, one per model.

    ``pct`` has one column per model (NaN where the driver had no compared state).
    ``reference`` is drawn thin and dashed, for context.
    """
    fig = new_figure()
    ax = fig.add_subplot()
    drawn = 0
    for m in models:
        if m not in pct.columns:
            continue
        vals = pct[m].dropna()
        ref = m == reference
        n = _sorted_stairs(
            ax,
            vals,
            color=model_color(m),
            linewidth=1.2 if ref else 2.0,
            linestyle="--" if ref else "-",
            label=f"{model_title(m)} ({len(vals):,} drivers, mean {vals.mean():.1f} %)"
            if len(vals)
            else f"{model_title(m)} (no drivers)",
        )
        drawn += n
    if not drawn:
        _no_data(ax)
    _pct_axis(ax)
    ax.set_xlim(0, 100)
    ax.set_xlabel("drivers, sorted by their percentage (% of drivers with a compared state)")
    ax.set_ylabel(PCT_LABEL)
    ax.set_title(title)
    if drawn:
        ax.legend(
            loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, fontsize="small", frameon=False
        )
    return fig


def difference(diffs: Sequence[tuple[str, pd.Series, str]], title: str) -> Figure:
    """Per-driver differences (percentage points), drivers sorted by the difference.

    ``diffs`` holds ``(label, series, colour)``; the first is filled (green above 0,
    red below), the others are drawn as lines.
    """
    fig = new_figure()
    ax = fig.add_subplot()
    ax.axhline(0.0, color="0.2", linewidth=0.8)
    drawn = False
    for i, (label, s, color) in enumerate(diffs):
        v = np.sort(s.dropna().to_numpy(np.float64))[::-1]
        if v.size == 0:  # say so in the legend rather than silently omit the line
            ax.plot(
                [],
                [],
                color=color,
                linestyle="--" if i else "-",
                label=f"{label}: no driver compared with both",
            )
            continue
        drawn = True
        better, worse = (v > 0).mean() * 100, (v < 0).mean() * 100
        starts = np.concatenate([[0], np.flatnonzero(v[1:] != v[:-1]) + 1])  # runs, as above
        x = 100.0 * np.concatenate([starts, [v.size]]) / v.size
        v = v[starts]
        lab = f"{label}: better for {better:.1f} %, worse for {worse:.1f} % of drivers"
        if i == 0:
            xx = np.repeat(x, 2)[1:-1]
            vv = np.repeat(v, 2)
            ax.fill_between(xx, 0, vv, where=vv >= 0, color="#2ca02c", alpha=0.35, linewidth=0)
            ax.fill_between(xx, 0, vv, where=vv <= 0, color="#d62728", alpha=0.35, linewidth=0)
            ax.stairs(v, x, baseline=None, color=color, linewidth=1.5, label=lab)
        else:
            ax.stairs(v, x, baseline=None, color=color, linewidth=1.5, linestyle="--", label=lab)
    if not drawn:
        _no_data(ax, "no driver compared with both")
    drawn = drawn or bool(diffs)
    ax.set_xlim(0, 100)
    # symmetric, just wide enough: small differences stay readable
    big = max(
        [float(np.nanmax(np.abs(s.to_numpy(np.float64)))) for _, s, _ in diffs if s.notna().any()]
        + [0.0]
    )
    top = min(105.0, max(5.0, 1.15 * big))
    ax.set_ylim(-top, top)
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("drivers, sorted by the difference (% of drivers)")
    ax.set_ylabel("difference (percentage points)")
    ax.set_title(title)
    if drawn:
        ax.legend(
            loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=1, fontsize="small", frameon=False
        )
    return fig


def histogram(pct: pd.DataFrame, models: Sequence[str], title: str) -> Figure:
    """Histogram of per-driver percentages (5 % bins, the last one includes 100 %)."""
    fig = new_figure()
    ax = fig.add_subplot()
    edges = np.arange(0.0, 100.1, 5.0)
    shown = [m for m in models if m in pct.columns and not pct[m].dropna().empty]
    width = 5.0 * 0.9 / max(len(shown), 1)
    drawn = bool(shown)
    for i, m in enumerate(shown):  # side-by-side bars: no model hides another
        vals = pct[m].dropna().to_numpy(np.float64)
        counts, _ = np.histogram(vals, bins=edges)
        ax.bar(
            edges[:-1] + 0.25 + width * (i + 0.5),
            100.0 * counts / vals.size,
            width=width,
            color=model_color(m),
            label=f"{model_title(m)} ({vals.size:,} drivers)",
        )
    if not drawn:
        _no_data(ax)
    ax.set_xlim(0, 100)
    ax.set_xticks(np.arange(0, 101, 10))
    ax.set_xlabel(PCT_LABEL)
    ax.set_ylabel("drivers (% of drivers, 5 % bins)")
    ax.grid(True, alpha=0.3)
    ax.set_title(title)
    if drawn:
        ax.legend(
            loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, fontsize="small", frameon=False
        )
    return fig


def _band_label(
    ax: matplotlib.axes.Axes, lo: float, hi: float, text: str, span: float, color: str = "black"
) -> None:
    narrow = (hi - lo) < 0.08 * span
    ax.text(
        (lo + hi) / 2,
        0.80 if narrow else 0.97,
        text,
        ha="center",
        va="top",
        transform=ax.get_xaxis_transform(),
        fontsize="x-small" if narrow else "small",
        color=color,
        bbox={"facecolor": "white", "alpha": 0.8, "linewidth": 0, "pad": 1} if narrow else None,
    )


def front_gaps(gap_m: npt.ArrayLike, spaces: SpacesConfig) -> Figure:
    """Distribution of front gaps with the close / nominal / far bands of the state space.

    The band shares come from :func:`trafficval.spaces.classify_distance`, the
    quantiser itself, so they are exactly the data's distance classes.
    """
    gap = np.asarray(gap_m, dtype=np.float64)
    seen = gap[np.isfinite(gap)]
    top = max(spaces.sight_m * 1.5, float(np.percentile(seen, 99)) if seen.size else 0.0)
    share = 100.0 * np.bincount(classify_distance(gap, spaces), minlength=3) / max(gap.size, 1)
    fig = new_figure()
    ax = fig.add_subplot()
    bands = (
        (0.0, spaces.close_m, "close"),
        (spaces.close_m, spaces.far_m, "nominal"),
        (spaces.far_m, top, "far (incl. absent)"),
    )
    for k, ((lo, hi, name), color) in enumerate(zip(bands, CLASS_COLORS, strict=True)):
        ax.axvspan(lo, hi, color=color, alpha=0.12, linewidth=0)
        at_hi = min(hi, spaces.sight_m) if name.startswith("far") else hi  # clear of the line
        _band_label(ax, lo, at_hi, f"{name}\n{share[k]:.1f} %", top, color)
    if seen.size:
        ax.hist(
            np.clip(seen, 0, top),
            bins=list(np.linspace(0, top, 61)),
            color="0.35",
            histtype="stepfilled",
            alpha=0.75,
        )
    else:
        _no_data(ax, "no front vehicle in any step")
    ax.axvline(spaces.sight_m, color="0.2", linestyle=":", linewidth=1.2)
    ax.text(
        spaces.sight_m,
        0.6,
        f" sight range {spaces.sight_m:g} m\n (beyond: far)",
        transform=ax.get_xaxis_transform(),
        fontsize="small",
    )
    absent = 100.0 * np.mean(~np.isfinite(gap)) if gap.size else 0.0
    ax.set_xlim(0, top)
    ax.set_ylim(0, ax.get_ylim()[1] * 1.25)
    ax.set_xlabel(
        f"front gap (m), gaps beyond {top:.0f} m in the last bin; {absent:.1f} % of "
        "steps have no front vehicle"
    )
    ax.set_ylabel("decision steps")
    ax.set_title("Front gap per decision step and the distance classes (% of steps)")
    return fig


def accelerations(accel: npt.ArrayLike, spaces: SpacesConfig) -> Figure:
    """Mean acceleration per (non-lane-change) step with the action-class boundaries.

    The class shares come from :func:`trafficval.spaces.classify_action`.
    """
    a = np.asarray(accel, dtype=np.float64)
    a = a[np.isfinite(a)]
    lim = max(spaces.hard_mps2 * 2.0, 6.0)
    share = (
        100.0
        * np.bincount(classify_action(a, np.zeros(a.size), spaces), minlength=N_ACTIONS)
        / max(a.size, 1)
    )
    fig = new_figure()
    ax = fig.add_subplot()
    m, h = spaces.maintain_mps2, spaces.hard_mps2
    classes = (
        (-lim, -h, "hard decel.", 4),
        (-h, -m, "decelerate", 2),
        (-m, m, "maintain", 0),
        (m, h, "accelerate", 1),
        (h, lim, "hard accel.", 3),
    )
    colors = ("#d62728", "#ff9896", "#7f7f7f", "#98df8a", "#2ca02c")
    for (lo, hi, name, k), color in zip(classes, colors, strict=True):
        ax.axvspan(lo, hi, color=color, alpha=0.15, linewidth=0)
        _band_label(ax, lo, hi, f"{name.replace(' ', chr(10))}\n{share[k]:.1f} %", 2 * lim)
    for x in (-h, -m, m, h):
        ax.axvline(x, color="0.3", linewidth=0.8)
    if a.size:
        ax.hist(
            np.clip(a, -lim, lim),
            bins=list(np.linspace(-lim, lim, 97)),
            color="0.35",
            histtype="stepfilled",
            alpha=0.75,
        )
    else:
        _no_data(ax, "no steps")
    ax.set_yscale("symlog", linthresh=10)
    ax.set_xlim(-lim, lim)
    ax.set_ylim(0, ax.get_ylim()[1] * 8)
    ax.set_xlabel(f"mean acceleration over the step (m/s²); beyond ±{lim:g} in the end bins")
    ax.set_ylabel("decision steps (log scale above 10)")
    ax.set_title(f"Acceleration per step (no lane changes); classes at ±{m:g}, ±{h:g} m/s²")
    return fig


def action_shares(shares: pd.Series) -> Figure:
    """Share of each action among decision steps (bars in the KS test's order)."""
    fig = new_figure(7.0, 3.4)
    ax = fig.add_subplot()
    x = np.arange(len(ACTION_NAMES))
    vals = shares.reindex(list(ACTION_NAMES)).fillna(0.0).to_numpy(np.float64)
    bars = ax.bar(x, vals, color="#4c72b0")
    ax.bar_label(bars, labels=[f"{v:.1f} %" for v in vals], fontsize="small", padding=2)
    ax.set_xticks(x, [n.replace("_", "\n") for n in ACTION_NAMES])
    ax.set_ylim(0, max(vals.max() * 1.18, 1.0) if vals.size else 1.0)
    ax.set_ylabel("decision steps (%)")
    ax.set_xlabel("action (in the order of the KS test)")
    ax.set_title("Share of each action")
    ax.grid(True, axis="y", alpha=0.3)
    return fig


def state_components(table: pd.DataFrame) -> Figure:
    """Stacked shares of the distance and motion class of each slot, and lane position.

    ``table`` has index ``(component, slot)`` and columns ``class_0..class_2`` (%).
    """
    fig = new_figure(8.5, 4.6)
    axes = fig.subplots(1, 3, width_ratios=(5, 5, 2.2), sharey=False)
    specs = (
        ("distance", "distance", ("close", "nominal", "far")),
        ("motion", "motion", ("approaching", "stable", "distancing")),
        ("lane position", "lane", ("leftmost", "middle", "rightmost")),
    )
    for ax, (comp, title, names) in zip(axes, specs, strict=True):
        rows = table.loc[comp] if comp in table.index.get_level_values(0) else None
        slots = list(SLOT_NAMES) if comp != "lane position" else ["ego lane"]
        y = np.arange(len(slots))
        left = np.zeros(len(slots))
        for k, (name, color) in enumerate(zip(names, CLASS_COLORS, strict=True)):
            vals = (
                rows[f"class_{k}"].reindex(slots).fillna(0.0).to_numpy(np.float64)
                if rows is not None
                else np.zeros(len(slots))
            )
            ax.barh(y, vals, left=left, color=color, label=name, height=0.7)
            for yi, (l0, v) in enumerate(zip(left, vals, strict=True)):
                if v >= 12:
                    ax.text(
                        l0 + v / 2,
                        yi,
                        f"{v:.0f}",
                        ha="center",
                        va="center",
                        fontsize="x-small",
                        color="white",
                    )
            left += vals
        ax.set_yticks(y, [s.replace("_", " ") for s in slots])
        ax.invert_yaxis()
        ax.set_xlim(0, 100)
        ax.set_xlabel("steps (%)")
        ax.set_title(title)
        ax.legend(
            loc="upper center",
            bbox_to_anchor=(0.5, -0.2),
            fontsize="x-small",
            ncol=1 if comp == "lane position" else 3,
            frameon=False,
        )
    fig.suptitle("State components: class shares per neighbour slot")
    return fig
