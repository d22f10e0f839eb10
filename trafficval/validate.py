"""The paper's validation procedure, made explicit: drivers' actions vs model policies.

For every driver (keyed by ``location, period, vehicle_id``), every state the driver
visited, every model and every ``n_limit`` in :class:`~trafficval.config.ValidateConfig`,
the driver's action counts in that state are tested with a one-sample discrete
Kolmogorov-Smirnov test against the model's action distribution pi(.|s) (Albaba et
al. 2019, Sec. V). A state is *successfully modelled* when the test does not reject
at ``alpha``. The steps, in order:

1. **Cells.** The decision steps are grouped by (driver, state); a cell holds the
   driver's counts of the 7 actions (in :class:`~trafficval.spaces.Action` order, the
   order the KS test runs over) and ``n_driver = sum(counts)``.
2. **Visit filter.** A cell is compared with a model at ``n_limit`` only if
   ``n_driver >= n_limit`` and ``n_model(s) >= max(n_limit, min_model_visits)``,
   ``n_model`` being the visits the model's distribution in s is estimated from (an
   observable model's recorded steps, a policy's training visits): a model is
   compared only where it has converged, not near its uniform start. The uniform
   baseline (level ``-1``, 1/7 everywhere) was never trained, so only the driver's
   filter applies to it.
3. **Floor.** Action probabilities below ``floor`` (0.01) are raised to ``floor`` and
   the vector is renormalised once (:func:`floor_pmf`), for the model's pmf ``p_f``
   and, with ``floor_driver`` (default, the paper's procedure), for the driver's
   empirical distribution ``counts / n``, giving ``s_f``.
4. **Test.** The observed statistic is ``D = max_k |S_f(k) - H_f(k)|`` with ``S_f`` and
   ``H_f`` the CDFs of ``s_f`` and ``p_f`` (with ``floor_driver = False``: the raw
   empirical CDF ``S`` of the counts, the textbook statistic). Its p-value is
   ``P(D_n >= D)`` where ``D_n`` is the statistic of the *raw* empirical CDF of ``n``
   draws from ``p_f`` - the exact discrete null of :mod:`trafficval.stats` (binomial
   chain over the 7 ordered categories, Conover 1972) - two-sided, either exact
   (``method = "exact"``, the default) or Conover's ``P(D+ >= D) + P(D- >= D)``
   (``"conover"``, as in the paper). ``rejected = pvalue <= alpha``.

   The KS test runs over the actions in their :class:`~trafficval.spaces.Action` order,
   which is no natural order: relabelling the actions changes its decisions. The
   methods ``"prob"`` (the exact multinomial test), ``"llr"`` and ``"chisq"`` (exact
   tests ordering the outcomes by the likelihood ratio G or Pearson's X^2) do not
   depend on the order (:func:`trafficval.stats.multinomial_test`). They test the
   driver's *raw* counts against ``p_f`` (a floored driver distribution is no outcome
   of n draws, so ``floor_driver`` is refused with them); their Monte Carlo p-values
   (cells with n > 100) are seeded from ``seed``, per model. Whatever the method, every
   row also carries ``pvalue_other``, the p-value of the same cell by the other family
   (:func:`other_method`: ``"prob"`` beside a KS method, ``"exact"`` KS on the raw
   counts beside an order-invariant one), and :func:`decision_changes` counts the
   cells whose decision differs.

   With ``floor_driver = False`` this is a valid test of H0: "the driver's actions in
   s are n draws from p_f" (discrete KS is conservative). With ``floor_driver = True``
   the null distribution is that of a different statistic: flooring shrinks the
   driver's cumulative proportions by ``1 / (1 + floor * zeros)`` and adds ``floor``
   at empty actions, which moves ``D`` off the lattice of attainable raw values. For
   spread-out pmfs this makes the test more conservative, but for peaked model pmfs
   (what trained policies look like) it rejects true models more often than
   ``alpha``: by exact enumeration, ``p = (0.9, 0.1, 0, ...)`` floored and ``n = 5``
   gives a size of 0.152 against 0.038 for the raw statistic (see
   ``benchmarks/validate.py --level``). Use ``floor_driver = False`` when the level
   of the test matters (the recovery proof).
5. **Summaries** (:func:`summarize`): per driver, the percentage of compared states
   successfully modelled, per model; for **level-k combined** a state counts if at
   least one level >= 1 is not rejected, among the states compared for at least one
   level. That gives combined L chances against the baseline's one, so two variants
   are reported beside it: **combined_bonferroni** (some level has
   ``pvalue > alpha / L``) and every number again on the **common** set (states
   compared for every model, so all models count the same states). Mind the
   direction of the Bonferroni variant: a smaller per-test alpha makes rejections
   rarer, so its percentage is >= combined's; it bounds the chance of rejecting a
   true level anywhere in the family of L tests, it does not take away combined's
   extra chances of acceptance. One test per state on each side, on the same states,
   is a single level against the baseline on the common set (:func:`comparisons`).

The p-value of a cell does not depend on ``n_limit``, so each model is tested once on
the cells passing the smallest limit (identical (pmf, counts) pairs only once), and the
limits just select rows. No Python loop runs over drivers, states or rows.

References
----------
Albaba, B. M., Yildiz, Y., Li, N., Kolmanovsky, I., Girard, A. (2019). Stochastic
driver modeling and validation with traffic data. ACC 2019, 4198-4203.
Conover, W. J. (1972). A Kolmogorov goodness-of-fit test for discontinuous
distributions. JASA 67(339), 591-596.
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from trafficval import stats
from trafficval.artifacts import file_sha256, provenance, read_parquet, write_parquet
from trafficval.config import (
    INVARIANT_METHODS,
    KS_METHODS,
    ConfigError,
    SpacesConfig,
    ValidateConfig,
)
from trafficval.policy import (
    Policy,
    PolicyError,
    check_one_run,
    find_policies,
    load_policy,
    uniform_policy,
)
from trafficval.spaces import N_ACTIONS, StateSpace

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

DRIVER_KEYS: tuple[str, ...] = ("location", "period", "vehicle_id")
COUNT_COLUMNS: tuple[str, ...] = tuple(f"count_{a}" for a in range(N_ACTIONS))
RESULT_COLUMNS: tuple[str, ...] = (
    *DRIVER_KEYS,
    "state",
    "model",
    "level",
    "n_limit",
    *COUNT_COLUMNS,
    "n_driver",
    "n_model",
    "D",
    "pvalue",
    "rejected",
)
#: The p-value of each row by :func:`other_method` (not required in older results files).
OTHER_PVALUE = "pvalue_other"
DECISION_COLUMNS: tuple[str, ...] = (
    "n_limit",
    "model",
    "method",
    "other_method",
    "cells",
    "rejected",
    "rejected_other",
    "only_method",
    "only_other",
    "changed",
    "changed_pct",
)
SUMMARY_COLUMNS: tuple[str, ...] = (
    *DRIVER_KEYS,
    "n_limit",
    "model",
    "set",
    "compared",
    "modelled",
    "pct",
)
COMBINED = "combined"
COMBINED_BONFERRONI = "combined_bonferroni"
DISPLAY_NAMES: dict[str, str] = {
    COMBINED: "combined (any level)",
    COMBINED_BONFERRONI: "combined (any level at alpha/L, more lenient)",
}
"""Reader's names of the combined rows (the CSVs keep the machine names): one chance per
level against uniform's one, and the alpha/L variant is more lenient still."""
SETS: tuple[str, ...] = ("all", "common")
RESULTS_KIND = "validation-results"


