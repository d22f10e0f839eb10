"""``trafficval download us101`` against a local SODA stand-in (never the real site).

Every test talks to :class:`support.soda_server.FakeSoda` on 127.0.0.1, or to a
closed port, with short back-offs and time-outs so that no request loop can run long.
"""

from __future__ import annotations

import email.message
import io
import itertools
import json
import socket
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from support.soda_server import (
    FIELDS,
    ORIGINS_MS,
    FakeSoda,
    Fault,
    closed_port_url,
    ngsim_rows,
)

import trafficval.download as dl
from trafficval.artifacts import file_sha256
from trafficval.cli import main
from trafficval.download import (
    DownloadError,
    NetworkError,
    VerifyError,
    default_out_dir,
    download_us101,
    resource_url,
)
from trafficval.ingest import _CANONICAL, CSV_COLUMNS, read_source

FAST = {"backoff_s": 0.001, "retries": 2, "timeout_s": 5.0}
PAGE = 100  # 600 US-101 rows in the fixture: six pages


@pytest.fixture
def soda():
    with FakeSoda(ngsim_rows()) as server:
        yield server


def fetch(out: Path, soda: FakeSoda, **kw):
    return download_us101(out, base_url=soda.url, page_rows=PAGE, **{**FAST, **kw})


def outputs(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.glob("us101-*.csv"))}


def clean_copy(tmp_path: Path, rows) -> dict[str, bytes]:
    """What an uninterrupted download of ``rows`` writes."""
    with FakeSoda(rows) as server:
        fetch(tmp_path / "clean", server)
    return outputs(tmp_path / "clean")


def period_of(row: dict[str, str]) -> str:
    origin = int(row["global_time"]) - 100 * int(row["frame_id"])
    return {v: k for k, v in ORIGINS_MS.items()}[origin]


# ---------------------------------------------------------------- the normal case


def test_soda_field_names_are_the_ingest_columns() -> None:
    assert [_CANONICAL[f] for f in dl.FIELDS] == list(CSV_COLUMNS)
    assert dl.FIELDS == FIELDS


def test_one_verified_csv_per_period_that_ingest_reads(tmp_path: Path, soda: FakeSoda) -> None:
    out = tmp_path / "ngsim"
    result = fetch(out, soda)
    us101 = soda.us101_rows()
    assert result.fetched and result.total_rows == len(us101) == 600
    assert set(result.files) == set(ORIGINS_MS)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [f"us101-{p}.csv" for p in ORIGINS_MS] + ["us101-download.json"]
    )  # no part, temp or state files left
    manifest = json.loads((out / "us101-download.json").read_text())
    assert manifest["dataset"] == "8ect-6jqj" and manifest["total_rows"] == 600
    for period, path in result.files.items():
        assert path == out / f"us101-{period}.csv"
        assert result.sha256s[period] == file_sha256(path) == manifest["files"][period]["sha256"]
        want = {(int(r["vehicle_id"]), int(r["frame_id"])) for r in us101 if period_of(r) == period}
        assert result.rows[period] == len(want) == manifest["files"][period]["rows"]
        frames, stats = read_source(path)  # what `trafficval ingest` does with the file
        assert frames["period"].unique().tolist() == [period]
        assert frames["location"].unique().tolist() == ["us-101"]
        assert stats.rows_read == len(want) and stats.rows_other_locations == 0
        assert set(zip(frames["vehicle_id"], frames["frame"], strict=True)) == want
    # the queries: the count first, then every page once, in a stable order
    assert soda.requests[0] == {"$select": "count(*)", "$where": "location='us-101'"}
    pages = soda.data_requests()
    assert [int(r["$offset"]) for r in pages] == [0, 100, 200, 300, 400, 500]
    for r in pages:
        assert r["$order"] == ":id" and r["$where"] == "location='us-101'"
        assert r["$select"] == ",".join(FIELDS) and r["$limit"] == "100"


def test_rows_of_no_study_window_get_their_own_file(tmp_path: Path) -> None:
    rows = ngsim_rows()
    odd = [r for r in rows if r["location"] == "us-101" and r["vehicle_id"] == "1"][:40]
    for r in odd:
        r["global_time"] = str(int(r["global_time"]) - 3_600_000)  # an hour early
    with FakeSoda(rows) as server:
        result = fetch(tmp_path, server)
    assert result.rows["other-periods"] == len(odd)
    frames, _ = read_source(result.files["other-periods"])
    assert len(frames) == len(odd) and frames["period"].iat[0].startswith("t0-")
    assert sum(result.rows.values()) == 600


