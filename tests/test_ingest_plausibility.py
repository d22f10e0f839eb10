"""Implausible values in NGSIM files: a clear error or a counted exclusion, never silence.

Every case corrupts the real slices in ``tests/data/ngsim`` (one cell, one line, or a
whole unit conversion) and checks what ``read_source`` makes of it; the module
docstring of ``trafficval.ingest`` has the table of checks, outcomes and thresholds.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.ngsim import Track, raw_table, write_whitespace

from trafficval.config import FEET_TO_M
from trafficval.ingest import WHITESPACE_COLUMNS, IngestError, ReadStats, read_source

SCENES = "us101_commonroad_scenes.txt.gz"
CARFOLLOWING = "us101_i80_carfollowing_slice.csv.gz"
PEACHTREE = "dot_export_peachtree_first1000.csv"
NAME = "trajectories-0750am-0805am"
ROW = 1234  # the row corrupted in the scenes (line 1235 of the file)
# what a conversion of a whole file to metres touches
LENGTH_SPEED_POSITION = (
    "Local_X", "Local_Y", "Global_X", "Global_Y", "v_Length", "v_Width", "v_Vel", "v_Acc",
    "Space_Headway",
)  # fmt: skip


@pytest.fixture(scope="module")
def scenes_raw(ngsim_dir: Path) -> pd.DataFrame:
    """The real scenes as pandas reads them (18 named columns, file order)."""
    return pd.read_csv(ngsim_dir / SCENES, sep=r"\s+", header=None, names=WHITESPACE_COLUMNS)


@pytest.fixture(scope="module")
def cf_raw(ngsim_dir: Path) -> pd.DataFrame:
    """The real car-following CSV (US-101 and I-80 rows, a header, feet)."""
    return pd.read_csv(ngsim_dir / CARFOLLOWING)


def write_scenes(df: pd.DataFrame, path: Path) -> Path:
    df.to_csv(path, sep=" ", header=False, index=False)
    return path


def write_csv(df: pd.DataFrame, path: Path) -> Path:
    df.to_csv(path, index=False)
    return path


def with_cell(df: pd.DataFrame, row: int, col: str, value: object) -> pd.DataFrame:
    out = df.copy()
    if isinstance(value, str):
        out[col] = out[col].astype(object)
    out.loc[out.index[row], col] = value
    return out


def error_of(path: Path, location: str = "us-101") -> str:
    with pytest.raises(IngestError) as err:
        read_source(path, location=location)
    text = str(err.value)
    assert text.startswith(f"{path}: ") and "\n" not in text, text
    return text


def where(df: pd.DataFrame, row: int, header: bool = False) -> str:
    """How an error names a row: its file line, vehicle and frame."""
    r = df.iloc[row]
    line = row + (2 if header else 1)
    return f"line {line} (vehicle {int(r.Vehicle_ID)}, frame {int(r.Frame_ID)})"


# -- the real files themselves -------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "location", "rows"),
    [(SCENES, "us-101", 46_233), (CARFOLLOWING, "us-101", 1_070), (CARFOLLOWING, "i-80", 3_296),
     (PEACHTREE, "peachtree", 1_000)],
)  # fmt: skip
def test_real_files_pass_every_check_with_nothing_excluded(
    ngsim_dir: Path, name: str, location: str, rows: int
) -> None:
    frames, stats = read_source(ngsim_dir / name, location=location)
    assert len(frames) == rows
    assert stats.excluded == {"rows_position_jump": 0}
    assert stats.position_jumps == 0


def test_real_slices_have_no_negative_speeds(
    scenes_raw: pd.DataFrame, cf_raw: pd.DataFrame
) -> None:
    """The basis of the speed bound's small negative tolerance: real NGSIM has none."""
    assert scenes_raw.v_Vel.min() == 0.0 and cf_raw.v_Vel.min() > 0.0


