"""Fetch the official NGSIM US-101 trajectories from data.transportation.gov.

The source is the Socrata dataset ``8ect-6jqj`` ("Next Generation Simulation (NGSIM)
Vehicle Trajectories and Supporting Data"), read through its SODA CSV endpoint
``/resource/8ect-6jqj.csv`` with ``$where=location='us-101'``. The result is one CSV
per US-101 study period, ``us101-0750am-0805am.csv`` and siblings (named like the
FHWA files), that ``trafficval ingest`` reads as they are.

Why pages and not one stream with HTTP ``Range``
------------------------------------------------
A SODA response is generated per query and sent with chunked transfer encoding
(usually gzip): it has no length and no stable byte representation, so a byte
range of an interrupted stream cannot be asked for again. What SODA does guarantee
is row paging: ``$limit``/``$offset`` over an explicit ``$order`` (``:id``, the
row identifier, is the documented minimum for a stable order). The download is
therefore a sequence of pages of ``page_rows`` rows (50,000 by default, the most a
SODA 2.0 endpoint returns at once; 2.1 endpoints allow more):

* the page being fetched is streamed, line by line, into
  ``<out>/.us101-download/page-<offset>.part``; after an interruption (in this run,
  by a retry, or in a later run) the part is cut back to its last complete row and
  the rest of the page is asked for with ``$offset = page offset + rows held``;
* a complete page is verified (columns, row count), split by study period and
  appended to per-period part files; ``state.json`` then records the next offset
  and the size of every period part, so a re-run truncates the period parts to
  those sizes (undoing a half-done append) and skips every completed page;
* the state is tied to the query and to the server's row count
  (``$select=count(*)``): if either changed, the partial download is discarded.

Verified and atomic
-------------------
Every page's header must be the 25 requested columns (the ones
:data:`trafficval.ingest.CSV_COLUMNS` names, in SODA's lowercase spelling), every
page must hold exactly the rows it should, and the period files together must hold
the server's row count. Counts alone do not show that the pages are different rows:
a server (or proxy) that ignores ``$offset`` sends page 1 again and again, in the
right number. So every answer's first row must not be one that began an earlier page
(or the page being resumed), and no period file may hold a (Vehicle_ID, Frame_ID,
Location) twice. The SHA-256 of each period file is recorded in
``<out>/us101-download.json`` on the first download; later runs check the files
against it (without the network when all are present) and report any difference; a
manifest that records nothing (empty, garbled, no files) is an error, never "present".
Period files are completed under ``.us101-download/`` and renamed into place, so a
file under its final name is always whole.

Only the standard library speaks HTTP (``urllib``); transient failures (connection
errors, time-outs, a transfer cut short, HTTP 408/429/5xx) are retried a bounded
number of times with exponential back-off; anything else, or a failure that
outlasts the retries, is one plain line (:class:`NetworkError`). The app token
(``X-App-Token``) goes only to the origin (scheme, host, port) of the base URL: it is
dropped on a redirect elsewhere, and with a token set a redirect from https to http is
refused (:class:`_TokenRedirects`).
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import http.client
import json
import os
import shutil
import socket
import ssl
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
import zlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

from trafficval import __version__
from trafficval.artifacts import file_sha256, is_hex256, write_text_atomic
from trafficval.ingest import CSV_COLUMNS, FRAME_MS, STUDY_WINDOWS, _window_label

DATASET_ID = "8ect-6jqj"
SITE = "https://data.transportation.gov"
DEFAULT_BASE_URL = f"{SITE}/resource/{DATASET_ID}.csv"
DATASET_PAGE = f"{SITE}/Automobiles/Next-Generation-Simulation-NGSIM-Vehicle-Trajector/{DATASET_ID}"
LOCATION = "us-101"
# SODA field names are the dataset's column names in lower case; ingest maps them back
FIELDS: tuple[str, ...] = tuple(c.lower() for c in CSV_COLUMNS)
WHERE = f"location='{LOCATION}'"
ORDER = ":id"  # Socrata's row id: the documented minimum for a stable order across pages
TOKEN_HEADER = "X-App-Token"  # Socrata's application token header

PAGE_ROWS = 50_000  # the SODA 2.0 maximum of $limit (2.1 endpoints have none)
RETRIES = 4  # retries of one request after the first attempt
BACKOFF_S = 0.5  # first wait between attempts; doubled each time
BACKOFF_MAX_S = 30.0
TIMEOUT_S = 120.0  # per socket operation; a deep $offset can take a while to start
CHUNK_BYTES = 1 << 16

STATE_DIR = ".us101-download"
MANIFEST_NAME = "us101-download.json"
OTHER_PERIODS = "other-periods"  # rows whose clock origin matches no study window
_MANIFEST_FORMAT = 1
_STATE_FORMAT = 2  # 2: with the first-row digests of the completed pages

ProgressFn = Callable[[int, int], None]


class DownloadError(Exception):
    """A download that cannot go on; ``str()`` is one line saying what to do."""


class NetworkError(DownloadError):
    """The server could not be reached or kept failing."""


class VerifyError(DownloadError):
    """What arrived, or what is on disk, is not what it should be."""


@dataclass(frozen=True)
class DownloadResult:
    """The per-period files of a finished (or already present) US-101 download.

    Attributes
    ----------
    out_dir : Path
        Folder holding the files and the manifest.
    files, rows, sha256s : dict
        Per study period (``"0750am-0805am"``...): path, data rows, SHA-256 hex.
    total_rows : int
        All rows, equal to the server's count at download time.
    manifest : Path
        ``us101-download.json``, where the checksums are recorded.
    source_url : str
        The SODA endpoint the rows came from.
    fetched : bool
        False when the files were already there and matched the manifest.
    """

    out_dir: Path
    files: dict[str, Path]
    rows: dict[str, int]
    sha256s: dict[str, str]
    total_rows: int
    manifest: Path
    source_url: str
    fetched: bool


def default_out_dir() -> Path:
    """``$TRAFFICVAL_DATA`` if set (data/README.md), else ``./data/ngsim``."""
    return Path(os.environ.get("TRAFFICVAL_DATA") or Path("data") / "ngsim")


def period_file_name(period: str) -> str:
    """File name of a period's CSV: ``us101-0750am-0805am.csv`` (like the FHWA windows)."""
    return f"us101-{period}.csv"


