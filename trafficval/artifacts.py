"""Artefacts on disk: atomic writes, Parquet with provenance, content hashes.

Every table trafficval writes carries, in its Parquet key-value metadata under
``trafficval``, the config, seed, inputs and version that made it, so a result
can always be traced back. Files are written to a temporary sibling and renamed,
so an interrupted or failed run never leaves a half-written artefact.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import platform
import re
import stat
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from trafficval import __version__

METADATA_KEY = b"trafficval"


class OutputError(ValueError):
    """An output path that would destroy data or cannot be one; one line naming it."""


def check_output_file(
    path: str | Path, *, inputs: Iterable[str | Path] = (), what: str = "output"
) -> Path:
    """Refuse an output file path that is an input, a folder or not a regular file.

    Every writer replaces its output by a rename, which would silently destroy an
    input given as ``--out`` (same path, a symbolic or a hard link: the same inode),
    or replace a device node or FIFO by a regular file. Checked before any work is
    done, so a mistyped command costs nothing.
    """
    p = Path(path)
    if p.exists():
        st = p.stat()
        if stat.S_ISDIR(st.st_mode):
            raise OutputError(f"{p}: {what} is a directory, expected a file name")
        if not stat.S_ISREG(st.st_mode):
            raise OutputError(
                f"{p}: {what} is not a regular file (a device, FIFO or socket); refusing to "
                "replace it"
            )
        _refuse_inputs(p, inputs, what)
    _check_writable(p.parent, p, what)
    return p


def check_output_dir(
    path: str | Path, *, inputs: Iterable[str | Path] = (), what: str = "output folder"
) -> Path:
    """Refuse an output folder that is a file (an input above all) or cannot be written."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        _refuse_inputs(p, inputs, what)
        raise OutputError(f"{p}: {what} exists and is not a folder")
    _check_writable(p, p, what)
    return p


def _refuse_inputs(p: Path, inputs: Iterable[str | Path], what: str) -> None:
    """``p`` (which exists) must not be any of ``inputs``: same path, link or inode."""
    for inp in inputs:
        q = Path(inp)
        if q.exists() and os.path.samefile(p, q):
            raise OutputError(f"{p}: {what} is the input {q}; refusing to overwrite it")


def _check_writable(start: Path, p: Path, what: str) -> None:
    """The nearest existing one of ``start`` and its ancestors must be a writable folder."""
    folder = start
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise OutputError(f"{p}: {what} lies under {folder}, which is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        if folder == p:
            raise OutputError(f"{p}: {what} is not writable")
        raise OutputError(f"{p}: {what} cannot be written ({folder} is not writable)")


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only on success.

    An existing ``path`` that is not a regular file (a folder, device or FIFO) is
    never replaced: :class:`OutputError`.
    """
    target = Path(path)
    if target.exists() and not target.is_file():
        raise OutputError(f"{target}: not a regular file; refusing to replace it")
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the usual permissions
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()  # read once: os.umask is process-wide, not safe to toggle in threads


def write_text_atomic(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


_HEX256 = re.compile(r"[0-9a-f]{64}")


def is_hex256(text: str) -> bool:
    """Whether ``text`` is a 256-bit digest in lower-case hex, as this module writes them.

    Digests read back from files (checksum lists, manifests, memos) go into file
    names and comparisons: anything else there is damage or forgery.
    """
    return _HEX256.fullmatch(text) is not None


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes (what results and reports key their inputs by)."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def file_blake2b(path: str | Path) -> str:
    """Hex BLAKE2b-256 of a file's bytes (``b2sum -l 256``): the NGSIM input digest.

    NGSIM files are hundreds of MB; BLAKE2b runs at ~290 MB/s on a 2 GHz core
    without SHA instructions, twice SHA-256 (~140 MB/s there), and the ingest hashes
    every new file beside parsing it.
    """
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, lambda: hashlib.blake2b(digest_size=32)).hexdigest()


def provenance(**extra: Any) -> dict[str, Any]:
    """The standard provenance block: version, time, platform, plus ``extra``."""
    import numpy
    import scipy

    return {
        "trafficval_version": __version__,
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "pandas": pd.__version__,
        "pyarrow": pa.__version__,
        "scipy": scipy.__version__,
        **extra,
    }


def write_parquet(
    df: pd.DataFrame,
    path: str | Path,
    metadata: Mapping[str, Any],
    *,
    compression: str = "zstd",
    write_statistics: bool = True,
    dictionary_numeric: bool = True,
) -> None:
    """Write ``df`` atomically with ``metadata`` (JSON) in the file's key-value metadata.

    ``write_statistics=False`` and ``dictionary_numeric=False`` (dictionary-encode
    only the categorical and string columns) trade size for speed, for private caches.
    """
    table = pa.Table.from_pandas(df, preserve_index=False)
    meta = dict(table.schema.metadata or {})
    meta[METADATA_KEY] = json.dumps(metadata, sort_keys=True, default=str).encode()
    table = table.replace_schema_metadata(meta)
    dictionary: bool | list[str] = True
    if not dictionary_numeric:
        dictionary = [
            f.name
            for f in table.schema
            if pa.types.is_dictionary(f.type) or pa.types.is_string(f.type)
        ]
    with atomic_path(path) as tmp:
        pq.write_table(
            table, tmp, compression=compression, use_dictionary=dictionary,
            write_statistics=write_statistics,
        )  # fmt: skip


def read_parquet(path: str | Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Read a trafficval Parquet file and its metadata (empty dict if it has none)."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: file not found")
    try:
        table = pq.read_table(p)
    except (pa.ArrowInvalid, OSError) as exc:
        raise ValueError(f"{p}: not a readable Parquet file ({exc})") from None
    raw = (table.schema.metadata or {}).get(METADATA_KEY)
    meta: dict[str, Any] = json.loads(raw) if raw else {}
    return table.to_pandas(), meta


def read_parquet_metadata(path: str | Path) -> dict[str, Any]:
    raw = (pq.read_schema(path).metadata or {}).get(METADATA_KEY)
    return json.loads(raw) if raw else {}


def drop_volatile(meta: Mapping[str, Any]) -> dict[str, Any]:
    """Metadata without wall-clock fields, for comparing two runs bit for bit."""
    return {k: v for k, v in meta.items() if k not in ("created_utc", "wall_time_s")}


@functools.cache
def code_digest() -> str:
    """Hex SHA-256 of trafficval's own source: every ``*.py`` and ``*.toml`` of the package.

    The version number does not change with every edit, so policies trained by other
    code under the same version would be reused; this digest, in the policy metadata
    and the policy-cache key, tells them apart. Files are taken in the order of their
    path relative to the package (POSIX form), and both the path and the bytes are
    hashed, each with its length, so a renamed or moved file changes the digest too.
    Computed once per process: the code a process runs does not change under it.
    """
    root = Path(__file__).resolve().parent
    files = sorted(
        (p.relative_to(root).as_posix(), p)
        for pattern in ("*.py", "*.toml")
        for p in root.rglob(pattern)
        if p.is_file() and "__pycache__" not in p.parts
    )
    h = hashlib.sha256()
    for rel, p in files:
        name, data = rel.encode("utf-8"), p.read_bytes()
        h.update(len(name).to_bytes(8, "little") + name)
        h.update(len(data).to_bytes(8, "little") + data)
    return h.hexdigest()
