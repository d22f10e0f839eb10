"""Readers for the NGSIM trajectory releases, returning the SI *frame table*.

Two layouts are read (DESIGN.md, data flow):

* the FHWA whitespace release (``trajectories-0750am-0805am.txt`` and siblings):
  18 columns, no header, feet, one study period per file;
* the data.transportation.gov CSV export: a header (25 columns, or any subset of
  the known NGSIM names that holds the required ones), a byte-order mark,
  thousands separators inside quotes (``"1,156"``), column-name case that varies
  (``v_length``/``v_Length``), all locations mixed and rows in any order.

Either may sit inside ``.zip``, ``.gz`` or ``.bz2``. The frame table has one row
per vehicle per frame: ``location, period, vehicle_id, frame, t_s, lane, y_m,
x_m, v_mps, a_mps2, length_m, class, preceding, space_headway_m``, sorted by
location, period, vehicle and frame. ``t_s = frame * FRAME_S`` is the NGSIM frame
clock. A study period is named by the file (``0750am-0805am``) for the FHWA
layout; in the CSV export, where periods are mixed, by the period's clock
origin ``Global_Time - 100 ms * Frame_ID`` (constant within a period), matched
to the known NGSIM study windows.

Plausibility. Every row of the selected location is checked (rows of other
locations are dropped unchecked), value checks on the file's own columns (feet),
kinematic ones on the sorted table; each check is a whole-array numpy pass (min/max
first), and the offending row is located only when one fails. An *error* is an
:class:`IngestError` naming the file, the line (counted as data rows below the
header, blank lines skipped), the vehicle and frame where they are known, and the
column; an *exclusion* drops rows, keeps the rest of the file and is counted in
``ReadStats.excluded``. Columns the frame table does not use (Total_Frames,
Global_X/Y, v_Width, Following, Time_Headway) are only counted as fields.

=============================  ==========  ===============================================
check                          outcome     threshold and why
=============================  ==========  ===============================================
line with too few/many fields  error       "truncated file? line N has K columns, expected
                                           18": a cut download; dropping the partial line
                                           would hide that the file is incomplete
NaN in a required column       error       a value the steps need is missing
``inf``/``-inf`` in any column error       no finite speed or position; a corrupt cell
Vehicle_ID, Frame_ID,          error       whole numbers in 0..2^53 (float64 holds them
Preceding                                  exactly; ``1e20`` or ``9223372036854775808``
                                           would silently wrap in int64); ``12.5`` is not
                                           a frame
v_Class                        error       whole number in 0..127 (the int8 column)
Lane_ID                        error       whole number in the location's known lane set
wrong units (metres)           error       "wrong units? expected feet", if any of:
                                           median v_Length outside 6..120 ft (cars ~15 ft);
                                           the median Local_X of adjacent lanes less than
                                           6.5 ft apart (lanes are ~12 ft = 3.7 m); v_Acc
                                           peaking at NGSIM's +-11.2 (or +-12.27) ft/s^2
                                           clip expressed in m/s^2 (+-3.41, +-3.74) in >= 1%
                                           of rows; more than 5% of same-lane neighbours
                                           closer (Local_Y) than a vehicle length
                                           (v_Length; real data ~0.1%, metres with lengths
                                           in feet ~20%); between consecutive frames,
                                           moving vehicles advancing, or accelerating ones
                                           changing speed, less than 0.5 or more than 2
                                           times v_Vel x 0.1 s or v_Acc x 0.1 s (medians;
                                           columns in different units: 0.305 or 3.28).
                                           Together they catch a file whose every length,
                                           speed and position is in metres, also with
                                           v_Length (and Local_X) left in feet. The lane
                                           width and spacing checks skip the arterials
                                           (Lankershim, Peachtree: two directions share
                                           lane ids; intersections, turn bays)
Local_Y, Space_Headway         error       abs <= 1e6 ft: study sections are ~2,100 ft
                                           (US-101), ~1,650 ft (I-80); the simulator lays
                                           its rings end to end (~2,600 ft each), so the
                                           bound is generous; 1e12 ft is a corrupt cell
Local_X                        error       abs <= 1e5 ft (a lateral offset)
v_Vel                          error       -1..60 m/s (-3.28..196.85 ft/s): nothing on
                                           these roads goes faster; a small negative
                                           tolerance for smoothing noise (the real slices
                                           have none), such speeds are kept as they are
v_Acc                          error       abs <= 50 ft/s^2 (1.55 g): NGSIM clips at 11.2
                                           (12.27 on the arterials); a car cannot do 1.5 g
v_Length                       error       0..300 ft
Global_Time                    error       0..2^53 ms (it becomes an int64 clock)
position jump                  exclusion   consecutive rows of one vehicle more than
                                           6 m x frame gap + 3 m apart (60 m/s plus
                                           slack). An *excursion* -- at most
                                           5 rows (within 1 s) away from a track that
                                           then resumes where its own speed says it
                                           should (within 3 m + 0.6 m/frame) -- is a
                                           tracking glitch or a corrupt cell: those rows
                                           are excluded and counted in
                                           ``excluded["rows_position_jump"]`` (the gap
                                           they leave is a frame gap). Any other jump (a
                                           track that continues elsewhere: the
                                           simulator's ring seam, a re-placed collider, a
                                           jump at a track's end) is kept: its rows are
                                           each plausible; it is counted in
                                           ``ReadStats.position_jumps``
=============================  ==========  ===============================================

Deliberately not checked: the absolute level of speeds (a stop-and-go period in feet
and free flow in metres overlap) and the span of positions per frame (the real
slices cover only 100-300 m of road per scene).
"""

from __future__ import annotations

import bz2
import csv
import gzip
import io
import re
import zipfile
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

from trafficval.config import FEET_TO_M, FRAME_S

FRAME_MS = 100  # NGSIM Global_Time advances 100 ms per frame
V_ACC_CLIP_FTPS2 = 11.2  # NGSIM's smoothing clips v_Acc at +-11.2 ft/s^2

