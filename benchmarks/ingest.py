"""Ingest benchmark: full-size synthetic US-101 files, bare parse vs ``trafficval ingest``.

Run: ``python benchmarks/ingest.py [--scale 1.0] [--keep DIR]``. It writes three
synthetic FHWA whitespace files the size of the three US-101 periods (about 4.8
million rows, 6,000 vehicles, 175 vehicles per frame, 3 x 15 min at 10 Hz) and a
data.transportation.gov-style CSV copy, then measures in the same run:

(a) a bare parse with the fastest plain reader for the layout (pandas
    ``read_csv(sep=r"\\s+")`` for the whitespace files, ``pyarrow.csv.read_csv``
    for the CSV), and
(b) ``trafficval ingest`` end to end to the decision-step table (a fresh cache),
    then again from the cache, each in a subprocess whose peak memory is read.

Each measurement is repeated ``--repeat`` times (default 3), the readers alternating,
and the medians are reported with the range of the per-round ratios: on a shared
2-core machine one run of the same command varies by 20 % or more.

Targets: (b)/(a) <= 2.0, cached <= 0.5 x (a), peak memory <= 4 GB.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

FT = 1 / 0.3048
PERIODS = ("0750am-0805am", "0805am-0820am", "0820am-0835am")
ORIGINS_MS = (1118846980000, 1118847842000, 1118848757000)


def synth_period(rng: np.random.Generator, n_veh: int, n_frames: int, id0: int) -> pa.Table:
    """Vehicles crossing a 640 m section at about 8 m/s, entering evenly in time.

    The tracks are physically consistent, as NGSIM's are (the ingest checks it): the
    vehicles of a lane share the lane's speed profile (a random walk), so they keep
    their spacing (about 2.2 s, 18 m); positions integrate the speeds and v_Acc is the
    speed change over the frame. 5% change lane half-way.
    """
    dur = np.maximum(rng.normal(800, 150, n_veh).astype(np.int64), 200)
    lane0 = rng.integers(1, 6, n_veh)
    start = np.empty(n_veh, dtype=np.int64)
    for ln in range(1, 6):  # evenly spaced entries per lane (5 iterations, not per row)
        idx = np.flatnonzero(lane0 == ln)
        start[idx] = np.linspace(0, n_frames - 200, idx.size, endpoint=False).astype(np.int64)
    dur = np.minimum(dur, n_frames - start)
    veh = np.repeat(np.arange(n_veh), dur)
    k = np.arange(veh.size) - np.repeat(np.cumsum(dur) - dur, dur)
    frame = start[veh] + k
    # per lane and frame: speed (m/s) as a clipped random walk, and its integral (m)
    dv = rng.normal(0.0, 0.06, (6, n_frames))  # speed change per frame (m/s)
    v_lane = np.clip(8.0 + np.cumsum(dv, axis=1), 3.0, 20.0)
    y_lane = np.cumsum(v_lane * 0.1, axis=1)
    acc_lane = np.diff(v_lane, axis=1, prepend=v_lane[:, :1]) / 0.1  # m/s^2
    v = v_lane[lane0[veh], frame]
    acc = acc_lane[lane0[veh], frame]
    y = y_lane[lane0[veh], frame] - y_lane[lane0, start][veh] + 1.0
    change = (k > dur[veh] // 2) & (rng.random(n_veh) < 0.05)[veh]
    lane = np.clip(lane0[veh] + change * rng.choice([-1, 1], n_veh)[veh], 1, 5)
    ramp = rng.random(n_veh) < 0.05
    lane = np.where(ramp[veh] & (k < 100), 7, lane)
    n = veh.size
    cols = {
        "Vehicle_ID": (veh + id0).astype(np.int64),
        "Frame_ID": frame.astype(np.int64),
        "Total_Frames": dur[veh].astype(np.int64),
        "Global_Time": ORIGINS_MS[0] + 100 * frame,
        "Local_X": np.round((lane - 0.5) * 12.0, 3),
        "Local_Y": np.round(y * FT, 3),
        "Global_X": np.round(6451000 + y * FT, 3),
        "Global_Y": np.round(1873000 + y * FT, 3),
        "v_Length": np.round(rng.uniform(12, 20, n_veh)[veh], 1),
        "v_Width": np.full(n, 6.5),
        "v_Class": np.full(n, 2, dtype=np.int64),
        "v_Vel": np.round(v * FT, 2),
        "v_Acc": np.round(acc * FT, 2),
        "Lane_ID": lane.astype(np.int64),
        "Preceding": np.zeros(n, dtype=np.int64),
        "Following": np.zeros(n, dtype=np.int64),
        "Space_Headway": np.zeros(n),
        "Time_Headway": np.zeros(n),
    }
    return pa.table(cols)


def write_files(folder: Path, scale: float, seed: int = 101) -> tuple[list[Path], Path]:
    rng = np.random.default_rng(seed)
    paths = []
    tables = []
    for i, period in enumerate(PERIODS):
        t = synth_period(rng, int(2000 * scale), 9000, id0=1 + 4000 * i)
        t = t.set_column(3, "Global_Time", pa.array(ORIGINS_MS[i] + 100 * t["Frame_ID"].to_numpy()))
        p = folder / f"trajectories-{period}.txt"
        opts = pacsv.WriteOptions(include_header=False, delimiter=" ", quoting_style="none")
        pacsv.write_csv(t, p, write_options=opts)
        paths.append(p)
        tables.append(t)
    # the CSV export: header, Location column (all periods in one file)
    # the CSV export as data.transportation.gov writes it: one file for all periods, a
    # byte-order mark, lower-case v_length, quoted thousands ("1,156"), a Location column
    full = pa.concat_tables(tables)
    frames_text = np.char.mod("%d", full["Total_Frames"].to_numpy())
    thousands = np.where(
        full["Total_Frames"].to_numpy() >= 1000,
        np.char.add(np.char.add(np.char.mod("%d", full["Total_Frames"].to_numpy() // 1000), ","),
                    np.char.zfill(np.char.mod("%d", full["Total_Frames"].to_numpy() % 1000), 3)),
        frames_text,
    )  # fmt: skip
    full = full.set_column(2, "Total_Frames", pa.array(thousands.astype(str)))
    full = full.rename_columns([c if c != "v_Length" else "v_length" for c in full.column_names])
    full = full.append_column("Location", pa.array(["us-101"] * full.num_rows))
    csv = folder / "ngsim_us101.csv"
    with open(csv, "wb") as fh:
        fh.write(b"\xef\xbb\xbf")
        pacsv.write_csv(full, fh)
    return paths, csv


PEAK = """
import atexit, resource
atexit.register(lambda: print("PEAK_KB", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss))
"""


def timed_child(args: list[str]) -> tuple[float, float]:
    """Wall time and peak RSS (GB) of a child process running ``args[0]`` as a script."""
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", PEAK + args[0], *args[1:]], check=True, capture_output=True,
        text=True,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    kb = [int(line.split()[1]) for line in done.stdout.splitlines() if line.startswith("PEAK_KB")]
    return wall, kb[-1] / 1024**2


BARE_WS = """
import sys, pandas as pd
for p in sys.argv[1:]:
    pd.read_csv(p, sep=r"\\s+", header=None, engine="c")
