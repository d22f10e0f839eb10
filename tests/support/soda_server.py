"""A local stand-in for the data.transportation.gov SODA endpoint, with fault injection.

:class:`FakeSoda` serves ``/resource/8ect-6jqj.csv`` on 127.0.0.1 the way Socrata
does: the ``$select=count(*)`` query, CSV pages cut by ``$limit``/``$offset`` over
``$order=:id`` and filtered by ``$where=location='...'``, every field quoted, nulls
empty, chunked transfer encoding, optionally gzip. :class:`Fault` makes chosen
requests fail: an HTTP status, a connection closed mid-page, a page with a row too
few, a header with a column missing, no answer at all, or paging that ignores
``$offset``. With ``redirect_to`` set, every request is instead redirected to another
server (another origin). Every request, and the headers it came with, is recorded so
that tests can say what was asked for (and what was not), and what was sent along.
"""

from __future__ import annotations

import gzip
import json
import re
import socket
import sys
import threading
import urllib.parse
from collections.abc import Iterator
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

from trafficval.ingest import CSV_COLUMNS

FIELDS = tuple(c.lower() for c in CSV_COLUMNS)
RESOURCE = "/resource/8ect-6jqj.csv"
# clock origins (Global_Time - 100 ms * Frame_ID) of the three real US-101 periods
ORIGINS_MS = {
    "0750am-0805am": 1118846980000,
    "0805am-0820am": 1118847842000,
    "0820am-0835am": 1118848757000,
}
I80_ORIGIN_MS = 1113433134900  # a real I-80 origin, 16:00 period


def _fmt(x: float, nd: int = 3) -> str:
    return f"{x:.{nd}f}".rstrip("0").rstrip(".") if nd else str(int(x))


def ngsim_rows(
    *, vehicles: int = 5, frames: int = 40, seed: int = 0, i80_vehicles: int = 2
) -> list[dict[str, str]]:
    """US-101 rows of three periods (and a few I-80 rows), as SODA text, in ``:id`` order.

    Values are NGSIM-like (feet, ft/s, lanes 1-5 plus an on-ramp car in lane 7,
    3-decimal positions); vehicle ids repeat across periods as in the real data, so
    only the clock origin tells the periods apart. The ``:id`` order is a shuffle, as
    the real export's order is not by period, vehicle or frame.
    """
    rng = np.random.default_rng(seed)
    rows: list[dict[str, str]] = []

    def add(location: str, origin: int, vid: int, first: int, lane: int) -> None:
        v = float(rng.uniform(25.0, 55.0))
        y = float(rng.uniform(20.0, 400.0))
        length = float(rng.choice([14.5, 15.0, 16.0, 17.5, 36.0]))
        cls = 3 if length > 30 else 2
        for k in range(frames):
            acc = float(np.clip(rng.normal(0.0, 2.0), -11.2, 11.2))
            frame = first + k
            rows.append({
                "vehicle_id": str(vid), "frame_id": str(frame), "total_frames": str(frames),
                "global_time": str(origin + 100 * frame),
                "local_x": _fmt(12.0 * lane - 6.0 + float(rng.normal(0, 0.4))),
                "local_y": _fmt(y), "global_x": _fmt(6451203.7 + 0.2 * y),
                "global_y": _fmt(1873252.9 + 0.95 * y), "v_length": _fmt(length),
                "v_width": _fmt(6.0 if cls == 2 else 8.5), "v_class": str(cls),
                "v_vel": _fmt(v, 2), "v_acc": _fmt(acc, 2), "lane_id": str(lane),
                "o_zone": "", "d_zone": "", "int_id": "", "section_id": "", "direction": "",
                "movement": "", "preceding": str(vid - 1 if vid > 1 else 0),
                "following": "0", "space_headway": _fmt(60.0 + k * 0.1, 2),
                "time_headway": _fmt(60.0 / max(v, 1.0), 2), "location": location,
            })  # fmt: skip
            y += v * 0.1
            v = max(0.0, v + acc * 0.1)

    for origin in ORIGINS_MS.values():
        for vid in range(1, vehicles + 1):
            lane = 7 if vid == vehicles else 1 + (vid - 1) % 5
            add("us-101", origin, vid, first=10 + 7 * vid, lane=lane)
    for vid in range(1, i80_vehicles + 1):
        add("i-80", I80_ORIGIN_MS, vid, first=5, lane=vid)
    order = rng.permutation(len(rows))
    return [rows[i] for i in order]