# Plausibility bounds (module docstring: the table of checks and why)
MAX_ID = 2.0**53  # ids and frames: whole numbers a float64 holds exactly
MAX_LOCAL_Y_FT = 1e6
MAX_LOCAL_X_FT = 1e5
V_VEL_RANGE_MPS = (-1.0, 60.0)
MAX_ABS_V_ACC_FTPS2 = 50.0
V_LENGTH_RANGE_FT = (0.0, 300.0)
MEDIAN_V_LENGTH_FT = (6.0, 120.0)
MIN_LANE_WIDTH_FT = 6.5  # lanes are ~12 ft; in metres they would be ~3.7
NGSIM_ACC_CLIPS_FTPS2 = (11.2, 12.27)  # freeways, arterials
ADVANCE_RATIO = (0.5, 2.0)  # displacement per frame / (v_Vel x 0.1 s), feet and feet: 1
MAX_OVERLAP_SHARE = 0.05  # same-lane neighbours closer than a vehicle length
SAME_LANE_X_FT = 4.0  # same-lane neighbours are laterally this close (when Local_X is given)
# Arterials carry both directions under the same lane ids, with intersections and turn
# bays: the geometric units checks (lane width, spacing) run on one-way roads only.
TWO_WAY_LOCATIONS = frozenset({"lankershim", "peachtree"})
JUMP_M_PER_FRAME = 6.0  # 60 m/s x 0.1 s
JUMP_SLACK_M = 3.0
MAX_EXCURSION_ROWS = 5
MAX_EXCURSION_FRAMES = 10
RETURN_SLACK_M = 3.0
RETURN_M_PER_FRAME = 0.6

WHITESPACE_COLUMNS: tuple[str, ...] = (
    "Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y",
    "Global_X", "Global_Y", "v_Length", "v_Width", "v_Class", "v_Vel", "v_Acc",
    "Lane_ID", "Preceding", "Following", "Space_Headway", "Time_Headway",
)  # fmt: skip
CSV_COLUMNS: tuple[str, ...] = (
    "Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y",
    "Global_X", "Global_Y", "v_Length", "v_Width", "v_Class", "v_Vel", "v_Acc",
    "Lane_ID", "O_Zone", "D_Zone", "Int_ID", "Section_ID", "Direction", "Movement",
    "Preceding", "Following", "Space_Headway", "Time_Headway", "Location",
)  # fmt: skip
REQUIRED_COLUMNS: tuple[str, ...] = (
    "Vehicle_ID", "Frame_ID", "Local_Y", "v_Length", "v_Class", "v_Vel", "v_Acc", "Lane_ID",
)  # fmt: skip
_OPTIONAL_USED = ("Global_Time", "Local_X", "Preceding", "Space_Headway")
_CANONICAL = {c.lower(): c for c in CSV_COLUMNS}

# Lane ids each NGSIM location uses (Colyar & Halkias 2007 and the site reports):
# US-101 1-5 mainline, 6 auxiliary, 7 on-ramp, 8 off-ramp; I-80 1-6 mainline (1 HOV),
# 7 on-ramp; the arterials number through lanes from 1 and turn bays from 11 (0: in
# an intersection). Unknown locations (e.g. a simulator export) accept any id >= 1.
KNOWN_LANES: dict[str, frozenset[int]] = {
    "us-101": frozenset(range(1, 9)),
    "i-80": frozenset(range(1, 8)),
    "lankershim": frozenset(range(0, 7)) | frozenset(range(11, 32)),
    "peachtree": frozenset(range(0, 7)) | frozenset(range(11, 32)),
}
# Study windows (local clock, start-end): what the official files are named by.
STUDY_WINDOWS: dict[str, tuple[str, ...]] = {
    "us-101": ("0750am-0805am", "0805am-0820am", "0820am-0835am"),
    "i-80": ("0400pm-0415pm", "0500pm-0515pm", "0515pm-0530pm"),
    "lankershim": ("0830am-0845am", "0845am-0900am"),
    "peachtree": ("1245pm-0100pm", "0400pm-0415pm"),
}
_TIMEZONE = {"peachtree": "America/New_York"}  # the rest are in California
_WINDOW_MATCH_S = 10 * 60  # a period's clock origin lies within minutes of its window start
_PERIOD_IN_NAME = re.compile(r"(\d{4}[ap]m)-(\d{4}[ap]m)", re.IGNORECASE)


class IngestError(ValueError):
    """Input that cannot be ingested; ``str()`` is one line naming the file and the problem."""

    def __init__(self, source: str, problem: str) -> None:
        super().__init__(f"{source}: {problem}")
        self.source = source
        self.problem = problem


@dataclass
class ReadStats:
    """What a read found: counts for the ingest summary (odd but usable data included)."""

    rows_read: int = 0
    rows_other_locations: int = 0
    v_acc_clipped: int = 0
    frame_gaps: int = 0
    sources: list[dict[str, str]] = field(default_factory=list)
    excluded: dict[str, int] = field(default_factory=dict)
    """Rows left out of the frame table, by reason (``"rows_position_jump"``)."""
    position_jumps: int = 0
    """Implausible position jumps kept (a track that continues elsewhere)."""

    def add(self, other: ReadStats) -> None:
        self.rows_read += other.rows_read
        self.rows_other_locations += other.rows_other_locations
        self.v_acc_clipped += other.v_acc_clipped
        self.frame_gaps += other.frame_gaps
        self.sources.extend(other.sources)
        for k, v in other.excluded.items():
            self.excluded[k] = self.excluded.get(k, 0) + v
        self.position_jumps += other.position_jumps


@dataclass(frozen=True)
class _Member:
    label: str  # for messages: "file" or "archive.zip:member"
    name: str  # the name that carries the period ("trajectories-0750am-0805am.txt")
    opener: object  # callable returning a binary stream
    path: Path | None = None  # the file itself when it is plain (pandas reads paths fastest)


def _members(path: Path) -> list[_Member]:
    name = path.name.lower()
    if name.endswith(".zip"):
        try:
            zf = zipfile.ZipFile(path)
        except zipfile.BadZipFile:
            raise IngestError(
                str(path), "not a readable zip archive (truncated or corrupt)"
            ) from None
        infos = [
            i for i in zf.infolist() if not i.is_dir() and not i.filename.startswith("__MACOSX")
        ]
        data = [i for i in infos if i.filename.lower().endswith((".txt", ".csv"))] or infos
        if not data:
            raise IngestError(str(path), "zip archive holds no .txt or .csv file")
        return [
            _Member(f"{path}:{i.filename}", Path(i.filename).name, lambda i=i: zf.open(i))
            for i in data
        ]
    if name.endswith(".gz"):
        return [_Member(str(path), path.name[:-3], lambda: gzip.open(path, "rb"))]
    if name.endswith(".bz2"):
        return [_Member(str(path), path.name[:-4], lambda: bz2.open(path, "rb"))]
    return [_Member(str(path), path.name, lambda: open(path, "rb"), path)]


