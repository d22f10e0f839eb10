"""One job from data to report: ingest -> train -> validate -> report.

What ``trafficval run`` does, as a Python API. Every stage is the same function
the single commands call; this module only chooses inputs and outputs, reuses
what was made before with the same settings, and records what it did:

``<out>/steps.parquet``
    the decision-step table (the ingest cache makes a re-run cheap);
``<out>/policies/level-k.{npz,json}``
    the level-k policies, reused when a copy made with the same ``spaces``,
    ``sim``, ``reward``, ``learner`` and ``train`` settings, seed and trafficval
    version exists in the cache (``$TRAFFICVAL_CACHE/policies/<digest>``);
``<out>/results.parquet``
    the validation results, with ``true_level`` when the data have a truth table;
``<out>/index.html``, ``summary.md``, figures and tables
    the report.

``--demo`` first writes synthetic traffic from a known mixture of the level-0..3
drivers (:mod:`trafficval.synth`) into ``<out>/synthetic/`` and runs on it, so
the report also carries the recovery proof. The synthetic drivers are then tested
against each level's *observable* action distribution in that traffic, estimated
from a second, independent synthetic run (:func:`trafficval.synth.observable_models`):
a policy gives the action a driver chooses, the data show what it did, and the two
differ where the physics intervenes (a driver at the speed limit who "accelerates"
is seen to maintain). Unless set, the test is the exact one, for which the
recovery criteria are stated.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from trafficval.config import Config
from trafficval.policy import Policy

DATA_SUFFIXES = (".txt", ".csv", ".zip", ".gz", ".bz2")
DEMO_MINUTES = 10.0
DEMO_ENVS = 4


class NoDataError(FileNotFoundError):
    """No NGSIM files where ``trafficval run`` looked; says how to get them."""


@dataclass
class RunSummary:
    """What a run made and how long each stage took."""

    out: Path
    data: list[Path] = field(default_factory=list)
    truth: Path | None = None
    synthetic: bool = False
    policies_reused: bool = False
    stage_s: dict[str, float] = field(default_factory=dict)
    notes: list[tuple[str, str]] = field(default_factory=list)

    @property
    def report(self) -> Path:
        return self.out / "index.html"


def data_dir() -> Path:
    env = os.environ.get("TRAFFICVAL_DATA")
    return Path(env) if env else Path("data") / "ngsim"


def find_data(directory: Path | None = None) -> list[Path]:
    """NGSIM files in ``directory`` (default ``$TRAFFICVAL_DATA`` or ``data/ngsim``)."""
    d = directory or data_dir()
    if not d.is_dir():
        return []
    files = [
        p for p in sorted(d.iterdir()) if p.is_file() and p.name.lower().endswith(DATA_SUFFIXES)
    ]
    return [p for p in files if not p.name.startswith(".")]


def no_data_message(directory: Path) -> str:
    return (
        f"no NGSIM files in {directory}: run 'trafficval download us101' to fetch the official "
        f"US-101 data into {directory}, or put the FHWA files (trajectories-0750am-0805am.txt, "
        "...) or a data.transportation.gov CSV export there by hand (see data/README.md), or "
        "pass --data PATH...; 'trafficval run --demo' runs offline on synthetic traffic"
    )


def policy_cache_dir(config: Config) -> Path:
    from trafficval import __version__
    from trafficval.dataset import default_cache_dir
    from trafficval.rl.levelk import config_digest

    # the trainer's own digest, so the cache key and policies_match never disagree
    return default_cache_dir() / "policies" / f"{config_digest(config)}-{__version__}"


def ensure_trained(
    config: Config,
    out: Path,
    *,
    retrain: bool = False,
    use_cache: bool = True,
    progress: Any = None,
) -> tuple[Path, bool]:
    """Policies for levels 1..K in ``out``, trained or copied from the cache.

    Returns the policy folder and whether cached policies were reused.
    ``progress`` is a :class:`trafficval.rl.levelk.TrainingProgress` (or None).
    """
    from trafficval.rl.levelk import policies_match, train_levels

    target = out / "policies"
    if not retrain and policies_match(target, config):
        return target, True
    cached = policy_cache_dir(config)
    if use_cache and not retrain and policies_match(cached, config):
        _copy_policies(cached, target)
        return target, True
    train_levels(config, target, progress=progress)
    if use_cache:
        _copy_policies(target, cached)
    return target, False


def _save_models(models: Mapping[int, Policy], trained: Path, directory: Path) -> Path:
    """Save the demo's observable-action models, with the training diagnostics beside them."""
    from trafficval.policy import save_policy

    directory.mkdir(parents=True, exist_ok=True)
    for level, model in models.items():
        save_policy(model, directory / f"level-{level}")
    for extra in (*trained.glob("*.diagnostics.csv"), *trained.glob("*.top-states.csv")):
        shutil.copy2(extra, directory / extra.name)
    return directory


