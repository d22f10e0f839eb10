"""The validation report: a results table becomes figures, a web page and tables.

``trafficval report`` writes into ``reports/<name>/``:

* ``index.html``: self-contained (figures embedded as base64 PNG, inline CSS);
* ``summary.md``: the same text and tables, figures linked;
* ``<figure>.png`` (and ``.svg``, ``.pdf`` as ``report.formats`` asks): every figure;
* ``<table>.csv``: the headline table, the fair comparisons, the per-driver summary
  and, with the decision steps, the action and state-component shares.

The report is a list of sections. A section builder is a function
``ReportContext -> list[Section]`` (empty when it has nothing to show; the data model
is :mod:`trafficval.report.model`); the page is the concatenation of what the builders
of :func:`default_sections` return, in that order: the headline box (each level and
uniform on the common set with driver-bootstrap intervals, the best level, the caveat;
:mod:`trafficval.report.verdict`), the overview, the headline tables, the prediction of
held-out drivers (``predictive.csv``), the spread over training seeds (``run --seeds N``:
``seeds.csv``), the paper's figure, the per-n_limit results and where the models fail
(:mod:`trafficval.report.pictures`), the decisions that change between the KS test and an
order-invariant one, and the data of :mod:`trafficval.report.sections`, the training
diagnostics (reward and entropy curves the trainer saved beside the policies the
results were made from, :mod:`trafficval.report.training`), the recovery of known
drivers (only when the results carry ``true_level``, :mod:`trafficval.report.recovery`),
who is which level (with the decision steps: type posteriors, the population mixture
and ``population.csv``, :mod:`trafficval.report.population`) and the provenance.
Pass ``sections=`` to :func:`build_report` for another page.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from trafficval import __version__
from trafficval.artifacts import atomic_path, file_sha256, write_text_atomic
from trafficval.config import ReportConfig, SpacesConfig
from trafficval.dataset import StepTable, read_steps
from trafficval.report import sections as _sections
from trafficval.report.html import render_html, render_markdown
from trafficval.report.model import (
    FigureItem,
    ReportContext,
    Section,
    SectionBuilder,
    TableItem,
    config_rows,
)
from trafficval.report.pictures import failures_section, paper_section
from trafficval.report.population import population_section
from trafficval.report.recovery import recovery_section
from trafficval.report.training import training_diagnostics
from trafficval.report.verdict import headline_box, predictive_section, seeds_section
from trafficval.validate import (
    Validation,
    ValidationError,
    alpha_of,
    comparisons,
    headline,
    read_results,
    summarize,
)


@dataclass
class ReportFiles:
    """Paths of what :func:`build_report` wrote."""

    out_dir: Path
    html: Path
    markdown: Path
    figures: list[Path]
    tables: list[Path]


def make_context(
    results: pd.DataFrame,
    meta: dict[str, Any],
    *,
    config: ReportConfig | None = None,
    steps: pd.DataFrame | None = None,
    steps_meta: dict[str, Any] | None = None,
    inputs: dict[str, str] | None = None,
) -> ReportContext:
    """Summaries of a results table (recomputed, so the report needs only that file)."""
    levels = {m["name"]: int(m["level"]) for m in meta.get("models", [])} or None
    summary = summarize(results, alpha=alpha_of(meta), levels=levels)
    spaces = None
    for src in (meta.get("config", {}), (steps_meta or {}).get("config", {})):
        if "spaces" in src:
            spaces = SpacesConfig(**src["spaces"])
            break
    return ReportContext(
        results=results,
        meta=meta,
        summary=summary,
        headline=headline(summary),
        comparisons=comparisons(summary),
        config=_labelled(config or ReportConfig(), results, steps_meta),
        spaces=spaces,
        steps=steps,
        steps_meta=steps_meta,
        inputs=dict(inputs or {}),
    )


def _labelled(
    config: ReportConfig, results: pd.DataFrame, steps_meta: dict[str, Any] | None
) -> ReportConfig:
    """Mark the title of a report on synthetic data (known drivers) unmistakably."""
    synthetic = "true_level" in results.columns or bool((steps_meta or {}).get("synthetic"))
    if synthetic and "SYNTHETIC" not in config.title:
        return dataclasses.replace(config, title=f"{config.title}: SYNTHETIC data")
    return config


def default_sections() -> list[SectionBuilder]:
    """The report's sections, in page order (see the module docstring)."""
    return [
        headline_box,
        _sections.overview,
        _sections.headline_tables,
        predictive_section,
        seeds_section,
        paper_section,
        _sections.per_n_limit,
        failures_section,
        _sections.decision_changes_section,
        _sections.data,
        _sections.realism,
        training_diagnostics,
        recovery_section,
        population_section,
        _sections.model_choices,
        _sections.provenance,
    ]


