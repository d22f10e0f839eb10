"""The report's figures: pure functions from tables to matplotlib figures.

Figures are built on :class:`matplotlib.figure.Figure` with the Agg canvas, never
through ``pyplot``, so drawing needs no display and leaves no global state. Each
model has one colour, line style, marker and hatch everywhere (:func:`model_style`, the
Okabe-Ito palette: colour-blind safe). Per-driver figures never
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
from dataclasses import dataclass
from typing import Any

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
from trafficval.validate import DISPLAY_NAMES

OKABE_ITO = {
    "black": "#000000",
    "orange": "#E69F00",
    "sky blue": "#56B4E9",
    "bluish green": "#009E73",
    "yellow": "#F0E442",
    "blue": "#0072B2",
    "vermillion": "#D55E00",
    "reddish purple": "#CC79A7",
}
"""Okabe & Ito's colour-blind-safe palette (Wong 2011, Nature Methods 8: 441)."""


@dataclass(frozen=True)
class Style:
    """How one model is drawn in every figure: colour, line style, marker and bar hatch."""

    color: str
    linestyle: str | tuple[int, tuple[int, ...]]
    marker: str
    hatch: str

    def line(self) -> dict[str, object]:
        """Keyword arguments of :meth:`matplotlib.axes.Axes.plot`."""
        return {"color": self.color, "linestyle": self.linestyle, "marker": self.marker}


# The seven models of a report get seven Okabe-Ito colours (yellow, weak on white, only
# for extra levels): under a deuteranopia or protanopia simulation (Machado et al. 2009)
# every pair stays >= 17 CIELAB units apart (tests/test_report_figures.py), and line
# styles, markers and hatches tell them apart without colour at all.
_STYLES = {
    "combined": Style(OKABE_ITO["black"], "-", "D", ""),
    "level-0": Style(OKABE_ITO["sky blue"], (0, (6, 2, 1, 2, 1, 2)), "v", ".."),
    "level-1": Style(OKABE_ITO["blue"], (0, (6, 2)), "o", "//"),
    "level-2": Style(OKABE_ITO["orange"], (0, (3, 1, 1, 1)), "s", "\\\\"),
    "level-3": Style(OKABE_ITO["bluish green"], (0, (1, 1)), "^", "xx"),
    "uniform": Style(OKABE_ITO["vermillion"], (0, (2, 4)), "X", "--"),
    "combined_bonferroni": Style(OKABE_ITO["reddish purple"], (0, (8, 2, 2, 2)), "P", "++"),
    # the population section's empirical type (never drawn beside the combined models)
    "empirical": Style("#999999", (0, (4, 1, 4, 4)), "h", "oo"),
}
_EXTRA = (  # level-4 and beyond
    Style(OKABE_ITO["yellow"], (0, (1, 2, 4, 2)), "*", "**"),
    Style("#8C510A", (0, (2, 1, 2, 4)), "d", "||"),
)
CLASS_COLORS = ("#d95f02", "#7570b3", "#1b9e77")  # close/approaching, nominal/stable, far/dist.
BETTER_COLOR, WORSE_COLOR = OKABE_ITO["blue"], OKABE_ITO["orange"]  # difference fills
PCT_LABEL = "states successfully modelled (% of compared)"
MODEL_TITLES = DISPLAY_NAMES  # as the tables, the README and the command line name them


def model_style(name: str) -> Style:
    """The one style of a model in every figure (the report's only palette)."""
    if name in _STYLES:
        return _STYLES[name]
    digits = "".join(ch for ch in name if ch.isdigit())
    return _EXTRA[int(digits or 0) % len(_EXTRA)]


def model_color(name: str) -> str:
    """The one colour of a model in every figure."""
    return model_style(name).color


def model_title(name: str) -> str:
    """A model's name for people (``combined_bonferroni`` is a column name)."""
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


def render(fig: Figure, formats: Sequence[str], dpi: int) -> dict[str, bytes]:
    """The figure in each of ``formats`` (``png``, ``svg``, ``pdf``), without the date the
    SVG and PDF writers would stamp on them, so the same report writes the same bytes."""
    out: dict[str, bytes] = {}
    for fmt in formats:
        if fmt == "png":
            out[fmt] = to_png(fig, dpi)
            continue
        buf = io.BytesIO()
        meta = {"Date": None} if fmt == "svg" else {"CreationDate": None}
        # TrueType (Type 42) fonts in the PDF: Type 3, matplotlib's default, is refused by
        # some publishers' PDF checks (IEEE PDF eXpress)
        with matplotlib.rc_context({"svg.hashsalt": "trafficval", "pdf.fonttype": 42}):
            fig.savefig(buf, format=fmt, dpi=dpi, metadata=meta)
        out[fmt] = buf.getvalue()
    return out


