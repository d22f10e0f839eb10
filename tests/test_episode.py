"""The compiled training episode against the per-step loop through the public API."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from trafficval.config import Config, load_config
from trafficval.policy import Policy
from trafficval.rl.diagnostics import NeighbourCounter, TopStateTracker
from trafficval.rl.episode import EpisodeCounts, per_step_episode, run_episode
from trafficval.rl.jaakkola import JaakkolaLearner
from trafficval.rl.levelk import NEIGHBOUR_EVERY
from trafficval.sim.core import BatchedSim
from trafficval.sim.drivers import EXTERNAL, PolicyDriver
from trafficval.sim.level0 import Level0Driver
from trafficval.spaces import N_ACTIONS, StateSpace, legal_actions

B, N, L, STEPS = 3, 30, 2, 37  # 37 steps: several epoch closures (gamma0 = 0.9)


def _config() -> Config:
    values = {"sim": {"n_vehicles": N, "road_length_m": 200.0}, "spaces": {"lane_position": True}}
    return load_config(values=values)[0]


def _setup(config: Config) -> dict[str, Any]:
    """A mixed traffic (level-0 rule and a random policy, so both compiled driver kinds
    act) with L learners per ring, a learner, its generator and the diagnostics."""
    S = StateSpace(config.spaces).size
    probs = np.random.default_rng(3).dirichlet(np.ones(N_ACTIONS), S)
    policy = Policy(level=1, probs=probs, visits=np.ones(S, np.int64), spaces=config.spaces)
    asg = np.random.default_rng(4).integers(0, 2, (B, N))
    asg[:, :L] = EXTERNAL
    drivers = [Level0Driver(config.spaces), PolicyDriver(policy)]
    sim = BatchedSim.from_config(config, B, drivers=drivers, assignment=asg, seed=5)
    sim.spread_columns(L)
    learner = JaakkolaLearner(S, N_ACTIONS, B * L, config.learner,
                              legal=legal_actions(config.spaces))  # fmt: skip
    return {
        "sim": sim,
        "learner": learner,
        "rng": np.random.default_rng(6),
        "tracker": TopStateTracker(S, cap_visits=10),
        "neighbours": NeighbourCounter(sim, L),
        "others": np.zeros(S, dtype=np.int64),
    }


def _per_step(run: dict[str, Any], n_steps: int) -> EpisodeCounts:
    """The training loop one Python iteration per global step (the definition)."""
    counts = EpisodeCounts()
    per_step_episode(run["sim"], run["learner"], run["rng"], n_steps, tracker=run["tracker"],
                     neighbours=run["neighbours"], neighbour_every=NEIGHBOUR_EVERY,
                     counts=counts, others=run["others"])  # fmt: skip
    return counts


def _compiled(run: dict[str, Any], n_steps: int) -> EpisodeCounts:
    counts = EpisodeCounts()
    run_episode(run["sim"], run["learner"], run["rng"], n_steps, tracker=run["tracker"],
                neighbours=run["neighbours"], neighbour_every=NEIGHBOUR_EVERY,
                counts=counts, others=run["others"])  # fmt: skip
    return counts


def test_compiled_episodes_are_the_per_step_loop_to_the_bit() -> None:
    config = _config()
    ref, fast = _setup(config), _setup(config)
    for episode in range(2):
        if episode:
            for run in (ref, fast):
                run["sim"].reset()
                run["sim"].spread_columns(L)
                run["learner"].start_averaging()
        c_ref, c_fast = _per_step(ref, STEPS), _compiled(fast, STEPS)
        np.testing.assert_array_equal(c_fast.sums, c_ref.sums)
        np.testing.assert_array_equal(c_fast.neighbours, c_ref.neighbours)
        assert c_ref.neighbours[1] > 0
        for run in (ref, fast):
            run["tracker"].end_episode(run["learner"].policy, run["learner"].visits)
    sr, sf = ref["sim"], fast["sim"]
    assert sf.t == sr.t == STEPS
    for name in ("y", "v", "lane"):
        np.testing.assert_array_equal(getattr(sf, name), getattr(sr, name))
    for name in ("states", "neighbour", "distance", "motion", "gap_m", "closing_mps"):
        np.testing.assert_array_equal(getattr(sf.observation, name), getattr(sr.observation, name))
    # the streams are where the per-step path left them
    assert sf.generators[1].random() == sr.generators[1].random()
    assert fast["rng"].random() == ref["rng"].random()
    lr, lf = ref["learner"], fast["learner"]
    assert lf.t == lr.t == 2 * STEPS and lf.average_reward == lr.average_reward
    for name in ("policy", "visits_sa", "q", "v", "beta_sa", "beta_s"):
        np.testing.assert_array_equal(getattr(lf, name), getattr(lr, name))
    for a, b in zip(lf.averaged_policy, lr.averaged_policy, strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(lf.last_visited, lr.last_visited, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(fast["others"], ref["others"])
    assert ref["others"].sum() == 2 * STEPS * B * (N - L)
    visits = lr.visits.copy()
    fr = fast["tracker"].frame(visits, 1, config.spaces)
    rr = ref["tracker"].frame(visits, 1, config.spaces)
    assert len(rr) > 0
    assert fr.equals(rr)


def test_episode_needs_one_trace_per_learner() -> None:
    config = _config()
    run = _setup(config)
    S = run["learner"].n_states
    wrong = JaakkolaLearner(S, N_ACTIONS, B * L + 1, config.learner)
    with pytest.raises(ValueError, match="learners in the simulator"):
        run_episode(run["sim"], wrong, run["rng"], 3, tracker=run["tracker"],
                    neighbours=run["neighbours"], neighbour_every=5,
                    counts=EpisodeCounts())  # fmt: skip
    plain = BatchedSim.from_config(config, B, seed=1)  # no learners
    with pytest.raises(ValueError, match="same number"):
        run_episode(plain, run["learner"], run["rng"], 3, tracker=run["tracker"],
                    neighbours=run["neighbours"], neighbour_every=5,
                    counts=EpisodeCounts())  # fmt: skip
