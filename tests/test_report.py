"""trafficval.report: files, self-contained HTML, figures, CLI, and the page in a browser."""

from __future__ import annotations

import base64
import io
import os
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image
from support.validation import (
    SPACES,
    make_policy,
    onehot,
    report_rows,
    write_policies,
    write_step_file,
)

from trafficval.cli.report import main as report_main
from trafficval.cli.validate import main as validate_main
from trafficval.config import ReportConfig
from trafficval.report import Section, build_report, default_sections, make_context, write_report
from trafficval.report import figures as fg
from trafficval.validate import read_results

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
PER_LIMIT = ("levels", "uniform", "difference", "histogram")
DATA_FIGURES = ("front_gap", "acceleration", "actions", "state_components")
POPULATION_FIGURES = ("population_shares", "population_posteriors", "population_tracks")
DATA_FIGURES = (*DATA_FIGURES, "speed")
PICTURES = ("paper_figure", "states_compared", "pvalues", "top_state_actions", "front_classes")
N_FIGURES = 3 * len(PER_LIMIT) + len(DATA_FIGURES) + len(POPULATION_FIGURES) + len(PICTURES)


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("report")
    steps = write_step_file(d / "steps.parquet", report_rows())
    states = range(1, 13)
    pols = [
        make_policy(
            1,
            {s: [0.8 if a == s % 3 else 0.2 / 6 for a in range(7)] for s in states},
            {s: 50 for s in states},
        ),
        make_policy(2, {s: onehot(s % 3) for s in states}, {s: 50 for s in states if s < 9}),
        make_policy(3, {s: onehot((s + 1) % 7) for s in states}, {s: 4 for s in states}),
    ]
    write_policies(d / "policies", pols)
    out = d / "results.parquet"
    # level-3's 4 visits per state make it compared at n_limit 1 and 3 but not 5; the
    # min_model_visits floor (default 50) would drop it everywhere, so it is off here
    rc = validate_main(
        ["--steps", str(steps), "--policies", str(d / "policies"), "--out", str(out),
         "--set", "validate.min_model_visits=0", "--quiet"]
    )  # fmt: skip
    assert rc == 0
    return out, steps


@pytest.fixture(scope="module")
def report_dir(results: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("out") / "reports" / "demo"
    rc = report_main(
        ["--results", str(results[0]), "--steps", str(results[1]), "--out", str(out), "--quiet"]
    )
    assert rc == 0
    return out


class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.imgs: list[str] = []
        self.refs: list[str] = []
        self.tags: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        self.tags.append(tag)
        if tag == "img":
            self.imgs.append(a.get("src") or "")
        for key in ("src", "href"):
            if tag != "img" and a.get(key):
                self.refs.append(a[key] or "")


def _variance(png: bytes) -> float:
    return float(np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=np.float64).var())


def test_report_files(report_dir: Path) -> None:
    names = {p.name for p in report_dir.iterdir()}
    assert {
        "index.html",
        "summary.md",
        "headline.csv",
        "comparisons.csv",
        "summary.csv",
        "actions.csv",
        "state_components.csv",
    } <= names
    for lim in (1, 3, 5):
        for kind in PER_LIMIT:
            assert f"{kind}_n{lim}.png" in names
    for kind in (*DATA_FIGURES, *POPULATION_FIGURES, *PICTURES):
        assert f"{kind}.png" in names
    assert {"population.csv", "population_posteriors.csv"} <= names
    for png in report_dir.glob("*.png"):
        data = png.read_bytes()
        assert data.startswith(PNG_MAGIC)
        with Image.open(io.BytesIO(data)) as im:
            assert im.size[0] > 400 and im.size[1] > 250
        assert _variance(data) > 100, f"{png.name} looks blank"
    head = pd.read_csv(report_dir / "headline.csv")
    assert set(head["model"]) >= {
        "level-1",
        "level-2",
        "level-3",
        "uniform",
        "combined",
        "combined_bonferroni",
    }
    assert set(head["n_limit"]) == {1, 3, 5} and set(head["set"]) == {"all", "common"}
    assert set(head.loc[head["model"] == "level-3", "n_limit"]) == {1, 3}  # 4 visits per state
    md = (report_dir / "summary.md").read_text()
    assert "## Headline" in md and "| model |" in md and "(levels_n5.png)" in md
    assert os.stat(report_dir / "index.html").st_mode & 0o044  # readable like the PNGs