def test_a_rewritten_copy_of_the_scenes_reads_the_same(
    tmp_path: Path, ngsim_dir: Path, scenes_raw: pd.DataFrame
) -> None:
    """The corrupted copies below differ from the real file only where they are corrupted."""
    ref, _ = read_source(ngsim_dir / SCENES)
    got, _ = read_source(write_scenes(scenes_raw, tmp_path / f"{NAME}.txt"))
    pd.testing.assert_frame_equal(got.drop(columns="period"), ref.drop(columns="period"))


# -- non-finite values ------------------------------------------------------------------------


@pytest.mark.parametrize("value", ["inf", "-inf"])
@pytest.mark.parametrize(
    "col", ["v_Vel", "Local_Y", "v_Acc", "v_Length", "Local_X", "Space_Headway", "Global_Time"]
)
def test_infinite_value_names_file_line_vehicle_and_column(
    tmp_path: Path, scenes_raw: pd.DataFrame, col: str, value: str
) -> None:
    path = write_scenes(with_cell(scenes_raw, ROW, col, value), tmp_path / f"{NAME}.txt")
    text = error_of(path)
    assert f"{col} is {value} (not a finite number) at {where(scenes_raw, ROW)}" in text


def test_infinite_value_in_the_csv_export(tmp_path: Path, cf_raw: pd.DataFrame) -> None:
    row = int(np.flatnonzero(cf_raw.Location == "us-101")[10])
    path = write_csv(with_cell(cf_raw, row, "v_Vel", "inf"), tmp_path / "cf.csv")
    assert f"v_Vel is inf (not a finite number) at {where(cf_raw, row, header=True)}" in (
        error_of(path)
    )


# -- values out of any plausible range ------------------------------------------------------


@pytest.mark.parametrize(
    ("col", "value", "message"),
    [
        ("Local_Y", 1e12, "Local_Y 1000000000000 ft at {w} is outside -1e+06..1e+06 ft"),
        ("Local_Y", -2e6, "Local_Y -2000000 ft at {w} is outside"),
        ("Local_X", 5e5, "Local_X 500000 ft at {w} is outside"),
        ("v_Vel", 250.0, "v_Vel 250 ft/s at {w} is outside -3.28084..196.85 ft/s (-1..60 m/s)"),
        ("v_Vel", -10.0, "v_Vel -10 ft/s at {w} is outside"),
        ("v_Acc", 60.0, "v_Acc 60 ft/s^2 at {w} is outside -50..50 ft/s^2"),
        ("v_Acc", -51.0, "v_Acc -51 ft/s^2 at {w} is outside"),
        ("v_Length", -3.0, "v_Length -3 ft at {w} is outside 0..300 ft"),
        ("v_Length", 500.0, "v_Length 500 ft at {w} is outside"),
    ],
)
def test_implausible_values_are_errors(
    tmp_path: Path, scenes_raw: pd.DataFrame, col: str, value: float, message: str
) -> None:
    path = write_scenes(with_cell(scenes_raw, ROW, col, value), tmp_path / f"{NAME}.txt")
    assert message.format(w=where(scenes_raw, ROW)) in error_of(path)


def test_the_count_of_offending_rows_is_given(tmp_path: Path, scenes_raw: pd.DataFrame) -> None:
    df = scenes_raw.copy()
    df.loc[df.index[[ROW, ROW + 7, ROW + 9]], "v_Vel"] = 300.0
    text = error_of(write_scenes(df, tmp_path / f"{NAME}.txt"))
    assert f"at {where(scenes_raw, ROW)}" in text and "3 rows in all" in text


def test_slightly_negative_speed_and_acceleration_past_the_clip_are_kept(
    tmp_path: Path, scenes_raw: pd.DataFrame
) -> None:
    df = with_cell(scenes_raw, ROW, "v_Vel", -1.0)  # smoothing noise: within -1 m/s
    df = with_cell(df, ROW + 1, "v_Acc", 20.0)  # past NGSIM's 11.2 clip, below 1.5 g
    frames, stats = read_source(write_scenes(df, tmp_path / f"{NAME}.txt"))
    assert len(frames) == len(df) and stats.excluded["rows_position_jump"] == 0
    v = frames.set_index(["vehicle_id", "frame"]).v_mps
    r = df.iloc[ROW]
    assert v.loc[(r.Vehicle_ID, r.Frame_ID)] == pytest.approx(-1.0 * FEET_TO_M)


