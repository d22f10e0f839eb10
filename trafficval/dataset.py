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

Integrity: every cache entry has a sidecar ``<entry>.blake2b`` with the BLAKE2b-256
and size of its bytes, written after the entry; an entry is used only if its bytes
match (a damaged or half-written one is a miss: recomputed, with one warning). Entry
names are built from validated parts only (hex digests, a slug of the location), so
nothing read from ``digests.json`` or given as ``--location`` can name a file outside
the cache folder. Keys hold the trafficval version *and* a digest of its source
(:func:`~trafficval.artifacts.code_digest`), and the input file names (the FHWA
layout takes the study period from the name), so a hit is exactly what a fresh
ingest would give; its provenance is the current run's, not the cached run's. A
cache folder that cannot be written costs speed only (one warning).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import pandas as pd
import pyarrow as pa

from trafficval import __version__, artifacts
from trafficval.artifacts import (
    atomic_path,
    check_output_file,
    code_digest,
    file_blake2b,
    is_hex256,
    provenance,
    read_parquet,
    write_parquet,
    write_text_atomic,
)
from trafficval.config import Config
from trafficval.ingest import PARSE_THREADS, IngestError, ReadStats, combine, read_source
from trafficval.steps import StepStats, decision_steps, decision_steps_by_period, stack_steps

CACHE_FORMAT = 3  # bump when the frame-table layout or the content digest changes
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


_SLUG = re.compile(r"[a-z0-9][a-z0-9._-]{0,63}")
_warned: set[str] = set()


def _warn_once(key: str, message: str) -> None:
    """One warning per problem and process (a damaged cache is not news on every file)."""
    if key not in _warned:
        _warned.add(key)
        warnings.warn(message, stacklevel=3)


def _location_slug(location: str) -> str:
    """The location as a file-name part: itself when it is a plain slug, else a digest.

    ``--location ../../x`` must not become a path: anything but ``[a-z0-9._-]`` (and a
    leading dot or dash) is replaced by its hash.
    """
    if _SLUG.fullmatch(location) and ".." not in location:
        return location
    return "h" + hashlib.sha256(location.encode()).hexdigest()[:16]


def _inside(cache_dir: Path, name: str) -> Path:
    """``cache_dir / name``, checked to be a direct child (a defence beside the slugs)."""
    path = cache_dir / name
    if path.parent != cache_dir or name.startswith("."):
        raise ValueError(f"cache entry name {name!r} would leave {cache_dir}")
    return path


def _sidecar(entry: Path) -> Path:
    return entry.with_name(entry.name + ".blake2b")


def seal(entry: Path) -> None:
    """Record the entry's BLAKE2b-256 and size beside it (written after the entry)."""
    st = entry.stat()
    # through the module: ``file_blake2b`` here names the inputs' digest, which a cache
    # hit must not compute (tests replace it to prove that)
    write_text_atomic(_sidecar(entry), f"{artifacts.file_blake2b(entry)} {st.st_size}\n")


def verified(entry: Path) -> bool:
    """Whether a cache entry exists with its seal and its bytes match the seal.

    A mismatch (a flipped byte, a truncated or replaced file, a missing seal) removes
    the entry and warns once: the caller recomputes.
    """
    if not entry.exists():
        return False
    problem = None
    try:
        recorded = _sidecar(entry).read_text(encoding="ascii").split()
        if len(recorded) != 2 or not is_hex256(recorded[0]):
            problem = "its checksum file is damaged"
        elif entry.stat().st_size != int(recorded[1]):
            problem = "its size differs from the recorded one (truncated or replaced)"
        elif artifacts.file_blake2b(entry) != recorded[0]:
            problem = "its bytes differ from the recorded checksum"
    except FileNotFoundError:
        problem = "it has no checksum file (an interrupted write?)"
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        problem = f"its checksum cannot be read ({exc})"
    if problem is None:
        return True
    _warn_once(str(entry), f"{entry}: damaged cache entry ({problem}); recomputing it")
    for p in (entry, _sidecar(entry)):
        try:
            p.unlink(missing_ok=True)
        except OSError:
            pass
    return False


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
    position_jumps: int = 0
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
            ("position jumps kept (track continues)", f"{self.position_jumps:,}"),
            ("cache", self.cache),
            ("wall time", f"{self.wall_time_s:.2f} s"),
        ]
        return out


