"""The report's data model: what section builders read and what they return.

A section builder (:data:`SectionBuilder`) is a function ``ReportContext -> list[Section]``
(empty when it has nothing to show). A :class:`Section` holds plain-text paragraphs,
:class:`TableItem` tables and :class:`FigureItem` figures; :mod:`trafficval.report.html`
renders sections to HTML and Markdown, and :func:`trafficval.report.build_report` writes
the figures and tables beside them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
from matplotlib.figure import Figure

from trafficval.config import ReportConfig, SpacesConfig


@dataclass
class FigureItem:
    """One figure: ``name`` is the files' stem, ``png`` the PNG's bytes (embedded in the
    page) and ``files`` the other formats of ``report.formats`` (``{"svg": ..., "pdf": ...}``).

    Make one with :func:`figure_item`, which renders every format the settings ask for.
    """

    name: str
    caption: str
    png: bytes
    files: dict[str, bytes] = field(default_factory=dict)

    def formats(self, wanted: tuple[str, ...] = ("png",)) -> dict[str, bytes]:
        """The bytes of each wanted format this figure has (PNG always)."""
        have = {"png": self.png, **self.files}
        return {fmt: have[fmt] for fmt in wanted if fmt in have}


@dataclass
class TableItem:
    """One table; written as ``<name>.csv`` when ``csv`` (with full precision)."""

    name: str
    caption: str
    frame: pd.DataFrame
    digits: int = 1
    csv: bool = True
    collapsed: bool = False  # the page shows it folded (<details>), the caption as summary


@dataclass
class Section:
    """A part of the report; ``paragraphs`` are plain text (escaped when rendered)."""

    key: str
    title: str
    paragraphs: list[str] = field(default_factory=list)
    tables: list[TableItem] = field(default_factory=list)
    figures: list[FigureItem] = field(default_factory=list)
    method: list[str] = field(default_factory=list)  # how it is computed: folded on the page
    html: str = ""  # trusted extra markup, for builders that need more than the above
    extra_csv: list[TableItem] = field(default_factory=list)  # CSV only, not shown


@dataclass
class ReportContext:
    """Everything a section builder may read."""

    results: pd.DataFrame
    meta: dict[str, Any]
    summary: pd.DataFrame
    headline: pd.DataFrame
    comparisons: pd.DataFrame
    config: ReportConfig
    spaces: SpacesConfig | None = None
    steps: pd.DataFrame | None = None
    steps_meta: dict[str, Any] | None = None
    inputs: dict[str, str] = field(default_factory=dict)  # report input file -> SHA-256
    out_dir: Path | None = None  # the report's folder (build_report sets it): paths shown

    def shown_path(self, path: str | Path) -> str:
        """``path`` as the report shows it: relative to the report's folder when inside it
        (a run's files); an absolute path elsewhere relative to the working folder when
        inside that; else as recorded (a relative path is the one its command was given)."""
        p = Path(path)
        if self.out_dir is not None:
            try:
                return p.resolve().relative_to(self.out_dir.resolve()).as_posix()
            except (ValueError, OSError):
                pass
        if p.is_absolute():
            try:
                return p.relative_to(Path.cwd()).as_posix()
            except ValueError:
                pass
        return str(p)

    @property
    def n_limits(self) -> list[int]:
        return sorted(int(v) for v in self.summary["n_limit"].unique())

    @property
    def models(self) -> list[str]:
        return [str(m) for m in self.results["model"].cat.categories]

    @property
    def levels(self) -> dict[str, int]:
        return {m["name"]: int(m["level"]) for m in self.meta.get("models", [])} or {
            str(k): int(v)
            for k, v in self.results.groupby("model", observed=True)["level"].first().items()
        }


SectionBuilder = Callable[[ReportContext], list[Section]]


def figure_item(config: ReportConfig, name: str, caption: str, fig: Figure) -> FigureItem:
    """A :class:`FigureItem` of a drawn figure, in PNG (at ``config.dpi``, for the page)
    and in every other format of ``config.formats``."""
    from trafficval.report.figures import render

    out = render(fig, ("png", *(f for f in config.formats if f != "png")), config.dpi)
    png = out.pop("png")
    return FigureItem(name, caption, png, out)


def config_rows(obj: Any) -> list[tuple[str, str]]:
    """``(setting, value)`` rows of a settings dataclass or dict."""
    d = dataclasses.asdict(obj) if dataclasses.is_dataclass(obj) else dict(obj)  # type: ignore[arg-type]
    return [(str(k), str(v)) for k, v in d.items()]


__all__ = [
    "FigureItem",
    "ReportContext",
    "Section",
    "SectionBuilder",
    "TableItem",
    "config_rows",
    "figure_item",
]
