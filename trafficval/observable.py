"""What the data can show of a level-k driver: its *observable* action distribution.

A policy gives the action a driver *chooses*; a trajectory file shows what the
vehicle *did*, through physics (speed bounds), a measurement process (NGSIM's
noise) and a finite road section (tracks of ~50 s, neighbours cut off at the
edges). Real data are therefore tested against each level's observable model: the
level simulated in traffic, recorded through the same window as the data
(:mod:`trafficval.sim.window`), passed through the measurement model
(:mod:`trafficval.measurement`) and ingested by the very code that ingests the data
(:func:`trafficval.steps.decision_steps`); the model of state s is the distribution
of the ingested action class over every step of the level's drivers in s.

A synthetic file (``trafficval synth``) is made by the same :func:`record`, so a
synthetic driver of level k and the observable model of level k are two draws of
one process: the recovery proof on synthetic data certifies what users run on real
data.

Which traffic the modelled drivers drive in is a choice (``synth.model_traffic``):
``"mixture"``, one simulation of an equal mix of levels 0..K whose drivers are
counted per level; ``"previous"``, level-k drivers among level-(k-1) drivers, as in
training (one simulation per level). The report shows the sensitivity to it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
import pandas as pd

from trafficval.artifacts import provenance
from trafficval.config import Config
from trafficval.policy import Policy
from trafficval.sim.core import BatchedSim
from trafficval.sim.drivers import driver_for, mixture_assignment
from trafficval.sim.export import Run, simulate
from trafficval.sim.window import WindowedRun, window_frames
from trafficval.spaces import N_ACTIONS, StateSpace

FIRST_FRAME = 10


@dataclass(frozen=True)
class Recording:
    """Synthetic traffic as the data would record it, and what really happened."""

    frames: pd.DataFrame  # the frame table, noised (as read from a file)
    truth: pd.DataFrame  # vehicle_id -> level, driver, env, vehicle
    run: Run
    levels: tuple[int, ...]
    weights: list[float]
    window: WindowedRun
    noise: str


def mixture_sim(
    policies: Mapping[int, Policy | None],
    config: Config,
    *,
    envs: int,
    seed: int,
    weights: Sequence[float] | None = None,
) -> tuple[BatchedSim, tuple[int, ...], list[float]]:
    """A simulator whose drivers are a known mixture of ``policies`` (by level).

    The root seed is split in two: one stream for the simulation, one for which
    vehicle follows which level (:func:`~trafficval.sim.drivers.mixture_assignment`).
    """
    if envs < 1:
        raise ValueError(f"envs must be >= 1, got {envs}")
    levels = tuple(sorted(int(k) for k in policies))
    if not levels:
        raise ValueError("no levels to simulate")
    w = [1.0] * len(levels) if weights is None else list(weights)
    if len(w) != len(levels):
        raise ValueError(f"{len(w)} weights for {len(levels)} levels")
    drivers = [driver_for(policies[k], config.spaces) for k in levels]
    sim_seed, assign_seed = np.random.SeedSequence(seed).spawn(2)
    assignment = mixture_assignment(
        envs, config.sim.n_vehicles, w, np.random.default_rng(assign_seed)
    )
    sim = BatchedSim.from_config(
        config, envs, drivers=drivers, assignment=assignment, seed=sim_seed
    )
    return sim, levels, w


def synthetic_config(config: Config) -> Config:
    """The settings of a synthetic recording: the training ring stretched to ``synth.ring_m``.

    The density (vehicles per metre of 5-lane road) stays that of ``sim``, so a
    level-k driver meets the traffic it was trained in; only the road is longer, so
    that a 640 m window fits with room for the sight range at both ends.
    """
    sim = config.sim
    ring = config.synth.ring_m
    n = max(1, round(sim.n_vehicles * ring / sim.road_length_m))
    return replace(config, sim=replace(sim, road_length_m=ring, n_vehicles=n))


def noise_model(name: str) -> Any:
    """The measurement model called ``name`` (``synth.noise``), or None for ``"none"``."""
    if name == "none":
        return None
    from trafficval.measurement import NGSIM

    if name == "ngsim":
        return NGSIM
    raise ValueError(f"unknown noise model {name!r}")


def record(
    policies: Mapping[int, Policy | None],
    config: Config,
    *,
    envs: int,
    minutes: float,
    seed: int,
    weights: Sequence[float] | None = None,
    noise: str | None = None,
    on_step: Callable[[int], None] | None = None,
) -> Recording:
    """Simulate a known mixture of levels and record it through the window and the noise.

    The root seed is split three ways: simulation, driver assignment (both in
    :func:`mixture_sim`) and measurement noise. ``noise`` overrides
    ``config.synth.noise``.
    """
    if config.synth.window_m <= 0:
        raise ValueError("a recording needs a window (synth.window_m > 0)")
    cfg = synthetic_config(config)
    # mixture_sim takes children 0 and 1 of SeedSequence(seed); the noise child 2
    noise_seed = np.random.SeedSequence(seed).spawn(3)[2]
    sim, levels, w = mixture_sim(policies, cfg, envs=envs, seed=seed, weights=weights)
    run = simulate(sim, max(1, round(minutes * 60.0 / cfg.sim.step_s)), on_step=on_step)
    win = window_frames(run, sim, window_m=config.synth.window_m, first_frame=FIRST_FRAME)
    name = config.synth.noise if noise is None else noise
    model = noise_model(name)
    frames = win.frames
    if model is not None:
        from trafficval.measurement import apply_noise

        frames = apply_noise(frames, model, np.random.default_rng(noise_seed))
    return Recording(frames, win.truth, run, levels, w, win, name)


def ingest_recording(rec: Recording, config: Config) -> tuple[pd.DataFrame, Any]:
    """The recording's decision steps, by the data's own code, with the truth beside them.

    Adds ``true_level`` and, from the simulator's record of the same instant, the
    clean observed action (``sim_observed``), the chosen action (``sim_chosen``) and
    the simulator's state (``sim_state``): what the ingest should have found.
    """
    from trafficval.steps import decision_steps

    steps, stats = decision_steps(rec.frames, config)
    tr = rec.truth.set_index("vehicle_id")
    vid = steps["vehicle_id"].to_numpy()
    env = tr["env"].reindex(vid).to_numpy()
    veh = tr["vehicle"].reindex(vid).to_numpy()
    w = rec.window
    k = (steps["frame"].to_numpy() - w.first_frame - env * w.ring_frames) // round(
        config.sim.step_s * 10
    )
    steps = steps.assign(
        true_level=tr["level"].reindex(vid).to_numpy(),
        sim_observed=rec.run.observed[k, env, veh],
        sim_chosen=rec.run.actions[k, env, veh],
        sim_state=rec.run.states[k, env, veh],
    )
    return steps, stats


@dataclass(frozen=True)
class Agreement:
    """How much of the simulated truth the ingest recovers from a noised recording."""

    steps: int
    action: float  # ingested action class == the clean observable class
    chosen: float  # ingested action class == the chosen action
    state: float  # ingested state == the simulator's state
    by_action: dict[str, float]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def agreement(steps: pd.DataFrame) -> Agreement:
    """Agreement of ingested classes with the simulator's, from :func:`ingest_recording`."""
    from trafficval.spaces import Action

    a = steps["action"].to_numpy()
    obs = steps["sim_observed"].to_numpy()
    by = {
        Action(k).name.lower(): float((a[obs == k] == k).mean())
        for k in range(N_ACTIONS)
        if (obs == k).any()
    }
    return Agreement(
        steps=len(steps),
        action=float((a == obs).mean()) if len(steps) else float("nan"),
        chosen=float((a == steps["sim_chosen"].to_numpy()).mean()) if len(steps) else np.nan,
        state=float((steps["state"].to_numpy() == steps["sim_state"].to_numpy()).mean())
        if len(steps)
        else float("nan"),
        by_action=by,
    )


