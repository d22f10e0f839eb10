"""Throughput of the exact discrete KS test on a validation-like workload.

Run as ``python benchmarks/stats_rate.py [--tests N] [--scalar N] [--seed S]``.  The
workload mimics validation: K = 7 categories, n uniform in 1..100, Dirichlet(1) pmfs
floored at 0.01 and renormalised, counts drawn from the null pmf itself (the common
case when a model fits; alternatives with large D cost more, see ``--shift``).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from trafficval.stats import discrete_ks, discrete_ks_batch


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


def timed(fn: Callable[[], object]) -> float:
    """Wall time of one call, in seconds."""
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--tests", type=int, default=200_000)
    parser.add_argument("--scalar", type=int, default=2_000, help="tests for the scalar loop")
    parser.add_argument("--seed", type=int, default=20240601)
    parser.add_argument("--shift", type=float, default=0.0, help="tilt of the sampling pmf")
    args = parser.parse_args()
    counts, pmf = make_workload(args.tests, args.seed, args.shift)
    k = args.scalar
    rows: list[tuple[str, int, float]] = [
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
    print(f"workload: {args.tests} tests, K=7, n in 1..100, seed {args.seed}, shift {args.shift}")
    print(f"{'mode':<26}{'tests':>10}{'seconds':>10}{'tests/s':>12}")
    for name, count, secs in rows:
        print(f"{name:<26}{count:>10}{secs:>10.2f}{count / secs:>12,.0f}")


if __name__ == "__main__":
    main()
