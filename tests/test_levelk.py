"""The level-k loop: consistency, lower-level traffic, reproducibility, files, cache check."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pandas as pd
import pytest

import trafficval.rl.levelk as lk
from trafficval.artifacts import drop_volatile
from trafficval.config import Config, ConfigError, load_config
from trafficval.policy import load_policy, uniform_policy
from trafficval.rl.diagnostics import (
    EPISODE_COLUMNS,
    TOP_STATE_COLUMNS,
    UNIFORM_ENTROPY,
    find_diagnostics,
    read_diagnostics,
)
from trafficval.sim.core import BatchedSim
from trafficval.sim.drivers import EXTERNAL, PolicyDriver
from trafficval.sim.level0 import Level0Driver
from trafficval.spaces import N_ACTIONS, StateSpace

TINY_TRAIN = {
    "levels": 2,
    "episodes": 3,
    "steps_per_episode": 15,
    "n_envs": 2,
    "learners_per_env": 3,
    "backoff_visits": 0.0,  # the paper's table: never-visited states stay uniform
}
TINY_SIM = {"n_vehicles": 30, "road_length_m": 200.0}


def tiny(**train: Any) -> Config:
    """A config that trains in a fraction of a second (59,049 states, 6 learners)."""
    values = {
        "train": {**TINY_TRAIN, **train},
        "sim": TINY_SIM,
        "spaces": {"lane_position": False, "own_speed": False},
        "learner": {"prior_level0": 0.0},  # the method's uniform start, which the tests check
    }
    return load_config(values=values)[0]


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Config, Path, list[Path]]:
    out = tmp_path_factory.mktemp("policies")
    config = tiny()
    return config, out, lk.train_levels(config, out)


def test_level1_against_level0_is_consistent() -> None:
    config = tiny()
    res = lk.train_level(1, {}, config)
    tr = config.train
    S = StateSpace(config.spaces).size
    T = tr.n_envs * tr.learners_per_env
    pol = res.policy
    assert pol.probs.shape == (S, N_ACTIONS) and pol.visits.shape == (S,)
    np.testing.assert_allclose(pol.probs.sum(axis=1), 1.0, atol=1e-12)
    assert res.global_steps == tr.episodes * tr.steps_per_episode
    assert res.learner_steps == res.global_steps * T == int(pol.visits.sum())
    assert res.vehicle_steps == res.global_steps * tr.n_envs * config.sim.n_vehicles
    # never visited: the initial uniform policy; Q, V exactly 0 there
    never = pol.visits == 0
    np.testing.assert_array_equal(pol.probs[never], 1.0 / N_ACTIONS)
    assert pol.q is not None and pol.v is not None
    assert np.all(pol.q[never] == 0.0) and np.all(np.isfinite(pol.q))
    assert res.episodes == tr.episodes and 0.0 <= res.learner_neighbour_share <= 1.0
    meta = pol.metadata
    assert meta["trained_against"] == {"levels": [0], "mixture": False, "weights": [1.0]}
    assert meta["learner_steps"] == res.learner_steps and meta["episodes"] == tr.episodes
    assert meta["reward"] == dataclasses.asdict(config.reward)
    assert meta["learner"] == dataclasses.asdict(config.learner)
    assert meta["train"] == dataclasses.asdict(tr) and meta["seed"] == tr.seed
    assert meta["config_digest"] == lk.config_digest(config)
    # all episodes have as many learner steps: their mean is the learner's average reward
    ep = res.diagnostics.episodes
    assert ep["mean_reward"].mean() == pytest.approx(meta["average_reward"], rel=1e-12)


def test_averaging_changes_only_the_exported_probabilities() -> None:
    final = lk.train_level(1, {}, tiny(average_fraction=0.0)).policy
    mean = lk.train_level(1, {}, tiny(average_fraction=1.0, average_min_visits=0)).policy
    np.testing.assert_array_equal(final.visits, mean.visits)  # same run, same learning
    assert final.q is not None and mean.q is not None
    np.testing.assert_array_equal(final.q, mean.q)
    visited = final.visits > 0
    np.testing.assert_array_equal(final.probs[~visited], mean.probs[~visited])
    assert not np.array_equal(final.probs[visited], mean.probs[visited])
    # a state visited once, in its only step: the mean is the policy it acted by, uniform
    once = np.flatnonzero(mean.visits == 1)
    assert once.size
    np.testing.assert_allclose(mean.probs[once], 1.0 / N_ACTIONS, atol=1e-12)


def test_only_the_converged_part_of_the_policy_is_averaged() -> None:
    """With average_min_visits = m, a state's first m visits are left out of the mean."""
    final = lk.train_level(1, {}, tiny(average_fraction=0.0)).policy
    mean = lk.train_level(1, {}, tiny(average_fraction=1.0, average_min_visits=0)).policy
    m = 2  # the tiny training visits a few states up to ~10 times
    conv = lk.train_level(1, {}, tiny(average_fraction=1.0, average_min_visits=m)).policy
    np.testing.assert_array_equal(conv.visits, mean.visits)  # the learning is the same
    few = conv.visits <= m  # never averaged: the final policy
    np.testing.assert_array_equal(conv.probs[few], final.probs[few])
    many = np.flatnonzero(conv.visits > 2 * m)
    assert many.size
    # averaged over fewer, later visits: nearer the final policy than the full mean
    d_conv = np.abs(conv.probs[many] - final.probs[many]).sum()
    d_mean = np.abs(mean.probs[many] - final.probs[many]).sum()
    assert d_conv < d_mean
    with pytest.raises(ConfigError, match="average_min_visits"):
        tiny(average_min_visits=-1)


