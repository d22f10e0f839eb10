r"""The level-k loop: level k is trained as the best response to level-(k-1) traffic.

Level 0 is the fixed rule of DESIGN.md (:class:`~trafficval.sim.level0.Level0Driver`).
Level k = 1..K is learnt by the Jaakkola–Singh–Jordan learner
(:class:`~trafficval.rl.jaakkola.JaakkolaLearner`) while every other vehicle drives
by level k-1 (``train.mixture``: an equal, exactly known mixture of levels 0..k-1
in every ring). The trained policy is frozen and becomes the traffic of level k+1.

Many learners, one method
-------------------------
Experience comes from B = ``train.n_envs`` rings of N = ``sim.n_vehicles`` vehicles
(:class:`~trafficval.sim.core.BatchedSim`); in each ring L = ``train.learners_per_env``
vehicles are learners. All B·L learners act from, and feed, one shared table (Q, V,
K, π, R); each has its own eligibility trace — the multi-trace semantics of
:mod:`trafficval.rl.jaakkola`, which with B·L = 1 is literally the method.

Why several learners per ring: a ring step costs the same whoever drives. On a
2-core 2 GHz machine the compiled core steps 12 rings of 125 vehicles in ~0.4-0.6 ms
(the machine's speed varies by half from one minute to the next), so one learner per
ring would get ~15,000 learner steps/s. With L = 8 learners per ring the trainer does
~120,000-136,000 learner steps/s within the episodes (an episode is one compiled
call, :mod:`trafficval.rl.episode`); the simulator is ~70 % of the time, the learner
(O(distinct states x traces) per step, one compiled pass) the rest
(``benchmarks/train.py``). The price of L > 1: a learner is meant to face
level-(k-1) drivers only, and another learner in one of its neighbour slots breaks
that. With L ≪ N the share of such neighbours is about (L-1)/(N-1) (5.6 % for the
default 8 of 125; measured 4-5 %); it is measured during training (every
:data:`NEIGHBOUR_EVERY` global steps, over the learners' visible neighbour slots)
and recorded per episode and in the policy metadata. ``learners_per_env = 1`` is the
literal version. After every re-placement of the traffic the learners are the
vehicles at evenly spaced ranks of the (lane, position) order of their ring
(:meth:`BatchedSim.spread_columns <trafficval.sim.core.BatchedSim.spread_columns>`), so
they start spread over all lanes and along the ring, never bunched.

Episodes and traces
-------------------
An episode is ``train.steps_per_episode`` global steps (1 s each) after a random
re-placement of every ring (:meth:`BatchedSim.reset`). The learner's traces, Q and
π persist across episodes: Jaakkola's method is for a continuing average-reward
task, and the ring is one — the re-placement only re-mixes the traffic so it never
settles into one platoon pattern. The credit that leaks across a re-placement is
bounded by the trace horizon 1/(1-γ_t) (10 s at the start, 50 s at the end of a
default level, 4·10^4 global steps), small against an episode of 200 s.

Level 0 is not written by default: the validation compares levels 1..K and the
uniform baseline, and a level-0 file would add a model to it. With
``train.save_level0`` it is written as ``level-0`` (the rule's one-hot table) with
the visits of the level-0 drivers in the level-1 training traffic as its n_model(s).

What is exported
----------------
The learner's π does not settle: π(·|s) moves ε toward the greedy action of a Q
that averages all past visits, so it overshoots and oscillates around the optimum;
its time average converges. ``probs`` is therefore the visit-weighted mean of the
policy the learner *acted by* over the last ``train.average_fraction`` of the
episodes: for state s, the mean of π_t(·|s) over the learner visits of s in that
window once s has had more than ``train.average_min_visits`` visits (its converged
part: the first visits still carry the uniform start) — i.e. exactly the expected
action frequencies of the trained learners in that window, the thing the validation
compares with drivers' action frequencies. States not visited so in the window keep
the final π (their last update). ``visits`` are the learner visits K(s) over the
whole training (the validation's n_model(s)); ``q`` and ``v`` the final Q and V.

Files (``DIR``) and cache check
-------------------------------
``DIR/level-k.{npz,json}`` (:func:`~trafficval.policy.save_policy`) and the
diagnostics beside them (:mod:`trafficval.rl.diagnostics`). The JSON records the
settings, the seeds, the step counts, the wall time, the trafficval version,
:func:`config_digest`, the digest of the code that trained it
(:func:`trafficval.artifacts.code_digest`) and the ``run_id`` its set shares;
:func:`policies_match` uses them to tell whether a folder already holds the
policies a config would train.

``DIR`` holds one training run, replaced as a whole: the new set is built in a
staging folder ``DIR/.train-XXXX/`` and only when every level is written are its
files moved into ``DIR`` (JSON last) and the files of the previous run that the new
set does not replace removed (:func:`~trafficval.policy.install_policy_set`). An
interrupted or failed training removes its staging folder and leaves the previous
set as it was; the user's other files in ``DIR`` are never touched.

Randomness: level k draws only from ``SeedSequence(train.seed, spawn_key=(k,))``
(sim, learner sampling and mixture placement get one child each), so the same
seed and settings give bit-identical policies, and level 1 does not depend on K.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import tempfile
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from trafficval import __version__, artifacts
from trafficval.artifacts import provenance
from trafficval.config import Config, ConfigError
from trafficval.policy import (
    RUN_ID,
    Policy,
    PolicyError,
    install_policy_set,
    read_policy_metadata,
    save_policy,
)
from trafficval.rl.backoff import backoff_policy
from trafficval.rl.diagnostics import (
    EPISODES_SUFFIX,
    TOP_STATES_SUFFIX,
    EpisodeStats,
    NeighbourCounter,
    TopStateTracker,
    TrainingDiagnostics,
    diagnostics_paths,
    entropy_rows,
    episodes_frame,
    visited_entropy,
    weighted_entropy,
    write_diagnostics,
)
from trafficval.rl.episode import EpisodeCounts, run_episode
from trafficval.rl.jaakkola import JaakkolaLearner, uniform_start
from trafficval.sim.core import BatchedSim
from trafficval.sim.drivers import Driver, PolicyDriver, assign, mixture_assignment
from trafficval.sim.level0 import Level0Driver, level0_policy, level0_probs
from trafficval.spaces import N_ACTIONS, StateSpace, legal_actions

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

KIND = "level-k best response (Jaakkola-Singh-Jordan), trafficval train"
LEVEL0_KIND = "level-0 rule (DESIGN.md), trafficval train"
ADDED_LEVEL0_KIND = "level-0 rule (DESIGN.md), added beside trained levels by trafficval run"
"""The level-0 rule the demo pipeline saves beside a trained set: part of that set."""
NEIGHBOUR_EVERY = 10
"""Global steps between two measurements of the learners' neighbours (~2 % of the time)."""
TRACE_MEMORY_LIMIT = 8 * 2**30
"""Largest eligibility-trace table (bytes) the trainer allocates; see :func:`check_training`."""
DIGEST_SECTIONS = ("spaces", "sim", "reward", "learner", "train")
"""The settings that determine the trained policies (the pipeline's policy-cache key too)."""
PLOT_FILES = ("training-reward.png", "training-entropy.png", "training-top-states.png")