def resource_url(base_url: str) -> str:
    """The SODA CSV endpoint for ``base_url``.

    A URL whose path ends in ``.csv`` is taken as the endpoint itself; anything else
    is a site root to which ``/resource/8ect-6jqj.csv`` is appended, so both
    ``https://data.transportation.gov`` and a mirror's full endpoint work.
    """
    parts = urllib.parse.urlsplit(base_url.strip())
    if parts.scheme not in ("http", "https") or not parts.netloc:
        raise DownloadError(f"base URL {base_url!r}: expected an http:// or https:// URL")
    if parts.path.lower().endswith(".csv"):
        return urllib.parse.urlunsplit((parts.scheme, parts.netloc, parts.path, "", ""))
    path = parts.path.rstrip("/") + f"/resource/{DATASET_ID}.csv"
    return urllib.parse.urlunsplit((parts.scheme, parts.netloc, path, "", ""))


# --------------------------------------------------------------------------- HTTP


class _Transient(Exception):
    """A failure worth retrying (the reason is for the final message)."""

    def __init__(self, reason: str, retry_after_s: float | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.retry_after_s = retry_after_s


class _Fatal(Exception):
    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def _describe(err: object) -> str:
    """A short human reason for a network exception (or ``URLError.reason``)."""
    if isinstance(err, socket.gaierror):
        return f"name not resolved: {err.strerror or err}"
    if isinstance(err, ConnectionRefusedError):
        return "connection refused"
    if isinstance(err, TimeoutError):
        return "timed out"
    if isinstance(err, ssl.SSLError):
        return f"TLS error: {err.reason or err}"
    if isinstance(err, http.client.IncompleteRead):
        return "connection closed mid-transfer"
    if isinstance(err, (ConnectionResetError, ConnectionAbortedError, BrokenPipeError)):
        return "connection closed by the server"
    if isinstance(err, http.client.HTTPException):
        return f"bad HTTP response ({type(err).__name__}: {err})"
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def _retry_after(value: str | None) -> float | None:
    try:
        return max(0.0, float(value)) if value else None
    except ValueError:
        return None  # an HTTP date: fall back to our own back-off


_Origin = tuple[str, str, int]  # scheme, host, port: what "the same site" means for a token
_DEFAULT_PORTS = {"http": 80, "https": 443}


def _origin(url: str) -> _Origin:
    """``(scheme, host, port)`` of ``url``, lower case, the default port filled in.

    A port that is not a number gives port -1, which matches no configured origin (so
    a token is never sent there).
    """
    parts = urllib.parse.urlsplit(url)
    scheme = parts.scheme.lower()
    try:
        port = parts.port
    except ValueError:
        port = -1
    if port is None:
        port = _DEFAULT_PORTS.get(scheme, -1)
    return scheme, (parts.hostname or "").lower(), port


def _request(url: str, app_token: str | None, token_origin: _Origin) -> urllib.request.Request:
    """The GET request for ``url``: the app token only if ``url`` is on ``token_origin``."""
    headers = {
        "User-Agent": f"trafficval/{__version__} (+NGSIM US-101 download)",
        "Accept": "text/csv",
        "Accept-Encoding": "gzip",
    }
    if app_token and _origin(url) == token_origin:
        headers[TOKEN_HEADER] = app_token
    return urllib.request.Request(url, headers=headers)


class _TokenRedirects(urllib.request.HTTPRedirectHandler):
    """Follow redirects, but let the app token reach only the configured origin.

    urllib's own handler copies every header of a request onto the redirected one,
    so a redirect to another host (a CDN, a mirror, a hijacked DNS name) would be
    handed the user's Socrata token. Here the token is dropped on every hop and put
    back only when the hop leads to the origin (scheme, host, port) of the base URL.
    With a token set, a redirect from https to http is refused outright: it means a
    downgrade we did not ask for, and following it would expose the rest of the
    exchange (and, were the target the configured origin, the token) in clear text.
    """

    def __init__(self, app_token: str | None, token_origin: _Origin) -> None:
        super().__init__()
        self.app_token = app_token
        self.token_origin = token_origin

    def redirect_request(
        self, req: urllib.request.Request, fp: Any, code: int, msg: str,
        headers: Any, newurl: str,
    ) -> urllib.request.Request | None:  # fmt: skip
        if self.app_token and (
            urllib.parse.urlsplit(req.full_url).scheme.lower() == "https"
            and urllib.parse.urlsplit(newurl).scheme.lower() == "http"
        ):
            with contextlib.suppress(Exception):
                fp.close()
            host = urllib.parse.urlsplit(req.full_url).netloc
            raise NetworkError(
                f"{host}: refusing a redirect from https to http ({newurl}) with an app token "
                "set: use an https base URL that does not redirect, or drop the app token"
            )
        new = super().redirect_request(req, fp, code, msg, headers, newurl)
        if new is None:
            return None
        for name in [n for n, _ in new.header_items() if n.lower() == TOKEN_HEADER.lower()]:
            new.remove_header(name)
        if self.app_token and _origin(new.full_url) == self.token_origin:
            new.add_header(TOKEN_HEADER, self.app_token)
        return new


def _open(
    url: str, timeout_s: float, app_token: str | None, token_origin: _Origin
) -> http.client.HTTPResponse:
    """GET ``url``; failures become :class:`_Transient` or :class:`_Fatal`.

    ``app_token`` goes only to ``token_origin`` (the base URL's), redirects included
    (:class:`_TokenRedirects`).
    """
    request = _request(url, app_token, token_origin)
    opener = urllib.request.build_opener(_TokenRedirects(app_token, token_origin))
    try:
        response = opener.open(request, timeout=timeout_s)
    except urllib.error.HTTPError as exc:
        wait = _retry_after(exc.headers.get("Retry-After") if exc.headers else None)
        reason = f"HTTP {exc.code} {exc.reason}".strip()
        exc.close()
        if exc.code in (408, 429) or exc.code >= 500:
            raise _Transient(reason, wait) from None
        raise _Fatal(reason) from None
    except urllib.error.URLError as exc:
        raise _Transient(_describe(exc.reason)) from None
    except (OSError, http.client.HTTPException) as exc:
        raise _Transient(_describe(exc)) from None
    return response  # type: ignore[no-any-return]


def _lines(
    response: http.client.HTTPResponse,
) -> Iterator[list[bytes]]:
    """Complete, non-blank lines of a (possibly gzip) response body, in batches.

    Raises :class:`_Transient` if the body ends before its framing says it should
    (a chunked or length-delimited transfer cut short, a gzip stream not finished):
    only then may the caller resume from the rows it has; a body that ends cleanly
    is complete, whatever it holds.
    """
    gzip_body = response.headers.get("Content-Encoding", "").strip().lower() == "gzip"
    inflate = zlib.decompressobj(16 + zlib.MAX_WBITS) if gzip_body else None
    pending = b""
    cut: _Transient | None = None
    while cut is None:
        try:
            # read1: what has arrived (at most one chunk), so a cut loses nothing before it
            raw = response.read1(CHUNK_BYTES)
        except http.client.IncompleteRead as exc:
            raw, cut = bytes(exc.partial), _Transient(_describe(exc))
        except (OSError, http.client.HTTPException) as exc:
            raise _Transient(_describe(exc)) from None
        if not raw:
            if cut is not None:
                raise cut
            break
        if inflate is not None:
            try:
                raw = inflate.decompress(raw)
            except zlib.error:
                raise _Transient("corrupt compressed data") from None
        pending += raw
        lines = pending.split(b"\n")
        pending = lines.pop()
        batch = [ln.rstrip(b"\r") for ln in lines if ln.strip()]
        if batch:
            yield batch
    if cut is not None:
        raise cut
    if getattr(response, "length", None):  # Content-Length not reached
        raise _Transient("connection closed mid-transfer")
    if inflate is not None and not inflate.eof:
        raise _Transient("connection closed mid-transfer (compressed stream unfinished)")
    if pending.strip():
        yield [pending.rstrip(b"\r")]


# --------------------------------------------------------------------------- state


@dataclass
class _State:
    """What ``state.json`` records between pages (see the module docstring)."""

    query: str
    expected_rows: int
    header: str
    next_offset: int = 0
    periods: dict[str, dict[str, int]] = field(default_factory=dict)  # label -> rows, bytes
    # digest of each completed page's first row -> the page's offset: a page that starts
    # with a row seen at the top of an earlier one means the server ignored $offset
    firsts: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> str:
        return json.dumps(
            {"format": _STATE_FORMAT, "query": self.query, "expected_rows": self.expected_rows,
             "header": self.header, "next_offset": self.next_offset, "periods": self.periods,
             "firsts": self.firsts},
            indent=1, sort_keys=True,
        )  # fmt: skip

    @classmethod
    def from_json(cls, text: str) -> _State:
        d = json.loads(text)
        if d.get("format") != _STATE_FORMAT:
            raise ValueError("unknown state format")
        periods = {str(k): {"rows": int(v["rows"]), "bytes": int(v["bytes"])}
                   for k, v in d["periods"].items()}  # fmt: skip
        firsts = {str(k): int(v) for k, v in d["firsts"].items()}
        return cls(str(d["query"]), int(d["expected_rows"]), str(d["header"]),
                   int(d["next_offset"]), periods, firsts)  # fmt: skip


def _part_name(period: str) -> str:
    return period_file_name(period) + ".part"


def _page_part(state_dir: Path, offset: int) -> Path:
    return state_dir / f"page-{offset:012d}.part"


def _row_digest(line: bytes) -> str:
    """A short digest of one CSV data line (as stored: no line end)."""
    return hashlib.sha256(line).hexdigest()[:32]


def _first_line(path: Path) -> bytes | None:
    """The first line of ``path`` without its line end; None if it holds no complete line."""
    if not path.exists():
        return None
    with open(path, "rb") as fh:
        line = fh.readline()
    return line[:-1] if line.endswith(b"\n") else None


def _trim_to_lines(path: Path) -> int:
    """Cut ``path`` back to its last complete line; return how many lines it holds."""
    if not path.exists():
        return 0
    data = path.read_bytes()
    cut = data.rfind(b"\n") + 1
    if cut < len(data):
        with open(path, "r+b") as fh:
            fh.truncate(cut)
    return data.count(b"\n", 0, cut)


def _fsync(path: Path) -> None:
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())


