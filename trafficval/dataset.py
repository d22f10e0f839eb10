"""NGSIM files to a decision-step table, with a content-addressed Parquet cache.

Parsing a full US-101 period takes seconds; a second ingest of the same bytes
should not. Each source file's frame table is cached under the BLAKE2b-256 of the
file's content (so a renamed copy hits, an edited file misses), and the
decision-step table under the hashes of all inputs plus the ``spaces``/``ingest``
settings and the trafficval version (so a changed threshold recomputes).
The cache lives in ``$TRAFFICVAL_CACHE`` or ``~/.cache/trafficval``; it is safe
to delete at any time.

Hashing costs time too (BLAKE2b, at ~290 MB/s on a 2 GHz core, twice SHA-256 on
a CPU without SHA instructions, still takes 1.7 s for a full export), so

* the digest of a file is remembered in the cache (``digests.json``) by its
  device, inode, size and modification/change times, as git's index does; an
  entry is only trusted if the file was older than :data:`RACY_S` when it was
  hashed and unchanged while it was, so an edit can never be mistaken for the old
  content;
* when no cached frame table could match (the cache holds none for the
  location), a file is parsed at once while its digest is computed beside it,
  instead of after it.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa

from trafficval import __version__
from trafficval.artifacts import (
    atomic_path,
    file_blake2b,
    provenance,
    read_parquet,
    write_parquet,
    write_text_atomic,
)
from trafficval.config import Config
from trafficval.ingest import PARSE_THREADS, IngestError, ReadStats, combine, read_source
from trafficval.steps import StepStats, decision_steps, decision_steps_by_period, stack_steps

CACHE_FORMAT = 2  # bump when the frame-table layout or the content digest changes
RACY_S = 2.0
"""A file modified less than this many seconds before it was hashed is not remembered."""
FRAMES_PARQUET: dict[str, Any] = {
    "compression": "snappy",
    "write_statistics": False,
    "dictionary_numeric": False,
}
"""Frame-cache encoding: a private, read-back-whole file, so fast beats small (no
dictionaries for the numeric columns, no statistics): about half the CPU of lz4 with
dictionaries, which matters because the write runs beside the step computation."""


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


class DigestMemo:
    """BLAKE2b-256 of files remembered by (device, inode, size, mtime, ctime) in the cache.

    ``lookup`` returns a digest only if the file's stat still matches the one it
    was hashed with; ``hash`` computes a digest and remembers it unless the file is
    racy (modified within :data:`RACY_S` of hashing) or changed while hashed;
    ``save`` writes the memo atomically (a lost update only costs a re-hash).
    """

    def __init__(self, cache_dir: Path) -> None:
        self.path = cache_dir / "digests.json"
        self._entries: dict[str, dict[str, Any]] = {}
        self._changed = False
        try:
            loaded = json.loads(self.path.read_text())
            if isinstance(loaded, dict):
                self._entries = loaded
        except (OSError, ValueError):
            pass

    @staticmethod
    def _stat(path: Path) -> tuple[str, list[int]]:
        st = os.stat(path)
        return f"{st.st_dev}:{st.st_ino}", [st.st_size, st.st_mtime_ns, st.st_ctime_ns]

    def lookup(self, path: str | Path) -> str | None:
        key, sig = self._stat(Path(path))
        entry = self._entries.get(key)
        if isinstance(entry, dict) and entry.get("stat") == sig:
            digest = entry.get("blake2b")
            return digest if isinstance(digest, str) else None
        return None

    def hash(self, path: str | Path) -> str:
        p = Path(path)
        start_ns = time.time_ns()
        key, sig = self._stat(p)
        digest = file_blake2b(p)
        if self._stat(p) == (key, sig) and start_ns - sig[1] > RACY_S * 1e9:
            self._entries[key] = {"stat": sig, "blake2b": digest}
            self._changed = True
        return digest

    def save(self) -> None:
        if self._changed:
            write_text_atomic(self.path, json.dumps(self._entries))
            self._changed = False


def _frames_cache_path(cache_dir: Path, digest: str, location: str) -> Path:
    return cache_dir / f"frames-{digest[:32]}-{location}-v{CACHE_FORMAT}.parquet"


def _write_frames(
    frames: pd.DataFrame, stats: ReadStats, cache_dir: Path, location: str, digest: Any
) -> None:
    """Write a frame-cache entry; ``digest`` may be a future still being computed.

    A cache that cannot be written (disk full, permissions) costs speed, not the
    result: it is reported as a warning.
    """
    try:
        d = digest.result() if isinstance(digest, Future) else digest
        meta = {"read_stats": asdict(stats), "blake2b": d}
        write_parquet(frames, _frames_cache_path(cache_dir, d, location), meta, **FRAMES_PARQUET)
    except (OSError, ValueError, pa.ArrowException) as exc:
        warnings.warn(f"{cache_dir}: could not write a frame-cache entry ({exc})", stacklevel=1)


def _write_steps_cache(
    steps: pd.DataFrame, path: Path, meta: dict[str, Any], written: str | Path | None = None
) -> None:
    """The step-cache entry: a copy of ``written`` (the same table and metadata) if given."""
    try:
        if written is None:
            write_parquet(steps, path, meta)
        else:
            with atomic_path(path) as tmp:
                shutil.copyfile(written, tmp)
    except (OSError, ValueError, pa.ArrowException) as exc:
        warnings.warn(f"{path}: could not write the step-cache entry ({exc})", stacklevel=1)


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
    digest = digest or file_blake2b(p)
    cached = None
    if cache_dir is not None:
        cached = _frames_cache_path(cache_dir, digest, location)
        if cached.exists():
            try:
                frames, meta = read_parquet(cached)
                stats = ReadStats(**meta["read_stats"])
                return frames, stats, True
            except (ValueError, KeyError, TypeError, OSError):
                cached.unlink(missing_ok=True)  # a damaged cache entry is just recomputed
    frames, stats = read_source(p, location=location)
    if cache_dir is not None:
        if writer is None:
            _write_frames(frames, stats, cache_dir, location, digest)
        else:
            writer.submit(_write_frames, frames, stats, cache_dir, location, digest)
    return frames, stats, False


def build_steps(
    paths: Sequence[str | Path],
    config: Config,
    *,
    cache_dir: Path | None = None,
    use_cache: bool | None = None,
    on_file: Callable[[str], None] | None = None,
    out: str | Path | None = None,
) -> tuple[pd.DataFrame, dict[str, Any], IngestSummary]:
    """Decision-step table of NGSIM files, its metadata and the ingest summary.

    This is what ``trafficval ingest`` runs; the returned metadata (config,
    inputs with their BLAKE2b-256, counts, version) is what the output file records.
    With ``out`` the table is also written there (:func:`write_steps`), while the
    cache entries are being written beside it.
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
    memo = DigestMemo(cdir) if cdir is not None else None
    known = [memo.lookup(p) if memo is not None else None for p in paths]

    def steps_cache_of(digests: list[str]) -> Path | None:
        parts = [sorted(digests), location, config.digest("spaces", "ingest"), __version__]
        key = hashlib.sha256(json.dumps([*parts, CACHE_FORMAT]).encode()).hexdigest()[:32]
        return None if cdir is None else cdir / f"steps-{key}.parquet"

    # a file may be parsed while it is hashed only if no cached frame table could
    # be its own; otherwise the digest comes first (a hit skips the parse)
    speculate = cdir is None or not any(cdir.glob(f"frames-*-{location}-v{CACHE_FORMAT}.parquet"))
    hasher = ThreadPoolExecutor(PARSE_THREADS)
    try:
        futures: list[Future[str]] = []
        for p, d in zip(paths, known, strict=True):
            if d is None:
                futures.append(hasher.submit(memo.hash if memo is not None else file_blake2b, p))
            else:
                done: Future[str] = Future()
                done.set_result(d)
                futures.append(done)
        if not speculate:
            digests = [f.result() for f in futures]
            summary.files = _inputs(paths, digests)
            cached = _steps_cache_hit(steps_cache_of(digests), summary, t0)
            if cached is not None:
                if out is not None:
                    write_steps(cached[0], cached[1], out)
                return cached

        tables, labels, hits = [], [], 0
        stats = ReadStats()
        per_file: list[tuple[pd.DataFrame, StepStats]] = []
        with (
            ThreadPoolExecutor(1) as writer,
            ThreadPoolExecutor(PARSE_THREADS) as pool,
            ThreadPoolExecutor(PARSE_THREADS) as blocks,
        ):

            def load(i: int) -> tuple[pd.DataFrame, ReadStats, bool, Any]:
                if speculate:
                    frames, st = read_source(paths[i], location=location)
                    hit = False
                    if cdir is not None:
                        writer.submit(_write_frames, frames, st, cdir, location, futures[i])
                else:
                    frames, st, hit = load_frames(
                        paths[i], location=location, cache_dir=cdir,
                        digest=futures[i].result(), writer=writer,
                    )  # fmt: skip
                # the file's own decision steps (per period, as two workers can), while
                # the other worker parses the next file
                return frames, st, hit, decision_steps_by_period(frames, config, blocks)

            for p, (frames, st, hit, result) in zip(
                paths, pool.map(load, range(len(paths))), strict=True
            ):
                if on_file is not None:
                    on_file(Path(p).name)
                hits += hit
                tables.append(frames)
                labels.append(str(p))
                stats.add(st)
                per_file.append(result)
            digests = [f.result() for f in futures]
            summary.files = _inputs(paths, digests)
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
            steps_cache = steps_cache_of(digests)
            if out is not None:
                write_steps(steps, meta, out)
            if steps_cache is not None:  # the same bytes: a copy, not a second encoding
                writer.submit(_write_steps_cache, steps, steps_cache, meta, out)
            if memo is not None:
                memo.save()
        return steps, meta, summary
    finally:
        hasher.shutdown(wait=True)


