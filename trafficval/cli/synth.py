"""``trafficval synth``: synthetic NGSIM traffic from a known mixture of level-k drivers."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from trafficval.cli.common import (
    EXIT_OK,
    HelpFormatter,
    add_config_arguments,
    minutes_arg,
    print_summary,
    resolve_config,
    run_guarded,
    seed_arg,
)
from trafficval.config import NOISE_MODELS
from trafficval.policy import PolicyError


def _window_arg(text: str) -> float:
    """An argparse type: a window length in metres, finite and >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected metres, got {text!r}") from None
    if not 0.0 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a length >= 0 m, got {text}")
    return value


def _weight_arg(text: str) -> float:
    """An argparse type: a mixture weight, a positive finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"a weight must be positive, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="trafficval synth",
        description="Simulate US-101-like traffic whose drivers are a known mixture (equal, "
        "or --weights) of level-k drivers, record it as NGSIM would (a 640 m window of a "
        "longer ring, a new vehicle id per passage, NGSIM's measurement noise) and write it "
        "as an NGSIM trajectory file (DIR/synthetic-us101.txt.gz) with DIR/truth.csv "
        "(vehicle id -> level). Level 0 is the rule; levels >= 1 come from --policies "
        "(trained there first if missing).",
        epilog="examples:\n"
        "  trafficval synth --out synthetic                 # like NGSIM: window, noise\n"
        "  trafficval synth --out clean --noise none        # the window, no noise\n"
        "  trafficval synth --out ring --window 0           # the whole ring, one id per "
        "driver, noise-free (synthetic-us101.txt)\n"
        "  trafficval synth --out mix --weights 15 45 25 15 # 15/45/25/15% of levels 0-3",
        formatter_class=HelpFormatter,
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--minutes", type=minutes_arg, default=None,
        help="simulated minutes (default synth.minutes, 10)",
    )  # fmt: skip
    p.add_argument(
        "--window", type=_window_arg, default=None, metavar="M",
        help="record only [0, M) m of the ring, a new id per passage (default synth.window_m, "
        "640, the US-101 study area); 0 records the whole ring noise-free",
    )  # fmt: skip
    p.add_argument(
        "--noise", choices=NOISE_MODELS, default=None,
        help="measurement noise on positions and speeds (default synth.noise, ngsim: the model "
        "estimated from the real slices, trafficval/measurement.py)",
    )  # fmt: skip
    p.add_argument(
        "--levels",
        type=int,
        nargs="+",
        default=[0, 1, 2, 3],
        help="levels to mix (default 0 1 2 3)",
    )
    p.add_argument(
        "--weights", type=_weight_arg, nargs="+", default=None, metavar="W",
        help="one positive weight per --levels entry, normalised: the share of each level "
        "(default synth.weights; none: an equal mixture)",
    )  # fmt: skip
    p.add_argument("--envs", type=int, default=None, help="rings (default synth.envs, 4)")
    p.add_argument(
        "--policies", default=None, metavar="DIR",
        help="policy folder (default: DIR/policies, trained with the train settings if missing)",
    )  # fmt: skip
    p.add_argument("--seed", type=seed_arg, default=None, help="seed (default: train.seed)")
    add_config_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.weights is not None and len(args.weights) != len(args.levels):
        parser.error(
            f"--weights: {len(args.weights)} weight(s) for {len(args.levels)} level(s) "
            f"(--levels {' '.join(map(str, args.levels))}): give one weight per level"
        )
    if args.weights is not None and len(set(args.levels)) != len(args.levels):
        parser.error(f"--levels: a level appears twice ({' '.join(map(str, args.levels))})")

    def body() -> int:
        from dataclasses import replace
        from pathlib import Path

        from tqdm import tqdm

        from trafficval.artifacts import check_output_dir
        from trafficval.synth import ensure_policies, mixture_weights, synthesize

        check_output_dir(args.out, what="--out")
        config, _ = resolve_config(args)
        synth = config.synth
        if args.window is not None:
            synth = replace(synth, window_m=args.window)
        if args.noise is not None:
            synth = replace(synth, noise=args.noise)
        if args.weights is not None:  # in the levels' order, as synth.weights
            by_level = dict(zip(args.levels, args.weights, strict=True))
            synth = replace(synth, weights=tuple(by_level[k] for k in sorted(by_level)))
        config = replace(config, synth=synth)
        mixture_weights(sorted(set(args.levels)), config.synth.weights)  # before training
        seed = config.train.seed if args.seed is None else args.seed
        out = Path(args.out)
        pol_dir = Path(args.policies) if args.policies else out / "policies"
        from trafficval.cli.train import BarProgress

        bars = BarProgress(args.quiet, max(args.levels))
        policies = ensure_policies(pol_dir, args.levels, config, progress=bars)
        minutes = config.synth.minutes if args.minutes is None else args.minutes
        n_steps = max(1, round(minutes * 60.0 / config.sim.step_s))
        with tqdm(total=n_steps, desc="simulate", unit="step", leave=False,
                  disable=args.quiet or None) as bar:  # fmt: skip
            result = synthesize(
                out, policies, config, minutes=minutes, envs=args.envs, seed=seed,
                on_step=lambda _k: bar.update(1),
            )  # fmt: skip
        shares = mixture_weights(result.levels, config.synth.weights)
        rows = [
            ("levels", " ".join(map(str, result.levels))),
            ("weights (vehicles per ring)", " ".join(f"{w:.3g}" for w in shares)),
            *result.summary.rows_for_print(),
        ]
        print_summary(f"trafficval synth -> {out}", rows, quiet=args.quiet)
        return EXIT_OK

    return run_guarded(body, known=(PolicyError, ValueError, OSError))
