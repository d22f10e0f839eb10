"""Faults an adversarial pass over the command line found, each pinned on the real slices.

Nothing lost (``--out`` onto an input, a folder, a device or FIFO), a cache that
never serves damaged or foreign bytes, and bad input that ends with one line and
exit status 2, never a traceback.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest

from trafficval.artifacts import read_parquet
from trafficval.cli import main
from trafficval.config import Config
from trafficval.dataset import _frames_cache_path, _location_slug, build_steps
from trafficval.policy import save_policy
from trafficval.sim.level0 import level0_policy

SCENES = "us101_commonroad_scenes.txt.gz"
CONFIG = Config()


def one_line_error(capsys: pytest.CaptureFixture[str], *words: str) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("trafficval: error: "), err
    assert "\n" not in err and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return err


@pytest.fixture
def scenes(tmp_path: Path, ngsim_dir: Path) -> Path:
    """A private copy of the real US-101 scenes."""
    return Path(shutil.copy(ngsim_dir / SCENES, tmp_path / SCENES))


@pytest.fixture(scope="module")
def steps_and_policies(tmp_path_factory: pytest.TempPathFactory, ngsim_dir: Path) -> Path:
    """The real scenes' decision steps, the level-0 rule as a policy folder, and results."""
    d = tmp_path_factory.mktemp("run")
    os.environ["TRAFFICVAL_CACHE"] = str(d / "cache")
    assert main(["ingest", str(ngsim_dir / SCENES), "--out", str(d / "steps.parquet"),
                 "--quiet", "--no-cache"]) == 0  # fmt: skip
    save_policy(level0_policy(CONFIG.spaces), d / "policies" / "level-0")
    argv = ["validate", "--steps", str(d / "steps.parquet"), "--policies", str(d / "policies")]
    assert main([*argv, "--out", str(d / "results.parquet"), "--quiet"]) == 0
    return d


