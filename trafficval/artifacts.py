"""Artefacts on disk: atomic writes, Parquet with provenance, content hashes.

Every table trafficval writes carries, in its Parquet key-value metadata under
``trafficval``, the config, seed, inputs and version that made it, so a result
can always be traced back. Files are written to a temporary sibling and renamed,
so an interrupted or failed run never leaves a half-written artefact.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import tempfile
from collections.abc import Iterator, Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from trafficval import __version__

METADATA_KEY = b"trafficval"


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only on success."""
    target = Path(path)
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