_CORRUPT = (EOFError, zlib.error, zipfile.BadZipFile, OSError)


def _peek(member: _Member) -> bytes:
    try:
        with member.opener() as fh:  # type: ignore[operator]
            return bytes(fh.read(4096))
    except _CORRUPT as exc:
        raise IngestError(member.label, f"cannot read: truncated or corrupt ({exc})") from None


def _parse_numeric(
    df: pd.DataFrame, label: str, columns: list[str], first_line: Callable[[], int]
) -> None:
    """Make ``columns`` float64 in place; a non-numeric cell is an error naming line and value.

    ``first_line`` gives the file line of the first row, only when an error needs it.
    """
    for col in columns:
        if col not in df.columns or pd.api.types.is_numeric_dtype(df[col].dtype):
            continue
        text = df[col].astype("string").str.replace(",", "", regex=False).str.strip()
        num = pd.to_numeric(text, errors="coerce")
        bad = num.isna() & text.notna() & (text != "")
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            raise IngestError(
                label,
                f"non-numeric value {df[col].iloc[i]!r} in column {col} (line {i + first_line()})",
            )
        df[col] = num.astype("float64")


PARSE_THREADS = 2  # files parsed at once: pandas' C parser releases the GIL


def _read_all(member: _Member) -> bytes:
    try:
        with member.opener() as fh:  # type: ignore[operator]
            return bytes(fh.read())
    except _CORRUPT as exc:
        raise IngestError(member.label, f"truncated or corrupt archive ({exc})") from None


def _parse(
    member: _Member,
    source: object,
    numeric: list[str],
    first_line: int,
    extra: Sequence[str] = (),
    **kwargs: object,
) -> dict[str, np.ndarray]:
    """``pd.read_csv`` of ``source`` (a path or a binary stream) as column arrays.

    Columns in ``numeric`` become float64; a non-numeric cell is an error naming its
    line; the ``extra`` columns are returned as parsed. All columns are parsed and the
    needed ones kept: with whitespace separators pandas' ``usecols`` is slower than
    parsing everything, and a path is read about twice as fast as an in-memory buffer.
    """
    try:
        df = pd.read_csv(source, engine="c", header=None, **kwargs)  # type: ignore[call-overload]
    except pd.errors.EmptyDataError:
        df = pd.DataFrame(columns=kwargs.get("names"))  # type: ignore[arg-type,call-overload]
    except pd.errors.ParserError as exc:
        msg = re.sub(r"line (\d+)", lambda m: f"line {int(m.group(1)) + first_line - 1}", str(exc))
        raise IngestError(member.label, f"malformed row ({msg.strip()})") from None
    except UnicodeDecodeError:
        raise IngestError(member.label, "not UTF-8 text") from None
    except _CORRUPT as exc:
        raise IngestError(member.label, f"truncated or corrupt archive ({exc})") from None
    _parse_numeric(df, member.label, numeric, first_line=lambda: first_line)
    loc = ["Location"] if "Location" in df else []
    return {c: df[c].to_numpy() for c in (*numeric, *loc, *extra) if c in df}


def _read_whitespace(member: _Member, head: bytes) -> dict[str, np.ndarray]:
    first = head.split(b"\n", 1)[0].split()
    if len(first) != len(WHITESPACE_COLUMNS):
        raise IngestError(
            member.label,
            f"expected {len(WHITESPACE_COLUMNS)} whitespace-separated columns "
            f"(FHWA layout), found {len(first)} on line 1",
        )
    used = [c for c in WHITESPACE_COLUMNS if c in REQUIRED_COLUMNS or c in _OPTIONAL_USED]
    names = list(WHITESPACE_COLUMNS)
    last = names[-1]  # missing in a row with fewer fields (pandas fills NaN)

    def parse(**typed: object) -> dict[str, np.ndarray]:
        kw: dict[str, Any] = {"sep": r"\s+", "names": names, "extra": [last], **typed}
        if member.path is not None:
            return _parse(member, member.path, used, 1, **kw)
        try:
            with member.opener() as fh:  # type: ignore[operator]
                return _parse(member, fh, used, 1, **kw)
        except _CORRUPT as exc:
            raise IngestError(member.label, f"truncated or corrupt archive ({exc})") from None

    try:  # every FHWA column is a number: telling pandas so saves ~10% of the parse
        out = parse(dtype=np.float64)
    except IngestError:
        raise
    except ValueError:  # a cell that is not a number: the untyped parse names its line
        out = parse()
    short = pd.isna(out.pop(last))
    if short.any():
        _check_short_rows(member, np.flatnonzero(short), len(short), len(names))
    return out


def _check_short_rows(member: _Member, candidates: np.ndarray, n_rows: int, expected: int) -> None:
    """Raise for a row with fewer fields than ``expected`` among ``candidates`` (data rows).

    Called only when the last column of some rows is missing: the file is read again,
    line by line, for the first and the last candidate (a literal ``nan`` in the last
    column is a full row and passes).
    """
    wanted = sorted({int(candidates[0]), int(candidates[-1])})
    found = _data_lines(member, wanted)
    for row in wanted:
        if row not in found:
            continue
        line_no, text = found[row]
        k = len(text.split())
        if k != expected:
            what = "truncated file? " if row == n_rows - 1 else "malformed row: "
            raise IngestError(
                member.label, f"{what}line {line_no} has {k} columns, expected {expected}"
            )


def _data_lines(member: _Member, rows: Sequence[int]) -> dict[int, tuple[int, bytes]]:
    """File line number and text of data rows ``rows`` (0-based; blank lines skipped)."""
    wanted, out = set(rows), {}
    last = max(rows)
    try:
        with member.opener() as fh:  # type: ignore[operator]
            row = -1
            for line_no, line in enumerate(fh, start=1):
                if not line.strip():
                    continue
                row += 1
                if row in wanted:
                    out[row] = (line_no, bytes(line))
                if row >= last:
                    break
    except _CORRUPT as exc:
        raise IngestError(member.label, f"truncated or corrupt archive ({exc})") from None
    return out


