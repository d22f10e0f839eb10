"""The recovery proof: on data with a known answer, does the pipeline find the truth?

Synthetic drivers (:mod:`trafficval.synth`) follow known level-k policies; the
results table then has a ``true_level`` column. Three checks, each computed
here once for the report, the demo and the test (``tests/test_recovery.py``):

1. *acceptance*: the share of compared states in which the generating policy is
   not rejected (a valid test at level alpha accepts about 1 - alpha of them);
2. *baseline*: the share in which the uniform baseline is rejected, which must
   be clearly larger than the generating policy's rejection share;
3. *identification*: per driver, the level best supported over the states
   compared for every level: the largest Fisher sum of log p-values (Fisher 1932:
   the states' evidence combined, where a count of accepted states throws away how
   clearly each was accepted; ties by the acceptance share), against the true
   level: the confusion matrix and the share of drivers whose best level is the
   true one. Its information limit is :func:`bayes_identification`, the
   likelihood-ratio classifier with the true models, on the same drivers (all
   their steps, or only the compared cells the tests see).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from trafficval.population import driver_log_likelihood
from trafficval.validate import DRIVER_KEYS, true_levels

ACCEPTANCE_TARGET = 0.90  # the generating level accepted in >= 90% of compared states
UNIFORM_MARGIN = 0.10  # ... and >= 10 points more often than the uniform baseline
IDENTIFY_TARGET = 0.50  # drivers identified, among those with >= IDENTIFY_MIN_STATES
IDENTIFY_MIN_STATES = 3  # states compared for every level
BAYES_GAP = 0.10  # identification within 10 points of the Bayes-optimal classifier
P_FLOOR = 1e-300  # p-values below are taken as this in the Fisher sum (log 0 = -inf)


@dataclass(frozen=True)
class Recovery:
    """Recovery figures at one ``n_limit``."""

    n_limit: int
    compared_states: int  # (driver, state) cells compared for the driver's true level
    acceptance: float  # share of those where the true level is not rejected
    acceptance_by_level: pd.DataFrame  # true_level -> compared, accepted share
    uniform_rejection: float  # share of the same drivers' compared states rejecting uniform
    true_rejection: float  # 1 - acceptance, for the comparison with the baseline
    confusion: pd.DataFrame  # rows true level, columns best-supported level (driver counts)
    identified: float  # share of drivers whose best-supported level is the true one
    drivers: int  # drivers with at least min_states states compared for every level
    min_states: int = 1
    cells: pd.DataFrame | None = None  # those drivers' states compared for every level

    @property
    def driver_keys(self) -> pd.DataFrame | None:
        """The identified drivers (DRIVER_KEYS columns), one row each."""
        if self.cells is None:
            return None
        return self.cells[list(DRIVER_KEYS)].drop_duplicates().reset_index(drop=True)

    def rows(self) -> list[tuple[str, str]]:
        return [
            ("n_limit", str(self.n_limit)),
            ("states compared for the generating level", f"{self.compared_states:,}"),
            ("generating level accepted", f"{100 * self.acceptance:.1f}%"),
            ("generating level rejected", f"{100 * self.true_rejection:.1f}%"),
            ("uniform baseline rejected", f"{100 * self.uniform_rejection:.1f}%"),
            ("drivers identified (best level = true level)",
             f"{100 * self.identified:.1f}% of {self.drivers:,}"),
        ]  # fmt: skip


def has_truth(results: pd.DataFrame) -> bool:
    return "true_level" in results.columns and bool(results["true_level"].notna().any())


def recovery(results: pd.DataFrame, *, n_limit: int = 5, min_states: int = 1) -> Recovery:
    """Recovery figures of a results table with ``true_level`` (see the module doc).

    The identification counts drivers with at least ``min_states`` states compared
    for every level (:data:`IDENTIFY_MIN_STATES` for the targets): a driver seen in
    one state has no level to be identified by.
    """
    if min_states < 1:
        raise ValueError(f"min_states must be >= 1, got {min_states}")
    if not has_truth(results):
        raise ValueError("results have no true_level column: not a run with known drivers")
    r = results[(results["n_limit"] == n_limit) & results["true_level"].notna()]
    r = r.assign(true_level=r["true_level"].astype(np.int64), level=r["level"].astype(np.int64))
    own = r[r["level"] == r["true_level"]]
    by_level = own.groupby("true_level").agg(
        compared=("rejected", "size"), accepted=("rejected", lambda x: float(1 - x.mean()))
    )
    acceptance = float(1.0 - own["rejected"].mean()) if len(own) else float("nan")
    uniform = r[r["model"].astype(str) == "uniform"]
    uni_rej = float(uniform["rejected"].mean()) if len(uniform) else float("nan")

    levels = sorted(int(k) for k in r.loc[r["level"] >= 0, "level"].unique())
    lv = r[r["level"] >= 0]
    keys = [*DRIVER_KEYS, "state"]
    # states compared for every level, per driver: a fair race between the levels
    n_models = lv.groupby(keys, observed=True)["level"].transform("nunique")
    common = lv[n_models == len(levels)]
    n_common = common.groupby(list(DRIVER_KEYS), observed=True)["state"].transform("nunique")
    common = common[n_common >= min_states]
    log_p = np.log(np.maximum(common["pvalue"].to_numpy(np.float64), P_FLOOR))
    g = common.assign(acc=~common["rejected"], log_p=log_p).groupby(
        [*DRIVER_KEYS, "true_level", "level"], observed=True
    )
    acc = g["acc"].mean().unstack("level")
    fisher = g["log_p"].sum().unstack("level")
    if len(acc):
        best = (fisher + 1e-9 * acc).idxmax(axis=1)
        true = acc.index.get_level_values("true_level").to_numpy()
        confusion = pd.crosstab(
            pd.Series(true, name="true level"), pd.Series(best.to_numpy(), name="best level")
        ).reindex(index=levels, columns=levels, fill_value=0)
        identified = float(np.mean(best.to_numpy() == true))
    else:
        confusion = pd.DataFrame(0, index=levels, columns=levels)
        identified = float("nan")
    return Recovery(
        n_limit=n_limit,
        compared_states=len(own),
        acceptance=acceptance,
        acceptance_by_level=by_level,
        uniform_rejection=uni_rej,
        true_rejection=1.0 - acceptance,
        confusion=confusion,
        identified=identified,
        drivers=len(acc),
        min_states=min_states,
        cells=common[keys].drop_duplicates().reset_index(drop=True),
    )


LOG_FLOOR = 1e-9
"""Probability given to an action a model never takes, in :func:`bayes_identification`:
one such step costs log(1e-9) = -20.7 nats, so a model is not ruled out by a single step
the data record differently (a measurement or classification error), only outweighed."""


@dataclass(frozen=True)
class BayesIdentification:
    """The likelihood-ratio classifier of drivers between known level models.

    With the models that generated the data, picking the level of highest likelihood
    is the Bayes-optimal rule under a uniform prior: no test using the same steps
    identifies more drivers on average. Its accuracy is the information limit the
    KS-based identification of :func:`recovery` is measured against.
    """

    confusion: pd.DataFrame  # rows true level, columns most likely level (driver counts)
    identified: float  # share of drivers whose most likely level is the true one
    drivers: int
    log_likelihood: pd.DataFrame  # per driver (DRIVER_KEYS index), one column per level


def bayes_identification(
    steps: pd.DataFrame,
    models: dict[int, np.ndarray],
    truth: pd.DataFrame,
    *,
    floor: float = LOG_FLOOR,
) -> BayesIdentification:
    """Classify every driver of ``steps`` by the likelihood of its actions under each model.

    Parameters
    ----------
    steps : DataFrame
        Decision steps (:func:`trafficval.steps.decision_steps`): the driver keys,
        ``state`` and ``action``.
    models : dict of int to array, shape (S, 7)
        Action probabilities by state of each level (rows summing to 1), e.g. the
        observable models of the levels that generated the data.
    truth : DataFrame
        ``vehicle_id`` (and ``location``/``period`` if several) and ``true_level``
        (:func:`trafficval.validate.read_truth`) or ``level`` (a ``truth.csv`` as
        written); drivers without a level are left out.
    floor : float, keyword-only
        Probability of an action a model never takes (:data:`LOG_FLOOR`), in (0, 1).

    Returns
    -------
    BayesIdentification

    Raises
    ------
    ValueError
        If there are no models, a table has the wrong shape, a state or action is out
        of range, or ``floor`` is not in (0, 1).

    Examples
    --------
    >>> import numpy as np, pandas as pd
    >>> p0 = np.tile([0.9, 0.1, 0, 0, 0, 0, 0], (2, 1)); p1 = p0[:, ::-1].copy()
    >>> steps = pd.DataFrame({"vehicle_id": [1, 1, 2], "state": [0, 1, 0], "action": [0, 0, 6]})
    >>> truth = pd.DataFrame({"vehicle_id": [1, 2], "level": [0, 1]})
    >>> bayes_identification(steps, {0: p0, 1: p1}, truth).identified
    1.0
    """
    levels = sorted(models)
    ll = driver_log_likelihood(steps, {k: models[k] for k in levels}, floor=floor)
    if "true_level" not in truth.columns and "level" in truth.columns:
        truth = truth.rename(columns={"level": "true_level"})
    if "true_level" not in truth.columns or "vehicle_id" not in truth.columns:
        raise ValueError("truth needs vehicle_id and true_level (read_truth) or level")
    # the validation's join of drivers to their level (same keys, same dtypes)
    true_level = true_levels(ll.index.to_frame(index=False), truth).to_numpy(
        dtype=np.float64, na_value=np.nan
    )
    known = ~np.isnan(true_level)
    ll = ll[known]
    true_level = true_level[known].astype(np.int64)
    best = np.asarray(levels)[np.argmax(ll.to_numpy(), axis=1)] if len(ll) else np.zeros(0)
    confusion = pd.crosstab(
        pd.Series(true_level, name="true level"), pd.Series(best, name="most likely level")
    ).reindex(index=levels, columns=levels, fill_value=0)
    identified = float(np.mean(best == true_level)) if len(ll) else float("nan")
    return BayesIdentification(confusion, identified, len(ll), ll)
