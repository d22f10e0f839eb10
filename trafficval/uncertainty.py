"""Intervals on the headline numbers: the block bootstrap over drivers.

A driver's decision steps are not independent draws: consecutive steps in a state
repeat the same action far more often than chance (46% against 33% on the real
scenes), and a driver's states share the driver. So the unit of resampling is the
driver (a *block* of steps and states; Efron and Tibshirani 1993, ch. 8 on dependent
data; Field and Welsh 2007 for the cluster bootstrap): drivers are drawn with
replacement, every ratio ``sum(numerator) / sum(denominator)`` is recomputed from the
drawn drivers' totals, and the percentile interval is read off the replicates. A
resample is a vector of multinomial counts of the units, so a batch of replicates is
one matrix product ``counts @ totals``; no Python loop runs over drivers or rows.

* :func:`bootstrap_ratio`: the ratio of column sums with its interval, for any
  per-unit totals (drivers' states modelled and compared; steps' log-likelihoods);
* :func:`headline_intervals`: the percentage of states modelled per n_limit, set and
  model (:func:`trafficval.validate.summarize`'s per-driver counts) with intervals,
  and each model's paired difference from the uniform baseline.

References
----------
Efron, B., Tibshirani, R. J. (1993). An Introduction to the Bootstrap. Chapman & Hall,
ch. 8 and 13 (percentile intervals).
Field, C. A., Welsh, A. H. (2007). Bootstrapping clustered data. JRSS B 69(3), 369-390.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd

from trafficval.validate import DRIVER_KEYS

FloatArray = npt.NDArray[np.float64]

HEADLINE_CI_COLUMNS: tuple[str, ...] = (
    "n_limit",
    "set",
    "model",
    "pct",
    "ci_low",
    "ci_high",
    "n_states",
    "n_drivers",
    "diff_uniform_pp",
    "diff_low",
    "diff_high",
)
"""Columns of :func:`headline_intervals` (``diff_*``: the model minus uniform, paired)."""

_CELLS_PER_BATCH = 4_000_000  # replicates x units per matrix product (32 MB of float64)


@dataclass(frozen=True)
class BootstrapRatio:
    """What :func:`bootstrap_ratio` returns (arrays of one value per column).

    Attributes
    ----------
    estimate : ndarray
        ``numerator.sum(0) / denominator.sum(0)`` on the data as observed.
    low, high : ndarray
        The percentile interval of coverage ``ci``, widened to contain ``estimate``
        where the percentiles miss it (a skewed replicate distribution).
    standard_error : ndarray
        Standard deviation of the replicates.
    replicates : ndarray, shape (n_boot, m)
        The replicate ratios (NaN where a replicate drew no denominator).
    n_units, n_boot : int
    ci : float
    """

    estimate: FloatArray
    low: FloatArray
    high: FloatArray
    standard_error: FloatArray
    replicates: FloatArray
    n_units: int
    n_boot: int
    ci: float


def _as_2d(x: npt.ArrayLike, name: str) -> FloatArray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise ValueError(f"{name} must be 1-D or 2-D (units x columns), got {a.ndim}-D")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def resample_counts(
    n_units: int, n_boot: int, rng: np.random.Generator
) -> Iterator[npt.NDArray[np.float64]]:
    """Batches of bootstrap resamples of ``n_units`` units, as multinomial counts.

    Each row counts how often each unit was drawn (``n_units`` draws with
    replacement, equal probabilities); the batches together have ``n_boot`` rows and
    are sized so that a batch holds about 4 million counts.
    """
    step = max(1, _CELLS_PER_BATCH // max(n_units, 1))
    p = np.full(n_units, 1.0 / n_units)
    for start in range(0, n_boot, step):
        yield rng.multinomial(n_units, p, size=min(step, n_boot - start)).astype(np.float64)


def percentile_interval(
    replicates: npt.ArrayLike, estimate: npt.ArrayLike, *, ci: float
) -> tuple[FloatArray, FloatArray]:
    """Percentile interval of coverage ``ci`` per column, widened to hold ``estimate``.

    NaN replicates are ignored; a column without finite replicates gets NaN bounds.
    """
    reps = np.asarray(replicates, dtype=np.float64)
    est = np.asarray(estimate, dtype=np.float64)
    tail = (1.0 - ci) / 2.0
    finite = np.isfinite(reps).any(axis=0)
    lo = np.full(reps.shape[1], np.nan)
    hi = np.full(reps.shape[1], np.nan)
    if finite.any():
        q = np.nanquantile(reps[:, finite], [tail, 1.0 - tail], axis=0)
        lo[finite], hi[finite] = q[0], q[1]
    with np.errstate(invalid="ignore"):
        lo = np.where(np.isfinite(est) & (lo > est), est, lo)
        hi = np.where(np.isfinite(est) & (hi < est), est, hi)
    return lo, hi


def bootstrap_ratio(
    numerator: npt.ArrayLike,
    denominator: npt.ArrayLike,
    *,
    n_boot: int = 1000,
    ci: float = 0.95,
    seed: int | np.random.Generator | None = None,
) -> BootstrapRatio:
    """Ratio of column sums with a bootstrap interval, resampling whole units (rows).

    Parameters
    ----------
    numerator : array_like, shape (n_units,) or (n_units, m)
        Per unit (driver) totals of the numerator of each of ``m`` ratios, e.g. the
        states a driver's model explained.
    denominator : array_like, shape (n_units,) or (n_units, m)
        Per unit totals of the denominators (non-negative), e.g. the states compared;
        one column is shared by all numerators.
    n_boot : int, keyword-only
        Number of bootstrap replicates (>= 1; percentile intervals want >= 1,000).
    ci : float, keyword-only
        Coverage of the percentile interval, in (0, 1).
    seed : int, Generator or None, keyword-only
        Seeds the resampling.

    Returns
    -------
    BootstrapRatio
        Estimate, interval, standard error and replicates per column.

    Raises
    ------
    ValueError
        If there are no units, the shapes do not match, a value is not finite, a
        denominator is negative, ``n_boot < 1`` or ``ci`` is not in (0, 1).

    Notes
    -----
    Rows are the resampling units: pass one row per driver for the block (cluster)
    bootstrap, one row per step (or state) for the naive bootstrap that takes them as
    independent. With dependence within drivers the naive interval is too narrow.
    A replicate's ratio is ``(w @ numerator) / (w @ denominator)`` with ``w`` the
    multinomial counts of the drawn units; NaN where it drew no denominator.

    References
    ----------
    Efron, B., Tibshirani, R. J. (1993). An Introduction to the Bootstrap, ch. 13.
    Field, C. A., Welsh, A. H. (2007). Bootstrapping clustered data. JRSS B 69(3).

    Examples
    --------
    >>> import numpy as np
    >>> from trafficval.uncertainty import bootstrap_ratio
    >>> modelled = np.array([3, 5, 0, 4])
    >>> compared = np.array([4, 5, 2, 6])
    >>> res = bootstrap_ratio(modelled, compared, n_boot=2000, seed=0)
    >>> round(float(res.estimate[0]), 3)
    0.706
    >>> bool(res.low[0] <= res.estimate[0] <= res.high[0])
    True
    """
    num = _as_2d(numerator, "numerator")
    den = _as_2d(denominator, "denominator")
    if num.shape[0] == 0:
        raise ValueError("no units to resample")
    if den.shape[0] != num.shape[0] or den.shape[1] not in (1, num.shape[1]):
        raise ValueError(
            f"numerator {num.shape} and denominator {den.shape} must have the same rows "
            "and one or the same number of columns"
        )
    if (den < 0).any():
        raise ValueError("denominators must be non-negative")
    if not (isinstance(n_boot, (int, np.integer)) and n_boot >= 1):
        raise ValueError(f"n_boot must be an integer >= 1, got {n_boot!r}")
    if not 0.0 < ci < 1.0:
        raise ValueError(f"ci must be in (0, 1), got {ci}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    with np.errstate(invalid="ignore", divide="ignore"):
        est = num.sum(axis=0) / den.sum(axis=0)
        parts = [(w @ num) / (w @ den) for w in resample_counts(num.shape[0], n_boot, rng)]
    reps = np.concatenate(parts)
    reps[~np.isfinite(reps)] = np.nan
    lo, hi = percentile_interval(reps, est, ci=ci)
    finite = np.isfinite(reps).sum(axis=0) > 1
    se = np.full(reps.shape[1], np.nan)
    if finite.any():
        se[finite] = np.nanstd(reps[:, finite], axis=0, ddof=1)
    return BootstrapRatio(est, lo, hi, se, reps, num.shape[0], int(n_boot), float(ci))


def headline_intervals(
    summary: pd.DataFrame,
    *,
    baseline: str = "uniform",
    n_boot: int = 1000,
    ci: float = 0.95,
    seed: int | np.random.Generator | None = None,
) -> pd.DataFrame:
    """The pooled percentage of states modelled, with driver-bootstrap intervals.

    Parameters
    ----------
    summary : DataFrame
        Per driver, n_limit, model and set: ``compared`` and ``modelled`` states
        (:func:`trafficval.validate.summarize`).
    baseline : str, keyword-only
        The model each other model's paired difference is taken from (its rows get
        NaN differences; no differences if it is absent).
    n_boot, ci, seed : keyword-only
        As :func:`bootstrap_ratio`. The same resamples of the drivers serve every
        n_limit, set and model, so differences are paired.

    Returns
    -------
    DataFrame
        Columns :data:`HEADLINE_CI_COLUMNS`, one row per n_limit, set and model with
        compared states: ``pct`` = 100 x modelled / compared over all drivers (the
        headline's ``pooled_pct``), its interval, the compared states and drivers,
        and the model's difference from ``baseline`` in percentage points with its
        interval (on the set ``common`` both count the same states).

    Raises
    ------
    ValueError
        If ``summary`` lacks a column, or the options are invalid (:func:`bootstrap_ratio`).

    References
    ----------
    Field, C. A., Welsh, A. H. (2007). Bootstrapping clustered data. JRSS B 69(3).

    Examples
    --------
    >>> import pandas as pd
    >>> from trafficval.uncertainty import headline_intervals
    >>> s = pd.DataFrame({"vehicle_id": [1, 1, 2, 2], "n_limit": 1, "set": "common",
    ...                   "model": ["level-1", "uniform"] * 2,
    ...                   "compared": [4, 4, 2, 2], "modelled": [3, 2, 2, 1]})
    >>> h = headline_intervals(s, n_boot=200, seed=0)
    >>> h[["model", "pct", "diff_uniform_pp"]].round(1).to_dict("list")
    {'model': ['level-1', 'uniform'], 'pct': [83.3, 50.0], 'diff_uniform_pp': [33.3, nan]}
    """
    need = ("n_limit", "set", "model", "compared", "modelled")
    missing = [c for c in need if c not in summary.columns]
    if missing:
        raise ValueError(f"summary has no column {', '.join(missing)}")
    keys = [k for k in DRIVER_KEYS if k in summary.columns]
    if not keys:
        raise ValueError(f"summary has no driver keys ({', '.join(DRIVER_KEYS)})")
    s = summary[summary["compared"] > 0]
    if s.empty:
        return pd.DataFrame(columns=list(HEADLINE_CI_COLUMNS))
    driver = s.groupby(keys, sort=True, observed=True).ngroup().to_numpy(np.int64)
    groups = s.groupby(["n_limit", "set", "model"], sort=True, observed=True)
    codes = groups.ngroup().to_numpy(np.int64)
    n_drv, n_col = int(driver.max()) + 1, int(codes.max()) + 1
    flat = driver * n_col + codes
    size = n_drv * n_col
    comp = np.bincount(flat, weights=s["compared"].to_numpy(np.float64), minlength=size)
    good = np.bincount(flat, weights=s["modelled"].to_numpy(np.float64), minlength=size)
    comp, good = comp.reshape(n_drv, n_col), good.reshape(n_drv, n_col)
    res = bootstrap_ratio(good, comp, n_boot=n_boot, ci=ci, seed=seed)
    first = s.groupby(codes, sort=True).first()
    out = pd.DataFrame({
        "n_limit": first["n_limit"].to_numpy(), "set": first["set"].astype(str).to_numpy(),
        "model": first["model"].astype(str).to_numpy(),
        "pct": 100.0 * res.estimate, "ci_low": 100.0 * res.low, "ci_high": 100.0 * res.high,
        "n_states": comp.sum(axis=0).astype(np.int64),
        "n_drivers": (comp > 0).sum(axis=0).astype(np.int64),
    })  # fmt: skip
    diff = np.full(n_col, np.nan)
    d_lo, d_hi = np.full(n_col, np.nan), np.full(n_col, np.nan)
    base_of = {
        (lim, set_): j for j, (lim, set_, m) in
        enumerate(zip(out["n_limit"], out["set"], out["model"], strict=True)) if m == baseline
    }  # fmt: skip
    for j, (lim, set_, m) in enumerate(zip(out["n_limit"], out["set"], out["model"], strict=True)):
        b = base_of.get((lim, set_))
        if b is None or m == baseline:
            continue
        reps = 100.0 * (res.replicates[:, j] - res.replicates[:, b])
        diff[j] = 100.0 * (res.estimate[j] - res.estimate[b])
        lo, hi = percentile_interval(reps[:, None], np.array([diff[j]]), ci=ci)
        d_lo[j], d_hi[j] = lo[0], hi[0]
    out["diff_uniform_pp"], out["diff_low"], out["diff_high"] = diff, d_lo, d_hi
    models = (
        list(summary["model"].cat.categories)
        if isinstance(summary["model"].dtype, pd.CategoricalDtype)
        else list(dict.fromkeys(map(str, summary["model"])))
    )
    order = {m: i for i, m in enumerate(map(str, models))}
    out = out.sort_values(
        ["n_limit", "set", "model"],
        key=lambda c: c.map(order) if c.name == "model" else c,
        kind="stable",
        ignore_index=True,
    )
    return out[list(HEADLINE_CI_COLUMNS)]


__all__ = [
    "HEADLINE_CI_COLUMNS",
    "BootstrapRatio",
    "bootstrap_ratio",
    "headline_intervals",
    "percentile_interval",
    "resample_counts",
]
