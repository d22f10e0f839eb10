"""Held-out predictive log-likelihood: does a level predict drivers better than the data?

The KS tests ask whether a model can be *rejected* in a state; a weak baseline (1/7
per action) passes that test wherever a driver was seen a few times. The predictive
question is sharper: how probable does a model make the actions of drivers it has
never seen? Per decision step, in nats, on held-out drivers:

* each level's observable model and the uniform baseline (they are fixed before the
  data are seen: they are only evaluated);
* the **empirical** state-conditional model, fitted on the *other* drivers: the
  drivers are split into K folds, and each fold is predicted by the action counts per
  state of the other folds, smoothed toward their marginal action distribution with
  additive (Dirichlet) pseudo-steps, ``p(a | s) = (n_sa + alpha m_a) / (n_s + alpha)``,
  so a state the other drivers never visited gets the marginal ``m``. The strength
  ``alpha`` is chosen from a grid by inner cross-validation over the training
  drivers' folds (Hastie, Tibshirani and Friedman 2009, sec. 7.10; Chen and Goodman
  1999 for additive smoothing), never on the fold it predicts.

A level that predicts worse than the empirical model leaves structure of the data
unexplained that a table of frequencies captures. Every pmf is floored as the
validation floors it (:func:`trafficval.validate.floor_pmf`) and rows sum to one, so
all models are proper distributions over the 7 actions. Intervals: the block
bootstrap over drivers (:func:`trafficval.uncertainty.bootstrap_ratio`), differences
paired (the same resampled drivers for every model).

References
----------
Chen, S. F., Goodman, J. (1999). An empirical study of smoothing techniques for
language modeling. Computer Speech and Language 13(4), 359-394.
Hastie, T., Tibshirani, R., Friedman, J. (2009). The Elements of Statistical
Learning, 2nd ed., Springer, sec. 7.10 (cross-validation).
Gneiting, T., Raftery, A. E. (2007). Strictly proper scoring rules, prediction, and
estimation. JASA 102(477), 359-378 (the logarithmic score).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd

from trafficval.population import EMPIRICAL, UNIFORM
from trafficval.spaces import N_ACTIONS
from trafficval.uncertainty import bootstrap_ratio
from trafficval.validate import DRIVER_KEYS, floor_pmf

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

PREDICTIVE_COLUMNS: tuple[str, ...] = (
    "set",
    "model",
    "ll_per_step",
    "ci_low",
    "ci_high",
    "vs_uniform",
    "vs_uniform_low",
    "vs_uniform_high",
    "vs_empirical",
    "vs_empirical_low",
    "vs_empirical_high",
    "n_steps",
    "n_drivers",
)
"""Columns of :attr:`HeldOut.table`: mean log-likelihood per step (nats) and the paired
differences from uniform and from the empirical model (positive: the model is better)."""
PREDICTIVE_NAME = "predictive.csv"
DEFAULT_GRID: tuple[float, ...] = (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)


@dataclass(frozen=True)
class HeldOut:
    """What :func:`held_out_loglik` returns.

    Attributes
    ----------
    table : DataFrame
        Columns :data:`PREDICTIVE_COLUMNS`, one row per set and model (the given
        models, ``uniform`` and ``empirical``).
    step_loglik : ndarray, shape (n_steps, n_models)
        Each step's held-out log-probability under each model (columns in
        ``models`` order).
    models : tuple of str
        The column names of ``step_loglik``.
    fold : ndarray of int
        The fold of each step's driver.
    smoothing : ndarray
        The pseudo-steps the inner cross-validation chose, per fold.
    """

    table: pd.DataFrame
    step_loglik: FloatArray
    models: tuple[str, ...]
    fold: IntArray
    smoothing: FloatArray


def _empirical_fit(
    s_idx: IntArray, action: IntArray, train: npt.NDArray[np.bool_], n_states: int
) -> tuple[FloatArray, FloatArray]:
    """Counts per (compact) state and action of the training steps, and their marginal
    (one pseudo-count per action, so no action has probability 0)."""
    counts = (
        np.bincount(s_idx[train] * N_ACTIONS + action[train], minlength=n_states * N_ACTIONS)
        .reshape(n_states, N_ACTIONS)
        .astype(np.float64)
    )
    marginal = counts.sum(axis=0) + 1.0
    return counts, marginal / marginal.sum()


def _empirical_logp(
    counts: FloatArray,
    marginal: FloatArray,
    s_idx: IntArray,
    action: IntArray,
    alphas: FloatArray,
    floor: float,
) -> FloatArray:
    """``log p(a | s)`` of each step under the smoothed empirical model, per alpha:
    ``(n_steps, n_alphas)``. Floored like every model, rows renormalised."""
    n_sa = counts[s_idx][:, :, None]  # (n, A, 1)
    n_s = counts.sum(axis=1)[s_idx][:, None, None]
    pmf = (n_sa + alphas[None, None, :] * marginal[None, :, None]) / (n_s + alphas)
    pmf = floor_pmf(np.moveaxis(pmf, 1, 2), floor)  # (n, n_alphas, A)
    return np.log(np.take_along_axis(pmf, action[:, None, None], axis=2)[:, :, 0])


def _folds(n_units: int, k: int, rng: np.random.Generator) -> IntArray:
    """A random split of ``n_units`` into ``k`` folds as equal as possible."""
    fold = np.empty(n_units, dtype=np.int64)
    fold[rng.permutation(n_units)] = np.arange(n_units) % k
    return fold


def held_out_loglik(
    steps: pd.DataFrame,
    models: Mapping[str, npt.ArrayLike],
    *,
    floor: float = 0.01,
    folds: int = 5,
    inner_folds: int = 3,
    smoothing_grid: Sequence[float] = DEFAULT_GRID,
    sets: Mapping[str, npt.ArrayLike] | None = None,
    n_boot: int = 1000,
    ci: float = 0.95,
    seed: int | np.random.Generator | None = None,
) -> HeldOut:
    """Mean log-likelihood per step on held-out drivers: each model, uniform, empirical.

    Parameters
    ----------
    steps : DataFrame
        Decision steps: the driver keys present of
        :data:`~trafficval.validate.DRIVER_KEYS`, ``state`` and ``action``.
    models : mapping of str to array_like, shape (S, 7)
        The models' action probabilities by state (e.g. each level's observable
        model, smoothed by its visits); floored with ``floor`` and renormalised.
        The names ``uniform`` and ``empirical`` are reserved.
    floor : float, keyword-only
        The validation's pmf floor, in [0, 1/7).
    folds : int, keyword-only
        Outer folds of drivers (>= 2); every driver is held out once.
    inner_folds : int, keyword-only
        Folds of the training drivers that choose the empirical model's smoothing (>= 2).
    smoothing_grid : sequence of float, keyword-only
        Candidate pseudo-steps ``alpha`` (> 0).
    sets : mapping of str to bool array_like, optional, keyword-only
        Subsets of the steps to report (each a mask over ``steps``), e.g. the steps in
        states every model was estimated in; default ``{"all": every step}``.
    n_boot, ci : keyword-only
        Driver-bootstrap replicates and coverage of the intervals.
    seed : int, Generator or None, keyword-only
        Seeds the folds, then the bootstrap.

    Returns
    -------
    HeldOut
        The table (:data:`PREDICTIVE_COLUMNS`), every step's log-probabilities, the
        folds and the smoothing chosen per fold.

    Raises
    ------
    ValueError
        If a column is missing, a model has the wrong shape or a reserved name, a
        state or action is out of range, there are fewer drivers than ``folds``, a
        mask has the wrong length, or an option is out of range.

    References
    ----------
    Hastie, T., Tibshirani, R., Friedman, J. (2009). The Elements of Statistical
    Learning, sec. 7.10.
    Gneiting, T., Raftery, A. E. (2007). Strictly proper scoring rules. JASA 102(477).

    Examples
    --------
    >>> import numpy as np, pandas as pd
    >>> from trafficval.predictive import held_out_loglik
    >>> rng = np.random.default_rng(0)
    >>> state = rng.integers(0, 3, 600)
    >>> action = np.where(rng.random(600) < 0.8, state, 6)  # mostly "action = state"
    >>> steps = pd.DataFrame({"vehicle_id": np.repeat(np.arange(60), 10),
    ...                       "state": state, "action": action})
    >>> res = held_out_loglik(steps, {}, n_boot=200, seed=0)
    >>> t = res.table.set_index("model")
    >>> bool(t.loc["empirical", "ll_per_step"] > t.loc["uniform", "ll_per_step"])
    True
    """
    keys = [k for k in DRIVER_KEYS if k in steps.columns]
    missing = [c for c in ("state", "action") if c not in steps.columns]
    if not keys or missing:
        raise ValueError(
            f"steps need driver keys (some of {', '.join(DRIVER_KEYS)}), state and action"
        )
    if not 0.0 <= floor < 1.0 / N_ACTIONS:
        raise ValueError(f"floor must be in [0, 1/7), got {floor}")
    for name, value in (("folds", folds), ("inner_folds", inner_folds)):
        if not (isinstance(value, (int, np.integer)) and value >= 2):
            raise ValueError(f"{name} must be an integer >= 2, got {value!r}")
    grid = np.asarray(list(smoothing_grid), dtype=np.float64)
    if grid.size == 0 or not np.all(np.isfinite(grid) & (grid > 0)):
        raise ValueError(f"smoothing_grid must be positive numbers, got {list(smoothing_grid)}")
    reserved = {UNIFORM, EMPIRICAL} & set(models)
    if reserved:
        raise ValueError(f"model names {sorted(reserved)} are reserved")
    tables = {str(k): np.asarray(v, dtype=np.float64) for k, v in models.items()}
    shapes = {t.shape for t in tables.values()}
    if any(len(sh) != 2 or sh[1] != N_ACTIONS for sh in shapes) or len(shapes) > 1:
        raise ValueError(f"models must all have shape (S, {N_ACTIONS}); got {sorted(shapes)}")
    state = steps["state"].to_numpy(np.int64)
    action = steps["action"].to_numpy(np.int64)
    n = state.size
    if n and (state.min() < 0 or action.min() < 0 or action.max() >= N_ACTIONS):
        raise ValueError(f"states must be >= 0 and actions in 0..{N_ACTIONS - 1}")
    if tables and n and state.max() >= next(iter(shapes))[0]:
        raise ValueError(
            f"the data have state {int(state.max())}, the models {next(iter(shapes))[0]} states"
        )
    masks = {"all": np.ones(n, bool)} if sets is None else {
        str(k): np.asarray(v, dtype=bool) for k, v in sets.items()
    }  # fmt: skip
    for name, m in masks.items():
        if m.shape != (n,):
            raise ValueError(f"set {name!r}: mask of shape {m.shape}, the steps have {n}")
    driver = steps.groupby(keys, sort=True, observed=True).ngroup().to_numpy(np.int64)
    n_drivers = int(driver.max()) + 1 if n else 0
    if n_drivers < folds:
        raise ValueError(f"{n_drivers} drivers cannot be split into {folds} folds")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)

    names = (*tables, UNIFORM, EMPIRICAL)
    logp = np.empty((n, len(names)))
    for j, t in enumerate(tables.values()):  # a handful of models; the steps are vectorised
        logp[:, j] = np.log(floor_pmf(t[state], floor)[np.arange(n), action])
    logp[:, len(tables)] = -np.log(N_ACTIONS)
    _, s_idx = np.unique(state, return_inverse=True)
    s_idx = s_idx.ravel().astype(np.int64)
    n_states = int(s_idx.max()) + 1
    fold_of_driver = _folds(n_drivers, folds, rng)
    fold = fold_of_driver[driver]
    chosen = np.empty(folds)
    for f in range(folds):  # K folds, each vectorised over its steps and the grid
        train_drv = np.flatnonzero(fold_of_driver != f)
        inner_of = np.full(n_drivers, -1, dtype=np.int64)
        inner_of[train_drv] = _folds(train_drv.size, inner_folds, rng)
        inner = inner_of[driver]
        score = np.zeros(grid.size)
        for g in range(inner_folds):
            held = inner == g
            counts, marginal = _empirical_fit(s_idx, action, (inner >= 0) & ~held, n_states)
            score += _empirical_logp(counts, marginal, s_idx[held], action[held], grid, floor).sum(
                axis=0
            )
        chosen[f] = grid[int(np.argmax(score))]
        counts, marginal = _empirical_fit(s_idx, action, fold != f, n_states)
        out = fold == f
        logp[out, -1] = _empirical_logp(
            counts, marginal, s_idx[out], action[out], np.array([chosen[f]]), floor
        )[:, 0]

    rows = []
    u, e = len(tables), len(tables) + 1
    for set_name, mask in masks.items():
        if not mask.any():
            continue
        per = np.zeros((n_drivers, len(names)))
        for j in range(len(names)):
            per[:, j] = np.bincount(driver[mask], weights=logp[mask, j], minlength=n_drivers)
        count = np.bincount(driver[mask], minlength=n_drivers).astype(np.float64)
        seen = count > 0
        per, count = per[seen], count[seen]
        both = np.hstack([per, per - per[:, [u]], per - per[:, [e]]])
        res = bootstrap_ratio(both, count, n_boot=n_boot, ci=ci, seed=rng)
        k = len(names)
        for j, name in enumerate(names):
            rows.append({
                "set": set_name, "model": name, "ll_per_step": res.estimate[j],
                "ci_low": res.low[j], "ci_high": res.high[j],
                "vs_uniform": res.estimate[k + j] if j != u else np.nan,
                "vs_uniform_low": res.low[k + j] if j != u else np.nan,
                "vs_uniform_high": res.high[k + j] if j != u else np.nan,
                "vs_empirical": res.estimate[2 * k + j] if j != e else np.nan,
                "vs_empirical_low": res.low[2 * k + j] if j != e else np.nan,
                "vs_empirical_high": res.high[2 * k + j] if j != e else np.nan,
                "n_steps": int(count.sum()), "n_drivers": int(seen.sum()),
            })  # fmt: skip
    table = pd.DataFrame(rows, columns=list(PREDICTIVE_COLUMNS))
    return HeldOut(table, logp, names, fold, chosen)


__all__ = ["DEFAULT_GRID", "PREDICTIVE_COLUMNS", "PREDICTIVE_NAME", "HeldOut", "held_out_loglik"]
