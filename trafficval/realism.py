"""Does the simulated traffic look like the data? Distances between the two, side by side.

A driver model is only worth validating if the traffic it makes is traffic. The
simulated side is the observable models' own recording (:mod:`trafficval.observable`:
the levels simulated, recorded through the observation window and the measurement
model, ingested by the data's code), so both sides are decision steps of one ingest
and differ only by what the drivers did. Continuous quantities are compared by the
1-Wasserstein distance (the mean absolute difference of the quantile functions, in
the quantity's unit: ``scipy.stats.wasserstein_distance``), classes by the total
variation distance (half the L1 distance of the frequencies).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.stats import wasserstein_distance

from trafficval.spaces import N_ACTIONS, Action

GAP_CAP_M = 45.0  # front gaps beyond the sight range count as 45 m (the state sees no more)
HEADWAY_CAP_S = 10.0  # time headways beyond 10 s count as 10 s (free flow)
STEP_COLUMNS = ("v_mps", "front_gap_m", "front_closing_mps", "action")


@dataclass(frozen=True)
class Quantity:
    """One compared quantity: how to take it from a decision-step table."""

    name: str
    unit: str
    kind: str  # "continuous" (W1) or "classes" (total variation)


QUANTITIES = (
    Quantity("speed", "m/s", "continuous"),
    Quantity("front gap (capped at 45 m)", "m", "continuous"),
    Quantity("time headway (capped at 10 s)", "s", "continuous"),
    Quantity("front closing speed", "m/s", "continuous"),
    Quantity("action class (shown: the maintain share)", "", "classes"),
    Quantity("lane changes per step", "", "classes"),
)


def values(steps: pd.DataFrame, name: str) -> np.ndarray:
    """The quantity ``name`` of every step where it is defined (a front vehicle, ...)."""
    v = steps["v_mps"].to_numpy(np.float64)
    gap = steps["front_gap_m"].to_numpy(np.float64)
    if name == "speed":
        return v[np.isfinite(v)]
    if name.startswith("front gap"):
        return np.minimum(np.where(np.isfinite(gap), gap, GAP_CAP_M), GAP_CAP_M)
    if name.startswith("time headway"):
        ok = np.isfinite(gap) & (v > 0.1)
        return np.minimum(gap[ok] / v[ok], HEADWAY_CAP_S)
    if name == "front closing speed":
        c = steps["front_closing_mps"].to_numpy(np.float64)
        return c[np.isfinite(c)]
    a = steps["action"].to_numpy(np.int64)
    if name.startswith("action class"):
        return np.bincount(a, minlength=N_ACTIONS) / max(a.size, 1)
    if name == "lane changes per step":
        lc = np.isin(a, [Action.MOVE_LEFT, Action.MOVE_RIGHT]).mean() if a.size else np.nan
        return np.array([1.0 - lc, lc])
    raise ValueError(f"unknown quantity {name!r}")


def realism_table(
    data: pd.DataFrame, sim: pd.DataFrame, *, sim_collision_share: float | None = None
) -> pd.DataFrame:
    """Data and simulation side by side: one row per quantity, with their distance.

    Parameters
    ----------
    data, sim : DataFrame
        Decision steps (columns :data:`STEP_COLUMNS`) of the data and of the
        simulated recording.
    sim_collision_share : float, optional
        Share of simulated vehicle-steps that are collisions (the data have none: a
        collision ends a track, and NGSIM's 45 minutes of US-101 record none).

    Returns
    -------
    DataFrame
        ``quantity, unit, data, simulation, distance, metric``: means for continuous
        quantities (the distance is W1), the lane-change share or the largest class
        share difference for classes (the distance is the total variation).
    """
    missing = [c for c in STEP_COLUMNS if c not in data.columns or c not in sim.columns]
    if missing:
        raise ValueError(f"decision steps need columns {missing}")
    rows = []
    for q in QUANTITIES:
        d, s = values(data, q.name), values(sim, q.name)
        if q.kind == "continuous":
            dist = wasserstein_distance(d, s) if d.size and s.size else float("nan")
            rows.append((q.name, q.unit, float(np.mean(d)) if d.size else np.nan,
                         float(np.mean(s)) if s.size else np.nan, float(dist), "W1"))  # fmt: skip
        else:
            tv = 0.5 * float(np.abs(d - s).sum())
            shown_d = d[-1] if q.name.startswith("lane") else d[Action.MAINTAIN]
            shown_s = s[-1] if q.name.startswith("lane") else s[Action.MAINTAIN]
            rows.append((q.name, q.unit, float(shown_d), float(shown_s), tv, "TV"))
    if sim_collision_share is not None:
        rows.append(("collisions per vehicle-step", "", 0.0, float(sim_collision_share),
                     float(sim_collision_share), "difference"))  # fmt: skip
    return pd.DataFrame(
        rows, columns=["quantity", "unit", "data", "simulation", "distance", "metric"]
    )
