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
import gzip
import io
import re
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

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
    return [_Member(str(path), path.name, lambda: open(path, "rb"))]


_CORRUPT = (EOFError, zlib.error, zipfile.BadZipFile, OSError)


def _peek(member: _Member) -> bytes:
    try:
        with member.opener() as fh:  # type: ignore[operator]
            return bytes(fh.read(4096))
    except _CORRUPT as exc:
        raise IngestError(member.label, f"cannot read: truncated or corrupt ({exc})") from None


def _parse_numeric(df: pd.DataFrame, label: str, columns: list[str], first_line: int) -> None:
    """Make ``columns`` float64 in place; a non-numeric cell is an error naming line and value."""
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
                f"non-numeric value {df[col].iloc[i]!r} in column {col} (line {i + first_line})",
            )
        df[col] = num.astype("float64")


def _read_whitespace(member: _Member, head: bytes) -> pd.DataFrame:
    first = head.split(b"\n", 1)[0].split()
    if len(first) != len(WHITESPACE_COLUMNS):
        raise IngestError(
            member.label,
            f"expected {len(WHITESPACE_COLUMNS)} whitespace-separated columns "
            f"(FHWA layout), found {len(first)} on line 1",
        )
    usecols = [c for c in WHITESPACE_COLUMNS if c in REQUIRED_COLUMNS or c in _OPTIONAL_USED]
    try:
        with member.opener() as fh:  # type: ignore[operator]
            df = pd.read_csv(
                fh, sep=r"\s+", header=None, names=list(WHITESPACE_COLUMNS),
                usecols=usecols, engine="c",
            )  # fmt: skip
    except pd.errors.ParserError as exc:
        raise IngestError(member.label, f"malformed row ({str(exc).strip()})") from None
    except _CORRUPT as exc:
        raise IngestError(member.label, f"truncated or corrupt archive ({exc})") from None
    _parse_numeric(df, member.label, usecols, first_line=1)
    return df