def _pct_axis(ax: matplotlib.axes.Axes) -> None:
    ax.set_ylim(-2, 102)
    ax.set_yticks(np.arange(0, 101, 20))
    ax.grid(True, alpha=0.3)


def _sorted_line(ax: matplotlib.axes.Axes, values: npt.ArrayLike, **kw: object) -> int:
    """Values sorted in decreasing order as a step line over the share of values (x, %),
    with a few markers (the model's marker) along it."""
    v = np.sort(np.asarray(values, dtype=np.float64))[::-1]
    if v.size == 0:
        return 0
    # one step per run of equal values: the same line, drawn from a few hundred segments
    # instead of one per driver (per-driver percentages take few distinct values)
    starts = np.concatenate([[0], np.flatnonzero(v[1:] != v[:-1]) + 1])
    edges = 100.0 * np.concatenate([starts, [v.size]]) / v.size
    y = np.concatenate([v[starts], v[-1:]])
    kw.setdefault("markevery", 0.12)
    kw.setdefault("markersize", 4.5)
    ax.plot(edges, y, drawstyle="steps-post", **kw)  # type: ignore[arg-type]
    return int(v.size)


def _no_data(ax: matplotlib.axes.Axes, text: str = "no compared states") -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")


def sorted_percentages(
    pct: pd.DataFrame, models: Sequence[str], title: str, *, reference: str | None = None
) -> Figure:
    """Per-driver percentages as sorted step lines, one per model.

    ``pct`` has one column per model (NaN where the driver had no compared state).
    ``reference`` is drawn thin, for context.
    """
    fig = new_figure()
    ax = fig.add_subplot()
    drawn = 0
    for m in models:
        if m not in pct.columns:
            continue
        vals = pct[m].dropna()
        ref = m == reference
        n = _sorted_line(
            ax,
            vals,
            **model_style(m).line(),
            linewidth=1.2 if ref else 2.0,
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


def paper_figure(
    panels: Sequence[tuple[int, pd.DataFrame]],
    models: Sequence[str],
    *,
    width_in: float,
    font_pt: float,
) -> Figure:
    """The paper's figure: one panel per n_limit (shared y axis), every model in each.

    ``panels`` holds ``(n_limit, pct)`` with ``pct`` as for :func:`sorted_percentages`.
    Every text is ``font_pt`` (set for the whole figure while it is drawn, so tick labels,
    legend and labels all are), at ``width_in`` inches wide: at 3.5 in and 7 pt it is
    readable in one journal column.
    """
    n = max(len(panels), 1)
    shown = [m for m in models if any(m in pct.columns for _, pct in panels)]
    rows = -(-max(len(shown), 1) // 3)  # legend rows, three entries each
    height = width_in * 0.62 + (rows + 1) * font_pt / 72 * 1.6
    rc: dict[str, Any] = {
          "font.size": font_pt, "axes.titlesize": font_pt, "axes.labelsize": font_pt,
          "xtick.labelsize": font_pt, "ytick.labelsize": font_pt,
          "legend.fontsize": font_pt, "figure.titlesize": font_pt,
          "lines.linewidth": 1.0, "axes.linewidth": 0.6,
          "xtick.major.width": 0.6, "ytick.major.width": 0.6}  # fmt: skip
    with matplotlib.rc_context(rc):  # type: ignore[arg-type]
        fig = new_figure(width_in, height)
        axes = fig.subplots(1, n, sharey=True, squeeze=False)[0]
        for ax, (lim, pct) in zip(axes, panels, strict=False):
            drawn = 0
            for m in shown:
                if m in pct.columns:
                    drawn += _sorted_line(
                        ax, pct[m].dropna(), **model_style(m).line(), markersize=3.0,
                        markevery=0.2, label=model_title(m),
                    )  # fmt: skip
            if not drawn:
                _no_data(ax)
            _pct_axis(ax)
            ax.set_yticks(np.arange(0, 101, 25))
            ax.set_xlim(0, 100)
            ax.set_xticks([0, 50, 100])
            ax.set_title(f"n_limit = {lim}")
        if not panels:
            _no_data(axes[0])
        axes[0].set_ylabel("states modelled (%)")
        # on the middle panel, not fig.supxlabel: that would sit under the legend
        axes[(n - 1) // 2].set_xlabel("drivers, sorted by their percentage (%)")
        handles, labels = axes[0].get_legend_handles_labels()
        for ax in axes[1:]:  # a model missing in the first panel still gets its entry
            for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
                if lab not in labels:
                    handles.append(h)
                    labels.append(lab)
        if handles:
            fig.legend(handles, labels, loc="outside lower center", ncol=3, frameon=False,
                       handlelength=3.0, columnspacing=1.0)  # fmt: skip
    return fig


def difference(diffs: Sequence[tuple[str, pd.Series, str]], title: str) -> Figure:
    """Per-driver differences (percentage points), drivers sorted by the difference.

    ``diffs`` holds ``(label, series, colour)``; the first is filled (blue above 0,
    orange below: colour-blind safe), the others are drawn as dashed lines. The y axis
    spans the data (and 0), not a symmetric +-100 that would leave half of it empty.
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
            ax.fill_between(xx, 0, vv, where=vv >= 0, color=BETTER_COLOR, alpha=0.35,
                            linewidth=0, hatch="//", label="better than uniform")  # fmt: skip
            ax.fill_between(xx, 0, vv, where=vv <= 0, color=WORSE_COLOR, alpha=0.35,
                            linewidth=0, hatch="..", label="worse than uniform")  # fmt: skip
            ax.stairs(v, x, baseline=None, color=color, linewidth=1.5, label=lab)
        else:
            ax.stairs(v, x, baseline=None, color=color, linewidth=1.5, linestyle="--", label=lab)
    if not drawn:
        _no_data(ax, "no driver compared with both")
    drawn = drawn or bool(diffs)
    ax.set_xlim(0, 100)
    seen = [s.to_numpy(np.float64) for _, s, _ in diffs if s.notna().any()]
    lo = min([float(np.nanmin(v)) for v in seen] + [0.0])
    hi = max([float(np.nanmax(v)) for v in seen] + [0.0])
    pad = max(0.08 * (hi - lo), 2.0)  # a flat 0 still gets a visible band
    ax.set_ylim(max(lo - pad, -105.0), min(hi + pad, 105.0))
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
        st = model_style(m)
        ax.bar(
            edges[:-1] + 0.25 + width * (i + 0.5),
            100.0 * counts / vals.size,
            width=width,
            color=st.color,
            hatch=st.hatch,
            edgecolor="white",
            linewidth=0.3,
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
    colors = ("#E66101", "#FDB863", "#bbbbbb", "#B2ABD2", "#5E3C99")  # diverging, CVD safe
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


def speed_distribution(v_mps: npt.ArrayLike, spaces: SpacesConfig | None = None) -> Figure:
    """The data's speed per decision step (with the own-speed class boundary when the
    state space has it)."""
    v = np.asarray(v_mps, dtype=np.float64)
    v = v[np.isfinite(v)]
    fig = new_figure(7.0, 3.6)
    ax = fig.add_subplot()
    if v.size:
        top = max(float(np.percentile(v, 99.5)), 1.0)
        ax.hist(np.clip(v, 0, top), bins=list(np.linspace(0, top, 61)), color="0.35",
                histtype="stepfilled", alpha=0.75)  # fmt: skip
        for q, style in ((10, ":"), (50, "-"), (90, "--")):  # in the legend: close lines
            x = float(np.percentile(v, q))  # would overwrite each other's labels
            name = "median" if q == 50 else f"{q}th percentile"
            ax.axvline(x, color=OKABE_ITO["blue"], linestyle=style, linewidth=1.4,
                       label=f"{name} {x:.1f} m/s")  # fmt: skip
        if spaces is not None and spaces.own_speed:
            ax.axvline(spaces.slow_mps, color=OKABE_ITO["vermillion"], linestyle="-.",
                       label=f"own-speed class: slow below {spaces.slow_mps:g} m/s")  # fmt: skip
        ax.legend(fontsize="small", frameon=False, loc="upper right")
        ax.set_xlim(0, top)
    else:
        _no_data(ax, "no steps")
    ax.set_xlabel("speed at the decision step (m/s); beyond the 99.5th percentile in the last bin")
    ax.set_ylabel("decision steps")
    ax.set_title(f"Speed of the drivers ({v.size:,} decision steps; 10th, 50th, 90th percentile)")
    ax.grid(True, alpha=0.3)
    return fig


def pvalue_histograms(
    pvalues: dict[tuple[str, int], npt.NDArray[np.float64]],
    models: Sequence[str],
    n_limits: Sequence[int],
    alpha: float,
) -> Figure:
    """Histograms of the cells' p-values: a panel per n_limit, a step line per model.

    Under a true model the p-values of a continuous test are uniform; the discrete tests'
    are not (ties), but mass piled below ``alpha`` is the rejections.
    """
    cols = max(len(n_limits), 1)
    fig = new_figure(min(2.6 * cols + 0.8, 9.0), 3.6)
    axes = fig.subplots(1, cols, sharey=True, squeeze=False)[0]
    edges = np.linspace(0.0, 1.0, 21)
    for ax, lim in zip(axes, n_limits, strict=False):
        drawn = False
        for m in models:
            p = pvalues.get((m, lim), np.zeros(0))
            if not p.size:
                continue
            counts, _ = np.histogram(np.clip(p, 0, 1), bins=edges)
            st = model_style(m)
            y = 100.0 * counts / p.size
            low = 100 * np.mean(p < alpha)
            ax.plot(edges, np.concatenate([y, y[-1:]]), drawstyle="steps-post", color=st.color,
                    linestyle=st.linestyle, marker=st.marker, markevery=[0, 19],
                    markersize=4, linewidth=1.5,
                    label=f"{model_title(m)} ({low:.0f} % < {alpha:g})")  # fmt: skip
            drawn = True
        if not drawn:
            _no_data(ax, "not compared")
        ax.axvline(alpha, color="0.2", linestyle=":", linewidth=1.0)
        ax.set_title(f"n_limit = {lim}", fontsize="small")
        ax.set_xlim(0, 1)
        ax.grid(True, alpha=0.3)
        if drawn:
            ax.legend(fontsize="x-small", frameon=False, loc="upper center")
    axes[0].set_ylabel("cells (%, 20 bins)")
    fig.supxlabel(f"p-value of a driver's state (dotted: alpha = {alpha:g})", fontsize="small")
    fig.suptitle("p-values per model and n_limit")
    return fig


def states_compared(counts: pd.DataFrame, models: Sequence[str]) -> Figure:
    """Compared (driver, state) cells per n_limit and model, modelled ones solid.

    ``counts`` has columns ``n_limit``, ``model``, ``compared``, ``modelled``.
    """
    lims = sorted(int(v) for v in counts["n_limit"].unique()) if len(counts) else []
    shown = [m for m in models if m in set(counts["model"].astype(str))] if len(counts) else []
    fig = new_figure(7.0, 3.8)
    ax = fig.add_subplot()
    width = 0.84 / max(len(shown), 1)
    x = np.arange(len(lims))
    for i, m in enumerate(shown):
        sub = counts[counts["model"].astype(str) == m].set_index("n_limit")
        comp = sub["compared"].reindex(lims).fillna(0).to_numpy(np.float64)
        mod = sub["modelled"].reindex(lims).fillna(0).to_numpy(np.float64)
        st = model_style(m)
        xs = x - 0.42 + width * (i + 0.5)
        ax.bar(xs, comp, width=width, color="none", edgecolor=st.color, linewidth=1.2)
        ax.bar(xs, mod, width=width, color=st.color, hatch=st.hatch, edgecolor="white",
               linewidth=0.3, label=model_title(m))  # fmt: skip
    if not shown:
        _no_data(ax)
    ax.set_xticks(x, [f"n_limit = {lim}" for lim in lims])
    ax.set_ylabel("driver states (cells)")
    ax.set_title("States compared (outline) and successfully modelled (filled), per n_limit")
    ax.grid(True, axis="y", alpha=0.3)
    if shown:
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=4, fontsize="small",
                  frameon=False)  # fmt: skip
    return fig


CLASS_NAMES = (("close", "nominal", "far"), ("approaching", "stable", "distancing"))


def class_heatmaps(
    tables: Sequence[tuple[int, str, npt.NDArray[np.float64], npt.NDArray[np.int64]]],
) -> Figure:
    """% of compared cells modelled by the front slot's distance x motion class: a row of
    panels per n_limit, a column per model.

    ``tables`` holds ``(n_limit, model, pct (3, 3), cells (3, 3))``: in each panel rows
    are the distance class, columns the motion class.
    """
    lims = list(dict.fromkeys(t[0] for t in tables)) or [0]
    models = list(dict.fromkeys(t[1] for t in tables)) or [""]
    rows, cols = len(lims), len(models)
    fig = new_figure(min(1.75 * cols + 1.4, 10.0), 1.65 * rows + 1.0)
    axes = fig.subplots(rows, cols, squeeze=False, sharex=True, sharey=True)
    im = None
    at = {(lim, m): (pct, cells) for lim, m, pct, cells in tables}
    for i, lim in enumerate(lims):
        for j, m in enumerate(models):
            ax = axes[i, j]
            if (lim, m) not in at:
                ax.set_axis_off()
                continue
            pct, cells = at[(lim, m)]
            im = ax.imshow(np.where(cells > 0, pct, np.nan), cmap="cividis", vmin=0, vmax=100)
            for r in range(3):
                for c in range(3):
                    text = f"{pct[r, c]:.0f}\n({cells[r, c]:,})" if cells[r, c] else "-"
                    dark = cells[r, c] > 0 and pct[r, c] < 55
                    ax.text(c, r, text, ha="center", va="center", fontsize=6.5,
                            color="white" if dark else "black")  # fmt: skip
            ax.set_xticks(range(3), ["appr.", "stable", "dist."], fontsize="x-small")
            ax.set_yticks(range(3), list(CLASS_NAMES[0]), fontsize="x-small")
            if i == 0:
                ax.set_title(model_title(m), fontsize="small")
            if j == 0:
                ax.set_ylabel(f"n_limit = {lim}", fontsize="small")
    if im is not None:
        fig.colorbar(im, ax=axes, label="modelled (% of compared cells)", shrink=0.7)
    else:
        _no_data(axes[0, 0])
    fig.supxlabel("front vehicle: motion class (approaching, stable, distancing)",
                  fontsize="small")  # fmt: skip
    fig.supylabel("front vehicle: distance class", fontsize="small")
    fig.suptitle("States modelled (%) by the front vehicle's class; compared cells in brackets")
    return fig


_ACTION_SHORT = ("maint.", "acc.", "dec.", "hard\nacc.", "hard\ndec.", "left", "right")


def action_distributions(
    panels: Sequence[tuple[str, npt.NDArray[np.float64], dict[str, npt.NDArray[np.float64]],
                           dict[str, str]]],
) -> Figure:
    """Drivers' and models' action distributions in the most visited states.

    ``panels`` holds ``(title, driver pmf (7,), {model: pmf (7,)}, {model: p-value text})``.
    """
    n = max(len(panels), 1)
    cols = min(n, 2)
    rows = -(-n // cols)
    fig = new_figure(7.5, 3.0 * rows + 1.0)
    axes = fig.subplots(rows, cols, squeeze=False, sharey=True)
    x = np.arange(N_ACTIONS)
    handles: dict[str, Any] = {}
    for k, ax in enumerate(axes.flat):
        if k >= len(panels):
            ax.set_axis_off()
            continue
        title, driver, models, ptext = panels[k]
        width = 0.84 / (len(models) + 1)
        h = ax.bar(x - 0.42 + width / 2, 100 * driver, width=width, color="0.3",
                   label="drivers (all their steps in the state)")  # fmt: skip
        handles.setdefault("drivers", h)
        for i, (m, pmf) in enumerate(models.items()):
            st = model_style(m)
            lab = model_title(m)
            h = ax.bar(x - 0.42 + width * (i + 1.5), 100 * pmf, width=width, color=st.color,
                       hatch=st.hatch, edgecolor="white", linewidth=0.3, label=lab)  # fmt: skip
            handles.setdefault(lab, h)
        ax.set_title(title, fontsize="small")
        ax.text(0.99, 0.97, "\n".join(f"{model_title(m)}: {t}" for m, t in ptext.items()),
                transform=ax.transAxes, ha="right", va="top", fontsize="x-small",
                bbox={"facecolor": "white", "alpha": 0.8, "linewidth": 0})  # fmt: skip
        ax.set_xticks(x, list(_ACTION_SHORT), fontsize="x-small")
        ax.set_ylim(0, 100 + 16 * max(len(ptext), 1))  # room for the p-values above the bars
        ax.set_yticks(np.arange(0, 101, 25))
        ax.grid(True, axis="y", alpha=0.3)
        if k % cols == 0:
            ax.set_ylabel("steps (%)")
    if not panels:
        _no_data(axes[0, 0], "no state compared")
    if handles:
        fig.legend(list(handles.values()), list(handles), loc="outside lower center",
                   ncol=min(len(handles), 4), fontsize="small", frameon=False)  # fmt: skip
    fig.suptitle("Actions in the most visited states: drivers and models")
    return fig
