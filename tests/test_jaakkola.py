"""Tests of :mod:`trafficval.rl.jaakkola`: lazy == dense, a POMDP, validation, sampling.

References
----------
.. [1] T. Jaakkola, S. P. Singh and M. I. Jordan, "Reinforcement learning algorithm for
   partially observable Markov decision problems", NIPS 7, 1995, pp. 345-352.
.. [2] S. P. Singh, T. Jaakkola and M. I. Jordan, "Learning without state-estimation in
   partially observable Markovian decision processes", ICML 1994, pp. 284-292.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from trafficval.config import ConfigError, LearnerConfig
from trafficval.rl.jaakkola import JaakkolaLearner


class DenseJaakkola:
    """Literal O(|S||A|)-per-step reference: every pair and state updated at every step.

    Same multi-trace semantics as :class:`JaakkolaLearner` (module docstring, steps 1-5); with
    B = 1 these are exactly the equations of the design / Jaakkola, Singh & Jordan (1994).
    """

    def __init__(
        self,
        n_states: int,
        n_actions: int,
        n_traces: int,
        config: LearnerConfig,
        legal: NDArray[np.bool_] | None = None,
    ) -> None:
        S, A, B = n_states, n_actions, n_traces
        self.legal = np.ones((S, A), dtype=bool) if legal is None else legal
        self.S, self.A, self.B = S, A, B
        self.config = config
        self.q = np.zeros((S, A))
        self.v = np.zeros(S)
        self.beta_sa = np.zeros((B, S, A))
        self.beta_s = np.zeros((B, S))
        self.k_sa = np.zeros((S, A), dtype=np.int64)
        self.k_s = np.zeros(S, dtype=np.int64)
        self.pi = self.legal / self.legal.sum(axis=1, keepdims=True)
        self.rsum = 0.0
        self.nr = 0
        self.t = 0

    @property
    def average_reward(self) -> float:
        return self.rsum / self.nr if self.nr else 0.0

    def observe(self, s: NDArray[np.int64], a: NDArray[np.int64], r: NDArray[np.float64]) -> None:
        B = self.B
        self.t += 1
        gamma = self.config.gamma(self.t)
        # 1. average reward, the B new rewards included
        self.rsum += float(r.sum())
        self.nr += B
        R = self.rsum / self.nr
        delta = r - R
        # 2. counts
        chi_sa = np.zeros((B, self.S, self.A))
        chi_sa[np.arange(B), s, a] = 1.0
        chi_s = np.zeros((B, self.S))
        chi_s[np.arange(B), s] = 1.0
        self.k_sa += chi_sa.sum(axis=0).astype(np.int64)
        self.k_s += chi_s.sum(axis=0).astype(np.int64)
        c_sa = chi_sa / np.maximum(self.k_sa, 1)[None]  # chi = 0 wherever K = 0
        c_s = chi_s / np.maximum(self.k_s, 1)[None]
        # 3. every trace, every pair and state
        self.beta_sa = (1.0 - c_sa) * gamma * self.beta_sa + c_sa
        self.beta_s = (1.0 - c_s) * gamma * self.beta_s + c_s
        # 4. values
        self.q = (1.0 - c_sa.sum(axis=0)) * self.q + np.einsum("bsa,b->sa", self.beta_sa, delta)
        self.v = (1.0 - c_s.sum(axis=0)) * self.v + np.einsum("bs,b->s", self.beta_s, delta)
        # 5. policy at each distinct visited state
        eps, tol = self.config.epsilon, self.config.tie_tolerance
        for st in np.unique(s):
            qs = np.where(self.legal[st], self.q[st], -np.inf)
            mx = qs.max()
            ties = self.legal[st] & (qs >= mx - tol * max(1.0, abs(mx)))
            greedy = ties / ties.sum()
            self.pi[st] = (1.0 - eps) * self.pi[st] + eps * greedy


def assert_same(lazy: JaakkolaLearner, dense: DenseJaakkola, atol: float = 1e-9) -> None:
    lazy.materialize()
    assert lazy.t == dense.t
    np.testing.assert_array_equal(lazy.visits_sa, dense.k_sa)
    np.testing.assert_array_equal(lazy.visits, dense.k_s)
    assert lazy.average_reward == pytest.approx(dense.average_reward, abs=atol)
    np.testing.assert_allclose(lazy.q, dense.q, rtol=0, atol=atol)
    np.testing.assert_allclose(lazy.v, dense.v, rtol=0, atol=atol)
    np.testing.assert_allclose(lazy.beta_sa, dense.beta_sa, rtol=0, atol=atol)
    np.testing.assert_allclose(lazy.beta_s, dense.beta_s, rtol=0, atol=atol)
    np.testing.assert_allclose(lazy.policy, dense.pi, rtol=0, atol=atol)


# (S, A, B, steps, gamma0, tau, epsilon, rebase_threshold, mid-run materialise checkpoints)
CASES = [
    (3, 2, 1, 300, 0.9, 50.0, 0.05, 0.5, (100, 200)),
    (7, 3, 1, 1000, 0.8, 200.0, 0.02, 0.5, ()),
    (3, 3, 3, 500, 0.9, 100.0, 0.1, 1e-3, (1, 2, 250)),
    (7, 2, 3, 2000, 0.7, 500.0, 0.03, 0.5, (1000,)),
    (7, 3, 3, 1500, 0.95, 1e4, 0.5, 0.9, ()),
    # small constant γ: G = 0.5^2000 ≈ 1e-602, epochs close every 1-2 steps, P underflows
    (3, 2, 3, 2000, 0.5, math.inf, 0.05, 0.5, ()),
    (7, 3, 1, 2000, 0.5, math.inf, 0.05, 1e-3, (700,)),
    (7, 3, 3, 50, 0.6, 10.0, 1.0, 0.5, ()),  # ε = 1: policy jumps to greedy
    (3, 2, 3, 200, 0.9, 50.0, 0.0, 0.5, ()),  # ε = 0: policy stays uniform
]


@pytest.mark.parametrize("case", CASES)
def test_lazy_equals_dense_given_sequences(case: tuple[Any, ...]) -> None:
    S, A, B, n, g0, tau, eps, theta, checkpoints = case
    cfg = LearnerConfig(gamma0=g0, gamma_tau_steps=tau, epsilon=eps)
    lazy = JaakkolaLearner(S, A, B, cfg, rebase_threshold=theta)
    dense = DenseJaakkola(S, A, B, cfg)
    rng = np.random.default_rng(S * 1000 + A * 100 + B * 10 + n)
    for t in range(1, n + 1):
        s = rng.integers(0, S, size=B)
        a = rng.integers(0, A, size=B)
        if B > 1 and t % 5 == 0:  # force repeated pairs within one step
            s[1:] = s[0]
            a[1:] = a[0]
        r = rng.normal(0.5, 1.0, size=B)
        lazy.observe(s, a, r)
        dense.observe(s, a, r)
        if t in checkpoints:
            assert_same(lazy, dense)
    assert_same(lazy, dense)


@pytest.mark.parametrize(
    ("S", "A", "B", "theta"), [(3, 2, 1, 0.5), (7, 3, 3, 0.5), (7, 2, 3, 1e-3)]
)
def test_lazy_equals_dense_own_policy(S: int, A: int, B: int, theta: float) -> None:
    """Actions drawn from the learner's own (evolving) policy; rewards favour some pairs."""
    cfg = LearnerConfig(gamma0=0.85, gamma_tau_steps=300.0, epsilon=0.05)
    lazy = JaakkolaLearner(S, A, B, cfg, rebase_threshold=theta)
    dense = DenseJaakkola(S, A, B, cfg)
    rng = np.random.default_rng(7 + S + B)
    mean_r = rng.normal(size=(S, A))
    s = rng.integers(0, S, size=B)
    for _ in range(1500):
        a = lazy.act(s, rng)
        r = mean_r[s, a] + 0.3 * rng.normal(size=B)
        lazy.observe(s, a, r)
        dense.observe(s, a, r)
        np.testing.assert_allclose(lazy.policy, dense.pi, rtol=0, atol=1e-9)
        s = (s + a + rng.integers(0, 2, size=B)) % S  # a little dynamics
    assert_same(lazy, dense)
    assert lazy.policy_entropy() < math.log(A)  # the policy did move