def count_models(
    steps: pd.DataFrame,
    levels: Sequence[int],
    policies: Mapping[int, Policy | None],
    config: Config,
    metadata: Mapping[str, Any],
) -> dict[int, Policy]:
    """Per level, the ingested action distribution of its drivers in each state.

    States never seen get the policy's own distribution and no visits, so the
    visit filter of the validation never compares them.
    """
    size = StateSpace(config.spaces).size
    state = steps["state"].to_numpy(np.int64)
    action = steps["action"].to_numpy(np.int64)
    level = steps["true_level"].to_numpy()
    models: dict[int, Policy] = {}
    for k in levels:
        sel = level == k
        counts = np.bincount(
            state[sel] * N_ACTIONS + action[sel], minlength=size * N_ACTIONS
        ).reshape(size, N_ACTIONS)
        n = counts.sum(axis=1)
        base = policies[k]
        if base is None:
            from trafficval.sim.level0 import level0_probs

            fallback = level0_probs(config.spaces)
        else:
            fallback = base.probs
        probs = np.where(n[:, None] > 0, counts / np.maximum(n, 1)[:, None], fallback)
        models[k] = Policy(
            level=k,
            probs=probs,
            visits=n.astype(np.int64),
            spaces=config.spaces,
            name=f"level-{k}",
            metadata={**provenance(), **metadata, "model_steps": int(sel.sum()),
                      "generating_policy": {} if base is None else policy_identity(base)},
        )  # fmt: skip
    return models


def policy_identity(policy: Policy) -> dict[str, object]:
    """What identifies a generating policy in a synthetic artefact's metadata."""
    md = policy.metadata
    keep = ("level", "seed", "config_digest", "trafficval_version", "learner_steps")
    return {k: md[k] for k in keep if k in md}


