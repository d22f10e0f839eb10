"""The Python API: ``import trafficval as tv``, the functions every command calls.

::

    import trafficval as tv

    steps = tv.build_steps(["trajectories-0750am-0805am.txt"])   # NGSIM files -> decision steps
    tv.train_levels("policies")                                   # level-1..3 in the simulator
    res = tv.validate(steps, "policies")                          # KS tests per driver and state
    tv.write_report(res, "reports/mine", steps=steps)             # index.html, summary.md, ...
    summary = tv.run(["trajectories-0750am-0805am.txt"])          # all of it, as `trafficval run`

Each function takes paths where the commands take paths, and the objects the others
return where it is handy (a :class:`~trafficval.dataset.StepTable`, a
:class:`~trafficval.validate.Validation`, :class:`~trafficval.policy.Policy` objects).
``config`` is optional everywhere: a :class:`~trafficval.config.Config`, the path of a
TOML settings file, or ``None`` for :func:`load_config`'s (the defaults, or
``./trafficval.toml`` when the working folder has one: as every command reads it).

``trafficval <command>`` (:mod:`trafficval.cli`) parses its arguments and calls the
function here with the same name; these only turn their arguments into the layer
functions' (:func:`trafficval.dataset.build_steps`,
:func:`trafficval.rl.levelk.train_levels`, :func:`trafficval.validate.validate_files` /
:func:`trafficval.validate.validate`, :func:`trafficval.report.write_report`,
:func:`trafficval.pipeline.run`), so the two faces cannot drift apart.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trafficval.config import Config, ReportConfig, ValidateConfig, settings_file
from trafficval.config import load_config as _load_config

if TYPE_CHECKING:
    import pandas as pd

    from trafficval.dataset import StepTable
    from trafficval.pipeline import RunSummary
    from trafficval.policy import Policy
    from trafficval.report import ReportFiles
    from trafficval.rl.levelk import TrainingProgress
    from trafficval.validate import Validation

PathLike = str | Path
ConfigLike = Config | str | Path | None
"""A :class:`Config`, the path of a TOML settings file, or ``None`` (:func:`load_config`)."""

__all__ = ["build_steps", "load_config", "run", "train_levels", "validate", "write_report"]


def load_config(
    path: PathLike | None = None,
    overrides: Sequence[str] = (),
    *,
    values: Mapping[str, Mapping[str, Any]] | None = None,
) -> Config:
    """The settings: defaults < the TOML file ``path`` < ``values`` < ``overrides``.

    Without ``path``, ``./trafficval.toml`` if the working folder has one (as every
    command does without ``--config``). ``overrides`` are ``--set`` strings
    (``["train.episodes=20", "validate.alpha=0.01"]``), ``values`` a mapping of
    sections (``{"train": {"episodes": 20}}``). Where each value came from:
    :func:`trafficval.config.load_config` (``trafficval config --show``).
    """
    return _load_config(settings_file(path), overrides, values=values)[0]


def _config(config: ConfigLike) -> Config:
    if config is None or isinstance(config, (str, Path)):
        return load_config(config)
    if not isinstance(config, Config):
        raise TypeError(
            f"config must be a trafficval Config, a settings file path or None, not "
            f"{type(config).__name__}"
        )
    return config


def _paths(data: PathLike | Sequence[PathLike]) -> list[Path]:
    if isinstance(data, (str, Path)):
        return [Path(data)]
    return [Path(p) for p in data]


def build_steps(
    data: PathLike | Sequence[PathLike],
    config: ConfigLike = None,
    *,
    out: PathLike | None = None,
    cache_dir: PathLike | None = None,
    use_cache: bool | None = None,
    on_file: Callable[[str], None] | None = None,
) -> StepTable:
    """NGSIM files (one path or several) to the decision-step table (``trafficval ingest``).

    Returns a :class:`~trafficval.dataset.StepTable`: ``.table`` (one row per driver per
    decision step: state, action, kinematics), ``.meta`` (settings, inputs and their
    digests, counts, version) and ``.summary`` (what ``trafficval ingest`` prints); it
    unpacks as ``table, meta, summary``. With ``out`` the table is also written there
    as Parquet. Parsed files are cached (``ingest.cache``; ``use_cache=False`` skips it).
    """
    from trafficval.dataset import build_steps as _build_steps

    return _build_steps(
        _paths(data), _config(config),
        cache_dir=Path(cache_dir) if cache_dir is not None else None,
        use_cache=use_cache, on_file=on_file, out=out,
    )  # fmt: skip


def train_levels(
    out: PathLike = "policies",
    config: ConfigLike = None,
    *,
    progress: TrainingProgress | None = None,
) -> list[Path]:
    """Train level-1..``train.levels`` in the simulator into ``out`` (``trafficval train``).

    Level k is the best response (Jaakkola-Singh-Jordan learner) to level-(k-1) traffic,
    level 0 the fixed rule. Writes ``out/level-k.npz`` + ``.json`` and the training
    diagnostics, replacing the folder's previous set as a whole; returns the policy stems.
    The defaults take ~2 minutes on two cores; ``config`` with smaller ``train.episodes``,
    ``train.n_envs`` for a quick look.
    """
    from trafficval.rl.levelk import train_levels as _train_levels

    return _train_levels(_config(config), out, progress=progress)


def _models(
    policies: PathLike | Policy | Sequence[PathLike | Policy], spaces: Any
) -> tuple[list[Policy], list[dict[str, str]]]:
    """The models of ``policies`` (plus the uniform baseline) and the files they came from."""
    from trafficval.artifacts import file_sha256
    from trafficval.policy import Policy, PolicyError, find_policies, load_policy, uniform_policy
    from trafficval.validate import load_models

    files: list[Path] = []
    if isinstance(policies, (str, Path)) and Path(policies).is_dir():
        models = load_models(policies, spaces)  # one run per folder, checked there
        files = find_policies(policies)
    else:
        models = []
        for item in _listed(policies):
            if isinstance(item, Policy):
                if item.spaces != spaces:
                    raise PolicyError(
                        f"policy {item.label}: made for other state-space settings than the "
                        "decision steps (spaces)"
                    )
                models.append(item)
            else:
                stem = _stem(item)
                models.append(load_policy(stem, spaces=spaces))
                files.append(stem)
        if not models:
            raise PolicyError("no policies given")
        models.sort(key=lambda m: m.level)
        if not any(m.level < 0 for m in models):
            models.append(uniform_policy(spaces))
    records = [
        {"path": str(f.with_suffix(ext)), "sha256": file_sha256(f.with_suffix(ext))}
        for f in files
        for ext in (".npz", ".json")
    ]
    return models, records


def validate(
    steps: StepTable | pd.DataFrame | PathLike,
    policies: PathLike | Policy | Sequence[PathLike | Policy],
    config: ConfigLike | ValidateConfig = None,
    *,
    truth: PathLike | pd.DataFrame | None = None,
    progress: Callable[[Iterable[Policy]], Iterable[Policy]] | None = None,
) -> Validation:
    """Each driver's actions in each visited state tested against each model (``validate``).

    ``steps``: what :func:`build_steps` returns, its ``.table``, or a ``steps.parquet``.
    ``policies``: a folder of ``level-*`` policies (``trafficval train``'s, or a run's
    ``models/`` of observable models), policy files, or :class:`~trafficval.policy.Policy`
    objects; the uniform baseline is added. ``truth``: the generating level per driver
    (a ``truth.csv`` or a DataFrame with ``vehicle_id``, ``level``) for synthetic data.
    Returns a :class:`~trafficval.validate.Validation`: ``.results`` (one row per driver,
    state, model and n_limit), ``.summary``, ``.headline``, ``.comparisons``, ``.metadata``.
    The tests are the settings' ``[validate]`` (exact discrete KS, alpha 0.05, n_limit 1 3 5).
    """
    import pandas as pd

    from trafficval.artifacts import file_sha256
    from trafficval.dataset import StepTable, read_steps
    from trafficval.spaces import StateSpace
    from trafficval.validate import ValidationError, read_truth, steps_spaces, validate_files
    from trafficval.validate import validate as _validate

    base = None if isinstance(config, ValidateConfig) else _config(config)
    vcfg = config if isinstance(config, ValidateConfig) else base.validate  # type: ignore[union-attr]
    listed = _listed(policies)
    files_only = all(isinstance(p, (str, Path)) for p in listed)
    if isinstance(steps, (str, Path)) and files_only and not isinstance(truth, pd.DataFrame):
        # what ``trafficval validate`` runs: files in, their digests in the provenance
        folder = isinstance(policies, (str, Path)) and Path(policies).is_dir()
        return validate_files(
            steps, policies if folder else [_stem(p) for p in listed],  # type: ignore[arg-type]
            vcfg, truth_path=truth, progress=progress,
        )  # fmt: skip
    inputs: dict[str, Any] = {}
    if isinstance(steps, StepTable):
        table, meta = steps.table, steps.meta
        inputs["steps"] = {"metadata": meta}
    elif isinstance(steps, pd.DataFrame):
        table, meta = steps, {}
    else:
        try:
            table, meta = read_steps(steps)
        except ValueError as exc:
            raise ValidationError(str(exc)) from None
        inputs["steps"] = {"path": str(steps), "sha256": file_sha256(steps), "metadata": meta}
    if "spaces" in meta.get("config", {}):
        spaces = steps_spaces(meta, "the decision steps")
    else:  # a bare table: the settings' state space
        spaces = (base or load_config()).spaces
    if len(table) and int(table["state"].max()) >= StateSpace(spaces).size:
        raise ValidationError("the decision steps' state ids exceed their state space")
    models, records = _models(policies, spaces)
    if records:
        inputs["policies"] = records
    truth_table = truth if isinstance(truth, pd.DataFrame) else None
    if truth_table is not None and "true_level" not in truth_table.columns:
        truth_table = truth_table.rename(columns={"level": "true_level"})  # as read_truth does
    if isinstance(truth, (str, Path)):
        truth_table = read_truth(truth)
        inputs["truth"] = {"path": str(truth), "sha256": file_sha256(truth)}
    val = _validate(
        table, models, vcfg, truth=truth_table, metadata={"inputs": inputs}, progress=progress
    )
    val.metadata["config"]["spaces"] = dataclasses.asdict(spaces)
    return val


def _listed(policies: PathLike | Policy | Sequence[PathLike | Policy]) -> list[Any]:
    from trafficval.policy import Policy

    if isinstance(policies, (str, Path, Policy)):
        return [policies]
    return list(policies)


def _stem(path: PathLike) -> Path:
    p = Path(path)
    return p.with_suffix("") if p.suffix in (".json", ".npz") else p


def write_report(
    results: Validation | PathLike,
    out: PathLike,
    steps: StepTable | PathLike | None = None,
    config: ConfigLike | ReportConfig = None,
) -> ReportFiles:
    """The report of a validation into the folder ``out`` (``trafficval report``).

    ``results``: what :func:`validate` returns or a ``results.parquet``; ``steps``
    (optional, for the data's figures): what :func:`build_steps` returns or a
    ``steps.parquet``. Writes ``index.html`` (self-contained), ``summary.md``, every
    figure as PNG, every table as CSV and ``README.txt`` (what each file is); returns
    their paths.
    """
    from trafficval.report import write_report as _write_report

    rcfg = config if isinstance(config, ReportConfig) else _config(config).report
    if steps is None or isinstance(steps, (str, Path)):
        return _write_report(results, out, steps_path=steps, config=rcfg)
    return _write_report(results, out, steps=steps, config=rcfg)


def run_out(out: PathLike | None, *, demo: bool) -> Path:
    """The folder of a run: ``out``, else ``reports/demo`` or ``reports/us101``."""
    return Path(out) if out is not None else Path("reports/demo" if demo else "reports/us101")


def run(
    data: PathLike | Sequence[PathLike] | None = None,
    out: PathLike | None = None,
    config: ConfigLike = None,
    *,
    demo: bool = False,
    retrain: bool = False,
    seed: int | None = None,
    seeds: int = 1,
    on_stage: Callable[[str], None] | None = None,
    train_progress: TrainingProgress | None = None,
) -> RunSummary:
    """Ingest -> train -> observable models -> validate -> report (``trafficval run``).

    ``data``: NGSIM files (default: those in ``$TRAFFICVAL_DATA`` or ``data/ngsim/``);
    ``demo=True`` runs the same path on synthetic traffic of known level-k drivers
    instead. ``out``: the folder (default ``reports/us101``, or ``reports/demo``). Policies
    trained before with the same settings, seed, version and code are reused
    (``retrain=True`` trains anew). ``seeds=N`` trains N training seeds and the report
    shows the spread of the headline across them. Returns a :class:`~trafficval.pipeline.RunSummary`
    (``.report`` is the ``index.html``); see :mod:`trafficval.pipeline` for every file.
    """
    from trafficval.pipeline import run as _run

    if demo and data is not None:
        raise ValueError("demo and data exclude each other")
    return _run(
        _config(config), run_out(out, demo=demo),
        data=None if data is None else _paths(data), demo=demo, retrain=retrain, seed=seed,
        seeds=seeds, on_stage=on_stage, train_progress=train_progress,
    )  # fmt: skip