def _read_header_csv(member: _Member) -> dict[str, np.ndarray]:
    data = _read_all(member)
    start = 3 if data.startswith(b"\xef\xbb\xbf") else 0
    eol = data.find(b"\n", start)
    eol = len(data) if eol < 0 else eol
    try:
        header_line = data[start:eol].decode("utf-8").strip("\r")
    except UnicodeDecodeError:
        raise IngestError(member.label, "not UTF-8 text") from None
    header = next(csv.reader([header_line]))
    names = [_CANONICAL.get(c.strip().lower()) for c in header]
    unknown = [c for c, n in zip(header, names, strict=True) if n is None]
    if unknown:
        raise IngestError(member.label, f"unknown column(s) {', '.join(unknown)}")
    canon = [str(n) for n in names]
    missing = [c for c in REQUIRED_COLUMNS if c not in canon]
    if missing:
        raise IngestError(member.label, f"missing required column(s) {', '.join(missing)}")
    wanted = (*REQUIRED_COLUMNS, *_OPTIONAL_USED, "Location")
    keep = [c for c in canon if c in wanted]
    numeric = [c for c in keep if c != "Location"]
    _check_last_csv_line(member, data, eol, len(canon))
    fast = _read_csv_arrow(data, start, canon, keep, member.label)
    if fast is not None:
        return fast
    # the slower reader finds and names the offending cell
    body = io.BytesIO(memoryview(data)[min(eol + 1, len(data)) :])
    return _parse(
        member, body, numeric, 2, names=canon, usecols=keep, thousands=",",
        low_memory=False, encoding="utf-8",
    )  # fmt: skip


def _check_last_csv_line(member: _Member, data: bytes, eol: int, expected: int) -> None:
    """A header CSV whose last line has fewer or more fields than the header: cut short.

    (The Arrow reader finds ragged rows elsewhere; pandas would fill a short last
    row with NaN, and a missing ``Location`` would just filter the row out.)
    """
    end = len(data.rstrip(b"\r\n\t "))
    begin = data.rfind(b"\n", 0, end) + 1
    if begin <= eol:  # the header is the last line: no data rows
        return
    text = data[begin:end].decode("utf-8", errors="replace")
    k = len(next(csv.reader([text]), []))
    if k != expected:
        line_no = data.count(b"\n", 0, begin) + 1
        raise IngestError(
            member.label, f"truncated file? line {line_no} has {k} columns, expected {expected}"
        )


def _ragged_row(buf: pa.Buffer, names: list[str], label: str) -> IngestError | None:
    """The error for the first row whose field count differs from the header's, if any.

    A single-threaded parse that stops at the first such row: only run after the
    fast parse failed on one (the threaded parse does not know row numbers).
    """
    found: list[Any] = []

    def handler(row: Any) -> str:
        found.append(row)
        return "error"

    try:
        pacsv.read_csv(
            buf,
            read_options=pacsv.ReadOptions(column_names=names, skip_rows=1, use_threads=False),
            parse_options=pacsv.ParseOptions(invalid_row_handler=handler),
            convert_options=pacsv.ConvertOptions(include_columns=names[:1]),
        )
    except pa.ArrowInvalid:
        pass
    if not found:
        return None
    row = found[0]
    return IngestError(
        label,
        f"malformed row: line {row.number} has {row.actual_columns} columns, "
        f"expected {row.expected_columns}",
    )


def _read_csv_arrow(
    data: bytes, start: int, names: list[str], keep: list[str], label: str = ""
) -> dict[str, Any] | None:
    """Multi-threaded Arrow parse of a header CSV; None if any cell needs a closer look.

    Columns are read as numbers; a column that turns out to hold quoted thousands
    (``"1,156"``) is re-read as text, its separators removed, then cast. A row with
    more or fewer fields than the header is an error naming its line. Any other
    failure (an empty or non-numeric cell) returns None and the caller falls back to
    the pandas reader, whose errors name the line and value.
    """
    numeric = [c for c in keep if c != "Location"]
    as_text: set[str] = set()
    buf = pa.py_buffer(memoryview(data)[start:])
    for _attempt in range(len(numeric) + 1):
        types = {c: pa.string() if c in as_text else pa.float64() for c in numeric}
        try:
            table = pacsv.read_csv(
                buf,
                read_options=pacsv.ReadOptions(column_names=names, skip_rows=1),
                convert_options=pacsv.ConvertOptions(
                    include_columns=keep, column_types={**types, "Location": pa.string()}
                ),
            )
            break
        except pa.ArrowInvalid as exc:
            if re.search(r"Expected \d+ columns, got \d+", str(exc)):
                err = _ragged_row(buf, names, label)
                if err is not None:
                    raise err from None
                return None
            m = re.search(r"column #(\d+)", str(exc))
            bad = names[int(m.group(1))] if m and int(m.group(1)) < len(names) else None
            if bad is None or bad in as_text or bad not in numeric:
                return None
            as_text.add(bad)
    else:  # pragma: no cover - every column was retried
        return None
    out: dict[str, Any] = {}
    try:
        for c in keep:
            col = table[c]
            if c == "Location":
                enc = pc.dictionary_encode(col).combine_chunks()
                out[c] = _categorical(
                    enc.indices.to_numpy(zero_copy_only=False).astype(np.int64),
                    enc.dictionary.to_pylist(),
                )
            elif c in as_text:
                text = pc.utf8_trim_whitespace(pc.replace_substring(col, ",", ""))
                out[c] = pc.cast(text, pa.float64()).to_numpy()
            else:
                out[c] = col.to_numpy()
    except (pa.ArrowInvalid, pa.ArrowTypeError, ValueError):
        return None
    if any(np.isnan(out[c]).any() for c in numeric if c in REQUIRED_COLUMNS):
        return None  # let the careful reader report the missing value
    return out


def _window_label(location: str, origin_ms: np.ndarray) -> np.ndarray:
    """Study-window label of each period clock origin, or ``t0-<origin>`` if none is near."""
    labels = np.array([f"t0-{int(o)}" for o in origin_ms], dtype=object)
    windows = STUDY_WINDOWS.get(location)
    if not windows:
        return labels
    tz = _TIMEZONE.get(location, "America/Los_Angeles")
    local = pd.to_datetime(origin_ms, unit="ms", utc=True).tz_convert(tz)
    sec = (local.hour * 3600 + local.minute * 60 + local.second).to_numpy()
    for w in windows:
        hh, mm, ap = int(w[0:2]), int(w[2:4]), w[4:6]
        start = ((hh % 12) + (12 if ap == "pm" else 0)) * 3600 + mm * 60
        near = np.abs(sec - start) <= _WINDOW_MATCH_S
        labels[near] = w
    return labels


