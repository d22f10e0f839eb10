"""Data vs simulation distances (trafficval/realism.py): known by construction."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from trafficval.realism import GAP_CAP_M, realism_table


def _steps(rng: np.random.Generator, n: int, v_shift: float = 0.0) -> pd.DataFrame:
    gap = rng.uniform(5.0, 80.0, n)
    gap[rng.random(n) < 0.1] = np.nan  # no front vehicle
    return pd.DataFrame({
        "v_mps": rng.uniform(5.0, 20.0, n) + v_shift,
        "front_gap_m": gap,
        "front_closing_mps": np.where(np.isnan(gap), np.nan, rng.normal(0.0, 1.0, n)),
        "action": rng.integers(0, 7, n),
    })  # fmt: skip


def test_identical_traffic_is_at_distance_zero() -> None:
    steps = _steps(np.random.default_rng(1), 2000)
    t = realism_table(steps, steps.copy(), sim_collision_share=0.0).set_index("quantity")
    assert np.allclose(t["distance"].to_numpy(float), 0.0)
    assert t.loc["collisions per vehicle-step", "simulation"] == 0.0


def test_distances_are_the_known_shifts() -> None:
    rng = np.random.default_rng(2)
    data = _steps(rng, 5000)
    sim = data.assign(v_mps=data["v_mps"] + 2.0)  # every speed 2 m/s faster
    sim.loc[:, "action"] = 0  # everyone maintains
    t = realism_table(data, sim, sim_collision_share=0.054).set_index("quantity")
    assert t.loc["speed", "distance"] == pytest.approx(2.0)
    assert t.loc["speed", "simulation"] - t.loc["speed", "data"] == pytest.approx(2.0)
    share0 = float((data["action"] == 0).mean())
    action = t.loc["action class (shown: the maintain share)"]
    assert action["distance"] == pytest.approx(1.0 - share0)  # TV to a point mass
    assert action["simulation"] == 1.0
    # gaps beyond the sight range count as the sight range: the mean is of capped gaps
    capped = np.minimum(np.nan_to_num(data["front_gap_m"], nan=GAP_CAP_M), GAP_CAP_M)
    assert t.loc["front gap (capped at 45 m)", "data"] == pytest.approx(capped.mean())
    assert t.loc["collisions per vehicle-step", "distance"] == pytest.approx(0.054)
    assert set(t["metric"]) == {"W1", "TV", "difference"}


def test_missing_columns_are_named() -> None:
    steps = _steps(np.random.default_rng(3), 10)
    with pytest.raises(ValueError, match="front_gap_m"):
        realism_table(steps.drop(columns="front_gap_m"), steps)