@contextlib.contextmanager
def _exclusive(state_dir: Path) -> Iterator[None]:
    """Hold a lock on ``state_dir``: two downloads into one folder would corrupt it."""
    state_dir.mkdir(parents=True, exist_ok=True)
    fh = open(state_dir / "lock", "a+b")
    try:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - Windows: no advisory lock
            fcntl = None  # type: ignore[assignment]
        if fcntl is not None:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                raise DownloadError(
                    f"another trafficval download is writing to {state_dir.parent}; "
                    "wait for it to finish"
                ) from None
        yield
    finally:
        fh.close()


# --------------------------------------------------------------------------- manifest


def _read_manifest(path: Path) -> dict[str, Any] | None:
    """The recorded download at ``path``, or None if there is no manifest.

    Anything else that is not a whole record is refused, never taken for one: an empty
    or garbled file, or one listing no files, would otherwise make every run report
    "already present, verified" without checking a single byte. A manifest whose
    rows do not add up to its total, or that names a file that is not the period's
    own (``../x.csv``), is not one this module wrote either.
    """
    if not path.exists():
        return None

    def bad(problem: str) -> VerifyError:
        return VerifyError(f"{path}: {problem}; delete it or re-run with --force to download again")

    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        raise bad("unreadable download manifest") from None
    if not text.strip():
        raise bad("empty download manifest")
    try:
        data = json.loads(text)
        files = data["files"]
        total = int(data["total_rows"])
        rows = 0
        for period, entry in files.items():
            name, n, sha = str(entry["file"]), int(entry["rows"]), str(entry["sha256"])
            if name != period_file_name(str(period)) or Path(name).name != name:
                raise ValueError(f"file {name!r} for period {period!r}")
            if n < 0 or not is_hex256(sha):
                raise ValueError(f"bad entry for period {period!r}")
            rows += n
    except (ValueError, KeyError, TypeError, AttributeError):
        raise bad("unreadable download manifest") from None
    if not files:
        raise bad("the download manifest lists no files")
    if rows != total:
        raise bad(f"the download manifest's files hold {rows:,} rows but its total is {total:,}")
    return data  # type: ignore[no-any-return]


