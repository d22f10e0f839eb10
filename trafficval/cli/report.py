"""``trafficval report``: a results table to figures, index.html, summary.md and CSVs."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from trafficval.cli.common import (
    EXIT_OK,
    HelpFormatter,
    add_config_arguments,
    resolve_config,
    run_guarded,
)
from trafficval.validate import ValidationError

EPILOG = """\
examples:
  trafficval report --results results.parquet --steps steps.parquet --out reports/mine
  trafficval report --results results.parquet --out reports/print --set report.dpi=300
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="trafficval report",
        formatter_class=HelpFormatter,
        epilog=EPILOG,
        description="Write the validation report: index.html (self-contained), summary.md, "
        "the figures as PNG and the tables as CSV.",
    )
    p.add_argument(
        "--results",
        required=True,
        metavar="RESULTS.parquet",
        help="results table (trafficval validate)",
    )
    p.add_argument(
        "--steps",
        default=None,
        metavar="STEPS.parquet",
        help="decision-step table, for the data figures (gaps, accelerations)",
    )
    p.add_argument("--out", required=True, metavar="reports/NAME", help="report folder")
    add_config_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body() -> int:
        from trafficval.api import write_report
        from trafficval.artifacts import check_output_dir

        inputs = [args.results, *([args.steps] if args.steps else [])]
        check_output_dir(args.out, inputs=inputs, what="--out")
        config, _ = resolve_config(args)
        files = write_report(args.results, args.out, args.steps, config)
        if not args.quiet:
            print(
                f"trafficval report -> {files.html} ({len(files.figures)} figures, "
                f"{len(files.tables)} tables, summary.md)"
            )
        return EXIT_OK

    return run_guarded(body, known=(ValidationError,))