"""
BARE_CSV = """
import sys, pyarrow.csv as c
c.read_csv(sys.argv[1])
"""
INGEST = """
import sys
from trafficval.cli import main
sys.exit(main(["ingest", *sys.argv[1:]]))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=1.0, help="fraction of the full size")
    ap.add_argument(
        "--repeat",
        type=int,
        default=3,
        help="rounds (medians are reported; a shared 2-core machine varies ~20%%)",
    )
    ap.add_argument(
        "--keep",
        default=None,
        help="folder to write the files into (kept; reused if already there)",
    )
    args = ap.parse_args()
    folder = Path(args.keep or tempfile.mkdtemp(prefix="tv-bench-"))
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    paths = [folder / f"trajectories-{p}.txt" for p in PERIODS]
    csv = folder / "ngsim_us101.csv"
    if args.keep and all(p.exists() for p in [*paths, csv]):
        print(f"reusing the synthetic files in {folder}")
    else:
        paths, csv = write_files(folder, args.scale)
        print(f"wrote synthetic files in {time.perf_counter() - t0:.1f} s to {folder}")
    for old in folder.glob("cache-*"):  # every run measures a fresh cache
        shutil.rmtree(old)
    rows = sum(1 for p in paths for _ in open(p, "rb"))
    sizes = sum(p.stat().st_size for p in paths) / 1e6
    print(f"{rows:,} rows in {len(paths)} whitespace files ({sizes:.0f} MB)\n")

    ws = [str(p) for p in paths]
    inputs = (("whitespace (3 files)", ws, BARE_WS), ("CSV export", [str(csv)], BARE_CSV))
    runs: dict[str, list[tuple[float, float, float, float]]] = {label: [] for label, *_ in inputs}
    for r in range(args.repeat):  # rounds alternate the readers: a slow spell hits all
        for label, files, bare_script in inputs:
            bare, _ = timed_child([bare_script, *files])
            cache = folder / f"cache-{r}-{'ws' if files is ws else 'csv'}"
            out = folder / "steps.parquet"
            common = [*files, "--out", str(out), "--quiet", "--cache-dir", str(cache)]
            cold, cold_mem = timed_child([INGEST, *common])
            warm, warm_mem = timed_child([INGEST, *common])
            runs[label].append((bare, cold, warm, max(cold_mem, warm_mem)))
            shutil.rmtree(cache)

    head = f"{'input':<22}{'(a) bare s':>11}{'(b) ingest s':>13}{'(b)/(a)':>9}"
    head += f"{'rounds':>13}{'cached s':>10}{'cached/(a)':>11}{'peak GB':>9}"
    print(f"medians of {args.repeat} rounds (rounds: the (b)/(a) of each round, min-max)")
    print(head)
    print("-" * len(head))
    for label, rows in runs.items():
        a = np.array(rows)
        bare, cold, warm = (float(np.median(a[:, k])) for k in range(3))
        each = a[:, 1] / a[:, 0]
        spread = f"{each.min():.2f}-{each.max():.2f}"
        print(f"{label:<22}{bare:>11.2f}{cold:>13.2f}{cold / bare:>9.2f}{spread:>13}"
              f"{warm:>10.2f}{warm / bare:>11.2f}{a[:, 3].max():>9.2f}")  # fmt: skip
    print("\ntargets: (b)/(a) <= 2.0, cached/(a) <= 0.5, peak <= 4 GB")


if __name__ == "__main__":
    main()
