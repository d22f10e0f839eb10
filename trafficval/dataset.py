"""NGSIM files to a decision-step table, with a content-addressed Parquet cache.

Parsing a full US-101 period takes seconds; a second ingest of the same bytes
should not. Each source file's frame table is cached under the SHA-256 of the
file's content (so a renamed copy hits, an edited file misses), and the
decision-step table under the hashes of all inputs plus the ``spaces``/``ingest``
settings and the trafficval version (so a changed threshold recomputes).
The cache lives in ``$TRAFFICVAL_CACHE`` or ``~/.cache/trafficval``; it is safe
to delete at any time.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from trafficval import __version__
from trafficval.artifacts import file_sha256, provenance, read_parquet, write_parquet
from trafficval.config import Config
from trafficval.ingest import PARSE_THREADS, IngestError, ReadStats, combine, read_source
from trafficval.steps import StepStats, decision_steps

CACHE_FORMAT = 1  # bump when the frame-table layout changes


def default_cache_dir() -> Path:
    env = os.environ.get("TRAFFICVAL_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "trafficval"


@dataclass
class IngestSummary:
    """Everything the ingest summary prints and the step table's metadata records."""

    files: list[dict[str, str]] = field(default_factory=list)
    rows_read: int = 0
    rows_other_locations: int = 0
    vehicles: int = 0
    frames: int = 0
    frame_rows: int = 0
    v_acc_clipped: int = 0
    frame_gaps: int = 0
    decision_steps: int = 0
    drivers: int = 0
    excluded: dict[str, int] = field(default_factory=dict)
    cache: str = "off"
    wall_time_s: float = 0.0

    def rows(self) -> list[tuple[str, Any]]:
        out: list[tuple[str, Any]] = [
            ("files", ", ".join(f["name"] for f in self.files)),
            ("rows read", f"{self.rows_read:,}"),
            ("rows of other locations", f"{self.rows_other_locations:,}"),
            ("vehicles", f"{self.vehicles:,}"),
            ("frames", f"{self.frames:,}"),
            ("decision steps", f"{self.decision_steps:,} ({self.drivers:,} drivers)"),
        ]
        out += [(f"  excluded: {k}", f"{v:,}") for k, v in self.excluded.items()]
        out += [
            ("v_Acc at the +-11.2 ft/s^2 clip", f"{self.v_acc_clipped:,} rows"),
            ("gaps in vehicles' frames", f"{self.frame_gaps:,}"),
            ("cache", self.cache),
            ("wall time", f"{self.wall_time_s:.2f} s"),
        ]
        return out


def load_frames(
    path: str | Path,
    *,
    location: str,
    cache_dir: Path | None,
    digest: str | None = None,
    writer: Executor | None = None,
) -> tuple[pd.DataFrame, ReadStats, bool]:
    """Frame table of one file, from the cache when its content was seen before.

    With ``writer``, a new cache entry is written in that executor (the Parquet
    writer releases the GIL, so it overlaps the decision-step computation).
    """
    p = Path(path)
    digest = digest or file_sha256(p)
    cached = None
    if cache_dir is not None:
        cached = cache_dir / f"frames-{digest[:32]}-{location}-v{CACHE_FORMAT}.parquet"
        if cached.exists():
            try:
                frames, meta = read_parquet(cached)
                stats = ReadStats(**meta["read_stats"])
                return frames, stats, True
            except (ValueError, KeyError, TypeError, OSError):
                cached.unlink(missing_ok=True)  # a damaged cache entry is just recomputed
    frames, stats = read_source(p, location=location)
    if cached is not None:
        meta = {"read_stats": asdict(stats), "sha256": digest}
        if writer is None:
            write_parquet(frames, cached, meta, compression="lz4")
        else:
            writer.submit(write_parquet, frames, cached, meta, compression="lz4")
    return frames, stats, False