@dataclass(frozen=True)
class ObservableModels:
    """The observable models of every level and how they were made."""

    models: dict[int, Policy]
    agreement: Agreement
    traffic: str
    steps: int
    excluded: dict[str, int]
    recording: pd.DataFrame | None = None  # the recorded decision steps (realism columns)
    collision_share: float = float("nan")  # simulated vehicle-steps that are collisions


def observable_models(
    policies: Mapping[int, Policy | None],
    config: Config,
    *,
    seed: int,
    traffic: str | None = None,
    on_step: Callable[[int], None] | None = None,
) -> ObservableModels:
    """Each level's observable action distribution (see the module docstring).

    Parameters
    ----------
    policies : mapping level -> Policy or None
        The levels to model (``None``: the level-0 rule); for ``"previous"`` traffic
        level k - 1 must be among them for every modelled k >= 1.
    config : Config
        ``synth`` says how long, how many rings, which window and noise.
    seed : int
        Root seed; use another than the tested data's, so no data build their own model.
    traffic : {"mixture", "previous"}, optional
        Default ``config.synth.model_traffic``.
    """
    traffic = config.synth.model_traffic if traffic is None else traffic
    levels = sorted(int(k) for k in policies)
    sc = config.synth
    base_meta: dict[str, Any] = {
        "kind": "observable actions of level-k drivers in synthetic traffic",
        "traffic": traffic,
        "config_digest": config.digest("spaces", "ingest", "sim", "reward", "synth"),
        "synth": {"window_m": sc.window_m, "ring_m": sc.ring_m, "noise": sc.noise,
                  "minutes": sc.model_minutes, "envs": sc.model_envs, "seed": seed},
    }  # fmt: skip
    if traffic == "mixture":
        rec = record(policies, config, envs=sc.model_envs, minutes=sc.model_minutes,
                     seed=seed, on_step=on_step)  # fmt: skip
        steps, stats = ingest_recording(rec, config)
        models = count_models(steps, levels, policies, config, base_meta)
        return ObservableModels(models, agreement(steps), traffic, len(steps),
                                dict(stats.excluded), _realism_columns(steps),
                                float(rec.run.collided.mean()))  # fmt: skip
    if traffic != "previous":
        raise ValueError(f"traffic must be 'mixture' or 'previous', got {traffic!r}")
    models = {}
    all_steps = []
    excluded: dict[str, int] = {}
    collided = []
    for i, k in enumerate(levels):
        mix = {k: policies[k]} if k == 0 else {k: policies[k], k - 1: policies[k - 1]}
        # a quarter of level k among level k-1 (level 0 alone): enough steps of level k
        # while most of its neighbours are level k-1, as in training
        w = None if k == 0 else [0.75, 0.25]
        rec = record(mix, config, envs=sc.model_envs, minutes=sc.model_minutes,
                     seed=seed + 1000 * i, weights=w, on_step=on_step)  # fmt: skip
        steps, stats = ingest_recording(rec, config)
        models.update(count_models(steps, [k], policies, config, base_meta))
        all_steps.append(steps[steps["true_level"] == k])
        collided.append(float(rec.run.collided.mean()))
        for r, c in stats.excluded.items():
            excluded[r] = excluded.get(r, 0) + c
    steps = pd.concat(all_steps, ignore_index=True)
    return ObservableModels(models, agreement(steps), traffic, len(steps), excluded,
                            _realism_columns(steps), float(np.mean(collided)))  # fmt: skip


def _realism_columns(steps: pd.DataFrame) -> pd.DataFrame:
    """The columns of a recording that the realism comparison reads (compact)."""
    from trafficval.realism import STEP_COLUMNS

    return steps[[*STEP_COLUMNS, "true_level"]].reset_index(drop=True)


def model_distance(
    a: Mapping[int, Policy], b: Mapping[int, Policy], *, min_visits: int
) -> list[dict[str, Any]]:
    """Per level: how far two sets of observable models are apart where both are estimated.

    The total variation distance between the two distributions of each state that both
    models saw at least ``min_visits`` times, weighted by the first model's visits:
    how much the traffic a level drives in changes what the data show of it.
    """
    rows: list[dict[str, Any]] = []
    for k in sorted(set(a) & set(b)):
        both = (a[k].visits >= min_visits) & (b[k].visits >= min_visits)
        if not both.any():
            rows.append({"level": k, "states": 0, "mean TV": float("nan")})
            continue
        tv = 0.5 * np.abs(a[k].probs[both] - b[k].probs[both]).sum(axis=1)
        w = a[k].visits[both].astype(np.float64)
        rows.append({"level": k, "states": int(both.sum()),
                     "mean TV": float(np.average(tv, weights=w)),
                     "90th percentile TV": float(np.quantile(tv, 0.9))})  # fmt: skip
    return rows