def test_lazy_equals_dense_stale_state_across_underflow() -> None:
    """A state untouched while G underflows many times over, then visited again."""
    cfg = LearnerConfig(gamma0=0.5, gamma_tau_steps=math.inf, epsilon=0.1)
    lazy = JaakkolaLearner(4, 2, 2, cfg, rebase_threshold=0.5)
    dense = DenseJaakkola(4, 2, 2, cfg)
    rng = np.random.default_rng(3)
    seq = [np.array([0, 3])] + [rng.integers(1, 3, size=2) for _ in range(1500)]
    seq += [np.array([0, 0]), np.array([3, 1])]
    for s in seq:
        a = rng.integers(0, 2, size=2)
        r = rng.normal(size=2)
        lazy.observe(s, a, r)
        dense.observe(s, a, r)
    # white-box: the P of the first epochs has underflowed to 0 (frozen epochs exercised)
    assert lazy._lo > 0
    assert_same(lazy, dense)


def test_lazy_equals_dense_large_rewards() -> None:
    """Traffic-like reward scale (collision weight 1000) and γ near 1: relative agreement."""
    cfg = LearnerConfig(gamma0=0.99, gamma_tau_steps=1e3, epsilon=0.02)
    S, A, B = 5, 3, 4
    lazy = JaakkolaLearner(S, A, B, cfg)
    dense = DenseJaakkola(S, A, B, cfg)
    rng = np.random.default_rng(11)
    for _ in range(1000):
        s = rng.integers(0, S, size=B)
        a = rng.integers(0, A, size=B)
        r = rng.normal(-10.0, 5.0, size=B) - 1000.0 * (rng.random(B) < 0.01)
        lazy.observe(s, a, r)
        dense.observe(s, a, r)
    scale = float(np.abs(dense.q).max())
    assert scale > 100.0
    assert_same(lazy, dense, atol=1e-12 * scale * 1e3)


