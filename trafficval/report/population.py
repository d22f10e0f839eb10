"""The report's population section: who is which level, and does it stay that level?

Computed from the decision steps and the compared models (the files the results
record as their inputs) by :mod:`trafficval.population`, with the settings the
results carry (``config.population``, recorded by ``trafficval run``; the defaults
otherwise) and the validation's own floor. It writes ``population.csv``
(:data:`~trafficval.population.POPULATION_COLUMNS`), the per-driver posteriors
(``population_posteriors.csv``) and three figures: the shares with their intervals,
every driver's posterior, and the posterior along the tracks of example drivers.
Each type has its model's colour of every figure (the Okabe-Ito palette of
:func:`trafficval.report.figures.model_style`, Okabe and Ito 2008), distinguishable
with every common colour-vision deficiency.

References
----------
Okabe, M., Ito, K. (2008). Color Universal Design (CUD): how to make figures and
presentations that are friendly to colorblind people. https://jfly.uni-koeln.de/color/
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from trafficval.config import PopulationConfig, ValidateConfig
from trafficval.population import (
    POPULATION_NAME,
    POSTERIORS_NAME,
    DynamicPosterior,
    PopulationMixture,
    TypeLikelihood,
    dynamic_posterior,
    population_mixture,
    posterior_table,
    type_likelihood,
    type_posterior,
)
from trafficval.recovery import LOG_FLOOR
from trafficval.report import figures as fg
from trafficval.report.model import ReportContext, Section, TableItem, figure_item
from trafficval.report.recovery import policies_of

SHARE_TOLERANCE = 0.08  # issue 15's target: every estimated share within 0.08 of the truth


def type_color(name: str) -> str:
    """The colour of a type: the model's own in every figure (:func:`fg.model_style`)."""
    return fg.model_color(name)


def settings(meta: dict[str, Any]) -> tuple[PopulationConfig, float]:
    """The population settings and the pmf floor a results table was made with."""
    cfg = meta.get("config", {})
    pop = cfg.get("population")
    config = PopulationConfig(**pop) if isinstance(pop, dict) else PopulationConfig()
    floor = float(cfg.get("validate", {}).get("floor", ValidateConfig.floor))
    return config, floor if floor > 0 else LOG_FLOOR


# --------------------------------------------------------------------------- figures


def shares_figure(mix: PopulationMixture, truth: npt.ArrayLike | None = None) -> fg.Figure:
    """The population shares with their bootstrap intervals (and the truth, if known)."""
    fig = fg.new_figure(6.0, 3.6)
    ax = fig.add_subplot()
    x = np.arange(len(mix.types))
    colors = [type_color(t) for t in mix.types]
    ax.bar(x, mix.share, color=colors, edgecolor="black", linewidth=0.6, width=0.6)
    err = np.vstack([mix.share - mix.ci_low, mix.ci_high - mix.share])
    ax.errorbar(
        x,
        mix.share,
        yerr=err,
        fmt="none",
        ecolor="black",
        capsize=5,
        linewidth=1.2,
        label=f"{100 * mix.confidence:.0f}% bootstrap interval",
    )
    if truth is not None:
        ax.scatter(
            x,
            np.asarray(truth, dtype=float),
            marker="D",
            s=36,
            color="white",
            edgecolor="black",
            zorder=3,
            label="true share (truth.csv)",
        )
    ax.set_xticks(x, list(mix.types))
    ax.set_ylabel("share of drivers")
    ax.set_ylim(0, min(1.0, max(0.1, float(np.max(mix.ci_high)) * 1.2)))
    ax.set_title(f"Population mixture of types ({mix.n_drivers:,} drivers, EM)")
    ax.legend(loc="upper right", fontsize=8)
    return fig


