"""Simulator throughput: stock highway-env ``highway-v0`` against the trafficval batched core.

Run ``python benchmarks/sim.py`` (``--help`` for options). Prints one table in
vehicle-steps per second (one vehicle advanced by one 1 s decision step):

* highway-env ``highway-v0``: 5 lanes, 125 vehicles (124 IDM + the ego), rendering
  off, ``policy_frequency`` 1, default ``simulation_frequency`` (15 Hz); only a
  handful of env steps, it is slow;
* the trafficval core with 125 vehicles per ring whose actions are policy
  look-ups (a tabular policy sampled by inverse CDF: level-0 softened with 10 %
  uniform, so lane changes and collisions occur as in trained policies), at
  B = 1, 16, 64 environments;
* the ratio to highway-v0.

Training numbers (learner decision-steps/s) plug in through :data:`EXTRA_BENCHMARKS`:
append a callable ``(args) -> list[Row]``; its rows are printed in the same table.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

N_VEHICLES = 125


@dataclass(frozen=True)
class Row:
    """One line of the table; ``rate`` in ``unit`` per second."""

    engine: str
    n_envs: int
    steps: int
    seconds: float
    rate: float
    unit: str = "vehicle-steps/s"


EXTRA_BENCHMARKS: list[Callable[[argparse.Namespace], list[Row]]] = []
"""Hook: more benchmarks (e.g. the learner's decision-steps/s) appended by other modules."""


def bench_highway_env(steps: int) -> Row:
    """Stock ``highway-v0`` with 125 vehicles on 5 lanes, no rendering."""
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers highway-v0)

    config = {
        "lanes_count": 5,
        "vehicles_count": N_VEHICLES - 1,
        "controlled_vehicles": 1,
        "policy_frequency": 1,
        "duration": 10 * steps,
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make("highway-v0", config=config, render_mode=None)
        env.reset(seed=0)
        n_vehicles = len(env.unwrapped.road.vehicles)
        t0 = time.perf_counter()
        for _ in range(steps):
            env.step(env.action_space.sample())
        dt = time.perf_counter() - t0
        env.close()
    return Row("highway-env highway-v0 (IDM, 15 Hz)", 1, steps, dt, n_vehicles * steps / dt)


def bench_core(n_envs: int, seconds: float) -> Row:
    """The batched core, every vehicle driven by a tabular policy look-up."""
    from trafficval.config import SpacesConfig
    from trafficval.policy import Policy
    from trafficval.sim.core import BatchedSim
    from trafficval.sim.drivers import PolicyDriver
    from trafficval.sim.level0 import level0_probs

    spaces = SpacesConfig()
    probs = 0.9 * level0_probs(spaces) + 0.1 / 7
    policy = Policy(level=1, probs=probs, visits=np.zeros(len(probs), np.int64), spaces=spaces)
    sim = BatchedSim(n_envs, drivers=[PolicyDriver(policy)], seed=0)
    for _ in range(3):
        sim.step()
    steps, t0 = 0, time.perf_counter()
    while True:
        sim.step()
        steps += 1
        dt = time.perf_counter() - t0
        if dt >= seconds and steps >= 5:
            break
    return Row(
        "trafficval core + policy look-ups", n_envs, steps, dt, n_envs * N_VEHICLES * steps / dt
    )


def print_table(rows: list[Row], reference: float | None) -> None:
    head = f"{'engine':<40} {'B':>4} {'steps':>7} {'seconds':>8} {'rate':>14}  {'unit':<18} {'x highway-v0':>12}"  # noqa: E501
    print(head)
    print("-" * len(head))
    for r in rows:
        ratio = ""
        if reference and r.unit == "vehicle-steps/s":
            ratio = f"{r.rate / reference:,.0f}"
        print(
            f"{r.engine:<40} {r.n_envs:>4} {r.steps:>7} {r.seconds:>8.2f} {r.rate:>14,.0f}  "
            f"{r.unit:<18} {ratio:>12}"
        )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--highway-steps", type=int, default=3, help="highway-v0 env steps (slow)")
    p.add_argument("--seconds", type=float, default=2.0, help="time per core measurement")
    p.add_argument("--envs", type=int, nargs="+", default=[1, 16, 64], help="B values")
    p.add_argument("--skip-highway", action="store_true", help="core only")
    args = p.parse_args(argv)
    rows: list[Row] = []
    reference = None
    if not args.skip_highway:
        ref = bench_highway_env(args.highway_steps)
        rows.append(ref)
        reference = ref.rate
    rows += [bench_core(b, args.seconds) for b in args.envs]
    for extra in EXTRA_BENCHMARKS:
        rows += extra(args)
    print_table(rows, reference)
    return 0


if __name__ == "__main__":
    sys.exit(main())
