"""The calibration search: Optuna's ask/tell, one Ray task per trial, resumable.

What a search writes in its folder ``DIR``:

``study.db``
    the Optuna study (SQLite): every trial, its parameters, value and state, and the
    identity of the search (the space's digest, the data files' BLAKE2b-256, the seed,
    the settings). A rerun with the same ``DIR`` continues the study and runs only the
    remaining budget; one with another space, other data, another seed or other
    settings is refused (:class:`CalibrationError`).
``trials/NNNN/``
    each trial's policies (``policies/``) and observable models (``models/``), as
    :func:`trafficval.pipeline.ensure_trained` and
    :func:`~trafficval.pipeline.make_observable_models` make them.
``trials.parquet``
    one row per finished trial (:data:`TRIAL_COLUMNS`, then the parameters), rewritten
    atomically after every trial, so a search stopped at any moment keeps every result.
``best.toml``
    the settings of the best trial (highest calibration score), loadable with
    ``--config``;
``calibration.json``
    the settings, version, seed, space, split and the best trial;
``report/index.html``
    the "Calibration" section: search progress, parameter-score plots and the best
    trial's calibration and held-out scores (:mod:`trafficval.report.calibration`).

Each trial runs in a Ray task (``num_cpus = calibrate.cpus_per_trial``,
``max_retries = 1``): it sets numba's threads to its CPU share, applies its parameters
to the settings, trains levels 1..K, makes the observable models of levels 0..K and
scores the calibration and the held-out drivers (:func:`trafficval.calibration.score.score`).
A trial that raises is told to Optuna as failed with its error; one whose worker is lost
twice (Ray's retry) likewise; a trial left running by a stopped search is recorded as
``interrupted`` and run again on the next resume. Nothing is dropped silently.
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trafficval.artifacts import provenance, write_parquet, write_text_atomic
from trafficval.calibration.score import (
    DRIVER_KEYS,
    Score,
    Split,
    score,
    split_drivers,
)
from trafficval.calibration.space import SearchSpace, overrides, parse_space
from trafficval.config import Config, ConfigError, config_from_dict

STUDY_NAME = "trafficval-calibrate"
STUDY_FILE = "study.db"
TRIALS_FILE = "trials.parquet"
BEST_FILE = "best.toml"
INFO_FILE = "calibration.json"
TRIALS_DIR = "trials"
REPORT_DIR = "report"

COMPLETE, FAILED, INTERRUPTED = "complete", "failed", "interrupted"

COMPONENTS = ("log_likelihood", "realism_penalty", "speed_w1", "gap_w1", "action_tv",
              "collision", "steps", "drivers")  # fmt: skip
"""The score components recorded per split (``calib_<name>``, ``heldout_<name>``)."""

TRIAL_COLUMNS: tuple[str, ...] = (
    "number", "status", "calib_score", "heldout_score",
    *(f"calib_{c}" for c in COMPONENTS), *(f"heldout_{c}" for c in COMPONENTS),
    "error", "wall_s", "cpu_s", "train_s", "models_s", "score_s", "worker", "node", "started",
    "finished",
)  # fmt: skip
"""The columns of ``trials.parquet`` before the parameters (named ``section.key``)."""

IDENTITY_KEYS = ("space_digest", "data", "seed", "settings_digest")
"""What a resumed search must share with the study it continues."""

CHANGEABLE = ("calibrate.budget", "calibrate.cpus_per_trial")
"""Settings a resumed search may change: they do not change any trial's score."""


class CalibrationError(ValueError):
    """A search that cannot start or resume; the message names the file and the problem."""


@dataclass(frozen=True)
class TrialTask:
    """What one trial's Ray task receives (besides the two splits' steps)."""

    number: int
    params: dict[str, Any]
    config: dict[str, Any]  # Config.to_dict() of the search's base settings
    trial_dir: str
    cpus: int
    data_files: tuple[str, ...] = ()  # re-ingested by the trial when the space touches data
    split: Split | None = None


