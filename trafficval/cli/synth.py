"""``trafficval synth``: synthetic NGSIM traffic from a known mixture of level-k drivers."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from trafficval.cli.common import (
    EXIT_OK,
    add_config_arguments,
    minutes_arg,
    print_summary,
    resolve_config,
    run_guarded,
    seed_arg,
)
from trafficval.policy import PolicyError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="trafficval synth",
        description="Simulate US-101-like ring traffic whose drivers are a known, equal mixture "
        "of level-k drivers and write it as an NGSIM trajectory file "
        "(DIR/synthetic-us101.txt) with DIR/truth.csv (vehicle id -> level). Level 0 is the "
        "rule; levels >= 1 come from --policies (trained there first if missing).",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--minutes", type=minutes_arg, default=10.0, help="simulated minutes (default 10)"
    )
    p.add_argument(
        "--levels",
        type=int,
        nargs="+",
        default=[0, 1, 2, 3],
        help="levels to mix (default 0 1 2 3)",
    )
    p.add_argument(
        "--envs", type=int, default=4, help="rings of sim.n_vehicles drivers (default 4)"
    )
    p.add_argument(
        "--policies", default=None, metavar="DIR",
        help="policy folder (default: DIR/policies, trained with the train settings if missing)",
    )  # fmt: skip
    p.add_argument("--seed", type=seed_arg, default=None, help="seed (default: train.seed)")
    add_config_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body() -> int:
        from pathlib import Path

        from tqdm import tqdm

        from trafficval.artifacts import check_output_dir
        from trafficval.synth import ensure_policies, synthesize

        check_output_dir(args.out, what="--out")
        config, _ = resolve_config(args)
        seed = config.train.seed if args.seed is None else args.seed
        out = Path(args.out)
        pol_dir = Path(args.policies) if args.policies else out / "policies"
        from trafficval.cli.train import BarProgress

        bars = BarProgress(args.quiet, max(args.levels))
        policies = ensure_policies(pol_dir, args.levels, config, progress=bars)
        n_steps = max(1, round(args.minutes * 60.0 / config.sim.step_s))
        with tqdm(total=n_steps, desc="simulate", unit="step", leave=False,
                  disable=args.quiet or None) as bar:  # fmt: skip
            result = synthesize(
                out, policies, config, minutes=args.minutes, envs=args.envs, seed=seed,
                on_step=lambda _k: bar.update(1),
            )  # fmt: skip
        rows = [("levels", " ".join(map(str, result.levels))), *result.summary.rows_for_print()]
        print_summary(f"trafficval synth -> {out}", rows, quiet=args.quiet)
        return EXIT_OK

    return run_guarded(body, known=(PolicyError, ValueError, OSError))
