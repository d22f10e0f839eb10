"""One job from data to report: ingest -> train -> validate -> report.

What ``trafficval run`` does, as a Python API. Every stage is the same function
the single commands call; this module only chooses inputs and outputs, reuses
what was made before with the same settings, and records what it did:

``<out>/steps.parquet``
    the decision-step table (the ingest cache makes a re-run cheap);
``<out>/policies/level-k.{npz,json}``
    the level-k policies, reused when a copy made with the same ``spaces``,
    ``sim``, ``reward``, ``learner`` and ``train`` settings, seed, trafficval
    version and code (:func:`trafficval.artifacts.code_digest`) exists in the cache
    (``$TRAFFICVAL_CACHE/policies/<digest>-<version>-<code>``, see
    :func:`ensure_trained`);
``<out>/results.parquet``
    the validation results, with ``true_level`` when the data have a truth table;
``<out>/population.csv``, ``population_posteriors.csv``
    who is which level: the population shares of the types with bootstrap intervals
    and each driver's posterior (the report's population section,
    :mod:`trafficval.population`, with the ``population`` settings);
``<out>/seeds/seed-<s>/``
    with ``seeds = N > 1`` (``trafficval run --seeds N``): the policies and observable
    models of the other training seeds ``train.seed + i * uncertainty.seed_stride``,
    each validated against the same decision steps; the headline of every seed travels
    in the results' metadata (``seeds``), and the report shows its spread
    (``seeds.csv``, ``seed_spread.csv``; :func:`seed_headlines`);
``<out>/index.html``, ``summary.md``, figures and tables
    the report.

Real data and the demo run one path. The drivers' actions are tested against each
level's *observable* action distribution (``validate.models = "observable"``,
:mod:`trafficval.observable`): the level simulated, recorded through a 640 m
window with NGSIM's measurement noise and ingested by the data's own code, in a
simulation independent of everything else (seed ``train.seed + 2``), saved in
``<out>/models/``. ``validate.models = "chosen"`` tests against the policy tables
instead (the paper's literal procedure).

``--demo`` first writes synthetic traffic from a known mixture of the level-0..3
drivers, recorded the same way (:mod:`trafficval.synth`), into ``<out>/synthetic/``
(gzipped, :func:`compressed`) and runs the real-data path on it, so the report
carries the recovery proof of exactly what users run on real data.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
import uuid
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from trafficval import artifacts
from trafficval.config import Config
from trafficval.policy import RUN_ID, Policy

DATA_SUFFIXES = (".txt", ".csv", ".zip", ".gz", ".bz2")
RECORDING_NAME = "recording.parquet"
"""The observable models' recorded decision steps, beside the models (realism)."""
CACHE_MANIFEST = "SHA256SUMS"
"""Checksums of a policy-cache entry (``sha256sum -c`` format), written last."""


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
    """The cache folder of the policies ``config`` trains: keyed by settings, version, code.

    The settings key is the trainer's own digest, so the cache key and
    :func:`~trafficval.rl.levelk.policies_match` never disagree; the code digest
    because an edit under the same version trains other policies.
    """
    from trafficval import __version__
    from trafficval.dataset import default_cache_dir
    from trafficval.rl.levelk import config_digest

    code = artifacts.code_digest()[:16]
    return default_cache_dir() / "policies" / f"{config_digest(config)}-{__version__}-{code}"


def ensure_trained(
    config: Config,
    out: Path,
    *,
    retrain: bool = False,
    use_cache: bool = True,
    progress: Any = None,
) -> tuple[Path, bool]:
    """Policies for levels 1..K in ``out``, trained or copied from the cache.

    Returns the policy folder and whether existing policies were reused. Used in
    this order: the set already in ``out/policies`` if it matches ``config``; the
    cache entry (:func:`policy_cache_dir`) if every file of it matches the checksum
    recorded when it was written (a truncated or replaced file is ignored with a
    warning naming it); else a new training, stored in the cache afterwards. Both
    copies are atomic as a set: built in a staging folder, then moved into place.
    ``progress`` is a :class:`trafficval.rl.levelk.TrainingProgress` (or None).
    """
    from trafficval.rl.levelk import policies_match, train_levels

    target = out / "policies"
    if not retrain and policies_match(target, config):
        return target, True
    cached = policy_cache_dir(config)
    if use_cache and not retrain and _restore_cached(cached, target, config):
        return target, True
    train_levels(config, target, progress=progress)
    if use_cache:
        _store_cached(target, cached)
    return target, False