def _result_from_manifest(
    out: Path, manifest: Mapping[str, Any], *, fetched: bool
) -> DownloadResult:
    files = manifest["files"]
    return DownloadResult(
        out_dir=out,
        files={p: out / str(e["file"]) for p, e in files.items()},
        rows={p: int(e["rows"]) for p, e in files.items()},
        sha256s={p: str(e["sha256"]) for p, e in files.items()},
        total_rows=int(manifest["total_rows"]),
        manifest=out / MANIFEST_NAME,
        source_url=str(manifest.get("source_url", "")),
        fetched=fetched,
    )


def verify_files(out_dir: str | Path) -> list[str]:
    """Check the files recorded in ``out_dir``'s manifest; return the missing periods.

    Raises
    ------
    VerifyError
        If a present file's SHA-256 differs from the recorded one: the bytes changed
        after the download (an edit, a partial copy, disk trouble), and analyses
        based on them would not be of the official data. Also if there is no manifest,
        or it is not a whole record (empty, garbled, listing no files).
    """
    out = Path(out_dir)
    manifest = _read_manifest(out / MANIFEST_NAME)
    if manifest is None:
        raise VerifyError(f"{out / MANIFEST_NAME}: no download manifest to verify against")
    missing = []
    for period, entry in manifest["files"].items():
        path = out / str(entry["file"])
        if not path.exists():
            missing.append(str(period))
            continue
        found = file_sha256(path)
        if found != entry["sha256"]:
            raise VerifyError(
                f"{path}: SHA-256 mismatch (recorded {str(entry['sha256'])[:16]}..., found "
                f"{found[:16]}...): the file changed after it was downloaded; "
                "re-run with --force to download it again"
            )
    return missing


# --------------------------------------------------------------------------- download