@dataclass(frozen=True)
class SearchResult:
    """What a search did and where it wrote it."""

    out: Path
    trials: pd.DataFrame
    best: dict[str, Any] | None
    ran: int  # trials run by this call
    complete: int
    failed: int
    interrupted: int
    budget: int
    files: dict[str, Path] = field(default_factory=dict)


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def run_trial(task: TrialTask, splits: tuple[pd.DataFrame, pd.DataFrame] | None) -> dict[str, Any]:
    """One trial, in whatever process runs it (a Ray worker): train, model, score.

    Never raises for a problem of the trial itself: a failure is returned as a record
    with ``status = "failed"`` and the error, so that the search records it.
    """
    t_start, cpu_start = time.perf_counter(), time.process_time()
    rec: dict[str, Any] = {
        "number": task.number, "started": _now(), "status": FAILED,
        "worker": f"{socket.gethostname()}/{os.getpid()}", "node": _node_id(),
    }  # fmt: skip
    try:
        import numba

        numba.set_num_threads(max(1, min(task.cpus, numba.config.NUMBA_NUM_THREADS)))  # type: ignore[attr-defined]
        config = overrides(config_from_dict(task.config), task.params)
        from trafficval.pipeline import ensure_trained, make_observable_models

        out = Path(task.trial_dir)
        out.mkdir(parents=True, exist_ok=True)
        if splits is None:  # the space changes the data's quantisation: ingest anew
            assert task.split is not None
            from trafficval.dataset import build_steps

            steps = build_steps(list(task.data_files), config)[0]
            splits = (task.split.steps_of(steps, "calibration"),
                      task.split.steps_of(steps, "heldout"))  # fmt: skip
        t0 = time.perf_counter()
        trained, _ = ensure_trained(config, out, use_cache=False)
        t1 = time.perf_counter()
        models_dir = make_observable_models(trained, config, out / "models")
        t2 = time.perf_counter()
        models, recording, share = _load_models(models_dir, config)
        scores = [score(s, models, recording, share, config.calibrate) for s in splits]
        t3 = time.perf_counter()
        rec.update(status=COMPLETE, train_s=t1 - t0, models_s=t2 - t1, score_s=t3 - t2)
        for prefix, sc in zip(("calib", "heldout"), scores, strict=True):
            rec[f"{prefix}_score"] = sc.score
            rec.update({f"{prefix}_{c}": getattr(sc, c) for c in COMPONENTS})
    except Exception as exc:  # the trial's own failure: recorded, never raised
        rec["error"] = f"{type(exc).__name__}: {exc}".strip()
    rec["wall_s"] = time.perf_counter() - t_start
    rec["cpu_s"] = time.process_time() - cpu_start  # all threads: wall_s / cpu_s shows contention
    rec["finished"] = _now()
    return rec


def _node_id() -> str:
    try:
        import ray

        if ray.is_initialized():
            return str(ray.get_runtime_context().get_node_id())
    except Exception:  # not in Ray: the local process
        pass
    return ""


def _load_models(directory: Path, config: Config) -> tuple[dict[int, Any], pd.DataFrame, float]:
    from trafficval.artifacts import read_parquet
    from trafficval.pipeline import RECORDING_NAME
    from trafficval.policy import load_policy

    levels = [0, *range(1, config.train.levels + 1)]
    models = {k: load_policy(directory / f"level-{k}", spaces=config.spaces) for k in levels}
    recording, meta = read_parquet(directory / RECORDING_NAME)
    return models, recording, float(meta.get("collision_share", float("nan")))


def settings_toml(config: Config, header: Sequence[str] = ()) -> str:
    """The whole of ``config`` as a TOML settings file (what ``--config`` reads)."""
    lines = [f"# {h}" for h in header]
    for section, table in config.to_dict().items():
        lines += ["", f"[{section}]"]
        for key, value in table.items():
            lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return json.dumps(value)


def settings_digest(config: Config) -> str:
    """Digest of the settings that make a trial's score, without :data:`CHANGEABLE` ones."""
    d = config.to_dict()
    for name in CHANGEABLE:
        section, _, key = name.partition(".")
        d[section].pop(key, None)
    import hashlib

    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()


def grid_of(space: SearchSpace, grid_points: int) -> dict[str, list[Any]] | None:
    """The grid a search visits (``grid_points >= 2``, or an all-categorical space), else None."""
    if grid_points >= 2 or space.categorical:
        return space.grid(max(grid_points, 2))
    return None