class _Rows:
    """Names a row of the (location-filtered) raw columns in messages: line, vehicle, frame."""

    def __init__(self, df: dict[str, np.ndarray], first_line: int, rows: np.ndarray | None):
        self.df, self.first_line, self.rows = df, first_line, rows

    def __call__(self, i: int) -> str:
        row = int(self.rows[i]) if self.rows is not None else i
        what = [
            f"{name} {int(v)}"
            for name, col in (("vehicle", "Vehicle_ID"), ("frame", "Frame_ID"))
            if np.isfinite(v := float(self.df[col][i])) and v == int(v) and 0 <= v <= MAX_ID
        ]
        return f"line {row + self.first_line}" + (f" ({', '.join(what)})" if what else "")


def _num(x: object) -> str:
    v = float(x)  # type: ignore[arg-type]
    return str(int(v)) if v.is_integer() and abs(v) < 1e21 else repr(v)


def _n_more(n: int) -> str:
    return "" if n == 1 else f"; {n:,} rows in all"


def _bounds(a: np.ndarray) -> tuple[float, float, bool] | None:
    """(min, max, any NaN) of ``a``, min and max ignoring NaN; None if all NaN.

    Two cheap passes when there is no NaN (min and max propagate it).
    """
    lo, hi = float(a.min()), float(a.max())
    if np.isnan(lo) or np.isnan(hi):
        finite = a[~np.isnan(a)]
        if finite.size == 0:
            return None
        return float(finite.min()), float(finite.max()), True
    return lo, hi, False


_Bounds = dict[str, tuple[float, float, bool] | None]


def _check_finite(df: dict[str, np.ndarray], bounds: _Bounds, label: str, where: _Rows) -> None:
    """No ``inf``/``-inf`` anywhere (NaN in a required column is reported before)."""
    for col, b in bounds.items():
        if b is None or (np.isfinite(b[0]) and np.isfinite(b[1])):
            continue
        a = df[col]
        bad = np.isinf(a)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise IngestError(
                label,
                f"{col} is {_num(a[i])} (not a finite number) at {where(i)}"
                f"{_n_more(int(bad.sum()))}",
            )


def _as_ids(
    df: dict[str, np.ndarray], bounds: _Bounds, col: str, label: str, where: _Rows,
    hi: float = MAX_ID,
) -> np.ndarray:  # fmt: skip
    """Column ``col`` as int64 if every value is a whole number in 0..hi (NaN becomes 0)."""
    a, b = df[col], bounds[col]
    if b is None:
        return np.zeros(a.size, np.int64)
    if b[0] < 0 or b[1] > hi:
        bad = (a < 0) | (a > hi)
        i = int(np.flatnonzero(bad)[0])
        why = "is negative" if a[i] < 0 else (
            f"is too large (at most {_num(hi)}"
            + ("; int64 would overflow)" if a[i] >= 2.0**63 else ")")
        )  # fmt: skip
        raise IngestError(label, f"{col} {_num(a[i])} at {where(i)} {why}{_n_more(int(bad.sum()))}")
    if b[2]:  # NaN (an optional column): 0
        nan = np.isnan(a)
        ints = np.where(nan, 0.0, a).astype(np.int64)
        frac = (ints != a) & ~nan
    else:
        ints = a.astype(np.int64)
        frac = ints != a
    if frac.any():
        i = int(np.flatnonzero(frac)[0])
        raise IngestError(
            label,
            f"{col} {_num(a[i])} at {where(i)} is not a whole number{_n_more(int(frac.sum()))}",
        )
    return ints


def _check_range(
    df: dict[str, np.ndarray], bounds: _Bounds, col: str, lo: float, hi: float, unit: str,
    why: str, label: str, where: _Rows,
) -> None:  # fmt: skip
    """Every (non-NaN) value of column ``col`` within ``lo..hi``, else an error naming the first."""
    if col not in df:
        return
    a, b = df[col], bounds[col]
    if b is None or (lo <= b[0] and b[1] <= hi):
        return
    bad = (a < lo) | (a > hi)
    i = int(np.flatnonzero(bad)[0])
    raise IngestError(
        label,
        f"{col} {_num(a[i])} {unit} at {where(i)} is outside {lo:.6g}..{hi:.6g} {unit} "
        f"({why}){_n_more(int(bad.sum()))}",
    )


_UNITS = "wrong units? expected feet"


def _check_units(df: dict[str, np.ndarray], label: str, lane: np.ndarray, one_way: bool) -> None:
    """Whole-file checks that lengths, lateral positions and v_Acc are in feet."""
    length_ft = df["v_Length"]
    med = float(np.median(length_ft))
    if not MEDIAN_V_LENGTH_FT[0] <= med <= MEDIAN_V_LENGTH_FT[1]:
        raise IngestError(label, f"median v_Length is {med:g} (cars are about 15 ft): {_UNITS}")
    if one_way and "Local_X" in df:
        width = _lane_width(df["Local_X"], lane)
        if width is not None and width < MIN_LANE_WIDTH_FT:
            raise IngestError(
                label,
                f"Local_X of adjacent lanes is {width:.3g} apart (median; lanes are about "
                f"12 ft wide): {_UNITS}",
            )
    acc = df["v_Acc"]
    peak = max(-float(acc.min()), float(acc.max()))  # finite and not NaN: checked before
    for clip in NGSIM_ACC_CLIPS_FTPS2:
        if abs(peak - clip * FEET_TO_M) <= 0.01:
            share = float(np.mean(np.abs(acc) >= peak - 0.005))
            if share >= 0.01:
                raise IngestError(
                    label,
                    f"v_Acc peaks at +-{peak:.4g} in {share:.1%} of rows: NGSIM's +-{clip:g} "
                    f"ft/s^2 clip in m/s^2; {_UNITS}",
                )