class _Download:
    """One run of the paged, resumable download (see the module docstring)."""

    def __init__(
        self, out: Path, url: str, *, page_rows: int, retries: int, backoff_s: float,
        timeout_s: float, app_token: str | None, progress: bool | ProgressFn,
        log: Callable[[str], None], force: bool,
    ) -> None:  # fmt: skip
        self.out = out
        self.url = url
        self.page_rows = page_rows
        self.retries = retries
        self.backoff_s = backoff_s
        self.timeout_s = timeout_s
        self.app_token = app_token
        self.progress = progress
        self.log = log
        self.state_dir = out / STATE_DIR
        self.host = urllib.parse.urlsplit(url).netloc
        self.origin = _origin(url)  # the only place the app token may go
        self.header = ",".join(f'"{f}"' for f in FIELDS)
        base = {"$select": ",".join(FIELDS), "$where": WHERE, "$order": ORDER}
        self.query = f"{url}?{urllib.parse.urlencode(base)}"
        self._base_params = base
        self.force = force
        self._done = 0
        self._total = 0
        self._report: ProgressFn = lambda done, total: None
        self._close_bar: Callable[[], None] = lambda: None

    # -- requests

    def _unreachable(self, reason: str, *, resumable: bool = False) -> NetworkError:
        again = "; re-run to resume" if resumable else ""
        return NetworkError(
            f"cannot reach {self.host} ({reason}){again}: check the network, or download the "
            f"CSV by hand from {DATASET_PAGE} (filter Location = us-101, export as CSV) and "
            f"put it in {self.out}/"
        )

    def _sleep_before(self, attempt: int, exc: _Transient) -> None:
        wait = min(BACKOFF_MAX_S, self.backoff_s * 2**attempt)
        if exc.retry_after_s is not None:
            wait = min(BACKOFF_MAX_S, max(wait, exc.retry_after_s))
        time.sleep(wait)

    def count_rows(self) -> int:
        """The server's count of US-101 rows: what the pages must add up to."""
        params = {"$select": "count(*)", "$where": WHERE}
        url = f"{self.url}?{urllib.parse.urlencode(params)}"
        last: _Transient | None = None
        for attempt in range(self.retries + 1):
            if attempt:
                assert last is not None
                self._sleep_before(attempt - 1, last)
            try:
                with _open(url, self.timeout_s, self.app_token, self.origin) as response:
                    body = b"\n".join(ln for batch in _lines(response) for ln in batch)
            except _Transient as exc:
                last = exc
                continue
            except _Fatal as exc:
                raise self._unreachable(exc.reason) from None
            try:
                rows = list(csv.reader(body.decode("utf-8-sig").splitlines()))
                return int(float(rows[1][0].replace(",", "")))
            except (IndexError, ValueError, UnicodeDecodeError):
                raise VerifyError(
                    f"{self.host}: unexpected answer to the row count query ({body[:80]!r})"
                ) from None
        assert last is not None
        raise self._unreachable(f"{last.reason}, {_attempts(self.retries)}")

    def _check_header(self, line: bytes, offset: int) -> None:
        try:
            names = next(csv.reader([line.decode("utf-8-sig")]))
        except (UnicodeDecodeError, StopIteration):
            names = []
        got = [n.strip().lower() for n in names]
        if got != list(FIELDS):
            problems = []
            if missing := [f for f in FIELDS if f not in got]:
                problems.append(f"missing {', '.join(missing)}")
            if extra := [n for n in got if n not in FIELDS]:
                problems.append(f"unexpected {', '.join(extra)}")
            detail = "; ".join(problems) or "columns out of order"
            raise VerifyError(
                f"{self.host}: the page at row {offset:,} does not have the expected NGSIM "
                f"columns ({detail}); the data set's layout may have changed"
            )

    def _check_new(self, line: bytes, start: int, seen: Mapping[str, int]) -> None:
        """Refuse an answer for ``$offset = start`` whose first row was seen at the top before.

        With ``$order=:id`` every offset starts at a different row; a first row that
        already began an earlier page (or the page being resumed) means the server, or
        a proxy, ignored ``$offset`` and sent the same rows again. The row counts would
        still add up, so only the rows can tell.
        """
        prev = seen.get(_row_digest(line))
        if prev is not None:
            raise VerifyError(
                f"{self.host}: the server ignored $offset: the page at offset {start:,} repeats "
                f"the rows from offset {prev:,} (the same first row), so its pages cannot be "
                f"put together; nothing was written under a final name; try again later, or "
                f"download the CSV by hand from {DATASET_PAGE}"
            )

    def _stream(
        self, url: str, part: Path, offset: int, start: int, seen: Mapping[str, int]
    ) -> int:
        """Append the data rows at ``url`` (``$offset = start``) to ``part``; return how many.

        ``seen`` maps first-row digests to offsets (:meth:`_check_new`); the answer is
        checked before any of it is written, so that the part stays good.
        """
        rows = 0
        with (
            _open(url, self.timeout_s, self.app_token, self.origin) as response,
            open(part, "ab") as out,
        ):
            header_seen = False
            for batch in _lines(response):
                if not header_seen:
                    self._check_header(batch[0], offset)
                    header_seen = True
                    batch = batch[1:]
                    if not batch:
                        continue
                if rows == 0:
                    self._check_new(batch[0], start, seen)
                out.write(b"\n".join(batch) + b"\n")
                out.flush()
                rows += len(batch)
                self._done += len(batch)
                self._report(self._done, self._total)
            if not header_seen:
                raise VerifyError(
                    f"{self.host}: empty answer for the page at row {offset:,} (no CSV header)"
                )
        return rows

    def fetch_page(self, offset: int, want: int, firsts: Mapping[str, int]) -> Path:
        """Fetch rows ``[offset, offset + want)`` into their page part, resuming it.

        ``firsts``: the first-row digests of the pages already done (``_State.firsts``).
        """
        part = _page_part(self.state_dir, offset)
        last: _Transient | None = None
        for attempt in range(self.retries + 1):
            if attempt:
                assert last is not None
                self._sleep_before(attempt - 1, last)
            have = _trim_to_lines(part)
            if have > want:
                part.unlink()
                have = 0
            if have == want:
                return part
            params = {
                **self._base_params,
                "$limit": str(want - have),
                "$offset": str(offset + have),
            }
            url = f"{self.url}?{urllib.parse.urlencode(params)}"
            seen = dict(firsts)
            if have and (top := _first_line(part)) is not None:
                seen[_row_digest(top)] = offset  # a resumed page must not start over
            try:
                got = self._stream(url, part, offset, offset + have, seen)
            except _Transient as exc:
                last = exc
                continue
            except _Fatal as exc:
                raise self._unreachable(exc.reason, resumable=True) from None
            if have + got != want:
                part.unlink()
                raise VerifyError(
                    f"{self.host}: the page at row {offset:,} has {have + got:,} rows, expected "
                    f"{want:,} (server count {self._total:,}): the transfer was corrupted or the "
                    "data set changed; re-run to fetch that page again"
                )
            return part
        assert last is not None
        raise self._unreachable(
            f"{last.reason}, page at row {offset:,}, {_attempts(self.retries)}",
            resumable=True,
        )

    # -- state

    def _reset(self) -> None:
        for p in self.state_dir.iterdir():
            if p.name != "lock":
                if p.is_dir():
                    shutil.rmtree(p)
                else:
                    p.unlink()

    def load_state(self, expected: int) -> _State:
        """The saved state if it still fits this query and count, else a fresh one."""
        fresh = _State(self.query, expected, self.header)
        path = self.state_dir / "state.json"
        if self.force or not path.exists():
            self._reset()
            return fresh
        try:
            state = _State.from_json(path.read_text(encoding="utf-8"))
        except (ValueError, KeyError, TypeError, AttributeError):
            self.log("the saved download state is unreadable: starting over")
            self._reset()
            return fresh
        if state.query != self.query or state.header != self.header:
            self.log("the saved partial download was for another query: starting over")
            self._reset()
            return fresh
        if state.expected_rows != expected:
            self.log(
                f"the server now has {expected:,} rows (the partial download expected "
                f"{state.expected_rows:,}): the data set changed, starting over"
            )
            self._reset()
            return fresh
        names = {_part_name(p): p for p in state.periods}
        for p in self.state_dir.glob("*.csv.part"):
            if p.name not in names:
                p.unlink()
        for name, period in names.items():
            p = self.state_dir / name
            size = state.periods[period]["bytes"]
            if not p.exists() or p.stat().st_size < size:
                self.log("the partial download is damaged (a period file is short): starting over")
                self._reset()
                return fresh
            if p.stat().st_size > size:  # an append the state did not record: undo it
                with open(p, "r+b") as fh:
                    fh.truncate(size)
        keep = _page_part(self.state_dir, state.next_offset).name
        for p in self.state_dir.glob("page-*.part"):
            if p.name != keep:
                p.unlink()
        return state

    def save_state(self, state: _State) -> None:
        write_text_atomic(self.state_dir / "state.json", state.to_json())

    # -- split

    def split_page(self, part: Path, offset: int, state: _State) -> None:
        """Append the page's rows to the period part files, by clock origin."""
        data = part.read_bytes()
        lines = data.split(b"\n")[:-1]
        try:
            table = pacsv.read_csv(
                pa.py_buffer(self.header.encode() + b"\n" + data),
                convert_options=pacsv.ConvertOptions(
                    include_columns=["global_time", "frame_id"],
                    column_types={"global_time": pa.string(), "frame_id": pa.string()},
                ),
            )
            gt, frame = (_numbers(table[c]) for c in ("global_time", "frame_id"))
        except (pa.ArrowInvalid, ValueError) as exc:
            part.unlink()  # so that a re-run fetches the page again
            raise VerifyError(
                f"{self.host}: the page at row {offset:,} is not readable NGSIM CSV "
                f"({str(exc).splitlines()[0]}); re-run to fetch it again"
            ) from None
        if table.num_rows != len(lines):
            part.unlink()
            raise VerifyError(
                f"{self.host}: the page at row {offset:,} has {len(lines):,} lines but "
                f"{table.num_rows:,} CSV records (a field holds a line break?)"
            )
        labels = _period_labels(gt, frame)
        for period in sorted(set(labels.tolist())):
            idx = np.flatnonzero(labels == period)
            target = self.state_dir / _part_name(period)
            if period not in state.periods:
                target.write_bytes(self.header.encode() + b"\n")
                state.periods[period] = {"rows": 0, "bytes": target.stat().st_size}
            with open(target, "ab") as fh:
                fh.write(b"\n".join(lines[i] for i in idx) + b"\n")
            _fsync(target)
            state.periods[period]["rows"] += int(idx.size)
            state.periods[period]["bytes"] = target.stat().st_size

    # -- run

    def run(self, recorded: Mapping[str, Any] | None) -> DownloadResult:
        expected = self.count_rows()
        if expected <= 0:
            raise VerifyError(f"{self.host}: the server has no rows for {WHERE}")
        with _exclusive(self.state_dir):
            state = self.load_state(expected)
            self.save_state(state)  # so that even a first page cut short is resumed
            self._total = expected
            self._done = state.next_offset + _trim_to_lines(
                _page_part(self.state_dir, state.next_offset)
            )
            if self._done:
                self.log(f"resuming the download at row {self._done:,} of {expected:,}")
            self._start_progress()
            try:
                while state.next_offset < expected:
                    offset = state.next_offset
                    want = min(self.page_rows, expected - offset)
                    part = self.fetch_page(offset, want, state.firsts)
                    top = _first_line(part)
                    self.split_page(part, offset, state)
                    if top is not None:
                        state.firsts[_row_digest(top)] = offset
                    state.next_offset = offset + want
                    self.save_state(state)
                    part.unlink()
            finally:
                self._close_bar()
            result = self.finish(state, recorded)
        shutil.rmtree(self.state_dir, ignore_errors=True)
        return result

    def _start_progress(self) -> None:
        if callable(self.progress):
            self._report = self.progress
            self._report(self._done, self._total)
        elif self.progress:
            from tqdm import tqdm

            bar = tqdm(total=self._total, initial=self._done, desc="us-101", unit="row",
                       unit_scale=True, file=sys.stderr, leave=False, disable=None)  # fmt: skip

            def report(done: int, total: int) -> None:
                bar.update(done - bar.n)

            self._report = report
            self._close_bar = bar.close

    def _duplicates(self, period: str) -> tuple[int, str]:
        """Rows of ``period``'s part that repeat a key, and the first such key in words."""
        part = self.state_dir / _part_name(period)
        names = ["vehicle_id", "frame_id", "location", "global_time"]
        try:
            table = pacsv.read_csv(
                part, convert_options=pacsv.ConvertOptions(
                    include_columns=names, column_types=dict.fromkeys(names, pa.string())
                ),
            )  # fmt: skip
            vid, frame, gt = (_numbers(table[c]) for c in ("vehicle_id", "frame_id", "global_time"))
        except (pa.ArrowInvalid, ValueError) as exc:
            self._reset()
            raise VerifyError(
                f"{part}: not readable NGSIM CSV ({str(exc).splitlines()[0]}); the partial "
                "download was discarded, re-run to download again"
            ) from None
        location = table["location"].combine_chunks().dictionary_encode()
        loc = np.asarray(location.indices.fill_null(-1).to_numpy(zero_copy_only=False), float)
        origin = np.zeros_like(vid)
        if period == OTHER_PERIODS:  # several clock origins: each is its own period
            origin = np.nan_to_num(np.rint(gt - FRAME_MS * frame), nan=-1.0)
        order = np.lexsort((origin, loc, frame, vid))
        keys = np.stack([vid, frame, loc, origin])[:, order]
        dup = np.all(keys[:, 1:] == keys[:, :-1], axis=0)  # NaN ids never compare equal
        if not dup.any():
            return 0, ""
        i = order[int(np.flatnonzero(dup)[0])]
        where = str(location.dictionary[int(loc[i])]) if loc[i] >= 0 else ""
        example = f"period {period}, vehicle {vid[i]:.0f}, frame {frame[i]:.0f}, location {where}"
        return int(dup.sum()), example

    def _check_unique(self, periods: list[str]) -> None:
        """Refuse period files that hold one (Vehicle_ID, Frame_ID, Location) twice.

        Every page can start with a new row and the rows add up to the server's count
        while pages still overlap (a server that pages from ``$offset - 1``, an order
        that shifts between requests), other rows then missing; ingest would refuse
        such a file too. Rows of no study window (``other-periods``) may come from
        several clock origins, which are then part of the key, as ingest keys its
        periods by clock origin. The partial download is discarded, so that a re-run
        fetches every page again.
        """
        found = [self._duplicates(period) for period in periods]
        total = sum(n for n, _ in found)
        if total:
            first = next(what for n, what in found if n)
            self._reset()
            raise VerifyError(
                f"{self.host}: the pages hold duplicate rows ({first}; {total:,} repeated "
                f"row{'s' if total != 1 else ''} in all): the server repeated rows across "
                "pages (it does not page reliably by $offset) or the data set has duplicates; "
                "nothing was written under a final name and the partial download was "
                "discarded: re-run to download again"
            )

    def finish(self, state: _State, recorded: Mapping[str, Any] | None) -> DownloadResult:
        """Verify the period parts, record their checksums, move them into place."""
        total = sum(p["rows"] for p in state.periods.values())
        if total != state.expected_rows:
            raise VerifyError(
                f"{self.state_dir}: the period files hold {total:,} rows, the server counted "
                f"{state.expected_rows:,}; delete that folder and re-run"
            )
        self._check_unique(sorted(state.periods))
        files: dict[str, dict[str, Any]] = {}
        for period in sorted(state.periods):
            part = self.state_dir / _part_name(period)
            files[period] = {
                "file": period_file_name(period),
                "rows": state.periods[period]["rows"],
                "bytes": part.stat().st_size,
                "sha256": file_sha256(part),
            }
        if recorded is not None:
            old = {p: e["sha256"] for p, e in recorded["files"].items()}
            new = {p: e["sha256"] for p, e in files.items()}
            if old != new:
                diff = sorted(p for p in old.keys() | new.keys() if old.get(p) != new.get(p))
                raise VerifyError(
                    f"the data on {self.host} differ from the download recorded in "
                    f"{self.out / MANIFEST_NAME} (period(s) {', '.join(diff)}): keep the files "
                    "you have, or re-run with --force to replace them all"
                )
        manifest = {
            "format": _MANIFEST_FORMAT,
            "dataset": DATASET_ID,
            "location": LOCATION,
            "source_url": self.url,
            "query": {"$select": ",".join(FIELDS), "$where": WHERE, "$order": ORDER},
            "total_rows": state.expected_rows,
            "files": files,
            "downloaded_utc": (recorded or {}).get("downloaded_utc")
            or datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "trafficval_version": __version__,
        }
        # the manifest goes first: a crash before the renames leaves a complete state
        # that the next run finishes and checks against it
        write_text_atomic(self.out / MANIFEST_NAME, json.dumps(manifest, indent=2) + "\n")
        for period, entry in files.items():
            os.replace(self.state_dir / _part_name(period), self.out / entry["file"])
        return _result_from_manifest(self.out, manifest, fetched=True)


