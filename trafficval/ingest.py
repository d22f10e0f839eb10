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

    def add(self, other: ReadStats) -> None:
        self.rows_read += other.rows_read
        self.rows_other_locations += other.rows_other_locations
        self.v_acc_clipped += other.v_acc_clipped
        self.frame_gaps += other.frame_gaps
        self.sources.extend(other.sources)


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
    member: _Member, source: object, numeric: list[str], first_line: int, **kwargs: object
) -> dict[str, np.ndarray]:
    """``pd.read_csv`` of ``source`` (a path or a binary stream) as column arrays.

    Columns in ``numeric`` become float64; a non-numeric cell is an error naming its
    line. All columns are parsed and the needed ones kept: with whitespace separators
    pandas' ``usecols`` is slower than parsing everything, and a path is read about
    twice as fast as an in-memory buffer.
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
    return {c: df[c].to_numpy() for c in (*numeric, *(["Location"] if "Location" in df else []))}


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

    def parse(**typed: object) -> dict[str, np.ndarray]:
        if member.path is not None:
            return _parse(member, member.path, used, 1, sep=r"\s+", names=names, **typed)
        try:
            with member.opener() as fh:  # type: ignore[operator]
                return _parse(member, fh, used, 1, sep=r"\s+", names=names, **typed)
        except _CORRUPT as exc:
            raise IngestError(member.label, f"truncated or corrupt archive ({exc})") from None

    try:  # every FHWA column is a number: telling pandas so saves ~10% of the parse
        return parse(dtype=np.float64)
    except IngestError:
        raise
    except ValueError:  # a cell that is not a number: the untyped parse names its line
        return parse()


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
    fast = _read_csv_arrow(data, start, canon, keep)
    if fast is not None:
        return fast
    # the slower reader finds and names the offending cell
    body = io.BytesIO(memoryview(data)[min(eol + 1, len(data)) :])
    return _parse(
        member, body, numeric, 2, names=canon, usecols=keep, thousands=",",
        low_memory=False, encoding="utf-8",
    )  # fmt: skip


def _read_csv_arrow(
    data: bytes, start: int, names: list[str], keep: list[str]
) -> dict[str, Any] | None:
    """Multi-threaded Arrow parse of a header CSV; None if any cell needs a closer look.

    Columns are read as numbers; a column that turns out to hold quoted thousands
    (``"1,156"``) is re-read as text, its separators removed, then cast. Any other
    failure (an empty or non-numeric cell, a ragged row) returns None and the caller
    falls back to the pandas reader, whose errors name the line and value.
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


def _to_frame_table(
    df: dict[str, np.ndarray], label: str, location: str, period: str | None
) -> tuple[pd.DataFrame, ReadStats]:
    """Validate raw NGSIM columns (feet) and convert them to the SI frame table."""
    n = len(df["Vehicle_ID"])
    stats = ReadStats(rows_read=n)
    if n == 0:
        raise IngestError(label, "empty file (no data rows)")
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
            df = {k: v[keep] for k, v in df.items()}
        n = int(keep.sum())
    for col in REQUIRED_COLUMNS:
        nan = np.isnan(df[col])
        if nan.any():
            first = int(np.flatnonzero(nan)[0]) + 1
            raise IngestError(
                label,
                f"NaN/missing value in required column {col} "
                f"({int(nan.sum())} rows, first at data row {first})",
            )
    length_ft = np.asarray(df["v_Length"], dtype=np.float64)
    med = float(np.median(length_ft))
    if not 6.0 <= med <= 120.0:
        raise IngestError(
            label, f"median v_Length is {med:g}: expected feet (cars are about 15 ft); wrong units?"
        )
    lane = np.asarray(df["Lane_ID"], dtype=np.float64)
    known = KNOWN_LANES.get(location)
    lane_int = lane.astype(np.int64)
    bad_lane = (lane_int != lane) | (lane_int < (1 if known is None else min(known)))
    if known is not None:
        table = np.zeros(max(known) + 2, dtype=bool)
        table[sorted(known)] = True
        bad_lane |= ~table[np.clip(lane_int, 0, max(known) + 1)]
    if bad_lane.any():
        odd = sorted({float(x) for x in lane[bad_lane]})[:5]
        raise IngestError(label, f"lane id(s) {odd} outside the known set for {location}")

    frame = np.asarray(df["Frame_ID"], dtype=np.int64)
    if period is not None:
        per_names, per_codes = np.array([period], dtype=object), np.zeros(n, np.int64)
    elif "Global_Time" in df and not np.isnan(df["Global_Time"]).any():
        origin = np.asarray(df["Global_Time"], dtype=np.int64) - FRAME_MS * frame
        inv, uniq = pd.factorize(origin)
        per_names, label_codes = np.unique(_window_label(location, uniq), return_inverse=True)
        per_codes = label_codes[inv]
    else:
        per_names, per_codes = np.array(["unknown"], dtype=object), np.zeros(n, np.int64)

    def opt(col: str, fill: float) -> np.ndarray:
        if col in df:
            a = np.asarray(df[col], dtype=np.float64)
            return a if np.isnan(fill) else np.where(np.isnan(a), fill, a)
        return np.full(n, fill)

    vid = np.asarray(df["Vehicle_ID"], dtype=np.int64)
    acc_ft = np.asarray(df["v_Acc"], dtype=np.float64)
    stats.v_acc_clipped = int((np.abs(acc_ft) >= V_ACC_CLIP_FTPS2 - 1e-6).sum())
    cols: dict[str, np.ndarray] = {
        "vehicle_id": vid,
        "frame": frame,
        "t_s": frame * FRAME_S,
        "lane": lane.astype(np.int16),
        "y_m": np.asarray(df["Local_Y"], dtype=np.float64) * FEET_TO_M,
        "x_m": opt("Local_X", np.nan) * FEET_TO_M,
        "v_mps": np.asarray(df["v_Vel"], dtype=np.float64) * FEET_TO_M,
        "a_mps2": acc_ft * FEET_TO_M,
        "length_m": length_ft * FEET_TO_M,
        "class": df["v_Class"].astype(np.int8),
        "preceding": opt("Preceding", 0).astype(np.int64),
        "space_headway_m": opt("Space_Headway", np.nan) * FEET_TO_M,
    }
    # FHWA files come sorted by vehicle and frame: only sort what is not
    sorted_ = _is_sorted(per_codes, vid, frame)
    if not sorted_:
        order = np.lexsort((frame, vid, per_codes))
        per_codes = per_codes[order]
        cols = {k: v[order] for k, v in cols.items()}
    vid, frame = cols["vehicle_id"], cols["frame"]
    same = (vid[1:] == vid[:-1]) & (per_codes[1:] == per_codes[:-1])
    dframe = np.diff(frame)
    dup = same & (dframe == 0)
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        raise IngestError(
            label,
            f"duplicate rows for vehicle {vid[i]} frame {frame[i]} "
            f"({int(dup.sum())} duplicates in all)",
        )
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
            period = None
            if "Location" not in raw:
                m = _PERIOD_IN_NAME.search(member.name)
                period = m.group(0).lower() if m else None
        else:
            raw = _read_whitespace(member, head)
            m = _PERIOD_IN_NAME.search(member.name)
            period = m.group(0).lower() if m else _stem(member.name)
        table, st = _to_frame_table(raw, member.label, location, period)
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
