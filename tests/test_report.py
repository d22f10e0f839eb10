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
from support.validation import SPACES, make_policy, onehot, write_policies, write_step_file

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


def _rows(n_drivers: int = 40, seed: int = 3) -> list[tuple[int, int, int]]:
    """Drivers over 12 states with 1-9 steps each; actions near level-1's choice."""
    rng = np.random.default_rng(seed)
    rows = []
    for v in range(1, n_drivers + 1):
        for s in rng.choice(12, size=6, replace=False):
            k = int(rng.integers(1, 10))
            best = int(s + 1) % 3  # level-1 and level-2 favour action state % 3
            acts = np.where(rng.random(k) < 0.8, best, rng.integers(0, 7, k))
            rows += [(v, int(s) + 1, int(a)) for a in acts]
    return rows


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("report")
    steps = write_step_file(d / "steps.parquet", _rows())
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
    for kind in (*DATA_FIGURES, *POPULATION_FIGURES):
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
    assert len(page.imgs) == 3 * len(PER_LIMIT) + len(DATA_FIGURES) + len(POPULATION_FIGURES)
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
    assert len(page.imgs) == 3 * len(PER_LIMIT) + len(DATA_FIGURES) + len(POPULATION_FIGURES)
    assert all(s.startswith("data:image/png;base64,") for s in page.imgs)
    assert "Headline" in dom and "n_limit = 5" in dom
