"""Builders for small NGSIM files whose every value is known by construction."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from trafficval.config import FEET_TO_M, Config, load_config
from trafficval.ingest import CSV_COLUMNS, WHITESPACE_COLUMNS

# the clock origin of the real 08:05-08:20 US-101 period (Global_Time - 100 ms * Frame_ID)
GLOBAL_TIME_ORIGIN_MS = 1118847842000

LITERAL: tuple[str, ...] = (
    "ingest.censor_edges=false",
    "ingest.kinematics='raw'",
    "spaces.stable_mps=0.1",
)
"""``--set`` overrides for the literal procedure on hand-made tracks: no censored edge
slots (a lone vehicle's steps are used, its empty slots absent), the file's own
speeds (exact by construction here) and the authors' 0.1 m/s stable band. The
defaults (trafficval/defaults.toml) differ on purpose, for real NGSIM data."""


def literal_config(*overrides: str) -> Config:
    """The config of :data:`LITERAL`, plus ``overrides`` (later wins)."""
    config, _ = load_config(overrides=[*LITERAL, *overrides])
    return config


def literal_flags() -> list[str]:
    """:data:`LITERAL` as command-line flags: ``--set KEY=VALUE`` for each."""
    return [arg for o in LITERAL for arg in ("--set", o)]


@dataclass
class Track:
    """A vehicle moving with constant acceleration from ``frames[0]``, in SI units."""

    vehicle_id: int
    frames: Sequence[int]
    lane: int | Sequence[int]
    y0_m: float
    v0_mps: float
    a_mps2: float = 0.0
    length_m: float = 4.5


def raw_table(tracks: Sequence[Track]) -> pd.DataFrame:
    """The 18 FHWA columns, in feet, for ``tracks`` (Preceding/headways left at 0)."""
    parts = []
    for tr in tracks:
        f = np.asarray(tr.frames, dtype=np.int64)
        t = (f - f[0]) * 0.1
        lane = np.broadcast_to(np.asarray(tr.lane), f.shape)
        y = tr.y0_m + tr.v0_mps * t + 0.5 * tr.a_mps2 * t * t
        v = tr.v0_mps + tr.a_mps2 * t
        parts.append(
            pd.DataFrame(
                {
                    "Vehicle_ID": tr.vehicle_id,
                    "Frame_ID": f,
                    "Total_Frames": f.size,
                    "Global_Time": GLOBAL_TIME_ORIGIN_MS + 100 * f,
                    "Local_X": 6.0 + 12.0 * (lane - 1),
                    "Local_Y": y / FEET_TO_M,
                    "Global_X": 0.0,
                    "Global_Y": 0.0,
                    "v_Length": tr.length_m / FEET_TO_M,
                    "v_Width": 6.0,
                    "v_Class": 2,
                    "v_Vel": v / FEET_TO_M,
                    "v_Acc": np.full(f.size, tr.a_mps2 / FEET_TO_M),
                    "Lane_ID": lane,
                    "Preceding": 0,
                    "Following": 0,
                    "Space_Headway": 0.0,
                    "Time_Headway": 0.0,
                }
            )
        )
    return pd.concat(parts, ignore_index=True)[list(WHITESPACE_COLUMNS)]


def write_whitespace(raw: pd.DataFrame, path: Path) -> Path:
    """FHWA layout: no header, space separated, full float precision."""
    with open(path, "w") as fh:
        for row in raw.itertuples(index=False):
            fh.write(" ".join(repr(float(x)) if isinstance(x, float) else str(x) for x in row))
            fh.write("\n")
    return path


def write_dot_csv(
    raw: pd.DataFrame, path: Path, *, location: str = "us-101", seed: int = 0,
    extra_location: str | None = "i-80",
) -> Path:  # fmt: skip
    """data.transportation.gov layout: BOM, header with v_length, quoted thousands, shuffled."""
    df = raw.copy()
    for col in ("O_Zone", "D_Zone", "Int_ID", "Section_ID", "Direction", "Movement"):
        df[col] = 0
    df["Location"] = location
    if extra_location:
        other = df.copy()
        other["Location"] = extra_location
        df = pd.concat([df, other], ignore_index=True)
    df = df[list(CSV_COLUMNS)].rename(columns={"v_Length": "v_length"})
    df = df.sample(frac=1.0, random_state=seed).reset_index(drop=True)
    df["Total_Frames"] = [f'"{n + 1000:,}"' for n in df["Total_Frames"]]
    lines = [",".join(df.columns)]
    for row in df.itertuples(index=False):
        lines.append(",".join(repr(x) if isinstance(x, float) else str(x) for x in row))
    path.write_bytes(b"\xef\xbb\xbf" + ("\n".join(lines) + "\n").encode())
    return path
