"""The report's recovery section: on data with a known answer, did the pipeline find it?

Shown only when the results carry ``true_level`` (synthetic drivers from known
models, :mod:`trafficval.synth`); the numbers come from :mod:`trafficval.recovery`,
the same code the recovery test checks.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from trafficval.recovery import ACCEPTANCE_TARGET, has_truth, recovery
from trafficval.report import figures as fg
from trafficval.report.model import FigureItem, ReportContext, Section, TableItem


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
    ax.set_xlabel("best-accepted level (highest share of states not rejected)")
    ax.set_ylabel("true (generating) level")
    ax.set_title(f"Drivers by true and best-accepted level, n_limit = {n_limit}")
    fig.colorbar(im, ax=ax, label="share of the true level's drivers")
    return fig


def recovery_section(ctx: ReportContext) -> list[Section]:
    """Acceptance of the generating level, baseline rejection and the confusion matrix."""
    if not has_truth(ctx.results):
        return []
    limits = ctx.n_limits
    recs = [recovery(ctx.results, n_limit=n) for n in limits]
    table = pd.DataFrame(
        {
            "n_limit": [r.n_limit for r in recs],
            "states compared (true level)": [r.compared_states for r in recs],
            "true level accepted %": [100 * r.acceptance for r in recs],
            "uniform rejected %": [100 * r.uniform_rejection for r in recs],
            "drivers": [r.drivers for r in recs],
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
    main = next((r for r in recs if r.n_limit == 5), recs[-1])
    verdict = (
        "meets" if main.acceptance >= ACCEPTANCE_TARGET and main.uniform_rejection
        > 2 * main.true_rejection else "does NOT meet"
    )  # fmt: skip
    method = ctx.meta.get("config", {}).get("validate", {}).get("method", "?")
    paras = [
        "These data are SYNTHETIC: every driver follows a known model (truth.csv), so the "
        "pipeline's answer can be checked. A valid test at alpha accepts the generating model "
        "in about 1 - alpha of the compared states; the uniform baseline should be rejected "
        "far more often; and a driver's best-accepted level (over the states compared for "
        "every level; ties broken by the mean p-value) should be its true level.",
        f"At n_limit = {main.n_limit} ({method} p-values): the generating level is accepted "
        f"in {100 * main.acceptance:.1f}% of {main.compared_states:,} compared states, the "
        f"uniform baseline rejected in {100 * main.uniform_rejection:.1f}%, and "
        f"{100 * main.identified:.1f}% of {main.drivers:,} drivers are identified. This "
        f"{verdict} the recovery criteria (>= {100 * ACCEPTANCE_TARGET:.0f}% accepted; uniform "
        "rejected clearly more often).",
    ]
    observable = [
        m for m in ctx.meta.get("models", [])
        if "observable" in str(m.get("metadata", {}).get("kind", ""))
    ]  # fmt: skip
    if observable:
        md = observable[0]["metadata"]
        paras.append(
            "Models: each level's observable action distribution in this synthetic traffic, "
            "estimated from an independent simulation of the same mixture (seed "
            f"{md.get('synth', {}).get('seed', '?')}), not the policy table itself. A policy "
            "gives the action a driver chooses; the data show what it did, and the physics "
            "makes them differ: there a speed bound was reached in "
            f"{100 * float(md.get('clamped_share', float('nan'))):.0f}% of vehicle-steps and "
            f"the data's action differs from the chosen one in "
            f"{100 * float(md.get('observed_not_chosen_share', float('nan'))):.0f}% (a driver at "
            "88 km/h who 'accelerates' is seen to maintain). Tested against the policy tables "
            "directly, the generating level is rejected far more often for that reason alone."
        )
    figs = [
        FigureItem(
            f"recovery_confusion_n{main.n_limit}",
            "True level x best-accepted level (drivers; share of the row in brackets).",
            fg.to_png(_confusion_figure(main.confusion, main.n_limit), ctx.config.dpi),
        )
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
            ],
            figures=figs,
        )
    ]
