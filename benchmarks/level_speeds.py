"""How fast each level drives, alone and in mixtures: the diagnosis of the speed target.

Run as ``python benchmarks/level_speeds.py POLICY_DIR [--set SECTION.KEY=VALUE ...]
[--steps N] [--envs B] [--seed S]`` with the folder of one training run (e.g. a report's
``policies/``) and the settings it was trained with. For each traffic (one level alone,
or an equal mixture) it prints the mean speed, the share of vehicle-steps at the speed
floor (< 3 m/s; the floor is 10 km/h) and at the cap (> 24 m/s), and collisions, per level.
The first ``--warmup`` steps are left out. Used for the table in README "What is
different from the paper" (issue 14).
"""

from __future__ import annotations

import argparse

import numpy as np

from trafficval.config import load_config
from trafficval.observable import mixture_sim
from trafficval.synth import load_level_policies

TRAFFICS = ((0,), (1,), (2,), (3,), (0, 1), (1, 2), (0, 1, 2, 3), (1, 2, 3))
FLOOR_MPS = 3.0  # just above the 10 km/h (2.78 m/s) floor
CAP_MPS = 24.0  # just below the 88 km/h (24.4 m/s) cap


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("policies")
    parser.add_argument("--set", action="append", default=[], dest="overrides")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--warmup", type=int, default=60)
    parser.add_argument("--envs", type=int, default=2)
    parser.add_argument("--seed", type=int, default=5)
    args = parser.parse_args(argv)
    cfg, _ = load_config(overrides=args.overrides)
    pols = load_level_policies(args.policies, [0, 1, 2, 3], cfg)
    print(f"{'traffic':<9}{'mean m/s':>9}{'collisions':>11}  per level: mean m/s, floor, cap")
    for traffic in TRAFFICS:
        sim, levels, _ = mixture_sim(
            {k: pols[k] for k in traffic}, cfg, envs=args.envs, seed=args.seed
        )
        speeds, collisions = [], 0
        for t in range(args.steps):
            res = sim.step()
            if t >= args.warmup:
                speeds.append(sim.v.copy())
                collisions += int(res.collided.sum())
        v = np.array(speeds)  # (T, B, N)
        cells = []
        for i, k in enumerate(levels):
            vk = v[:, sim.assignment == i]
            cells.append(
                f"L{k} {vk.mean():5.2f} {np.mean(vk < FLOOR_MPS):4.0%} {np.mean(vk > CAP_MPS):4.0%}"
            )
        name = "+".join(map(str, traffic))
        print(f"{name:<9}{v.mean():>9.2f}{collisions:>11}  " + " | ".join(cells))


if __name__ == "__main__":
    main()