def _read_manifest(cached: Path) -> dict[str, str] | None:
    """``{file name: sha256}`` of a cache entry, or ``None`` (with a warning) if unusable."""
    manifest = cached / CACHE_MANIFEST
    try:
        lines = manifest.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        _cache_warning(f"{manifest}: missing or unreadable (incomplete cache entry)")
        return None
    sums: dict[str, str] = {}
    for line in lines:
        digest, _, name = line.partition("  ")
        plain_name = bool(name) and name == Path(name).name and not name.startswith(".")
        if not artifacts.is_hex256(digest) or not plain_name:
            _cache_warning(f"{manifest}: malformed line {line[:80]!r}")
            return None
        sums[name] = digest
    if not sums:
        _cache_warning(f"{manifest}: lists no files")
        return None
    return sums


def _cache_warning(problem: str) -> None:
    warnings.warn(f"{problem}; the cached policies are not used", RuntimeWarning, stacklevel=3)


def _restore_cached(cached: Path, target: Path, config: Config) -> bool:
    """Install the cache entry ``cached`` as the set of ``target`` if it is intact and fits.

    Each file is copied into a staging folder and the copy checked against the
    manifest (what is checked is what is used); only a complete, verified set that
    :func:`~trafficval.rl.levelk.policy_mismatch` accepts replaces ``target``'s set.
    """
    from trafficval.artifacts import file_sha256
    from trafficval.policy import install_policy_set
    from trafficval.rl.levelk import policy_mismatch, set_files

    if not cached.is_dir():
        return False
    sums = _read_manifest(cached)
    if sums is None:
        return False
    target.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".cache-", dir=target))
    try:
        for name, digest in sums.items():
            src, copy = cached / name, staging / name
            try:
                shutil.copyfile(src, copy)
            except OSError as exc:
                _cache_warning(f"{src}: unreadable ({exc.strerror or exc})")
                return False
            if file_sha256(copy) != digest:
                _cache_warning(
                    f"{src}: does not match its checksum in {CACHE_MANIFEST} (truncated or "
                    "replaced)"
                )
                return False
        why = policy_mismatch(staging, config)
        if why is not None:
            _cache_warning(f"{cached}: {why.replace(str(staging), str(cached))}")
            return False
        install_policy_set(staging, target, set_files(target))
        return True
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _store_cached(trained: Path, cached: Path) -> None:
    """Copy the trained set of ``trained`` into the cache entry ``cached``, as a whole.

    The copy is built in a staging folder beside the entry, its checksums written
    last, and the folder renamed onto the entry (replacing a bad one). A cache that
    cannot be written only costs a retraining later: a warning, not an error.
    """
    from trafficval.artifacts import file_sha256, write_text_atomic
    from trafficval.rl.levelk import set_files

    try:
        cached.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{cached.name}.", dir=cached.parent))
    except OSError as exc:
        warnings.warn(f"{cached}: policy cache not written ({exc})", RuntimeWarning, stacklevel=2)
        return
    try:
        lines = []
        for p in set_files(trained):
            shutil.copyfile(p, staging / p.name)
            lines.append(f"{file_sha256(staging / p.name)}  {p.name}")
        write_text_atomic(staging / CACHE_MANIFEST, "\n".join(lines) + "\n")
        _replace_dir(staging, cached)
    except OSError as exc:
        warnings.warn(f"{cached}: policy cache not written ({exc})", RuntimeWarning, stacklevel=2)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _replace_dir(new: Path, dst: Path) -> None:
    """Rename the folder ``new`` onto ``dst``, moving an existing ``dst`` aside first."""
    old = dst.with_name(f".{dst.name}.old-{uuid.uuid4().hex[:8]}")
    try:
        os.replace(dst, old)
    except FileNotFoundError:
        pass
    try:
        os.replace(new, dst)
    except OSError:
        if not dst.is_dir():  # another process's entry is as good as ours
            raise
    finally:
        shutil.rmtree(old, ignore_errors=True)