def display_name(model: str) -> str:
    """The name a reader sees for a model or combined row (the reports, the README and
    the command-line summaries)."""
    return DISPLAY_NAMES.get(model, model)


class ValidationError(ValueError):
    """Inputs that cannot be validated; the message names the file and the problem."""


@dataclass(frozen=True)
class Cells:
    """The (driver, state) cells of a decision-step table, sorted by driver then state."""

    keys: pd.DataFrame  # location, period, vehicle_id, state (one row per cell)
    driver: IntArray  # driver index of each cell (0..n_drivers-1)
    counts: IntArray  # (T, 7) action counts

    @property
    def n_driver(self) -> IntArray:
        return self.counts.sum(axis=1)


@dataclass
class Validation:
    """What :func:`validate` returns: the tidy tables and the provenance to store."""

    results: pd.DataFrame
    summary: pd.DataFrame
    headline: pd.DataFrame
    comparisons: pd.DataFrame
    metadata: dict[str, Any] = field(default_factory=dict)


def floor_pmf(p: npt.ArrayLike, floor: float) -> FloatArray:
    """Raise entries below ``floor`` to ``floor`` and renormalise each row once.

    One pass, as in the paper: after renormalising, a floored entry is
    ``floor / (1 + excess)``, slightly below ``floor``. ``floor = 0`` only
    renormalises.
    """
    a = np.asarray(p, dtype=np.float64)
    a = np.where(a < floor, floor, a)
    return a / a.sum(axis=-1, keepdims=True)