def test_html_is_self_contained(report_dir: Path, results: tuple[Path, Path]) -> None:
    text = (report_dir / "index.html").read_text()
    page = _Page()
    page.feed(text)
    assert len(page.imgs) == N_FIGURES
    for src in page.imgs:
        assert src.startswith("data:image/png;base64,")
        data = base64.b64decode(src.split(",", 1)[1], validate=True)
        assert data.startswith(PNG_MAGIC)
        Image.open(io.BytesIO(data)).verify()
    assert all(r.startswith("#") for r in page.refs), page.refs  # only in-page anchors
    assert "script" not in page.tags and "link" not in page.tags
    _, meta = read_results(results[0])
    assert meta["inputs"]["steps"]["sha256"] in text  # the inputs' hashes are shown
    # the step file the report read is the results' own: one row, not two
    assert text.count(meta["inputs"]["steps"]["sha256"]) == 1
    assert "(the results&#x27; steps)" in text or "(the results' steps)" in text
    for pol in meta["inputs"]["policies"]:  # from the results' own record of its inputs
        assert pol["sha256"] in text
    for src in meta["inputs"]["steps"].get("metadata", {}).get("inputs", []):
        assert src.get("blake2b", src.get("sha256")) in text  # the NGSIM files behind
    assert meta["trafficval_version"] in text and "floor_driver" in text


def test_report_without_steps(results: tuple[Path, Path], tmp_path: Path) -> None:
    files = write_report(results[0], tmp_path / "r")
    names = {p.name for p in files.figures}
    assert "front_gap.png" not in names and "levels_n1.png" in names
    assert "--steps" in files.html.read_text()


def test_extension_point_sections(results: tuple[Path, Path], tmp_path: Path) -> None:
    res, meta = read_results(results[0])
    ctx = make_context(res, meta, config=ReportConfig(title="custom"))

    def extra(c: object) -> list[Section]:
        return [Section("recovery", "Recovery", ["true levels go here"])]

    files = build_report(ctx, tmp_path / "r", sections=[*default_sections()[:2], extra])
    html = files.html.read_text()
    assert "<title>custom</title>" in html and "true levels go here" in html
    assert "levels_n1" not in html


def test_figures_survive_empty_inputs() -> None:
    empty = pd.DataFrame({"level-1": [np.nan, np.nan], "uniform": [np.nan, np.nan]})
    for fig in (
        fg.sorted_percentages(empty, ["level-1", "uniform"], "t"),
        fg.histogram(empty, ["level-1"], "t"),
        fg.difference([("d", empty["level-1"], "red")], "t"),
        fg.front_gaps(np.array([np.nan]), SPACES),
        fg.accelerations(np.array([]), SPACES),
        fg.speed_distribution(np.array([np.nan]), SPACES),
        fg.pvalue_histograms({}, ["level-1", "uniform"], [1, 3], 0.05),
        fg.states_compared(
            pd.DataFrame(columns=["n_limit", "model", "compared", "modelled"]), ["level-1"]
        ),
        fg.class_heatmaps([]),
        fg.action_distributions([]),
        fg.paper_figure([], ["level-1"], width_in=3.5, font_pt=7.0),
        fg.paper_figure([(1, empty)], ["level-1", "uniform"], width_in=3.5, font_pt=7.0),
    ):
        assert fg.to_png(fig, 60).startswith(PNG_MAGIC)
    assert fg.model_color("level-1") != fg.model_color("level-2")
    assert fg.model_color("level-7") == fg.model_color("level-7")