class TrainingProgress(Protocol):
    """What :func:`train_levels` reports while it runs (the CLI draws bars from it)."""

    def start_level(self, level: int, episodes: int) -> None: ...

    def episode(self, stats: EpisodeStats) -> None: ...

    def end_level(self, result: LevelResult) -> None: ...


@dataclass(frozen=True)
class LevelResult:
    """One trained level: the policy (with its metadata), its diagnostics and counts."""

    level: int
    policy: Policy
    diagnostics: TrainingDiagnostics
    global_steps: int
    learner_steps: int
    vehicle_steps: int
    wall_time_s: float
    final_mean_reward: float
    entropy_visited: float
    entropy_weighted: float
    learner_neighbour_share: float
    level0_visits: IntArray | None = None

    @property
    def episodes(self) -> int:
        return len(self.diagnostics.episodes)

    @property
    def learner_steps_per_s(self) -> float:
        return self.learner_steps / self.wall_time_s if self.wall_time_s > 0 else math.nan

    @property
    def vehicle_steps_per_s(self) -> float:
        return self.vehicle_steps / self.wall_time_s if self.wall_time_s > 0 else math.nan


# ---------------------------------------------------------------------- settings
def config_digest(config: Config) -> str:
    """Digest of every setting that determines the trained policies (seed included).

    The same key as the pipeline's policy cache: spaces, sim, reward, learner, train.
    """
    return config.digest(*DIGEST_SECTIONS)