def _add_level0(directory: Path, config: Config) -> None:
    """Save the level-0 rule beside the trained levels (it drives part of the demo)."""
    from trafficval.policy import save_policy
    from trafficval.sim.level0 import level0_policy

    if not (directory / "level-0.json").is_file():
        save_policy(level0_policy(config.spaces), directory / "level-0")


def _copy_policies(src: Path, dst: Path) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    # JSON last: a policy whose JSON exists is complete (trafficval.policy)
    files = sorted(p for p in src.iterdir() if p.is_file())
    for p in sorted(files, key=lambda p: p.suffix == ".json"):
        tmp = dst / f".{p.name}.tmp"
        shutil.copy2(p, tmp)
        os.replace(tmp, dst / p.name)


def run(
    config: Config,
    out: str | Path,
    *,
    data: Sequence[str | Path] | None = None,
    demo: bool = False,
    retrain: bool = False,
    seed: int | None = None,
    on_stage: Callable[[str], None] | None = None,
    train_progress: Any = None,
) -> RunSummary:
    """Ingest -> train -> validate -> report; see the module docstring."""
    from trafficval.dataset import build_steps, write_steps
    from trafficval.report import write_report
    from trafficval.validate import validate_files, write_results

    if seed is not None:
        config = replace(config, train=replace(config.train, seed=seed))
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = RunSummary(out=out_dir, synthetic=demo)

    def stage(name: str) -> Callable[[], None]:
        if on_stage is not None:
            on_stage(name)
        t0 = time.perf_counter()

        def done() -> None:
            summary.stage_s[name] = time.perf_counter() - t0

        return done

    if demo:
        done = stage("train")
        policies, summary.policies_reused = ensure_trained(
            config, out_dir, retrain=retrain, progress=train_progress
        )
        _add_level0(policies, config)
        done()
        done = stage("synthesize")
        from trafficval.synth import load_level_policies, observable_models, synthesize

        levels = [0, *range(1, config.train.levels + 1)]
        generating = load_level_policies(policies, levels, config)
        syn = synthesize(
            out_dir / "synthetic",
            generating,
            config,
            minutes=DEMO_MINUTES,
            envs=DEMO_ENVS,
            seed=config.train.seed + 1,
        )
        summary.data, summary.truth = [syn.trajectories], syn.truth
        done()
        done = stage("observable models")
        policies = _save_models(
            observable_models(
                generating, config, minutes=DEMO_MINUTES, envs=DEMO_ENVS,
                seed=config.train.seed + 2,
            ),
            policies,
            out_dir / "models",
        )  # fmt: skip
        summary.notes.append(
            ("models", f"observable action distributions of levels {levels} from an "
             "independent synthetic run (see the report)")
        )  # fmt: skip
        done()
    else:
        paths = [Path(p) for p in data] if data else find_data()
        if not paths:
            raise NoDataError(no_data_message(data_dir()))
        summary.data = paths
        truth = [p.parent / "truth.csv" for p in paths if (p.parent / "truth.csv").is_file()]
        summary.truth = truth[0] if truth else None

    done = stage("ingest")
    steps, meta, ingest_summary = build_steps(summary.data, config)
    if summary.synthetic:
        meta["synthetic"] = True
    write_steps(steps, meta, out_dir / "steps.parquet")
    summary.notes.append(("decision steps", f"{ingest_summary.decision_steps:,} "
                          f"({ingest_summary.drivers:,} drivers)"))  # fmt: skip
    done()

    if not demo:
        done = stage("train")
        policies, summary.policies_reused = ensure_trained(
            config, out_dir, retrain=retrain, progress=train_progress
        )
        done()

    done = stage("validate")
    validation = validate_files(
        out_dir / "steps.parquet", policies, config.validate, truth_path=summary.truth
    )
    write_results(validation, out_dir / "results.parquet")
    done()

    done = stage("report")
    write_report(
        out_dir / "results.parquet",
        out_dir,
        steps_path=out_dir / "steps.parquet",
        config=config.report,
    )
    done()
    return summary
