"""``trafficval run --seeds N``: more training seeds, each validated, the spread reported."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pandas as pd
import pytest
from support.validation import write_step_file

from trafficval.cli import main
from trafficval.config import config_from_dict
from trafficval.pipeline import ensure_trained, seed_headlines, training_seeds
from trafficval.policy import load_policy

TINY = {
    "spaces": {"lane_position": False},
    "sim": {"n_vehicles": 30, "road_length_m": 200.0},
    "train": {"levels": 1, "episodes": 3, "steps_per_episode": 12, "n_envs": 2,
              "learners_per_env": 2},
    "validate": {"models": "chosen", "min_model_visits": 0, "n_limits": [1]},
}  # fmt: skip


def test_two_seeds_give_a_seeds_table_with_two_seeds(tmp_path: Path) -> None:
    config = config_from_dict(TINY)
    seeds = training_seeds(config, 2)
    # the second seed's training first (seed_headlines reuses it): drivers in its states
    other_cfg = replace(config, train=replace(config.train, seed=seeds[1]))
    folder = tmp_path / "seeds" / f"seed-{seeds[1]}"
    policies, _ = ensure_trained(other_cfg, folder)
    visited = np.flatnonzero(load_policy(policies / "level-1").visits > 0)
    rng = np.random.default_rng(0)
    rows = [(v, int(s), int(rng.integers(0, 7))) for v in range(1, 21)
            for s in rng.choice(visited, 8)]  # fmt: skip
    write_step_file(tmp_path / "steps.parquet", rows)
    first = SimpleNamespace(headline=pd.DataFrame({
        "n_limit": [1], "set": ["all"], "model": ["level-1"], "drivers": [20],
        "compared_states": [150], "modelled_states": [90], "pooled_pct": [60.0],
    }))  # fmt: skip
    out = seed_headlines(config, tmp_path, first, 2, truth=None)
    assert out["seeds"] == seeds == [config.train.seed, config.train.seed + 1000]
    table = pd.DataFrame(out["rows"])
    assert sorted(table["seed"].unique()) == seeds
    other = table[table["seed"] == seeds[1]]
    assert {"level-0", "level-1", "uniform"} <= set(other["model"])
    assert (other["n_states"] > 0).all() and other["pct"].between(0, 100).all()
    assert (tmp_path / "seeds" / f"seed-{seeds[1]}" / "policies" / "level-1.npz").is_file()


def test_the_cli_passes_seeds_and_refuses_a_bad_count(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    seen: dict[str, Any] = {}

    def fake_run(data: Any, out: Path, config: Any, **kw: Any) -> Any:
        seen.update(kw)
        raise SystemExit(0)

    monkeypatch.setattr("trafficval.api.run", fake_run)
    data = tmp_path / "x.txt"
    data.write_text("")
    with pytest.raises(SystemExit):
        main(["run", "--data", str(data), "--out", str(tmp_path / "r"), "--seeds", "3"])
    assert seen["seeds"] == 3
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--seeds", "0"])
    assert exit_.value.code == 2 and "integer >= 1" in capsys.readouterr().err
    with pytest.raises(ValueError, match="seeds must be"):
        training_seeds(config_from_dict({}), 0)
