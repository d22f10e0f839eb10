"""``trafficval download us101``: fetch the official NGSIM US-101 trajectories."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from trafficval.cli.common import EXIT_OK, HelpFormatter, print_summary, run_guarded
from trafficval.download import DownloadError

DATASETS = ("us101",)


EPILOG = """\
examples:
  trafficval download us101                 # -> data/ngsim/ (or $TRAFFICVAL_DATA)
  trafficval download us101 --out /data/ngsim --app-token TOKEN
  trafficval download us101 --force         # everything again, ignoring the checksums
"""


def build_parser() -> argparse.ArgumentParser:
    """The options of ``trafficval download``; defaults come from trafficval.download."""
    from trafficval import download as dl

    p = argparse.ArgumentParser(
        prog="trafficval download",
        formatter_class=HelpFormatter,
        epilog=EPILOG,
        description="Fetch the official NGSIM US-101 trajectories from data.transportation.gov "
        f"(Socrata dataset {dl.DATASET_ID}, Location = us-101) and write one verified CSV per "
        "study period (us101-0750am-0805am.csv, ...) that 'trafficval ingest' reads. The "
        "download is paged and resumable: re-run the same command after an interruption. "
        f"SHA-256 checksums are recorded in {dl.MANIFEST_NAME} and checked on later runs.",
    )
    p.add_argument("dataset", choices=DATASETS, help="what to fetch (only us101 for now)")
    p.add_argument(
        "--out", metavar="DIR", default=None,
        help="target folder (default: $TRAFFICVAL_DATA, else ./data/ngsim)",
    )  # fmt: skip
    p.add_argument(
        "--base-url", metavar="URL", default=dl.DEFAULT_BASE_URL,
        help="SODA CSV endpoint or site root (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--page-rows", metavar="N", type=int, default=dl.PAGE_ROWS,
        help="rows per request, the unit of resumption (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--retries", metavar="N", type=int, default=dl.RETRIES,
        help="retries of a failing request, with exponential back-off (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--timeout", metavar="SECONDS", type=float, default=dl.TIMEOUT_S,
        help="network time-out per socket operation (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--force", action="store_true",
        help="ignore recorded checksums and any partial download; download everything again",
    )  # fmt: skip
    p.add_argument(
        "--app-token", metavar="TOKEN", default=None,
        help="Socrata application token for higher rate limits, sent only to the base URL's "
        "host (default: $SOCRATA_APP_TOKEN)",
    )  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress bar, notices or summary")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body() -> int:
        from trafficval.artifacts import check_output_dir
        from trafficval.download import default_out_dir, download_us101

        out = check_output_dir(Path(args.out) if args.out else default_out_dir(), what="--out")

        def notice(message: str) -> None:
            if not args.quiet:
                print(f"trafficval download: {message}", file=sys.stderr)

        result = download_us101(
            out, base_url=args.base_url, page_rows=args.page_rows,
            progress=not args.quiet, retries=args.retries, timeout_s=args.timeout,
            force=args.force, app_token=args.app_token or os.environ.get("SOCRATA_APP_TOKEN"),
            log=notice,
        )  # fmt: skip
        status = "downloaded and verified" if result.fetched else "already present, verified"
        rows: list[tuple[str, object]] = [
            ("source", f"{result.source_url} (location = us-101)"),
            ("status", status),
            ("rows", f"{result.total_rows:,} (the server's count)"),
        ]
        for period in sorted(result.files):
            path = result.files[period]
            rows.append(
                (path.name, f"{result.rows[period]:,} rows  sha256 {result.sha256s[period]}")
            )
        rows += [
            ("folder", str(result.out_dir)),
            ("checksums", str(result.manifest)),
            ("next", f"trafficval ingest {result.out_dir / 'us101-*.csv'} "
                     "--out data/us101-steps.parquet   (or: trafficval run)"),
        ]  # fmt: skip
        print_summary(f"trafficval download us101 -> {result.out_dir}", rows, quiet=args.quiet)
        return EXIT_OK

    return run_guarded(body, known=(DownloadError,))