class StepTable(NamedTuple):
    """What :func:`build_steps` returns: the decision-step table, its metadata, the summary.

    A tuple, so ``steps, meta, summary = build_steps(...)`` unpacks it; ``table`` is the
    DataFrame (one row per driver per decision step), ``meta`` what the step file records
    (settings, inputs with their digests, counts, version).
    """

    table: pd.DataFrame
    meta: dict[str, Any]
    summary: IngestSummary

    def __repr__(self) -> str:
        files = ", ".join(f["name"] for f in self.summary.files) or "-"
        return (
            f"StepTable({self.summary.decision_steps:,} decision steps of "
            f"{self.summary.drivers:,} drivers from {files})"
        )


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
            # only a well-formed digest: it becomes part of cache file names
            return digest if isinstance(digest, str) and is_hex256(digest) else None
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
            try:
                write_text_atomic(self.path, json.dumps(self._entries))
            except OSError as exc:
                _warn_once(f"write:{self.path.parent}", _unwritable(self.path.parent, exc))
            self._changed = False


def _unwritable(cache_dir: Path, exc: BaseException) -> str:
    reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
    return f"{cache_dir}: cache folder cannot be written ({reason}); working without it"


def _name_key(path: str | Path) -> str:
    """The part of a file's name the ingest reads (the FHWA study period), hashed."""
    return hashlib.sha256(Path(path).name.encode()).hexdigest()[:12]


def _frames_cache_path(cache_dir: Path, digest: str, location: str, path: str | Path) -> Path:
    """The frame-cache entry of a file: its content, its name, the location, the code."""
    if not is_hex256(digest):
        raise ValueError(f"not a BLAKE2b-256 hex digest: {digest!r}")
    return _inside(cache_dir, f"frames-{digest[:32]}-{_name_key(path)}{_frames_suffix(location)}")


def _frames_suffix(location: str) -> str:
    """The end of every frame-cache name of ``location`` and this code (a glob finds them)."""
    return f"-{_location_slug(location)}-{code_digest()[:12]}-v{CACHE_FORMAT}.parquet"


def _write_frames(
    frames: pd.DataFrame,
    stats: ReadStats,
    cache_dir: Path,
    location: str,
    digest: Any,
    path: str | Path,
) -> None:
    """Write a frame-cache entry; ``digest`` may be a future still being computed.

    A cache that cannot be written (disk full, permissions) costs speed, not the
    result: it is reported as a warning.
    """
    try:
        d = digest.result() if isinstance(digest, Future) else digest
        meta = {"read_stats": asdict(stats), "blake2b": d}
        entry = _frames_cache_path(cache_dir, d, location, path)
        write_parquet(frames, entry, meta, **FRAMES_PARQUET)
        seal(entry)
    except (OSError, ValueError, pa.ArrowException) as exc:
        _warn_once(f"write:{cache_dir}", _unwritable(cache_dir, exc))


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
        seal(path)
    except (OSError, ValueError, pa.ArrowException) as exc:
        _warn_once(f"write:{path.parent}", _unwritable(path.parent, exc))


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
        cached = _frames_cache_path(cache_dir, digest, location, p)
        if verified(cached):
            try:
                frames, meta = read_parquet(cached)
                stats = ReadStats(**meta["read_stats"])
                return frames, stats, True
            except (ValueError, KeyError, TypeError, OSError):
                cached.unlink(missing_ok=True)  # unreadable despite its seal: recomputed
    frames, stats = read_source(p, location=location)
    if cache_dir is not None:
        if writer is None:
            _write_frames(frames, stats, cache_dir, location, digest, p)
        else:
            writer.submit(_write_frames, frames, stats, cache_dir, location, digest, p)
    return frames, stats, False


