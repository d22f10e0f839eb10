"""``docs/make_readme.py``: the README's generated parts come from the runs, nothing else moves.

The fast tests check the markers of the repository's README and the block mechanics.
The slow ones make a small work folder the way ``python docs/make_readme.py`` does
(``trafficval run --demo`` and ``trafficval run --data`` on the bundled real scenes, with
tiny training settings and a short synthetic recording), render a copy of README.md from
it with ``--from`` and parse the numbers back against the tables the runs wrote.
"""

from __future__ import annotations

import importlib.util
import json
import re
import sys
from pathlib import Path

import pandas as pd
import pytest

REPO = Path(__file__).resolve().parents[1]
TINY = [
    "train.episodes=4", "train.steps_per_episode=50", "train.n_envs=2", "report.dpi=40",
    "synth.minutes=1", "synth.envs=2", "synth.model_minutes=2", "synth.model_envs=2",
]  # fmt: skip


def _load_make_readme():
    spec = importlib.util.spec_from_file_location("make_readme", REPO / "docs" / "make_readme.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["make_readme"] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


mr = _load_make_readme()


def _outside(text: str) -> str:
    """The text with every generated block emptied: what the script must never change."""
    return mr.replace_blocks(text, dict.fromkeys(mr.BLOCKS, ""))


def _block(text: str, name: str) -> str:
    start, end = mr.block_spans(text)[name]
    return text[start:end]


def _int(s: str) -> int:
    return int(s.replace(",", ""))


def _seconds(s: str) -> int:
    m = re.fullmatch(r"(?:(\d+) min )?(\d+) s", s)
    assert m, s
    return 60 * int(m.group(1) or 0) + int(m.group(2))


# ----------------------------------------------------------------------------- fast


def test_readme_has_every_marker_pair_exactly_once() -> None:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    for name in mr.BLOCKS:
        opening, closing = f"<!-- make_readme:{name} -->", f"<!-- /make_readme:{name} -->"
        assert text.count(opening) == 1, opening
        assert text.count(closing) == 1, closing
        assert text.index(opening) < text.index(closing)
    assert sorted(re.findall(r"<!-- /?make_readme:([a-z_]+) -->", text)) == sorted(2 * mr.BLOCKS)
    spans = mr.block_spans(text)
    assert [n for n, _ in sorted(spans.items(), key=lambda kv: kv[1])] == list(mr.BLOCKS)
    for figure in mr.FIGURES:  # every figure the script copies is shown, and is there
        assert f"]({figure})" in text and (REPO / figure).is_file()


def test_replace_blocks_changes_only_the_inside_of_the_markers() -> None:
    text = (
        "# title\n\nhand-written 1\n<!-- make_readme:a -->\nold 1.0%\n<!-- /make_readme:a -->\n"
        "hand-written 2\n\n<!-- make_readme:b -->old<!-- /make_readme:b -->\ntail\n"
    )
    new = mr.replace_blocks(text, {"a": "new 2.0%", "b": "\nnew b\n"})
    assert new == (
        "# title\n\nhand-written 1\n<!-- make_readme:a -->\nnew 2.0%\n<!-- /make_readme:a -->\n"
        "hand-written 2\n\n<!-- make_readme:b -->\nnew b\n<!-- /make_readme:b -->\ntail\n"
    )
    assert mr.replace_blocks(new, {"a": "new 2.0%", "b": "new b"}) == new  # idempotent
    with pytest.raises(mr.ReadmeError, match="exactly once"):
        mr.replace_blocks(text + "<!-- make_readme:a -->\n", {"a": "x"})
    with pytest.raises(mr.ReadmeError, match="exactly once"):
        mr.replace_blocks(text, {"c": "x"})


def test_summary_rows_are_read_from_the_printed_summary() -> None:
    printed = (
        "trafficval run -> reports/demo\n  data            synthetic-us101.txt (SYNTHETIC)\n"
        "  policies        reused (same settings, seed and version)\n"
        "  train time      0.5 s\n  report          reports/demo/index.html\n"
    )
    rows = mr._summary_rows(printed)
    assert rows["policies"] == "reused (same settings, seed and version)"
    assert rows["train time"] == "0.5 s" and rows["data"] == "synthetic-us101.txt (SYNTHETIC)"


# ----------------------------------------------------------------------------- slow


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A work folder of the script's runs, with tiny settings and 1 min of synthetic traffic."""
    root = tmp_path_factory.mktemp("make_readme") / "work"
    mr.run_all(root, sets=TINY, quiet=True, log=lambda _: None)
    return root


@pytest.fixture()
def rendered(work: Path, tmp_path: Path) -> tuple[Path, str, str]:
    """A copy of README.md rendered from ``work``: (path, text before, text after)."""
    readme = tmp_path / "README.md"
    before = (REPO / "README.md").read_text(encoding="utf-8")
    readme.write_text(before, encoding="utf-8")
    assert mr.main(["--from", str(work), "--readme", str(readme), "--quiet"]) == 0
    return readme, before, readme.read_text(encoding="utf-8")


@pytest.mark.slow
def test_the_work_folder_records_the_readme_commands(work: Path) -> None:
    manifest = json.loads((work / "make_readme.json").read_text())
    runs = manifest["runs"]
    sets = [a for s in TINY for a in ("--set", s)]
    assert runs["demo"]["command"].split() == ["trafficval", "run", "--demo", *sets]
    assert runs["real"]["command"].split() == [
        "trafficval", "run", "--data", "tests/data/ngsim/us101_commonroad_scenes.txt.gz", *sets,
    ]  # fmt: skip
    assert runs["demo"]["summary"]["policies"] == "trained"
    assert runs["real"]["summary"]["policies"].startswith("reused")  # the same policy cache
    assert (work / "reports" / "demo" / "recovery.csv").is_file()
    assert (work / "reports" / "us101" / "headline.csv").is_file()


@pytest.mark.slow
def test_render_changes_only_the_blocks(rendered: tuple[Path, str, str]) -> None:
    _, before, after = rendered
    assert after != before
    assert _outside(after) == _outside(before)
    from trafficval import __version__

    for name in mr.BLOCKS:
        stamp = " ".join(_block(after, name).split())
        assert "Generated by `python docs/make_readme.py`" in stamp
        assert f"(trafficval {__version__}).*" in stamp


@pytest.mark.slow
def test_demo_block_has_the_recovery_table_numbers(
    work: Path, rendered: tuple[Path, str, str]
) -> None:
    readme, _, after = rendered
    block = " ".join(_block(after, "demo").split())
    manifest = json.loads((work / "make_readme.json").read_text())
    demo = manifest["runs"]["demo"]
    assert f"`{demo['command']}`" in block
    rec = pd.read_csv(work / "reports" / "demo" / "recovery.csv").set_index("n_limit").loc[3]
    bayes = pd.read_csv(work / "reports" / "demo" / "recovery_bayes.csv").set_index("n_limit")
    pct = r"(n/a|[\d.]+%)"
    m = re.search(
        rf"accepted in {pct} of ([\d,]+) compared states, the uniform baseline in "
        rf"{pct}, and {pct} of the ([\d,]+) drivers with >= 3 states compared for every "
        rf"level are identified; the Bayes-optimal classifier .*? identifies {pct} of them "
        rf"from the same cells and {pct} from all their steps",
        block,
    )
    assert m, block
    assert m.group(1) == mr._pct(rec["true level accepted %"])
    assert _int(m.group(2)) == rec["states compared (true level)"]
    assert m.group(3) == mr._pct(rec["uniform accepted %"])
    assert m.group(4) == mr._pct(rec["drivers identified %"])
    assert _int(m.group(5)) == rec["drivers (>= 3 common states)"]
    assert m.group(6) == mr._pct(bayes.loc[3, "Bayes, compared cells %"])
    assert m.group(7) == mr._pct(bayes.loc[3, "Bayes, all steps %"])
    # drivers and steps as the run printed them
    printed = re.match(r"([\d,]+) \(([\d,]+) drivers\)", demo["summary"]["decision steps"])
    assert printed
    steps, drivers = printed.groups()
    steps_m = re.search(
        r"([\d,]+) synthetic drivers \(passages of the 640 m window\), ([\d,]+) decision steps",
        block,
    )
    assert steps_m and steps_m.groups() == (drivers, steps)
    # the wall and CPU time of the run, as measured
    t = re.search(
        r"((?:\d+ min )?\d+ s) of wall time and ((?:\d+ min )?\d+ s) of CPU time on this "
        r"(\d+)-core machine",
        block,
    )
    assert t, block
    assert abs(_seconds(t.group(1)) - demo["wall_s"]) <= 0.5
    assert abs(_seconds(t.group(2)) - demo["cpu_s"]) <= 0.5
    assert int(t.group(3)) == manifest["cpus"]
    # the figures are the demo report's
    for dest, src in mr.FIGURES.items():
        assert (readme.parent / dest).read_bytes() == (work / "reports" / "demo" / src).read_bytes()


@pytest.mark.slow
def test_real_block_has_the_headline_table_and_the_ingest_counts(
    work: Path, rendered: tuple[Path, str, str]
) -> None:
    from trafficval.artifacts import read_parquet_metadata

    _, _, after = rendered
    block = _block(after, "real")
    head = pd.read_csv(work / "reports" / "us101" / "headline.csv")
    head = head[head["set"] == "all"].set_index(["n_limit", "model"])
    rows = [r for r in block.splitlines() if re.match(r"\| \d", r)]
    header = next(r for r in block.splitlines() if r.startswith("| n_limit"))
    names = {"level-k combined": "combined", "combined, Bonferroni": "combined_bonferroni"}
    models = [names.get(c.strip(), c.strip()) for c in header.strip("|").split("|")[2:]]
    # the levels (those with a compared state: the tiny models reach few), then uniform
    levels = sorted(
        m for m in head.index.get_level_values("model").unique() if m.startswith("level-")
    )
    assert models[: len(levels) + 1] == [*levels, "uniform"]
    assert [int(r.split("|")[1]) for r in rows] == [1, 3, 5]
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        lim, drivers = int(cells[0]), _int(cells[1])
        assert drivers == head.loc[lim]["drivers"].max()
        for model, cell in zip(models, cells[2:], strict=True):
            if cell == "–":  # no state compared for the model at this n_limit
                assert (lim, model) not in head.index
                continue
            m = re.fullmatch(r"(\d+\.\d)(?: \(([\d,]+)\))?", cell)
            assert m, cell
            expected = head.loc[(lim, model)]
            assert m.group(1) == f"{expected['mean_pct']:.1f}"
            assert (_int(m.group(2)) if m.group(2) else drivers) == expected["drivers"]
    summary = read_parquet_metadata(work / "reports" / "us101" / "steps.parquet")["summary"]
    text = " ".join(block.split())
    m = re.search(
        r"That gives (\d+) scenes .*?, ([\d,]+) vehicle tracks and ([\d,]+) decision steps of "
        r"([\d,]+) drivers \(([\d,]+) partial first and ([\d,]+) partial last steps, ([\d,]+) "
        r"steps off the modelled lanes 1–5 .*?, ([\d,]+) steps with a neighbour slot censored",
        text,
    )
    assert m, text
    # scenes with a decision step: the bundled file has 18 (tests/data/README.md), one of
    # them too short to keep a step once the edge slots are censored
    steps = pd.read_parquet(work / "reports" / "us101" / "steps.parquet")
    assert int(m.group(1)) == mr.scenes_of(steps, 10) <= 18
    assert [_int(g) for g in m.groups()[1:]] == [
        summary["vehicles"], summary["decision_steps"], summary["drivers"],
        summary["excluded"]["partial_first"], summary["excluded"]["partial_last"],
        summary["excluded"]["off_mainline"], summary["excluded"]["censored_edge"],
    ]  # fmt: skip
    assert f"the {_int(rows[-1].split('|')[2]):,} drivers with a state visited five" in text


@pytest.mark.slow
def test_check_detects_a_stale_readme_and_writes_nothing(
    work: Path, rendered: tuple[Path, str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    readme, _, after = rendered
    args = ["--check", "--from", str(work), "--readme", str(readme), "--quiet"]
    capsys.readouterr()
    assert mr.main(args) == 0
    assert capsys.readouterr().out == ""
    # a number in a block that no longer matches the run
    row = next(r for r in _block(after, "real").splitlines() if r.startswith("| 5 |"))
    stale_row = "| 5 | 999,999 |" + row.split("|", 3)[3]
    stale = after.replace(row, stale_row)
    readme.write_text(stale, encoding="utf-8")
    assert mr.main(args) == 1
    diff = capsys.readouterr().out
    assert f"-{stale_row}\n" in diff and f"+{row}\n" in diff
    assert readme.read_text(encoding="utf-8") == stale  # --check writes nothing
    # a figure that is not the demo report's
    readme.write_text(after, encoding="utf-8")
    figure = readme.parent / "docs" / "demo-training-reward.png"
    figure.write_bytes(b"not the figure")
    assert mr.main(args) == 1
    assert "docs/demo-training-reward.png differs" in capsys.readouterr().out
    assert figure.read_bytes() == b"not the figure"
    # a README without its markers is refused (exit 2), not silently left as it is
    readme.write_text(after.replace("<!-- /make_readme:real -->", ""), encoding="utf-8")
    assert mr.main(args) == 2
    assert "make_readme:real" in capsys.readouterr().err
