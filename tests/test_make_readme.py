"""``docs/make_readme.py``: the README's generated parts come from the runs, nothing else moves.

The fast tests check the markers of the repository's README and the block mechanics.
The slow ones make a small work folder the way ``python docs/make_readme.py`` does
(``trafficval run --demo`` and ``trafficval run --data`` on the bundled real scenes, with
tiny training settings and a short synthetic recording), render a copy of README.md from
it with ``--from`` and parse the numbers back against the tables the runs wrote.
"""

from __future__ import annotations

import importlib.util
import itertools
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


def _tables(text: str) -> list[tuple[list[str], list[list[str]]]]:
    """The Markdown tables of ``text`` in order: (header cells, rows of cells)."""
    out, lines = [], text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("|") and (i == 0 or not lines[i - 1].startswith("|")):
            block = list(itertools.takewhile(lambda r: r.startswith("|"), lines[i:]))
            cells = [[c.strip() for c in r.strip().strip("|").split("|")] for r in block]
            assert set("".join(cells[1])) == {"-"}, block  # the separator row
            out.append((cells[0], cells[2:]))
    return out


def _cell(row: pd.Series) -> str:
    """A headline row as the README shows it: pooled % [ci_low, ci_high]."""
    cell = f"{row['pooled_pct']:.1f}"
    if pd.notna(row["ci_low"]) and pd.notna(row["ci_high"]):
        cell += f" [{row['ci_low']:.1f}, {row['ci_high']:.1f}]"
    return cell


COMBINED_NAMES = ["combined (any level)", "combined (any level at alpha/L, more lenient)"]


def _check_real_table(text: str, head: pd.DataFrame) -> list[list[str]]:
    """The README's headline tables against ``headline.csv``: the single levels and uniform
    on the common set first, then the combined rows in a table of their own after the
    words that say why; returns the first table's rows."""
    from trafficval.validate import COMBINED, COMBINED_BONFERRONI

    head = head.assign(model=head["model"].astype(str))
    (header, rows), (c_header, c_rows) = _tables(text)
    assert header[:3] == ["n_limit", "common states", "drivers"]
    singles = header[3:]
    # the order: the levels by number, uniform, then (the second table) combined
    levels = [m for m in singles if m.startswith("level-")]
    assert singles == [*levels, "uniform"]
    assert levels == sorted(levels, key=lambda m: int(m.split("-")[1]))
    assert set(head["model"]) - {COMBINED, COMBINED_BONFERRONI} <= set(singles)
    assert c_header == ["n_limit", *COMBINED_NAMES]
    combined = [COMBINED, COMBINED_BONFERRONI]
    lines = text.splitlines()
    first = lines.index("| " + " | ".join(header) + " |")
    second = lines.index("| " + " | ".join(c_header) + " |")
    assert not any(r.startswith("|") for r in lines[first + len(rows) + 2 : second])
    words = " ".join(" ".join(lines[first + len(rows) + 2 : second]).split())
    assert "one chance per level" in words and "against uniform's one" in words
    assert "more lenient still, not a correction" in words
    limits = sorted(int(x) for x in head["n_limit"].unique())
    assert [int(r[0]) for r in rows] == limits == [int(r[0]) for r in c_rows]
    pattern = r"n_limit = ([\d, and]+?) (?:has|have) no common set \(([^)]*)\)"
    said = {  # n_limit -> why it has no common set, as the words after the table say
        int(n): m.group(2)
        for m in re.finditer(pattern, " ".join(text.split()))
        for n in re.findall(r"\d+", m.group(1))
    }
    for row, c_row in zip(rows, c_rows, strict=True):
        lim = int(row[0])
        common = head[(head["n_limit"] == lim) & (head["set"] == "common")].set_index("model")
        if common.empty:  # no state compared for every model: said, no number
            assert row[1:3] == ["none", "–"], row
            compared = set(head[(head["n_limit"] == lim) & (head["set"] == "all")]["model"])
            for model, cell in zip(singles, row[3:], strict=True):
                assert cell == ("no common set" if model in compared else "not compared")
            assert c_row[1:] == ["no common set"] * 2
            never = [m for m in singles if m not in compared]
            why = f"{', '.join(never)} compared in no state" if never else "no state compared"
            assert said.get(lim, "").startswith(why), (lim, said)
            continue
        # the common set: every model on the same states and drivers
        assert lim not in said, (lim, said)
        assert common["compared_states"].nunique() == 1 and common["drivers"].nunique() == 1
        assert _int(row[1]) == common["compared_states"].iloc[0]
        assert _int(row[2]) == common["drivers"].iloc[0]
        compared = set(head[(head["n_limit"] == lim) & (head["set"] == "all")]["model"])
        for model, cell in zip(singles, row[3:], strict=True):
            if model not in compared:  # validated, compared in no state here
                assert cell == "not compared", (lim, model)
                continue
            assert cell == _cell(common.loc[model]), (lim, model)
        for model, cell in zip(combined, c_row[1:], strict=True):
            assert cell == _cell(common.loc[model]), (lim, model)
    return rows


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