# -- ids and frames ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("col", "value", "message"),
    [
        ("Vehicle_ID", "9223372036854775808", "Vehicle_ID 9223372036854775808 at line {line} "
         "(frame {frame}) is too large (at most 9007199254740992; int64 would overflow)"),
        ("Vehicle_ID", "1e20", "Vehicle_ID 100000000000000000000 at line {line} (frame {frame}) "
         "is too large"),
        ("Vehicle_ID", "-5", "Vehicle_ID -5 at line {line} (frame {frame}) is negative"),
        ("Vehicle_ID", "1500.5", "Vehicle_ID 1500.5 at line {line} (frame {frame}) is not a "
         "whole number"),
        ("Frame_ID", "9223372036854775808", "Frame_ID 9223372036854775808 at line {line} "
         "(vehicle {vehicle}) is too large"),
        ("Frame_ID", "1e20", "Frame_ID 100000000000000000000 at line {line} (vehicle {vehicle}) "
         "is too large"),
        ("Frame_ID", "12.5", "Frame_ID 12.5 at line {line} (vehicle {vehicle}) is not a whole "
         "number"),
        ("Preceding", "1e20", "Preceding 100000000000000000000 at line {line} (vehicle "
         "{vehicle}, frame {frame}) is too large"),
        ("v_Class", "300", "v_Class 300 at line {line} (vehicle {vehicle}, frame {frame}) is too "
         "large (at most 127)"),
    ],
)  # fmt: skip
def test_ids_that_would_overflow_or_are_not_whole_are_errors(
    tmp_path: Path, scenes_raw: pd.DataFrame, col: str, value: str, message: str
) -> None:
    path = write_scenes(with_cell(scenes_raw, ROW, col, value), tmp_path / f"{NAME}.txt")
    r = scenes_raw.iloc[ROW]
    expected = message.format(line=ROW + 1, vehicle=int(r.Vehicle_ID), frame=int(r.Frame_ID))
    assert expected in error_of(path)


def test_overflowing_id_in_the_csv_export(tmp_path: Path, cf_raw: pd.DataFrame) -> None:
    row = int(np.flatnonzero(cf_raw.Location == "us-101")[3])
    big = with_cell(cf_raw, row, "Vehicle_ID", "9223372036854775808")
    path = write_csv(big, tmp_path / "c.csv")
    assert f"Vehicle_ID 9223372036854775808 at line {row + 2} " in error_of(path)
    path = write_csv(with_cell(cf_raw, row, "Frame_ID", "2800.5"), tmp_path / "f.csv")
    assert f"Frame_ID 2800.5 at line {row + 2} " in error_of(path)


def test_rows_of_other_locations_keep_their_own_line_numbers(
    tmp_path: Path, cf_raw: pd.DataFrame
) -> None:
    """The I-80 rows come first in the file: the US-101 row is named by its file line."""
    rows = np.flatnonzero(cf_raw.Location == "us-101")
    assert rows[0] > 0  # filtered rows precede it
    row = int(rows[25])
    path = write_csv(with_cell(cf_raw, row, "v_Acc", 99.0), tmp_path / "cf.csv")
    assert f"v_Acc 99 ft/s^2 at {where(cf_raw, row, header=True)}" in error_of(path)


# -- truncated and malformed lines ---------------------------------------------------------