def test_cli_report_errors(
    results: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = report_main(["--results", str(results[1]), "--out", str(tmp_path / "r"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "steps.parquet" in err[0]  # a steps file, not results
    rc = report_main(["--results", str(tmp_path / "none.parquet"), "--out", str(tmp_path / "r")])
    assert rc == 2 and "none.parquet" in capsys.readouterr().err


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if path := shutil.which(name):
            return path
    return None


@pytest.mark.browser
def test_page_renders_in_headless_chromium(report_dir: Path, tmp_path: Path) -> None:
    exe = _chromium()
    if exe is None:
        pytest.skip("chromium is not installed (apt-get install -y chromium; CI installs it)")
    shot = tmp_path / "page.png"
    base = [
        exe,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp_path / 'profile'}",
    ]
    url = (report_dir / "index.html").resolve().as_uri()
    subprocess.run(
        [*base, f"--screenshot={shot}", "--window-size=1280,2000", url],
        check=True,
        capture_output=True,
        timeout=120,
    )
    data = shot.read_bytes()
    assert data.startswith(PNG_MAGIC)
    with Image.open(io.BytesIO(data)) as im:
        assert im.size == (1280, 2000)
    assert _variance(data) > 50, "the rendered page is blank"
    dom = subprocess.run(
        [*base, "--dump-dom", url], check=True, capture_output=True, text=True, timeout=120
    ).stdout
    page = _Page()
    page.feed(dom)
    assert len(page.imgs) == N_FIGURES
    assert all(s.startswith("data:image/png;base64,") for s in page.imgs)
    assert "Headline" in dom and "n_limit = 5" in dom


# --- the report a researcher puts in a paper (issue 16, section 1) ---------------------

MODELS = ("level-0", "level-1", "level-2", "level-3", "combined", "combined_bonferroni",
          "uniform")  # fmt: skip
# Machado, Oliveira & Fernandes (2009), severity 1.0, on linear RGB
DEUTERANOPIA = np.array([[0.367322, 0.860646, -0.227968], [0.280085, 0.672501, 0.047413],
                         [-0.011820, 0.042940, 0.968881]])  # fmt: skip
PROTANOPIA = np.array([[0.152286, 1.052583, -0.204868], [0.114503, 0.786281, 0.099216],
                       [-0.003882, -0.048116, 1.051998]])  # fmt: skip


def _lab(hex_color: str, sim: np.ndarray) -> np.ndarray:
    """CIELAB (D65) of a colour as a viewer with the simulated vision sees it."""
    from matplotlib.colors import to_rgb

    c = np.asarray(to_rgb(hex_color))
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    lin = np.clip(sim @ lin, 0.0, 1.0)
    rgb_to_xyz = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722],
                           [0.0193, 0.1192, 0.9505]])  # fmt: skip
    xyz = rgb_to_xyz @ lin / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def test_palette_is_colour_blind_safe_with_distinct_styles() -> None:
    styles = [fg.model_style(m) for m in MODELS]
    for attr in ("color", "linestyle", "marker", "hatch"):
        values = [str(getattr(st, attr)) for st in styles]
        assert len(set(values)) == len(MODELS), (attr, values)
    assert all(fg.model_color(m) == fg.model_style(m).color for m in MODELS)
    for sim in (np.eye(3), DEUTERANOPIA, PROTANOPIA):
        lab = {m: _lab(fg.model_color(m), sim) for m in MODELS}
        dist = {(a, b): float(np.linalg.norm(lab[a] - lab[b]))
                for i, a in enumerate(MODELS) for b in MODELS[i + 1:]}  # fmt: skip
        # the old palette: level-2/level-3 and combined/level-3 were ~7 apart (deuteranopia)
        assert min(dist.values()) > 15.0, min(dist, key=dist.__getitem__)
    # the simulation is the real one: red and green collapse under deuteranopia
    assert np.linalg.norm(_lab("#d62728", DEUTERANOPIA) - _lab("#2ca02c", DEUTERANOPIA)) < 25
    assert fg.model_style("level-7") == fg.model_style("level-7")


def _wides(results: tuple[Path, Path]) -> list[tuple[int, pd.DataFrame]]:
    from trafficval.report.sections import _wide

    res, meta = read_results(results[0])
    ctx = make_context(res, meta)
    return [(lim, _wide(ctx, lim, "all")) for lim in ctx.n_limits]


def test_paper_figure_fits_one_column(results: tuple[Path, Path]) -> None:
    from matplotlib.text import Text

    panels = _wides(results)
    models = ["level-1", "level-2", "level-3", "combined", "uniform"]
    fig = fg.paper_figure(panels, models, width_in=3.5, font_pt=7.0)
    fig.canvas.draw()
    assert fig.get_size_inches()[0] == pytest.approx(3.5)
    axes = fig.axes
    assert len(axes) == len(panels) == 3
    assert all(axes[0].get_shared_y_axes().joined(axes[0], ax) for ax in axes[1:])
    assert [ax.get_title() for ax in axes] == ["n_limit = 1", "n_limit = 3", "n_limit = 5"]
    texts = [t for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip()]
    assert len(texts) > 20
    small = [(t.get_text(), t.get_fontsize()) for t in texts if t.get_fontsize() < 7.0]
    assert not small, small
    for ax in axes:  # every model in every panel (level-3 is compared at n_limit 1 and 3)
        labels = {line.get_label() for line in ax.get_lines()}
        want = {fg.model_title(m) for m in models} - ({"level-3"} if ax is axes[2] else set())
        assert want <= labels, (ax.get_title(), labels)
    legend = fig.legends[0]
    assert {t.get_text() for t in legend.get_texts()} == {fg.model_title(m) for m in models}
    big = fg.paper_figure(panels, models, width_in=7.0, font_pt=10.0)
    big.canvas.draw()
    assert min(t.get_fontsize() for t in big.findobj(Text) if t.get_text().strip()) >= 10.0