def _headline(rows: list[tuple[int, str, str, int, int, float, float, float]]) -> pd.DataFrame:
    """A headline.csv of (n_limit, set, model, drivers, states, pooled %, ci_low, ci_high)."""
    h = pd.DataFrame(rows, columns=["n_limit", "set", "model", "drivers", "compared_states",
                                    "pooled_pct", "ci_low", "ci_high"])  # fmt: skip
    h["modelled_states"] = (h["compared_states"] * h["pooled_pct"] / 100).round().astype(int)
    h["mean_pct"] = h["median_pct"] = h["pooled_pct"]
    h["diff_uniform_pp"] = h["diff_low"] = h["diff_high"] = float("nan")
    return h


def test_real_table_leads_with_the_levels_and_uniform_on_the_common_set() -> None:
    nan = float("nan")
    singles = ["level-0", "level-1", "level-2", "level-3", "level-10", "uniform"]
    models = [*singles[::-1], "combined_bonferroni", "combined"]  # any order in the CSV
    rows = []
    for i, m in enumerate(models):
        rows += [
            (1, "all", m, 400 + i, 900 + i, 80.0 + i, 78.0 + i, 82.0 + i),
            (1, "common", m, 150, 321, 70.25 + i, 65.04 + i, 75.55 + i),
            (3, "common", m, 12, 20, 50.0 + i, nan, nan),  # no interval: the % alone
            (3, "all", m, 30, 40, 60.0, 55.0, 65.0),
        ]
        if m != "level-0":  # n_limit 5: level-0 compared in no state, so no common set
            rows.append((5, "all", m, 3, 4, 50.0, 0.0, 100.0))
    head = _headline(rows)
    text, drivers = mr.real_table(head, [*singles, "level-4"], alpha=0.05)
    assert drivers == {1: 407, 3: 30, 5: 3}  # drivers with a compared state for some model
    (header, table), (c_header, c_table) = _tables(text)
    # the levels (by number; level-4 validated but compared nowhere), uniform; then combined
    assert header == ["n_limit", "common states", "drivers", "level-0", "level-1", "level-2",
                      "level-3", "level-4", "level-10", "uniform"]  # fmt: skip
    assert c_header == ["n_limit", *COMBINED_NAMES]
    assert table[0] == ["1", "321", "150", "75.2 [70.0, 80.5]", "74.2 [69.0, 79.5]",
                        "73.2 [68.0, 78.5]", "72.2 [67.0, 77.5]", "not compared",
                        "71.2 [66.0, 76.5]", "70.2 [65.0, 75.5]"]  # fmt: skip
    assert table[1][:4] == ["3", "20", "12", "55.0"] and table[1][-1] == "50.0"
    assert table[2] == ["5", "none", "–", "not compared", *["no common set"] * 3,
                        "not compared", "no common set", "no common set"]  # fmt: skip
    assert c_table == [["1", "77.2 [72.0, 82.5]", "76.2 [71.0, 81.5]"],
                       ["3", "57.0", "56.0"], ["5", "no common set", "no common set"]]  # fmt: skip
    flat = " ".join(text.split())
    assert "n_limit = 5 has no common set (level-0, level-4 compared in no state)" in flat
    # n_limits without a common set for the same reason are said once
    three = head[head["set"] == "all"]  # no common set at n_limit 1 and 3 either
    flat_3 = " ".join(mr.real_table(three, singles)[0].split())
    assert "n_limit = 1 and 3 have no common set (no state compared for every model)" in flat_3
    assert "n_limit = 5 has no common set (level-0 compared in no state)" in flat_3
    _check_real_table(mr.real_table(three, singles)[0], three)
    # the words between the tables: the extra chances, and the alpha/L variant for what it is
    assert flat.index("| 5 | none") < flat.index("| n_limit | combined")
    assert flat.index("| 5 | none") < flat.index("any of levels 1, 2, 3, 4, 10 is not rejected")
    assert flat.index("one chance per level, 5 against uniform's one") < flat.index(
        "| n_limit | combined"
    )
    assert "at alpha/5 = 0.01 instead of alpha = 0.05" in flat
    assert "more lenient still, not a correction" in flat
    assert "Bonferroni" not in text and "level-k combined" not in text
    _check_real_table(text, head)  # the checker of the slow test agrees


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
    rows = _check_real_table(block, head)
    assert [int(r[0]) for r in rows] == [1, 3, 5]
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
    five = head[(head["n_limit"] == 5) & (head["set"] == "all")]["drivers"].max()
    assert f"the {five:,} drivers with a state visited five" in text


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