def _cut_last_line(data: bytes) -> tuple[bytes, int]:
    """``data`` cut in the middle of its last line, and how many fields that line keeps."""
    body = data.rstrip(b"\n")
    start = body.rfind(b"\n") + 1
    cut = body[: start + (len(body) - start) // 2]
    return cut, len(cut[start:].replace(b",", b" ").split())


@pytest.mark.parametrize("compressed", [False, True])
def test_whitespace_file_cut_mid_line_names_the_line(
    tmp_path: Path, ngsim_dir: Path, compressed: bool
) -> None:
    data, k = _cut_last_line(gzip.decompress((ngsim_dir / SCENES).read_bytes()))
    path = tmp_path / (f"{NAME}.txt.gz" if compressed else f"{NAME}.txt")
    path.write_bytes(gzip.compress(data) if compressed else data)
    assert 0 < k < 18
    assert f"truncated file? line 46233 has {k} columns, expected 18" in error_of(path)


def test_whitespace_file_cut_between_fields(tmp_path: Path, ngsim_dir: Path) -> None:
    """Cut after the 16th field: nothing required is missing, but the line is short."""
    lines = gzip.decompress((ngsim_dir / SCENES).read_bytes()).splitlines()
    lines[-1] = b" ".join(lines[-1].split()[:16])
    path = tmp_path / f"{NAME}.txt"
    path.write_bytes(b"\n".join(lines) + b"\n")
    assert "truncated file? line 46233 has 16 columns, expected 18" in error_of(path)


def test_short_line_in_the_middle_is_a_malformed_row(tmp_path: Path, ngsim_dir: Path) -> None:
    lines = gzip.decompress((ngsim_dir / SCENES).read_bytes()).splitlines()
    lines[ROW] = b" ".join(lines[ROW].split()[:17])
    path = tmp_path / f"{NAME}.txt"
    path.write_bytes(b"\n".join(lines) + b"\n")
    assert f"malformed row: line {ROW + 1} has 17 columns, expected 18" in error_of(path)


def test_literal_nan_in_the_last_column_is_not_a_short_line(
    tmp_path: Path, scenes_raw: pd.DataFrame
) -> None:
    df = with_cell(scenes_raw, ROW, "Time_Headway", "nan")  # an unused column
    frames, _ = read_source(write_scenes(df, tmp_path / f"{NAME}.txt"))
    assert len(frames) == len(df)


def test_csv_export_cut_mid_line_names_the_line(tmp_path: Path, ngsim_dir: Path) -> None:
    data, _ = _cut_last_line(gzip.decompress((ngsim_dir / CARFOLLOWING).read_bytes()))
    k = len(data.rsplit(b"\n", 1)[1].split(b","))
    path = tmp_path / "cf.csv"
    path.write_bytes(data)
    # 4,366 data rows below the header; the cut row is an I-80 row, still an error
    assert f"truncated file? line 4367 has {k} columns, expected 15" in error_of(path)


def test_csv_export_with_a_short_row_in_the_middle(tmp_path: Path, ngsim_dir: Path) -> None:
    lines = gzip.decompress((ngsim_dir / CARFOLLOWING).read_bytes()).split(b"\n")
    lines[10] = b",".join(lines[10].split(b",")[:5])
    path = tmp_path / "cf.csv"
    path.write_bytes(b"\n".join(lines))
    assert "malformed row: line 11 has 5 columns, expected 15" in error_of(path)


# -- wrong units --------------------------------------------------------------------------


def in_metres(df: pd.DataFrame, cols: tuple[str, ...] | list[str]) -> pd.DataFrame:
    out = df.copy()
    for c in cols:
        if c in out:
            out[c] = out[c] * FEET_TO_M
    return out


UNIT_CASES = {
    # every length, speed and position column: the median v_Length says so
    "everything": ([], "median v_Length is 4.8768 (cars are about 15 ft)"),
    # ... v_Length left in feet: the lanes are 3.3 apart
    "all-but-v_Length": (["v_Length"], "Local_X of adjacent lanes is 3.28 apart"),
    # ... and Local_X too: v_Acc peaks at NGSIM's clip in m/s^2
    "all-but-v_Length-and-Local_X": (["v_Length", "Local_X"], "v_Acc peaks at +-3.414"),
    # ... and v_Acc too: vehicles overlap
    "Local_Y-and-v_Vel": (
        ["v_Length", "Local_X", "v_Acc"],
        "of same-lane neighbours are closer than a vehicle length",
    ),
    # speeds only: positions advance 3.28 times what v_Vel says
    "v_Vel-only": (
        [c for c in LENGTH_SPEED_POSITION if c != "v_Vel"],
        "vehicles advance 3.28 times v_Vel x 0.1 s per frame",
    ),
}


@pytest.mark.parametrize("case", sorted(UNIT_CASES))
def test_metres_instead_of_feet_is_caught(
    tmp_path: Path, scenes_raw: pd.DataFrame, case: str
) -> None:
    left_in_feet, message = UNIT_CASES[case]
    cols = [c for c in LENGTH_SPEED_POSITION if c not in left_in_feet]
    text = error_of(write_scenes(in_metres(scenes_raw, cols), tmp_path / f"{NAME}.txt"))
    assert "wrong units? expected feet" in text
    assert message in text


def test_metres_in_the_csv_export_with_v_length_in_feet(
    tmp_path: Path, cf_raw: pd.DataFrame
) -> None:
    """One lane only (no lane width to measure): v_Acc's clip still gives the units away."""
    cols = [c for c in LENGTH_SPEED_POSITION if c != "v_Length"]
    text = error_of(write_csv(in_metres(cf_raw, cols), tmp_path / "cf.csv"))
    assert "v_Acc peaks at +-3.414" in text and "wrong units? expected feet" in text


def test_acceleration_in_metres_without_ngsim_clip(tmp_path: Path) -> None:
    """Synthetic (simulator-like) traffic: no clip, but speeds change 3.28 x v_Acc x 0.1 s."""
    tracks = [Track(i, range(0, 200), 1 + i % 5, 30.0 * i, 15.0, 0.5) for i in range(1, 6)]
    raw = raw_table(tracks)
    ok, _ = read_source(write_whitespace(raw, tmp_path / "ok.txt"))
    assert len(ok) == len(raw)
    text = error_of(write_whitespace(in_metres(raw, ["v_Acc"]), tmp_path / "bad.txt"))
    assert "vehicles change speed by 3.28 times v_Acc x 0.1 s" in text
    assert "wrong units? expected feet" in text


# -- position jumps: excluded when the track comes back, counted either way ------------------


def _track_rows(df: pd.DataFrame, n_min: int = 100) -> tuple[int, np.ndarray]:
    """A vehicle with at least ``n_min`` rows and its rows' positions in ``df``."""
    sizes = df.groupby("Vehicle_ID").size()
    vid = int(sizes[sizes >= n_min].index[0])
    rows = np.flatnonzero(df.Vehicle_ID.to_numpy() == vid)
    return vid, rows[np.argsort(df.Frame_ID.to_numpy()[rows])]


@pytest.mark.parametrize("n_rows", [1, 3, 5])
def test_a_short_excursion_is_excluded_and_counted(
    tmp_path: Path, scenes_raw: pd.DataFrame, n_rows: int
) -> None:
    vid, rows = _track_rows(scenes_raw)
    bad = rows[40 : 40 + n_rows]
    df = scenes_raw.copy()
    df.loc[df.index[bad], "Local_Y"] += 500.0  # 150 m away for n_rows frames, then back
    frames, stats = read_source(write_scenes(df, tmp_path / f"{NAME}.txt"))
    assert stats.excluded == {"rows_position_jump": n_rows}
    assert stats.position_jumps == 0
    assert len(frames) == len(df) - n_rows
    assert stats.frame_gaps == 1  # the hole they leave
    left = frames[frames.vehicle_id == vid].frame
    assert not set(df.Frame_ID.iloc[bad]) & set(left)
    assert len(left) == len(rows) - n_rows


def test_a_longer_excursion_is_kept_and_counted(tmp_path: Path, scenes_raw: pd.DataFrame) -> None:
    _, rows = _track_rows(scenes_raw)
    df = scenes_raw.copy()
    df.loc[df.index[rows[40:46]], "Local_Y"] += 500.0  # 6 rows: more than a glitch
    frames, stats = read_source(write_scenes(df, tmp_path / f"{NAME}.txt"))
    assert len(frames) == len(df)
    assert stats.excluded == {"rows_position_jump": 0} and stats.position_jumps == 2


def test_a_track_that_continues_elsewhere_is_kept_and_counted(
    tmp_path: Path, scenes_raw: pd.DataFrame
) -> None:
    """Like the simulator's ring seam or a re-placed collider: one jump, every row plausible."""
    _, rows = _track_rows(scenes_raw)
    df = scenes_raw.copy()
    df.loc[df.index[rows[50:]], "Local_Y"] -= 2000.0
    frames, stats = read_source(write_scenes(df, tmp_path / f"{NAME}.txt"))
    assert len(frames) == len(df)
    assert stats.excluded == {"rows_position_jump": 0} and stats.position_jumps == 1


def test_excursion_at_a_frame_gap_scales_the_limit(tmp_path: Path) -> None:
    """40 m in 10 frames (a gap) is no jump; 40 m in one frame is."""
    raw = raw_table([Track(1, range(0, 60), 2, 100.0, 20.0)])
    gap = raw[(raw.Frame_ID < 20) | (raw.Frame_ID >= 30)]  # 20 m/s x 1 s = 20 m over the gap
    gap = gap.assign(Local_Y=gap.Local_Y + np.where(gap.Frame_ID >= 30, 20.0 / FEET_TO_M, 0.0))
    _, stats = read_source(write_whitespace(gap, tmp_path / "gap.txt"))
    assert stats.position_jumps == 0 and stats.excluded["rows_position_jump"] == 0
    jump = raw.assign(Local_Y=raw.Local_Y + np.where(raw.Frame_ID >= 30, 40.0 / FEET_TO_M, 0.0))
    _, stats = read_source(write_whitespace(jump, tmp_path / "jump.txt"))
    assert stats.position_jumps == 1


def test_exclusions_are_merged_by_read_stats_add() -> None:
    total = ReadStats()
    total.add(ReadStats(rows_read=10, excluded={"rows_position_jump": 2}, position_jumps=1))
    total.add(ReadStats(rows_read=5, excluded={"rows_position_jump": 3}, position_jumps=4))
    assert total.rows_read == 15
    assert total.excluded == {"rows_position_jump": 5} and total.position_jumps == 5


def test_cli_reports_an_implausible_value_in_one_line(
    tmp_path: Path, scenes_raw: pd.DataFrame, capsys: pytest.CaptureFixture[str]
) -> None:
    from trafficval.cli import main

    path = write_scenes(with_cell(scenes_raw, ROW, "v_Vel", "inf"), tmp_path / f"{NAME}.txt")
    out = tmp_path / "steps.parquet"
    assert main(["ingest", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(path) in err and "v_Vel is inf" in err
    assert f"line {ROW + 1}" in err and not out.exists()


def test_two_way_arterials_skip_the_lane_width_check(tmp_path: Path) -> None:
    """Peachtree and Lankershim carry both directions under the same lane ids."""
    tracks = [Track(i, range(0, 100), 1 + i % 2, 20.0 * i, 10.0) for i in range(1, 9)]
    raw = raw_table(tracks)
    northbound = (raw.Vehicle_ID <= 4).to_numpy()
    x_ft = np.where(raw.Lane_ID == 1, 6.0, 18.0) * np.where(northbound, 1.0, -1.0)
    path = write_whitespace(raw.assign(Local_X=x_ft), tmp_path / "two-way.txt")
    assert "Local_X of adjacent lanes is 0 apart" in error_of(path, location="us-101")
    frames, _ = read_source(path, location="peachtree")
    assert len(frames) == len(raw)