def count_cells(steps: pd.DataFrame) -> Cells:
    """Group decision steps by (driver, state): one bincount on a combined key."""
    for col in (*DRIVER_KEYS, "state", "action"):
        if col not in steps.columns:
            raise ValidationError(f"decision-step table has no column {col!r}")
    action = steps["action"].to_numpy(np.int64)
    if action.size and (action.min() < 0 or action.max() >= N_ACTIONS):
        raise ValidationError(f"actions must be in 0..{N_ACTIONS - 1}")
    drv_codes, drivers = _factorize_drivers(steps)
    state = steps["state"].to_numpy(np.int64)
    if state.size and state.min() < 0:
        raise ValidationError("state ids must be >= 0")
    n_states = int(state.max()) + 1 if state.size else 1
    cell_key = drv_codes * n_states + state
    ukey, inv = np.unique(cell_key, return_inverse=True)
    counts = np.bincount(inv * N_ACTIONS + action, minlength=ukey.size * N_ACTIONS)
    driver = ukey // n_states
    keys = drivers.iloc[driver].reset_index(drop=True)
    keys["state"] = ukey % n_states
    return Cells(keys=keys, driver=driver, counts=counts.reshape(-1, N_ACTIONS))


def ks_pvalues(
    counts: IntArray, pmf: FloatArray, *, method: str, floor_driver: bool, floor: float
) -> tuple[FloatArray, FloatArray]:
    """Statistic D and two-sided p-value per row; ``pmf`` is the (floored) model pmf.

    Without ``floor_driver`` this is :func:`trafficval.stats.discrete_ks_batch`. With
    it, D is taken from the floored driver distribution (module docstring, step 4)
    and its null tail probability from :func:`trafficval.stats.discrete_ks_sf`, the
    same exact recursion at an externally computed statistic.
    """
    if floor_driver:
        n = counts.sum(axis=1)
        s_f = floor_pmf(counts / n[:, None], floor)
        dev = np.cumsum(s_f, axis=1) - np.cumsum(pmf, axis=1)
        d = np.abs(dev).max(axis=1)
        p = np.asarray(stats.discrete_ks_sf(d, n, pmf, method=method), dtype=np.float64)
    else:
        res = stats.discrete_ks_batch(counts, pmf, method=method)
        d, p = np.array(res.statistic), np.array(res.pvalue)
    if not np.all(np.isfinite(p)):
        bad = int((~np.isfinite(p)).sum())
        raise RuntimeError(f"trafficval.stats returned {bad} non-finite p-values")
    return d, p


def other_method(method: str) -> str:
    """The method each cell is also tested with: ``"prob"`` beside a KS method, the exact
    KS test beside an order-invariant one."""
    if method in KS_METHODS:
        return "prob"
    if method in INVARIANT_METHODS:
        return "exact"
    raise ValueError(f"unknown method {method!r}")


