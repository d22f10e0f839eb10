"""Synthetic NGSIM data with a known answer: traffic of a known mixture of level-k drivers.

The recovery proof of the pipeline: simulate US-101-like traffic whose drivers
follow level-0..3 in known proportions, record it as NGSIM would, write it in the
FHWA layout with ``truth.csv`` (vehicle id -> level), and run the very same
ingest -> validate -> report path on it as on real data (see
``tests/test_recovery.py``).

"As NGSIM would" (the default, ``synth.window_m = 640``): rings of
``synth.ring_m`` at the training density, of which a camera records the first
640 m (:mod:`trafficval.sim.window`: a new vehicle id per passage, tracks of
~30-60 s, nothing beyond the section's ends), with NGSIM's measurement noise on
positions and speeds (``synth.noise``, :mod:`trafficval.measurement`). The file is
gzipped (``synthetic-us101.txt.gz``). :func:`trafficval.observable.record` makes
these recordings, for the files and for the observable models alike.

``synth.window_m = 0`` writes the whole training ring instead, noise-free
(``synthetic-us101.txt``: one id per driver, tracks of the whole run, ghost rows
across the seam; :func:`trafficval.sim.export.export_run`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from trafficval.artifacts import provenance
from trafficval.config import Config
from trafficval.observable import mixture_sim, policy_identity
from trafficval.policy import Policy, PolicyError, check_one_run, find_policies, load_policy
from trafficval.sim.export import ExportSummary, export_run

TRAJECTORIES_NAME = "synthetic-us101.txt"
WINDOW_NAME = "synthetic-us101.txt.gz"
TRUTH_NAME = "truth.csv"


@dataclass(frozen=True)
class RecordingSummary:
    """Counts of a windowed, noised synthetic file (what the CLI prints)."""

    path: str
    steps: int
    envs: int
    vehicles: int
    rows: int
    passages: int
    window_m: float
    ring_m: float
    noise: str
    collisions: int
    agreement: dict[str, Any]
    truth_path: str
    meta_path: str

    def rows_for_print(self) -> list[tuple[str, Any]]:
        a = self.agreement
        return [
            ("trajectories", self.path),
            ("steps x rings x vehicles", f"{self.steps:,} x {self.envs} x {self.vehicles}"),
            ("window", f"{self.window_m:g} m of a {self.ring_m:g} m ring"),
            ("rows", f"{self.rows:,}"),
            ("passages (vehicle ids)", f"{self.passages:,}"),
            ("noise", self.noise),
            ("collisions (vehicle-steps, whole ring)", f"{self.collisions:,}"),
            ("ingested = true action class", f"{a['action']:.1%} of {a['steps']:,} steps"),
            ("ingested = true state", f"{a['state']:.1%}"),
            ("truth", self.truth_path),
            ("metadata", self.meta_path),
        ]


@dataclass(frozen=True)
class SynthResult:
    """Where a synthetic run was written and what it holds."""

    trajectories: Path
    truth: Path
    levels: tuple[int, ...]
    summary: ExportSummary | RecordingSummary


def mixture_weights(levels: Sequence[int], weights: Sequence[float] | None) -> list[float]:
    """The shares of ``levels`` (in that order) from ``weights``: one positive, finite
    weight per level, normalised to sum to 1; ``None`` or empty is the equal mixture.

    Raises
    ------
    ValueError
        If the counts differ or a weight is not a positive finite number.
    """
    n = len(levels)
    if n == 0:
        raise ValueError("no levels to mix")
    if weights is None or len(weights) == 0:
        return [1.0 / n] * n
    w = [float(x) for x in weights]
    if len(w) != n:
        lv = " ".join(str(int(k)) for k in levels)
        raise ValueError(
            f"{len(w)} weight(s) for {n} level(s) ({lv}): give one weight per level, in the "
            "levels' order"
        )
    if any(not 0.0 < x < float("inf") for x in w):
        raise ValueError(f"weights must all be positive and finite, got {w}")
    total = sum(w)
    return [x / total for x in w]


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


def synthesize(
    out_dir: str | Path,
    policies: Mapping[int, Policy | None],
    config: Config,
    *,
    minutes: float | None = None,
    envs: int | None = None,
    seed: int = 2019,
    weights: Sequence[float] | None = None,
    on_step: Callable[[int], None] | None = None,
) -> SynthResult:
    """Simulate a known mixture of level-k drivers and write it as NGSIM + truth.

    Parameters
    ----------
    out_dir : path
        Folder for the trajectories (FHWA whitespace layout), their ``.meta.json``
        sidecar and ``truth.csv``.
    policies : mapping level -> Policy or None
        The generating models; ``None`` is the level-0 rule.
    config : Config
        Settings (``sim``, ``spaces``, ``reward``, ``ingest`` and ``synth``).
    minutes : float, optional
        Simulated time (default ``synth.minutes``); one decision step per ``sim.step_s``.
    envs : int, optional
        Independent rings (default ``synth.envs``).
    seed : int
        Root seed of the simulation, the driver assignment and the noise.
    weights : sequence of float, optional
        Weight of each level (in ``sorted(policies)`` order), positive, normalised
        (:func:`mixture_weights`); by default ``synth.weights``, and an equal mixture
        when that is empty. ``truth.csv`` holds the level of every driver.
    """
    order = sorted(int(k) for k in policies)
    weights = mixture_weights(order, config.synth.weights if weights is None else weights)
    minutes = config.synth.minutes if minutes is None else minutes
    envs = config.synth.envs if envs is None else envs
    if not minutes > 0:
        raise ValueError(f"minutes must be > 0, got {minutes}")
    out = Path(out_dir)
    if config.synth.window_m > 0:
        return _synthesize_window(out, policies, config, minutes=minutes, envs=envs,
                                  seed=seed, weights=weights, on_step=on_step)  # fmt: skip
    sim, levels, w = mixture_sim(policies, config, envs=envs, seed=seed, weights=weights)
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
                str(k): ({} if p is None else {"name": p.label, **policy_identity(p)})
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


def _synthesize_window(
    out: Path,
    policies: Mapping[int, Policy | None],
    config: Config,
    *,
    minutes: float,
    envs: int,
    seed: int,
    weights: Sequence[float] | None,
    on_step: Callable[[int], None] | None,
) -> SynthResult:
    """:func:`synthesize` through the observation window and the measurement model."""
    import json

    from trafficval.artifacts import write_text_atomic
    from trafficval.observable import agreement, ingest_recording, record
    from trafficval.sim.export import BASE_TIME_MS
    from trafficval.sim.window import write_fhwa

    rec = record(policies, config, envs=envs, minutes=minutes, seed=seed, weights=weights,
                 on_step=on_step)  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    path = out / WINDOW_NAME
    rows = write_fhwa(rec.frames, path, base_time_ms=BASE_TIME_MS)
    write_text_atomic(out / TRUTH_NAME, rec.truth.to_csv(index=False))
    agree = agreement(ingest_recording(rec, config)[0]).as_dict()
    T, B, N = rec.run.y.shape
    meta_path = out / (WINDOW_NAME.removesuffix(".txt.gz") + ".meta.json")
    summary = RecordingSummary(
        path=str(path), steps=T, envs=B, vehicles=N, rows=rows, passages=rec.window.passages,
        window_m=rec.window.window_m, ring_m=rec.window.ring_m, noise=rec.noise,
        collisions=int(rec.run.collided.sum()), agreement=agree,
        truth_path=str(out / TRUTH_NAME), meta_path=str(meta_path),
    )  # fmt: skip
    meta = provenance(
        kind="synthetic-ngsim-recording",
        synthetic=True,
        synth={
            "levels": list(rec.levels), "weights": rec.weights, "minutes": minutes,
            "envs": envs, "seed": seed, "window_m": rec.window.window_m,
            "ring_m": rec.window.ring_m, "noise": rec.noise,
            "policies": {
                str(k): ({} if p is None else {"name": p.label, **policy_identity(p)})
                for k, p in policies.items()
            },
        },
        summary=asdict(summary),
        config=config.to_dict(),
    )  # fmt: skip
    write_text_atomic(meta_path, json.dumps(meta, indent=2, sort_keys=True, default=str))
    return SynthResult(path, out / TRUTH_NAME, rec.levels, summary)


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