def _attempts(retries: int) -> str:
    return "after 1 attempt" if retries == 0 else f"after {retries + 1} attempts"


def _numbers(column: pa.ChunkedArray) -> np.ndarray:
    """Float values of a text column (thousands separators dropped, empty -> NaN)."""
    text = pc.utf8_trim_whitespace(pc.replace_substring(column, ",", ""))
    text = pc.if_else(pc.equal(text, ""), pa.scalar(None, pa.string()), text)
    return pc.cast(text, pa.float64()).to_numpy(zero_copy_only=False)  # type: ignore[no-any-return]


def _period_labels(global_time: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Study period of each row, from its clock origin ``Global_Time - 100 ms * Frame_ID``.

    The same rule :mod:`trafficval.ingest` applies (one implementation): rows whose
    origin is near no US-101 window, or who lack the clock, are ``other-periods``.
    """
    origin = global_time - FRAME_MS * frame
    labels = np.full(origin.shape, OTHER_PERIODS, dtype=object)
    ok = np.isfinite(origin)
    if ok.any():
        uniq, inverse = np.unique(np.rint(origin[ok]).astype(np.int64), return_inverse=True)
        names = _window_label(LOCATION, uniq)
        names = np.where(np.isin(names, STUDY_WINDOWS[LOCATION]), names, OTHER_PERIODS)
        labels[ok] = names[inverse]
    return labels


def download_us101(
    out_dir: str | Path | None = None,
    *,
    base_url: str = DEFAULT_BASE_URL,
    page_rows: int = PAGE_ROWS,
    progress: bool | ProgressFn = False,
    retries: int = RETRIES,
    backoff_s: float | None = None,
    timeout_s: float = TIMEOUT_S,
    force: bool = False,
    app_token: str | None = None,
    log: Callable[[str], None] | None = None,
) -> DownloadResult:
    """Download the official US-101 trajectories, one verified CSV per study period.

    Parameters
    ----------
    out_dir : path, optional
        Where the files go; default :func:`default_out_dir` (``$TRAFFICVAL_DATA`` or
        ``data/ngsim``).
    base_url : str
        The SODA CSV endpoint, or a site root (see :func:`resource_url`); a setting so
        that tests, and mirrors, can stand in for data.transportation.gov.
    page_rows : int
        Rows per request: the unit of resumption (an interrupted page is continued,
        not restarted) and of verification.
    progress : bool or callable
        True: a tqdm bar on stderr (when it is a terminal); a callable gets
        ``(rows_done, rows_total)`` as rows arrive.
    retries, backoff_s, timeout_s : int, float, float
        Transient failures are retried ``retries`` times per request, waiting
        ``backoff_s`` (default :data:`BACKOFF_S`) doubled each time (at most 30 s);
        ``timeout_s`` bounds each socket operation. Together they bound how long an
        unreachable server can hold a run up.
    force : bool
        Ignore the recorded checksums and any partial download: start over and record
        new checksums.
    app_token : str, optional
        A Socrata application token (``X-App-Token``), for higher rate limits; sent
        only to the base URL's origin, never along a redirect to another one.
    log : callable, optional
        Receives one-line notices (resuming, a partial download discarded).

    Returns
    -------
    DownloadResult
        ``fetched`` is False when the files were already present and verified: a
        second run needs no network.

    Raises
    ------
    NetworkError
        The server cannot be reached, or kept failing beyond the retries.
    VerifyError
        Wrong columns or row counts from the server, pages that repeat rows (a server
        ignoring ``$offset``), files on disk that no longer match the recorded
        checksums, or a manifest that records nothing.
    """
    if page_rows < 1:
        raise DownloadError(f"page rows must be >= 1, got {page_rows}")
    if retries < 0:
        raise DownloadError(f"retries must be >= 0, got {retries}")
    if not timeout_s > 0:
        raise DownloadError(f"timeout must be > 0 s, got {timeout_s}")
    backoff_s = BACKOFF_S if backoff_s is None else backoff_s
    if backoff_s < 0:
        raise DownloadError(f"back-off must be >= 0 s, got {backoff_s}")
    out = Path(out_dir) if out_dir is not None else default_out_dir()
    url = resource_url(base_url)
    recorded = None
    if not force:
        recorded = _read_manifest(out / MANIFEST_NAME)
        if recorded is not None and not verify_files(out):
            return _result_from_manifest(out, recorded, fetched=False)
    if out.exists() and not out.is_dir():
        raise DownloadError(f"{out}: exists and is not a folder")
    job = _Download(
        out, url, page_rows=page_rows, retries=retries, backoff_s=backoff_s,
        timeout_s=timeout_s, app_token=app_token, progress=progress,
        log=log or (lambda message: None), force=force,
    )  # fmt: skip
    try:
        out.mkdir(parents=True, exist_ok=True)
        return job.run(recorded)
    except OSError as exc:  # network errors are handled inside: this is the local disk
        raise DownloadError(
            f"cannot write the download to {out} ({exc.strerror or exc}); "
            "free some space or pick another folder with --out, then re-run to resume"
        ) from None
