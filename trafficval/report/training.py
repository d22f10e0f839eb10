"""The training-diagnostics section and figures: reward and entropy curves of the trainer.

``trafficval train`` saves ``level-k.diagnostics.csv`` and ``level-k.top-states.csv``
beside every policy (:mod:`trafficval.rl.diagnostics`). The figures here draw them,
one colour per level (:func:`trafficval.report.figures.model_color`), for
``trafficval train --plots`` (PNG files beside the policies) and for the report.

How the report finds them: a results table records the policy files it was made
from (``meta["inputs"]["policies"]``, paths as given to ``trafficval validate``);
the diagnostics are looked up beside each policy, the path taken as recorded, then
relative to the results file's folder. A report built elsewhere can name the folder
explicitly with :func:`training_section` (``build_report(ctx, out,
sections=[..., training_section("policies"), ...])``). The section is empty when no
diagnostics are found.

References
----------
Albaba & Yildiz; Albaba et al. (2019): the average reward and policy entropy per
training episode, and the entropy at the most visited states against their visits.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from trafficval.artifacts import atomic_path
from trafficval.config import ReportConfig
from trafficval.report import figures as fg
from trafficval.report.model import (
    ReportContext,
    Section,
    SectionBuilder,
    TableItem,
    figure_item,
)
from trafficval.rl.diagnostics import (
    UNIFORM_ENTROPY,
    TrainingDiagnostics,
    find_diagnostics,
    read_diagnostics,
)

PLOT_NAMES = ("training-reward", "training-entropy", "training-top-states")


def _rolling(values: pd.Series, n_episodes: int) -> pd.Series:
    window = max(1, n_episodes // 20)
    return values.rolling(window, min_periods=1, center=True).mean()


def reward_figure(diags: Sequence[TrainingDiagnostics]) -> Figure:
    """Mean reward per learner step (top) and collision share (bottom) per episode."""
    fig = fg.new_figure(7.5, 5.6)
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    for d in diags:
        ep = d.episodes
        color = fg.model_color(d.label)
        window = max(1, len(ep) // 20)
        # with fewer than 40 episodes the window is one episode: one line, said so
        label = (
            f"{d.label} (rolling mean of {window} episodes; thin: each episode)"
            if window > 1
            else f"{d.label} (each episode)"
        )
        for ax, col, scale in ((top, "mean_reward", 1.0), (bottom, "collision_rate", 100.0)):
            y = ep[col] * scale
            if window > 1:
                ax.plot(ep["episode"], y, color=color, linewidth=0.7, alpha=0.35)
            st = fg.model_style(d.label)  # the level's line style and marker, as everywhere
            ax.plot(ep["episode"], _rolling(y, len(ep)), color=color, linewidth=2.0,
                    linestyle=st.linestyle, marker=st.marker, markevery=0.1, markersize=5,
                    label=label)  # fmt: skip
    top.set_ylabel("mean reward per learner step")
    top.set_title("Training: learners' reward per episode")
    top.grid(True, alpha=0.3)
    bottom.set_ylabel("collisions (% of learner steps)")
    spe = sorted({int(d.episodes["global_steps"].iloc[0]) for d in diags})
    each = f"{spe[0]} decision steps" if len(spe) == 1 else "steps_per_episode decision steps"
    bottom.set_xlabel(f"episode (each: {each} of 1 s)")
    bottom.grid(True, alpha=0.3)
    if diags:
        top.legend(fontsize="small", loc="lower right")
    else:
        fg._no_data(top, "no training diagnostics")
    return fig


def entropy_figure(diags: Sequence[TrainingDiagnostics]) -> Figure:
    """Mean policy entropy over visited states (solid) and visit-weighted (dashed)."""
    fig = fg.new_figure(7.5, 4.2)
    ax = fig.add_subplot()
    ax.axhline(UNIFORM_ENTROPY, color="0.5", linestyle=":", linewidth=1.0)
    ax.text(1, UNIFORM_ENTROPY, "uniform policy (ln 7)", va="bottom", fontsize="small", color="0.4")
    for d in diags:
        ep = d.episodes
        color = fg.model_color(d.label)
        marker = fg.model_style(d.label).marker  # the level's marker; solid/dashed: the mean
        ax.plot(ep["episode"], ep["entropy_visited"], color=color, linewidth=2.0,
                marker=marker, markevery=0.1, markersize=5,
                label=f"{d.label}: mean over visited states")  # fmt: skip
        ax.plot(ep["episode"], ep["entropy_weighted"], color=color, linewidth=2.0,
                linestyle="--", marker=marker, markevery=0.1, markersize=5,
                markerfacecolor="white", label=f"{d.label}: weighted by visits")  # fmt: skip
    ax.set_ylim(0.0, UNIFORM_ENTROPY * 1.08)
    ax.set_xlabel("episode")
    ax.set_ylabel("policy entropy (nats)")
    ax.set_title("Training: entropy of the learner's policy at the end of each episode")
    ax.grid(True, alpha=0.3)
    if diags:
        ax.legend(fontsize="small", ncol=2, loc="center right")
    else:
        fg._no_data(ax, "no training diagnostics")
    return fig


def top_states_figure(diags: Sequence[TrainingDiagnostics]) -> Figure:
    """Entropy of π(·|s) against the visits of s, for each level's two most visited states."""
    fig = fg.new_figure(7.5, 4.2)
    ax = fig.add_subplot()
    drawn = 0
    for d in diags:
        top = d.top_states
        if top.empty:
            continue
        color = fg.model_color(d.label)
        for rank, style in ((1, "-"), (2, "--")):
            rows = top[(top["rank"] == rank) & (top["visits"] > 0)]
            if rows.empty:
                continue
            ax.plot(rows["visits"], rows["entropy"], color=color, linestyle=style, linewidth=1.8,
                    marker=fg.model_style(d.label).marker, markevery=0.1, markersize=5,
                    label=f"{d.label}, {'most' if rank == 1 else '2nd most'} visited state "
                    f"({int(rows['visits'].iloc[-1]):,} visits)")  # fmt: skip
            drawn += 1
    ax.axhline(UNIFORM_ENTROPY, color="0.5", linestyle=":", linewidth=1.0)
    ax.set_xscale("log")
    ax.set_ylim(0.0, UNIFORM_ENTROPY * 1.08)
    ax.set_xlabel("learner visits of the state so far (log scale)")
    ax.set_ylabel("policy entropy at the state (nats)")
    ax.set_title("Training: entropy of the policy per visit, two most visited states")
    ax.grid(True, which="both", alpha=0.25)
    if drawn:
        ax.legend(fontsize="small", loc="upper right")
    else:
        fg._no_data(ax, "no training diagnostics")
    return fig