def build_report(
    ctx: ReportContext,
    out_dir: str | Path,
    *,
    sections: Sequence[SectionBuilder] | None = None,
) -> ReportFiles:
    """Render every section and write the page, the Markdown, the PNGs, the CSVs and
    ``README.txt`` (what each file of the folder is)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ctx = dataclasses.replace(ctx, out_dir=out)
    built: list[Section] = []
    for builder in sections if sections is not None else default_sections():
        built += builder(ctx)
    figures, tables = [], []
    for sec in built:
        for f in sec.figures:
            for fmt, data in f.formats(ctx.config.formats).items():
                path = out / f"{f.name}.{fmt}"
                with atomic_path(path) as tmp:
                    tmp.write_bytes(data)
                figures.append(path)
        for t in [*sec.tables, *sec.extra_csv]:
            if t.csv:
                path = out / f"{t.name}.csv"
                write_text_atomic(path, t.frame.to_csv(index=False))
                tables.append(path)
    subtitle = (
        f"trafficval {__version__}; results made by trafficval "
        f"{ctx.meta.get('trafficval_version', '?')} on {ctx.meta.get('created_utc', '?')}"
    )
    html_path, md_path = out / "index.html", out / "summary.md"
    write_text_atomic(html_path, render_html(ctx.config.title, subtitle, built))
    write_text_atomic(
        md_path, render_markdown(ctx.config.title, subtitle, built, ctx.config.formats)
    )
    readme = out / README_NAME
    write_text_atomic(readme, folder_readme(out, built, ctx.config.formats))
    _replace_manifest(out, [html_path, md_path, readme, *figures, *tables])
    return ReportFiles(out, html_path, md_path, figures, tables)


README_NAME = "README.txt"
"""The list of a report folder's files, written beside them."""

RUN_FILES: tuple[tuple[str, str], ...] = (
    (
        "steps.parquet",
        "the decision-step table: one row per driver per 1 s step, its state "
        "and action (trafficval ingest; read with trafficval.dataset.read_steps)",
    ),
    (
        "results.parquet",
        "the validation results: one row per driver, state, model and "
        "n_limit, with the settings and inputs (trafficval validate; "
        "trafficval.validate.read_results)",
    ),
    (
        "policies/",
        "the trained level-k policies (level-k.npz + .json: pi(a|s), visits, "
        "settings) and their training diagnostics (trafficval train)",
    ),
    (
        "models/",
        "each level's observable action distribution, the models the drivers were "
        "tested against (the level simulated, recorded like NGSIM and ingested), and their "
        "recording",
    ),
    (
        "seeds/",
        "run --seeds N: the policies and observable models of the other training seeds "
        "(seed-<s>/), each validated against the same drivers (the report's seeds.csv)",
    ),
    (
        "synthetic/",
        "the demo's synthetic NGSIM file (gzipped), truth.csv (each driver's "
        "generating level) and its metadata",
    ),
)
"""What ``trafficval run`` writes beside the report, described when present."""


