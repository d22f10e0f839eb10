"""``trafficval calibrate``: search reward and traffic settings against the data, on Ray."""

from __future__ import annotations

import argparse
import sys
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

EPILOG = """\
examples:
  trafficval calibrate --data data/ngsim/us101-*.txt --out calib
        # calibrate.budget (100) trials of the default space on a local Ray, all cores
  trafficval calibrate --data data/ngsim/us101-*.txt --out calib --budget 150
        # the same folder again: resumes, runs the 50 trials the budget still has
  trafficval calibrate --data scenes.txt.gz --out calib-grid --set calibrate.grid_points=3 \\
        --set 'calibrate.params=["reward.w_speed=0.5:8:log"]'
        # a 3-point grid of one setting instead of TPE
  ray start --head --num-cpus 2 --port 6380
  trafficval calibrate --data scenes.txt.gz --out calib --address 127.0.0.1:6380
        # trials as tasks of an existing Ray cluster (ray up cluster.yaml, KubeRay, ...)
  trafficval run --data scenes.txt.gz --config calib/best.toml
        # validate with the best trial's settings

writes DIR/trials.parquet (one row per trial, streamed as trials finish), DIR/best.toml
(loadable with --config), DIR/calibration.json, DIR/report/index.html, DIR/study.db (the
Optuna study a rerun resumes) and DIR/trials/NNNN/ (each trial's policies and models).
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="trafficval calibrate",
        description="Search the settings of calibrate.params (reward weights, traffic "
        "density, ...) that maximise the calibration score on one part of the drivers: the "
        "predictive log-likelihood per step of their actions under the equal mixture of the "
        "levels' observable models, minus the realism distances (speed, front gap, action "
        "classes, collisions) in units of their targets. The held-out drivers are scored the "
        "same way. Optuna's TPE (or a grid) proposes the trials; each trial trains levels "
        "1..K, makes their observable models and scores them, as one Ray task.",
        epilog=EPILOG,
        formatter_class=HelpFormatter,
    )
    p.add_argument("--data", nargs="+", required=True, metavar="FILE", help="NGSIM files")
    p.add_argument("--out", required=True, metavar="DIR", help="the search's folder")
    p.add_argument(
        "--budget", type=positive_int, default=None, metavar="N",
        help="trials in all, over every run in DIR (default calibrate.budget, 100)",
    )  # fmt: skip
    p.add_argument(
        "--workers", type=positive_int, default=None, metavar="W",
        help="CPUs of the local Ray (default: all cores); trials run on W // "
        "calibrate.cpus_per_trial of them at once",
    )  # fmt: skip
    p.add_argument(
        "--address", default=None, metavar="ADDR",
        help="join this Ray cluster (host:port of 'ray start --head', or 'auto') instead of "
        "starting a local one",
    )  # fmt: skip
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of the split and sampler (0)")
    add_config_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.address is not None and args.workers is not None:
        build_parser().error("--workers is for the local Ray; with --address the cluster's "
                             "CPUs are used")  # fmt: skip

    def body() -> int:
        from trafficval.artifacts import check_output_dir
        from trafficval.calibrate import calibrate

        check_output_dir(args.out, inputs=args.data, what="--out")
        config, _ = resolve_config(args)
        result = calibrate(
            args.data, args.out, config=config, budget=args.budget, workers=args.workers,
            address=args.address, seed=args.seed, quiet=args.quiet,
        )  # fmt: skip
        best = result.best
        rows = [
            ("trials", f"{len(result.trials)} of {result.budget} ({result.ran} run now): "
             f"{result.complete} complete, {result.failed} failed, "
             f"{result.interrupted} interrupted"),
        ]  # fmt: skip
        if best is not None:
            rows += [
                ("best trial", str(best["number"])),
                *((f"  {k}", f"{v:.6g}" if isinstance(v, float) else str(v))
                  for k, v in best["params"].items()),
                ("calibration score", f"{best['calib_score']:.4f}"),
                ("held-out score", f"{best['heldout_score']:.4f}"),
            ]  # fmt: skip
        else:
            rows.append(("best trial", "none complete (see the errors in trials.parquet)"))
        rows += [(f"{name} file" if name == "trials" else name, str(path))
                 for name, path in result.files.items()]  # fmt: skip
        print_summary(f"trafficval calibrate -> {result.out}", rows, quiet=args.quiet)
        if best is None:
            print("trafficval: error: no trial completed", file=sys.stderr)
            return 1
        return EXIT_OK

    from trafficval.calibration.score import ScoreError
    from trafficval.calibration.search import CalibrationError
    from trafficval.ingest import IngestError
    from trafficval.policy import PolicyError

    return run_guarded(body, known=(CalibrationError, ScoreError, IngestError, PolicyError))
