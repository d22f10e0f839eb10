"""Readers: every layout and compression gives the same frame table; bad input fails clearly."""

from __future__ import annotations

import bz2
import gzip
import os
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.ngsim import Track, literal_config, raw_table, write_dot_csv, write_whitespace

from trafficval.config import FEET_TO_M, load_config
from trafficval.dataset import build_steps, read_steps
from trafficval.ingest import IngestError, read_source

TRACKS = [
    Track(1, range(0, 41), 2, 100.0, 20.0, 0.5),
    Track(2, range(3, 41), [2] * 10 + [1] * 28, 130.0, 18.0),
    Track(3, range(0, 31), 7, 90.0, 15.0),
]
NAME = "trajectories-0805am-0820am"
# the literal procedure: with the defaults' censored edges these three tracks (alone on
# the road but for each other) have no steps at all, and the cache and metadata tests
# need some (test_the_step_cache_tells_the_kinematics_and_censoring_apart)
CONFIG = literal_config()


@pytest.fixture()
def raw() -> pd.DataFrame:
    return raw_table(TRACKS)


@pytest.fixture()
def txt(tmp_path: Path, raw: pd.DataFrame) -> Path:
    return write_whitespace(raw, tmp_path / f"{NAME}.txt")


def test_whitespace_release_converts_feet_exactly(txt: Path, raw: pd.DataFrame) -> None:
    frames, stats = read_source(txt)
    assert stats.rows_read == len(raw)
    raw = raw.sort_values(["Vehicle_ID", "Frame_ID"]).reset_index(drop=True)
    assert frames.y_m.tolist() == (raw.Local_Y * FEET_TO_M).tolist()
    assert frames.v_mps.tolist() == (raw.v_Vel * FEET_TO_M).tolist()
    assert frames.a_mps2.tolist() == (raw.v_Acc * FEET_TO_M).tolist()
    assert frames.lane.tolist() == raw.Lane_ID.tolist()
    assert frames.t_s.tolist() == (raw.Frame_ID * 0.1).tolist()
    assert set(frames.period) == {"0805am-0820am"}
    assert list(frames.columns) == [
        "location", "period", "vehicle_id", "frame", "t_s", "lane", "y_m", "x_m", "v_mps",
        "a_mps2", "length_m", "class", "preceding", "space_headway_m",
    ]  # fmt: skip


def _compressed(txt: Path, kind: str) -> Path:
    data = txt.read_bytes()
    if kind == "gz":
        out = txt.with_name(txt.name + ".gz")
        out.write_bytes(gzip.compress(data))
    elif kind == "bz2":
        out = txt.with_name(txt.name + ".bz2")
        out.write_bytes(bz2.compress(data))
    else:
        out = txt.with_suffix(".zip")
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr(txt.name, data)
    return out


@pytest.mark.parametrize("kind", ["gz", "bz2", "zip"])
def test_compressed_files_read_the_same(txt: Path, kind: str) -> None:
    ref, _ = read_source(txt)
    got, _ = read_source(_compressed(txt, kind))
    pd.testing.assert_frame_equal(got, ref)


@pytest.mark.parametrize("compress", [None, "gz", "zip"])
def test_dot_csv_export_matches_the_whitespace_release(
    tmp_path: Path, raw: pd.DataFrame, txt: Path, compress: str | None
) -> None:
    csv = write_dot_csv(raw, tmp_path / "ngsim.csv")
    if compress:
        csv = _compressed(csv, compress)
    got, stats = read_source(csv, location="us-101")
    ref, _ = read_source(txt)
    assert stats.rows_other_locations == len(raw)  # the i-80 copy is filtered out
    # the period comes from the clock origin (08:04:xx local) -> the 0805am window
    assert set(got.period) == {"0805am-0820am"}
    pd.testing.assert_frame_equal(got, ref, check_exact=False, rtol=1e-12)
    other, _ = read_source(csv, location="I-80")
    assert len(other) == len(raw) and set(other.location) == {"i-80"}