def cell_pvalues(
    counts: IntArray,
    pmf: FloatArray,
    *,
    method: str,
    floor_driver: bool,
    floor: float,
    rng: np.random.Generator | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Statistic and p-value per row by any ``validate.method``; ``pmf`` is the floored
    model pmf.

    The KS methods are :func:`ks_pvalues`. The order-invariant ones (``"prob"``,
    ``"llr"``, ``"chisq"``) are :func:`trafficval.stats.multinomial_test` on the raw
    counts; for them ``floor_driver`` must be False (a ValueError otherwise) and ``rng``
    draws the Monte Carlo p-values of cells beyond the exact enumeration. The statistic
    is D for KS, the probability of the observed counts for ``"prob"``, G or X^2.
    """
    if method in KS_METHODS:
        return ks_pvalues(counts, pmf, method=method, floor_driver=floor_driver, floor=floor)
    if method not in INVARIANT_METHODS:
        raise ValueError(f"unknown method {method!r}")
    if floor_driver:
        raise ValueError(f"method {method!r} tests the raw counts: floor_driver must be False")
    if counts.shape[0] == 0:
        return np.empty(0), np.empty(0)
    res = stats.multinomial_test(counts, pmf, statistic=method, rng=rng)
    return np.asarray(res.statistic, np.float64), np.asarray(res.pvalue, np.float64)


def compare(
    steps: pd.DataFrame,
    models: Sequence[Policy],
    config: ValidateConfig,
    *,
    truth: pd.DataFrame | None = None,
    progress: Callable[[Iterable[Policy]], Iterable[Policy]] | None = None,
) -> pd.DataFrame:
    """The results table: one row per compared driver x state x model x n_limit.

    Parameters
    ----------
    steps : DataFrame
        Decision-step table (:data:`trafficval.steps.STEP_COLUMNS`; only the driver
        keys, ``state`` and ``action`` are used).
    models : sequence of Policy
        Models in report order; a model whose :attr:`~trafficval.policy.Policy.visit_filter`
        is False (the uniform baseline, a rule such as level-0) is compared in every
        state the driver visited ``n_limit`` times.
    config : ValidateConfig
        ``method``, ``alpha``, ``n_limits``, ``floor``, ``floor_driver``,
        ``min_model_visits``.
    truth : DataFrame, optional
        Generating level per driver (:func:`read_truth`); adds ``true_level``.
    progress : callable, optional
        Wraps the iteration over models (a progress bar).

    Returns
    -------
    DataFrame
        Columns :data:`RESULT_COLUMNS`, ``pvalue_other`` (the cell's p-value by
        :func:`other_method`) and, with ``truth``, ``true_level``; ``n_model`` is NA for
        the baseline, ``D`` the statistic the test used (:func:`cell_pvalues`),
        ``rejected = pvalue <= alpha``.
    """
    names = [m.label for m in models]
    if len(set(names)) != len(names):
        raise ValidationError(f"model names must be unique, got {names}")
    cells = count_cells(steps)
    state = cells.keys["state"].to_numpy(np.int64)
    for m in models:
        if state.size and state.max() >= m.probs.shape[0]:
            raise ValidationError(
                f"{m.label}: data has state {int(state.max())}, the policy only "
                f"{m.probs.shape[0]} states (state spaces differ)"
            )
    n_drv = cells.n_driver
    limits = np.array(sorted(set(config.n_limits)), dtype=np.int64)
    parts: list[tuple[IntArray, int, int, FloatArray, FloatArray, IntArray, FloatArray]] = []
    for j, model in enumerate(progress(models) if progress else models):
        filt = model.visit_filter
        n_mod = model.visits[state] if filt else np.full(state.size, np.iinfo(np.int64).max)
        floor_visits = config.min_model_visits  # a model estimated from enough visits
        elig = np.flatnonzero((n_drv >= limits[0]) & (n_mod >= max(limits[0], floor_visits)))
        d_e, p_e, o_e = _test_cells(cells.counts[elig], state[elig], model, config)
        for lim in limits:
            keep = (n_drv[elig] >= lim) & (n_mod[elig] >= max(int(lim), floor_visits))
            parts.append(
                (elig[keep], j, int(lim), d_e[keep], p_e[keep], n_mod[elig[keep]], o_e[keep])
            )
    return _assemble(cells, models, parts, config, truth)


def _test_cells(
    counts: IntArray, state: IntArray, model: Policy, config: ValidateConfig
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Test each row once per distinct (pmf, counts) pair, by the method and by
    :func:`other_method`: statistic, p-value, other p-value. The Monte Carlo streams are
    seeded by ``config.seed`` and the model's label (so a model's p-values do not
    depend on the other models)."""
    if counts.shape[0] == 0:
        return np.empty(0), np.empty(0), np.empty(0)
    constant = bool(np.all(model.probs == model.probs[0]))
    pkey = np.zeros(state.size, dtype=np.int64) if constant else state
    key = np.ascontiguousarray(np.column_stack([pkey, counts]).astype(np.int64))
    void = key.view(np.dtype((np.void, key.dtype.itemsize * key.shape[1]))).ravel()
    _, first, inv = np.unique(void, return_index=True, return_inverse=True)
    pmf = floor_pmf(model.probs[state[first]], config.floor)
    label = zlib.crc32(model.label.encode())
    out = []
    for i, method in enumerate((config.method, other_method(config.method))):
        d, p = cell_pvalues(
            counts[first],
            pmf,
            method=method,
            floor_driver=config.floor_driver and method in KS_METHODS,
            floor=config.floor,
            rng=np.random.default_rng([config.seed, label, i]),
        )
        out += [d, p] if i == 0 else [p]
    return out[0][inv.ravel()], out[1][inv.ravel()], out[2][inv.ravel()]


def _assemble(
    cells: Cells,
    models: Sequence[Policy],
    parts: list[tuple[IntArray, int, int, FloatArray, FloatArray, IntArray, FloatArray]],
    config: ValidateConfig,
    truth: pd.DataFrame | None,
) -> pd.DataFrame:
    idx = np.concatenate([p[0] for p in parts]) if parts else np.empty(0, np.int64)
    sizes = [p[0].size for p in parts]
    mod = np.repeat([p[1] for p in parts], sizes).astype(np.int64)
    lim = np.repeat([p[2] for p in parts], sizes).astype(np.int16)
    d = np.concatenate([p[3] for p in parts]) if parts else np.empty(0)
    pv = np.concatenate([p[4] for p in parts]) if parts else np.empty(0)
    n_mod = np.concatenate([p[5] for p in parts]) if parts else np.empty(0, np.int64)
    pv_other = np.concatenate([p[6] for p in parts]) if parts else np.empty(0)
    levels = np.array([m.level for m in models], dtype=np.int16)
    out = cells.keys.iloc[idx].reset_index(drop=True)
    out["model"] = pd.Categorical.from_codes(mod, categories=pd.Index([m.label for m in models]))
    out["level"] = levels[mod] if len(models) else np.empty(0, np.int16)
    out["n_limit"] = lim
    counts = cells.counts[idx]
    for a, col in enumerate(COUNT_COLUMNS):
        out[col] = counts[:, a].astype(np.int32)
    out["n_driver"] = counts.sum(axis=1).astype(np.int32)
    no_filter = ~np.array([m.visit_filter for m in models], dtype=bool)[mod]
    out["n_model"] = pd.arrays.IntegerArray(
        np.where(no_filter, 0, n_mod).astype(np.int64), no_filter
    )
    out["D"] = d
    out["pvalue"] = pv
    out["rejected"] = pv <= config.alpha
    out[OTHER_PVALUE] = pv_other
    if truth is not None:
        out["true_level"] = true_levels(out, truth)
    return out


def summarize(
    results: pd.DataFrame, *, alpha: float, levels: Mapping[str, int] | None = None
) -> pd.DataFrame:
    """Per-driver percentages of compared states successfully modelled (tidy, long).

    One row per driver x n_limit x model x set, ``model`` being each model of the
    results plus ``combined`` and ``combined_bonferroni`` (when there are levels >= 1),
    ``set`` ``all`` (each model's own compared states; for combined: states compared
    for at least one level) or ``common`` (states compared for every model).
    ``pct = 100 * modelled / compared``, NaN when nothing was compared. ``levels``
    (model name -> level) defaults to the results' ``level`` column; the Bonferroni
    divisor L is the number of models with level >= 1.
    """
    models = list(results["model"].cat.categories)
    level_of = (
        dict(levels)
        if levels is not None
        else (results.groupby("model", observed=True)["level"].first().to_dict())
    )
    is_level = np.array([level_of.get(m, -1) >= 1 for m in models])
    n_levels = int(is_level.sum())
    drv, drivers = _factorize_drivers(results)
    limits = np.array(sorted(results["n_limit"].unique()), dtype=np.int64)
    lim = np.searchsorted(limits, results["n_limit"].to_numpy(np.int64))
    mcode = results["model"].cat.codes.to_numpy(np.int64)
    group = lim * len(drivers) + drv  # (n_limit, driver)
    n_groups = limits.size * len(drivers)
    _, cell = np.unique(
        group * (int(results["state"].max()) + 1 if len(results) else 1)
        + results["state"].to_numpy(np.int64),
        return_inverse=True,
    )
    cell = cell.ravel()
    n_cells = int(cell.max()) + 1 if cell.size else 0
    cell_group = np.zeros(n_cells, dtype=np.int64)
    cell_group[cell] = group
    common = (np.bincount(cell, minlength=n_cells) == len(models))[cell]
    accepted = ~results["rejected"].to_numpy(bool)
    pval = results["pvalue"].to_numpy(np.float64)

    names = [*models] + ([COMBINED, COMBINED_BONFERRONI] if n_levels else [])
    comp = np.zeros((len(SETS), n_groups, len(names)))
    good = np.zeros_like(comp)
    for si, in_set in enumerate((np.ones(len(results), bool), common)):
        key = group[in_set] * len(names) + mcode[in_set]
        size = n_groups * len(names)
        comp[si] = np.bincount(key, minlength=size).reshape(n_groups, len(names))
        good[si] = np.bincount(key, weights=accepted[in_set], minlength=size).reshape(
            n_groups, len(names)
        )
        if n_levels:
            lv = in_set & is_level[mcode]
            cell_cmp = np.bincount(cell[lv], minlength=n_cells) > 0
            for k, ok in ((-2, accepted[lv]), (-1, pval[lv] > alpha / n_levels)):
                cell_ok = np.bincount(cell[lv], weights=ok, minlength=n_cells) > 0
                comp[si, :, k] = np.bincount(cell_group, weights=cell_cmp, minlength=n_groups)
                good[si, :, k] = np.bincount(cell_group, weights=cell_ok, minlength=n_groups)
    # long table: set x (n_limit, driver) x model
    shape = comp.shape
    s_i, g_i, m_i = (a.ravel() for a in np.indices(shape))
    out = drivers.iloc[g_i % len(drivers)].reset_index(drop=True)
    out.insert(len(DRIVER_KEYS), "n_limit", limits[g_i // len(drivers)].astype(np.int16))
    out["model"] = pd.Categorical.from_codes(m_i, categories=pd.Index(names))
    out["set"] = pd.Categorical.from_codes(s_i, categories=pd.Index(SETS))
    out["compared"] = comp.ravel().astype(np.int64)
    out["modelled"] = good.ravel().astype(np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        out["pct"] = 100.0 * out["modelled"] / out["compared"].where(out["compared"] > 0)
    if "true_level" in results.columns:
        tl = results.groupby(drv)["true_level"].first()
        out["true_level"] = pd.array(tl.to_numpy(), dtype="Int64")[g_i % len(drivers)]
    return out.sort_values(
        ["n_limit", "set", "model", *DRIVER_KEYS], kind="stable", ignore_index=True
    )


def headline(summary: pd.DataFrame) -> pd.DataFrame:
    """Per n_limit x set x model: drivers, compared states, pooled/mean/median percentage.

    ``drivers`` counts drivers with at least one compared state; the mean and median
    are over those drivers' percentages, ``pooled_pct`` over all their states.
    """
    s = summary[summary["compared"] > 0]
    g = s.groupby(["n_limit", "set", "model"], observed=True, sort=True)
    out = g.agg(
        drivers=("pct", "size"),
        compared_states=("compared", "sum"),
        modelled_states=("modelled", "sum"),
        mean_pct=("pct", "mean"),
        median_pct=("pct", "median"),
    ).reset_index()
    out.insert(6, "pooled_pct", 100.0 * out["modelled_states"] / out["compared_states"])
    return out


def comparisons(summary: pd.DataFrame, baseline: str = "uniform") -> pd.DataFrame:
    """Per-driver differences model - baseline (percentage points), per n_limit and set.

    Only drivers with compared states for both are used; ``better``/``worse`` are the
    shares of those drivers where the model's percentage is higher/lower.
    """
    cols = ["n_limit", "set", "model", "baseline", "drivers", "mean_diff_pct",
            "median_diff_pct", "better", "worse"]  # fmt: skip
    models = summary["model"].cat.categories
    if baseline not in models:
        return pd.DataFrame(columns=cols)
    keys = [*DRIVER_KEYS, "n_limit", "set"]
    wide = summary.set_index([*keys, "model"])["pct"].unstack("model")
    parts = []
    for model in wide.columns:
        if model == baseline:
            continue
        diff = (wide[model] - wide[baseline]).dropna()
        g = diff.groupby(level=["n_limit", "set"], observed=True)
        part = pd.DataFrame({
            "drivers": g.size(), "mean_diff_pct": g.mean(), "median_diff_pct": g.median(),
            "better": g.apply(lambda d: (d > 0).mean()), "worse": g.apply(lambda d: (d < 0).mean()),
        }).reset_index()  # fmt: skip
        part.insert(2, "model", model)
        part.insert(3, "baseline", baseline)
        parts.append(part)
    if not parts:
        return pd.DataFrame(columns=cols)
    out = pd.concat(parts, ignore_index=True)[cols]
    out["model"] = pd.Categorical(out["model"], categories=models)
    out["set"] = pd.Categorical(out["set"], categories=list(SETS))
    return out.sort_values(["n_limit", "set", "model"], ignore_index=True)


def decision_changes(
    results: pd.DataFrame, *, alpha: float, method: str, other: str | None = None
) -> pd.DataFrame:
    """Per n_limit x model: the cells whose decision differs between two tests.

    The results' ``rejected`` (by ``method``) against ``pvalue_other <= alpha`` (by
    ``other``, default :func:`other_method`), on the same cells. Columns
    :data:`DECISION_COLUMNS`: ``cells`` compared, ``rejected`` and ``rejected_other``
    (cells rejected by each), ``only_method`` and ``only_other`` (rejected by one test
    and not the other), ``changed`` (their sum) and ``changed_pct`` (its percentage of
    ``cells``). Empty for results without ``pvalue_other`` (made before it existed).
    """
    if OTHER_PVALUE not in results.columns or results.empty:
        return pd.DataFrame(columns=list(DECISION_COLUMNS))
    rej = results["rejected"].to_numpy(bool)
    rej_o = results[OTHER_PVALUE].to_numpy(np.float64) <= alpha
    flags = pd.DataFrame({
        "n_limit": results["n_limit"].to_numpy(), "model": results["model"], "rejected": rej,
        "rejected_other": rej_o, "only_method": rej & ~rej_o, "only_other": rej_o & ~rej,
    })  # fmt: skip
    g = flags.groupby(["n_limit", "model"], observed=True, sort=True)
    out = g.agg(
        cells=("rejected", "size"),
        rejected=("rejected", "sum"),
        rejected_other=("rejected_other", "sum"),
        only_method=("only_method", "sum"),
        only_other=("only_other", "sum"),
    ).reset_index()
    out.insert(2, "method", method)
    out.insert(3, "other_method", other or other_method(method))
    out["changed"] = out["only_method"] + out["only_other"]
    out["changed_pct"] = 100.0 * out["changed"] / out["cells"]
    return out[list(DECISION_COLUMNS)]


def validate(
    steps: pd.DataFrame,
    models: Sequence[Policy],
    config: ValidateConfig,
    *,
    truth: pd.DataFrame | None = None,
    metadata: Mapping[str, Any] | None = None,
    progress: Callable[[Iterable[Policy]], Iterable[Policy]] | None = None,
) -> Validation:
    """:func:`compare`, :func:`summarize`, :func:`headline` and :func:`comparisons`."""
    results = compare(steps, models, config, truth=truth, progress=progress)
    summary = summarize(results, alpha=config.alpha)
    meta = provenance(
        kind=RESULTS_KIND,
        config={"validate": dataclasses.asdict(config)},
        models=[_model_meta(m) for m in models],
        combined_models=[m.label for m in models if m.level >= 1],
        other_method=other_method(config.method),
        **(metadata or {}),
    )
    return Validation(results, summary, headline(summary), comparisons(summary), meta)


def load_models(
    policy_paths: Sequence[str | Path] | str | Path, spaces: SpacesConfig, *, uniform: bool = True
) -> list[Policy]:
    """Policies of a directory (``level-*``) or a list of stems, plus the uniform baseline.

    Every policy must use ``spaces`` (the data's state space), else a
    :class:`~trafficval.policy.PolicyError` names the file and the differing settings.
    The policies of a directory must come from one training run (one ``run_id``,
    :func:`~trafficval.policy.check_one_run`); a list of stems is the caller's choice.
    """
    if isinstance(policy_paths, (str, Path)):
        paths: Sequence[str | Path] = find_policies(policy_paths)
        if not paths:
            raise PolicyError(f"{policy_paths}: no policies (level-*.json) in the directory")
    else:
        paths = policy_paths
    models = [load_policy(p, spaces=spaces) for p in paths]
    if isinstance(policy_paths, (str, Path)):
        jsons = [Path(p).with_suffix(".json") for p in paths]
        check_one_run(policy_paths, [(j, m.metadata) for j, m in zip(jsons, models, strict=True)])
    models.sort(key=lambda m: m.level)
    if uniform:
        models.append(uniform_policy(spaces))
    return models


def steps_spaces(meta: Mapping[str, Any], where: str | Path) -> SpacesConfig:
    """The state-space config recorded in a decision-step table's metadata."""
    try:
        return SpacesConfig(**meta["config"]["spaces"])
    except (KeyError, TypeError) as exc:
        raise ValidationError(
            f"{where}: no usable spaces config in the metadata ({exc}); was it written by "
            "trafficval ingest?"
        ) from None
    except ConfigError as exc:
        raise ValidationError(f"{where}: {exc}") from None


def read_truth(path: str | Path) -> pd.DataFrame:
    """Generating level per driver from a CSV: ``vehicle_id`` and ``level`` (or
    ``true_level``), optionally ``location`` and ``period`` to disambiguate ids."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: truth file not found")
    try:
        df = pd.read_csv(p, dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, UnicodeDecodeError, pd.errors.EmptyDataError) as exc:
        raise ValidationError(f"{p}: not a readable CSV ({exc})") from None
    if "true_level" not in df.columns and "level" in df.columns:
        df = df.rename(columns={"level": "true_level"})
    if "vehicle_id" not in df.columns or "true_level" not in df.columns:
        raise ValidationError(f"{p}: truth table needs columns vehicle_id and level")
    for col in ("vehicle_id", "true_level"):
        num = pd.to_numeric(df[col], errors="coerce")
        bad = num.isna() | (num != np.floor(num)) | (num < 0) | (num >= 2**63)
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            raise ValidationError(
                f"{p}: line {i + 2}: {col} must be a non-negative integer, got {df[col].iloc[i]!r}"
            )
        df[col] = num.astype(np.int64)
    keys = [k for k in DRIVER_KEYS if k in df.columns]
    if df.duplicated(keys).any():
        raise ValidationError(f"{p}: a driver appears twice (keys {', '.join(keys)})")
    return df[[*keys, "true_level"]]


def validate_files(
    steps_path: str | Path,
    policies: str | Path | Sequence[str | Path],
    config: ValidateConfig,
    *,
    truth_path: str | Path | None = None,
    progress: Callable[[Iterable[Policy]], Iterable[Policy]] | None = None,
) -> Validation:
    """Validate a decision-step file against a policy directory (what the CLI runs)."""
    from trafficval.dataset import read_steps

    try:
        steps, steps_meta = read_steps(steps_path)
    except ValueError as exc:  # unreadable Parquet or missing columns; names the file
        raise ValidationError(str(exc)) from None
    spaces = steps_spaces(steps_meta, steps_path)
    if len(steps) and int(steps["state"].max()) >= StateSpace(spaces).size:
        raise ValidationError(f"{steps_path}: state ids exceed the recorded state space")
    paths = find_policies(policies) if isinstance(policies, (str, Path)) else list(policies)
    if not paths:
        raise PolicyError(f"{policies}: no policies (level-*.json) in the directory")
    # a directory as such: load_models checks that its policies are of one run
    models = load_models(policies if isinstance(policies, (str, Path)) else paths, spaces)
    truth = read_truth(truth_path) if truth_path is not None else None
    inputs: dict[str, Any] = {
        "steps": {
            "path": str(steps_path),
            "sha256": file_sha256(steps_path),
            "metadata": steps_meta,
        },
    }
    inputs["policies"] = [
        {"path": str(Path(pth).with_suffix(ext)), "sha256": file_sha256(Path(pth).with_suffix(ext))}
        for pth in paths
        for ext in (".npz", ".json")
    ]
    if truth_path is not None:
        inputs["truth"] = {"path": str(truth_path), "sha256": file_sha256(truth_path)}
    val = validate(
        steps, models, config, truth=truth, metadata={"inputs": inputs}, progress=progress
    )
    val.metadata["config"]["spaces"] = dataclasses.asdict(spaces)
    return val


def write_results(validation: Validation, path: str | Path) -> None:
    """Write the results table with its provenance as Parquet (atomically)."""
    write_parquet(validation.results, path, validation.metadata)


def read_results(path: str | Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Read a results table written by :func:`write_results`, checking its columns."""
    try:
        df, meta = read_parquet(path)
    except ValueError as exc:
        raise ValidationError(str(exc)) from None
    missing = [c for c in RESULT_COLUMNS if c not in df.columns]
    if missing or meta.get("kind") != RESULTS_KIND:
        raise ValidationError(
            f"{path}: not a validation results table "
            f"({'missing ' + ', '.join(missing) if missing else 'kind'})"
        )
    if not isinstance(df["model"].dtype, pd.CategoricalDtype):
        df["model"] = pd.Categorical(df["model"], categories=[m["name"] for m in meta["models"]])
    return df, meta


def alpha_of(meta: Mapping[str, Any]) -> float:
    """The alpha a results table was made with (its metadata)."""
    return float(meta.get("config", {}).get("validate", {}).get("alpha", ValidateConfig.alpha))


def _model_meta(m: Policy) -> dict[str, Any]:
    meta = {k: v for k, v in m.metadata.items() if k != "spaces"}
    return {"name": m.label, "level": m.level, "visit_filter": m.visit_filter, "metadata": meta}


def _factorize_drivers(df: pd.DataFrame) -> tuple[IntArray, pd.DataFrame]:
    """Driver index of each row and the drivers' keys, sorted by location, period, id."""
    codes = []
    uniques = []
    for k in DRIVER_KEYS:
        c, u = pd.factorize(df[k], sort=True)
        codes.append(c.astype(np.int64))
        uniques.append(u)
    key = codes[0]
    for c, u in zip(codes[1:], uniques[1:], strict=True):
        key = key * max(len(u), 1) + c
    ukey, inv = np.unique(key, return_inverse=True)
    parts = {}
    rest = ukey
    for k, u in reversed(list(zip(DRIVER_KEYS, uniques, strict=True))):
        size = max(len(u), 1)
        parts[k] = u.take(rest % size) if len(u) else u
        rest = rest // size
    drivers = pd.DataFrame({k: np.asarray(parts[k]) for k in DRIVER_KEYS})
    for k in ("location", "period"):
        if isinstance(df[k].dtype, pd.CategoricalDtype):
            drivers[k] = pd.Categorical(drivers[k], categories=df[k].cat.categories)
    return inv.ravel().astype(np.int64), drivers


def true_levels(results: pd.DataFrame, truth: pd.DataFrame) -> Any:
    """The generating level (nullable ints) of each row's driver, from ``truth``
    (:func:`read_truth`: ``vehicle_id``, optionally ``location``/``period``, and
    ``true_level``); rows of drivers it does not name get <NA>."""
    keys = [k for k in DRIVER_KEYS if k in truth.columns]
    t = truth.copy()
    for k in keys:
        t[k] = t[k].astype(results[k].dtype) if k != "vehicle_id" else t[k].astype(np.int64)
    merged = results[keys].merge(t, on=keys, how="left", validate="many_to_one")
    return pd.array(merged["true_level"].to_numpy(), dtype="Int64")
