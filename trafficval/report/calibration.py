"""The report of a calibration (``trafficval calibrate``): ``DIR/report/index.html``.

One page, made by the same renderer as the validation report
(:func:`trafficval.report.html.render_html`: self-contained, figures embedded as
base64 PNG, inline CSS, so it opens offline), with the PNGs and the Markdown beside it:

* search progress: the calibration score of every trial in the order the trials were
  asked, and the best so far;
* one parameter-vs-score scatter per searched parameter;
* held-out against calibration score: every complete trial, the best one marked (a
  search that overfits the calibration drivers shows as points below the diagonal);
* the best trial's score components on both splits, the trials table, and the
  provenance (settings, version, seed, the data's digests).

The page is built from ``trials.parquet``'s table and ``calibration.json``'s record
only (:func:`write_calibration_report`), so it can be redrawn from those two files.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.ticker import MaxNLocator

from trafficval import __version__
from trafficval.artifacts import atomic_path, write_text_atomic
from trafficval.report import figures as fg
from trafficval.report.html import render_html, render_markdown
from trafficval.report.model import FigureItem, Section, TableItem

COMPLETE = "complete"  # trafficval.calibration.search's status (not imported: no optuna here)
TITLE = "trafficval calibration report"
CALIB_COLOR = "#1f77b4"
BEST_COLOR = "#d62728"
FAILED_COLOR = "#7f7f7f"


def _complete(table: pd.DataFrame) -> pd.DataFrame:
    ok = table[table["status"] == COMPLETE]
    return ok[np.isfinite(ok["calib_score"].astype(np.float64))]


def _best_number(table: pd.DataFrame) -> int | None:
    ok = _complete(table)
    if ok.empty:
        return None
    return int(ok["number"].to_numpy()[int(np.argmax(ok["calib_score"].to_numpy(np.float64)))])


def progress_figure(table: pd.DataFrame) -> fg.Figure:
    """Calibration score per trial (by trial number) and the best so far; failures marked."""
    fig = fg.new_figure(6.4, 3.8)
    ax = fig.add_subplot()
    ok = _complete(table).sort_values("number")
    if ok.empty:
        ax.text(0.5, 0.5, "no complete trial", ha="center", va="center", transform=ax.transAxes)
        return fig
    x = ok["number"].to_numpy()
    y = ok["calib_score"].to_numpy(np.float64)
    ax.plot(x, y, "o", color=CALIB_COLOR, ms=4, alpha=0.8, label="trial (calibration score)")
    ax.step(x, np.maximum.accumulate(y), where="post", color=BEST_COLOR, lw=1.6,
            label="best so far")  # fmt: skip
    failed = table[~table["number"].isin(ok["number"])]
    if len(failed):
        low = float(np.nanmin(y))
        ax.plot(failed["number"], np.full(len(failed), low), "x", color=FAILED_COLOR,
                label=f"failed / interrupted ({len(failed)})")  # fmt: skip
    ax.set_xlabel("trial")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # trials are whole numbers
    ax.set_ylabel("calibration score (higher is better)")
    ax.set_title("Search progress")
    ax.legend(fontsize=8, loc="best")  # a fixed corner hid a trial's point
    return fig


def parameter_figure(table: pd.DataFrame, name: str, best: int | None) -> fg.Figure:
    """The calibration score of every complete trial against one parameter's value."""
    fig = fg.new_figure(4.4, 3.2)
    ax = fig.add_subplot()
    ok = _complete(table)
    values = ok[name]
    y = ok["calib_score"].to_numpy(np.float64)
    numeric = pd.api.types.is_numeric_dtype(values) and not pd.api.types.is_bool_dtype(values)
    if numeric:
        x = values.to_numpy(np.float64)
    else:  # categorical: one column of points per choice
        cats = sorted({str(v) for v in values})
        x = np.array([cats.index(str(v)) for v in values], dtype=np.float64)
        ax.set_xticks(range(len(cats)), cats)
    ax.plot(x, y, "o", color=CALIB_COLOR, ms=4, alpha=0.8)
    if best is not None and (ok["number"] == best).any():
        i = int(np.flatnonzero(ok["number"].to_numpy() == best)[0])
        ax.plot(x[i], y[i], "*", color=BEST_COLOR, ms=12, label="best trial")
        ax.legend(fontsize=8)
    if numeric and len(x) and np.nanmin(x) > 0 and np.nanmax(x) / np.nanmin(x) > 20:
        ax.set_xscale("log")
    ax.set_xlabel(name)
    ax.set_ylabel("calibration score")
    ax.set_title(name, fontsize=10)
    return fig