def trace_bytes(config: Config) -> int:
    """Memory of the learner's eligibility traces: S x (A+1) x B·L float64."""
    n_states = StateSpace(config.spaces).size
    traces = config.train.n_envs * config.train.learners_per_env
    return n_states * (N_ACTIONS + 1) * traces * 8


def check_training(config: Config) -> None:
    """Settings that are fine one by one but not together; raises :class:`ConfigError`."""
    tr, n = config.train, config.sim.n_vehicles
    if tr.learners_per_env >= n:
        raise ConfigError(
            f"train.learners_per_env = {tr.learners_per_env} must be < sim.n_vehicles = {n} "
            "(the learners need level-(k-1) traffic around them)"
        )
    need = trace_bytes(config)
    limit = TRACE_MEMORY_LIMIT
    try:
        limit = min(limit, os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") // 2)
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        pass
    if need > limit:
        raise ConfigError(
            f"train.n_envs x train.learners_per_env = {tr.n_envs * tr.learners_per_env} learner "
            f"traces need {need / 2**30:.1f} GiB of eligibility traces (states x 8 x traces x 8 "
            f"bytes), more than the {limit / 2**30:.1f} GiB allowed; use fewer envs or learners"
        )


def initial_policy(config: Config, legal: npt.NDArray[np.bool_]) -> npt.NDArray[np.float64] | None:
    """The learner's start, ``(1 - w)`` uniform over the legal actions plus ``w`` the level-0
    rule (``learner.prior_level0 = w``); None for the method's uniform start (w = 0)."""
    w = float(config.learner.prior_level0)
    if w == 0.0:
        return None
    return (1.0 - w) * uniform_start(legal) + w * level0_probs(config.spaces)


def level_seed(seed: int, level: int) -> np.random.SeedSequence:
    """The seed sequence of level ``level``: child ``level`` of ``SeedSequence(seed)``."""
    return np.random.SeedSequence(seed, spawn_key=(level,))


# ---------------------------------------------------------------------- traffic
def opponent_levels(level: int, mixture: bool) -> list[int]:
    """Levels of the other drivers when level ``level`` is trained."""
    return list(range(level)) if mixture else [level - 1]


def opponent_drivers(
    level: int, policies: dict[int, Policy], config: Config
) -> tuple[list[Driver], list[float]]:
    """Drivers of the traffic of level ``level`` and their shares (equal)."""
    levels = opponent_levels(level, config.train.mixture)
    drivers: list[Driver] = [
        Level0Driver(config.spaces) if j == 0 else PolicyDriver(policies[j]) for j in levels
    ]
    return drivers, [1.0 / len(levels)] * len(levels)


def learner_assignment(
    n_envs: int,
    n_vehicles: int,
    n_learners: int,
    weights: Sequence[float],
    rng: np.random.Generator,
) -> IntArray:
    """Columns ``0..L-1`` are learners (EXTERNAL); the rest drive by the opponents."""
    external = range(n_learners)
    if len(weights) == 1:
        return assign(n_envs, n_vehicles, driver=0, external=external)
    return mixture_assignment(n_envs, n_vehicles, weights, rng, external=external)


# ---------------------------------------------------------------------- one level
def train_level(
    level: int,
    policies: dict[int, Policy],
    config: Config,
    *,
    progress: TrainingProgress | None = None,
) -> LevelResult:
    """Train level ``level`` (>= 1) against the traffic of the lower ``policies``.

    Parameters
    ----------
    level : int
        The level to train.
    policies : dict of int to Policy
        Trained lower levels by level (level 0 is the rule and need not be given).
    config : Config
        All settings; ``config.train`` drives the loop (see the module docstring).
    progress : TrainingProgress, optional
        Told about every episode.

    Returns
    -------
    LevelResult
        The policy (probs, visits, q, v, metadata) and the diagnostics.
    """
    check_training(config)
    t0 = time.perf_counter()
    tr = config.train
    B, L, N = tr.n_envs, tr.learners_per_env, config.sim.n_vehicles
    T, E, SPE = B * L, tr.episodes, tr.steps_per_episode
    space = StateSpace(config.spaces)
    S = space.size
    sim_ss, learner_ss, mix_ss = level_seed(tr.seed, level).spawn(3)
    drivers, weights = opponent_drivers(level, policies, config)
    asg = learner_assignment(B, N, L, weights, np.random.default_rng(mix_ss))
    try:
        sim = BatchedSim.from_config(config, B, drivers=drivers, assignment=asg, seed=sim_ss)
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(f"sim: {exc}") from None
    # a learner on the leftmost (rightmost) lane cannot move left (right): those actions
    # would be no-ops that the data record as something else (spaces.legal_actions)
    legal = legal_actions(config.spaces)
    learner = JaakkolaLearner(
        S, N_ACTIONS, T, config.learner, legal=legal, initial=initial_policy(config, legal)
    )
    rng = np.random.default_rng(learner_ss)
    avg_start = E - round(tr.average_fraction * E)
    tracker = TopStateTracker(S)
    neighbours = NeighbourCounter(sim, L)
    level0_visits = np.zeros(S, dtype=np.int64) if level == 1 and tr.save_level0 else None
    n_other = n_visible = 0
    stats: list[EpisodeStats] = []
    if progress is not None:
        progress.start_level(level, E)
    for ep in range(E):
        if ep:
            sim.reset()
        sim.spread_columns(L)
        averaging = ep >= avg_start
        if averaging:  # from now on: the policy the learners act by, weighted by visits
            learner.start_averaging(tr.average_min_visits)
        # the episode's global steps in one compiled call (trafficval.rl.episode): act,
        # sim.step, observe, tracker.record, the reward-term sums and, every
        # NEIGHBOUR_EVERY steps, the neighbour count, exactly as a per-step loop
        counts = EpisodeCounts()
        run_episode(
            sim, learner, rng, SPE, tracker=tracker, neighbours=neighbours,
            neighbour_every=NEIGHBOUR_EVERY, counts=counts, others=level0_visits,
        )  # fmt: skip
        sums = counts.sums
        ep_other, ep_visible = (int(x) for x in counts.neighbours)
        n_other += ep_other
        n_visible += ep_visible
        tracker.end_episode(learner.policy, learner.visits)
        mean = sums / (SPE * T)
        visits = learner.visits
        # one compiled pass (numpy's vectorised log over the table here made every later
        # step of the loop measurably slower on the reference machine; cause not found)
        h_visited, h_weighted = visited_entropy(learner.policy, visits)
        stats.append(
            EpisodeStats(
                level=level,
                episode=ep + 1,
                global_steps=learner.t,
                learner_steps=learner.t * T,
                mean_reward=float(mean[0]),
                collision_rate=float(-mean[1]),
                speed_term=float(mean[2]),
                distance_term=float(mean[3]),
                effort_term=float(mean[4]),
                entropy_visited=h_visited,
                entropy_weighted=h_weighted,
                visited_states=int(np.count_nonzero(visits)),
                learner_neighbour_share=ep_other / ep_visible if ep_visible else math.nan,
                average_reward=learner.average_reward,
                gamma=config.learner.gamma(learner.t),
                wall_time_s=time.perf_counter() - t0,
            )
        )
        if progress is not None:
            progress.episode(stats[-1])

    visits = learner.visits.copy()
    probs = learner.policy.copy()
    pi_sum, pi_n = learner.averaged_policy
    seen = pi_n > 0 if pi_n.size else np.zeros(S, dtype=bool)
    if seen.any():
        mean_pi = pi_sum[seen] / pi_n[seen, None]
        probs[seen] = mean_pi / mean_pi.sum(axis=1, keepdims=True)
    if tr.backoff_visits > 0:  # unfamiliar states act like familiar ones of their context
        probs = backoff_policy(probs, visits, config.spaces, strength=tr.backoff_visits)
    q, v = learner.q.copy(), learner.v.copy()
    diag = TrainingDiagnostics(
        level, episodes_frame(stats), tracker.frame(visits, level, config.spaces), None
    )
    wall = time.perf_counter() - t0
    tail = diag.episodes["mean_reward"].to_numpy()[-max(1, E // 10) :]
    share = n_other / n_visible if n_visible else math.nan
    result_stats = {
        "global_steps": int(learner.t),
        "learner_steps": int(learner.t * T),
        "vehicle_steps": int(learner.t * B * N),
        "final_mean_reward": float(tail.mean()),
        # the learner's policy and visits are those of the last episode's end
        "entropy_visited": stats[-1].entropy_visited,
        "entropy_weighted": stats[-1].entropy_weighted,
        "learner_neighbour_share": share,
    }
    meta = _policy_metadata(level, config, weights, result_stats, wall, visits, probs, avg_start)
    meta["averaging"]["states"] = int(np.count_nonzero(seen))
    meta["average_reward"] = learner.average_reward
    policy = Policy(
        level=level,
        probs=probs,
        visits=visits,
        spaces=config.spaces,
        q=q,
        v=v,
        metadata=meta,
        name=f"level-{level}",
    )
    return LevelResult(
        level=level,
        policy=policy,
        diagnostics=diag,
        wall_time_s=wall,
        level0_visits=level0_visits,
        **result_stats,  # type: ignore[arg-type]
    )


def _none_if_nan(x: float) -> float | None:
    return None if isinstance(x, float) and math.isnan(x) else x


def _policy_metadata(
    level: int,
    config: Config,
    weights: Sequence[float],
    counts: dict[str, Any],
    wall: float,
    visits: IntArray,
    probs: FloatArray,
    avg_start: int,
) -> dict[str, Any]:
    tr = config.train
    window = f"episodes {avg_start + 1}..{tr.episodes}" if avg_start < tr.episodes else "none"
    return {
        **provenance(),
        "kind": KIND,
        "trained_against": {
            "levels": opponent_levels(level, tr.mixture),
            "mixture": tr.mixture,
            "weights": list(weights),
        },
        "probs": (
            "visit-weighted mean of the learners' policy over the last "
            f"{tr.average_fraction:g} of the episodes ({window}); states not visited then "
            "keep the final policy"
        ),
        "visits": "learner visits per state over the whole training (n_model(s))",
        "reward": dataclasses.asdict(config.reward),
        "learner": dataclasses.asdict(config.learner),
        "train": dataclasses.asdict(tr),
        "sim": dataclasses.asdict(config.sim),
        "seed": tr.seed,
        "level_seed": {"entropy": tr.seed, "spawn_key": [level]},
        "config_digest": config_digest(config),
        "code_digest": artifacts.code_digest(),
        "episodes": tr.episodes,
        "steps_per_episode": tr.steps_per_episode,
        "n_envs": tr.n_envs,
        "learners_per_env": tr.learners_per_env,
        "n_traces": tr.n_envs * tr.learners_per_env,
        "n_vehicles": config.sim.n_vehicles,
        **{k: _none_if_nan(v) for k, v in counts.items()},
        "wall_time_s": wall,
        "visited_states": int(np.count_nonzero(visits)),
        "exported_entropy_visited": float(entropy_rows(probs[visits > 0]).mean())
        if visits.any()
        else None,
        "exported_entropy_weighted": _none_if_nan(weighted_entropy(probs, visits)),
        "averaging": {"fraction": tr.average_fraction, "first_episode": avg_start + 1},
        "diagnostics": {
            "episodes": f"level-{level}{EPISODES_SUFFIX}",
            "top_states": f"level-{level}{TOP_STATES_SUFFIX}",
        },
    }


# ---------------------------------------------------------------------- all levels
def _ours(json_path: Path) -> bool:
    try:  # size-capped and checked: the folder may hold anything under a policy's name
        meta = read_policy_metadata(json_path)
    except PolicyError:
        return False
    return meta.get("kind") in (KIND, LEVEL0_KIND, ADDED_LEVEL0_KIND)


def set_files(directory: Path) -> list[Path]:
    """The files of the ``trafficval train`` set in ``directory``: what a new set replaces.

    For every ``level-*.json`` made by ``trafficval train`` (its ``kind``): the JSON,
    the npz and the diagnostics; and the training plots. Other files are the user's.
    """
    files: list[Path] = []
    for js in sorted(directory.glob("level-*.json")):
        if js.is_file() and _ours(js):
            stem = js.with_suffix("")
            files += [p for p in (js, stem.with_suffix(".npz"), *diagnostics_paths(stem))
                      if p.is_file()]  # fmt: skip
    files += [directory / name for name in PLOT_FILES if (directory / name).is_file()]
    return files


def train_levels(
    config: Config, out_dir: str | Path, *, progress: TrainingProgress | None = None
) -> list[Path]:
    """Train levels 1..``train.levels`` in turn and write them to ``out_dir`` as one set.

    The set is built in a staging folder inside ``out_dir`` and replaces the previous
    set only when complete (module docstring, Files): an interrupt or error leaves
    the previous set untouched and no staging folder. Every policy of the set (level
    0 too) carries one fresh ``run_id``. Within a level the diagnostics are written
    before the policy, the policy's JSON last. Returns the policy stems in
    ``out_dir`` (``level-0`` first when ``train.save_level0``).
    """
    check_training(config)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run_id = uuid.uuid4().hex
    policies: dict[int, Policy] = {}
    names: list[str] = []
    staging = Path(tempfile.mkdtemp(prefix=".train-", dir=out))
    try:
        for k in range(1, config.train.levels + 1):
            result = train_level(k, policies, config, progress=progress)
            write_diagnostics(staging / f"level-{k}", result.diagnostics)
            save_policy(_with_run(result.policy, run_id), staging / f"level-{k}")
            names.append(f"level-{k}")
            policies[k] = result.policy
            if result.level0_visits is not None:
                level0 = _with_run(_level0_policy(config, result.level0_visits), run_id)
                save_policy(level0, staging / "level-0")
                names.insert(0, "level-0")
            if progress is not None:
                diag = dataclasses.replace(result.diagnostics, stem=out / f"level-{k}")
                progress.end_level(dataclasses.replace(result, diagnostics=diag))
        install_policy_set(staging, out, set_files(out))
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return [out / name for name in names]


def _with_run(policy: Policy, run_id: str) -> Policy:
    """``policy`` with ``run_id`` in its metadata (the arrays are the same objects)."""
    return dataclasses.replace(policy, metadata={**policy.metadata, RUN_ID: run_id})


def _level0_policy(config: Config, visits: IntArray) -> Policy:
    base = level0_policy(config.spaces)
    meta = {
        **base.metadata,  # rule_based: defined in every state, no visit filter
        **provenance(),
        "kind": LEVEL0_KIND,
        "visits": "visits of the level-0 drivers in the level-1 training traffic",
        "seed": config.train.seed,
        "config_digest": config_digest(config),
        "code_digest": artifacts.code_digest(),
    }
    return dataclasses.replace(base, visits=visits, metadata=meta)


# ---------------------------------------------------------------------- evaluation
def evaluate_policy(
    policy: Policy,
    config: Config,
    *,
    against: Policy | None = None,
    n_envs: int | None = None,
    steps: int = 300,
    seed: int = 0,
) -> tuple[float, float]:
    """Mean reward per step of ``train.learners_per_env`` vehicles per ring driving by ``policy``.

    The other vehicles drive by ``against`` (``None``: the level-0 rule); the learner
    columns are spread as in training and the policy is frozen (sampled, no learning).
    Returns the mean and its standard error over the rings (each ring's mean is one
    independent sample), so two policies compared with the same ``seed`` see the same
    initial traffic.
    """
    tr = config.train
    B = n_envs or tr.n_envs
    L, N = tr.learners_per_env, config.sim.n_vehicles
    opponent: Driver = Level0Driver(config.spaces) if against is None else PolicyDriver(against)
    asg = assign(B, N, driver=0)
    asg[:, :L] = 1
    sim = BatchedSim.from_config(
        config, B, drivers=[opponent, PolicyDriver(policy)], assignment=asg, seed=seed
    )
    sim.spread_columns(L)
    total = np.zeros(B)
    for _ in range(steps):
        total += sim.step().reward[:, :L].mean(axis=1)
    per_ring = total / steps
    se = float(per_ring.std(ddof=1) / math.sqrt(B)) if B > 1 else math.nan
    return float(per_ring.mean()), se


# ---------------------------------------------------------------------- cache check
def policy_mismatch(directory: str | Path, config: Config) -> str | None:
    """Why ``directory`` does not hold the policies ``config`` would train, or ``None``.

    Checks, for every level 1..``train.levels`` (and level 0 with ``train.save_level0``):
    both files exist, the JSON is a trafficval policy of that level made by
    ``trafficval train`` with the same :func:`config_digest` (all settings and the
    seed), the same trafficval version and the same code
    (:func:`trafficval.artifacts.code_digest`: an edit does not change the version),
    and all levels carry one ``run_id`` (one training run). The arrays are not read.
    """
    d = Path(directory)
    digest = config_digest(config)
    code = artifacts.code_digest()
    first_run: tuple[Path, object] | None = None
    levels = ([0] if config.train.save_level0 else []) + list(range(1, config.train.levels + 1))
    for k in levels:
        js, npz = d / f"level-{k}.json", d / f"level-{k}.npz"
        if not js.is_file() or not npz.is_file():
            return f"{js.with_suffix('')}: policy missing"
        try:  # the loader's own checks: size cap, UTF-8, format, a level in range
            meta = read_policy_metadata(js)
        except PolicyError as exc:
            return str(exc)
        if meta.get("level") != k:
            return f"{js}: level {meta.get('level')!r}, expected {k}"
        if meta.get("config_digest") != digest:
            return f"{js}: made with other settings ({_differences(meta, config)})"
        if meta.get("trafficval_version") != __version__:
            return f"{js}: made by trafficval {meta.get('trafficval_version')}, not {__version__}"
        if meta.get("code_digest") != code:
            made = meta.get("code_digest")
            return (
                f"{js}: made by other code (code digest {str(made)[:16] if made else 'none'}, "
                f"not {code[:16]})"
            )
        if first_run is None:
            first_run = (js, meta.get(RUN_ID))
        elif meta.get(RUN_ID) != first_run[1]:
            return (
                f"{js}: run {meta.get(RUN_ID) or 'none'}, but {first_run[0].name} is of run "
                f"{first_run[1] or 'none'} (not one training run)"
            )
    return None


def _differences(meta: dict[str, Any], config: Config) -> str:
    """The settings recorded in a policy's metadata that differ from ``config``."""
    now = config.to_dict()
    diffs = []
    for section in DIGEST_SECTIONS:
        old = meta.get(section)
        if not isinstance(old, dict):
            diffs.append(f"no {section} settings recorded")
            continue
        for key in sorted(set(old) | set(now[section])):
            if old.get(key) != now[section].get(key):
                diffs.append(f"{section}.{key} = {old.get(key)!r}, not {now[section].get(key)!r}")
    return "; ".join(diffs) or f"digest {meta.get('config_digest')}"


def policies_match(directory: str | Path, config: Config) -> bool:
    """Whether ``directory`` holds the policies ``config`` would train.

    See :func:`policy_mismatch` for what is checked and for the reason when not.
    """
    return policy_mismatch(directory, config) is None


__all__ = [
    "KIND",
    "NEIGHBOUR_EVERY",
    "LevelResult",
    "NeighbourCounter",
    "TrainingProgress",
    "check_training",
    "config_digest",
    "evaluate_policy",
    "level_seed",
    "opponent_drivers",
    "opponent_levels",
    "policies_match",
    "policy_mismatch",
    "set_files",
    "train_level",
    "train_levels",
]
