"""Throughput of the exact discrete KS test and of the order-invariant exact tests.

Run as ``python benchmarks/stats_rate.py [--tests N] [--scalar N] [--multinomial N]
[--seed S]``.  The workload mimics validation: K = 7 categories, n uniform in 1..100,
Dirichlet(1) pmfs floored at 0.01 and renormalised, counts drawn from the null pmf
itself (the common case when a model fits; alternatives with large D cost more, see
``--shift``).  The batch multinomial tests (``multinomial_test``: prob, llr, chisq) run
on the first ``--multinomial`` tests of that workload, all exact (an exact p-value at
n = 100 sums 1.7e9 outcomes, by a pruned enumeration), and on the same pmfs with
n uniform in 1..10, the common case in validation (most cells have few steps).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from trafficval.stats import discrete_ks, discrete_ks_batch, multinomial_test


def make_workload(tests: int, seed: int, shift: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Random (counts, pmf); ``shift`` > 0 draws counts from a pmf tilted away from the null."""
    rng = np.random.default_rng(seed)
    pmf = np.maximum(rng.dirichlet(np.ones(7), size=tests), 0.01)
    pmf /= pmf.sum(axis=1, keepdims=True)
    draw = pmf
    if shift > 0:
        draw = pmf * np.exp(shift * np.linspace(-1.0, 1.0, 7))
        draw /= draw.sum(axis=1, keepdims=True)
    n = rng.integers(1, 101, size=tests)
    counts = rng.multinomial(n, draw)
    return counts, pmf


def timed(fn: Callable[[], object]) -> tuple[float, float]:
    """Wall time and CPU time (this process) of one call, in seconds: on a shared machine
    the CPU rate is the steadier number."""
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t0, time.process_time() - c0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--tests", type=int, default=200_000)
    parser.add_argument("--scalar", type=int, default=2_000, help="tests for the scalar loop")
    parser.add_argument(
        "--multinomial", type=int, default=2_000, help="tests for the multinomial rows"
    )
    parser.add_argument("--seed", type=int, default=20240601)
    parser.add_argument("--shift", type=float, default=0.0, help="tilt of the sampling pmf")
    args = parser.parse_args()
    counts, pmf = make_workload(args.tests, args.seed, args.shift)
    k = args.scalar
    mc, mp = counts[: args.multinomial], pmf[: args.multinomial]
    small_n = np.random.default_rng(args.seed + 1).integers(1, 11, size=args.tests)
    sc = np.random.default_rng(args.seed + 2).multinomial(small_n, pmf)
    multinomial_test(counts[:2], pmf[:2])  # compile outside the timings
    rows: list[tuple[str, int, tuple[float, float]]] = [
        (
            "batch exact two-sided",
            args.tests,
            timed(lambda: discrete_ks_batch(counts, pmf)),
        ),
        (
            "batch conover two-sided",
            args.tests,
            timed(lambda: discrete_ks_batch(counts, pmf, method="conover")),
        ),
        (
            "batch exact greater",
            args.tests,
            timed(lambda: discrete_ks_batch(counts, pmf, alternative="greater")),
        ),
        (
            "scalar exact two-sided",
            k,
            timed(lambda: [discrete_ks(counts[i], pmf[i]) for i in range(k)]),
        ),
    ]
    for stat in ("prob", "llr", "chisq"):
        rows.append(
            (
                f"batch multinomial {stat}",
                len(mc),
                timed(lambda s=stat: multinomial_test(mc, mp, statistic=s)),
            )
        )
    for stat in ("prob", "llr", "chisq"):
        rows.append(
            (
                f"  ... n in 1..10 {stat}",
                args.tests,
                timed(lambda s=stat: multinomial_test(sc, pmf, statistic=s)),
            )
        )
    print(f"workload: {args.tests} tests, K=7, n in 1..100, seed {args.seed}, shift {args.shift}")
    print(f"{'mode':<26}{'tests':>10}{'seconds':>10}{'tests/s':>12}{'cpu tests/s':>14}")
    for name, count, (secs, cpu) in rows:
        print(f"{name:<26}{count:>10}{secs:>10.2f}{count / secs:>12,.0f}{count / cpu:>14,.0f}")


if __name__ == "__main__":
    main()