def build_steps(
    paths: Sequence[str | Path],
    config: Config,
    *,
    cache_dir: Path | None = None,
    use_cache: bool | None = None,
    on_file: Callable[[str], None] | None = None,
) -> tuple[pd.DataFrame, dict[str, Any], IngestSummary]:
    """Decision-step table of NGSIM files, its metadata and the ingest summary.

    This is what ``trafficval ingest`` runs; the returned metadata (config,
    inputs with their SHA-256, counts, version) is what the output file records.
    """
    t0 = time.perf_counter()
    if not paths:
        raise ValueError("no input files given")
    use = config.ingest.cache if use_cache is None else use_cache
    cdir = (cache_dir or default_cache_dir()) if use else None
    location = config.ingest.location.strip().lower()
    summary = IngestSummary(cache="off" if cdir is None else str(cdir))
    for p in paths:
        if not Path(p).is_file():
            raise IngestError(str(p), "file not found")
    # files are hashed and parsed PARSE_THREADS at a time (hashlib and the C parser
    # release the GIL)
    with ThreadPoolExecutor(PARSE_THREADS) as pool:
        digests = list(pool.map(file_sha256, paths))
    summary.files = [
        {"name": Path(p).name, "sha256": d} for p, d in zip(paths, digests, strict=True)
    ]
    parts = [sorted(digests), location, config.digest("spaces", "ingest"), __version__]
    key = hashlib.sha256(json.dumps([*parts, CACHE_FORMAT]).encode()).hexdigest()[:32]
    steps_cache = None if cdir is None else cdir / f"steps-{key}.parquet"
    if steps_cache is not None and steps_cache.exists():
        try:
            steps, meta = read_parquet(steps_cache)
            for k, v in meta["summary"].items():
                if k not in ("cache", "wall_time_s", "files"):
                    setattr(summary, k, v)
            summary.cache = f"hit ({steps_cache.name})"
            summary.wall_time_s = time.perf_counter() - t0
            meta = {**meta, "summary": asdict(summary)}
            return steps, meta, summary
        except (ValueError, KeyError, TypeError, OSError):
            steps_cache.unlink(missing_ok=True)

    tables, labels, hits = [], [], 0
    stats = ReadStats()
    per_file: list[tuple[pd.DataFrame, StepStats]] = []
    with ThreadPoolExecutor(1) as writer, ThreadPoolExecutor(PARSE_THREADS) as pool:

        def load(job: tuple[str | Path, str]) -> tuple[pd.DataFrame, ReadStats, bool, Any]:
            frames, st, hit = load_frames(
                job[0], location=location, cache_dir=cdir, digest=job[1], writer=writer
            )
            # the file's own decision steps, while the other worker parses the next file
            return frames, st, hit, decision_steps(frames, config)

        jobs = zip(paths, digests, strict=True)
        for p, (frames, st, hit, result) in zip(paths, pool.map(load, jobs), strict=True):
            if on_file is not None:
                on_file(Path(p).name)
            hits += hit
            tables.append(frames)
            labels.append(str(p))
            stats.add(st)
            per_file.append(result)
    steps, step_stats = _steps_of(tables, labels, per_file, config)
    del tables
    _fill(summary, stats, step_stats)
    if cdir is not None:
        summary.cache = f"miss (frames cached for {hits}/{len(paths)} files)"
    meta = provenance(
        kind="decision-steps",
        config=config.to_dict(),
        inputs=summary.files,
        location=location,
    )
    summary.wall_time_s = time.perf_counter() - t0
    meta["summary"] = asdict(summary)
    if steps_cache is not None:
        write_parquet(steps, steps_cache, meta)
    return steps, meta, summary


def _steps_of(
    tables: list[pd.DataFrame],
    labels: list[str],
    per_file: list[tuple[pd.DataFrame, StepStats]],
    config: Config,
) -> tuple[pd.DataFrame, list[StepStats]]:
    """Decision steps of several files from their own step tables.

    Periods are independent (neighbours live in one frame of one period), so when
    the files share no period their step tables are simply stacked; files that
    share a period (two halves of one export, say) are combined and redone.
    """
    periods = [set(t["period"].unique()) for t in tables]
    results = per_file
    if sum(map(len, periods)) != len(set().union(*periods)):
        results = [decision_steps(combine(tables, labels), config)]
    steps = [r[0] for r in results]
    out = steps[0] if len(steps) == 1 else pd.concat(steps, ignore_index=True)
    return out, [r[1] for r in results]


def _fill(summary: IngestSummary, rs: ReadStats, step_stats: list[StepStats]) -> None:
    summary.rows_read = rs.rows_read
    summary.rows_other_locations = rs.rows_other_locations
    summary.v_acc_clipped = rs.v_acc_clipped
    summary.frame_gaps = rs.frame_gaps
    summary.frame_rows = sum(s.frame_rows for s in step_stats)
    summary.vehicles = sum(s.vehicles for s in step_stats)
    summary.frames = sum(s.frames for s in step_stats)
    summary.decision_steps = sum(s.decision_steps for s in step_stats)
    summary.drivers = sum(s.drivers for s in step_stats)
    summary.excluded = {k: sum(s.excluded[k] for s in step_stats) for k in step_stats[0].excluded}


def write_steps(steps: pd.DataFrame, meta: dict[str, Any], out: str | Path) -> None:
    """Write a decision-step table with its provenance (atomically)."""
    write_parquet(steps, out, meta)


def read_steps(path: str | Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Read a decision-step table written by :func:`write_steps`, checking its columns."""
    from trafficval.steps import STEP_COLUMNS

    steps, meta = read_parquet(path)
    missing = [c for c in STEP_COLUMNS if c not in steps.columns]
    if missing:
        raise ValueError(f"{path}: not a decision-step table (missing {', '.join(missing)})")
    return steps, meta