def test_every_figure_in_every_format(results: tuple[Path, Path], tmp_path: Path) -> None:
    import xml.etree.ElementTree as ET

    from trafficval.report.pictures import paper_section
    from trafficval.report.sections import per_n_limit

    res, meta = read_results(results[0])
    res = res[res["n_limit"] == 1]  # one n_limit: four figures of it, and the paper's
    cfg = ReportConfig(formats=("png", "svg", "pdf"))
    files = build_report(make_context(res, meta, config=cfg), tmp_path / "r",
                         sections=[paper_section, per_n_limit])  # fmt: skip
    stems = ["paper_figure", *(f"{k}_n1" for k in PER_LIMIT)]
    assert sorted(p.name for p in files.figures) == sorted(
        f"{s}.{ext}" for s in stems for ext in ("png", "svg", "pdf")
    )
    for stem in stems:
        assert (tmp_path / "r" / f"{stem}.png").read_bytes().startswith(PNG_MAGIC)
        pdf = (tmp_path / "r" / f"{stem}.pdf").read_bytes()
        assert pdf.startswith(b"%PDF") and b"/Type3" not in pdf  # TrueType fonts, not Type 3
        root = ET.parse(tmp_path / "r" / f"{stem}.svg").getroot()
        assert root.tag.endswith("svg")
    readme = (tmp_path / "r" / "README.txt").read_text()
    assert "paper_figure.svg" in readme and "paper_figure.pdf" in readme
    assert "(paper_figure.png)" in files.markdown.read_text()
    with Image.open(tmp_path / "r" / "paper_figure.png") as im:  # printed: >= 300 dpi
        assert im.size[0] >= 3.5 * 300 - 2
    # SVG alone: no PNG file (the page still embeds PNG), the Markdown links the SVG
    svg = ReportConfig(formats=("svg",))
    only = build_report(make_context(res, meta, config=svg), tmp_path / "s",
                        sections=[paper_section])  # fmt: skip
    assert [p.name for p in only.figures] == ["paper_figure.svg"]
    assert "(paper_figure.svg)" in only.markdown.read_text()
    assert "data:image/png;base64," in only.html.read_text()


@pytest.mark.parametrize(
    "bad", [{"formats": ("png", "gif")}, {"formats": ()}, {"formats": ("png", "png")},
            {"width_in": 0.5}, {"font_pt": 2.0}])  # fmt: skip
def test_report_settings_are_checked(bad: dict[str, object]) -> None:
    from trafficval.config import ConfigError

    with pytest.raises(ConfigError, match="report"):
        ReportConfig(**bad)  # type: ignore[arg-type]


def test_difference_plot_is_colour_blind_safe_and_fits_the_data() -> None:
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import to_hex

    s = pd.Series([40.0, 25.0, 10.0, 0.0, -5.0])
    fig = fg.difference([("combined - uniform", s, "black")], "t")
    ax = fig.axes[0]
    lo, hi = ax.get_ylim()
    assert -15 < lo < -5 and 40 < hi < 50  # the data's span, not +-100
    fills = {to_hex(c.get_facecolor()[0], keep_alpha=False) for c in ax.collections
             if isinstance(c, PolyCollection)}  # fmt: skip
    assert fills == {fg.BETTER_COLOR.lower(), fg.WORSE_COLOR.lower()}
    assert not fills & {"#2ca02c", "#d62728"}  # no red/green
    only_up = fg.difference([("d", pd.Series([30.0, 20.0]), "black")], "t").axes[0].get_ylim()
    assert -5 < only_up[0] <= 0 and only_up[1] < 40


def test_page_prints_and_folds(report_dir: Path) -> None:
    text = (report_dir / "index.html").read_text()
    assert "@media print" in text
    css = text.split("@media print", 1)[1].split("</style>", 1)[0]
    assert "break-after: avoid" in css and "break-inside: avoid" in css
    assert '<details class="method"><summary>' in text  # the method text folds
    method = text.split('<details class="method">', 1)[1].split("</details>", 1)[0]
    assert "n_limit" in method
    page = _Page()
    page.feed(text)
    assert page.tags.count("table") == text.count('<div class="scroll"><table>') > 0
    for stem in ("paper_figure", "pvalues", "top_state_actions", "front_classes"):
        assert f"{stem}.png" in (report_dir / "summary.md").read_text()