def write_text(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


BAD_CASES = {
    "empty": (lambda p, raw: write_text(p / "e.txt", ""), "empty file"),
    "blank": (lambda p, raw: write_text(p / "b.txt", "\n\n"), "empty file"),
    "columns": (
        lambda p, raw: write_text(p / "c.txt", "1 2 3\n"),
        "expected 18 whitespace-separated columns",
    ),
    "header-only": (
        lambda p, raw: write_text(p / "h.csv", ",".join(raw.columns) + "\n"),
        "no data rows",
    ),
    "missing-column": (
        lambda p, raw: _csv(p / "m.csv", raw.drop(columns=["v_Vel"])),
        "missing required column",
    ),
    "unknown-column": (
        lambda p, raw: _csv(p / "u.csv", raw.assign(speed_mph=1.0)),
        "unknown column",
    ),
    "non-numeric": (
        lambda p, raw: _csv(p / "n.csv", raw.astype({"v_Vel": object}).assign(v_Vel="fast")),
        "non-numeric value 'fast' in column v_Vel (line 2)",
    ),
    "non-numeric-whitespace": (
        lambda p, raw: write_text(
            p / "w.txt",
            write_whitespace(raw, p / "w0.txt")
            .read_text()
            .replace(repr(float(raw.v_Vel.iloc[2])), "fast", 1),
        ),
        "non-numeric value 'fast' in column v_Vel (line 3)",
    ),
    "nan": (
        lambda p, raw: _csv(
            p / "nan.csv", raw.assign(Lane_ID=np.where(raw.index == 5, np.nan, raw.Lane_ID))
        ),
        "NaN/missing value in required column Lane_ID",
    ),
    "duplicates": (
        lambda p, raw: write_whitespace(pd.concat([raw, raw.iloc[[4]]]), p / "d.txt"),
        "duplicate rows for vehicle 1 frame 4",
    ),
    "unknown-lane": (
        lambda p, raw: write_whitespace(
            raw.assign(Lane_ID=raw.Lane_ID.where(raw.index != 3, 9)), p / "l.txt"
        ),
        "lane id(s) [9.0] outside the known set for us-101",
    ),
    "metres": (
        lambda p, raw: write_whitespace(raw.assign(v_Length=raw.v_Length * FEET_TO_M), p / "m.txt"),
        "expected feet",
    ),
    "truncated-gz": (
        lambda p, raw: _truncate(_compressed(write_whitespace(raw, p / "t.txt"), "gz")),
        "truncated or corrupt",
    ),
    "truncated-zip": (
        lambda p, raw: _truncate(_compressed(write_whitespace(raw, p / "t.txt"), "zip")),
        "not a readable zip archive",
    ),
    "location": (
        lambda p, raw: write_dot_csv(
            raw, p / "loc.csv", location="lankershim", extra_location=None
        ),
        "location filter 'us-101' matches no rows (found: lankershim)",
    ),
}


def _csv(path: Path, df: pd.DataFrame) -> Path:
    df.to_csv(path, index=False)
    return path


def _truncate(path: Path) -> Path:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_input_gives_one_clear_error(tmp_path: Path, raw: pd.DataFrame, case: str) -> None:
    make, message = BAD_CASES[case]
    path = make(tmp_path, raw)
    with pytest.raises(IngestError) as err:
        read_source(path)
    text = str(err.value)
    assert message in text
    assert text.startswith(str(path)), text  # names the file first
    assert "\n" not in text


def test_odd_but_usable_data_is_counted(tmp_path: Path, raw: pd.DataFrame) -> None:
    raw = raw.copy()
    raw.loc[raw.index[:3], "v_Acc"] = -11.2  # NGSIM's clip
    raw = raw[raw.Frame_ID != 20]  # a gap in every track
    frames, stats = read_source(write_whitespace(raw, tmp_path / "odd.txt"))
    assert stats.v_acc_clipped == 3
    assert stats.frame_gaps == 3
    assert stats.excluded == {"rows_position_jump": 0} and stats.position_jumps == 0
    assert len(frames) == len(raw)


def test_cache_hits_on_same_content_and_misses_on_change(
    tmp_path: Path, txt: Path, raw: pd.DataFrame
) -> None:
    cache = tmp_path / "cache"
    first, _, s1 = build_steps([txt], CONFIG, cache_dir=cache, use_cache=True)
    assert s1.cache.startswith("miss")
    copy = tmp_path / "renamed.txt"
    copy.write_bytes(txt.read_bytes())
    second, _, s2 = build_steps([txt], CONFIG, cache_dir=cache, use_cache=True)
    assert s2.cache.startswith("hit")
    pd.testing.assert_frame_equal(first, second)
    assert s2.decision_steps == s1.decision_steps and s2.excluded == s1.excluded
    # another threshold: the frames come from the cache, the steps are recomputed
    cfg, _ = load_config(overrides=["spaces.close_m=5.0"])
    _, _, s3 = build_steps([txt], cfg, cache_dir=cache, use_cache=True)
    assert s3.cache == "miss (frames cached for 1/1 files)"
    # a damaged cache entry is recomputed, not fatal
    for f in cache.glob("steps-*.parquet"):
        f.write_bytes(b"garbage")
    again, _, _ = build_steps([txt], CONFIG, cache_dir=cache, use_cache=True)
    pd.testing.assert_frame_equal(first, again)
    # new content: a miss
    write_whitespace(raw.assign(v_Vel=raw.v_Vel + 1.0), txt)
    _, _, s5 = build_steps([txt], CONFIG, cache_dir=cache, use_cache=True)
    assert s5.cache == "miss (frames cached for 0/1 files)"


def test_the_step_cache_tells_the_kinematics_and_censoring_apart(tmp_path: Path, txt: Path):
    """Steps cached under the literal procedure are never served for another ingest
    setting; the frames are (they do not depend on it)."""
    cache = tmp_path / "cache"
    literal, _, s1 = build_steps([txt], CONFIG, cache_dir=cache, use_cache=True)
    assert s1.cache.startswith("miss") and s1.decision_steps == len(literal) == 7
    defaults, _ = load_config()
    steps, _, s2 = build_steps([txt], defaults, cache_dir=cache, use_cache=True)
    assert s2.cache == "miss (frames cached for 1/1 files)"
    # vehicles 1 and 2 are 30 m apart, vehicle 3 (lane 7) just behind them: every step
    # has an empty slot whose sight range leaves the recorded road (vehicle 3's 3 steps
    # are on lane 7 either way)
    assert len(steps) == s2.decision_steps == 0
    assert s2.excluded["censored_edge"] == 7 and s2.excluded["off_mainline"] == 3
    savgol = literal_config("ingest.kinematics='savgol'")
    steps, _, s3 = build_steps([txt], savgol, cache_dir=cache, use_cache=True)
    assert s3.cache == "miss (frames cached for 1/1 files)" and len(steps) == 7
    # positions of constant acceleration: the fit gives the file's own speeds back
    np.testing.assert_allclose(steps.accel_mps2, literal.accel_mps2, atol=1e-8)


def test_metadata_records_config_inputs_and_version(txt: Path) -> None:
    from trafficval import __version__
    from trafficval.artifacts import file_blake2b

    _, meta, summary = build_steps([txt], CONFIG, use_cache=False)
    assert meta["trafficval_version"] == __version__
    assert meta["config"]["spaces"]["close_m"] == 11.0
    assert meta["inputs"] == [{"name": txt.name, "blake2b": file_blake2b(txt)}]
    assert len(meta["inputs"][0]["blake2b"]) == 64  # BLAKE2b-256, as b2sum -l 256 prints
    assert meta["summary"]["decision_steps"] == summary.decision_steps > 0


def test_overlapping_files_are_rejected(tmp_path: Path, raw: pd.DataFrame) -> None:
    a = write_whitespace(raw, tmp_path / "a.txt")
    b = write_whitespace(raw, tmp_path / "a-copy.txt")
    # different names -> different periods: fine
    _, _, s = build_steps([a, b], CONFIG, use_cache=False)
    assert s.drivers == 4
    c = write_whitespace(raw, tmp_path / f"{NAME}.txt")
    d = tmp_path / "sub"
    d.mkdir()
    e = write_whitespace(raw, d / f"{NAME}.txt")
    with pytest.raises(IngestError, match="the files overlap"):
        build_steps([c, e], CONFIG, use_cache=False)


def _age(path: Path, seconds: float) -> None:
    """Set a file's modification time ``seconds`` into the past (out of the racy window)."""
    t = path.stat().st_mtime - seconds
    os.utime(path, (t, t))


def test_digest_memo_trusts_only_old_unchanged_files(tmp_path: Path, txt: Path) -> None:
    from trafficval.artifacts import file_blake2b
    from trafficval.dataset import DigestMemo

    cache = tmp_path / "cache"
    cache.mkdir()
    memo = DigestMemo(cache)
    assert memo.hash(txt) == file_blake2b(txt)
    assert memo.lookup(txt) is None  # just written: racy, not remembered
    _age(txt, 60)
    digest = memo.hash(txt)
    assert memo.lookup(txt) == digest
    memo.save()
    assert DigestMemo(cache).lookup(txt) == digest  # persisted
    # an edit of the same size, even with the old modification time restored,
    # changes the ctime: the memo no longer answers
    st = txt.stat()
    data = bytearray(txt.read_bytes())
    data[-2:-1] = b"9" if data[-2:-1] != b"9" else b"8"
    txt.write_bytes(bytes(data))
    os.utime(txt, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert DigestMemo(cache).lookup(txt) is None
    (cache / "digests.json").write_text("{not json")
    assert DigestMemo(cache).lookup(txt) is None  # a damaged memo is just empty


def test_second_ingest_of_an_old_file_does_not_hash_it(
    tmp_path: Path, txt: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import trafficval.dataset as ds

    _age(txt, 60)
    cache = tmp_path / "cache"
    first_out = tmp_path / "first.parquet"
    first, meta1, s1 = build_steps([txt], CONFIG, cache_dir=cache, use_cache=True, out=first_out)
    assert s1.cache.startswith("miss")
    # the step-cache entry is a copy of the output file
    (entry,) = cache.glob("steps-*.parquet")
    assert entry.read_bytes() == first_out.read_bytes()
    # the cold run parsed while hashing: the frame entry carries the file's digest
    digest = meta1["inputs"][0]["blake2b"]
    assert list(cache.glob(f"frames-{digest[:32]}-*.parquet"))

    def no_hash(path: object) -> str:
        raise AssertionError(f"hashed {path} again")

    monkeypatch.setattr(ds, "file_blake2b", no_hash)
    out = tmp_path / "steps.parquet"
    second, meta2, s2 = build_steps([txt], CONFIG, cache_dir=cache, use_cache=True, out=out)
    assert s2.cache.startswith("hit") and meta2["inputs"] == meta1["inputs"]
    pd.testing.assert_frame_equal(first, second)
    pd.testing.assert_frame_equal(read_steps(out)[0], first)


def test_an_unwritable_cache_warns_and_the_ingest_still_works(
    tmp_path: Path, txt: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import trafficval.dataset as ds

    def disk_full(*args: object, **kwargs: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ds, "write_parquet", disk_full)
    with pytest.warns(UserWarning, match="No space left"):
        steps, _, summary = build_steps([txt], CONFIG, cache_dir=tmp_path / "c", use_cache=True)
    assert len(steps) == summary.decision_steps > 0


def test_input_digest_is_b2sum_256(tmp_path: Path) -> None:
    """Reference: GNU coreutils ``b2sum -l 256`` of the 4 bytes ``abc\\n``."""
    from trafficval.artifacts import file_blake2b

    (tmp_path / "x.txt").write_bytes(b"abc\n")
    assert file_blake2b(tmp_path / "x.txt") == (
        "6e25640baa7f9d4186663d80e7d62a82d4851651322ab4e68147533260c13d03"
    )
