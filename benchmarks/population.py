"""Time of the population analysis on a US-101-sized table: posteriors, EM, bootstrap.

Run as ``python benchmarks/population.py [--drivers 6000] [--steps 40] [--boot 1000]``.
The workload: 6,000 drivers (the size of the full US-101 data) of ~40 decision steps
each (Poisson around ``--steps``, at least 5), drawn from a known unequal mixture
(15/45/25/15 %) of four level models over the full 177,147-state space, with the
drivers' states concentrated on a few thousand states (Zipf), the levels' pmfs
overlapping (a shared pmf mixed with each level's own, so that some drivers are
ambiguous, as observable models are). The timed stages are those of the report:
the type log-likelihoods from the steps (levels + uniform, optionally the
leave-one-out empirical type), the EM on all drivers, ``--boot`` bootstrap
replicates, the per-driver posteriors and the dynamic posterior along the tracks.
The table ends with the total and the estimate against the truth.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from trafficval.population import (
    dynamic_posterior,
    fit_mixture,
    population_mixture,
    sample_steps,
    type_likelihood,
    type_posterior,
)

N_STATES = 3**11  # the default state space (5 slots x 3 x 3, lane position)
SHARES = (0.15, 0.45, 0.25, 0.15)


def workload(drivers: int, steps: int, seed: int) -> tuple[Any, Any, dict[int, np.ndarray]]:
    rng = np.random.default_rng(seed)
    visited = rng.choice(N_STATES, size=3000, replace=False)
    zipf = 1.0 / np.arange(1, visited.size + 1)
    q = np.zeros(N_STATES)
    q[visited] = zipf / zipf.sum()
    lean = np.array([8.0, 2, 2, 0.3, 0.3, 0.5, 0.5])  # mostly maintain, as drivers do
    shared = rng.dirichlet(lean, size=N_STATES)
    models = {
        k: 0.5 * shared + 0.5 * rng.dirichlet(lean, size=N_STATES) for k in range(len(SHARES))
    }
    n = np.maximum(rng.poisson(steps, drivers), 5)
    table, truth = sample_steps(
        models, SHARES, n_drivers=drivers, steps_per_driver=n, state_probs=q, seed=rng
    )
    return table, truth, models


def timed(
    rows: list[tuple[str, float, str]], name: str, fn: Callable[[], Any], note: str = ""
) -> Any:
    t0 = time.perf_counter()
    out = fn()
    rows.append((name, time.perf_counter() - t0, note))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--drivers", type=int, default=6000)
    parser.add_argument("--steps", type=int, default=40, help="mean decision steps per driver")
    parser.add_argument("--boot", type=int, default=1000)
    parser.add_argument("--empirical", action="store_true", help="add the empirical type")
    parser.add_argument("--seed", type=int, default=2019)
    args = parser.parse_args()
    steps, truth, models = workload(args.drivers, args.steps, args.seed)
    rows: list[tuple[str, float, str]] = []
    lik = timed(
        rows, "type log-likelihoods", lambda: type_likelihood(steps, models,
                                                               empirical=args.empirical),
        f"{len(steps):,} steps x {len(models) + 1 + args.empirical} types",
    )  # fmt: skip
    fit = timed(rows, "EM, all drivers", lambda: fit_mixture(lik.loglik))
    rows[-1] = (*rows[-1][:2], f"{fit.iterations} SQUAREM cycles")
    mix = timed(
        rows, f"EM + {args.boot:,} bootstrap replicates",
        lambda: population_mixture(lik.loglik, types=lik.types, n_boot=args.boot),
    )  # fmt: skip
    rows[-1] = (*rows[-1][:2], f"{100 * mix.boot_converged:.1f}% converged")
    timed(rows, "per-driver posteriors", lambda: type_posterior(lik.loglik, prior=mix.share))
    dyn = timed(rows, "dynamic posterior", lambda: dynamic_posterior(lik, prior=mix.share))
    rows[-1] = (*rows[-1][:2], f"most likely type changes for {100 * dyn.changed:.1f}%")
    total = sum(r[1] for r in rows)
    print(f"population analysis: {args.drivers:,} drivers, {len(steps):,} decision steps")
    print(f"{'stage':<38} {'seconds':>8}  note")
    for name, sec, note in rows:
        print(f"{name:<38} {sec:8.2f}  {note}")
    print(f"{'total':<38} {total:8.2f}  target <= 30 s")
    sample = np.bincount(truth["level"].to_numpy(), minlength=len(SHARES)) / len(truth)
    print()
    print(f"{'type':<10} {'truth':>7} {'sample':>7} {'share':>7} {'95% interval':>18}")
    for j, name in enumerate(mix.types):
        t = SHARES[j] if j < len(SHARES) else 0.0
        s = sample[j] if j < len(SHARES) else 0.0
        print(f"{name:<10} {t:7.3f} {s:7.3f} {mix.share[j]:7.3f}   "
              f"[{mix.ci_low[j]:.3f}, {mix.ci_high[j]:.3f}]")  # fmt: skip


if __name__ == "__main__":
    main()