def posteriors_figure(types: tuple[str, ...], post: npt.NDArray[np.float64]) -> fg.Figure:
    """Every driver's posterior, stacked: drivers sorted by most likely type and its weight.

    One column per driver drawn as one stair area per type (never a mark per driver),
    so the width of a colour's block is the share of drivers most likely of that type
    and its height how sure their posteriors are.
    """
    fig = fg.new_figure(7.0, 3.6)
    ax = fig.add_subplot()
    n = post.shape[0]
    best = post.argmax(axis=1)
    order = np.lexsort((-post[np.arange(n), best], best))
    p = post[order]
    edges = np.linspace(0.0, 1.0, n + 1)
    base = np.zeros(n)
    for j, name in enumerate(types):
        top = base + p[:, j]
        ax.stairs(top, edges, baseline=base, fill=True, color=type_color(name), label=name,
                  hatch=fg.model_style(name).hatch, edgecolor="white", linewidth=0)  # fmt: skip
        base = top
    for b in np.flatnonzero(np.diff(best[order])):  # where the most likely type changes
        ax.axvline(edges[b + 1], color="black", linewidth=0.8)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("drivers, by most likely type, then by its posterior (share of drivers)")
    ax.set_ylabel("posterior probability")
    ax.set_title("Each driver's posterior over the types")
    ax.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8)
    return fig


def example_drivers(
    dyn: DynamicPosterior, n_steps: npt.NDArray[np.int64], k: int
) -> npt.NDArray[np.int64]:
    """Up to ``k`` drivers to draw: the longest tracks whose most likely type changes after
    being sure, then the longest whose type changes at all, then the longest others."""
    order = np.lexsort((-n_steps, ~(dyn.changes > 0), ~dyn.late))
    return order[: max(0, k)]


def tracks_figure(
    dyn: DynamicPosterior, drivers: npt.NDArray[np.int64], labels: list[str]
) -> fg.Figure:
    """The posterior over types after each decision step along the tracks of ``drivers``."""
    n = max(1, len(drivers))
    cols = 2 if n > 1 else 1
    rows = int(np.ceil(n / cols))
    fig = fg.new_figure(7.0, 2.3 * rows + 0.6)
    axes = fig.subplots(rows, cols, squeeze=False, sharey=True)
    track = dyn.track
    for i, ax in enumerate(axes.ravel()):
        if i >= len(drivers):
            ax.set_axis_off()
            continue
        t = track[track["driver"] == drivers[i]]
        x = t["t_s"].to_numpy() - t["t_s"].to_numpy()[0]
        for name in dyn.types:
            ax.step(
                x,
                t[name].to_numpy(),
                where="post",
                color=type_color(name),
                linestyle=fg.model_style(name).linestyle,
                label=name,
                linewidth=1.6,
            )
        ax.axhline(dyn.confident, color="black", linestyle=":", linewidth=0.8)
        ax.set_title(labels[i], fontsize=9)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("time since the first decision step (s)")
        if i % cols == 0:
            ax.set_ylabel("posterior")
    handles, names = axes.ravel()[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="outside lower center", ncol=len(names), fontsize=8)
    fig.suptitle(
        f"Dynamic level-k: the posterior along example drivers' tracks (dotted: {dyn.confident:g})"
    )
    return fig


# --------------------------------------------------------------------------- section


def _truth(ctx: ReportContext) -> pd.DataFrame | None:
    from trafficval.validate import read_truth

    path = ctx.meta.get("inputs", {}).get("truth", {}).get("path")
    if not path or not Path(path).is_file():
        return None
    return read_truth(path)


def _driver_label(row: pd.Series) -> str:
    text = f"vehicle {row['vehicle_id']}"
    if "period" in row.index:
        text = f"{row['period']}, {text}"
    if "true_level" in row.index and not pd.isna(row["true_level"]):
        text += f" (true level-{int(row['true_level'])})"
    return text