def _save_models(models: Mapping[int, Policy], trained: Path, directory: Path) -> Path:
    """Save the demo's observable-action models, with the training diagnostics beside them.

    The models carry the ``run_id`` of the trained policies they were estimated from,
    and replace the previous models of ``directory`` as one set (staging folder), so
    the folder never mixes two runs (:func:`trafficval.policy.check_one_run`).
    """
    from trafficval.policy import folder_run_id, install_policy_set, save_policy

    run_id = folder_run_id(trained)
    directory.mkdir(parents=True, exist_ok=True)
    old = [
        p
        for pattern in ("level-*.json", "level-*.npz", "*.diagnostics.csv", "*.top-states.csv")
        for p in directory.glob(pattern)
        if p.is_file()
    ]
    staging = Path(tempfile.mkdtemp(prefix=".models-", dir=directory))
    try:
        for level, model in models.items():
            meta = {**model.metadata, RUN_ID: run_id} if run_id else model.metadata
            save_policy(replace(model, metadata=meta), staging / f"level-{level}")
        for extra in (*trained.glob("*.diagnostics.csv"), *trained.glob("*.top-states.csv")):
            shutil.copy2(extra, staging / extra.name)
        install_policy_set(staging, directory, old)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return directory


def make_observable_models(trained: Path, config: Config, directory: Path) -> Path:
    """The observable models of the levels in ``trained`` (and level 0), saved in ``directory``.

    Seed ``train.seed + 2``: independent of the demo's synthetic data (``+ 1``) and of
    the training. How well the ingest recovered the simulated truth on the model's
    own recording (:class:`trafficval.observable.Agreement`) is kept in each model's
    metadata for the report.
    """
    from trafficval.observable import observable_models
    from trafficval.synth import load_level_policies

    levels = [0, *range(1, config.train.levels + 1)]
    generating = load_level_policies(trained, levels, config)
    om = observable_models(generating, config, seed=config.train.seed + 2)
    extra = {"agreement": om.agreement.as_dict(), "model_steps_all": om.steps,
             "excluded": om.excluded, "collision_share": om.collision_share}  # fmt: skip
    models = {k: replace(m, metadata={**m.metadata, **extra}) for k, m in om.models.items()}
    out = _save_models(models, trained, directory)
    if om.recording is not None:  # the simulated side of the report's realism section
        from trafficval.artifacts import write_parquet

        write_parquet(om.recording, directory / RECORDING_NAME,
                      {"kind": "observable-model recording", "collision_share":
                       om.collision_share, "traffic": om.traffic})  # fmt: skip
    return out


def realism_rows(data: Any, recording: Path) -> list[dict[str, Any]]:
    """:func:`trafficval.realism.realism_table` of the data's steps and the model recording."""
    from trafficval.artifacts import read_parquet
    from trafficval.realism import realism_table

    sim, meta = read_parquet(recording)
    share = meta.get("collision_share")
    table = realism_table(data, sim, sim_collision_share=None if share is None else float(share))
    return [{str(k): (None if isinstance(v, float) and v != v else v) for k, v in row.items()}
            for row in table.to_dict(orient="records")]  # fmt: skip


def traffic_sensitivity(
    trained: Path, models_dir: Path, config: Config, steps: Any, *, truth: Path | None
) -> dict[str, Any]:
    """The observable models made in the other traffic, and what they change.

    A shorter recording (``synth.sensitivity_envs`` rings) in the traffic that
    ``synth.model_traffic`` is not; the distance of its models from the used ones
    (:func:`trafficval.observable.model_distance`) and the validation against them,
    summarised like :func:`chosen_summary`.
    """
    from trafficval.config import MODEL_TRAFFIC
    from trafficval.observable import model_distance, observable_models
    from trafficval.policy import load_policy
    from trafficval.synth import load_level_policies
    from trafficval.validate import validate

    other = next(t for t in MODEL_TRAFFIC if t != config.synth.model_traffic)
    levels = [0, *range(1, config.train.levels + 1)]
    generating = load_level_policies(trained, levels, config)
    small = replace(config, synth=replace(config.synth, model_envs=config.synth.sensitivity_envs))
    alt = observable_models(generating, small, seed=config.train.seed + 3, traffic=other).models
    used = {k: load_policy(models_dir / f"level-{k}", spaces=config.spaces) for k in levels}
    from trafficval.validate import read_truth

    res = validate(
        steps, list(alt.values()), config.validate,
        truth=read_truth(truth) if truth is not None else None,
    ).results  # fmt: skip
    return {
        "traffic": other,
        "used": config.synth.model_traffic,
        "rings": config.synth.sensitivity_envs,
        "distance": model_distance(used, alt, min_visits=config.validate.min_model_visits),
        "results": chosen_summary(res),
    }


