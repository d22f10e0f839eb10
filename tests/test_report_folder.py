"""The output folder: ``README.txt`` lists its files, provenance paths are relative, and the
demo's synthetic file is kept gzipped."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

from support.validation import make_policy, onehot, write_policies, write_step_file

from trafficval.artifacts import file_sha256
from trafficval.config import ValidateConfig
from trafficval.pipeline import compressed
from trafficval.report import (
    MANIFEST,
    README_NAME,
    FigureItem,
    ReportContext,
    Section,
    build_report,
    make_context,
)
from trafficval.report import sections as rs
from trafficval.validate import read_results, validate_files, write_results

PNG = b"\x89PNG\r\n\x1a\n" + b"\0" * 16


def _figure(ctx: ReportContext) -> list[Section]:
    return [Section("f", "A figure", figures=[FigureItem("pic", "A picture. More words.", PNG)])]


def test_readme_lists_every_file_and_the_provenance_is_relative(tmp_path: Path) -> None:
    run = tmp_path / "reports" / "run"  # an absolute temporary folder, as make_readme's
    rows = [(v, s, s % 3) for v in range(1, 6) for s in range(1, 5) for _ in range(2)]
    steps = write_step_file(run / "steps.parquet", rows)
    states = range(1, 5)
    models = write_policies(run / "models", [
        make_policy(1, {s: onehot(s % 3) for s in states}, {s: 60 for s in states}),
    ])  # fmt: skip
    write_results(validate_files(steps, models, ValidateConfig()), run / "results.parquet")
    results, meta = read_results(run / "results.parquet")
    inputs = {str(run / "results.parquet"): file_sha256(run / "results.parquet"),
              str(steps): file_sha256(steps)}  # fmt: skip
    ctx = make_context(results, meta, inputs=inputs)
    files = build_report(ctx, run, sections=[rs.headline_tables, _figure, rs.provenance])

    page = (run / "summary.md").read_text()
    assert str(tmp_path) not in page and str(tmp_path) not in (run / "index.html").read_text()
    assert "| results.parquet | SHA-256 |" in page
    assert "| steps.parquet (the results' steps) | SHA-256 |" in page
    assert "| policy: models/level-1.npz | SHA-256 |" in page

    readme = (run / README_NAME).read_text()
    listed = json.loads((run / MANIFEST).read_text())["files"]
    assert README_NAME in listed  # replaced and cleaned up with the report
    for name in listed:
        assert f"  {name} " in readme, name
    assert "pic.png" in readme and "A picture" in readme and "More words" not in readme
    assert "headline.csv" in readme and files.html.name in readme
    for made in ("steps.parquet", "results.parquet", "models/"):  # what the run left there
        assert f"  {made} " in readme
    assert "policies/" not in readme and "synthetic/" not in readme  # not in this folder


def test_the_synthetic_text_file_is_compressed_and_an_old_one_removed(tmp_path: Path) -> None:
    text = tmp_path / "synthetic-us101.txt"
    body = b"1 2 3\n" * 10_000
    text.write_bytes(body)
    gz = compressed(text)
    assert gz == tmp_path / "synthetic-us101.txt.gz" and not text.exists()
    assert gzip.decompress(gz.read_bytes()) == body
    first = gz.read_bytes()
    text.write_bytes(body)
    assert compressed(text).read_bytes() == first  # the same bytes: no name, no time
    text.write_bytes(body)  # a text file an earlier run left beside the recording
    assert compressed(gz) == gz and not text.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["synthetic-us101.txt.gz"]
