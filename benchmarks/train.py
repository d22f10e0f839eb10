"""Training benchmark: learner decision-steps/s and the wall time of the default training.

Run: ``python benchmarks/train.py`` (the full default training, ~3 min on a 2-core
machine) or ``python benchmarks/train.py --quick`` (a tenth of the episodes of every
level; the full wall time is extrapolated from the per-episode times). ``--envs``,
``--learners`` and ``--episodes`` override ``train.n_envs``, ``train.learners_per_env``
and ``train.episodes``.

Prints one table:

* per level: learner decision-steps/s and vehicle-steps/s during training (the
  whole level: sim, learner, diagnostics, the end-of-level materialisation of Q), the
  share of the learners' visible neighbours that are learners, the mean reward of
  the first and last tenth of the episodes;
* the wall time of ``train_levels`` with these settings (target <= 600 s);
* a breakdown of one global step of level 1 (steps 301-600 of an untrained
  learner): the per-step Python loop through the public API that defines an episode
  (:func:`trafficval.rl.episode.per_step_episode`: simulator step, learner act +
  observe, diagnostics), which shows where the time goes, and then the trainer's own
  loop (:func:`trafficval.rl.episode.run_episode`: the same steps, an episode per
  compiled call).

Targets: >= 100,000 learner decision-steps/s, <= 10 min for all three levels.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from trafficval.config import Config, load_config
from trafficval.rl.diagnostics import EpisodeStats, NeighbourCounter, TopStateTracker
from trafficval.rl.episode import EpisodeCounts, per_step_episode, run_episode
from trafficval.rl.jaakkola import JaakkolaLearner
from trafficval.rl.levelk import NEIGHBOUR_EVERY, LevelResult, train_levels
from trafficval.sim.core import BatchedSim
from trafficval.sim.drivers import EXTERNAL
from trafficval.spaces import N_ACTIONS, StateSpace

TARGET_STEPS_S = 100_000
TARGET_WALL_S = 600.0


class Recorder:
    """Progress sink: keeps the per-level results and the per-episode wall times."""

    def __init__(self) -> None:
        self.results: list[LevelResult] = []
        self.episode_s: dict[int, list[float]] = {}

    def start_level(self, level: int, episodes: int) -> None:
        self.episode_s[level] = []
        print(f"  level {level}: {episodes} episodes ...", flush=True)

    def episode(self, stats: EpisodeStats) -> None:
        self.episode_s[stats.level].append(stats.wall_time_s)

    def end_level(self, result: LevelResult) -> None:
        self.results.append(result)


def breakdown(config: Config, steps: int = 300) -> dict[str, float]:
    """Milliseconds per global step of level-1 training, by part.

    The per-step loop is the trainer's definition (:func:`trafficval.rl.episode.per_step_episode`,
    the one ``tests/test_episode.py`` checks the compiled episode against), timed by
    part; the compiled episode is the trainer's own loop.
    """
    tr = config.train
    B, L, N = tr.n_envs, tr.learners_per_env, config.sim.n_vehicles
    asg = np.zeros((B, N), dtype=np.int64)
    asg[:, :L] = EXTERNAL
    sim = BatchedSim.from_config(config, B, assignment=asg, seed=1)
    sim.spread_columns(L)
    learner = JaakkolaLearner(StateSpace(config.spaces).size, N_ACTIONS, B * L, config.learner)
    rng = np.random.default_rng(0)

    def kw() -> dict[str, Any]:
        return {
            "tracker": TopStateTracker(learner.n_states),
            "neighbours": NeighbourCounter(sim, L),
            "neighbour_every": NEIGHBOUR_EVERY,
            "counts": EpisodeCounts(),
        }

    per_step_episode(sim, learner, rng, steps, **kw())  # warm-up (first touches of the tables)
    clock: dict[str, float] = {}
    t0 = time.perf_counter()
    per_step_episode(sim, learner, rng, steps, **kw(), clock=clock)
    total = time.perf_counter() - t0
    run_episode(sim, learner, rng, steps, **kw())  # warm-up (and compilation)
    t1 = time.perf_counter()
    run_episode(sim, learner, rng, steps, **kw())
    fused = time.perf_counter() - t1
    return {
        "sim.step": 1e3 * clock["step"] / steps,
        "learner act + observe": 1e3 * (clock["act"] + clock["observe"]) / steps,
        "diagnostics": 1e3 * clock["diagnostics"] / steps,
        "total": 1e3 * total / steps,
        "compiled episode (the trainer's loop)": 1e3 * fused / steps,
    }


def _row(name: str, value: str, note: str = "") -> tuple[str, str, str]:
    return name, value, note


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a tenth of the episodes, extrapolated")
    ap.add_argument("--envs", type=int, default=None, help="train.n_envs")
    ap.add_argument("--learners", type=int, default=None, help="train.learners_per_env")
    ap.add_argument("--episodes", type=int, default=None, help="train.episodes")
    ap.add_argument("--out", default=None, help="keep the policies in this folder")
    args = ap.parse_args()

    base, _ = load_config()
    full_episodes = args.episodes or base.train.episodes
    episodes = max(2, full_episodes // 10) if args.quick else full_episodes
    values: dict[str, dict[str, Any]] = {
        "train": {
            "n_envs": args.envs,
            "learners_per_env": args.learners,
            "episodes": episodes,
        }
    }
    clean = {s: {k: v for k, v in t.items() if v is not None} for s, t in values.items()}
    config, _ = load_config(values=clean)
    tr = config.train
    print(
        f"trafficval train benchmark: {tr.levels} levels x {tr.episodes} episodes x "
        f"{tr.steps_per_episode} steps, {tr.n_envs} rings x {config.sim.n_vehicles} vehicles, "
        f"{tr.learners_per_env} learners per ring ({tr.n_envs * tr.learners_per_env} traces)"
        + (f"; --quick: {episodes} of {full_episodes} episodes" if args.quick else ""),
        flush=True,
    )
    rec = Recorder()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        t0 = time.perf_counter()
        train_levels(config, out, progress=rec)
        wall = time.perf_counter() - t0
    parts = breakdown(config)

    rows = []
    learner_steps = sum(r.learner_steps for r in rec.results)
    for r in rec.results:
        ep = r.diagnostics.episodes
        reward = ep["mean_reward"]
        k = max(1, len(reward) // 10)
        wall_ep = ep["wall_time_s"].to_numpy()
        steps_ep = ep["learner_steps"].to_numpy()
        in_episodes = (steps_ep[-1] - steps_ep[0]) / (wall_ep[-1] - wall_ep[0])
        rows.append(
            _row(
                f"level {r.level}: learner decision-steps/s",
                f"{r.learner_steps_per_s:,.0f}",
                f"{in_episodes:,.0f} within episodes; {r.vehicle_steps_per_s:,.0f} vehicle-steps/s",
            )
        )
        rows.append(
            _row(
                f"level {r.level}: end of level (Q, V, tables)",
                f"{r.wall_time_s - wall_ep[-1]:.1f} s",
                f"learner neighbours {100 * r.learner_neighbour_share:.1f} %; reward first/last "
                f"tenth {reward.iloc[:k].mean():.1f} / {reward.iloc[-k:].mean():.1f}",
            )
        )
    rows.append(
        _row(
            "all levels: learner decision-steps/s",
            f"{learner_steps / wall:,.0f}",
            f"target >= {TARGET_STEPS_S:,}: "
            + ("met" if learner_steps / wall >= TARGET_STEPS_S else "MISSED"),
        )
    )
    if args.quick:
        # per level: fixed cost (set-up + end of level) + per-episode time x full episodes
        est = 0.0
        for r in rec.results:
            times = np.asarray(rec.episode_s[r.level])
            per_ep = float(np.diff(times).mean()) if times.size > 1 else float(times[0])
            fixed = r.wall_time_s - per_ep * len(times)
            est += fixed + per_ep * full_episodes
        rows.append(_row("wall time, quick run", f"{wall:.1f} s"))
        wall_full = est
        label = "wall time of default train (extrapolated)"
    else:
        wall_full = wall
        label = "wall time of default train"
    rows.append(
        _row(
            label,
            f"{wall_full:.1f} s",
            f"target <= {TARGET_WALL_S:.0f} s: "
            + ("met" if wall_full <= TARGET_WALL_S else "MISSED"),
        )
    )
    traces = tr.n_envs * tr.learners_per_env
    for name, ms in parts.items():
        note = ""
        if name == "total":
            note = f"per-step Python loop: {traces / (ms / 1e3):,.0f} learner steps/s"
        elif name.startswith("compiled"):
            note = f"with the diagnostics: {traces / (ms / 1e3):,.0f} learner steps/s"
        rows.append(_row(f"level-1 global step: {name}", f"{ms:.2f} ms", note))
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    print(f"{'measurement':<{w0}}  {'value':>{w1}}  notes")
    for name, value, note in rows:
        print(f"{name:<{w0}}  {value:>{w1}}  {note}")


if __name__ == "__main__":
    main()