def test_first_steps_by_hand() -> None:
    """B = 1, γ = 0.5 constant: the design's equations worked out on paper."""
    cfg = LearnerConfig(gamma0=0.5, gamma_tau_steps=math.inf, epsilon=0.5)
    lz = JaakkolaLearner(2, 2, 1, cfg)
    lz.observe(np.array([0]), np.array([0]), np.array([1.0]))
    # R = 1, δ = 0: only the visited traces become 1, K = 1; greedy ties (Q all 0)
    np.testing.assert_array_equal(lz.q, 0.0)
    assert lz.beta_sa[0].tolist() == [[1.0, 0.0], [0.0, 0.0]]
    assert lz.beta_s[0].tolist() == [1.0, 0.0]
    np.testing.assert_array_equal(lz.policy, 0.5)
    lz.observe(np.array([0]), np.array([1]), np.array([0.0]))
    # R = 0.5, δ = −0.5. β(0,0) = 0.5·1 = 0.5, β(0,1) = 1, β(0) = (1 − 1/2)·0.5·1 + 1/2 = 0.75
    # Q(0,0) = 0 + 0.5·(−0.5) = −0.25, Q(0,1) = 0·0 + 1·(−0.5) = −0.5, V(0) = 0.75·(−0.5)
    assert lz.average_reward == 0.5
    assert lz.beta_sa[0, 0].tolist() == [0.5, 1.0]
    assert lz.beta_s[0, 0] == 0.75
    assert lz.q[0].tolist() == [-0.25, -0.5]
    assert lz.v[0] == -0.375
    assert lz.visits.tolist() == [2, 0]
    assert lz.visits_sa.tolist() == [[1, 1], [0, 0]]
    # greedy = action 0: π(·|0) = 0.5·(0.5, 0.5) + 0.5·(1, 0)
    assert lz.policy[0].tolist() == [0.75, 0.25]
    assert lz.policy[1].tolist() == [0.5, 0.5]  # unvisited state: untouched