def _inputs(paths: Sequence[str | Path], digests: Sequence[str]) -> list[dict[str, str]]:
    """The inputs as the summary and the provenance record them."""
    return [{"name": Path(p).name, "blake2b": d} for p, d in zip(paths, digests, strict=True)]


def _steps_cache_hit(
    steps_cache: Path | None, summary: IngestSummary, t0: float
) -> tuple[pd.DataFrame, dict[str, Any], IngestSummary] | None:
    """The cached step table of these inputs and settings, or None (a damaged one is dropped)."""
    if steps_cache is None or not steps_cache.exists():
        return None
    try:
        steps, meta = read_parquet(steps_cache)
        for k, v in meta["summary"].items():
            if k not in ("cache", "wall_time_s", "files"):
                setattr(summary, k, v)
        summary.cache = f"hit ({steps_cache.name})"
        summary.wall_time_s = time.perf_counter() - t0
        return steps, {**meta, "summary": asdict(summary)}, summary
    except (ValueError, KeyError, TypeError, OSError):
        steps_cache.unlink(missing_ok=True)
        return None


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
    return stack_steps([r[0] for r in results]), [r[1] for r in results]


def _fill(summary: IngestSummary, rs: ReadStats, step_stats: list[StepStats]) -> None:
    summary.rows_read = rs.rows_read
    summary.rows_other_locations = rs.rows_other_locations
    summary.v_acc_clipped = rs.v_acc_clipped
    summary.frame_gaps = rs.frame_gaps
    total = StepStats()
    for st in step_stats:
        total.add(st)
    summary.frame_rows = total.frame_rows
    summary.vehicles = total.vehicles
    summary.frames = total.frames
    summary.decision_steps = total.decision_steps
    summary.drivers = total.drivers
    summary.excluded = total.excluded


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
