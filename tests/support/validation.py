"""Builders for tiny decision-step tables and policies whose comparisons are known.

Imported by the validate, report, policy-file and train tests (not a conftest: that file
belongs to the shared fixtures).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trafficval.artifacts import provenance
from trafficval.config import SpacesConfig
from trafficval.dataset import write_steps
from trafficval.policy import Policy, save_policy
from trafficval.spaces import N_ACTIONS, SLOT_NAMES, StateSpace
from trafficval.steps import STEP_COLUMNS

SPACES = SpacesConfig(lane_position=False)  # 9**5 states: small policy files


def make_steps(
    rows: Sequence[tuple[int, int, int]], *, location: str = "us-101", period: str = "0750-0805"
) -> pd.DataFrame:
    """A decision-step table from ``(vehicle_id, state, action)`` rows.

    The columns the validation does not use get plausible constant values; gaps and
    accelerations are spread so that the report's data figures have something to draw.
    """
    arr = np.asarray(rows, dtype=np.int64).reshape(-1, 3)
    n = arr.shape[0]
    rng = np.random.default_rng(0)
    cols: dict[str, Any] = {
        "location": pd.Categorical([location] * n),
        "period": pd.Categorical([period] * n),
        "vehicle_id": arr[:, 0],
        "t_s": np.arange(n, dtype=np.float64),
        "frame": np.arange(n, dtype=np.int64) * 10,
        "lane": np.full(n, 2, dtype=np.int16),
        "lane_position": np.full(n, 1, dtype=np.int8),
    }
    d, m, _ = StateSpace(SPACES).decode(arr[:, 1]) if n else (np.zeros((0, 5)),) * 3
    for k, name in enumerate(SLOT_NAMES):
        cols[f"{name}_distance"] = np.asarray(d)[:, k].astype(np.int8)
        cols[f"{name}_motion"] = np.asarray(m)[:, k].astype(np.int8)
    cols.update(
        state=arr[:, 1],
        accel_mps2=rng.normal(0.0, 1.0, n),
        action=arr[:, 2].astype(np.int8),
        v_mps=np.full(n, 15.0),
        front_gap_m=rng.uniform(2.0, 60.0, n),
        front_closing_mps=rng.normal(0.0, 1.0, n),
    )
    df = pd.DataFrame(cols)
    assert tuple(df.columns) == STEP_COLUMNS
    return df


def steps_metadata(spaces: SpacesConfig = SPACES) -> dict[str, Any]:
    """Metadata like ``trafficval ingest`` writes (only what validation reads matters)."""
    return provenance(
        kind="decision-steps",
        config={"spaces": dataclasses.asdict(spaces)},
        inputs=[{"name": "synthetic", "sha256": "0" * 64}],
    )


def report_rows(n_drivers: int = 40, seed: int = 3) -> list[tuple[int, int, int]]:
    """Drivers over 12 states with 1-9 steps each; actions near level-1's choice.

    ``(vehicle_id, state, action)`` rows for :func:`write_step_file`: the report tests'
    data (level-1 and level-2 favour action ``state % 3``).
    """
    rng = np.random.default_rng(seed)
    rows = []
    for v in range(1, n_drivers + 1):
        for s in rng.choice(12, size=6, replace=False):
            k = int(rng.integers(1, 10))
            best = int(s + 1) % 3  # level-1 and level-2 favour action state % 3
            acts = np.where(rng.random(k) < 0.8, best, rng.integers(0, 7, k))
            rows += [(v, int(s) + 1, int(a)) for a in acts]
    return rows


def write_step_file(path: Path, rows: Sequence[tuple[int, int, int]], **kw: Any) -> Path:
    write_steps(make_steps(rows, **kw), steps_metadata(kw.get("spaces", SPACES)), path)
    return path


def make_policy(
    level: int,
    probs: Mapping[int, Sequence[float]],
    visits: Mapping[int, int],
    spaces: SpacesConfig = SPACES,
) -> Policy:
    """A policy uniform everywhere except the given states, with the given visits."""
    size = StateSpace(spaces).size
    p = np.full((size, N_ACTIONS), 1.0 / N_ACTIONS)
    v = np.zeros(size, dtype=np.int64)
    for s, row in probs.items():
        p[s] = np.asarray(row, dtype=np.float64) / np.sum(row)
    for s, k in visits.items():
        v[s] = k
    return Policy(level=level, probs=p, visits=v, spaces=spaces, metadata={"trainer": "test"})


def onehot(action: int) -> list[float]:
    row = [0.0] * N_ACTIONS
    row[action] = 1.0
    return row


def write_policies(directory: Path, policies: Sequence[Policy]) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    for pol in policies:
        save_policy(pol, directory / f"level-{pol.level}")
    return directory