FIGURES = (reward_figure, entropy_figure, top_states_figure)


def write_training_plots(directory: str | Path, *, dpi: int = 110) -> list[Path]:
    """Draw the training figures of the policies in ``directory`` as PNG files there."""
    d = Path(directory)
    diags = find_diagnostics(d)
    out = []
    for name, draw in zip(PLOT_NAMES, FIGURES, strict=True):
        path = d / f"{name}.png"
        with atomic_path(path) as tmp:
            tmp.write_bytes(fg.to_png(draw(diags), dpi))
        out.append(path)
    return out


def _summary_table(diags: Sequence[TrainingDiagnostics]) -> pd.DataFrame:
    rows = []
    for d in diags:
        ep = d.episodes
        n = len(ep)
        last = ep.iloc[-max(1, n // 10) :]
        share = ep["learner_neighbour_share"].mean()
        rows.append(
            {
                "level": d.label,
                "episodes": n,
                "learner steps": int(ep["learner_steps"].iloc[-1]),
                "first-episode reward": float(ep["mean_reward"].iloc[0]),
                "final reward (last 10 %)": float(last["mean_reward"].mean()),
                "final collisions (%)": 100.0 * float(last["collision_rate"].mean()),
                "entropy, visited": float(ep["entropy_visited"].iloc[-1]),
                "entropy, visit-weighted": float(ep["entropy_weighted"].iloc[-1]),
                "learner neighbours (%)": 100.0 * float(share) if np.isfinite(share) else np.nan,
                "wall time (s)": float(ep["wall_time_s"].iloc[-1]),
            }
        )
    return pd.DataFrame(rows)


def _top_table(diags: Sequence[TrainingDiagnostics]) -> pd.DataFrame:
    rows = []
    for d in diags:
        top = d.top_states
        for _, grp in top.groupby("rank") if not top.empty else []:
            rows.append(
                {
                    "level": d.label,
                    "rank": int(grp["rank"].iloc[0]),
                    "state": int(grp["state"].iloc[0]),
                    "visits": int(grp["visits"].iloc[-1]),
                    "final entropy": float(grp["entropy"].iloc[-1]),
                    "state (each slot's distance/motion)": str(grp["state_name"].iloc[0]),
                }
            )
    return pd.DataFrame(rows)


def section_for(
    diags: Sequence[TrainingDiagnostics], dpi: int | ReportConfig
) -> list[Section]:
    """The section for already loaded diagnostics (empty list if there are none); ``dpi``
    may be the report's settings (then every figure format of ``report.formats``)."""
    if not diags:
        return []
    names = {
        "training-reward": "Mean reward of the learners per training episode (thin) and its "
        "rolling mean (thick), and the share of learner steps that ended in a collision "
        "(the collision weight, 1000, dominates the reward).",
        "training-entropy": "Entropy of the learner's policy at the end of each episode: "
        "the mean over all visited states (solid; most are visited a few times and keep a "
        "near-uniform policy) and weighted by the visits (dashed: what the learners meet).",
        "training-top-states": "Entropy of the policy at the two most visited states of "
        "each level against the number of visits so far (solid: most visited; dashed: "
        "second); after every global step that visited the state up to 5,000 visits, at "
        "episode ends beyond. Spikes are the policy oscillating between two near-best "
        "actions (the greedy action flips while Q lags).",
    }
    config = dpi if isinstance(dpi, ReportConfig) else ReportConfig(dpi=dpi)
    figures = [
        figure_item(config, name, names[name], draw(diags))
        for name, draw in zip(PLOT_NAMES, FIGURES, strict=True)
    ]
    paras = [
        "Level k is trained as the best response to traffic of level k-1 drivers (level 0: "
        "the fixed rule), with several learners per ring sharing one Jaakkola table. "
        "'learner neighbours' is the share of the learners' visible neighbour slots held "
        "by another learner rather than a level k-1 driver. The exported policy is the "
        "visit-weighted mean of the learner's policy over the last part of training (see "
        "the policy metadata).",
    ]
    tables = [
        TableItem("training_summary", "Training per level", _summary_table(diags), digits=3),
        TableItem("training_top_states", "Most visited states", _top_table(diags), digits=3),
    ]
    return [Section("training", "Training diagnostics", paras, tables=tables, figures=figures)]


def _policy_stems(ctx: ReportContext) -> list[Path]:
    recorded = ctx.meta.get("inputs", {}).get("policies", []) or []
    # a recorded path is relative to where validate ran: the results' folder or a parent
    bases = [b for p in ctx.inputs for b in Path(p).resolve().parents]
    stems = []
    for entry in recorded:
        path = Path(str(entry.get("path", "")))
        if path.suffix != ".json":
            continue
        stem = path.with_suffix("")
        candidates = [stem] if stem.is_absolute() else [stem, *(b / stem for b in bases)]
        for c in candidates:
            if read_diagnostics(c) is not None:
                stems.append(c)
                break
    return stems


def training_diagnostics(ctx: ReportContext) -> list[Section]:
    """Section builder: diagnostics beside the policies the results were made from."""
    diags = [d for d in (read_diagnostics(s) for s in _policy_stems(ctx)) if d is not None]
    uniq = {d.level: d for d in diags}
    return section_for([uniq[k] for k in sorted(uniq)], ctx.config)


def training_section(policy_dir: str | Path) -> SectionBuilder:
    """Section builder for the diagnostics in an explicitly named policy folder."""

    def build(ctx: ReportContext) -> list[Section]:
        return section_for(find_diagnostics(policy_dir), ctx.config)

    return build


__all__ = [
    "PLOT_NAMES",
    "entropy_figure",
    "reward_figure",
    "section_for",
    "top_states_figure",
    "training_diagnostics",
    "training_section",
    "write_training_plots",
]