class RecordingSim(BatchedSim):
    made: ClassVar[list[tuple[list[Any], np.ndarray]]] = []

    def __init__(self, *args: Any, **kw: Any) -> None:
        super().__init__(*args, **kw)
        RecordingSim.made.append((list(self.drivers), self.assignment.copy()))


def test_level2_traffic_is_the_level1_policy(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    RecordingSim.made = []
    monkeypatch.setattr(lk, "BatchedSim", RecordingSim)
    config = tiny()
    lk.train_levels(config, tmp_path)
    (d1, a1), (d2, a2) = RecordingSim.made
    L = config.train.learners_per_env
    assert len(d1) == 1 and isinstance(d1[0], Level0Driver)
    assert len(d2) == 1 and isinstance(d2[0], PolicyDriver)
    level1 = load_policy(tmp_path / "level-1")
    np.testing.assert_array_equal(d2[0].policy.probs, level1.probs)  # the saved table
    for a in (a1, a2):
        assert np.all(a[:, :L] == EXTERNAL) and np.all(a[:, L:] == 0)


def test_mixture_traffic_has_every_lower_level_in_equal_shares(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    RecordingSim.made = []
    monkeypatch.setattr(lk, "BatchedSim", RecordingSim)
    config = tiny(levels=3, mixture=True, episodes=1)
    lk.train_levels(config, tmp_path)
    drivers, asg = RecordingSim.made[2]
    assert isinstance(drivers[0], Level0Driver)
    assert [d.level for d in drivers] == [0, 1, 2]
    others = config.sim.n_vehicles - config.train.learners_per_env  # 27 = 3 x 9
    for row in asg:
        assert np.bincount(row[row >= 0], minlength=3).tolist() == [others // 3] * 3
    meta = json.loads((tmp_path / "level-3.json").read_text())
    assert meta["trained_against"]["levels"] == [0, 1, 2] and meta["trained_against"]["mixture"]


def _files(stem: Path) -> dict[str, Any]:
    with np.load(stem.with_suffix(".npz")) as z:
        arrays = {k: z[k] for k in z.files}
    meta = drop_volatile(json.loads(stem.with_suffix(".json").read_text()))
    meta.pop("run_id")  # one fresh id per training run, by design
    diag = read_diagnostics(stem)
    assert diag is not None
    return {"arrays": arrays, "meta": meta, "episodes": diag.episodes, "top": diag.top_states}


def test_same_seed_gives_identical_policies_bit_for_bit(
    trained: tuple[Config, Path, list[Path]], tmp_path: Path
) -> None:
    config, out, _ = trained
    again = lk.train_levels(config, tmp_path / "again")
    for stem in again:
        a, b = _files(out / stem.name), _files(stem)
        assert a["arrays"].keys() == b["arrays"].keys() == {"probs", "visits", "q", "v"}
        for k in a["arrays"]:
            assert np.array_equal(a["arrays"][k], b["arrays"][k]), (stem.name, k)
        assert a["meta"] == b["meta"]
        pd.testing.assert_frame_equal(
            a["episodes"].drop(columns="wall_time_s"), b["episodes"].drop(columns="wall_time_s")
        )
        pd.testing.assert_frame_equal(a["top"], b["top"])
    reseeded = dataclasses.replace(config.train, seed=config.train.seed + 1)
    other = lk.train_level(1, {}, dataclasses.replace(config, train=reseeded))
    assert not np.array_equal(other.policy.visits, _files(out / "level-1")["arrays"]["visits"])


def test_level1_does_not_depend_on_the_number_of_levels(
    trained: tuple[Config, Path, list[Path]],
) -> None:
    config, out, _ = trained
    alone = lk.train_level(1, {}, config).policy
    np.testing.assert_array_equal(alone.probs, load_policy(out / "level-1").probs)


def test_diagnostics_files(trained: tuple[Config, Path, list[Path]]) -> None:
    config, out, stems = trained
    tr = config.train
    T = tr.n_envs * tr.learners_per_env
    assert [s.name for s in stems] == ["level-1", "level-2"]
    diags = find_diagnostics(out)
    assert [d.level for d in diags] == [1, 2]
    for d in diags:
        ep = d.episodes
        assert tuple(ep.columns) == EPISODE_COLUMNS and len(ep) == tr.episodes
        assert ep["episode"].tolist() == list(range(1, tr.episodes + 1))
        assert (ep["learner_steps"] == ep["episode"] * tr.steps_per_episode * T).all()
        assert ep["entropy_visited"].between(0, UNIFORM_ENTROPY + 1e-12).all()
        assert ep["entropy_weighted"].between(0, UNIFORM_ENTROPY + 1e-12).all()
        assert (
            ep["collision_rate"].between(0, 1).all()
            and ep["visited_states"].is_monotonic_increasing
        )
        assert ep["learner_neighbour_share"].between(0, 1).all()
        assert ep["wall_time_s"].is_monotonic_increasing
        top = d.top_states
        assert tuple(top.columns) == TOP_STATE_COLUMNS and set(top["rank"]) == {1, 2}
        visits = load_policy(out / f"level-{d.level}").visits
        top2 = np.argsort(-visits, kind="stable")[:2]  # the run's two most visited states
        assert top.groupby("rank")["state"].first().tolist() == top2.tolist()
        for _, g in top.groupby("rank"):
            assert g["visits"].iloc[0] == 0 and g["entropy"].iloc[0] == UNIFORM_ENTROPY
            assert g["source"].iloc[0] == "start" and set(g["source"]) <= {
                "start",
                "step",
                "episode",
            }
            assert g["visits"].is_monotonic_increasing and g["visits"].is_unique
            assert g["visits"].iloc[-1] == visits[g["state"].iloc[0]]
            assert g["entropy"].between(0, UNIFORM_ENTROPY).all()


def test_policy_metadata_and_cache_check(
    trained: tuple[Config, Path, list[Path]], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    config, out, _ = trained
    meta = json.loads((out / "level-2.json").read_text())
    for key in (
        "spaces",
        "reward",
        "learner",
        "train",
        "sim",
        "seed",
        "episodes",
        "learner_steps",
        "vehicle_steps",
        "wall_time_s",
        "trafficval_version",
        "config_digest",
        "learner_neighbour_share",
        "final_mean_reward",
    ):
        assert key in meta, key
    assert meta["level"] == 2 and meta["trained_against"]["levels"] == [1]
    assert lk.policies_match(out, config) and lk.policy_mismatch(out, config) is None

    def changed(section: str, **kw: Any) -> Config:
        new = dataclasses.replace(getattr(config, section), **kw)
        return dataclasses.replace(config, **{section: new})

    assert "learner.epsilon = 0.02, not 0.05" in str(
        lk.policy_mismatch(out, changed("learner", epsilon=0.05))
    )
    assert "train.seed = 2019, not 1" in str(lk.policy_mismatch(out, changed("train", seed=1)))
    assert not lk.policies_match(out, changed("reward", w_collision=10.0))
    assert not lk.policies_match(out, changed("train", levels=1))  # one run = one set of levels
    (out / "level-2.json").rename(out / "level-2.json.bak")
    try:
        assert "level-2: policy missing" in str(lk.policy_mismatch(out, config))
    finally:
        (out / "level-2.json.bak").rename(out / "level-2.json")
    assert not lk.policies_match(tmp_path / "nowhere", config)
    monkeypatch.setattr(lk, "__version__", "9.9.9")
    assert "made by trafficval" in str(lk.policy_mismatch(out, config))


def test_a_new_run_removes_the_files_of_the_previous_one(tmp_path: Path) -> None:
    lk.train_levels(tiny(levels=2, episodes=1), tmp_path)
    foreign = tmp_path / "level-9.json"
    foreign.write_text("{}")
    (tmp_path / "training-reward.png").write_bytes(b"old")
    lk.train_levels(tiny(levels=1, episodes=1), tmp_path)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == [
        "level-1.diagnostics.csv",
        "level-1.json",
        "level-1.npz",
        "level-1.top-states.csv",
        "level-9.json",  # not ours: kept
    ]


def test_level0_is_saved_with_its_visits_in_the_level1_traffic(tmp_path: Path) -> None:
    config = tiny(levels=1, save_level0=True)
    stems = lk.train_levels(config, tmp_path)
    assert [s.name for s in stems] == ["level-0", "level-1"]
    p0 = load_policy(tmp_path / "level-0")
    tr = config.train
    others = config.sim.n_vehicles - tr.learners_per_env
    assert (
        p0.level == 0 and p0.visits.sum() == tr.episodes * tr.steps_per_episode * tr.n_envs * others
    )
    assert set(np.unique(p0.probs)) == {0.0, 1.0}
    assert lk.policies_match(tmp_path, config)


@pytest.mark.parametrize(
    ("train", "sim", "message"),
    [
        ({"learners_per_env": 30}, {}, "train.learners_per_env = 30 must be < sim.n_vehicles"),
        ({"n_envs": 4000}, {}, "learner traces need"),
    ],
)
def test_settings_that_do_not_fit_together(
    train: dict[str, Any], sim: dict[str, Any], message: str
) -> None:
    with pytest.raises(ConfigError, match=message):
        lk.check_training(tiny(**train))


def test_learning_beats_the_uniform_policy_against_level0() -> None:
    """After a short training, level-1 earns more than uniform-random driving among level-0.

    The uniform policy changes lanes 2/7 of the time (E = -1 each, x w_e = 10) and
    brakes/accelerates hard 2/7 of the time: its effort term alone costs 5 per step,
    and its random lane changes cause collisions (-1000). A learner needs only to
    learn "maintain/accelerate, do not change lanes" in the frequent states to gain
    tens of reward units per step. The margin is 10 standard errors of the difference
    (per-ring means of 8 independent rings, both evaluated on the same seeds), so a
    pass is not luck and a fail means learning did not happen.
    """
    values: dict[str, dict[str, Any]] = {
        "train": {
            "levels": 1,
            "episodes": 20,
            "steps_per_episode": 100,
            "n_envs": 4,
            "learners_per_env": 8,
        },
        # the method as published: the paper's state, the uniform start, the speed term
        # of the docstring's arithmetic (w_speed 16 adds noise to the per-ring means)
        "spaces": {"lane_position": False, "own_speed": False},
        "learner": {"prior_level0": 0.0},
        "reward": {"w_speed": 4.0},
    }
    config = load_config(values=values)[0]
    policy = lk.train_level(1, {}, config).policy
    trained, se_t = lk.evaluate_policy(policy, config, n_envs=8, steps=200, seed=11)
    uniform, se_u = lk.evaluate_policy(
        uniform_policy(config.spaces), config, n_envs=8, steps=200, seed=11
    )
    margin = 10.0 * math.hypot(se_t, se_u)
    assert trained > uniform + margin, (trained, uniform, margin)
