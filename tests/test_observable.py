"""Observable models: each level's action distribution as the data record it.

A level is simulated, recorded through the window and the measurement model and
ingested by the data's own code (trafficval/observable.py); its model of state s
is the distribution of the ingested action over its drivers' steps in s.
"""

from __future__ import annotations

import numpy as np
import pytest

from trafficval.config import load_config
from trafficval.observable import count_models, ingest_recording, observable_models, record
from trafficval.sim.level0 import level0_probs
from trafficval.spaces import N_ACTIONS

CONFIG, _ = load_config(overrides=["synth.model_envs=2", "synth.model_minutes=2"])


@pytest.fixture(scope="module")
def models():
    return observable_models({0: None}, CONFIG, seed=3)


def test_models_are_the_counts_of_the_ingested_recording(models) -> None:
    """Rebuilt from the same seed's recording, the model is its per-state frequencies."""
    rec = record({0: None}, CONFIG, envs=2, minutes=2.0, seed=3)
    steps, _ = ingest_recording(rec, CONFIG)
    m = models.models[0]
    assert m.visits.sum() == len(steps) == models.steps
    s, a = steps["state"].to_numpy(), steps["action"].to_numpy()
    top = np.bincount(s).argmax()
    want = np.bincount(a[s == top], minlength=N_ACTIONS) / (s == top).sum()
    np.testing.assert_allclose(m.probs[top], want)
    # unvisited states keep the rule's own distribution and no visits (never compared)
    unseen = m.visits == 0
    np.testing.assert_array_equal(m.probs[unseen], level0_probs(CONFIG.spaces)[unseen])
    np.testing.assert_allclose(m.probs.sum(axis=1), 1.0)


def test_the_models_record_how_they_were_made(models) -> None:
    md = models.models[0].metadata
    assert md["traffic"] == "mixture"
    assert md["synth"]["window_m"] == CONFIG.synth.window_m
    assert md["synth"]["noise"] == "ngsim"
    assert md["synth"]["seed"] == 3
    # the measurement noise and the smoothing change some classes: agreement below 1
    a = models.agreement
    assert 0.5 < a.action < 1.0 and 0.5 < a.state < 1.0
    assert models.excluded["censored_edge"] > 0


def test_the_noise_is_what_makes_recorded_and_simulated_classes_differ() -> None:
    clean, _ = load_config(
        overrides=["synth.noise='none'", "ingest.kinematics='raw'", "synth.model_envs=1",
                   "synth.model_minutes=1"]
    )  # fmt: skip
    om = observable_models({0: None}, clean, seed=4)
    assert om.agreement.action == 1.0 and om.agreement.state == 1.0


def test_previous_traffic_runs_each_level_among_the_level_below() -> None:
    from trafficval.policy import Policy
    from trafficval.spaces import StateSpace

    size = StateSpace(CONFIG.spaces).size
    maintain = np.zeros((size, N_ACTIONS))
    maintain[:, 0] = 1.0
    level1 = Policy(1, maintain, np.full(size, 100, dtype=np.int64), CONFIG.spaces)
    om = observable_models({0: None, 1: level1}, CONFIG, seed=5, traffic="previous")
    assert set(om.models) == {0, 1}
    assert om.traffic == "previous"
    # a level-1 driver that always maintains is recorded mostly as maintain
    m = om.models[1]
    seen = m.visits >= 50
    assert seen.any()
    assert float(np.average(m.probs[seen, 0], weights=m.visits[seen])) > 0.5
    with pytest.raises(ValueError, match="traffic"):
        observable_models({0: None}, CONFIG, seed=5, traffic="ring")


def test_count_models_keeps_levels_apart() -> None:
    import pandas as pd

    steps = pd.DataFrame(
        {"state": [0, 0, 0, 1], "action": [1, 1, 2, 0], "true_level": [0, 0, 1, 1]}
    )
    out = count_models(steps, [0, 1], {0: None, 1: None}, CONFIG, {})
    np.testing.assert_array_equal(out[0].visits[:2], [2, 0])
    np.testing.assert_array_equal(out[1].visits[:2], [1, 1])
    assert out[0].probs[0, 1] == 1.0 and out[1].probs[0, 2] == 1.0