# ---------------------------------------------------------------------------------- POMDP
# Two hidden states h1, h2 emit the same observation o (one learner state); actions 0 and 1.
#   h1: action 0 → reward +1, move to h2;   action 1 → reward 0, stay in h1.
#   h2: action 1 → reward +1, move to h1;   action 0 → reward −2, stay in h2.
# A memoryless policy is p = π(0|o). Flows balance, π1·p = π2·(1 − p), so the stationary
# distribution is (π1, π2) = (1 − p, p) and the average reward is
#   ρ(p) = (1 − p)·[p·1 + (1 − p)·0] + p·[(1 − p)·1 + p·(−2)] = 2p(1 − p) − 2p² = 2p − 4p².
# Deterministic policies: ρ(0) = 0 (stuck in h1 with reward 0), ρ(1) = −2 (stuck in h2).
# ρ'(p) = 2 − 8p = 0 gives the optimal stochastic policy p* = 1/4 with ρ(p*) = 1/4 > 0.
P_STAR = 0.25
RHO_STAR = 0.25


def test_pomdp_aliased_states_stochastic_optimum() -> None:
    """The policy at the aliased observation settles around the stochastic optimum p* = 1/4.

    The learner's Q(o,a) averages the returns of *all* K(o,a) visits (weights 1/K), so it lags
    the policy and the instantaneous π(0|o) keeps oscillating around p*, with an amplitude that
    shrinks with ε (≈ ±0.12 for ε = 0.002, B = 16); its time average converges to p*. Over 20
    seeds (8,000 global steps, B = 16, ε = 0.002) the mean of π(0|o) over the second half was
    within 0.017 of p*, the final value within 0.11 and the time-average over the last
    quarter stayed in [0.10, 0.42] at all times; the tolerances below are ~2x those spreads.
    """
    B, n = 16, 8000
    cfg = LearnerConfig(gamma0=0.9, gamma_tau_steps=1000.0, epsilon=0.002)
    learner = JaakkolaLearner(1, 2, B, cfg)
    rng = np.random.default_rng(2024)
    hidden = rng.integers(0, 2, size=B)  # 0 = h1, 1 = h2
    obs = np.zeros(B, dtype=np.int64)
    p_hist = np.empty(n)
    r_late = 0.0
    for t in range(n):
        a = learner.act(obs, rng)
        in_h1 = hidden == 0
        r = np.where(in_h1, np.where(a == 0, 1.0, 0.0), np.where(a == 1, 1.0, -2.0))
        hidden = np.where(in_h1, np.where(a == 0, 1, 0), np.where(a == 1, 0, 1))
        learner.observe(obs, a, r)
        p_hist[t] = learner.policy[0, 0]
        if t >= n // 2:
            r_late += float(r.mean())
    r_late /= n - n // 2
    assert abs(p_hist[n // 2 :].mean() - P_STAR) < 0.04
    assert abs(p_hist[-1] - P_STAR) < 0.2
    late = p_hist[3 * n // 4 :]
    assert 0.03 < late.min() and late.max() < 0.5  # stays stochastic, never deterministic
    # ρ(p) ≥ ρ* − 4·0.15² ≈ 0.16 on the oscillation; best deterministic policy gets 0
    assert r_late > 0.1
    assert r_late < RHO_STAR + 0.05


# ------------------------------------------------------------------------ configuration
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"gamma0": 0.0}, "learner.gamma0 must be in (0, 1), got 0.0"),
        ({"gamma0": 1.0}, "learner.gamma0 must be in (0, 1), got 1.0"),
        ({"gamma0": float("nan")}, "learner.gamma0 must be in (0, 1), got nan"),
        ({"gamma0": "0.9"}, "learner.gamma0 must be in (0, 1), got '0.9'"),
        ({"gamma_tau_steps": 0.0}, "learner.gamma_tau_steps must be > 0"),
        ({"gamma_tau_steps": -5}, "learner.gamma_tau_steps must be > 0"),
        ({"gamma_tau_steps": float("nan")}, "learner.gamma_tau_steps must be > 0"),
        ({"epsilon": 1.5}, "learner.epsilon must be in [0, 1], got 1.5"),
        ({"epsilon": -0.1}, "learner.epsilon must be in [0, 1], got -0.1"),
        ({"epsilon": True}, "learner.epsilon must be in [0, 1], got True"),
        ({"tie_tolerance": -1e-9}, "learner.tie_tolerance must be finite and >= 0"),
        ({"tie_tolerance": math.inf}, "learner.tie_tolerance must be finite and >= 0"),
    ],
)
def test_config_validation(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        LearnerConfig(**kwargs)


def test_config_defaults_and_schedule() -> None:
    cfg = LearnerConfig()
    assert (cfg.gamma0, cfg.gamma_tau_steps, cfg.epsilon, cfg.tie_tolerance) == (
        0.9,
        10_000.0,
        0.02,
        1e-12,
    )
    assert cfg.gamma(1) == 0.9
    g = [cfg.gamma(t) for t in (1, 10**4, 10**5, 10**6, 10**9)]
    assert bool(np.all(np.diff(g) > 0))
    assert 0.998 < cfg.gamma(10**6) < 0.9995
    assert LearnerConfig(gamma_tau_steps=math.inf).gamma(10**6) == 0.9
    LearnerConfig(epsilon=0.0)
    LearnerConfig(epsilon=1, gamma0=0.5)  # ints accepted
    LearnerConfig(epsilon=np.float32(0.5), gamma0=np.float64(0.5))  # numpy scalars too


def test_learner_argument_validation() -> None:
    with pytest.raises(ValueError, match="n_states must be an integer >= 1, got 0"):
        JaakkolaLearner(0, 2, 1)
    with pytest.raises(ValueError, match="n_traces must be an integer >= 1"):
        JaakkolaLearner(3, 2, 1.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=re.escape("rebase_threshold must be in (0, 1)")):
        JaakkolaLearner(3, 2, 1, rebase_threshold=1.0)
    lz = JaakkolaLearner(3, 2, 2)
    ok_s, ok_a, ok_r = np.array([0, 1]), np.array([1, 0]), np.array([0.0, 1.0])
    with pytest.raises(ValueError, match=re.escape("must have shape (2,)")):
        lz.observe(np.array([0]), ok_a, ok_r)
    with pytest.raises(ValueError, match=re.escape("states must be in [0, 3)")):
        lz.observe(np.array([0, 3]), ok_a, ok_r)
    with pytest.raises(ValueError, match=re.escape("actions must be in [0, 2)")):
        lz.observe(ok_s, np.array([0, -1]), ok_r)
    with pytest.raises(ValueError, match="rewards must be finite"):
        lz.observe(ok_s, ok_a, np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match="integer arrays"):
        lz.observe(ok_s.astype(float), ok_a, ok_r)
    with pytest.raises(ValueError, match=re.escape("states must be in [0, 3)")):
        lz.act(np.array([-1]), np.random.default_rng(0))
    assert lz.t == 0  # nothing was applied


# ------------------------------------------------------------------------------- acting
def test_act_samples_from_policy() -> None:
    """Chi-square check of act() against π at a non-uniform, learned policy (A = 3, df = 2)."""
    cfg = LearnerConfig(gamma0=0.5, gamma_tau_steps=math.inf, epsilon=0.3)
    lz = JaakkolaLearner(2, 3, 1, cfg)
    for a, r in [(0, 1.0), (1, 0.0), (2, -1.0), (0, 2.0), (1, 0.5)]:
        lz.observe(np.array([0]), np.array([a]), np.array([r]))
    p = lz.policy[0].copy()
    assert p.min() < 0.25 and p.max() > 0.4  # clearly non-uniform
    rng = np.random.default_rng(12345)
    n = 60_000
    states = np.zeros(n, dtype=np.int64)
    states[::3] = 1  # a batch mixing two states; state 1 is still uniform
    acts = lz.act(states, rng)
    assert acts.dtype == np.int64 and acts.shape == (n,)
    for st, probs in ((0, p), (1, np.full(3, 1 / 3))):
        counts = np.bincount(acts[states == st], minlength=3)
        m = counts.sum()
        chi2 = float((((counts - m * probs) ** 2) / (m * probs)).sum())
        # df = 2: P(χ² > x) = exp(−x/2), so the 0.999 quantile is 2·ln 1000 ≈ 13.8
        assert chi2 < 2 * math.log(1000), (st, counts, m * probs)
    # reproducible with the same seed; never draws zero-probability actions
    np.testing.assert_array_equal(acts, lz.act(states, np.random.default_rng(12345)))
    greedy = JaakkolaLearner(1, 4, 1, LearnerConfig(epsilon=1.0))
    greedy.observe(np.array([0]), np.array([2]), np.array([1.0]))
    greedy.observe(np.array([0]), np.array([2]), np.array([3.0]))
    assert greedy.policy[0].tolist() == [0.0, 0.0, 1.0, 0.0]
    drawn = greedy.act(np.zeros(5000, dtype=np.int64), rng)
    assert set(np.unique(drawn).tolist()) == {2}
    assert lz.act(np.zeros(0, dtype=np.int64), rng).shape == (0,)


def test_policy_entropy_and_readonly_views() -> None:
    lz = JaakkolaLearner(4, 3, 2, LearnerConfig(epsilon=1.0))
    assert lz.policy_entropy() == pytest.approx(math.log(3))
    lz.observe(np.array([1, 1]), np.array([0, 0]), np.array([2.0, 2.0]))
    lz.observe(np.array([1, 2]), np.array([0, 1]), np.array([4.0, 0.0]))
    # state 1: a0 has the only positive Q -> greedy, entropy 0; state 2: a1 got δ < 0, the
    # other two tie at Q = 0 -> π = (1/2, 0, 1/2), entropy ln 2
    assert lz.policy[1].tolist() == [1.0, 0.0, 0.0]
    assert lz.policy[2].tolist() == [0.5, 0.0, 0.5]
    assert lz.policy_entropy() == pytest.approx(math.log(2) / 2)
    assert lz.policy_entropy([0, 1]) == pytest.approx(math.log(3) / 2)
    assert math.isnan(lz.policy_entropy([]))
    for arr in (lz.q, lz.v, lz.beta_sa, lz.beta_s, lz.policy, lz.visits, lz.visits_sa):
        assert not arr.flags.writeable
    assert lz.beta_sa.shape == (2, 4, 3) and lz.beta_s.shape == (2, 4)
    assert lz.q.shape == (4, 3) and lz.v.shape == (4,)


def test_a_legal_mask_keeps_illegal_actions_at_zero_and_matches_the_dense_update() -> None:
    rng = np.random.default_rng(12)
    S, A, B = 6, 4, 3
    legal = rng.random((S, A)) < 0.7
    legal[np.arange(S), rng.integers(0, A, S)] = True  # at least one legal action per state
    cfg = LearnerConfig(gamma0=0.8, gamma_tau_steps=50.0, epsilon=0.1)
    lazy = JaakkolaLearner(S, A, B, cfg, legal=legal)
    dense = DenseJaakkola(S, A, B, cfg, legal=legal)
    np.testing.assert_allclose(lazy.policy, dense.pi)
    for _ in range(400):
        s = rng.integers(0, S, B)
        a = lazy.act(s, rng)
        assert legal[s, a].all()
        r = rng.normal(size=B) + (a == 0)
        lazy.observe(s, a, r)
        dense.observe(s, a, r)
    assert_same(lazy, dense)
    assert (lazy.policy[~legal] == 0).all()
    np.testing.assert_allclose(lazy.policy.sum(axis=1), 1.0)
    with pytest.raises(ValueError, match="legal action in every state"):
        JaakkolaLearner(2, 2, 1, cfg, legal=np.array([[True, False], [False, False]]))


def test_an_initial_policy_is_the_start_and_the_update_is_unchanged() -> None:
    """``initial`` only replaces the uniform start: the dense update from that start gives
    the same tables (the update does not assume a uniform π)."""
    rng = np.random.default_rng(5)
    S, A, B = 5, 4, 2
    init = rng.dirichlet(np.ones(A), size=S)
    cfg = LearnerConfig(gamma0=0.8, gamma_tau_steps=50.0, epsilon=0.1)
    lazy = JaakkolaLearner(S, A, B, cfg, initial=init)
    dense = DenseJaakkola(S, A, B, cfg)
    dense.pi = init.copy()
    np.testing.assert_array_equal(lazy.policy, init)
    for _ in range(300):
        s = rng.integers(0, S, B)
        a = lazy.act(s, rng)
        r = rng.normal(size=B) + (a == 1)
        lazy.observe(s, a, r)
        dense.observe(s, a, r)
    assert_same(lazy, dense)
    with pytest.raises(ValueError, match="initial"):
        JaakkolaLearner(S, A, B, cfg, initial=init[:, :2])
    with pytest.raises(ValueError, match="illegal"):
        legal = np.ones((S, A), dtype=bool)
        legal[0, 0] = False
        JaakkolaLearner(S, A, B, cfg, legal=legal, initial=np.full((S, A), 1 / A))


def test_prior_level0_mixes_the_rule_into_the_start() -> None:
    from trafficval.config import Config, ConfigError, SpacesConfig
    from trafficval.rl.levelk import initial_policy
    from trafficval.sim.level0 import level0_table
    from trafficval.spaces import legal_actions

    sp = SpacesConfig()
    legal = legal_actions(sp)
    method = Config(learner=LearnerConfig(prior_level0=0.0))
    assert initial_policy(method, legal) is None  # the method's uniform start
    cfg = Config(learner=LearnerConfig(prior_level0=0.5))
    init = initial_policy(cfg, legal)
    assert init is not None
    np.testing.assert_allclose(init.sum(axis=1), 1.0)
    assert (init[~legal] == 0).all()
    rule = level0_table(sp)
    rows = np.arange(rule.size)
    uniform = 1.0 / legal.sum(axis=1)
    np.testing.assert_allclose(init[rows, rule], 0.5 + 0.5 * uniform)
    with pytest.raises(ConfigError, match="prior_level0"):
        LearnerConfig(prior_level0=1.0)


def test_the_lane_mask_forbids_leaving_the_road() -> None:
    from trafficval.config import SpacesConfig
    from trafficval.spaces import Action, LanePosition, StateSpace, legal_actions

    sp = SpacesConfig()
    legal = legal_actions(sp)
    _, _, lp = StateSpace(sp).decode(np.arange(StateSpace(sp).size))
    assert not legal[lp == LanePosition.LEFTMOST, Action.MOVE_LEFT].any()
    assert not legal[lp == LanePosition.RIGHTMOST, Action.MOVE_RIGHT].any()
    assert legal[lp == LanePosition.MIDDLE].all()
    assert legal_actions(SpacesConfig(lane_position=False)).all()
