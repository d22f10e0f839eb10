"""Calibration benchmark: trials per hour with 1 and 2 Ray workers, the per-trial cost,
and (``--recovery``) the recovery of a known traffic density on a real budget.

Run: ``python benchmarks/calibrate.py`` (~6 min on 2 cores) or
``python benchmarks/calibrate.py --recovery`` (~6 min). ``--budget N`` (trials per
worker count, default 6), ``--workers 1 2`` and ``--set SECTION.KEY=VALUE``
(repeatable) change the run.

Throughput: the same search (the default space of ``calibrate.params``, TPE, seed 0)
on the real US-101 scenes bundled with the tests, with a small but complete trial
(:data:`SMALL`: levels 1-3 trained for 60 episodes of 200 steps on 6 rings of 125
vehicles, observable models from 5 simulated minutes on 2 rings), once on a local Ray
of 1 CPU and once of 2 CPUs (``calibrate.cpus_per_trial = 1``: one trial per CPU, numba
one thread per trial). Ray is started, each of its workers runs one tiny untimed trial (numba's
kernels loaded or compiled) and the scenes are ingested once (the cache) before the
clock starts; the measured wall time is the whole ``search`` call
(study, trials, trials.parquet after each, report). Prints trials/hour for each, their
ratio (target >= 1.6 for 2 workers) and the mean per-trial breakdown: ``train_s``
(levels 1..K), ``models_s`` (the observable models: simulate, record, measure, ingest),
``score_s`` (both splits), ``wall_s`` (the whole task, Ray's overhead excluded) and
``cpu_s`` (the task's CPU time, all threads): ``cpu_s / wall_s`` is the share of a core
a trial got, which shows when other work on the machine takes the second core (the
ratio then measures the machine, not Ray; the load average is printed before and after).

Recovery: synthetic traffic made with ``sim.n_vehicles = 150`` (the default is 125) by
``trafficval synth`` (10 minutes on 4 rings, NGSIM window and noise; policies trained at
that density), for each of ``--seeds`` data seeds; a 5-point grid of ``sim.n_vehicles``
over 75..175 (``calibrate.grid_points = 5``: 75, 100, 125, 150, 175) with the SMALL
trials on 2 workers. Prints each grid point's calibration and held-out score per seed
and whether the best is 150 (the grid's resolution: +-12.5 vehicles).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import pandas as pd

from trafficval.calibration.search import search
from trafficval.config import Config, load_config

SCENES = Path(__file__).resolve().parents[1] / "tests" / "data" / "ngsim" / (
    "us101_commonroad_scenes.txt.gz"
)
SMALL = [
    "train.episodes=60", "train.n_envs=6", "synth.model_envs=2", "synth.model_minutes=5",
]  # fmt: skip
TARGET_RATIO = 1.6
TRUE_VEHICLES = 150


def _table(df: pd.DataFrame, digits: int = 2) -> None:
    cols = [str(c) for c in df.columns]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for row in df.itertuples(index=False):
        cells = [f"{v:,.{digits}f}" if isinstance(v, float) else str(v) for v in row]
        print("| " + " | ".join(cells) + " |")


def _warm(cpus: int, tmp: Path) -> float:
    """One tiny trial per CPU, untimed: each Ray worker loads (or compiles) numba's kernels
    before the clock starts, so a source edit that invalidates numba's cache (another
    engineer's, say) is not charged to one of the worker counts."""
    import ray

    from trafficval.calibration.search import TrialTask, run_trial

    config = load_config(overrides=[
        "train.episodes=1", "train.steps_per_episode=20", "train.n_envs=1",
        "synth.model_envs=1", "synth.model_minutes=1"])[0].to_dict()  # fmt: skip
    import numpy as np

    from trafficval.calibration.score import split_drivers
    from trafficval.dataset import build_steps

    steps = build_steps([SCENES], load_config()[0])[0]
    split = split_drivers(steps, 0.5, np.random.default_rng(0))
    splits = (split.steps_of(steps, "calibration"), split.steps_of(steps, "heldout"))
    remote = ray.remote(num_cpus=1)(run_trial)
    t0 = time.perf_counter()
    tasks = [TrialTask(number=i, params={}, config=config, cpus=1,
                       trial_dir=str(tmp / f"warm-{cpus}-{i}")) for i in range(cpus)]  # fmt: skip
    for rec in ray.get([remote.remote(t, splits) for t in tasks]):
        assert rec["status"] == "complete", rec
    return time.perf_counter() - t0


def _with_ray(cpus: int, func: Any, tmp: Path) -> Any:
    import ray

    ray.init(address="local", num_cpus=cpus, include_dashboard=False, log_to_driver=False,
             configure_logging=False)  # fmt: skip
    try:
        print(f"  {cpus} worker(s): warm-up {_warm(cpus, tmp):.1f} s (untimed)", flush=True)
        return func()
    finally:
        ray.shutdown()