def _check_spacing(
    df: dict[str, np.ndarray], period: np.ndarray, frame: np.ndarray, lane: np.ndarray, label: str
) -> None:
    """Same-lane neighbours in a frame are at least a vehicle length apart (front to front).

    On a sample of frames (every k-th, about 100,000 rows); neighbours: same period,
    frame and lane (and within SAME_LANE_X_FT laterally when Local_X is given). Real
    data have ~0.1% of such pairs closer (lane changes, tracking noise); positions in
    metres with lengths in feet have a fifth of them closer in congested traffic.
    """
    k = 1 << max(0, int(frame.size // 100_000).bit_length() - 1)  # a power of 2: a cheap mask
    sel = np.flatnonzero(((frame & (k - 1)) == (frame[0] & (k - 1))) & (lane >= 1))
    if sel.size < 2:
        return
    x_ft = df["Local_X"][sel] if "Local_X" in df else np.zeros(sel.size)
    p, f, ln = period[sel], frame[sel], lane[sel]
    y, length = df["Local_Y"][sel], df["v_Length"][sel]
    order = np.lexsort((y, ln, f, p))
    p, f, ln, y, length, x_ft = (a[order] for a in (p, f, ln, y, length, x_ft))
    pair = (p[1:] == p[:-1]) & (f[1:] == f[:-1]) & (ln[1:] == ln[:-1])
    pair &= ~(np.abs(np.diff(x_ft)) > SAME_LANE_X_FT)  # NaN: no lateral position, same lane
    n_pairs = int(pair.sum())
    if n_pairs < 200:
        return
    close = pair & (np.diff(y) < np.minimum(length[1:], length[:-1]))
    share = int(close.sum()) / n_pairs
    if share > MAX_OVERLAP_SHARE:
        raise IngestError(
            label,
            f"{share:.0%} of same-lane neighbours are closer than a vehicle length "
            f"(Local_Y vs v_Length, {n_pairs:,} pairs sampled; real data ~0.1%): {_UNITS}",
        )


def _lane_width(x: np.ndarray, lane: np.ndarray, sample: int = 200_000) -> float | None:
    """Median distance between the median Local_X of adjacent lanes (busy lanes only)."""
    step = max(1, x.size // sample)
    xs, ls = x[::step], lane[::step]
    ok = ~np.isnan(xs) & (ls >= 1)
    xs, ls = xs[ok], ls[ok].astype(np.int64)
    if xs.size < 100:
        return None
    order = np.argsort(ls, kind="stable")
    ids, first, counts = np.unique(ls[order], return_index=True, return_counts=True)
    busy = counts >= max(20, 0.02 * xs.size)
    med = {
        int(i): float(np.median(xs[order][f : f + c]))
        for i, f, c, b in zip(ids, first, counts, busy, strict=True)
        if b
    }  # one median per lane: a loop over lanes, not rows
    widths = [abs(med[i + 1] - med[i]) for i in med if i + 1 in med]
    return float(np.median(widths)) if widths else None


def _check_kinematics(
    y: np.ndarray, v: np.ndarray, a: np.ndarray, same: np.ndarray, dframe: np.ndarray, label: str
) -> None:
    """Positions, speeds and accelerations in the same units (sorted rows, any one unit).

    Over consecutive frames of one vehicle (median, on a sample of ~200,000 pairs): a moving
    vehicle advances v_Vel x 0.1 s, and its speed changes by v_Acc x 0.1 s (when it
    accelerates, below NGSIM's clip); 0.305 or 3.28 times that is feet mixed with metres.
    """
    idx = np.arange(0, same.size, max(1, same.size // 200_000))
    idx = idx[same[idx] & (dframe[idx] == 1)]
    v0, v1, a_mean = v[idx], v[idx + 1], 0.5 * (a[idx] + a[idx + 1])
    moving = (v0 > 0.5 * FEET_TO_M) & (v1 > 0.5 * FEET_TO_M)
    accel = (np.abs(a_mean) > 0.1 * FEET_TO_M) & (np.abs(a_mean) < 11.0 * FEET_TO_M)
    checks = (
        ("advance", "v_Vel", "Local_Y and v_Vel", moving, np.abs(y[idx + 1] - y[idx]),
         0.5 * (v0 + v1) * FRAME_S),
        ("change speed by", "v_Acc", "v_Vel and v_Acc", accel, np.abs(v1 - v0),
         np.abs(a_mean) * FRAME_S),
    )  # fmt: skip
    for verb, col, what, use, got, want in checks:
        if use.sum() < 100:
            continue
        r = float(np.median(got[use] / want[use]))
        if not ADVANCE_RATIO[0] <= r <= ADVANCE_RATIO[1]:
            raise IngestError(
                label,
                f"vehicles {verb} {r:.3g} times {col} x 0.1 s per frame (median of "
                f"{int(use.sum()):,} frame pairs; 1 expected): {what} disagree, {_UNITS}",
            )


def _position_jumps(
    y_m: np.ndarray, v_mps: np.ndarray, frame: np.ndarray, same: np.ndarray, dframe: np.ndarray
) -> tuple[np.ndarray | None, int]:
    """Rows of short excursions to exclude (mask, or None), and the other jumps kept.

    A jump: consecutive rows of one vehicle farther apart than 60 m/s allows (plus
    slack). An excursion: rows ``a+1..b`` between a jump out (a, a+1) and a jump back
    (b, b+1) of the same track, at most MAX_EXCURSION_ROWS rows and MAX_EXCURSION_FRAMES
    frames, after which the track is where its speed at ``a`` and ``b+1`` puts it.
    Matched with a loop over the excursion length (<= 5), vectorised over the jumps.
    """
    dist = np.diff(y_m)
    np.abs(dist, out=dist)
    limit = JUMP_M_PER_FRAME * dframe
    limit += JUMP_SLACK_M
    jump = dist > limit
    jump &= same
    if not jump.any():
        return None, 0
    jumps = np.flatnonzero(jump)
    track = np.concatenate([[0], np.cumsum(~same)])
    used = np.zeros(jumps.size, dtype=bool)
    start = np.zeros(y_m.size + 1, dtype=np.int64)
    for m in range(1, min(MAX_EXCURSION_ROWS, jumps.size - 1) + 1):
        a, b = jumps[:-m], jumps[m:]
        span = frame[b + 1] - frame[a]
        pred = y_m[a] + 0.5 * (v_mps[a] + v_mps[b + 1]) * FRAME_S * span
        ok = (
            ~used[:-m] & ~used[m:]
            & (b - a <= MAX_EXCURSION_ROWS) & (span <= MAX_EXCURSION_FRAMES)
            & (track[a] == track[b + 1])
            & (np.abs(y_m[b + 1] - pred) <= RETURN_SLACK_M + RETURN_M_PER_FRAME * span)
        )  # fmt: skip
        used[:-m] |= ok
        used[m:] |= ok
        np.add.at(start, a[ok] + 1, 1)
        np.add.at(start, b[ok] + 1, -1)
    drop = np.cumsum(start[:-1]) > 0
    if not drop.any():
        return None, int(jumps.size)
    keep = ~drop
    ky, kf = y_m[keep], frame[keep]
    k_same = np.diff(track[: y_m.size][keep]) == 0
    rest = k_same & (np.abs(np.diff(ky)) > JUMP_M_PER_FRAME * np.diff(kf) + JUMP_SLACK_M)
    return drop, int(rest.sum())


def _successive(
    vid: np.ndarray, frame: np.ndarray, per_codes: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """For each pair of successive sorted rows: same vehicle and period, and the frame step."""
    return (vid[1:] == vid[:-1]) & (per_codes[1:] == per_codes[:-1]), np.diff(frame)


def _to_frame_table(
    df: dict[str, np.ndarray],
    label: str,
    location: str,
    period: str | None,
    first_line: int = 1,
) -> tuple[pd.DataFrame, ReadStats]:
    """Validate raw NGSIM columns (feet) and convert them to the SI frame table.

    ``first_line`` is the file line of the first data row (2 below a header).
    """
    n = len(df["Vehicle_ID"])
    stats = ReadStats(rows_read=n)
    if n == 0:
        raise IngestError(label, "empty file (no data rows)")
    rows: np.ndarray | None = None  # the parsed row of each kept row, when filtered
    if "Location" in df:
        codes, names = pd.factorize(df["Location"])
        clean = np.array([str(x).strip().lower() for x in names], dtype=object)
        keep = np.isin(codes, np.flatnonzero(clean == location))
        if not keep.any():
            found = ", ".join(sorted(set(clean.tolist()))[:8])
            raise IngestError(
                label, f"location filter {location!r} matches no rows (found: {found})"
            )
        stats.rows_other_locations = int((~keep).sum())
        if not keep.all():
            rows = np.flatnonzero(keep)
            df = {k: v[keep] for k, v in df.items()}
        n = int(keep.sum())
    df = {k: (v if k == "Location" else np.asarray(v, dtype=np.float64)) for k, v in df.items()}
    where = _Rows(df, first_line, rows)
    bounds: _Bounds = {c: _bounds(a) for c, a in df.items() if c != "Location"}
    for col in REQUIRED_COLUMNS:
        b = bounds[col]
        if b is None or b[2]:
            nan = np.isnan(df[col])
            i = int(np.flatnonzero(nan)[0])
            raise IngestError(
                label,
                f"NaN/missing value in required column {col} "
                f"({int(nan.sum())} rows, first at {where(i)})",
            )
    _check_finite(df, bounds, label, where)
    vid = _as_ids(df, bounds, "Vehicle_ID", label, where)
    frame = _as_ids(df, bounds, "Frame_ID", label, where)
    preceding = (
        _as_ids(df, bounds, "Preceding", label, where)
        if "Preceding" in df
        else np.zeros(n, np.int64)
    )
    v_class = _as_ids(df, bounds, "v_Class", label, where, hi=127).astype(np.int8)
    lane = df["Lane_ID"]
    known = KNOWN_LANES.get(location)
    lo_lane, hi_lane = (1, 2**15 - 1) if known is None else (min(known), max(known))
    bad_lane = (lane < lo_lane) | (lane > hi_lane) | (np.floor(lane) != lane)
    if known is not None and not bad_lane.any():
        table = np.zeros(hi_lane + 1, dtype=bool)
        table[sorted(known)] = True
        bad_lane = ~table[lane.astype(np.int64)]
    if bad_lane.any():
        odd = sorted({float(x) for x in lane[bad_lane]})[:5]
        raise IngestError(label, f"lane id(s) {odd} outside the known set for {location}")
    one_way = location not in TWO_WAY_LOCATIONS
    _check_units(df, label, lane, one_way)
    v_lo, v_hi = (x / FEET_TO_M for x in V_VEL_RANGE_MPS)
    g = MAX_ABS_V_ACC_FTPS2 * FEET_TO_M / 9.80665
    for col, lo, hi, unit, why in (
        ("Local_Y", -MAX_LOCAL_Y_FT, MAX_LOCAL_Y_FT, "ft", "beyond any study section"),
        ("Local_X", -MAX_LOCAL_X_FT, MAX_LOCAL_X_FT, "ft", "beyond any road's width"),
        ("Space_Headway", -MAX_LOCAL_Y_FT, MAX_LOCAL_Y_FT, "ft", "beyond any study section"),
        ("v_Vel", v_lo, v_hi, "ft/s", "{:g}..{:g} m/s".format(*V_VEL_RANGE_MPS)),
        ("v_Acc", -MAX_ABS_V_ACC_FTPS2, MAX_ABS_V_ACC_FTPS2, "ft/s^2",
         f"{g:.3g} g; NGSIM clips at 11.2"),
        ("v_Length", *V_LENGTH_RANGE_FT, "ft", "no vehicle is longer"),
        ("Global_Time", 0.0, MAX_ID, "ms", "a clock in ms"),
    ):  # fmt: skip
        _check_range(df, bounds, col, lo, hi, unit, why, label, where)

    if period is not None:
        per_names, per_codes = np.array([period], dtype=object), np.zeros(n, np.int64)
    elif "Global_Time" in df and not np.isnan(df["Global_Time"]).any():
        origin = df["Global_Time"].astype(np.int64) - FRAME_MS * frame
        inv, uniq = pd.factorize(origin)
        per_names, label_codes = np.unique(_window_label(location, uniq), return_inverse=True)
        per_codes = label_codes[inv]
    else:
        per_names, per_codes = np.array(["unknown"], dtype=object), np.zeros(n, np.int64)
    if one_way:
        _check_spacing(df, per_codes, frame, lane, label)

    def opt(col: str, fill: float) -> np.ndarray:
        if col in df:
            a = df[col]
            return a if np.isnan(fill) else np.where(np.isnan(a), fill, a)
        return np.full(n, fill)

    acc_ft = df["v_Acc"]
    stats.v_acc_clipped = int((np.abs(acc_ft) >= V_ACC_CLIP_FTPS2 - 1e-6).sum())
    cols: dict[str, np.ndarray] = {
        "vehicle_id": vid,
        "frame": frame,
        "t_s": frame * FRAME_S,
        "lane": lane.astype(np.int16),
        "y_m": df["Local_Y"] * FEET_TO_M,
        "x_m": opt("Local_X", np.nan) * FEET_TO_M,
        "v_mps": df["v_Vel"] * FEET_TO_M,
        "a_mps2": acc_ft * FEET_TO_M,
        "length_m": df["v_Length"] * FEET_TO_M,
        "class": v_class,
        "preceding": preceding,
        "space_headway_m": opt("Space_Headway", np.nan) * FEET_TO_M,
    }
    # FHWA files come sorted by vehicle and frame: only sort what is not
    sorted_ = _is_sorted(per_codes, vid, frame)
    if not sorted_:
        order = np.lexsort((frame, vid, per_codes))
        per_codes = per_codes[order]
        cols = {k: v[order] for k, v in cols.items()}
    vid, frame = cols["vehicle_id"], cols["frame"]
    same, dframe = _successive(vid, frame, per_codes)
    dup = same & (dframe == 0)
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        raise IngestError(
            label,
            f"duplicate rows for vehicle {vid[i]} frame {frame[i]} "
            f"({int(dup.sum())} duplicates in all)",
        )
    _check_kinematics(cols["y_m"], cols["v_mps"], cols["a_mps2"], same, dframe, label)
    drop, stats.position_jumps = _position_jumps(cols["y_m"], cols["v_mps"], frame, same, dframe)
    stats.excluded["rows_position_jump"] = 0
    if drop is not None:
        stats.excluded["rows_position_jump"] = int(drop.sum())
        keep_rows = ~drop
        per_codes = per_codes[keep_rows]
        cols = {k: v[keep_rows] for k, v in cols.items()}
        vid, frame = cols["vehicle_id"], cols["frame"]
        same, dframe = _successive(vid, frame, per_codes)
    stats.frame_gaps = int((same & (dframe > 1)).sum())
    out = pd.DataFrame(
        {
            "location": _categorical(np.zeros(len(vid), np.int64), [location]),
            "period": _categorical(per_codes, [str(x) for x in per_names]),
            **cols,
        },
        copy=False,
    )
    return out, stats


def _categorical(codes: np.ndarray, categories: Sequence[str]) -> pd.Categorical:
    """A categorical from integer codes (a thin, typed wrapper: no copy of the labels)."""
    return pd.Categorical.from_codes(np.asarray(codes, dtype=np.int64), list(categories))  # type: ignore[call-overload,no-any-return]


def _is_sorted(period: np.ndarray, vid: np.ndarray, frame: np.ndarray) -> bool:
    """Whether rows are ordered by (period, vehicle, frame), ties allowed."""
    if period.size < 2:
        return True
    dp, dv, df_ = np.diff(period), np.diff(vid), np.diff(frame)
    return bool(np.all((dp > 0) | ((dp == 0) & ((dv > 0) | ((dv == 0) & (df_ >= 0))))))


def read_source(path: str | Path, *, location: str = "us-101") -> tuple[pd.DataFrame, ReadStats]:
    """Read one NGSIM file (any layout, any supported compression) into a frame table."""
    p = Path(path)
    if not p.exists():
        raise IngestError(str(p), "file not found")
    if p.is_dir():
        raise IngestError(str(p), "is a directory, expected a data file")
    if p.stat().st_size == 0:
        raise IngestError(str(p), "empty file")
    location = location.strip().lower()
    tables: list[pd.DataFrame] = []
    stats = ReadStats()
    for member in _members(p):
        head = _peek(member)
        if not head.strip():
            raise IngestError(member.label, "empty file")
        first_line = head.lstrip(b"\xef\xbb\xbf").split(b"\n", 1)[0]
        if re.search(rb"[A-Za-z_]{3,}", first_line):
            raw = _read_header_csv(member)
            period, data_line = None, 2
            if "Location" not in raw:
                m = _PERIOD_IN_NAME.search(member.name)
                period = m.group(0).lower() if m else None
        else:
            raw = _read_whitespace(member, head)
            data_line = 1
            m = _PERIOD_IN_NAME.search(member.name)
            period = m.group(0).lower() if m else _stem(member.name)
        table, st = _to_frame_table(raw, member.label, location, period, data_line)
        tables.append(table)
        stats.add(st)
    return combine(tables, [p.name] * len(tables)), stats


def _stem(name: str) -> str:
    stem = name
    for ext in (".txt", ".csv"):
        if stem.lower().endswith(ext):
            stem = stem[: -len(ext)]
    return stem


def combine(tables: list[pd.DataFrame], labels: list[str]) -> pd.DataFrame:
    """One frame table from several, sorted by location, period, vehicle and frame.

    Tables whose (location, period) sets are disjoint (the usual case: one file per
    period) are stacked without a search for clashes; otherwise (vehicle, frame)
    clashes between the files are rejected.
    """
    if len(tables) == 1:
        return tables[0]
    cats = {
        c: sorted(set().union(*(t[c].cat.categories for t in tables)))
        for c in ("location", "period")
    }
    codes: dict[str, list[np.ndarray]] = {"location": [], "period": []}
    for t in tables:
        for c, union in cats.items():
            remap = np.searchsorted(np.array(union, dtype=object), np.array(t[c].cat.categories))
            codes[c].append(remap[t[c].cat.codes.to_numpy()])
    n_per = len(cats["period"]) + 1
    seen = [np.unique(lc * n_per + pc) for lc, pc in zip(*codes.values(), strict=True)]
    disjoint = sum(x.size for x in seen) == np.unique(np.concatenate(seen)).size
    cols: dict[str, object] = {c: _categorical(np.concatenate(codes[c]), cats[c]) for c in cats}
    for c in tables[0].columns:
        if c not in cats:
            cols[c] = np.concatenate([t[c].to_numpy() for t in tables])
    out = pd.DataFrame(cols, copy=False)[list(tables[0].columns)]
    lp = np.concatenate(codes["location"]) * n_per + np.concatenate(codes["period"])
    vid, frame = out["vehicle_id"].to_numpy(), out["frame"].to_numpy()
    if not _is_sorted(lp, vid, frame):
        order = np.lexsort((frame, vid, lp))
        out = out.take(order).reset_index(drop=True)
        lp, vid, frame = lp[order], vid[order], frame[order]
    if not disjoint:
        dup = (lp[1:] == lp[:-1]) & (vid[1:] == vid[:-1]) & (frame[1:] == frame[:-1])
        if dup.any():
            i = int(np.flatnonzero(dup)[0])
            raise IngestError(
                " + ".join(labels),
                f"the files overlap: vehicle {vid[i]} frame {frame[i]} "
                f"of period {out['period'].iat[i]} appears twice",
            )
    return out
