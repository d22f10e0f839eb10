"""``trafficval train``: level-1..K policies trained in the simulator (:mod:`trafficval.rl.levelk`).

Writes ``OUT/level-k.{npz,json}`` with their diagnostics (``level-k.diagnostics.csv``,
``level-k.top-states.csv``) and, with ``--plots``, the training figures
(``training-reward.png``, ``training-entropy.png``, ``training-top-states.png``).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from trafficval.cli.common import (
    EXIT_OK,
    HelpFormatter,
    add_config_arguments,
    print_summary,
    resolve_config,
    run_guarded,
    seed_arg,
)
from trafficval.policy import PolicyError

EPILOG = """\
examples:
  trafficval train --out policies                       # levels 1..3, the defaults (~2 min)
  trafficval train --out policies --plots               # and the training curves as PNG
  trafficval train --out quick --episodes 20 --envs 4   # a quick look
  trafficval train --out mix --levels 2 --mixture --seed 7
        # level k against a mixture of levels 0..k-1
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="trafficval train",
        formatter_class=HelpFormatter,
        epilog=EPILOG,
        description="Train level-1..K driver policies: level k is the best response "
        "(Jaakkola-Singh-Jordan learner) to traffic of level k-1 drivers, level 0 being "
        "the fixed rule. Writes OUT/level-k.npz/.json and training diagnostics beside them.",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the policies")
    p.add_argument("--levels", type=int, default=None, help="highest level K (train.levels)")
    p.add_argument("--episodes", type=int, default=None, help="episodes per level (train.episodes)")
    p.add_argument("--envs", type=int, default=None, help="parallel rings (train.n_envs)")
    p.add_argument(
        "--learners", type=int, default=None, help="learners per ring (train.learners_per_env)"
    )
    p.add_argument("--vehicles", type=int, default=None, help="vehicles per ring (sim.n_vehicles)")
    p.add_argument("--seed", type=seed_arg, default=None, help="seed (train.seed)")
    p.add_argument(
        "--mixture",
        action="store_true",
        default=None,
        help="train level k against a mixture of levels 0..k-1 (train.mixture)",
    )
    p.add_argument(
        "--plots", action="store_true", help="draw the training curves as PNG files in OUT"
    )
    add_config_arguments(p)
    return p


class BarProgress:
    """One tqdm bar per level (episodes), the training numbers in its postfix.

    The postfix: the episode's mean reward, the policy entropy over the visited states
    (and visit-weighted), the learner steps/s so far.
    """

    def __init__(self, quiet: bool, levels: int) -> None:
        self.disable = quiet or not sys.stderr.isatty()
        self.levels = levels
        self.results: list[Any] = []
        self._bar: Any = None

    def start_level(self, level: int, episodes: int) -> None:
        from tqdm import tqdm

        self._bar = tqdm(
            total=episodes,
            desc=f"level {level}/{self.levels}",
            unit="ep",
            leave=False,
            disable=self.disable,
        )

    def episode(self, stats: Any) -> None:
        if self._bar is None:
            return
        rate = stats.learner_steps / max(stats.wall_time_s, 1e-9)
        self._bar.set_postfix_str(
            f"reward {stats.mean_reward:.1f}, entropy {stats.entropy_visited:.3f} "
            f"(weighted {stats.entropy_weighted:.2f}), {rate:,.0f} learner steps/s",
            refresh=False,
        )
        self._bar.update(1)

    def end_level(self, result: Any) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        self.results.append(result)


def summary_rows(results: Sequence[Any]) -> list[tuple[str, str]]:
    """Per level: episodes, steps, final reward, entropy, learner-neighbour share, time."""
    rows = [
        (
            "level",
            "episodes  learner steps  vehicle steps  final reward  entropy (visited/"
            "weighted)  learner nbrs  wall time  learner steps/s",
        )
    ]
    for r in results:
        share = r.learner_neighbour_share
        rows.append(
            (
                f"level-{r.level}",
                f"{r.episodes:>8}  {r.learner_steps:>13,}  {r.vehicle_steps:>13,}  "
                f"{r.final_mean_reward:>12.2f}  {r.entropy_visited:>7.3f} / "
                f"{r.entropy_weighted:<12.3f}  "
                f"{'-' if math.isnan(share) else f'{100 * share:.1f} %':>12}  "
                f"{r.wall_time_s:>7.1f} s  {r.learner_steps_per_s:>15,.0f}",
            )
        )
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body() -> int:
        from trafficval.api import train_levels
        from trafficval.artifacts import check_output_dir

        check_output_dir(args.out, what="--out")
        values = {
            "train": {
                "levels": args.levels,
                "episodes": args.episodes,
                "n_envs": args.envs,
                "learners_per_env": args.learners,
                "seed": args.seed,
                "mixture": args.mixture,
            },
            "sim": {"n_vehicles": args.vehicles},
        }
        config, _ = resolve_config(args, values)
        bars = BarProgress(args.quiet, config.train.levels)
        stems = train_levels(args.out, config, progress=bars)
        plots: list[Path] = []
        if args.plots:
            from trafficval.report.training import write_training_plots

            plots = write_training_plots(args.out, dpi=config.report.dpi)
        total = sum(r.wall_time_s for r in bars.results)
        rows = summary_rows(bars.results)
        rows.append(("policies", ", ".join(s.name for s in stems)))
        if plots:
            rows.append(("plots", ", ".join(p.name for p in plots)))
        rows.append(("wall time", f"{total:.1f} s"))
        print_summary(f"trafficval train -> {args.out}", rows, quiet=args.quiet)
        return EXIT_OK

    return run_guarded(body, known=(PolicyError, OSError))