# ------------------------------------------------------------------ nothing lost
def test_ingest_refuses_an_out_that_is_its_input_by_path_link_or_inode(
    scenes: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = scenes.read_bytes()
    hard = tmp_path / "hard.gz"
    os.link(scenes, hard)
    soft = tmp_path / "soft.gz"
    soft.symlink_to(scenes)
    for out in (scenes, tmp_path / "." / SCENES, hard, soft):
        assert main(["ingest", str(scenes), "--out", str(out), "--quiet"]) == 2
        one_line_error(capsys, "is the input", "refusing")
    assert scenes.read_bytes() == before and soft.is_symlink()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([SCENES, "hard.gz", "soft.gz"])


def test_out_that_is_a_folder_fifo_or_device_is_refused_and_left_alone(
    scenes: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    for out in (tmp_path, fifo, Path(os.devnull)):
        assert main(["ingest", str(scenes), "--out", str(out), "--quiet"]) == 2
        one_line_error(capsys, str(out))
    assert fifo.exists() and not fifo.is_file() and Path(os.devnull).is_char_device()


def test_an_out_under_a_file_is_refused(
    scenes: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["ingest", str(scenes), "--out", str(scenes / "x" / "s.parquet"), "--quiet"]) == 2
    one_line_error(capsys, "not a folder")
    assert main(["report", "--results", str(scenes), "--out", str(scenes), "--quiet"]) == 2
    one_line_error(capsys, "is the input")


def test_validate_refuses_to_overwrite_its_steps_or_policies(
    steps_and_policies: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = steps_and_policies
    steps = d / "steps.parquet"
    before = steps.read_bytes()
    for out in (steps, d / "policies" / "level-0.json"):
        code = main(["validate", "--steps", str(steps), "--policies", str(d / "policies"),
                     "--out", str(out), "--quiet"])  # fmt: skip
        assert code == 2
        one_line_error(capsys, "is the input")
    assert steps.read_bytes() == before


def test_a_full_disk_is_one_line_and_leaves_no_temporary_file(
    scenes: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def full(*_a: object, **_k: object) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "s.parquet"))

    monkeypatch.setattr(pq, "write_table", full)
    out = tmp_path / "out"
    out.mkdir()
    assert main(["ingest", str(scenes), "--out", str(out / "s.parquet"), "--no-cache"]) == 2
    one_line_error(capsys, "No space left on device")
    assert list(out.iterdir()) == []


# ------------------------------------------------------------------ cache integrity
@pytest.fixture
def cached(scenes: Path, tmp_path: Path) -> tuple[Path, pd.DataFrame]:
    """A cache filled by one ingest of the scenes, and their steps made without a cache.

    (``build_steps`` returns only when its background cache writes are done.)
    """
    cache = tmp_path / "cache"
    fresh, _, _ = build_steps([scenes], CONFIG, use_cache=False)
    build_steps([scenes], CONFIG, cache_dir=cache, use_cache=True)
    return cache, fresh


def test_a_flipped_byte_in_a_cached_step_table_is_a_miss_not_a_hit(
    scenes: Path, cached: tuple[Path, pd.DataFrame]
) -> None:
    cache, fresh = cached
    (entry,) = cache.glob("steps-*.parquet")
    data = bytearray(entry.read_bytes())
    data[len(data) // 3] ^= 0x40
    entry.write_bytes(bytes(data))
    with pytest.warns(UserWarning, match="damaged cache entry"):
        again, _, summary = build_steps([scenes], CONFIG, cache_dir=cache, use_cache=True)
    assert summary.cache.startswith("miss")
    pd.testing.assert_frame_equal(again, fresh)


def test_a_truncated_frame_cache_entry_is_recomputed_with_a_warning(
    scenes: Path, cached: tuple[Path, pd.DataFrame]
) -> None:
    cache, fresh = cached
    for p in cache.glob("steps-*"):
        p.unlink()  # force the frame cache to be read
    (entry,) = cache.glob("frames-*.parquet")
    entry.write_bytes(entry.read_bytes()[: entry.stat().st_size // 2])
    with pytest.warns(UserWarning, match="truncated or replaced"):
        again, _, summary = build_steps([scenes], CONFIG, cache_dir=cache, use_cache=True)
    assert summary.cache == "miss (frames cached for 0/1 files)"
    pd.testing.assert_frame_equal(again, fresh)


def test_cache_names_never_leave_the_cache_folder(scenes: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    cache.mkdir()
    for location in ("../../evil", "/etc/x", "a/b", ".hidden", "us-101"):
        entry = _frames_cache_path(cache, "ab" * 32, location, scenes)
        assert entry.parent == cache, location
    assert _location_slug("us-101") == "us-101" and "/" not in _location_slug("../x")
    with pytest.raises(ValueError, match="digest"):
        _frames_cache_path(cache, "../../../../tmp/evil", "us-101", scenes)
    # a forged digest memo: the entry is not trusted, the file is hashed again
    st = scenes.stat()
    sig = [st.st_size, st.st_mtime_ns, st.st_ctime_ns]
    memo = {f"{st.st_dev}:{st.st_ino}": {"stat": sig, "blake2b": "../../../escape"}}
    (cache / "digests.json").write_text(json.dumps(memo))
    build_steps([scenes], CONFIG, cache_dir=cache, use_cache=True)
    assert not list(tmp_path.glob("escape*")) and not list(tmp_path.parent.glob("escape*"))
    assert all(p.parent == cache for p in cache.rglob("*"))


def test_a_cache_hit_keeps_each_files_period_and_records_this_runs_provenance(
    scenes: Path, tmp_path: Path
) -> None:
    cache = tmp_path / "cache"
    a = tmp_path / "trajectories-0750am-0805am.txt.gz"
    b = tmp_path / "trajectories-0805am-0820am.txt.gz"
    shutil.copy(scenes, a)
    shutil.copy(scenes, b)  # the same bytes under another period's name
    sa, _, _ = build_steps([a], CONFIG, cache_dir=cache, use_cache=True)
    sb, meta_b, _ = build_steps([b], CONFIG, cache_dir=cache, use_cache=True)
    assert set(sa.period) == {"0750am-0805am"} and set(sb.period) == {"0805am-0820am"}
    other = Config(validate=type(CONFIG.validate)(alpha=0.01))  # not part of the cache key
    again, meta, summary = build_steps([b], other, cache_dir=cache, use_cache=True)
    assert summary.cache.startswith("hit")
    assert meta["config"]["validate"]["alpha"] == 0.01
    assert [f["name"] for f in meta["inputs"]] == [b.name]
    assert meta["created_utc"] >= meta_b["created_utc"]
    pd.testing.assert_frame_equal(again, sb)


def test_a_cache_folder_that_cannot_be_written_costs_a_warning_not_the_result(
    scenes: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("x")
    monkeypatch.setenv("TRAFFICVAL_CACHE", str(blocker / "cache"))
    out = tmp_path / "steps.parquet"
    assert main(["ingest", str(scenes), "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "trafficval: warning:" in err and "working without it" in err and "Traceback" not in err
    fresh, _, _ = build_steps([scenes], CONFIG, use_cache=False)
    pd.testing.assert_frame_equal(read_parquet(out)[0], fresh)


# ------------------------------------------------------------------ bad settings
@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["config", "--set", "report.dpi=100000"], ["report.dpi", "1200"]),
        (["config", "--set", "train.seed=-1"], ["train.seed", "non-negative"]),
    ],
)
def test_settings_out_of_range_are_one_line(
    argv: list[str], words: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    one_line_error(capsys, *words)


def test_a_config_that_is_not_utf8_or_is_a_folder_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    latin = tmp_path / "latin1.toml"
    latin.write_bytes("[report]\ntitle = 'Caf\xe9'\n".encode("latin-1"))
    assert main(["config", "--config", str(latin)]) == 2
    one_line_error(capsys, "not UTF-8")
    assert main(["config", "--config", str(tmp_path)]) == 2
    one_line_error(capsys, "is a directory")


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--out", "p", "--seed", "-1"],
        ["sim", "--out", "s.txt", "--minutes", "inf"],
        ["sim", "--out", "s.txt", "--minutes", "nan"],
        ["synth", "--out", "d", "--minutes", "1e300"],
        ["run", "--demo", "--seed", "x"],
    ],
)
def test_bad_numbers_on_the_command_line_exit_2_before_any_work(
    argv: list[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    assert "Traceback" not in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ bad inputs to report
def test_report_on_an_empty_results_table_is_one_line(
    steps_and_policies: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = pq.read_table(steps_and_policies / "results.parquet")
    empty = tmp_path / "empty.parquet"
    pq.write_table(table.slice(0, 0), empty)
    assert main(["report", "--results", str(empty), "--out", str(tmp_path / "r")]) == 2
    one_line_error(capsys, "empty")
    assert not (tmp_path / "r" / "index.html").exists()


def test_report_refuses_a_steps_file_the_results_were_not_made_from(
    steps_and_policies: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = steps_and_policies
    other = tmp_path / "other.parquet"
    steps = pq.read_table(d / "steps.parquet")
    pq.write_table(steps.slice(0, 100).replace_schema_metadata(steps.schema.metadata), other)
    code = main(["report", "--results", str(d / "results.parquet"), "--steps", str(other),
                 "--out", str(tmp_path / "r"), "--quiet"])  # fmt: skip
    assert code == 2
    one_line_error(capsys, "not the decision-step table")


def test_report_into_an_old_report_folder_removes_only_its_own_stale_files(
    steps_and_policies: Path, tmp_path: Path
) -> None:
    d, out = steps_and_policies, tmp_path / "r"
    results, steps = str(d / "results.parquet"), str(d / "steps.parquet")
    assert main(["report", "--results", results, "--steps", steps, "--out", str(out),
                 "--quiet"]) == 0  # fmt: skip
    with_steps = {p.name for p in out.iterdir()}
    (out / "my-notes.txt").write_text("mine")
    assert main(["report", "--results", results, "--out", str(out), "--quiet"]) == 0
    now = {p.name for p in out.iterdir()}
    gone = with_steps - now
    assert gone and all(n.endswith((".png", ".csv")) for n in gone)  # the data figures
    assert "my-notes.txt" in now and "index.html" in now
    listed = json.loads((out / ".trafficval-report.json").read_text())["files"]
    assert set(listed) == now - {"my-notes.txt", ".trafficval-report.json"}


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("vehicle_id,level\nabc,1\n", ["line 2", "vehicle_id", "'abc'"]),
        ("vehicle_id,level\n12,two\n", ["line 2", "true_level", "'two'"]),
        ("vehicle_id,level\n12,1.5\n", ["true_level"]),
        ("vehicle_id,level\n1e30,1\n", ["vehicle_id"]),
    ],
)
def test_a_truth_file_with_bad_ids_or_levels_is_one_line(
    text: str, words: list[str], steps_and_policies: Path, tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    d = steps_and_policies
    truth = tmp_path / "truth.csv"
    truth.write_text(text)
    argv = ["validate", "--steps", str(d / "steps.parquet"), "--policies", str(d / "policies")]
    code = main([*argv, "--truth", str(truth), "--out", str(tmp_path / "r.parquet")])
    assert code == 2
    one_line_error(capsys, str(truth), *words)
    assert not (tmp_path / "r.parquet").exists()


# ------------------------------------------------------------------ the process itself
def test_a_closed_pipe_ends_quietly() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from trafficval.cli import main; "
         "time.sleep(1.0); sys.exit(main(['config', '--show']))"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the reader goes away before anything is written (``| head -0``)
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert "Traceback" not in err and "BrokenPipe" not in err, err


@pytest.mark.parametrize("delay_s", [0.3, 0.9])
def test_ctrl_c_in_the_first_second_is_one_line(delay_s: float, tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "trafficval", "run", "--demo", "--out", str(tmp_path / "r")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=tmp_path,
    )  # fmt: skip
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    text = err.decode()
    # 130, or killed by SIGINT after the message (when the signal lands inside a C
    # extension's import, CPython ends the process by the signal): a shell shows 130 for both
    assert proc.returncode in (130, -signal.SIGINT), text
    assert "Traceback" not in text and text.strip().endswith("trafficval: interrupted"), text


def test_warnings_are_one_line_on_the_command_line(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import trafficval.cli.config as cfg

    def noisy(args: object) -> str:
        warnings.warn("something odd\nsecond line", UserWarning, stacklevel=1)
        return ""

    monkeypatch.setattr(cfg, "render", noisy)
    assert main(["config"]) == 0
    assert capsys.readouterr().err.strip() == "trafficval: warning: something odd"


def test_the_report_shows_what_the_ingest_read_kept_and_left_out(
    steps_and_policies: Path, tmp_path: Path
) -> None:
    d, out = steps_and_policies, tmp_path / "r"
    assert main(["report", "--results", str(d / "results.parquet"), "--steps",
                 str(d / "steps.parquet"), "--out", str(out), "--quiet"]) == 0  # fmt: skip
    table = dict(pd.read_csv(out / "ingest.csv").itertuples(index=False, name=None))
    # the real scenes (tests/data/README.md): 46,233 rows, 681 tracks, nothing implausible;
    # with the default censored edges 1,011 of the literal procedure's 3,613 steps (586
    # drivers) are left out, at the short scenes' ends (tests/test_real_data.py)
    assert table["rows read"] == 46_233 and table["vehicles"] == 681
    assert table["decision steps"] == 2_602 and table["drivers"] == 489
    assert table["steps excluded: partial first step of a track"] == 681
    assert table["steps excluded: on or into a lane that is not modelled"] == 129
    assert [n for what, n in table.items() if "censored" in what] == [1_011]
    assert table["rows excluded: short position excursions (tracking glitches)"] == 0
    assert "What the ingest read, kept and left out" in (out / "index.html").read_text()