def test_gzip_answers_give_the_same_files(tmp_path: Path, soda: FakeSoda) -> None:
    with FakeSoda(ngsim_rows(), gzip=True) as zipped:
        fetch(tmp_path / "gz", zipped)
    fetch(tmp_path / "plain", soda)
    assert outputs(tmp_path / "gz") == outputs(tmp_path / "plain")


def test_progress_reports_rows_as_they_arrive(tmp_path: Path, soda: FakeSoda) -> None:
    seen: list[tuple[int, int]] = []
    fetch(tmp_path, soda, progress=lambda done, total: seen.append((done, total)))
    assert seen[0] == (0, 600) and seen[-1] == (600, 600)
    assert all(a[0] <= b[0] for a, b in itertools.pairwise(seen))
    assert len(seen) > 6  # streamed: several updates per page, not one per page


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_progress_bar_on_a_terminal_unless_quiet(
    tmp_path: Path, soda: FakeSoda, monkeypatch: pytest.MonkeyPatch
) -> None:
    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    fetch(tmp_path / "a", soda, progress=True)
    assert "us-101" in term.getvalue() and "/600" in term.getvalue()  # rows of the count
    quiet = _Terminal()
    monkeypatch.setattr(sys, "stderr", quiet)
    args = ["download", "us101", "--out", str(tmp_path / "b"), "--base-url", soda.url]
    assert main([*args, "--page-rows", "100", "--quiet"]) == 0
    assert quiet.getvalue() == ""


def test_a_site_root_base_url_gets_the_resource_path(tmp_path: Path, soda: FakeSoda) -> None:
    root = soda.url.split("/resource/")[0]
    assert resource_url(root) == resource_url(root + "/") == soda.url
    assert resource_url(soda.url + "?$limit=5") == soda.url
    assert dl.DEFAULT_BASE_URL == "https://data.transportation.gov/resource/8ect-6jqj.csv"
    with pytest.raises(DownloadError, match="expected an http"):
        resource_url("data.transportation.gov")
    assert download_us101(tmp_path, base_url=root, page_rows=PAGE, **FAST).total_rows == 600


def test_default_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("TRAFFICVAL_DATA", raising=False)
    assert default_out_dir() == Path("data/ngsim")
    monkeypatch.setenv("TRAFFICVAL_DATA", str(tmp_path / "elsewhere"))
    assert default_out_dir() == tmp_path / "elsewhere"


# ---------------------------------------------------------------- resumption


@pytest.mark.parametrize("zipped", [False, True], ids=["plain", "gzip"])
def test_an_interrupted_page_is_continued_by_a_rerun(tmp_path: Path, zipped: bool) -> None:
    rows = ngsim_rows()
    out = tmp_path / "ngsim"
    with FakeSoda(rows, gzip=zipped) as server:
        server.faults = [Fault("cut", offset=300, cut_bytes=700 if zipped else 1500)]
        with pytest.raises(NetworkError) as err:
            fetch(out, server, retries=0)
        msg = str(err.value)
        assert "connection closed mid-transfer" in msg and "re-run to resume" in msg
        assert not list(out.glob("us101-*.csv"))  # nothing under a final name
        before = len(server.requests)
        result = fetch(out, server)
        again = server.data_requests()[before - 1 :]  # -1: the count query
        first = int(again[0]["$offset"])
        assert 300 < first < 400 and int(again[0]["$limit"]) == 400 - first  # mid-page
        assert all(int(r["$offset"]) >= 300 for r in again)  # done pages not asked again
    assert result.total_rows == 600
    assert outputs(out) == clean_copy(tmp_path, rows)


def test_a_cut_is_retried_within_one_run(tmp_path: Path) -> None:
    rows = ngsim_rows()
    with FakeSoda(rows) as server:
        server.faults = [Fault("cut", offset=None, times=2, cut_bytes=900)]
        fetch(tmp_path / "ngsim", server, retries=2)
        first_page = [int(r["$offset"]) for r in server.data_requests()][:3]
        assert first_page[0] == 0 < first_page[1] < first_page[2] < 100  # continued twice
    assert outputs(tmp_path / "ngsim") == clean_copy(tmp_path, rows)


