"""Rendering of report sections to one self-contained HTML page and to Markdown.

The HTML has no external references at all: figures are embedded as base64 PNG
``data:`` URIs and the style sheet is inline, so ``index.html`` can be mailed or
archived alone and opens the same in any browser, offline.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Sequence

import numpy as np
import pandas as pd

from trafficval.report.model import Section

CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Helvetica, Arial, sans-serif;
       margin: 0 auto; max-width: 1180px; padding: 1.2em 2em 3em; color: #222;
       line-height: 1.45; background: #fff; }
h1 { font-size: 1.7em; margin-bottom: 0.2em; }
h2 { font-size: 1.3em; border-bottom: 2px solid #ddd; padding-bottom: 0.2em; margin-top: 2em; }
h3 { font-size: 1.05em; margin: 1.2em 0 0.4em; }
p.meta { color: #555; margin-top: 0; }
nav ul { columns: 2; padding-left: 1.2em; }
table { border-collapse: collapse; margin: 0.5em 0 1.2em; font-size: 0.88em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th { background: #f2f2f2; }
th[colspan] { text-align: center; }
td.text, th.text { text-align: left; }
tr:nth-child(even) td { background: #fafafa; }
figure { display: inline-block; margin: 0.5em 1em 1em 0; vertical-align: top;
         max-width: 100%; }
figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: 0.85em; color: #444; max-width: 560px; }
.grid { display: grid; grid-template-columns: repeat(auto-fill, minmax(540px, 1fr));
        gap: 0.5em 1.5em; }
code { background: #f4f4f4; padding: 0 0.2em; }
div.scroll { overflow-x: auto; max-width: 100%; }
details { margin: 0.4em 0 1em; }
details > summary { cursor: pointer; color: #333; font-weight: 600; }
@media (max-width: 700px) {
  body { padding: 0.8em 0.8em 2em; }
  nav ul { columns: 1; }
  .grid { grid-template-columns: 1fr; }
}
@media print {
  body { max-width: none; padding: 0; font-size: 10pt; }
  nav { display: none; }
  h1, h2, h3, summary { break-after: avoid; page-break-after: avoid; }
  figure, table, tr, .keep { break-inside: avoid; page-break-inside: avoid; }
  .grid { display: block; }
  figure { display: block; margin: 0.4em 0; }
  figure img { max-height: 9in; border: none; }
  div.scroll { overflow: visible; }
  /* folded text is printed unfolded (browsers with ::details-content; others print the
     summary line) */
  details::details-content { content-visibility: visible; display: block; }
  a { color: inherit; text-decoration: none; }
}
"""


def png_data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _fmt(value: object, digits: int) -> str:
    if value is None or (isinstance(value, float) and np.isnan(value)) or value is pd.NA:
        return "–"
    if isinstance(value, (float, np.floating)):
        return f"{value:,.{digits}f}"
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return f"{value:,}"
    return str(value)


def table_html(df: pd.DataFrame, digits: int = 1) -> str:
    """A plain HTML table; numbers right-aligned, text left-aligned."""
    cols = list(df.columns)
    text = [not pd.api.types.is_numeric_dtype(df[c]) for c in cols]
    prefixes = [str(c).split(": ", 1)[0] if ": " in str(c) else "" for c in cols]
    # "set: name" columns get a spanning group header, but only a prefix two or more
    # columns share: a lone "a: b" is a name with a colon, not a group of one
    groups = [g if g and prefixes.count(g) > 1 else "" for g in prefixes]
    head = "".join(
        f'<th class="{"text" if t else "num"}">'
        f"{html.escape(str(c).split(': ', 1)[-1] if g else str(c))}</th>"
        for c, t, g in zip(cols, text, groups, strict=True)
    )
    if any(groups):
        spans: list[list[object]] = []
        for g in groups:
            if spans and spans[-1][0] == g:
                spans[-1][1] = int(str(spans[-1][1])) + 1
            else:
                spans.append([g, 1])
        top = "".join(f'<th colspan="{n}">{html.escape(str(g))}</th>' for g, n in spans)
        head = f"{top}</tr><tr>{head}"
    body = []
    for row in df.itertuples(index=False):  # report tables have tens of rows
        cells = "".join(
            f'<td class="{"text" if t else "num"}">{html.escape(_fmt(v, digits))}</td>'
            for v, t in zip(row, text, strict=True)
        )
        body.append(f"<tr>{cells}</tr>")
    table = f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"
    return f'<div class="scroll">{table}</div>'  # a wide table scrolls, not the page


def table_markdown(df: pd.DataFrame, digits: int = 1) -> str:
    cols = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for row in df.itertuples(index=False):
        lines.append("| " + " | ".join(_fmt(v, digits).replace("|", "/") for v in row) + " |")
    return "\n".join(lines)


def render_html(title: str, subtitle: str, sections: Sequence[Section]) -> str:
    """The whole page: title, table of contents, then each section."""
    toc = "".join(
        f'<li><a href="#{html.escape(s.key)}">{html.escape(s.title)}</a></li>' for s in sections
    )
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{html.escape(title)}</title><style>{CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f'<p class="meta">{html.escape(subtitle)}</p>',
        f"<nav><ul>{toc}</ul></nav>",
    ]
    for s in sections:
        parts.append(f'<section id="{html.escape(s.key)}"><h2>{html.escape(s.title)}</h2>')
        parts += [f"<p>{html.escape(p)}</p>" for p in s.paragraphs]
        if s.method:  # how it is computed: there for whoever wants it, folded away
            parts.append('<details class="method"><summary>How this is computed</summary>')
            parts += [f"<p>{html.escape(p)}</p>" for p in s.method]
            parts.append("</details>")
        if s.html:
            parts.append(s.html)
        if s.figures:
            parts.append('<div class="grid">')
            for f in s.figures:
                parts.append(
                    f'<figure><img src="{png_data_uri(f.png)}" alt="{html.escape(f.caption)}">'
                    f"<figcaption>{html.escape(f.caption)}</figcaption></figure>"
                )
            parts.append("</div>")
        for t in s.tables:
            if t.collapsed:  # secondary tables: the caption is the summary line
                parts.append(f'<details class="table"><summary>{html.escape(t.caption)}'
                             f"</summary>{table_html(t.frame, t.digits)}</details>")  # fmt: skip
                continue
            # a heading and its table stay together on a printed page
            parts.append('<div class="keep">')
            if t.caption:
                parts.append(f"<h3>{html.escape(t.caption)}</h3>")
            parts.append(table_html(t.frame, t.digits))
            parts.append("</div>")
        parts.append("</section>")
    parts.append("</body></html>")
    return "\n".join(parts)


def render_markdown(
    title: str, subtitle: str, sections: Sequence[Section], formats: Sequence[str] = ("png",)
) -> str:
    """``summary.md``: the same text and tables, figures as links to their files (PNG, else
    SVG, else the first format written)."""
    ext = next((f for f in ("png", "svg") if f in formats), formats[0] if formats else "png")
    out = [f"# {title}", "", subtitle, ""]
    for s in sections:
        out += [f"## {s.title}", ""]
        for p in [*s.paragraphs, *s.method]:
            out += [p, ""]
        for t in s.tables:
            if t.caption:
                out += [f"**{t.caption}**", ""]
            out += [table_markdown(t.frame, t.digits), ""]
        for f in s.figures:
            out += [f"![{f.caption}]({f.name}.{ext})", ""]
    return "\n".join(out)
