"""The information limit: the likelihood-ratio classifier between known level models."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from trafficval.recovery import bayes_identification

S, A = 40, 7


def _models(rng: np.random.Generator, k: int, sharpness: float) -> dict[int, np.ndarray]:
    return {lv: rng.dirichlet(np.full(A, sharpness), S) for lv in range(1, k + 1)}


def _drivers(
    rng: np.random.Generator, models: dict[int, np.ndarray], n_drivers: int, n_steps: int
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Drivers drawing their actions from their level's model in random states."""
    levels = rng.choice(sorted(models), n_drivers)
    vid = np.repeat(np.arange(n_drivers), n_steps)
    states = rng.integers(0, S, vid.size)
    cdf = {k: np.cumsum(m, axis=1) for k, m in models.items()}
    u = rng.random(vid.size)
    actions = np.array(
        [min(int(np.searchsorted(cdf[levels[v]][s], x, side="right")), A - 1)
         for v, s, x in zip(vid, states, u, strict=True)]
    )  # fmt: skip
    steps = pd.DataFrame({"vehicle_id": vid, "state": states, "action": actions})
    return steps, pd.DataFrame({"vehicle_id": np.arange(n_drivers), "level": levels})


def test_the_log_likelihoods_are_the_sums_of_the_drivers_log_probabilities() -> None:
    p1 = np.full((2, A), 1 / A)
    p2 = np.tile([0.5, 0.5, 0, 0, 0, 0, 0], (2, 1))
    steps = pd.DataFrame({"vehicle_id": [7, 7, 9], "state": [0, 1, 1], "action": [1, 0, 6]})
    truth = pd.DataFrame({"vehicle_id": [7, 9], "level": [2, 1]})
    res = bayes_identification(steps, {1: p1, 2: p2}, truth, floor=1e-6)
    ll = res.log_likelihood
    assert ll.loc[7, 1] == pytest.approx(2 * np.log(1 / A))
    assert ll.loc[7, 2] == pytest.approx(2 * np.log(0.5))
    assert ll.loc[9, 2] == pytest.approx(np.log(1e-6))  # an action level 2 never takes
    assert res.identified == 1.0 and res.drivers == 2
    assert res.confusion.loc[2, 2] == 1 and res.confusion.loc[1, 1] == 1


def test_distinct_models_are_told_apart_and_equal_ones_at_chance() -> None:
    rng = np.random.default_rng(3)
    sharp = _models(rng, 3, 0.3)
    steps, truth = _drivers(rng, sharp, 150, 40)
    assert bayes_identification(steps, sharp, truth).identified > 0.95
    same = dict.fromkeys((1, 2, 3), sharp[1])
    res = bayes_identification(steps, same, truth)
    # ties go to the first level: exactly the share of level-1 drivers
    assert res.identified == pytest.approx(float(np.mean(truth["level"] == 1)))


def test_more_steps_identify_more_drivers() -> None:
    rng = np.random.default_rng(5)
    close = _models(rng, 2, 20.0)  # nearly uniform models, a weak signal per step
    shares = []
    for n in (5, 80):
        steps, truth = _drivers(np.random.default_rng(n), close, 300, n)
        shares.append(bayes_identification(steps, close, truth).identified)
    assert shares[0] < shares[1]


def test_drivers_without_a_known_level_are_left_out() -> None:
    rng = np.random.default_rng(1)
    models = _models(rng, 2, 0.5)
    steps, truth = _drivers(rng, models, 10, 20)
    res = bayes_identification(steps, models, truth.iloc[:6])
    assert res.drivers == 6 and res.confusion.to_numpy().sum() == 6


@pytest.mark.parametrize(
    "models, kw, message",
    [
        ({}, {}, "no models"),
        ({1: np.ones((S, A)) / A}, {"floor": 0.0}, "floor must be in"),
        ({1: np.ones((S, A)) / A, 2: np.ones((S + 1, A)) / A}, {}, "same shape|shape"),
        ({1: np.ones((3, A)) / A}, {}, "states must be in"),
    ],
)
def test_bad_input_is_refused(
    models: dict[int, np.ndarray], kw: dict[str, float], message: str
) -> None:
    steps = pd.DataFrame({"vehicle_id": [1], "state": [5], "action": [0]})
    truth = pd.DataFrame({"vehicle_id": [1], "level": [1]})
    with pytest.raises(ValueError, match=message):
        bayes_identification(steps, models, truth, **kw)


def test_steps_from_the_ingest_and_a_truth_file_by_vehicle_id() -> None:
    """Steps carry location/period categoricals, truth.csv only vehicle ids (read_truth's
    ``true_level`` column)."""
    rng = np.random.default_rng(2)
    models = _models(rng, 2, 0.3)
    steps, truth = _drivers(rng, models, 30, 30)
    steps = steps.assign(
        location=pd.Categorical(["us-101"] * len(steps)),
        period=pd.Categorical(["synthetic-us101"] * len(steps)),
    )
    res = bayes_identification(steps, models, truth.rename(columns={"level": "true_level"}))
    assert res.drivers == 30 and res.identified > 0.9
    assert list(res.log_likelihood.index.names) == ["location", "period", "vehicle_id"]
    with pytest.raises(ValueError, match="truth needs"):
        bayes_identification(steps, models, truth.rename(columns={"level": "lvl"}))