def test_an_unrecorded_append_is_undone_on_resume(
    tmp_path: Path, soda: FakeSoda, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Killed after a page went into the period files but before the state said so."""
    real = dl._Download.save_state
    calls = {"n": 0}

    def save_then_die(self, state):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] == 4:  # initial save, pages 0 and 100 saved; page 200 appended
            raise KeyboardInterrupt
        real(self, state)

    monkeypatch.setattr(dl._Download, "save_state", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        fetch(tmp_path / "ngsim", soda)
    monkeypatch.setattr(dl._Download, "save_state", real)
    logs: list[str] = []
    fetch(tmp_path / "ngsim", soda, log=logs.append)
    assert logs == ["resuming the download at row 300 of 600"]  # page 200's part was whole
    assert outputs(tmp_path / "ngsim") == clean_copy(tmp_path, ngsim_rows())


def test_a_changed_data_set_restarts_the_partial_download(tmp_path: Path) -> None:
    rows = ngsim_rows()
    with FakeSoda(rows) as server:
        server.faults = [Fault("cut", offset=300)]
        with pytest.raises(NetworkError):
            fetch(tmp_path / "ngsim", server, retries=0)
        added = [r for r in rows[:40] if r["location"] == "us-101"]
        extra = [dict(r, vehicle_id=str(100 + i)) for i, r in enumerate(added)]  # new keys
        server.rows = rows + extra
        n = len(server.us101_rows())
        logs: list[str] = []
        before = len(server.requests)
        result = fetch(tmp_path / "ngsim", server, log=logs.append)
        assert int(server.requests[before + 1]["$offset"]) == 0
    assert result.total_rows == n > 600
    assert any("data set changed, starting over" in m for m in logs)
    assert outputs(tmp_path / "ngsim") == clean_copy(tmp_path, server.rows)


def test_a_second_download_into_the_folder_is_refused(tmp_path: Path, soda: FakeSoda) -> None:
    fcntl = pytest.importorskip("fcntl")
    state = tmp_path / dl.STATE_DIR
    state.mkdir()
    with open(state / "lock", "a+b") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        with pytest.raises(DownloadError, match="another trafficval download"):
            fetch(tmp_path, soda)


# ---------------------------------------------------------------- verification


def test_changed_bytes_on_disk_are_a_checksum_mismatch(
    tmp_path: Path, soda: FakeSoda, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "ngsim"
    result = fetch(out, soda)
    path = result.files["0805am-0820am"]
    data = bytearray(path.read_bytes())
    i = data.index(b'"', 400) + 1
    data[i] = ord("9") if data[i] != ord("9") else ord("8")  # one digit changed
    path.write_bytes(bytes(data))
    before = len(soda.requests)
    with pytest.raises(VerifyError) as err:
        fetch(out, soda)
    msg = str(err.value)
    assert str(path) in msg and "SHA-256 mismatch" in msg and "--force" in msg
    assert result.sha256s["0805am-0820am"][:16] in msg
    assert len(soda.requests) == before  # checked on disk, no network
    code = main(["download", "us101", "--out", str(out), "--base-url", soda.url])
    err_text = capsys.readouterr().err.strip()
    assert code == 2 and err_text.startswith("trafficval: error: ") and "\n" not in err_text
    assert "SHA-256 mismatch" in err_text
    assert fetch(out, soda, force=True).sha256s == result.sha256s  # --force repairs


def test_intact_files_are_verified_without_the_network(tmp_path: Path, soda: FakeSoda) -> None:
    first = fetch(tmp_path, soda)
    second = download_us101(tmp_path, base_url=closed_port_url(), page_rows=PAGE, **FAST)
    assert not second.fetched and second.sha256s == first.sha256s
    assert second.rows == first.rows and second.total_rows == 600


def test_a_deleted_file_is_fetched_again_and_checked(tmp_path: Path) -> None:
    rows = ngsim_rows()
    with FakeSoda(rows) as server:
        first = fetch(tmp_path, server)
        first.files["0750am-0805am"].unlink()
        again = fetch(tmp_path, server)
        assert again.fetched and again.sha256s == first.sha256s
        # the server's data change: the re-fetched file no longer matches the record
        first.files["0750am-0805am"].unlink()
        early = [r for r in server.us101_rows() if period_of(r) == "0750am-0805am"]
        early[0]["v_vel"] = "12.34"
        with pytest.raises(VerifyError, match="differ from the download recorded"):
            fetch(tmp_path, server)
        assert not first.files["0750am-0805am"].exists()
        forced = fetch(tmp_path, server, force=True)
    assert forced.sha256s["0750am-0805am"] != first.sha256s["0750am-0805am"]
    assert forced.sha256s["0805am-0820am"] == first.sha256s["0805am-0820am"]
    recorded = json.loads((tmp_path / "us101-download.json").read_text())["files"]
    assert recorded["0750am-0805am"]["sha256"] == forced.sha256s["0750am-0805am"]


def test_a_page_with_a_wrong_row_count_is_a_verification_error(tmp_path: Path) -> None:
    rows = ngsim_rows()
    with FakeSoda(rows) as server:
        server.faults = [Fault("drop_row", offset=200)]
        with pytest.raises(VerifyError) as err:
            fetch(tmp_path / "ngsim", server)
        msg = str(err.value)
        assert "page at row 200 has 99 rows, expected 100" in msg and "re-run" in msg
        assert not list((tmp_path / "ngsim").glob("us101-*.csv"))
        before = len(server.requests)
        fetch(tmp_path / "ngsim", server)  # the bad page is fetched again, whole
        assert [int(r["$offset"]) for r in server.requests[before + 1 :]] == [200, 300, 400, 500]
    assert outputs(tmp_path / "ngsim") == clean_copy(tmp_path, rows)


def test_unexpected_columns_are_a_verification_error(tmp_path: Path, soda: FakeSoda) -> None:
    soda.faults = [Fault("bad_header", offset=0)]
    with pytest.raises(VerifyError, match=r"expected NGSIM columns \(missing location\)"):
        fetch(tmp_path, soda)


def test_a_page_that_is_not_ngsim_csv_is_fetched_again_next_time(tmp_path: Path) -> None:
    rows = ngsim_rows()
    with FakeSoda(rows) as server:
        bad = server.us101_rows()[250]
        good, bad["global_time"] = bad["global_time"], "n/a"
        with pytest.raises(VerifyError, match="page at row 200 is not readable NGSIM CSV"):
            fetch(tmp_path / "ngsim", server)
        bad["global_time"] = good
        before = len(server.requests)
        fetch(tmp_path / "ngsim", server)
        assert int(server.requests[before + 1]["$offset"]) == 200
    assert outputs(tmp_path / "ngsim") == clean_copy(tmp_path, rows)


def test_an_empty_answer_to_the_count_is_an_error(tmp_path: Path) -> None:
    with FakeSoda([r for r in ngsim_rows() if r["location"] != "us-101"]) as server:
        with pytest.raises(VerifyError, match="no rows for location='us-101'"):
            fetch(tmp_path, server)


def test_a_server_that_ignores_offset_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Six copies of page 1 add up to the right count: only the rows can tell."""
    rows = ngsim_rows()
    out = tmp_path / "ngsim"
    with FakeSoda(rows) as server:
        server.faults = [Fault("ignore_offset", times=100)]
        with pytest.raises(VerifyError) as err:
            fetch(out, server)
        msg = str(err.value)
        assert "\n" not in msg
        assert "the server ignored $offset: the page at offset 100 repeats the rows " in msg
        assert "from offset 0" in msg
        assert [int(r["$offset"]) for r in server.data_requests()] == [0, 100]  # stopped there
        assert not list(out.glob("us101-*.csv")) and not (out / dl.MANIFEST_NAME).exists()
        args = ["download", "us101", "--out", str(out), "--base-url", server.url]
        assert main([*args, "--page-rows", "100", "--quiet"]) == 2
        err_text = capsys.readouterr().err.strip()
        assert err_text.startswith("trafficval: error: ") and "\n" not in err_text
        assert "ignored $offset" in err_text
        server.faults = []  # the server mended: the re-run resumes with what was good
        before = len(server.requests)
        fetch(out, server)
        assert [int(r["$offset"]) for r in server.requests[before + 1 :]] == [100, 200, 300,
                                                                              400, 500]  # fmt: skip
    assert outputs(out) == clean_copy(tmp_path, rows)


def test_a_resumed_page_that_starts_again_from_the_top_is_refused(tmp_path: Path) -> None:
    """A cut page asked for again at ``offset + rows held`` must not get its start again."""
    rows = ngsim_rows()
    out = tmp_path / "ngsim"
    with FakeSoda(rows) as server:
        server.faults = [Fault("cut", offset=0, cut_bytes=1500), Fault("ignore_offset", times=100)]
        with pytest.raises(VerifyError) as err:
            fetch(out, server, retries=2)
        resumed = int(server.data_requests()[1]["$offset"])
        assert 0 < resumed < 100
        assert f"the page at offset {resumed} repeats the rows from offset 0" in str(err.value)
        assert not list(out.glob("us101-*.csv")) and not (out / dl.MANIFEST_NAME).exists()
        server.faults = []
        fetch(out, server)
    assert outputs(out) == clean_copy(tmp_path, rows)


def test_pages_that_share_rows_are_refused_as_duplicates(tmp_path: Path) -> None:
    """Pages cut from ``$offset - 1``: every first row is new, the count is right."""
    rows = ngsim_rows()
    out = tmp_path / "ngsim"
    with FakeSoda(rows) as server:
        server.faults = [Fault("overlap", times=100)]
        with pytest.raises(VerifyError) as err:
            fetch(out, server)
        msg = str(err.value)
        # row 99 ends page 0 and starts page 100; the later shifts cancel out, row 599 is lost
        assert "\n" not in msg and "duplicate rows" in msg and "1 repeated row in all" in msg
        assert "$offset" in msg and "re-run" in msg
        assert not list(out.glob("us101-*.csv")) and not (out / dl.MANIFEST_NAME).exists()
        server.faults = []
        before = len(server.requests)
        fetch(out, server)  # the bad pages were discarded: all fetched again
        assert [int(r["$offset"]) for r in server.requests[before + 1 :]] == [0, 100, 200, 300,
                                                                              400, 500]  # fmt: skip
    assert outputs(out) == clean_copy(tmp_path, rows)


def _manifest_variants(good: str) -> dict[str, str]:
    data = json.loads(good)
    no_files = dict(data, files={}, total_rows=0)
    no_total = {k: v for k, v in data.items() if k != "total_rows"}
    wrong_total = dict(data, total_rows=data["total_rows"] + 1)
    period = sorted(data["files"])[0]
    moved = dict(data["files"][period], file="../elsewhere.csv")
    outside = dict(data, files={**data["files"], period: moved})
    return {
        "empty": "", "blank": "  \n", "garbled": good[: len(good) // 2], "a list": "[]",
        "no files": json.dumps(no_files), "files a list": json.dumps(dict(data, files=[])),
        "no total": json.dumps(no_total), "wrong total": json.dumps(wrong_total),
        "file outside": json.dumps(outside),
    }  # fmt: skip


@pytest.mark.parametrize(
    "variant", ["empty", "blank", "garbled", "a list", "no files", "files a list", "no total",
                "wrong total", "file outside"],
)  # fmt: skip
def test_a_manifest_that_records_nothing_is_never_success(
    tmp_path: Path, soda: FakeSoda, capsys: pytest.CaptureFixture[str], variant: str
) -> None:
    out = tmp_path / "ngsim"
    first = fetch(out, soda)
    manifest = out / dl.MANIFEST_NAME
    manifest.write_text(_manifest_variants(manifest.read_text())[variant])
    with pytest.raises(VerifyError) as err:
        fetch(out, soda)
    msg = str(err.value)
    assert msg.startswith(f"{manifest}: ") and "\n" not in msg and "--force" in msg
    with pytest.raises(VerifyError):
        dl.verify_files(out)
    code = main(["download", "us101", "--out", str(out), "--base-url", soda.url])
    cap = capsys.readouterr()
    assert code == 2 and "already present" not in cap.out
    repaired = fetch(out, soda, force=True)
    assert repaired.fetched and repaired.sha256s == first.sha256s and len(repaired.files) == 3


def test_a_manifest_with_no_files_in_an_empty_folder_is_not_a_download(
    tmp_path: Path, soda: FakeSoda, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "ngsim"
    out.mkdir()
    (out / dl.MANIFEST_NAME).write_text(json.dumps(
        {"format": 1, "dataset": "8ect-6jqj", "location": "us-101", "source_url": soda.url,
         "total_rows": 0, "files": {}}
    ))  # fmt: skip
    code = main(["download", "us101", "--out", str(out), "--base-url", soda.url])
    cap = capsys.readouterr()
    assert code == 2 and "already present, verified" not in cap.out
    assert "lists no files" in cap.err and "--force" in cap.err
    assert main(["download", "us101", "--out", str(out), "--base-url", soda.url,
                 "--page-rows", "100", "--force"]) == 0  # fmt: skip
    assert "downloaded and verified" in capsys.readouterr().out
    assert len(outputs(out)) == 3


# ---------------------------------------------------------------- the app token


@pytest.mark.parametrize("status", [301, 302, 307, 308])
def test_the_app_token_never_follows_a_redirect_to_another_origin(
    tmp_path: Path, status: int
) -> None:
    rows = ngsim_rows()
    token = "s3cret-app-token"
    out = tmp_path / "ngsim"
    with FakeSoda(rows) as other, FakeSoda(rows, redirect_status=status) as front:
        front.redirect_to = other.origin  # another port: another origin
        result = fetch(out, front, app_token=token)
        assert len(front.requests) == len(other.requests) == 7  # the count and six pages
        assert other.requests == front.requests  # the same queries, answered there
        assert all(h.get("x-app-token") == token for h in front.headers)
        assert not [h for h in other.headers if token in json.dumps(h)]
    assert result.fetched and result.total_rows == 600 and result.source_url == front.url
    assert dl.verify_files(out) == []
    assert outputs(out) == clean_copy(tmp_path, rows)


def test_the_cli_token_from_the_environment_stays_home(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    token = "env-app-token"
    monkeypatch.setenv("SOCRATA_APP_TOKEN", token)
    with FakeSoda(ngsim_rows()) as other, FakeSoda(ngsim_rows()) as front:
        front.redirect_to = other.origin
        args = ["download", "us101", "--out", str(tmp_path), "--base-url", front.url]
        assert main([*args, "--page-rows", "100", "--quiet"]) == 0
        assert front.headers and all(h.get("x-app-token") == token for h in front.headers)
        assert other.headers and not [h for h in other.headers if token in json.dumps(h)]


def test_where_a_redirect_may_take_the_token() -> None:
    base = "https://data.example.org/resource/8ect-6jqj.csv"
    home = dl._origin(base)

    def follow(to: str, *, frm: str = base, token: str | None = "tok") -> str | None:
        handler = dl._TokenRedirects(token, home)
        request = dl._request(frm, token, home)
        new = handler.redirect_request(
            request, io.BytesIO(b""), 302, "Found", email.message.Message(), to
        )
        assert isinstance(new, urllib.request.Request) and new.full_url == to
        sent = {k.lower(): v for k, v in new.header_items()}
        assert "user-agent" in sent  # the other headers are kept
        return sent.get("x-app-token")

    assert dl._request(base, "tok", home).get_header("X-app-token") == "tok"
    assert dl._request("https://mirror.example.net/x.csv", "tok", home).get_header(
        "X-app-token") is None  # fmt: skip
    assert follow("https://data.example.org/resource/other.csv?$limit=5") == "tok"
    assert follow("https://DATA.example.org:443/resource/x.csv") == "tok"  # same origin
    assert follow("https://mirror.example.net/resource/x.csv") is None  # another host
    assert follow("https://data.example.org:8443/resource/x.csv") is None  # another port
    assert follow("https://data.example.org.evil.test/x.csv") is None
    # back home after a hop elsewhere: home may have the token again
    assert follow(base, frm="https://mirror.example.net/x.csv") == "tok"
    with pytest.raises(NetworkError, match=r"redirect from https to http .*app token"):
        follow("http://data.example.org/resource/x.csv")
    with pytest.raises(NetworkError, match="from https to http"):
        follow("http://mirror.example.net/x.csv")
    # without a token there is nothing to protect
    assert follow("http://mirror.example.net/x.csv", token=None) is None


# ---------------------------------------------------------------- network errors


def test_http_500_then_success_is_retried(tmp_path: Path, soda: FakeSoda) -> None:
    soda.faults = [Fault("status", count=True, status=503), Fault("status", times=2, status=500)]
    result = fetch(tmp_path, soda, retries=2)
    assert result.total_rows == 600
    assert len(soda.count_requests()) == 2 and len(soda.data_requests()) == 6 + 2


def test_http_500_beyond_the_retries_is_reported(tmp_path: Path, soda: FakeSoda) -> None:
    soda.faults = [Fault("status", offset=100, times=10, status=500)]
    with pytest.raises(NetworkError, match=r"HTTP 500 .*page at row 100, after 3 attempts"):
        fetch(tmp_path, soda, retries=2)
    assert len(soda.data_requests()) == 1 + 3


def test_http_404_is_not_retried(tmp_path: Path, soda: FakeSoda) -> None:
    wrong = soda.url.replace("8ect-6jqj", "xxxx-xxxx")
    with pytest.raises(NetworkError, match=r"cannot reach 127\.0\.0\.1:\d+ \(HTTP 404"):
        download_us101(tmp_path, base_url=wrong, **FAST)
    assert len(soda.requests) == 1


def test_unreachable_server_is_one_plain_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(dl, "BACKOFF_S", 0.001)
    out = tmp_path / "ngsim"
    url = closed_port_url()
    t0 = time.monotonic()
    code = main(["download", "us101", "--out", str(out), "--base-url", url, "--retries", "1"])
    assert time.monotonic() - t0 < 5
    cap = capsys.readouterr()
    err = cap.err.strip()
    assert code == 2 and cap.out == "" and "\n" not in err
    assert err.startswith("trafficval: error: cannot reach 127.0.0.1:")
    assert "connection refused" in err and "check the network" in err
    assert "download the CSV by hand from https://data.transportation.gov/" in err
    assert f"put it in {out}/" in err


def test_a_name_that_does_not_resolve_is_named(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_dns(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")

    monkeypatch.setattr(socket, "getaddrinfo", no_dns)
    with pytest.raises(NetworkError, match=r"cannot reach data\.example\.invalid \(name not"):
        download_us101(tmp_path, base_url="http://data.example.invalid", **{**FAST, "retries": 0})


def test_a_silent_server_times_out(tmp_path: Path, soda: FakeSoda) -> None:
    soda.faults = [Fault("hang", count=True, times=5, hang_s=3.0)]
    t0 = time.monotonic()
    with pytest.raises(NetworkError, match=r"\(timed out, after 2 attempts\)"):
        fetch(tmp_path, soda, retries=1, timeout_s=0.2)
    assert time.monotonic() - t0 < 2.0


# ---------------------------------------------------------------- command line


def test_cli_prints_a_summary_and_is_silent_with_quiet(
    tmp_path: Path, soda: FakeSoda, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "ngsim"
    args = ["download", "us101", "--out", str(out), "--base-url", soda.url, "--page-rows", "100"]
    assert main(args) == 0
    text = capsys.readouterr().out
    manifest = json.loads((out / "us101-download.json").read_text())
    assert "600" in text and str(out) in text and "downloaded and verified" in text
    for entry in manifest["files"].values():
        assert entry["file"] in text and entry["sha256"] in text
    assert f"trafficval ingest {out}/us101-*.csv --out" in text and "trafficval run" in text
    files = [str(out / e["file"]) for e in manifest["files"].values()]  # the "next" command
    assert main(["ingest", *files, "--out", str(tmp_path / "steps.parquet"), "--quiet"]) == 0
    assert main(args) == 0
    assert "already present, verified" in capsys.readouterr().out
    assert main([*args, "--quiet"]) == 0
    assert capsys.readouterr() == ("", "")


def test_a_folder_that_cannot_be_written_is_one_line(tmp_path: Path, soda: FakeSoda) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(DownloadError, match="cannot write the download to"):
        fetch(blocker / "ngsim", soda)


def test_cli_rejects_bad_numbers(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["download", "us101", "--out", str(tmp_path), "--page-rows", "0"])
    err = capsys.readouterr().err
    assert code == 2 and "page rows must be >= 1" in err
    with pytest.raises(SystemExit):
        main(["download", "i80"])