def population_section(ctx: ReportContext) -> list[Section]:
    """Type posteriors, the population mixture with intervals, dynamic level-k."""
    models = {k: p for k, p in policies_of(ctx.meta).items() if k >= 0}
    if ctx.steps is None or not models or len(ctx.steps) == 0:
        return []
    size = next(iter(models.values())).probs.shape[0]
    if int(ctx.steps["state"].max()) >= size:
        return []  # the models' state space is not the data's (validate refuses this too)
    cfg, floor = settings(ctx.meta)
    lik = type_likelihood(
        ctx.steps, models, floor=floor, empirical=cfg.empirical, smoothing=cfg.smoothing
    )
    mix = population_mixture(
        lik.loglik,
        types=lik.types,
        n_boot=cfg.bootstrap,
        confidence=cfg.confidence,
        seed=cfg.seed,
        tol=cfg.tol,
        max_iter=cfg.max_iter,
    )
    post = type_posterior(lik.loglik, prior=mix.share)
    dyn = dynamic_posterior(lik, prior=mix.share, confident=cfg.confident)
    truth = _truth(ctx)
    table = posterior_table(lik, post, truth=truth)
    return [_section(ctx, cfg, floor, lik, mix, post, dyn, table, truth is not None)]


def _true_shares(mix: PopulationMixture, table: pd.DataFrame) -> npt.NDArray[np.float64] | None:
    if "true_level" not in table.columns or not table["true_level"].notna().any():
        return None
    known = table["true_level"].dropna().astype(int)
    counts = {f"level-{k}": v for k, v in known.value_counts().items()}
    return np.array([counts.get(t, 0) / len(known) for t in mix.types], dtype=np.float64)