def chosen_summary(results: Any) -> list[dict[str, Any]]:
    """Per n_limit and model: compared states and % not rejected (and, with a truth, the
    generating level's acceptance), of a validation against the policy tables."""
    import numpy as np

    rows: list[dict[str, Any]] = []
    for (n, model), g in results.groupby(["n_limit", "model"], observed=True):
        row: dict[str, Any] = {"n_limit": int(n), "model": str(model), "states compared": len(g),
                               "not rejected %": 100 * float(1 - g["rejected"].mean())}  # fmt: skip
        if "true_level" in g.columns:
            own = g[g["level"].to_numpy() == g["true_level"].to_numpy(dtype=float, na_value=np.nan)]
            row["true level accepted %"] = (
                100 * float(1 - own["rejected"].mean()) if len(own) else float("nan")
            )
        rows.append(row)
    return rows


def training_seeds(config: Config, n: int) -> list[int]:
    """The ``n`` training seeds of ``run --seeds n``: ``train.seed + i * seed_stride``."""
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"seeds must be an integer >= 1, got {n!r}")
    return [config.train.seed + i * config.uncertainty.seed_stride for i in range(n)]


def _headline_rows(seed: int, headline: Any) -> list[dict[str, Any]]:
    """One seed's headline (:func:`trafficval.validate.headline`) as the report's rows."""
    return [
        {"seed": int(seed), "n_limit": int(r["n_limit"]), "set": str(r["set"]),
         "model": str(r["model"]), "pct": float(r["pooled_pct"]),
         "n_states": int(r["compared_states"]), "drivers": int(r["drivers"])}
        for r in headline.to_dict("records")
    ]  # fmt: skip


def seed_headlines(
    config: Config,
    out: Path,
    first: Any,
    n: int,
    *,
    truth: Path | None,
    retrain: bool = False,
    progress: Any = None,
) -> dict[str, Any]:
    """The headline of every training seed: ``first`` (the run's own validation, seed
    ``train.seed``) and ``n - 1`` more trainings, each made into observable models (as
    the run's, ``validate.models``) in ``out/seeds/seed-<s>`` and validated against the
    run's decision steps. Returns ``{"seeds": [...], "rows": [...]}`` for the results'
    metadata (rows: seed, n_limit, set, model, pct, n_states, drivers)."""
    from trafficval.validate import validate_files

    seeds = training_seeds(config, n)
    rows = _headline_rows(seeds[0], first.headline)
    for s in seeds[1:]:
        cfg = replace(config, train=replace(config.train, seed=s))
        folder = out / "seeds" / f"seed-{s}"
        policies, _ = ensure_trained(cfg, folder, retrain=retrain, progress=progress)
        _add_level0(policies, cfg)
        if config.validate.models == "observable":
            policies = make_observable_models(policies, cfg, folder / "models")
        val = validate_files(out / "steps.parquet", policies, config.validate, truth_path=truth)
        rows += _headline_rows(s, val.headline)
    return {"seeds": seeds, "rows": rows}


def compressed(path: Path) -> Path:
    """The demo's synthetic file, gzipped: ``path`` if it is, else ``path.gz`` made from it.

    The windowed recording (``synth.window_m > 0``, the default) is written gzipped;
    the whole ring (``synth.window_m = 0``) as text, hundreds of MB for the default
    demo: it is compressed as the recording is (level 1, no name or time in the header,
    so the same run gives the same bytes) and the text removed. A text file of that name
    left in the folder by an earlier run is removed too.
    """
    import gzip

    from trafficval.artifacts import atomic_path

    text = path.with_name(path.name.removesuffix(".gz"))
    if path.name.endswith(".gz"):
        if text != path and text.is_file():
            text.unlink()
        return path
    target = path.with_name(path.name + ".gz")
    with atomic_path(target) as tmp:
        with open(path, "rb") as src, open(tmp, "wb") as raw:
            with gzip.GzipFile(filename="", fileobj=raw, mode="wb", compresslevel=1, mtime=0) as gz:
                shutil.copyfileobj(src, gz, 1 << 20)
    path.unlink()
    return target


