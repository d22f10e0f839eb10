"""The recovery proof: on data with a known answer, does the pipeline find the truth?

Synthetic drivers (:mod:`trafficval.synth`) follow known level-k policies; the
results table then has a ``true_level`` column. Three checks, each computed
here once for the report, the demo and the test (``tests/test_recovery.py``):

1. *acceptance*: the share of compared states in which the generating policy is
   not rejected (a valid test at level alpha accepts about 1 - alpha of them);
2. *baseline*: the share in which the uniform baseline is rejected, which must
   be clearly larger than the generating policy's rejection share;
3. *identification*: per driver, the level with the highest acceptance (ties
   broken by the mean p-value) over the states compared for every level,
   against the true level: the confusion matrix and the share of drivers whose
   best level is the true one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from trafficval.validate import DRIVER_KEYS

ACCEPTANCE_TARGET = 0.90  # issue 5: the generating policy accepted in >= 90% of states


@dataclass(frozen=True)
class Recovery:
    """Recovery figures at one ``n_limit``."""

    n_limit: int
    compared_states: int  # (driver, state) cells compared for the driver's true level
    acceptance: float  # share of those where the true level is not rejected
    acceptance_by_level: pd.DataFrame  # true_level -> compared, accepted share
    uniform_rejection: float  # share of the same drivers' compared states rejecting uniform
    true_rejection: float  # 1 - acceptance, for the comparison with the baseline
    confusion: pd.DataFrame  # rows true level, columns best-accepted level (driver counts)
    identified: float  # share of drivers whose best-accepted level is the true one
    drivers: int  # drivers with at least one state compared for every level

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


def recovery(results: pd.DataFrame, *, n_limit: int = 5) -> Recovery:
    """Recovery figures of a results table with ``true_level`` (see the module doc)."""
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
    g = common.assign(acc=~common["rejected"]).groupby(
        [*DRIVER_KEYS, "true_level", "level"], observed=True
    )
    acc = g["acc"].mean().unstack("level")
    mean_p = g["pvalue"].mean().unstack("level")
    if len(acc):
        best = (acc + 1e-6 * mean_p).idxmax(axis=1)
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
    )
