"""``trafficval sim``: simulated traffic exported in the NGSIM format.

All vehicles follow one policy (``--policy DIR/level-2``; ``level-0`` or nothing
for the level-0 rule). The output is an FHWA whitespace NGSIM file that
``trafficval ingest`` reads like the real data, with a ``<stem>.meta.json``
sidecar (settings, seed, counts); see :mod:`trafficval.sim.export`.
"""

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
from trafficval.policy import PolicyError

EPILOG = """\
examples:
  trafficval sim --out level0.txt --minutes 5            # the level-0 rule
  trafficval sim --policy policies/level-2 --out run.txt --minutes 5 --envs 4
  trafficval ingest run.txt --out run.parquet            # read back like NGSIM data
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="trafficval sim",
        formatter_class=HelpFormatter,
        epilog=EPILOG,
        description="Simulate ring-road traffic with every vehicle following one policy and "
        "write it as an NGSIM trajectory file (FHWA whitespace layout, feet, 10 Hz).",
    )
    p.add_argument(
        "--policy",
        default="level-0",
        metavar="PATH",
        help="policy stem (e.g. policies/level-2) or 'level-0' for the rule (default)",
    )
    p.add_argument("--out", required=True, metavar="FILE.txt", help="NGSIM output file")
    p.add_argument("--minutes", type=minutes_arg, required=True, help="simulated minutes")
    p.add_argument(
        "--vehicles", type=int, default=None, help="vehicles per ring (default: sim.n_vehicles)"
    )
    p.add_argument(
        "--envs",
        type=int,
        default=1,
        help="independent rings, laid end to end in the file (default 1)",
    )
    p.add_argument("--seed", type=seed_arg, default=None, help="seed (default: train.seed)")
    p.add_argument(
        "--seam",
        choices=("ghosts", "cut"),
        default="ghosts",
        help="how the ring is cut open (default ghosts: exact neighbours)",
    )
    add_config_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body() -> int:
        from pathlib import Path

        from tqdm import tqdm

        from trafficval.artifacts import check_output_file
        from trafficval.config import ConfigError
        from trafficval.policy import load_policy
        from trafficval.sim.core import BatchedSim
        from trafficval.sim.drivers import driver_for
        from trafficval.sim.export import simulate, write_ngsim

        stem = Path(args.policy).with_suffix("")
        inputs = [stem.with_suffix(".npz"), stem.with_suffix(".json")]
        out = check_output_file(args.out, inputs=inputs, what="--out")
        check_output_file(out.with_name(out.stem + ".meta.json"), inputs=inputs, what="sidecar")
        config, _ = resolve_config(args, {"sim": {"n_vehicles": args.vehicles}})
        if args.envs < 1:
            raise ConfigError(f"--envs must be >= 1, got {args.envs}")
        n_steps = max(1, round(args.minutes * 60.0 / config.sim.step_s))
        policy = None
        if args.policy not in ("level-0", "0"):
            policy = load_policy(args.policy, spaces=config.spaces)
        seed = config.train.seed if args.seed is None else args.seed
        try:
            sim = BatchedSim.from_config(
                config, args.envs, drivers=[driver_for(policy, config.spaces)], seed=seed
            )
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        disable = args.quiet or None
        with tqdm(total=n_steps, desc="simulate", unit="step", leave=False, disable=disable) as bar:
            run = simulate(sim, n_steps, on_step=lambda _k: bar.update(1))
        with tqdm(
            total=n_steps + 1, desc="write", unit="step", leave=False, disable=disable
        ) as bar:
            summary = write_ngsim(
                run,
                sim,
                args.out,
                seam=args.seam,
                on_chunk=bar.update,
                metadata={"policy": args.policy, "command": "trafficval sim"},
            )
        print_summary(f"trafficval sim -> {args.out}", summary.rows_for_print(), quiet=args.quiet)
        return EXIT_OK

    return run_guarded(body, known=(PolicyError, ValueError, OSError))