def _section(
    ctx: ReportContext,
    cfg: PopulationConfig,
    floor: float,
    lik: TypeLikelihood,
    mix: PopulationMixture,
    post: npt.NDArray[np.float64],
    dyn: DynamicPosterior,
    table: pd.DataFrame,
    has_truth: bool,
) -> Section:
    steps = int(lik.n_steps.sum())
    shares = "; ".join(
        f"{t} {100 * s:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]"
        for t, s, lo, hi in zip(mix.types, mix.share, mix.ci_low, mix.ci_high, strict=True)
    )
    sure = post.max(axis=1) >= cfg.confident
    paras = [
        "Who is which level. Every driver is taken to be of one type for its whole track: "
        "one of the levels' observable models or the uniform 'other' type"
        + (
            " or the empirical one (the other drivers' action distribution in each state, "
            "leave-one-driver-out)"
            if cfg.empirical
            else ""
        )
        + ". The likelihood of a driver under a type is the product of pi(a | s) over all "
        "its decision steps; each model's pmf in a state is smoothed with "
        f"{cfg.smoothing:g} pseudo-step(s) toward its overall action distribution (a state "
        "it was seen in a few times, or never, is no sure pmf) and floored at "
        f"{floor:g} as the tests floor it. All steps count, not only the states the tests "
        "compare. The population "
        "shares of the types are their maximum-likelihood mixture (EM); the intervals come "
        f"from {mix.n_boot:,} bootstrap resamples of the drivers (a driver's steps are "
        "dependent; its type is one draw), percentile "
        f"{100 * mix.confidence:.0f}% intervals.",
        f"Of {mix.n_drivers:,} drivers ({steps:,} decision steps): {shares}. With these "
        "shares as the prior, "
        f"{100 * float(sure.mean()):.1f}% of the drivers have a posterior >= {cfg.confident:g} "
        "on one type (population_posteriors.csv has every driver's).",
    ]
    if not mix.converged or mix.boot_converged < 1.0:
        paras.append(
            f"EM did not converge within {cfg.max_iter:,} cycles on all drivers"
            if not mix.converged
            else f"EM converged in {100 * mix.boot_converged:.1f}% of the replicates only "
            f"(population.max_iter = {cfg.max_iter:,})."
        )
    paras.append(
        "Dynamic level-k: the posterior after each decision step along a driver's track "
        "(its steps so far, in time order; the same prior). The most likely type changes "
        f"at least once along the track for {100 * dyn.changed:.1f}% of the "
        f"{dyn.drivers:,} drivers with two or more steps, and for "
        f"{100 * dyn.changed_after_confident:.1f}% after the posterior had once put >= "
        f"{dyn.confident:g} on one type. The first number also counts the first few "
        "steps of drivers of one fixed type, which decide little; the second is what "
        "would speak of drivers changing level on the way"
        + (
            ". Here every driver keeps one level for its whole track (synthetic data): these "
            "shares are the statistic's rate without any switching, the baseline to read a "
            "real-data value against (imperfect models and noise make it non-zero)."
            if has_truth
            else "; it is not zero even without switching (imperfect models, noise): read it "
            "against the same share in a synthetic run (trafficval run --demo)."
        )
    )
    true = _true_shares(mix, table) if has_truth else None
    tables = [
        TableItem(
            POPULATION_NAME.removesuffix(".csv"),
            f"Population shares of the types, {100 * mix.confidence:.0f}% bootstrap intervals",
            mix.table(),
            digits=3,
        ),
        TableItem(
            "population_dynamic",
            "Dynamic level-k: changes of the most likely type",
            pd.DataFrame(
                {
                    "drivers (>= 2 steps)": [dyn.drivers],
                    "changes at least once %": [100 * dyn.changed],
                    f"changes after >= {dyn.confident:g} %": [100 * dyn.changed_after_confident],
                    "mean changes per driver": [
                        float(dyn.changes[lik.n_steps >= 2].mean()) if dyn.drivers else float("nan")
                    ],
                }
            ),
        ),
    ]
    if true is not None:
        err = mix.share - true
        covered = (mix.ci_low <= true) & (true <= mix.ci_high)
        levels = [i for i, t in enumerate(mix.types) if t.startswith("level-")]
        within = bool(np.all(np.abs(err[levels]) <= SHARE_TOLERANCE))
        paras.append(
            "These data are SYNTHETIC: the true share of each level among these drivers "
            "(truth.csv) is known. Largest error of a level's share: "
            f"{float(np.abs(err[levels]).max()):.3f} "
            f"({'within' if within else 'NOT within'} {SHARE_TOLERANCE}); the intervals "
            f"cover the truth for {int(covered[levels].sum())} of {len(levels)} levels."
        )
        tables.append(
            TableItem(
                "population_recovery",
                "Estimated against true shares (synthetic data)",
                pd.DataFrame(
                    {
                        "level": list(mix.types),
                        "true share": true,
                        "share": mix.share,
                        "error": err,
                        "covered": covered,
                    }
                ),
                digits=3,
            )
        )
    examples = example_drivers(dyn, lik.n_steps, cfg.examples)
    labels = [_driver_label(table.iloc[int(i)]) for i in examples]
    figures = [
        figure_item(
            ctx.config,
            "population_shares",
            "Population shares of the types with their "
            "bootstrap intervals" + (" (diamonds: the truth)" if true is not None else "") + ".",
            shares_figure(mix, true),
        ),
        figure_item(
            ctx.config,
            "population_posteriors",
            "Every driver's posterior over the types "
            "(one column per driver, sorted by most likely type and its posterior).",
            posteriors_figure(lik.types, post),
        ),
    ]
    if len(examples):
        figures.append(
            figure_item(
                ctx.config,
                "population_tracks",
                "The posterior along the tracks of example drivers (the "
                "longest whose most likely type changes first).",
                tracks_figure(dyn, examples, labels),
            )
        )
    return Section(
        "population",
        "Who is which level: type posteriors and the population mixture",
        paras,
        tables=tables,
        figures=figures,
        extra_csv=[
            TableItem(
                POSTERIORS_NAME.removesuffix(".csv"), "Per-driver posteriors", table, digits=3
            )
        ],
    )
