"""The recovery proof: synthetic drivers from known policies are recognised by the pipeline.

Known policies (level-0 rule, three level-k tables drawn at random), synthetic
traffic from a known mixture of them, then the whole path a user runs on real
data: NGSIM export -> ingest -> decision steps -> exact discrete KS -> results.
With the exact test at alpha = 0.05 and n_limit = 5 (issue 5):

* the generating policy is accepted in >= 90% of compared states (a valid test
  accepts about 95%; less means the pipeline distorts states or actions);
* the uniform baseline is rejected clearly more often than the generating policy;
* for most drivers the best-accepted level is the true one.

The random tables are Dirichlet draws leaning to maintain, with no mass on a lane
change off the road (a blocked change is recorded as "maintain" by any data
classifier: a property of the physics, not of the pipeline).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from trafficval.config import load_config
from trafficval.dataset import build_steps, write_steps
from trafficval.policy import Policy, save_policy
from trafficval.recovery import ACCEPTANCE_TARGET, recovery
from trafficval.sim.level0 import level0_policy
from trafficval.spaces import Action, LanePosition, StateSpace
from trafficval.synth import load_level_policies, synthesize
from trafficval.validate import validate_files, write_results

CONFIG, _ = load_config(overrides=["validate.method='exact'", "validate.alpha=0.05"])


def known_policies(directory: Path, seed: int) -> None:
    space = StateSpace(CONFIG.spaces)
    _, _, lane_pos = space.decode(np.arange(space.size))
    rng = np.random.default_rng(seed)
    lean = np.array([2.0, 1.0, 1.0, 0.3, 0.3, 0.1, 0.1])  # maintain most, lane changes rare
    for level in (1, 2, 3):
        probs = rng.dirichlet(lean, size=space.size)
        probs[lane_pos == LanePosition.LEFTMOST, Action.MOVE_LEFT] = 0.0
        probs[lane_pos == LanePosition.RIGHTMOST, Action.MOVE_RIGHT] = 0.0
        probs /= probs.sum(axis=1, keepdims=True)
        visits = np.full(space.size, 1000, dtype=np.int64)  # trusted everywhere
        save_policy(Policy(level, probs, visits, CONFIG.spaces), directory / f"level-{level}")
    save_policy(level0_policy(CONFIG.spaces), directory / "level-0")


def pipeline(out: Path, seed: int = 11, minutes: float = 4.0) -> tuple[pd.DataFrame, Path]:
    pol_dir = out / "policies"
    known_policies(pol_dir, seed)
    policies = load_level_policies(pol_dir, [0, 1, 2, 3], CONFIG)
    syn = synthesize(out, policies, CONFIG, minutes=minutes, envs=2, seed=seed)
    steps, meta, _ = build_steps([syn.trajectories], CONFIG, use_cache=False)
    write_steps(steps, meta, out / "steps.parquet")
    v = validate_files(out / "steps.parquet", pol_dir, CONFIG.validate, truth_path=syn.truth)
    write_results(v, out / "results.parquet")
    return v.results, syn.trajectories


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[pd.DataFrame, Path]:
    return pipeline(tmp_path_factory.mktemp("recovery"))


def test_generating_policy_is_accepted(run) -> None:
    rec = recovery(run[0], n_limit=5)
    assert rec.compared_states > 150
    assert rec.acceptance >= ACCEPTANCE_TARGET
    # every level on its own too, level-0 (the rule) included
    assert (rec.acceptance_by_level["accepted"] >= 0.85).all()
    assert set(rec.acceptance_by_level.index) == {0, 1, 2, 3}


def test_uniform_baseline_is_rejected_clearly_more_often(run) -> None:
    rec = recovery(run[0], n_limit=5)
    assert rec.uniform_rejection > 0.5
    assert rec.uniform_rejection > 5 * rec.true_rejection


def test_most_drivers_are_identified(run) -> None:
    rec = recovery(run[0], n_limit=5)
    assert rec.drivers > 100
    assert rec.identified > 0.6
    # the diagonal dominates every row of the confusion matrix
    conf = rec.confusion.to_numpy()
    assert (np.diag(conf) >= conf.max(axis=1)).all()


def test_same_data_config_and_seed_give_bit_identical_results(tmp_path: Path, run) -> None:
    again, traj = pipeline(tmp_path, minutes=4.0)
    first, traj0 = run
    assert hashlib.sha256(traj.read_bytes()).digest() == hashlib.sha256(traj0.read_bytes()).digest()
    h = [pd.util.hash_pandas_object(r, index=False).to_numpy() for r in (first, again)]
    assert np.array_equal(h[0], h[1])


def test_the_report_shows_the_recovery(run) -> None:
    from trafficval.report import write_report

    out = run[1].parent
    files = write_report(out / "results.parquet", out / "report", steps_path=out / "steps.parquet")
    text = files.markdown.read_text()
    assert "Recovery of known drivers (synthetic data)" in text
    assert "This meets the recovery criteria" in text
    assert (out / "report" / "recovery_confusion.csv").is_file()
    assert any(p.name == "recovery_confusion_n5.png" for p in files.figures)