def soda_csv(columns: list[str], rows: list[dict[str, str]]) -> bytes:
    """Rows the way SODA writes CSV: a header of field names, every value quoted."""

    def quote(v: str) -> str:
        return '"' + v.replace('"', '""') + '"' if v != "" else ""

    lines = [",".join(quote(c) for c in columns)]
    lines += [",".join(quote(r[c]) for c in columns) for r in rows]
    return ("\n".join(lines) + "\n").encode()


@dataclass
class Fault:
    """Make matching requests fail.

    ``kind``: ``status`` (answer HTTP ``status``), ``cut`` (close the connection after
    ``cut_bytes`` of the body), ``drop_row`` (a complete page with its middle row
    missing), ``bad_header`` (the last column left out), ``hang`` (no answer until
    the server stops or ``hang_s`` passes), ``ignore_offset`` (the rows from offset 0,
    whatever ``$offset`` says, as a proxy or endpoint that drops the parameter does),
    ``overlap`` (the rows from ``$offset - 1``: pages that share a row, the right
    count of rows in all). ``offset``: only data requests at that
    ``$offset``; None: any data request; ``count=True``: the count query instead.
    ``times``: how many matching requests it hits.
    """

    kind: str
    offset: int | None = None
    times: int = 1
    status: int = 500
    cut_bytes: int = 300
    count: bool = False
    hang_s: float = 3.0


@dataclass
class FakeSoda:
    rows: list[dict[str, str]]
    gzip: bool = False
    faults: list[Fault] = field(default_factory=list)
    requests: list[dict[str, str]] = field(default_factory=list)
    chunk_bytes: int = 256
    # the HTTP headers of each request, parallel to ``requests`` (names in lower case)
    headers: list[dict[str, str]] = field(default_factory=list)
    # "http://127.0.0.1:PORT": answer every request with a redirect to the same path there
    redirect_to: str | None = None
    redirect_status: int = 302

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._server: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    # -- lifecycle

    def __enter__(self) -> FakeSoda:
        handler = _handler_for(self)
        self._server = _QuietServer(("127.0.0.1", 0), handler)
        self._thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True
        )
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        assert self._server is not None and self._thread is not None
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(5)

    @property
    def origin(self) -> str:
        assert self._server is not None
        return f"http://127.0.0.1:{self._server.server_address[1]}"

    @property
    def url(self) -> str:
        return f"{self.origin}{RESOURCE}"

    # -- what was asked

    def data_requests(self) -> list[dict[str, str]]:
        return [r for r in self.requests if r.get("$select") != "count(*)"]

    def count_requests(self) -> list[dict[str, str]]:
        return [r for r in self.requests if r.get("$select") == "count(*)"]

    def us101_rows(self) -> list[dict[str, str]]:
        return [r for r in self.rows if r["location"] == "us-101"]

    def take_fault(self, *, count: bool, offset: int | None) -> Fault | None:
        with self._lock:
            for f in self.faults:
                if f.times <= 0 or f.count != count:
                    continue
                if not count and f.offset is not None and f.offset != offset:
                    continue
                f.times -= 1
                return f
        return None


class _QuietServer(ThreadingHTTPServer):
    """A client that hangs up mid-answer (as the downloader does on a bad header) is fine."""

    daemon_threads = True

    def handle_error(self, request: object, client_address: object) -> None:
        if not isinstance(sys.exc_info()[1], (ConnectionError, TimeoutError)):
            super().handle_error(request, client_address)  # type: ignore[arg-type]


