"""Synthetic NGSIM data with a known answer: traffic of a known mixture of level-k drivers.

The recovery proof of the pipeline: simulate US-101-like ring traffic whose
drivers follow level-0..3 in known proportions, export it in the FHWA NGSIM
layout with ``truth.csv`` (vehicle id -> level), and run the very same
ingest -> validate -> report path on it as on real data. If the pipeline is
right, each synthetic driver's generating policy is accepted in most of its
states and the uniform baseline is not (see ``tests/test_recovery.py``).

Each simulated driver is a slot of a ring of ``sim.n_vehicles`` vehicles;
``envs`` rings are laid end to end in one file, so a run of ``minutes`` minutes
has ``envs * n_vehicles`` drivers (plus re-placed colliders under new ids), each
with up to ``60 * minutes`` decision steps: far longer tracks than NGSIM's
~50 s per vehicle, so the per-driver, per-state tests have data.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from trafficval.artifacts import provenance
from trafficval.config import Config
from trafficval.policy import Policy, PolicyError, check_one_run, find_policies, load_policy
from trafficval.sim.core import BatchedSim
from trafficval.sim.drivers import driver_for, mixture_assignment
from trafficval.sim.export import ExportSummary, export_run

TRAJECTORIES_NAME = "synthetic-us101.txt"
TRUTH_NAME = "truth.csv"


@dataclass(frozen=True)
class SynthResult:
    """Where a synthetic run was written and what it holds."""

    trajectories: Path
    truth: Path
    levels: tuple[int, ...]
    summary: ExportSummary


def load_level_policies(
    directory: str | Path, levels: Sequence[int], config: Config
) -> dict[int, Policy | None]:
    """Policies for ``levels`` from a directory (level 0 is the rule: ``None``).

    The directory's policies must be of one training run
    (:func:`~trafficval.policy.check_one_run`): the levels of a mixture are meant to
    be trained on each other, not taken from two runs.
    """
    wanted = {int(k) for k in levels if int(k) != 0}
    found: dict[int, Policy | None] = {0: None} if 0 in levels else {}
    if wanted:
        loaded = []
        for stem in find_policies(directory):
            pol = load_policy(stem, spaces=config.spaces)
            loaded.append((stem.with_suffix(".json"), pol.metadata))
            if pol.level in wanted:
                found[pol.level] = pol
        check_one_run(directory, loaded)
        missing = sorted(wanted - set(found))
        if missing:
            raise PolicyError(
                f"{directory}: no policy for level(s) {missing} (train them with "
                f"'trafficval train --levels {max(missing)} --out {directory}')"
            )
    return found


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


def synthesize(
    out_dir: str | Path,
    policies: Mapping[int, Policy | None],
    config: Config,
    *,
    minutes: float = 10.0,
    envs: int = 4,
    seed: int = 2019,
    weights: Sequence[float] | None = None,
    on_step: Callable[[int], None] | None = None,
) -> SynthResult:
    """Simulate a known mixture of level-k drivers and write it as NGSIM + truth.

    Parameters
    ----------
    out_dir : path
        Folder for ``synthetic-us101.txt`` (FHWA whitespace layout), its
        ``.meta.json`` sidecar and ``truth.csv``.
    policies : mapping level -> Policy or None
        The generating models; ``None`` is the level-0 rule.
    config : Config
        Settings (``sim``, ``spaces``, ``reward`` are used).
    minutes : float
        Simulated time; one decision step per ``sim.step_s``.
    envs : int
        Independent rings of ``sim.n_vehicles`` drivers each.
    seed : int
        Root seed of the simulation and of the driver assignment.
    weights : sequence of float, optional
        Share of each level (in ``sorted(policies)`` order); equal by default.
    """
    if not minutes > 0:
        raise ValueError(f"minutes must be > 0, got {minutes}")
    sim, levels, w = mixture_sim(policies, config, envs=envs, seed=seed, weights=weights)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n_steps = max(1, round(minutes * 60.0 / config.sim.step_s))
    meta = {
        "synthetic": True,
        "synth": {
            "levels": list(levels),
            "weights": w,
            "minutes": minutes,
            "envs": envs,
            "seed": seed,
            "policies": {
                str(k): ({} if p is None else {"name": p.label, **_policy_identity(p)})
                for k, p in policies.items()
            },
        },
        "config": config.to_dict(),
    }
    summary, _ = export_run(
        sim,
        n_steps,
        out / TRAJECTORIES_NAME,
        truth_path=out / TRUTH_NAME,
        on_step=on_step,
        metadata=meta,
    )
    return SynthResult(out / TRAJECTORIES_NAME, out / TRUTH_NAME, levels, summary)


def _policy_identity(policy: Policy) -> dict[str, object]:
    md = policy.metadata
    keep = ("level", "seed", "config_digest", "trafficval_version", "learner_steps")
    return {k: md[k] for k in keep if k in md}


def ensure_policies(
    directory: str | Path, levels: Sequence[int], config: Config, *, progress: Any = None
) -> dict[int, Policy | None]:
    """Level policies from ``directory``, training the missing ones there first.

    ``progress``: a :class:`trafficval.rl.levelk.TrainingProgress` for that training.
    """
    d = Path(directory)
    top = max((int(k) for k in levels), default=0)
    if top > 0:
        try:
            return load_level_policies(d, levels, config)
        except PolicyError:
            from trafficval.rl.levelk import train_levels

            cfg = replace(config, train=replace(config.train, levels=top))
            train_levels(cfg, d, progress=progress)
    return load_level_policies(d, levels, config)


def observable_models(
    policies: Mapping[int, Policy | None],
    config: Config,
    *,
    minutes: float = 10.0,
    envs: int = 4,
    seed: int = 2020,
    weights: Sequence[float] | None = None,
) -> dict[int, Policy]:
    """Each level's *observable* action distribution in a synthetic traffic mix.

    A policy gives the action a driver chooses; the data show what it did. The two
    differ where the physics intervenes: a driver at the 88 km/h limit who
    "accelerates" is seen to maintain. So the model a synthetic driver of level k
    must be tested against is policy k *and* the physics of that traffic: the
    distribution of the data classifier's action per state, over every level-k
    driver of an independent simulation of the same mixture (another seed, so the
    tested data are not used to build their own model). Steps that end in a
    collision are left out, as the ingest leaves them out. States never seen get
    the policy's own distribution and no visits (so the visit filter skips them).
    """
    from trafficval.sim.export import simulate
    from trafficval.spaces import N_ACTIONS, StateSpace

    sim, levels, w = mixture_sim(policies, config, envs=envs, seed=seed, weights=weights)
    run = simulate(sim, max(1, round(minutes * 60.0 / config.sim.step_s)))
    size = StateSpace(config.spaces).size
    keep = ~run.collided
    level = np.broadcast_to(run.levels[None], run.states.shape)[keep]
    state, action = run.states[keep], run.observed[keep]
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
            metadata={
                **provenance(),
                "kind": "observable actions of level-k drivers in synthetic traffic",
                "config_digest": config.digest("spaces", "sim", "reward"),
                "synth": {"levels": list(levels), "weights": w, "minutes": minutes,
                          "envs": envs, "seed": seed},
                "generating_policy": {} if base is None else _policy_identity(base),
                "clamped_share": float(run.clamped.mean()),
                "observed_not_chosen_share": float((run.observed != run.actions).mean()),
            },
        )  # fmt: skip
    return models
