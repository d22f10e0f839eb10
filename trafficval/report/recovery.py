"""The report's recovery section: on data with a known answer, did the pipeline find it?

Shown only when the results carry ``true_level`` (synthetic drivers from known
models, :mod:`trafficval.synth`); the numbers come from :mod:`trafficval.recovery`,
the same code the recovery test checks.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trafficval.policy import Policy
from trafficval.recovery import (
    ACCEPTANCE_TARGET,
    BAYES_GAP,
    IDENTIFY_MIN_STATES,
    IDENTIFY_TARGET,
    UNIFORM_MARGIN,
    Recovery,
    bayes_identification,
    has_truth,
    recovery,
)
from trafficval.report import figures as fg
from trafficval.report.model import ReportContext, Section, TableItem, figure_item
from trafficval.validate import DRIVER_KEYS


def _confusion_figure(conf: pd.DataFrame, n_limit: int) -> fg.Figure:
    fig = fg.new_figure(5.2, 4.2)
    ax = fig.add_subplot()
    values = conf.to_numpy(dtype=float)
    share = values / np.maximum(values.sum(axis=1, keepdims=True), 1)
    im = ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            ax.text(
                j, i, f"{int(values[i, j])}\n({100 * share[i, j]:.0f}%)", ha="center",
                va="center", fontsize=8, color="white" if share[i, j] > 0.6 else "black",
            )  # fmt: skip
    labels = [f"level-{k}" for k in conf.columns]
    ax.set_xticks(range(len(labels)), labels)
    ax.set_yticks(range(len(conf.index)), [f"level-{k}" for k in conf.index])
    ax.set_xlabel("best-supported level (largest Fisher sum of log p)")
    ax.set_ylabel("true (generating) level")
    ax.set_title(f"Drivers by true and best-supported level, n_limit = {n_limit}")
    fig.colorbar(im, ax=ax, label="share of the true level's drivers")
    return fig


def policies_of(meta: dict[str, Any]) -> dict[int, Policy]:
    """The compared models (level >= 0) as saved, from the results' inputs; ``{}`` if one
    of them cannot be read any more."""
    from trafficval.policy import PolicyError, load_policy

    out: dict[int, Policy] = {}
    for item in meta.get("inputs", {}).get("policies", []):
        path = Path(str(item.get("path", "")))
        if path.suffix != ".npz":
            continue
        try:
            pol = load_policy(path.with_suffix(""))
        except (PolicyError, OSError, ValueError):
            return {}
        out[pol.level] = pol
    return out


def _models_of(meta: dict[str, Any]) -> dict[int, np.ndarray]:
    """The compared models' probability tables (level >= 0), from the results' inputs."""
    return {k: p.probs for k, p in policies_of(meta).items()}


def _bayes_rows(ctx: ReportContext, recs: list[Recovery]) -> pd.DataFrame | None:
    """Bayes-optimal identification on the drivers of each n_limit's identification."""
    from trafficval.validate import read_truth

    truth_path = ctx.meta.get("inputs", {}).get("truth", {}).get("path")
    models = _models_of(ctx.meta)
    if ctx.steps is None or not truth_path or not models or not Path(truth_path).is_file():
        return None
    truth = read_truth(truth_path)
    keys = list(DRIVER_KEYS)
    steps = ctx.steps
    rows = []
    for r in recs:
        if r.driver_keys is None or r.cells is None:
            continue
        all_steps = bayes_identification(steps.merge(r.driver_keys, on=keys), models, truth)
        seen = bayes_identification(steps.merge(r.cells, on=[*keys, "state"]), models, truth)
        rows.append({
            "n_limit": r.n_limit,
            "drivers": r.drivers,
            "KS-based identified %": 100 * r.identified,
            "Bayes, compared cells %": 100 * seen.identified,
            "Bayes, all steps %": 100 * all_steps.identified,
        })  # fmt: skip
    return pd.DataFrame(rows) if rows else None


