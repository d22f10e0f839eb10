"""Validation benchmark: a full US-101-sized workload through ``trafficval.validate``.

Run: ``python benchmarks/validate.py [--drivers 6000] [--no-level0] [--seed S]``, or
``python benchmarks/validate.py --level`` for the level check of the two floor
variants (see below).

Workload: about 6,000 drivers with 1 s decision steps over 40-80 s each (mean 60),
their states drawn from a Zipf-like popularity over 30,000 states of the 177,147
(so each driver visits ~50 distinct states, the popular ones several times), their
actions from the pmf of a generating level; 5 models (level-0..3 policies with
training visits, and the uniform baseline), n_limits 1, 3, 5. Timed end to end:
:func:`trafficval.validate.validate` (cells, visit filter, floor, KS, summaries) and
writing the results Parquet, for the default (Conover) and the exact method; plus
the bare rate of ``discrete_ks_batch(method="exact")`` on the same cells without
de-duplication. Target: validate <= 30 s on a 2-core machine.

``--level``: for model pmfs of several shapes, draw driver counts from the floored
pmf itself (so H0 holds) and report the rejection rate at alpha = 0.05 of the test
with the raw statistic (``floor_driver = False``) and with the floored driver
statistic (``floor_driver = True``, the paper's). A valid test rejects <= 5 %.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from trafficval.config import SpacesConfig, ValidateConfig
from trafficval.policy import Policy, uniform_policy
from trafficval.spaces import N_ACTIONS, StateSpace
from trafficval.stats import discrete_ks_batch
from trafficval.validate import count_cells, floor_pmf, ks_pvalues, validate, write_results


def _sample_rows(rng: np.random.Generator, pmf: np.ndarray) -> np.ndarray:
    """One categorical draw per row of ``pmf``."""
    u = rng.random(pmf.shape[0])[:, None]
    return np.minimum((np.cumsum(pmf, axis=1) < u).sum(axis=1), pmf.shape[1] - 1)


def workload(
    n_drivers: int, seed: int, level0: bool = True
) -> tuple[pd.DataFrame, list[Policy], SpacesConfig]:
    """Synthetic decision steps and policies (see the module docstring)."""
    rng = np.random.default_rng(seed)
    spaces = SpacesConfig()
    size = StateSpace(spaces).size
    pool = rng.choice(size, 30_000, replace=False)
    pop = 1.0 / np.arange(1, pool.size + 1) ** 0.9
    pop /= pop.sum()
    levels = [0, 1, 2, 3] if level0 else [1, 2, 3]
    policies = []
    for lv in levels:
        probs = np.full((size, N_ACTIONS), 1.0 / N_ACTIONS)
        if lv == 0:  # a deterministic rule
            probs[pool] = np.eye(N_ACTIONS)[rng.integers(0, 3, pool.size)]
        else:
            probs[pool] = rng.dirichlet(np.full(N_ACTIONS, 0.4), size=pool.size)
        visits = np.zeros(size, dtype=np.int64)
        visits[pool] = rng.poisson(pop * 2e6 * rng.uniform(0.2, 1.0))
        policies.append(Policy(level=lv, probs=probs, visits=visits, spaces=spaces))
    steps_per = rng.integers(40, 81, n_drivers)
    vid = np.repeat(np.arange(1, n_drivers + 1), steps_per)
    state = pool[rng.choice(pool.size, vid.size, p=pop)]
    gen = rng.integers(1, 4, n_drivers)[vid - 1]  # generating level per driver
    action = np.empty(vid.size, dtype=np.int64)
    for lv in (1, 2, 3):
        sel = np.flatnonzero(gen == lv)
        pol = policies[levels.index(lv)]
        action[sel] = _sample_rows(rng, floor_pmf(pol.probs[state[sel]], 0.01))
    steps = pd.DataFrame(
        {
            "location": pd.Categorical(["us-101"] * vid.size),
            "period": pd.Categorical(np.where(vid % 3 == 0, "0750-0805", "0805-0820")),
            "vehicle_id": vid,
            "state": state,
            "action": action.astype(np.int8),
        }
    )
    return steps, policies, spaces


def run(n_drivers: int, seed: int, level0: bool) -> None:
    t0 = time.perf_counter()
    steps, policies, spaces = workload(n_drivers, seed, level0)
    models = [*policies, uniform_policy(spaces)]
    t_make = time.perf_counter() - t0
    cells = count_cells(steps)
    n_drv = cells.n_driver
    print(
        f"workload: {steps['vehicle_id'].nunique():,} drivers, {len(steps):,} steps, "
        f"{len(cells.counts):,} (driver, state) cells ({len(cells.counts) / n_drivers:.1f} "
        f"per driver; n_driver >= 3: {np.mean(n_drv >= 3):.1%}, >= 5: "
        f"{np.mean(n_drv >= 5):.1%}), {len(models)} models, made in {t_make:.1f} s"
    )
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for method in ("conover", "exact"):
            cfg = ValidateConfig(method=method)
            t1 = time.perf_counter()
            val = validate(steps, models, cfg)
            t2 = time.perf_counter()
            write_results(val, Path(tmp) / f"results-{method}.parquet")
            t3 = time.perf_counter()
            rows.append((f"validate ({method})", t2 - t1, f"{len(val.results):,} result rows"))
            rows.append(
                (
                    f"write results ({method})",
                    t3 - t2,
                    f"{(Path(tmp) / f'results-{method}.parquet').stat().st_size / 1e6:.1f} MB",
                )
            )
    # bare batch rate: every (cell, model) pair at n_limit 1, no de-duplication
    state = cells.keys["state"].to_numpy(np.int64)
    pol = policies[-1]
    ok = pol.visits[state] >= 1
    counts, pmf = cells.counts[ok], floor_pmf(pol.probs[state[ok]], 0.01)
    t4 = time.perf_counter()
    discrete_ks_batch(counts, pmf, method="exact")
    t5 = time.perf_counter()
    rows.append(
        (
            "discrete_ks_batch exact, one model",
            t5 - t4,
            f"{counts.shape[0]:,} tests = {counts.shape[0] / (t5 - t4):,.0f} p-values/s",
        )
    )
    t6 = time.perf_counter()
    ks_pvalues(counts, pmf, method="exact", floor_driver=True, floor=0.01)
    t7 = time.perf_counter()
    rows.append(
        (
            "same, floored driver statistic",
            t7 - t6,
            f"{counts.shape[0] / (t7 - t6):,.0f} p-values/s",
        )
    )
    w = max(len(r[0]) for r in rows)
    print(f"{'stage':<{w}}  {'time (s)':>9}  notes")
    for name, t, note in rows:
        print(f"{name:<{w}}  {t:9.2f}  {note}")
    worst = max(t for name, t, _ in rows if name.startswith("validate"))
    print(f"target validate <= 30 s: {'met' if worst <= 30 else 'MISSED'} ({worst:.1f} s)")


def level_check(seed: int, reps: int = 20_000) -> None:
    """Rejection rates under H0 of the raw and the floored-driver statistic."""
    rng = np.random.default_rng(seed)
    shapes = {
        "uniform": np.full(N_ACTIONS, 1.0 / N_ACTIONS),
        "one-hot (deterministic)": np.eye(N_ACTIONS)[0],
        "0.9 / 0.1": np.array([0.9, 0.1, 0, 0, 0, 0, 0]),
        "0.8 / 0.1 / 0.1": np.array([0.8, 0.1, 0.1, 0, 0, 0, 0]),
        "0.5 / 0.5": np.array([0.5, 0, 0.5, 0, 0, 0, 0]),
    }
    ns = (1, 2, 3, 5, 10, 20, 50)
    print(
        f"rejection rate at alpha = 0.05 under H0 ({reps:,} draws per cell), exact method; "
        "raw statistic / floored-driver statistic"
    )
    print(f"{'model pmf (before floor)':<26}" + "".join(f"{'n=' + str(n):>14}" for n in ns))
    for name, p in [*shapes.items(), ("Dirichlet(0.3) mix", None)]:
        cells = []
        for n in ns:
            if p is None:
                pf = floor_pmf(rng.dirichlet(np.full(N_ACTIONS, 0.3), size=reps), 0.01)
                c = np.array([rng.multinomial(n, q) for q in pf])
            else:
                pf = np.broadcast_to(floor_pmf(p, 0.01), (reps, N_ACTIONS)).copy()
                c = rng.multinomial(n, pf[0], size=reps)
            rates = [
                np.mean(ks_pvalues(c, pf, method="exact", floor_driver=fd, floor=0.01)[1] <= 0.05)
                for fd in (False, True)
            ]
            cells.append(f"{rates[0]:.3f}/{rates[1]:.3f}")
        print(f"{name:<26}" + "".join(f"{c:>14}" for c in cells))
    rates = []
    for n in (5, 8, 10, 20):
        pf = floor_pmf(rng.dirichlet(np.full(N_ACTIONS, 0.3), size=reps), 0.01)
        c = np.array([rng.multinomial(n, q) for q in pf])
        acc = [
            np.mean(ks_pvalues(c, pf, method="exact", floor_driver=fd, floor=0.01)[1] > 0.05)
            for fd in (False, True)
        ]
        rates.append(f"n={n}: {acc[0]:.3f}/{acc[1]:.3f}")
    print("acceptance of the generating pmf, Dirichlet(0.3) mix (raw/floored): " + ", ".join(rates))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drivers", type=int, default=6000)
    ap.add_argument("--seed", type=int, default=2019)
    ap.add_argument("--no-level0", action="store_true", help="4 models instead of 5")
    ap.add_argument("--level", action="store_true", help="run the level check instead")
    args = ap.parse_args()
    if args.level:
        level_check(args.seed)
    else:
        run(args.drivers, args.seed, not args.no_level0)


if __name__ == "__main__":
    main()