def throughput(config: Config, budget: int, workers: list[int], tmp: Path) -> None:
    from trafficval.dataset import build_steps

    build_steps([SCENES], config)  # warm the ingest cache: the trials are what is timed
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    rows, breakdown = [], []
    for w in workers:
        out = tmp / f"workers-{w}"

        def run(w: int = w, out: Path = out) -> tuple[Any, float]:
            t0 = time.perf_counter()
            res = search([SCENES], out, config, budget=budget, workers=w, seed=0,
                         on_trial=lambda rec, n, t: print(
                             f"  {w} worker(s): trial {rec['number']} {rec['status']} "
                             f"{rec.get('wall_s', 0):.1f} s", flush=True))  # fmt: skip
            return res, time.perf_counter() - t0

        res, wall = _with_ray(w, run, tmp)
        t = res.trials
        rows.append({"workers": w, "trials": len(t), "complete": res.complete,
                     "wall s": wall, "trials/hour": 3600.0 * len(t) / wall})  # fmt: skip
        ok = t[t["status"] == "complete"]
        spread = f"{ok['wall_s'].min():.1f}-{ok['wall_s'].max():.1f}"
        means = {c: float(ok[c].mean()) for c in ("train_s", "models_s", "score_s", "wall_s",
                                                   "cpu_s")}  # fmt: skip
        share = float((ok["cpu_s"] / ok["wall_s"]).mean())
        breakdown.append({"workers": w, **means, "wall_s min-max": spread,
                          "CPU share of a trial": share})  # fmt: skip
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    table = pd.DataFrame(rows)
    print(f"\nthroughput: budget {budget}, default space, TPE, SMALL trials ({' '.join(SMALL)})\n")
    _table(table, 1)
    if len(table) >= 2:
        ratio = table["trials/hour"].iloc[-1] / table["trials/hour"].iloc[0]
        verdict = "meets" if ratio >= TARGET_RATIO else "misses"
        print(f"\nratio {table['workers'].iloc[-1]} / {table['workers'].iloc[0]} workers: "
              f"{ratio:.2f} ({verdict} the target >= {TARGET_RATIO})")  # fmt: skip
    print("\nper trial (mean over complete trials, seconds):\n")
    _table(pd.DataFrame(breakdown), 1)


def recovery(config_sets: list[str], seeds: int, tmp: Path) -> None:
    from trafficval.cli import main as cli

    space = 'calibrate.params=["sim.n_vehicles=75:175:int"]'
    base = [*config_sets, space, "calibrate.grid_points=5"]
    config = load_config(overrides=base)[0]
    rows, found = [], []
    for k in range(seeds):
        data = tmp / f"synth-{k}"
        truth = [*base, f"sim.n_vehicles={TRUE_VEHICLES}"]
        t0 = time.perf_counter()
        assert cli(["synth", "--out", str(data), "--seed", str(1000 + k), "--quiet",
                    *[a for s in truth for a in ("--set", s)]]) == 0  # fmt: skip
        synth_s = time.perf_counter() - t0

        def run(k: int = k, data: Path = data) -> Any:
            return search([data / "synthetic-us101.txt.gz"], tmp / f"calib-{k}", config,
                          budget=5, workers=2, seed=k)  # fmt: skip

        t0 = time.perf_counter()
        res = _with_ray(2, run, tmp)
        search_s = time.perf_counter() - t0
        t = res.trials.sort_values("sim.n_vehicles")
        best = res.best["params"]["sim.n_vehicles"] if res.best else None
        found.append(best == TRUE_VEHICLES)
        for _, r in t.iterrows():
            n = int(r["sim.n_vehicles"])
            rows.append({
                "data seed": 1000 + k, "sim.n_vehicles": n,
                "calibration score": float(r["calib_score"]),
                "held-out score": float(r["heldout_score"]),
                "log-lik.": float(r["calib_log_likelihood"]),
                "speed W1": float(r["calib_speed_w1"]), "gap W1": float(r["calib_gap_w1"]),
                "best": "<-" if n == best else "",
            })  # fmt: skip
        print(f"  seed {1000 + k}: synth {synth_s:.0f} s, search {search_s:.0f} s, best {best}",
              flush=True)  # fmt: skip
    print(f"\nrecovery: data with sim.n_vehicles = {TRUE_VEHICLES}, grid 75..175 (5 points), "
          f"SMALL trials, 2 workers\n")  # fmt: skip
    _table(pd.DataFrame(rows), 3)
    print(f"\nfound {TRUE_VEHICLES} in {sum(found)} of {len(found)} data seeds")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget", type=int, default=6, help="trials per worker count (6)")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--recovery", action="store_true", help="the recovery run instead")
    p.add_argument("--seeds", type=int, default=2, help="data seeds of --recovery (2)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args(argv)
    sets = [*SMALL, *args.sets]
    with tempfile.TemporaryDirectory(prefix="trafficval-calibrate-") as tmp:
        if args.recovery:
            recovery(sets, args.seeds, Path(tmp))
        else:
            throughput(load_config(overrides=sets)[0], args.budget, args.workers, Path(tmp))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
