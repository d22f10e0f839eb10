"""The Python API of ``trafficval calibrate``: :func:`calibrate`.

::

    from trafficval.calibrate import calibrate
    result = calibrate(["data/ngsim/us101.txt"], "calib", budget=20)
    result.best["params"], result.files["best"]   # the best settings and best.toml

The search itself is :func:`trafficval.calibration.search.search` (what it writes in
``out_dir`` is described there); this adds the defaults and a progress bar.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from trafficval.calibration.search import CalibrationError, SearchResult
from trafficval.config import Config, load_config


def calibrate(
    data_files: Sequence[str | Path],
    out_dir: str | Path,
    *,
    config: Config | None = None,
    budget: int | None = None,
    workers: int | None = None,
    address: str | None = None,
    seed: int = 0,
    quiet: bool = False,
) -> SearchResult:
    """Search the ``calibrate.params`` settings against the data; resume a search in ``out_dir``.

    Parameters
    ----------
    data_files : sequence of path
        NGSIM files (the drivers are split into a calibration and a held-out part).
    out_dir : path
        The search's folder: ``study.db``, ``trials.parquet``, ``best.toml``,
        ``calibration.json``, ``report/index.html``, ``trials/NNNN/``. A second call with
        the same folder (and the same data, seed and settings) runs only the trials that
        the budget still has.
    config : Config, optional
        Settings (default: the defaults); ``config.calibrate`` says what is searched.
    budget : int, optional
        Trials in all, over every run of the study (default ``calibrate.budget``).
    workers : int, optional
        CPUs of the local Ray (default all cores); ignored with ``address``.
    address : str, optional
        An existing Ray cluster's address (``ray start --head`` prints it; ``"auto"``).
    seed : int
        Seed of the driver split and of the sampler.
    quiet : bool
        No progress bar (it is also off when stderr is not a terminal).

    Returns
    -------
    SearchResult
        The trials table, the best trial, the counts and the files written.

    Raises
    ------
    CalibrationError, ConfigError, IngestError
        Before any trial runs (missing data, a bad space, a study of another search).
    """
    from tqdm import tqdm

    from trafficval.calibration.search import search

    if config is None:
        config, _ = load_config()
    total = config.calibrate.budget if budget is None else budget
    disable = quiet or not sys.stderr.isatty()
    with tqdm(total=total, desc="calibrate", unit="trial", disable=disable, leave=False) as bar:

        def on_trial(rec: dict[str, Any], counted: int, target: int) -> None:
            bar.total = target
            bar.n = min(counted, target)
            score = rec.get("calib_score")
            bar.set_postfix_str(
                f"trial {rec.get('number')} {rec.get('status')}"
                + (f" score {score:.4f}" if isinstance(score, float) else ""),
                refresh=False,
            )
            bar.refresh()

        return search(
            data_files, out_dir, config, budget=budget, workers=workers, address=address,
            seed=seed, on_trial=on_trial,
        )  # fmt: skip


__all__ = ["CalibrationError", "SearchResult", "calibrate"]