def _read_header_csv(member: _Member) -> pd.DataFrame:
    try:
        with member.opener() as fh:  # type: ignore[operator]
            text = io.TextIOWrapper(fh, encoding="utf-8-sig", newline="")
            header = pd.read_csv(text, nrows=0).columns
            names = [_CANONICAL.get(str(c).strip().lower()) for c in header]
            unknown = [str(c) for c, n in zip(header, names, strict=True) if n is None]
            if unknown:
                raise IngestError(member.label, f"unknown column(s) {', '.join(unknown)}")
            rename = {c: n for c, n in zip(header, names, strict=True)}
            missing = [c for c in REQUIRED_COLUMNS if c not in rename.values()]
            if missing:
                raise IngestError(member.label, f"missing required column(s) {', '.join(missing)}")
            keep = [
                c
                for c, n in rename.items()
                if n in REQUIRED_COLUMNS + _OPTIONAL_USED + ("Location",)
            ]
        with member.opener() as fh:  # type: ignore[operator]
            text = io.TextIOWrapper(fh, encoding="utf-8-sig", newline="")
            df = pd.read_csv(text, usecols=keep, thousands=",", engine="c", low_memory=False)
    except pd.errors.EmptyDataError:
        raise IngestError(member.label, "empty file (no header, no rows)") from None
    except pd.errors.ParserError as exc:
        raise IngestError(member.label, f"malformed row ({str(exc).strip()})") from None
    except UnicodeDecodeError:
        raise IngestError(member.label, "not UTF-8 text") from None
    except _CORRUPT as exc:
        raise IngestError(member.label, f"truncated or corrupt archive ({exc})") from None
    df = df.rename(columns=rename)
    _parse_numeric(df, member.label, [c for c in df.columns if c != "Location"], first_line=2)
    return df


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
    df: pd.DataFrame, label: str, location: str, period: str | None
) -> tuple[pd.DataFrame, ReadStats]:
    """Validate a raw NGSIM table (feet) and convert it to the SI frame table."""
    stats = ReadStats(rows_read=len(df))
    if len(df) == 0:
        raise IngestError(label, "empty file (no data rows)")
    if "Location" in df.columns:
        loc = df["Location"].astype("string").str.strip().str.lower()
        keep = (loc == location).to_numpy()
        if not keep.any():
            found = ", ".join(sorted(loc.dropna().unique().tolist())[:8])
            raise IngestError(
                label, f"location filter {location!r} matches no rows (found: {found})"
            )
        stats.rows_other_locations = int((~keep).sum())
        df = df.loc[keep]
    for col in REQUIRED_COLUMNS:
        nan = df[col].isna().to_numpy()
        if nan.any():
            first = int(np.flatnonzero(nan)[0]) + 1
            raise IngestError(
                label,
                f"NaN/missing value in required column {col} "
                f"({int(nan.sum())} rows, first at data row {first})",
            )
    length_ft = df["v_Length"].to_numpy(dtype=np.float64)
    med = float(np.median(length_ft))
    if not 6.0 <= med <= 120.0:
        raise IngestError(
            label, f"median v_Length is {med:g}: expected feet (cars are about 15 ft); wrong units?"
        )
    lane = df["Lane_ID"].to_numpy(dtype=np.float64)
    known = KNOWN_LANES.get(location)
    bad_lane = (lane != np.round(lane)) | (lane < (0 if known is None else min(known)))
    if known is not None:
        bad_lane |= ~np.isin(lane, np.array(sorted(known), dtype=np.float64))
    if bad_lane.any():
        odd = sorted({float(x) for x in lane[bad_lane]})[:5]
        raise IngestError(label, f"lane id(s) {odd} outside the known set for {location}")

    frame = df["Frame_ID"].to_numpy(dtype=np.int64)
    if period is not None:
        periods = np.full(len(df), period, dtype=object)
    elif "Global_Time" in df.columns and df["Global_Time"].notna().all():
        origin = df["Global_Time"].to_numpy(dtype=np.int64) - FRAME_MS * frame
        uniq, inv = np.unique(origin, return_inverse=True)
        periods = _window_label(location, uniq)[inv]
    else:
        periods = np.full(len(df), "unknown", dtype=object)

    def opt(col: str, fill: float) -> np.ndarray:
        if col in df.columns:
            return df[col].fillna(fill).to_numpy(dtype=np.float64)
        return np.full(len(df), fill)

    acc_ft = df["v_Acc"].to_numpy(dtype=np.float64)
    stats.v_acc_clipped = int((np.abs(acc_ft) >= V_ACC_CLIP_FTPS2 - 1e-6).sum())
    out = pd.DataFrame(
        {
            "location": location,
            "period": periods,
            "vehicle_id": df["Vehicle_ID"].to_numpy(dtype=np.int64),
            "frame": frame,
            "t_s": frame * FRAME_S,
            "lane": lane.astype(np.int16),
            "y_m": df["Local_Y"].to_numpy(dtype=np.float64) * FEET_TO_M,
            "x_m": opt("Local_X", np.nan) * FEET_TO_M,
            "v_mps": df["v_Vel"].to_numpy(dtype=np.float64) * FEET_TO_M,
            "a_mps2": acc_ft * FEET_TO_M,
            "length_m": length_ft * FEET_TO_M,
            "class": df["v_Class"].to_numpy(dtype=np.int8),
            "preceding": opt("Preceding", 0).astype(np.int64),
            "space_headway_m": opt("Space_Headway", np.nan) * FEET_TO_M,
        }
    )
    out = out.sort_values(["period", "vehicle_id", "frame"], kind="stable", ignore_index=True)
    same = (out["vehicle_id"].to_numpy()[1:] == out["vehicle_id"].to_numpy()[:-1]) & (
        out["period"].to_numpy()[1:] == out["period"].to_numpy()[:-1]
    )
    dframe = np.diff(out["frame"].to_numpy())
    dup = same & (dframe == 0)
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        raise IngestError(
            label,
            f"duplicate rows for vehicle {out['vehicle_id'].iat[i]} frame {out['frame'].iat[i]} "
            f"({int(dup.sum())} duplicates in all)",
        )
    stats.frame_gaps = int((same & (dframe > 1)).sum())
    return out, stats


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
            if "Location" not in raw.columns:
                m = _PERIOD_IN_NAME.search(member.name)
                period = m.group(0).lower() if m else None
        else:
            raw = _read_whitespace(member, head)
            m = _PERIOD_IN_NAME.search(member.name)
            period = m.group(0).lower() if m else _stem(member.name)
        table, st = _to_frame_table(raw, member.label, location, period)
        tables.append(table)
        stats.add(st)
    frames = pd.concat(tables, ignore_index=True) if len(tables) > 1 else tables[0]
    return frames, stats


def _stem(name: str) -> str:
    stem = name
    for ext in (".txt", ".csv"):
        if stem.lower().endswith(ext):
            stem = stem[: -len(ext)]
    return stem


def combine(tables: list[pd.DataFrame], labels: list[str]) -> pd.DataFrame:
    """Concatenate frame tables of several files, rejecting (vehicle, frame) clashes."""
    if len(tables) == 1:
        out = tables[0]
    else:
        out = pd.concat(tables, ignore_index=True)
        out = out.sort_values(["period", "vehicle_id", "frame"], kind="stable", ignore_index=True)
        key = out[["period", "vehicle_id", "frame"]]
        dup = key.duplicated().to_numpy()
        if dup.any():
            i = int(np.flatnonzero(dup)[0])
            raise IngestError(
                " + ".join(labels),
                f"the files overlap: vehicle {out['vehicle_id'].iat[i]} "
                f"frame {out['frame'].iat[i]} of period {out['period'].iat[i]} appears twice",
            )
    for col in ("location", "period"):
        out[col] = out[col].astype("category")
    return out