def test_most_visited_states_table_has_one_header_row() -> None:
    from trafficval.report.html import table_html
    from trafficval.report.training import _top_table
    from trafficval.rl.diagnostics import TrainingDiagnostics

    top = pd.DataFrame({"rank": [1, 1, 2], "state": [7, 7, 9], "visits": [10, 20, 5],
                        "entropy": [1.0, 0.5, 1.2],
                        "state_name": ["front=close/stable lane=middle"] * 3})  # fmt: skip
    table = _top_table([TrainingDiagnostics(1, pd.DataFrame(), top)])
    html = table_html(table)
    head = html.split("<thead>", 1)[1].split("</thead>", 1)[0]
    assert head.count("<tr>") == 1 and "colspan" not in head
    names = [c for c in table.columns]
    assert all(f">{c}<" in head.replace("&#x27;", "'") for c in names), head
    assert all(": " not in c and "_" not in c for c in names)
    # a lone "a: b" column is a name, not a group; shared prefixes still group
    lone = table_html(pd.DataFrame({"state (slots: distance/motion)": ["x"], "n": [1]}))
    assert lone.count("<tr>") == 2 and "colspan" not in lone and ">state (slots: " in lone
    grouped = table_html(pd.DataFrame({"model": ["a"], "all: n": [1], "all: pct": [2.0],
                                       "common: n": [1], "common: pct": [2.0]}))  # fmt: skip
    assert '<th colspan="2">all</th>' in grouped and '<th colspan="2">common</th>' in grouped


def test_pictures_count_what_the_headline_counts(results: tuple[Path, Path]) -> None:
    """The 'where models fail' figures are drawn from the same cells as the headline:
    per n_limit and model (combined = any level not rejected), the same compared and
    modelled states; the front-class panels partition them."""
    from trafficval.report.pictures import _cells, _counts, _front_classes

    res, meta = read_results(results[0])
    ctx = make_context(res, meta)
    cells = _cells(ctx)
    counts = _counts(cells).set_index(["n_limit", "model"])
    head = ctx.headline[ctx.headline["set"] == "all"].astype({"model": str})
    head = head.set_index(["n_limit", "model"])
    for key, row in counts.iterrows():
        assert row["compared"] == head.loc[key, "compared_states"], key
        assert row["modelled"] == head.loc[key, "modelled_states"], key
    for lim in ctx.n_limits:
        for model in ("level-1", "combined", "uniform"):
            pct, n = _front_classes(cells, SPACES, model, lim)
            assert n.sum() == counts.loc[(lim, model), "compared"]
            modelled = (pct * n / 100).sum()
            assert modelled == pytest.approx(counts.loc[(lim, model), "modelled"])


def test_top_state_actions_are_the_drivers_and_the_models(results: tuple[Path, Path]) -> None:
    from trafficval.dataset import read_steps
    from trafficval.report.pictures import TOP_STATES, _action_panels
    from trafficval.report.recovery import policies_of

    res, meta = read_results(results[0])
    steps, steps_meta = read_steps(results[1])
    ctx = make_context(res, meta, steps=steps, steps_meta=steps_meta)
    panels = _action_panels(ctx)
    visits = steps["state"].value_counts()
    assert len(panels) == TOP_STATES
    pols = policies_of(meta)
    top = sorted(visits.to_numpy(), reverse=True)[:TOP_STATES]
    for (title, driver, models, text), n in zip(panels, top, strict=True):
        state = int(title.split(":", 1)[0].removeprefix("state "))
        assert visits[state] == n  # the most visited states, most visited first
        assert title.startswith(f"state {state}: {n:,} steps")
        want = np.bincount(steps.loc[steps["state"] == state, "action"], minlength=7)
        assert np.allclose(driver, want / want.sum())
        assert np.allclose(models["level-1"], pols[1].probs[state])
        assert np.allclose(models["uniform"], 1 / 7)
        rows = res[(res["n_limit"] == 1) & (res["state"] == state)
                   & (res["model"].astype(str) == "level-1")]  # fmt: skip
        assert f"of {len(rows):,} not rejected" in text["level-1"]
        assert f"median p {np.median(rows['pvalue']):.2g}" in text["level-1"]
