"""``trafficval validate``: KS-test drivers' actions against level-k policies."""

from __future__ import annotations

import argparse
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict

import pandas as pd

from trafficval.cli.common import (
    EXIT_OK,
    HelpFormatter,
    add_config_arguments,
    progress,
    resolve_config,
    run_guarded,
)
from trafficval.config import VALIDATE_METHODS
from trafficval.policy import Policy, PolicyError
from trafficval.validate import ValidationError

EPILOG = """\
examples:
  trafficval validate --steps steps.parquet --policies policies --out results.parquet
        # against the policy tables (the actions the drivers choose)
  trafficval validate --steps steps.parquet --policies reports/us101/models --out res.parquet
        # against a run's observable models (what `trafficval run` tests)
  trafficval validate --steps syn.parquet --policies policies --truth synthetic/truth.csv \\
        --out results.parquet --n-limit 3 5 --set validate.alpha=0.01
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="trafficval validate",
        formatter_class=HelpFormatter,
        epilog=EPILOG,
        description="Compare every driver's actions in every visited state with each "
        "policy (and the uniform baseline) by a discrete Kolmogorov-Smirnov test, and write "
        "the results table: one row per driver x state x model x n_limit.",
    )
    p.add_argument(
        "--steps",
        required=True,
        metavar="STEPS.parquet",
        help="decision-step table (trafficval ingest)",
    )
    p.add_argument(
        "--policies",
        required=True,
        metavar="DIR",
        help="folder of level-*.npz/.json policies (trafficval train)",
    )
    p.add_argument(
        "--method",
        choices=VALIDATE_METHODS,
        default=None,
        help="the test of each cell: discrete KS (exact, conover) or order-invariant "
        "(prob, llr, chisq) (default: validate.method, exact)",
    )
    p.add_argument(
        "--n-limit",
        dest="n_limits",
        type=int,
        nargs="+",
        default=None,
        metavar="N",
        help="visit limits (default: validate.n_limits, 1 3 5)",
    )
    p.add_argument(
        "--truth",
        default=None,
        metavar="truth.csv",
        help="generating level per driver (vehicle_id, level), adds true_level",
    )
    p.add_argument("--out", required=True, metavar="RESULTS.parquet", help="results table")
    add_config_arguments(p)
    return p


def headline_rows(headline: pd.DataFrame) -> list[tuple[str, str]]:
    """Mean per-driver percentage (and drivers) per model and set, one column per n_limit;
    the models by their reader's names (:func:`trafficval.validate.display_name`)."""
    from trafficval.validate import display_name

    limits = sorted(headline["n_limit"].unique())
    rows = [("mean % modelled (drivers)", "  ".join(f"{'n_limit ' + str(x):>18}" for x in limits))]
    for set_ in ("all", "common"):
        sub = headline[headline["set"] == set_]
        for model in sub["model"].cat.remove_unused_categories().cat.categories:
            cells = []
            for lim in limits:
                r = sub[(sub["model"] == model) & (sub["n_limit"] == lim)]
                cells.append(
                    f"{r['mean_pct'].iloc[0]:7.1f} ({int(r['drivers'].iloc[0]):>7,})"
                    if len(r)
                    else f"{'-':>18}"
                )
            rows.append(
                (f"{set_}: {display_name(str(model))}", "  ".join(f"{c:>18}" for c in cells))
            )
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body() -> int:
        from trafficval.api import validate
        from trafficval.artifacts import check_output_file
        from trafficval.policy import find_policies
        from trafficval.validate import write_results

        t0 = time.perf_counter()
        stems = find_policies(args.policies)
        policy_files = [s.with_suffix(ext) for s in stems for ext in (".npz", ".json")]
        inputs = [args.steps, *policy_files, *([args.truth] if args.truth else [])]
        check_output_file(args.out, inputs=inputs, what="--out")
        config, _ = resolve_config(
            args, {"validate": {"method": args.method, "n_limits": args.n_limits}}
        )
        vcfg = config.validate

        def bar(models: Iterable[Policy]) -> Iterable[Policy]:
            return progress(list(models), quiet=args.quiet, desc="validate", unit="model")

        val = validate(args.steps, args.policies, vcfg, truth=args.truth, progress=bar)
        val.metadata["config"]["population"] = asdict(config.population)  # for the report
        write_results(val, args.out)
        if not args.quiet:
            res = val.results
            drivers = len(res[["location", "period", "vehicle_id"]].drop_duplicates())
            print(f"trafficval validate -> {args.out}")
            print(
                f"  {drivers:,} drivers, {len(res):,} comparisons, models "
                f"{', '.join(res['model'].cat.categories)}; {vcfg.method} p-values, alpha "
                f"{vcfg.alpha:g}, floor {vcfg.floor:g} (driver floored: {vcfg.floor_driver}),"
                f" {time.perf_counter() - t0:.1f} s"
            )
            rows = headline_rows(val.headline)
            width = max(len(k) for k, _ in rows)
            for k, v in rows:
                print(f"  {k:<{width}}  {v}")
        return EXIT_OK

    return run_guarded(body, known=(PolicyError, ValidationError))