def heldout_figure(table: pd.DataFrame, best: int | None) -> fg.Figure:
    """Held-out against calibration score of every complete trial, the best one marked."""
    fig = fg.new_figure(4.8, 4.0)
    ax = fig.add_subplot()
    ok = _complete(table)
    x = ok["calib_score"].to_numpy(np.float64)
    y = ok["heldout_score"].to_numpy(np.float64)
    ax.plot(x, y, "o", color=CALIB_COLOR, ms=4, alpha=0.8, label="trial")
    finite = np.concatenate([x, y])
    finite = finite[np.isfinite(finite)]
    if finite.size:
        lo, hi = float(finite.min()), float(finite.max())
        pad = 0.05 * (hi - lo) if hi > lo else 0.05
        ax.plot([lo - pad, hi + pad], [lo - pad, hi + pad], ":", color="#555", lw=1,
                label="held-out = calibration")  # fmt: skip
    if best is not None and (ok["number"] == best).any():
        row = ok[ok["number"] == best].iloc[0]
        ax.plot(row["calib_score"], row["heldout_score"], "*", color=BEST_COLOR, ms=13,
                label=f"best (trial {best})")  # fmt: skip
    ax.set_xlabel("calibration score")
    ax.set_ylabel("held-out score")
    ax.set_title("Held-out vs calibration drivers")
    ax.legend(fontsize=8)
    return fig


def _best_table(best: Mapping[str, Any]) -> pd.DataFrame:
    """The best trial's score components; each split's drivers and steps in its column's
    name, so the numeric columns hold only the components (counts shown without decimals)."""
    labels = {"log_likelihood": "log-likelihood per step (nats)",
              "realism_penalty": "realism penalty", "speed_w1": "speed W1 (m/s)",
              "gap_w1": "front-gap W1 (m)", "action_tv": "action-class TV",
              "collision": "collisions per vehicle-step"}  # fmt: skip
    cal, held = best.get("calibration", {}) or {}, best.get("heldout", {}) or {}
    rows = [("score", best.get("calib_score"), best.get("heldout_score"))]
    rows += [(label, cal.get(key), held.get(key)) for key, label in labels.items()]

    def name(part: str, split: Mapping[str, Any]) -> str:
        counts = [f"{int(split[k]):,} {k.replace('steps', 'decision steps')}"
                  for k in ("drivers", "steps") if split.get(k) is not None]  # fmt: skip
        return f"{part} ({', '.join(counts)})" if counts else part

    cols = ["quantity", name("calibration", cal), name("held-out", held)]
    df = pd.DataFrame(rows, columns=cols)
    for c in cols[1:]:
        df[c] = pd.to_numeric(df[c], errors="coerce").astype(np.float64)
    return df


def _trials_table(table: pd.DataFrame, names: Sequence[str]) -> pd.DataFrame:
    cols = ["number", "status", *names, "calib_score", "heldout_score", "wall_s", "cpu_s",
            "train_s", "models_s", "score_s", "worker", "error"]  # fmt: skip
    df = table[[c for c in cols if c in table.columns]].copy()
    df["error"] = df["error"].fillna("").astype(str).str.slice(0, 120)
    for c in ("status", "worker", "error"):
        if c in df:
            df[c] = df[c].astype(object).where(df[c].notna(), "")
    return df


def _provenance_table(info: Mapping[str, Any]) -> pd.DataFrame:
    rows: list[tuple[str, str]] = [
        ("report made by", f"trafficval {__version__}"),
        ("calibration made by", f"trafficval {info.get('trafficval_version', '?')} on "
         f"{info.get('created_utc', '?')} (Python {info.get('python', '?')})"),
        ("seed", str(info.get("seed"))),
        ("sampler", str(info.get("sampler"))),
        ("budget", str(info.get("budget"))),
        ("split", ", ".join(f"{k} {v}" for k, v in (info.get("split") or {}).items())),
    ]  # fmt: skip
    for p in info.get("space", []) or []:
        rows.append(("searched", str(p.get("text", p))))
    for f in (info.get("identity") or {}).get("data", []) or []:
        rows.append((f"data: {f.get('name')}", f"BLAKE2b-256 {f.get('blake2b')}"))
    for section, tbl in (info.get("config") or {}).items():
        for k, v in tbl.items():
            rows.append((f"{section}.{k}", str(v)))
    return pd.DataFrame(rows, columns=["setting", "value"])