def folder_readme(
    out: Path, sections: Sequence[Section], formats: Sequence[str] = ("png",)
) -> str:
    """``README.txt``: every file the report wrote into ``out`` and what it is."""
    import textwrap

    def first_sentence(text: str, title: str) -> str:
        head = text.split(". ")[0].strip().rstrip(".") or title
        return textwrap.shorten(head, 160, placeholder=" ...")

    entries: list[tuple[str, str]] = [
        ("index.html", "the report, self-contained (figures embedded): open it in a browser"),
        ("summary.md", "the same text and tables in Markdown, the figures linked"),
        (README_NAME, "this list"),
    ]
    figures = [(f"{f.name}.{fmt}", first_sentence(f.caption, sec.title)) for sec in sections
               for f in sec.figures for fmt in f.formats(tuple(formats))]  # fmt: skip
    tables = [(f"{t.name}.csv", first_sentence(t.caption, sec.title)) for sec in sections
              for t in [*sec.tables, *sec.extra_csv] if t.csv]  # fmt: skip
    run = [(name, what) for name, what in RUN_FILES if (out / name.rstrip("/")).exists()]
    width = max(len(n) for n, _ in [*entries, *figures, *tables, *run]) + 2
    lines = [f"What the files of this folder are (trafficval {__version__}).", ""]
    kinds = ", ".join(f.upper() for f in formats)
    for title, rows in (("", entries), (f"Figures ({kinds}; the page embeds PNG):", figures),
                        ("Tables (CSV, full precision):", tables),
                        ("Made by trafficval run:", run)):  # fmt: skip
        if not rows:
            continue
        if title:
            lines += ["", title]
        for name, what in rows:
            text = textwrap.wrap(what, 88 - width - 2) or [""]
            lines.append(f"  {name:<{width}}{text[0]}")
            lines += [f"  {'':<{width}}{more}" for more in text[1:]]
    return "\n".join(lines) + "\n"


MANIFEST = ".trafficval-report.json"
"""The files a report wrote into its folder, so the next report can remove its stale ones."""


def _replace_manifest(out: Path, written: Sequence[Path]) -> None:
    """Record this report's files; remove those an earlier report wrote and this one did not.

    A report into an old report folder would otherwise leave figures and tables of
    sections that no longer exist (a recovery proof of synthetic data beside real
    results, say). Only files an earlier report listed are removed, never others.
    """
    names = sorted({p.name for p in written})
    old: list[str] = []
    try:
        loaded = json.loads((out / MANIFEST).read_text(encoding="utf-8"))
        if isinstance(loaded, dict) and isinstance(loaded.get("files"), list):
            old = [str(n) for n in loaded["files"]]
    except (OSError, ValueError):
        pass
    for name in set(old) - set(names):
        stale = out / name
        if Path(name).name == name and not name.startswith(".") and stale.is_file():
            stale.unlink()
    write_text_atomic(out / MANIFEST, json.dumps({"files": names}, indent=1))


def write_report(
    results_path: str | Path | Validation,
    out_dir: str | Path,
    *,
    steps_path: str | Path | None = None,
    config: ReportConfig | None = None,
    steps: StepTable | None = None,
) -> ReportFiles:
    """Read a results file (and optionally the decision steps) and build the report.

    ``results_path`` may also be a :class:`~trafficval.validate.Validation` in memory
    (what :func:`trafficval.validate` returns), and ``steps`` the
    :class:`~trafficval.dataset.StepTable` in memory (what :func:`trafficval.build_steps`
    returns) instead of ``steps_path``: the same report, without the files' digests.
    """
    if steps is not None and steps_path is not None:
        raise ValueError("give the decision steps as steps_path or as steps, not both")
    if isinstance(results_path, Validation):
        results, meta = results_path.results, results_path.metadata
        where = "the validation"
        inputs: dict[str, str] = {}
    else:
        results, meta = read_results(results_path)
        where = str(results_path)
        inputs = {str(results_path): file_sha256(results_path)}
    if results.empty:
        raise ValidationError(
            f"{where}: the results table is empty (no driver state was compared with "
            "any model): nothing to report"
        )
    table = steps_meta = None
    if steps is not None:
        table, steps_meta = steps.table, steps.meta
    elif steps_path is not None:
        digest = file_sha256(steps_path) if Path(steps_path).is_file() else None
        recorded = meta.get("inputs", {}).get("steps", {}).get("sha256")
        if digest is not None and recorded and digest != recorded:
            raise ValidationError(
                f"{steps_path}: not the decision-step table the results were computed from "
                f"(SHA-256 {digest[:12]}..., the results record {recorded[:12]}...)"
            )
        try:
            table, steps_meta = read_steps(steps_path)
        except ValueError as exc:
            raise ValidationError(str(exc)) from None
        inputs[str(steps_path)] = digest or file_sha256(steps_path)
    ctx = make_context(
        results, meta, config=config, steps=table, steps_meta=steps_meta, inputs=inputs
    )
    return build_report(ctx, out_dir)


__all__ = [
    "README_NAME",
    "FigureItem",
    "ReportContext",
    "ReportFiles",
    "Section",
    "SectionBuilder",
    "TableItem",
    "build_report",
    "config_rows",
    "default_sections",
    "folder_readme",
    "make_context",
    "write_report",
]