def _entropy_rows(ctx: ReportContext) -> pd.DataFrame | None:
    """Mean entropy (bits) of the model distributions the drivers were compared with."""
    models = _models_of(ctx.meta)
    if not models:
        return None
    res = ctx.results[ctx.results["level"] >= 0]
    rows = []
    for _, g in res.groupby(["n_limit", "level"], observed=True):
        n, lv = int(g["n_limit"].iloc[0]), int(g["level"].iloc[0])
        p = models.get(lv)
        if p is None or not len(g):
            continue
        q = p[g["state"].to_numpy(np.int64)]
        h = -(np.where(q > 0, q * np.log2(np.where(q > 0, q, 1.0)), 0.0)).sum(axis=1)
        rows.append({"n_limit": n, "model": f"level-{lv}", "cells": len(g),
                     "mean entropy (bits)": float(h.mean()),
                     "near-uniform % (> 2.5 bits)": 100 * float((h > 2.5).mean())})  # fmt: skip
    return pd.DataFrame(rows) if rows else None


def recovery_section(ctx: ReportContext) -> list[Section]:
    """Acceptance of the generating level, baseline rejection and the confusion matrix."""
    if not has_truth(ctx.results):
        return []
    limits = ctx.n_limits
    recs = [recovery(ctx.results, n_limit=n, min_states=IDENTIFY_MIN_STATES) for n in limits]
    uniform_acc = []
    for r in recs:
        u = ctx.results[(ctx.results["n_limit"] == r.n_limit)
                        & (ctx.results["model"].astype(str) == "uniform")]  # fmt: skip
        uniform_acc.append(100 * (1 - float(u["rejected"].mean())) if len(u) else float("nan"))
    table = pd.DataFrame(
        {
            "n_limit": [r.n_limit for r in recs],
            "states compared (true level)": [r.compared_states for r in recs],
            "true level accepted %": [100 * r.acceptance for r in recs],
            "uniform accepted %": uniform_acc,
            f"drivers (>= {IDENTIFY_MIN_STATES} common states)": [r.drivers for r in recs],
            "drivers identified %": [100 * r.identified for r in recs],
        }
    )
    by_level = pd.concat(
        {
            r.n_limit: r.acceptance_by_level.assign(accepted=100 * r.acceptance_by_level.accepted)
            for r in recs
        },
        names=["n_limit", "true level"],
    ).reset_index()
    by_level = by_level.rename(columns={"compared": "states compared", "accepted": "accepted %"})
    k_main = next((i for i, r in enumerate(recs) if r.n_limit == 3), len(recs) - 1)
    main = recs[k_main]
    bayes = _bayes_rows(ctx, recs)
    bayes_seen = float("nan")
    if bayes is not None and (bayes["n_limit"] == main.n_limit).any():
        row = bayes[bayes["n_limit"] == main.n_limit].iloc[0]
        bayes_seen = float(row["Bayes, compared cells %"]) / 100
    checks = [
        main.acceptance >= ACCEPTANCE_TARGET,
        main.acceptance * 100 >= uniform_acc[k_main] + 100 * UNIFORM_MARGIN,
        main.identified >= IDENTIFY_TARGET,
        not np.isfinite(bayes_seen) or main.identified >= bayes_seen - BAYES_GAP,
    ]
    verdict = "meets" if all(checks) else "does NOT meet"
    method = ctx.meta.get("config", {}).get("validate", {}).get("method", "?")
    paras = [
        "These data are SYNTHETIC: every driver follows a known model (truth.csv), so the "
        "pipeline's answer can be checked. A valid test at alpha accepts the generating model "
        "in about 1 - alpha of the compared states; the uniform baseline should be accepted "
        "far less often; and a driver's best-supported level (largest Fisher sum of log "
        f"p-values over the states compared for every level; drivers with >= "
        f"{IDENTIFY_MIN_STATES} such states) should be its true level.",
        f"At n_limit = {main.n_limit} ({method} p-values): the generating level is accepted "
        f"in {100 * main.acceptance:.1f}% of {main.compared_states:,} compared states, the "
        f"uniform baseline in {uniform_acc[k_main]:.1f}%, and "
        f"{100 * main.identified:.1f}% of {main.drivers:,} drivers are identified"
        + (f" (the Bayes-optimal classifier on the same cells: {100 * bayes_seen:.1f}%)"
           if np.isfinite(bayes_seen) else "")
        + f". This {verdict} the recovery criteria (>= {100 * ACCEPTANCE_TARGET:.0f}% "
        f"accepted; >= {100 * UNIFORM_MARGIN:.0f} points more than uniform; >= "
        f"{100 * IDENTIFY_TARGET:.0f}% identified, within {100 * BAYES_GAP:.0f} points of "
        "the Bayes-optimal classifier on the compared cells).",
    ]  # fmt: skip
    if bayes is not None:
        paras.append(
            "The information limit: the likelihood-ratio classifier with the true observable "
            "models (Bayes-optimal under a uniform prior) on the same drivers, once on the "
            "cells the tests compared and once on all the drivers' steps. The second is what "
            "the data hold; the gap between the two is what the n_limit filter leaves unused "
            "(states a driver visited fewer than n_limit times)."
        )
    observable = [
        m for m in ctx.meta.get("models", [])
        if "observable" in str(m.get("metadata", {}).get("kind", ""))
    ]  # fmt: skip
    if observable:
        md = observable[0]["metadata"]
        agree = md.get("agreement", {})
        syn = md.get("synth", {})
        paras.append(
            "Models: each level's observable action distribution, the level simulated in "
            f"{md.get('traffic', '?')} traffic (seed {syn.get('seed', '?')}, independent of "
            f"these data), recorded through a {syn.get('window_m', '?')} m window with "
            f"'{syn.get('noise', '?')}' measurement noise and ingested by the data's own "
            "code. On that recording the ingest found the simulated action class in "
            f"{100 * float(agree.get('action', float('nan'))):.1f}% of "
            f"{int(agree.get('steps', 0)):,} steps and the simulated state in "
            f"{100 * float(agree.get('state', float('nan'))):.1f}%; the chosen action "
            f"matches the recorded class in {100 * float(agree.get('chosen', float('nan'))):.1f}%"
            " (physics and noise in between). Tested against the policy tables (the chosen "
            'actions: validate.models = "chosen", the paper\'s literal procedure) the '
            "generating level is rejected far more often for that reason alone."
        )
    tables_extra = []
    if bayes is not None:
        tables_extra.append(TableItem("recovery_bayes", "Identification against the "
                                      "Bayes-optimal classifier", bayes))  # fmt: skip
    entropy = _entropy_rows(ctx)
    if entropy is not None:
        tables_extra.append(TableItem("model_entropy", "Entropy of the compared model "
                                      "distributions (uniform: 2.81 bits)", entropy))  # fmt: skip
    figs = [  # one per n_limit (the table below is the main n_limit's)
        figure_item(
            ctx.config,
            f"recovery_confusion_n{r.n_limit}",
            f"n_limit = {r.n_limit}: true level x best-supported level (drivers; share of the "
            "row in brackets).",
            _confusion_figure(r.confusion, r.n_limit),
        )
        for r in recs
    ]
    conf = main.confusion.copy()
    conf.index = [f"true level-{k}" for k in conf.index]
    conf.columns = [f"best level-{k}" for k in conf.columns]
    return [
        Section(
            "recovery",
            "Recovery of known drivers (synthetic data)",
            paras,
            tables=[
                TableItem("recovery", "Recovery by n_limit", table),
                TableItem("recovery_by_level", "Acceptance of the true level", by_level),
                TableItem(
                    "recovery_confusion",
                    f"Confusion matrix (drivers), n_limit = {main.n_limit}",
                    conf.reset_index(names="").astype({"": str}),
                    digits=0,
                ),
                *tables_extra,
            ],
            figures=figs,
        )
    ]
