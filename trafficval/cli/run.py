"""``trafficval run``: ingest -> train -> validate -> report in one command."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from trafficval.cli.common import (
    EXIT_OK,
    HelpFormatter,
    add_config_arguments,
    positive_int,
    print_summary,
    resolve_config,
    run_guarded,
    seed_arg,
)
from trafficval.ingest import IngestError
from trafficval.policy import PolicyError

EPILOG = """\
examples:
  trafficval run                          # the files in data/ngsim/ -> reports/us101/
  trafficval run --data tests/data/ngsim/us101_commonroad_scenes.txt.gz --out reports/scenes
  trafficval run --demo                   # offline: synthetic traffic with a known answer
  trafficval run --seeds 3                # three training seeds: the spread of the headline
  trafficval run --data us101-*.csv --config calib/best.toml --out reports/calibrated
  trafficval run --data us101-*.csv --set validate.models=chosen
        # against the policy tables (the paper's literal procedure)
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="trafficval run",
        formatter_class=HelpFormatter,
        epilog=EPILOG,
        description="The whole job: read NGSIM files, train (or reuse) the level-k policies, "
        "make each level's observable action distribution (the level simulated, recorded "
        "through a 640 m window with NGSIM's noise, ingested like the data), validate every "
        "driver against them and write the report. Without --data it uses the files in "
        "data/ngsim/ (or $TRAFFICVAL_DATA); --demo runs the same path offline on synthetic "
        "traffic from known level-k drivers, recorded the same way, and adds the recovery "
        "proof to the report (no settings of its own: what it certifies is what real data "
        "get).",
    )
    p.add_argument("--data", nargs="+", metavar="PATH", default=None, help="NGSIM files")
    p.add_argument("--demo", action="store_true",
                   help="synthetic data with a known answer, on the real-data path with the "
                   "same settings: it switches no test (validate.method, the exact KS test "
                   "by default, is the same for real data and the demo)")  # fmt: skip
    p.add_argument("--out", default=None, metavar="reports/NAME",
                   help="report folder (default reports/us101, or reports/demo)")  # fmt: skip
    p.add_argument("--seed", type=seed_arg, default=None, help="seed (default: train.seed)")
    p.add_argument("--seeds", type=positive_int, default=1, metavar="N",
                   help="train N training seeds (train.seed + i * uncertainty.seed_stride), "
                   "validate against each and report the spread of the headline across them "
                   "(seeds.csv); the other sections use the first seed")  # fmt: skip
    p.add_argument("--retrain", action="store_true", help="train even if cached policies match")
    add_config_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.demo and args.data:
        build_parser().error("--demo and --data exclude each other")

    def body() -> int:
        from trafficval.api import run, run_out
        from trafficval.artifacts import check_output_dir
        from trafficval.pipeline import NoDataError

        config, _ = resolve_config(args)  # the demo runs the real-data path: no own settings
        out = run_out(args.out, demo=args.demo)
        check_output_dir(out, inputs=args.data or (), what="--out")
        t0 = time.perf_counter()

        def on_stage(name: str) -> None:
            if not args.quiet:
                print(f"[{time.perf_counter() - t0:6.1f} s] {name} ...", file=sys.stderr)

        try:
            from trafficval.cli.train import BarProgress

            summary = run(
                args.data, out, config, demo=args.demo, retrain=args.retrain,
                seed=args.seed, seeds=args.seeds, on_stage=on_stage,
                train_progress=BarProgress(args.quiet, config.train.levels),
            )  # fmt: skip
        except NoDataError as exc:
            print(f"trafficval: {exc}", file=sys.stderr)
            return 2
        rows = [
            ("data", ", ".join(p.name for p in summary.data)
             + (" (SYNTHETIC)" if summary.synthetic else "")),
            ("truth", str(summary.truth) if summary.truth else "-"),
            ("policies", "reused (same settings, seed, version and code)" if summary.policies_reused
             else "trained"),
            *summary.notes,
            *((f"{k} time", f"{v:.1f} s") for k, v in summary.stage_s.items()),
            ("report", str(summary.report)),
        ]  # fmt: skip
        print_summary(f"trafficval run -> {summary.out}", rows, quiet=args.quiet)
        if args.quiet:
            print(summary.report)
        return EXIT_OK

    from trafficval.validate import ValidationError

    return run_guarded(body, known=(IngestError, PolicyError, ValidationError))