def build_steps(
    paths: Sequence[str | Path],
    config: Config,
    *,
    cache_dir: Path | None = None,
    use_cache: bool | None = None,
    on_file: Callable[[str], None] | None = None,
    out: str | Path | None = None,
) -> StepTable:
    """Decision-step table of NGSIM files, its metadata and the ingest summary.

    This is what ``trafficval ingest`` runs; the returned metadata (config,
    inputs with their BLAKE2b-256, counts, version) is what the output file records.
    With ``out`` the table is also written there (:func:`write_steps`), while the
    cache entries are being written beside it.
    """
    t0 = time.perf_counter()
    if not paths:
        raise ValueError("no input files given")
    if out is not None:
        check_output_file(out, inputs=paths, what="output")
    use = config.ingest.cache if use_cache is None else use_cache
    cdir = (cache_dir or default_cache_dir()) if use else None
    location = config.ingest.location.strip().lower()
    for p in paths:
        if not Path(p).is_file():
            raise IngestError(str(p), "file not found")
    if cdir is not None:
        try:
            cdir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            _warn_once(f"write:{cdir}", _unwritable(cdir, exc))
            cdir = None
    summary = IngestSummary(cache="off" if cdir is None else str(cdir))
    memo = DigestMemo(cdir) if cdir is not None else None
    known = [memo.lookup(p) if memo is not None else None for p in paths]

    def steps_cache_of(digests: list[str]) -> Path | None:
        files = sorted(zip(digests, (Path(p).name for p in paths), strict=True))
        parts = [files, location, config.digest("spaces", "ingest"), __version__, code_digest()]
        key = hashlib.sha256(json.dumps([*parts, CACHE_FORMAT]).encode()).hexdigest()[:32]
        return None if cdir is None else _inside(cdir, f"steps-{key}.parquet")

    # a file may be parsed while it is hashed only if no cached frame table could
    # be its own; otherwise the digest comes first (a hit skips the parse)
    speculate = cdir is None or not any(cdir.glob(f"frames-*{_frames_suffix(location)}"))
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
            cached = _steps_cache_hit(steps_cache_of(digests), summary, t0, config, location)
            if cached is not None:
                if out is not None:
                    write_steps(cached[0], cached[1], out)
                return StepTable(*cached)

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
                        writer.submit(
                            _write_frames, frames, st, cdir, location, futures[i], paths[i]
                        )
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
            summary.wall_time_s = time.perf_counter() - t0
            meta = _steps_meta(config, location, summary)
            steps_cache = steps_cache_of(digests)
            if out is not None:
                write_steps(steps, meta, out)
            if steps_cache is not None:  # the same bytes: a copy, not a second encoding
                writer.submit(_write_steps_cache, steps, steps_cache, meta, out)
            if memo is not None:
                memo.save()
        return StepTable(steps, meta, summary)
    finally:
        hasher.shutdown(wait=True)


def _inputs(paths: Sequence[str | Path], digests: Sequence[str]) -> list[dict[str, str]]:
    """The inputs as the summary and the provenance record them."""
    return [{"name": Path(p).name, "blake2b": d} for p, d in zip(paths, digests, strict=True)]


def _steps_cache_hit(
    steps_cache: Path | None, summary: IngestSummary, t0: float, config: Config, location: str
) -> tuple[pd.DataFrame, dict[str, Any], IngestSummary] | None:
    """The cached step table of these inputs and settings, or None (a damaged one is dropped).

    The table and the counts come from the cache; the provenance is this run's
    (its config, input names, time), as a fresh ingest would record it.
    """
    if steps_cache is None or not verified(steps_cache):
        return None
    try:
        steps, cached_meta = read_parquet(steps_cache)
        for k, v in cached_meta["summary"].items():
            if k not in ("cache", "wall_time_s", "files"):
                setattr(summary, k, v)
    except (ValueError, KeyError, TypeError, OSError):
        steps_cache.unlink(missing_ok=True)
        return None
    summary.cache = f"hit ({steps_cache.name})"
    summary.wall_time_s = time.perf_counter() - t0
    return steps, _steps_meta(config, location, summary), summary


def _steps_meta(config: Config, location: str, summary: IngestSummary) -> dict[str, Any]:
    """What a decision-step table records: this run's config, inputs and summary."""
    meta = provenance(
        kind="decision-steps", config=config.to_dict(), inputs=summary.files, location=location
    )
    meta["summary"] = asdict(summary)
    return meta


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
    # rows the reader left out (implausible excursions) first, then the steps' reasons
    summary.excluded = {**rs.excluded, **total.excluded}
    summary.position_jumps = rs.position_jumps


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