def calibration_sections(
    table: pd.DataFrame, info: Mapping[str, Any], names: Sequence[str], dpi: int = 110
) -> list[Section]:
    """The report's sections from the trials table and the ``calibration.json`` record."""
    best = _best_number(table)
    counts = table["status"].value_counts()
    n = {s: int(counts.get(s, 0)) for s in (COMPLETE, "failed", "interrupted")}
    overview = [
        f"{len(table)} trial(s) of a budget of {info.get('budget', '?')}: {n[COMPLETE]} complete, "
        f"{n['failed']} failed, {n['interrupted']} interrupted (run again on resume). Sampler: "
        f"{info.get('sampler', '?')}; seed {info.get('seed', '?')}.",
        "Score = mean log-likelihood per decision step of the drivers' actions under the "
        "equal mixture of the levels' smoothed observable models, minus realism_weight x the "
        "mean of the realism distances (speed W1, front-gap W1, action-class TV, collision "
        "share) in units of their targets. Higher is better. The search maximises it on the "
        "calibration drivers; the held-out drivers are scored the same way and never seen by "
        "the search.",
    ]
    sections = [Section("calibration-overview", "Calibration", paragraphs=overview)]
    bi = info.get("best")
    if bi:
        params = ", ".join(f"{k} = {v}" for k, v in (bi.get("params") or {}).items())
        sections.append(Section(
            "calibration-best", "Best trial",
            paragraphs=[f"Trial {bi.get('number')}: {params}. Its settings are best.toml "
                        "(trafficval ... --config best.toml)."],
            tables=[TableItem("best", "Score components of the best trial", _best_table(bi),
                              digits=4)],
        ))  # fmt: skip
    figures = [FigureItem("progress", "Calibration score of each trial and the best so far "
                          "(failed trials: x at the lowest score).",
                          fg.to_png(progress_figure(table), dpi))]  # fmt: skip
    figures.append(FigureItem(
        "heldout", "Held-out against calibration score of every complete trial (dotted: "
        "equal; the star: the best trial by calibration score).",
        fg.to_png(heldout_figure(table, best), dpi)))  # fmt: skip
    sections.append(Section("calibration-progress", "Search progress and held-out check",
                            figures=figures))  # fmt: skip
    params_figs = [
        FigureItem(f"param-{i}-{name.replace('.', '_')}",
                   f"Calibration score against {name} (star: the best trial).",
                   fg.to_png(parameter_figure(table, name, best), dpi))
        for i, name in enumerate(names)
    ]  # fmt: skip
    if not _complete(table).empty:
        sections.append(Section("calibration-params", "Parameters and score",
                                figures=params_figs))  # fmt: skip
    sections.append(Section(
        "calibration-trials", "Trials",
        paragraphs=["Every trial, failed ones with their error (also in trials.parquet)."],
        tables=[TableItem("trials", "", _trials_table(table, names), digits=3)],
    ))  # fmt: skip
    sections.append(Section(
        "calibration-provenance", "Settings, software and inputs",
        tables=[TableItem("settings", "", _provenance_table(info), csv=False)],
    ))  # fmt: skip
    return sections


def write_calibration_report(
    out_dir: str | Path,
    table: pd.DataFrame,
    info: Mapping[str, Any],
    names: Sequence[str],
    *,
    dpi: int = 110,
) -> Path:
    """Write ``index.html`` (self-contained), ``summary.md``, the PNGs and ``trials.csv``.

    Returns the path of ``index.html``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sections = calibration_sections(table, info, names, dpi)
    for sec in sections:
        for f in sec.figures:
            with atomic_path(out / f"{f.name}.png") as tmp:
                tmp.write_bytes(f.png)
        for t in sec.tables:
            if t.csv:
                write_text_atomic(out / f"{t.name}.csv", t.frame.to_csv(index=False))
    made = f"{info.get('trafficval_version', '?')} on {info.get('created_utc', '?')}"
    subtitle = f"trafficval {__version__}; calibration made by trafficval {made}"
    html_path = out / "index.html"
    write_text_atomic(html_path, render_html(TITLE, subtitle, sections))
    write_text_atomic(out / "summary.md", render_markdown(TITLE, subtitle, sections))
    return html_path


__all__ = ["calibration_sections", "write_calibration_report"]
