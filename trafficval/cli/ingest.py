"""``trafficval ingest``: NGSIM files to a decision-step table."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from trafficval.cli.common import (
    EXIT_OK,
    HelpFormatter,
    add_config_arguments,
    print_summary,
    resolve_config,
    run_guarded,
)
from trafficval.ingest import IngestError

EPILOG = """\
examples:
  trafficval ingest data/ngsim/trajectories-*.txt --out steps.parquet
  trafficval ingest tests/data/ngsim/us101_commonroad_scenes.txt.gz --out scenes.parquet
        # the real US-101 scenes bundled with the tests
  trafficval ingest us101-0750am-0805am.csv --no-cache --out early.parquet
  trafficval ingest data/ngsim/*.txt --set ingest.kinematics=raw --out raw.parquet
        # the files' own speeds instead of the smoothed ones
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="trafficval ingest",
        formatter_class=HelpFormatter,
        epilog=EPILOG,
        description="Read NGSIM trajectory files (FHWA whitespace .txt or data.transportation.gov "
        ".csv, plain or in .zip/.gz/.bz2) and write the decision-step table: one row per "
        "driver per 1 s step, with its state and action.",
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help="NGSIM files")
    p.add_argument("--out", required=True, metavar="FILE.parquet", help="decision-step table")
    p.add_argument("--location", default=None, help="location filter (default: us-101)")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the cache")
    p.add_argument("--cache-dir", default=None, help="cache folder (default: $TRAFFICVAL_CACHE "
                   "or ~/.cache/trafficval)")  # fmt: skip
    add_config_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body() -> int:
        from pathlib import Path

        from tqdm import tqdm

        from trafficval.api import build_steps
        from trafficval.artifacts import check_output_file

        check_output_file(args.out, inputs=args.paths, what="--out")
        config, _ = resolve_config(args, {"ingest": {"location": args.location}})
        bar = tqdm(total=len(args.paths), desc="ingest", unit="file", leave=False,
                   disable=args.quiet or None)  # fmt: skip

        def on_file(name: str) -> None:
            bar.set_postfix_str(name)
            bar.update(1)

        try:
            _, _, summary = build_steps(
                args.paths, config,
                cache_dir=Path(args.cache_dir) if args.cache_dir else None,
                use_cache=False if args.no_cache else None, on_file=on_file, out=args.out,
            )  # fmt: skip
        finally:
            bar.close()
        print_summary(f"trafficval ingest -> {args.out}", summary.rows(), quiet=args.quiet)
        return EXIT_OK

    return run_guarded(body, known=(IngestError,))