def _add_level0(directory: Path, config: Config) -> None:
    """Save the level-0 rule beside the trained levels (it drives part of the demo).

    It joins their set: the same ``run_id``, and a ``kind`` that the next training
    or cache copy into the folder replaces. One of an earlier run is rewritten.
    """
    from trafficval.policy import PolicyError, read_policy_metadata, save_policy
    from trafficval.rl.levelk import ADDED_LEVEL0_KIND
    from trafficval.sim.level0 import level0_policy

    run_id = read_policy_metadata(directory / "level-1").get(RUN_ID)
    if (directory / "level-0.json").is_file():
        try:
            if read_policy_metadata(directory / "level-0").get(RUN_ID) == run_id:
                return
        except PolicyError:
            pass
    rule = level0_policy(config.spaces)
    meta = {**rule.metadata, "kind": ADDED_LEVEL0_KIND}
    if run_id is not None:
        meta[RUN_ID] = run_id
    save_policy(replace(rule, metadata=meta), directory / "level-0")


def run(
    config: Config,
    out: str | Path,
    *,
    data: Sequence[str | Path] | None = None,
    demo: bool = False,
    retrain: bool = False,
    seed: int | None = None,
    seeds: int = 1,
    on_stage: Callable[[str], None] | None = None,
    train_progress: Any = None,
) -> RunSummary:
    """Ingest -> train -> validate -> report; see the module docstring. ``seeds > 1``
    trains that many training seeds and reports the spread (:func:`seed_headlines`)."""
    from trafficval.dataset import build_steps, write_steps
    from trafficval.report import write_report
    from trafficval.validate import validate_files, write_results

    if seed is not None:
        config = replace(config, train=replace(config.train, seed=seed))
    training_seeds(config, seeds)  # refuse a bad count before any work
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
        from trafficval.synth import load_level_policies, synthesize

        levels = [0, *range(1, config.train.levels + 1)]
        syn = synthesize(
            out_dir / "synthetic",
            load_level_policies(policies, levels, config),
            config,
            seed=config.train.seed + 1,
        )
        summary.data, summary.truth = [compressed(Path(syn.trajectories))], syn.truth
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
        _add_level0(policies, config)
        done()

    trained = policies
    if config.validate.models == "observable":
        done = stage("observable models")
        policies = make_observable_models(policies, config, out_dir / "models")
        summary.notes.append(
            ("models", f"observable action distributions of levels 0..{config.train.levels} "
             f"({config.synth.model_traffic} traffic; see the report)")
        )  # fmt: skip
        done()
    else:
        summary.notes.append(("models", "policy tables: chosen actions (the paper's literal "
                              "procedure)"))  # fmt: skip

    done = stage("validate")
    validation = validate_files(
        out_dir / "steps.parquet", policies, config.validate, truth_path=summary.truth
    )
    if policies != trained:  # the paper's literal procedure, as a secondary result
        chosen = validate_files(
            out_dir / "steps.parquet", trained, config.validate, truth_path=summary.truth
        )
        validation.metadata["chosen_actions"] = chosen_summary(chosen.results)
        recording = policies / RECORDING_NAME
        if recording.is_file():
            validation.metadata["realism"] = realism_rows(steps, recording)
        if config.synth.sensitivity_envs > 0:
            validation.metadata["model_traffic_sensitivity"] = traffic_sensitivity(
                trained, policies, config, steps, truth=summary.truth
            )
    # the population section's settings travel with the results (trafficval.report.population)
    validation.metadata["config"]["population"] = asdict(config.population)
    validation.metadata["config"]["uncertainty"] = asdict(config.uncertainty)
    done()
    if seeds > 1:
        done = stage(f"{seeds - 1} more training seeds")
        validation.metadata["seeds"] = seed_headlines(
            config, out_dir, validation, seeds, truth=summary.truth, retrain=retrain,
            progress=train_progress,
        )  # fmt: skip
        summary.notes.append(("training seeds", ", ".join(
            str(s) for s in validation.metadata["seeds"]["seeds"])))  # fmt: skip
        done()
    write_results(validation, out_dir / "results.parquet")

    done = stage("report")
    write_report(
        out_dir / "results.parquet",
        out_dir,
        steps_path=out_dir / "steps.parquet",
        config=config.report,
    )
    done()
    return summary
