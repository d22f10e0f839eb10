"""The back-off of exported policies (trafficval.rl.backoff): properties and training."""

from __future__ import annotations

import numpy as np
import pytest

from tests.test_levelk import tiny
from trafficval.config import SpacesConfig
from trafficval.rl import levelk as lk
from trafficval.rl.backoff import backoff_policy, context_ids
from trafficval.spaces import N_ACTIONS, Action, Distance, Motion, Slot, StateSpace, legal_actions

SP = SpacesConfig(own_speed=True)  # lane position and own speed: 531,441 states


def _random_table(rng: np.random.Generator, size: int) -> tuple[np.ndarray, np.ndarray]:
    p = rng.dirichlet(np.ones(N_ACTIONS), size)
    visits = np.where(rng.random(size) < 0.02, rng.integers(1, 1000, size), 0)
    return p, visits.astype(np.int64)


def test_the_context_is_front_slot_lane_position_and_speed() -> None:
    space = StateSpace(SP)
    s = np.arange(space.size)
    d, m, lp = space.decode(s)
    ctx = context_ids(SP)
    assert np.unique(ctx).size == 9 * 3 * 3
    # one context: one front class, lane position and speed; the other slots vary
    key = np.stack([d[:, Slot.FRONT], m[:, Slot.FRONT], lp, space.decode_speed(s)], axis=1)
    first = np.flatnonzero(ctx == ctx[12345])
    assert np.all(key[first] == key[12345])
    assert np.unique(d[first, Slot.FRONT_LEFT]).size == len(Distance)
    assert first.size == space.size // 81


def test_unvisited_states_take_their_contexts_visit_weighted_policy() -> None:
    rng = np.random.default_rng(7)
    size = StateSpace(SP).size
    p, visits = _random_table(rng, size)
    out = backoff_policy(p, visits, SP, strength=50)
    np.testing.assert_allclose(out.sum(axis=1), 1.0, atol=1e-12)
    ctx = context_ids(SP)
    c = ctx[np.flatnonzero(visits)[0]]
    members = ctx == c
    want = (visits[members, None] * p[members]).sum(0) / visits[members].sum()
    never = members & (visits == 0)
    np.testing.assert_allclose(out[never], np.broadcast_to(want, (never.sum(), N_ACTIONS)))
    # a visited state moves toward the context by k / (K(s) + k)
    s = np.flatnonzero(members & (visits > 0))[0]
    lam = 50 / (visits[s] + 50)
    np.testing.assert_allclose(out[s], (1 - lam) * p[s] + lam * want, atol=1e-12)
    # the weight is in visits: a much-visited state keeps its own policy
    busy = p.copy(), visits.copy()
    busy[1][s] = 10**9
    np.testing.assert_allclose(backoff_policy(*busy, SP, strength=50)[s], p[s], atol=1e-6)


def test_strength_zero_and_unvisited_contexts_leave_the_table_as_it_was() -> None:
    rng = np.random.default_rng(8)
    size = StateSpace(SP).size
    p, visits = _random_table(rng, size)
    np.testing.assert_array_equal(backoff_policy(p, visits, SP, strength=0), p)
    ctx = context_ids(SP)
    visits[ctx == 5] = 0
    out = backoff_policy(p, visits, SP, strength=50)
    np.testing.assert_array_equal(out[ctx == 5], p[ctx == 5])


def test_an_impossible_move_stays_impossible() -> None:
    """A context shares the lane position, so what the learner never did there stays 0."""
    legal = legal_actions(SP)
    rng = np.random.default_rng(9)
    p, visits = _random_table(rng, legal.shape[0])
    p = np.where(legal, p, 0.0)
    p /= p.sum(axis=1, keepdims=True)
    out = backoff_policy(p, visits, SP, strength=500)
    assert np.all(out[~legal] == 0.0)
    _, _, lp = StateSpace(SP).decode(np.arange(legal.shape[0]))
    assert np.all(out[lp == 0, Action.MOVE_LEFT] == 0.0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"strength": -1.0}, "strength must be"), ({"strength": float("nan")}, "strength must be")],
)
def test_bad_input_is_refused(kwargs: dict[str, float], message: str) -> None:
    size = StateSpace(SP).size
    with pytest.raises(ValueError, match=message):
        backoff_policy(np.full((size, 7), 1 / 7), np.zeros(size), SP, **kwargs)
    with pytest.raises(ValueError, match="the state space"):
        backoff_policy(np.full((10, 7), 1 / 7), np.zeros(10), SP, strength=1.0)
    with pytest.raises(ValueError, match=r"probs \(S, A\) and visits \(S,\)"):
        backoff_policy(np.full((10, 7), 1 / 7), np.zeros(9), SP, strength=1.0)


def test_training_exports_the_backed_off_table_of_the_same_learning() -> None:
    plain = lk.train_level(1, {}, tiny(backoff_visits=0.0)).policy
    config = tiny(backoff_visits=20.0)
    backed = lk.train_level(1, {}, config).policy
    np.testing.assert_array_equal(plain.visits, backed.visits)  # the learning is the same
    assert plain.q is not None and backed.q is not None
    np.testing.assert_array_equal(plain.q, backed.q)
    want = backoff_policy(plain.probs, plain.visits, config.spaces, strength=20.0)
    np.testing.assert_allclose(backed.probs, want, atol=1e-12)
    # a state never met now acts like its context, no longer uniformly
    never = backed.visits == 0
    assert not np.allclose(backed.probs[never], 1.0 / N_ACTIONS)
    front = StateSpace(config.spaces).decode(np.arange(never.size))
    close_app = never & (front[0][:, Slot.FRONT] == Distance.CLOSE)
    close_app &= front[1][:, Slot.FRONT] == Motion.APPROACHING
    assert close_app.any()