def _handler_for(soda: FakeSoda) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, format: str, *args: object) -> None:
            pass

        def _fail(self, status: int, message: str) -> None:
            body = json.dumps({"error": True, "message": message}).encode() + b"\n"
            self.send_response(status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Connection", "close")
            self.end_headers()
            self.wfile.write(body)
            self.close_connection = True

        def _redirect(self, location: str) -> None:
            self.send_response(soda.redirect_status)
            self.send_header("Location", location)
            self.send_header("Content-Length", "0")
            self.end_headers()

        def do_GET(self) -> None:
            parts = urllib.parse.urlsplit(self.path)
            query = urllib.parse.parse_qs(parts.query, keep_blank_values=True)
            params = {k: v[-1] for k, v in query.items()}
            with soda._lock:
                soda.requests.append(params)
                soda.headers.append({k.lower(): v for k, v in self.headers.items()})
            if soda.redirect_to is not None:
                return self._redirect(soda.redirect_to + self.path)
            if parts.path != RESOURCE:
                return self._fail(404, "not found")
            where = re.fullmatch(r"location='([^']*)'", params.get("$where", ""))
            if where is None:
                return self._fail(400, "expected $where=location='...'")
            rows = [r for r in soda.rows if r["location"] == where.group(1)]
            is_count = params.get("$select") == "count(*)"
            offset = int(params.get("$offset", "0"))
            fault = soda.take_fault(count=is_count, offset=None if is_count else offset)
            if fault is not None and fault.kind == "status":
                return self._fail(fault.status, "injected failure")
            if fault is not None and fault.kind == "hang":
                soda._stop.wait(fault.hang_s)
                self.close_connection = True
                return None
            if is_count:
                body = b'"count"\n"%d"\n' % len(rows)
            else:
                if params.get("$order") != ":id":
                    return self._fail(400, "paging needs a stable $order")
                columns = params.get("$select", ",".join(FIELDS)).split(",")
                if any(c not in FIELDS for c in columns):
                    return self._fail(400, "no such column")
                limit = int(params.get("$limit", "1000"))
                start = offset
                if fault is not None and fault.kind == "ignore_offset":
                    start = 0
                if fault is not None and fault.kind == "overlap":
                    start = max(0, offset - 1)
                page = rows[start : start + limit]
                if fault is not None and fault.kind == "drop_row" and page:
                    del page[len(page) // 2]
                if fault is not None and fault.kind == "bad_header":
                    columns = columns[:-1]
                body = soda_csv(columns, page)
            if soda.gzip:
                body = gzip.compress(body)
            self.send_response(200)
            self.send_header("Content-Type", "text/csv; charset=utf-8")
            self.send_header("Transfer-Encoding", "chunked")
            if soda.gzip:
                self.send_header("Content-Encoding", "gzip")
            self.end_headers()
            cut = fault.cut_bytes if fault is not None and fault.kind == "cut" else None
            sent = 0
            for chunk in _chunks(body, soda.chunk_bytes):
                if cut is not None and sent + len(chunk) > cut:
                    part = chunk[: cut - sent]
                    # announce the whole chunk, send part of it, hang up
                    self.wfile.write(b"%x\r\n" % len(chunk) + part)
                    self.wfile.flush()
                    self.close_connection = True
                    return None
                self.wfile.write(b"%x\r\n" % len(chunk) + chunk + b"\r\n")
                sent += len(chunk)
            self.wfile.write(b"0\r\n\r\n")
            return None

    return Handler


def _chunks(data: bytes, size: int) -> Iterator[bytes]:
    for i in range(0, len(data), size):
        yield data[i : i + size]


def closed_port_url() -> str:
    """A URL on 127.0.0.1 where nothing listens (connection refused)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"http://127.0.0.1:{port}{RESOURCE}"