def _sampler(space: SearchSpace, config: Config, seed: int) -> Any:
    import optuna

    grid = grid_of(space, config.calibrate.grid_points)
    if grid is not None:
        return optuna.samplers.GridSampler(grid, seed=seed)
    return optuna.samplers.TPESampler(seed=seed, n_startup_trials=config.calibrate.startup_trials)


def resume_seed(seed: int, n_trials: int) -> int:
    """The sampler's seed for a study that holds ``n_trials`` trials (``seed`` when new)."""
    if n_trials == 0:
        return seed
    return int(np.random.SeedSequence([seed, n_trials]).generate_state(1)[0])


def open_study(out: Path, identity: Mapping[str, Any], sampler: Any) -> Any:
    """Create the study in ``out/study.db`` or load it, refusing one of another search."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    db = out / STUDY_FILE
    existed = db.is_file()
    storage = optuna.storages.RDBStorage(f"sqlite:///{db.resolve()}")
    try:
        study = optuna.load_study(study_name=STUDY_NAME, storage=storage, sampler=sampler)
    except KeyError:
        if existed and optuna.get_all_study_names(storage):
            raise CalibrationError(f"{db}: holds no study named {STUDY_NAME!r}") from None
        study = optuna.create_study(study_name=STUDY_NAME, storage=storage, sampler=sampler,
                                    direction="maximize")  # fmt: skip
        for k, v in identity.items():
            study.set_user_attr(k, v)
        return study
    stored = study.user_attrs
    what = {"space_digest": "search space (calibrate.params or calibrate.grid_points)",
            "data": "set of data files", "seed": "seed",
            "settings_digest": "settings (other than calibrate.budget and cpus_per_trial)",
            }  # fmt: skip
    for k in IDENTITY_KEYS:
        if stored.get(k) != identity[k]:
            extra = ""
            if k == "data":
                extra = (f": the study's are {_names(stored.get(k))}, these are "
                         f"{_names(identity[k])}")  # fmt: skip
            elif k == "seed":
                extra = f": the study's is {stored.get(k)}, this is {identity[k]}"
            raise CalibrationError(
                f"{db}: the study there was made with another {what[k]} than this calibration"
                f"{extra}; use another --out folder, or the study's settings"
            )
    return study


def _names(data: Any) -> str:
    if not isinstance(data, list):
        return repr(data)
    return ", ".join(f"{d.get('name')} ({str(d.get('blake2b'))[:12]})" for d in data)


def trials_table(study: Any, space: SearchSpace) -> pd.DataFrame:
    """One row per finished trial of ``study`` (waiting and running ones are not rows)."""
    rows = []
    for t in study.get_trials(deepcopy=False):
        if not t.state.is_finished():
            continue
        rec = {c: t.user_attrs.get(c) for c in TRIAL_COLUMNS}
        rec["number"] = t.number
        rec["status"] = t.user_attrs.get("status", FAILED)
        rec.update({name: t.params.get(name) for name in space.names})
        rows.append(rec)
    df = pd.DataFrame(rows, columns=[*TRIAL_COLUMNS, *space.names])
    floats = [c for c in TRIAL_COLUMNS if c.endswith(("_s", "score")) or c.startswith(
        ("calib_", "heldout_"))]  # fmt: skip
    df[floats] = df[floats].astype(np.float64)
    for c in ("status", "error", "worker", "node", "started", "finished"):
        df[c] = df[c].astype("string")
    df["number"] = df["number"].astype(np.int64)
    return df.sort_values("number", kind="stable").reset_index(drop=True)


def _counted(table: pd.DataFrame) -> int:
    """Trials that count against the budget: finished, not interrupted."""
    return int((table["status"] != INTERRUPTED).sum())


def _mark_interrupted(study: Any, numbers: Sequence[int] | None, error: str) -> int:
    """Record running trials (all, or ``numbers``) as interrupted and queue them again."""
    import optuna

    n = 0
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        if numbers is not None and t.number not in numbers:
            continue
        study._storage.set_trial_user_attr(t._trial_id, "status", INTERRUPTED)
        study._storage.set_trial_user_attr(t._trial_id, "error", error)
        _tell_study(study, t.number, state=optuna.trial.TrialState.FAIL)
        study.enqueue_trial(dict(t.params), skip_if_exists=False)
        n += 1
    return n


def _init_ray(workers: int | None, address: str | None) -> tuple[Any, bool]:
    import ray

    if ray.is_initialized():
        return ray, False
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                              "configure_logging": False}  # fmt: skip
    if address is not None:
        ray.init(address=address, **kwargs)
    else:
        ray.init(address="local", num_cpus=workers, **kwargs)  # never a cluster found by chance
    return ray, True


def _slots(ray: Any, workers: int | None, cpus: int) -> int:
    if workers is not None:
        return max(1, workers // cpus) if workers >= cpus else 1
    total = float(ray.cluster_resources().get("CPU", 1.0))
    return max(1, int(total // cpus))


def search(
    data_files: Sequence[str | Path],
    out_dir: str | Path,
    config: Config,
    *,
    budget: int | None = None,
    workers: int | None = None,
    address: str | None = None,
    seed: int = 0,
    on_trial: Callable[[dict[str, Any], int, int], None] | None = None,
) -> SearchResult:
    """Run (or resume) a calibration; see the module docstring.

    Parameters
    ----------
    data_files : sequence of path
        NGSIM files (ingested once here; again in each trial only when the space varies
        ``spaces`` or ``ingest`` settings, so they must then be readable on the workers).
    out_dir : path
        The search's folder (:data:`STUDY_FILE`, :data:`TRIALS_FILE`, ...).
    config : Config
        The base settings; ``calibrate`` says what is searched and how it is scored.
    budget : int, optional
        Trials in all (default ``calibrate.budget``), counted over every run of the
        study: a resumed search runs the difference. A grid has at most its points.
    workers : int, optional
        CPUs of the local Ray started here (default: all cores); trials run in parallel
        on ``workers // cpus_per_trial`` of them. Ignored with ``address``.
    address : str, optional
        Join the Ray cluster at this address instead (``ray start --head``'s address,
        or ``"auto"``).
    seed : int
        Seed of the driver split and of the sampler.
    on_trial : callable, optional
        Called with each finished trial's record, the trials counted so far and the
        budget (a progress bar).

    Raises
    ------
    CalibrationError, ConfigError, IngestError
        Before any trial runs: bad data, bad space, or a study of another search in
        ``out_dir``.
    """
    from trafficval.dataset import build_steps

    if workers is not None and workers < 1:
        raise CalibrationError(f"workers must be >= 1, got {workers}")
    if not 0 <= seed < 2**63:
        raise CalibrationError(f"seed must be a non-negative integer, got {seed}")
    cal = config.calibrate
    if budget is not None:
        config = replace(config, calibrate=replace(cal, budget=budget))
        cal = config.calibrate
    space = parse_space(cal.params)
    space.check(config)
    paths = [Path(p) for p in data_files]
    if not paths:
        raise CalibrationError("no data files given (--data FILES)")
    for p in paths:
        if not p.is_file():
            raise CalibrationError(f"{p}: data file not found")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise CalibrationError(f"{out}: --out exists and is not a folder")
    steps, meta, _ = build_steps(paths, config)
    split = split_drivers(steps, cal.holdout_fraction, np.random.default_rng(seed))
    identity = {"space_digest": space.digest(cal.grid_points), "data": meta["inputs"],
                "seed": seed, "settings_digest": settings_digest(config)}  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    study = open_study(out, identity, _sampler(space, config, seed))
    # a resumed study's sampler gets a stream of its own: TPE's random start-up trials
    # drawn again from ``seed`` would repeat the first run's points
    study.sampler = _sampler(space, config, resume_seed(seed, len(study.trials)))
    _mark_interrupted(study, None, "interrupted: the search stopped before the trial finished")
    grid = grid_of(space, cal.grid_points)
    points = None if grid is None else int(np.prod([len(v) for v in grid.values()]))
    target = cal.budget if points is None else min(cal.budget, points)
    table = trials_table(study, space)
    _write_trials(out, table, config, seed, space)
    remaining = max(0, target - _counted(table))
    ran = 0
    if remaining > 0:
        splits = (split.steps_of(steps, "calibration"), split.steps_of(steps, "heldout"))
        ran = _run_trials(study, space, config, out, remaining, splits, split, paths,
                          workers=workers, address=address, seed=seed,
                          on_trial=on_trial, target=target)  # fmt: skip
    table = trials_table(study, space)
    return _finish(out, study, table, config, seed, space, split, identity, ran, target)


def _run_trials(
    study: Any,
    space: SearchSpace,
    config: Config,
    out: Path,
    remaining: int,
    splits: tuple[pd.DataFrame, pd.DataFrame],
    split: Split,
    paths: Sequence[Path],
    *,
    workers: int | None,
    address: str | None,
    seed: int,
    on_trial: Callable[[dict[str, Any], int, int], None] | None,
    target: int,
) -> int:
    """Submit trials as Ray tasks, at most one per free slot, and tell each result."""
    ray, started = _init_ray(workers, address)
    cpus = config.calibrate.cpus_per_trial
    try:
        remote = ray.remote(num_cpus=cpus, max_retries=1)(run_trial)
        slots = _slots(ray, None if address is not None else workers, cpus)
        splits_ref = None if space.touches_data else ray.put(splits)
        base = config.to_dict()
        pending: dict[Any, tuple[Any, float, str]] = {}
        submitted = done = 0
        try:
            while done < remaining:
                while len(pending) < slots and submitted < remaining:
                    trial = study.ask()
                    params = space.suggest(trial)
                    task = TrialTask(
                        number=trial.number, params=params, config=base, cpus=cpus,
                        trial_dir=str((out / TRIALS_DIR / f"{trial.number:04d}").resolve()),
                        data_files=tuple(str(p.resolve()) for p in paths),
                        split=split if space.touches_data else None,
                    )  # fmt: skip
                    pending[remote.remote(task, splits_ref)] = (trial, time.perf_counter(), _now())
                    submitted += 1
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    trial, t_sub, started_at = pending.pop(ref)
                    rec = _result_of(ray, ref, trial.number, t_sub, started_at)
                    _tell(study, trial, rec)
                    done += 1
                    table = trials_table(study, space)
                    _write_trials(out, table, config, seed, space)
                    if on_trial is not None:
                        on_trial(rec, _counted(table), target)
        finally:
            if pending:  # Ctrl-C or an error of the search itself: record what was running
                numbers = [t.number for t, _, _ in pending.values()]
                for ref in pending:
                    ray.cancel(ref, force=True)
                _mark_interrupted(study, numbers, "interrupted: the search stopped before the "
                                  "trial finished")  # fmt: skip
                _write_trials(out, trials_table(study, space), config, seed, space)
        return done
    finally:
        if started:
            ray.shutdown()


def _result_of(ray: Any, ref: Any, number: int, t_sub: float, started_at: str) -> dict[str, Any]:
    """The trial's record, or a failure record if its task was lost (after Ray's retry)."""
    try:
        rec: dict[str, Any] = ray.get(ref)
        return rec
    except ray.exceptions.RayError as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        return {"number": number, "status": FAILED, "error": f"{type(exc).__name__}: {first}",
                "wall_s": time.perf_counter() - t_sub, "started": started_at,
                "finished": _now(), "worker": "", "node": ""}  # fmt: skip


def _tell_study(study: Any, trial: Any, value: float | None = None, **kwargs: Any) -> None:
    """``study.tell``, tolerating the grid sampler's ``study.stop()`` at the grid's end.

    ``GridSampler.after_trial`` calls ``study.stop()`` when no grid point is left, which
    raises outside ``study.optimize`` (ask/tell); the trial is stored before that (Optuna
    stores it in a ``finally``), and this search stops by its own count anyway.
    """
    try:
        study.tell(trial, value, **kwargs)
    except RuntimeError as exc:
        if "Study.stop" not in str(exc):
            raise


def _tell(study: Any, trial: Any, rec: dict[str, Any]) -> None:
    import optuna

    value = rec.get("calib_score")
    if rec.get("status") == COMPLETE and not (isinstance(value, float) and math.isfinite(value)):
        rec.update(status=FAILED, error=f"the calibration score is not finite ({value})")
    for k, v in rec.items():
        if k in TRIAL_COLUMNS and k != "number":
            trial.set_user_attr(k, _plain(v))
    if rec["status"] == COMPLETE:
        _tell_study(study, trial, float(value))  # type: ignore[arg-type]
    else:
        _tell_study(study, trial, state=optuna.trial.TrialState.FAIL)


def _plain(v: Any) -> Any:
    """A JSON-able value for Optuna's user attributes (numpy scalars as Python's)."""
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else v
    return v


def _write_trials(
    out: Path, table: pd.DataFrame, config: Config, seed: int, space: SearchSpace
) -> None:
    meta = provenance(kind="calibration trials", seed=seed, config=config.to_dict(),
                      space=[p.as_dict() for p in space.params])  # fmt: skip
    write_parquet(table, out / TRIALS_FILE, meta)


def best_trial(table: pd.DataFrame) -> pd.Series | None:
    """The complete trial of the highest calibration score (the first of equals)."""
    ok = table[table["status"] == COMPLETE]
    if ok.empty:
        return None
    return ok.iloc[int(np.argmax(ok["calib_score"].to_numpy(np.float64)))]


def _finish(
    out: Path,
    study: Any,
    table: pd.DataFrame,
    config: Config,
    seed: int,
    space: SearchSpace,
    split: Split,
    identity: Mapping[str, Any],
    ran: int,
    target: int,
) -> SearchResult:
    """Write best.toml, calibration.json and the report from the finished trials."""
    from trafficval import __version__
    from trafficval.report.calibration import write_calibration_report

    _write_trials(out, table, config, seed, space)
    files = {"study": out / STUDY_FILE, "trials": out / TRIALS_FILE, "info": out / INFO_FILE}
    row = best_trial(table)
    best: dict[str, Any] | None = None
    if row is not None:
        params = {n: space.params[i].convert(row[n]) for i, n in enumerate(space.names)}
        best_config = overrides(config, params)
        best = {"number": int(row["number"]), "params": params,
                "calib_score": float(row["calib_score"]),
                "heldout_score": float(row["heldout_score"]),
                "calibration": {c: _plain(row[f"calib_{c}"]) for c in COMPONENTS},
                "heldout": {c: _plain(row[f"heldout_{c}"]) for c in COMPONENTS},
                "trial_dir": str(Path(TRIALS_DIR) / f"{int(row['number']):04d}")}  # fmt: skip
        header = [f"trafficval calibrate: the best of {len(table)} trials (trial "
                  f"{best['number']}, calibration score {best['calib_score']:.4f}, held-out "
                  f"{best['heldout_score']:.4f})",
                  "load with --config " + str(out / BEST_FILE)]  # fmt: skip
        write_text_atomic(out / BEST_FILE, settings_toml(best_config, header))
        files["best"] = out / BEST_FILE
    counts = table["status"].value_counts()
    n = {s: int(counts.get(s, 0)) for s in (COMPLETE, FAILED, INTERRUPTED)}
    info = provenance(
        kind="trafficval calibration", trafficval_version=__version__, seed=seed,
        config=config.to_dict(), space=[p.as_dict() for p in space.params],
        sampler="grid" if grid_of(space, config.calibrate.grid_points) else "tpe",
        grid=grid_of(space, config.calibrate.grid_points), budget=target,
        identity=dict(identity),
        split={"calibration drivers": len(split.calibration),
               "heldout drivers": len(split.heldout),
               "holdout_fraction": config.calibrate.holdout_fraction},
        trials=n, best=best,
    )  # fmt: skip
    write_text_atomic(out / INFO_FILE, json.dumps(info, indent=2, sort_keys=True, default=str))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # matplotlib's layout warnings on tiny grids
        files["report"] = write_calibration_report(out / REPORT_DIR, table, info, space.names,
                                                   dpi=config.report.dpi)  # fmt: skip
    return SearchResult(out=out, trials=table, best=best, ran=ran, complete=n[COMPLETE],
                        failed=n[FAILED], interrupted=n[INTERRUPTED], budget=target,
                        files=files)  # fmt: skip


__all__ = [
    "BEST_FILE",
    "DRIVER_KEYS",
    "INFO_FILE",
    "TRIALS_FILE",
    "CalibrationError",
    "ConfigError",
    "Score",
    "SearchResult",
    "TrialTask",
    "best_trial",
    "run_trial",
    "search",
    "settings_toml",
    "trials_table",
]
