r"""The Jaakkola, Singh & Jordan (1994) learner on a shared tabular space, updated lazily.

The method
----------
At the start Q(s,a) = V(s) = 0 and π(·|s) is uniform. At each step t the learner is in state s,
takes a ~ π(·|s) and receives R_t; R is the average reward so far; χ_t(s,a) (χ_t(s)) is 1 for
the visited pair (state), else 0; K_t counts the visits, this one included; γ_t is the
discount::

    β_t(s,a) = (1 − χ_t(s,a)/K_t(s,a)) · γ_t · β_{t−1}(s,a) + χ_t(s,a)/K_t(s,a)
    β_t(s)   = (1 − χ_t(s)/K_t(s))     · γ_t · β_{t−1}(s)   + χ_t(s)/K_t(s)
    Q_t(s,a) = (1 − χ_t(s,a)/K_t(s,a)) · Q_{t−1}(s,a) + β_t(s,a) · (R_t − R)
    V_t(s)   = (1 − χ_t(s)/K_t(s))     · V_{t−1}(s)   + β_t(s)   · (R_t − R)

for every pair and state (unvisited pairs decay β by γ_t and still collect β·(R_t − R)); then
π(a|s) ← (1 − ε)·π(a|s) + ε·π¹(a|s) with π¹ greedy in Q(s,·). γ starts in (0, 1) and is
scheduled to converge to 1; 0 ≤ ε ≤ 1. γ0, the schedule, ε and the tie tolerance are the
``[learner]`` settings, :class:`trafficval.config.LearnerConfig`.

Semantics implemented here: several traces, one shared table
------------------------------------------------------------
Training runs B parallel environments, each with ONE learner vehicle. They all feed one shared
table (Q, V, visit counts K, policy π and the average reward R); each environment b keeps its
own eligibility traces β_b(s,a) and β_b(s). At global step t the B traces each give
(s_b, a_b, r_b) and :meth:`JaakkolaLearner.observe` does, in this order:

1. R ← mean of all rewards observed so far, the B new ones included (shared).
2. K(s,a) += #{b : (s_b, a_b) = (s, a)}; K(s) += #{b : s_b = s}.
3. For each trace b and every pair:
   β_b(s,a) ← (1 − χ_b(s,a)/K(s,a))·γ_t·β_b(s,a) + χ_b(s,a)/K(s,a), and β_b(s) likewise,
   where χ_b is trace b's own visit indicator and K the shared count after step 2.
4. Q(s,a) ← (1 − Σ_b χ_b(s,a)/K(s,a))·Q(s,a) + Σ_b β_b(s,a)·(r_b − R); V likewise with β_b(s).
5. For each *distinct visited* state s: π(·|s) ← (1 − ε)·π(·|s) + ε·greedy(Q(s,·)), greedy being
   uniform over the arg-max set (ties: within ``tie_tolerance · max(1, |max_a Q(s,a)|)``).

With B = 1 this is literally the equations above. Two traces visiting the same pair in one step
both count in K (so 1 − Σ_b χ_b/K ≥ 0 always) and both add their own β_b·(r_b − R).

Only visited states get the policy update (step 5). The design's sentence can be read as
updating π at every state after every step; we do not, because (i) π(·|s) is only *used* when s
is visited (to sample the action there), so an unvisited state's policy matters only from its
next visit on; (ii) updating every state at every step would make π(·|s) of a state that has
never been seen converge to greedy in Q(s,·) = 0 + decaying traces, i.e. commit to a policy
without any evidence from that state; (iii) it keeps the cost proportional to the states
touched. A consequence: the policy of a state moves once per global step in which it is
visited (not once per visiting trace), so ε is a per-visit step size.

Lazy update (why it is O(touched) per step)
-------------------------------------------
Between two touches, a pair's β_b only decays, β_b(u) = β_b(t0)·Π_{v∈(t0,u]} γ_v, and its Q
collects Σ_b β_b(u)·δ_b(u), δ_b(u) = r_b(u) − R(u). With the running scalars
G(t) = Π_{u≤t} γ_u and W_b(t) = Σ_{u≤t} G(u)·δ_b(u) (one per trace), the value of an untouched
pair at time t is

    β_b(t) = b_b · G(t),    Q(t) = q̂ + Σ_b b_b · W_b(t),

with the stored b_b = β_b(t0)/G(t0) and q̂ = Q(t0) − Σ_b b_b·W_b(t0) fixed at its last touch
t0. When a state is visited, its A pairs and the state itself are materialised to t − 1 with
these formulas, step t is applied literally, and (b, q̂) are stored again. All A pairs of a
visited state must be current anyway (greedy needs Q(s,·) at step t), so the bookkeeping is per
state: one "last touched" epoch per state serves its A pairs and the state value.

G underflows over a long run (Σ ln γ_t ≈ −4,600 for the defaults over 10^6 steps), and long
before it does, the cancellation in q̂ = Q − Σ b·W would destroy precision (b grows like 1/G
while W stays O(|δ|/(1−γ))). We therefore keep G and W per *epoch*: when G drops below
``rebase_threshold`` θ (default 0.5), the epoch is closed (its end values g_e = G, w_e = W are
recorded), and a new one starts with G = 1, W = 0. Within an epoch b ≤ 1/(θ·γ), so the
reconstruction loses at most a factor ~1/θ in relative precision (about 1 bit for θ = 0.5).
A state last touched in epoch e0 is brought to the current epoch e by

    q̂ ← q̂ + Σ_b b_b · M_b(e0),    b_b ← b_b · P(e0),

where P(e0) = Π_{e0≤j<e} g_j and M_b(e0) = Σ_{e0≤k<e} (Π_{e0≤j<k} g_j)·w_{b,k} are kept for
every live epoch and updated when an epoch closes, M(e0) += P(e0)·w_e, P(e0) *= g_e; this costs
O(live epochs · B) per epoch closure and involves only factors ≤ 1, so no cancellation. Epochs
whose P has underflowed to 0 (their traces are exactly 0 in floating point too) are frozen and
skipped. :meth:`JaakkolaLearner.materialize` closes the current epoch and brings every state to
it, after which the stored arrays *are* Q, V and β (O(S·A·B), done before saving and whenever a
full array property is read).

Per :meth:`JaakkolaLearner.observe` the work is O(U·(A+1)·B) for U ≤ B distinct visited states,
independent of the table size. The equality with the literal O(|S||A|) update is pinned by
``tests/test_jaakkola.py``.

References
----------
.. [1] T. Jaakkola, S. P. Singh and M. I. Jordan, "Reinforcement learning algorithm for
   partially observable Markov decision problems", in Advances in Neural Information
   Processing Systems 7 (NIPS 1994), MIT Press, 1995, pp. 345-352.
.. [2] S. P. Singh, T. Jaakkola and M. I. Jordan, "Learning without state-estimation in
   partially observable Markovian decision processes", in Proc. 11th International Conference
   on Machine Learning (ICML 1994), pp. 284-292.
"""

from __future__ import annotations

import mmap
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trafficval.compiled import PARALLEL_LOCK
from trafficval.config import LearnerConfig
from trafficval.rl import kernels
from trafficval.rl.kernels import LearnerTables

__all__ = ["JaakkolaLearner"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def _is_real(x: object) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)


HUGE_PAGE_MIN_BYTES = 4 * 2**20
"""Tables at least this large are put on transparent huge pages (see :func:`_table`)."""


def _table(shape: tuple[int, ...], dtype: type = np.float64) -> np.ndarray[Any, Any]:
    """Zeros of ``shape``, on transparent huge pages (2 MiB) where the OS offers them.

    A global step reads and writes the rows of ~70 random states spread over the 1 GiB
    trace table and the (S, ·) tables: with 4 KiB pages nearly every row is a TLB miss
    and the first touch of every page a fault. With 2 MiB pages (``madvise``, the
    Linux default mode) the learner's step was 10 % faster and the first 2,000 steps
    of a training 20 % faster on the reference machine. Elsewhere (no
    ``MADV_HUGEPAGE``, or refused) these are ordinary zero pages, as from
    :func:`numpy.zeros`; small tables are :func:`numpy.zeros`.
    """
    n_bytes = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
    advice = getattr(mmap, "MADV_HUGEPAGE", None)
    if n_bytes < HUGE_PAGE_MIN_BYTES or advice is None:
        return np.zeros(shape, dtype)
    # anonymous private mappings are zero-filled; the array keeps the mapping alive
    mm = mmap.mmap(-1, n_bytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    try:
        mm.madvise(advice)
    except OSError:  # pragma: no cover - kernels without transparent huge pages
        pass
    return np.frombuffer(mm, dtype=dtype).reshape(shape)


def _readonly(x: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
    v = x.view()
    v.flags.writeable = False
    return v


def uniform_start(legal: ArrayLike) -> NDArray[np.float64]:
    """The method's initial policy: uniform over each state's legal actions, (S, A)."""
    mask = np.asarray(legal, dtype=bool)
    return mask / mask.sum(axis=1, keepdims=True)


class JaakkolaLearner:
    r"""Jaakkola–Singh–Jordan learner: B traces feeding one shared table, updated lazily.

    See the module docstring for the exact semantics and the lazy scheme.

    Parameters
    ----------
    n_states : int
        Number of states |S| (≥ 1).
    n_actions : int
        Number of actions |A| (≥ 1).
    n_traces : int
        Number B of parallel traces (environments, one learner vehicle each), ≥ 1.
    config : trafficval.config.LearnerConfig, optional
        Hyper-parameters (the ``[learner]`` settings); defaults to ``LearnerConfig()``.
    rebase_threshold : float, default 0.5
        Numerical setting, no effect on the semantics: an epoch of the lazy bookkeeping is
        closed when the within-epoch product of discounts drops below it, in (0, 1). Smaller
        values mean fewer (cheap, O(live epochs·B)) closures but up to a factor 1/θ less
        relative precision in the reconstructed Q and V.
    legal : array of bool, shape (S, A), optional
        Actions that exist in each state (default: all). π starts uniform over them and
        the greedy step chooses among them only, so an illegal action never gets mass:
        with the lane position in the state, a driver on the leftmost lane cannot move
        left (see :func:`trafficval.spaces.legal_actions`). Not part of the method as
        published; with every action legal the learner is exactly the design's.
    initial : array of float, shape (S, A), optional
        The policy π starts from (default: uniform over the legal actions, the method's
        start); rows sum to 1, no mass on illegal actions (``learner.prior_level0``).

    Attributes
    ----------
    q, v, beta_sa, beta_s : numpy.ndarray
        Read-only current Q (S×A), V (S), traces β_b(s,a) (B×S×A), β_b(s) (B×S); reading them
        calls :meth:`materialize` (O(S·A·B)) if anything changed since the last call.
    policy : numpy.ndarray
        Read-only π (S×A).
    visits, visits_sa : numpy.ndarray
        Read-only visit counts K(s) (S) and K(s,a) (S×A), int64.
        All array properties are read-only *views* of the live tables: copy them to keep a
        snapshot.
    average_reward : float
        R, the mean of all rewards observed so far (0 before the first step).
    t : int
        Number of global steps done.

    References
    ----------
    .. [1] T. Jaakkola, S. P. Singh and M. I. Jordan, "Reinforcement learning algorithm for
       partially observable Markov decision problems", NIPS 7, 1995, pp. 345-352.

    Examples
    --------
    >>> import numpy as np
    >>> learner = JaakkolaLearner(n_states=5, n_actions=3, n_traces=2)
    >>> rng = np.random.default_rng(0)
    >>> s = np.array([0, 4])
    >>> a = learner.act(s, rng)
    >>> learner.observe(s, a, np.array([1.0, -1.0]))
    >>> learner.t, learner.visits[[0, 4]].tolist()
    (1, [1, 1])
    """

    def __init__(
        self,
        n_states: int,
        n_actions: int,
        n_traces: int,
        config: LearnerConfig | None = None,
        *,
        rebase_threshold: float = 0.5,
        legal: ArrayLike | None = None,
        initial: ArrayLike | None = None,
    ) -> None:
        for name, val in (("n_states", n_states), ("n_actions", n_actions), ("n_traces", n_traces)):
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {val!r}")
        if not _is_real(rebase_threshold) or not 0.0 < float(rebase_threshold) < 1.0:
            raise ValueError(f"rebase_threshold must be in (0, 1), got {rebase_threshold!r}")
        self.config = config if config is not None else LearnerConfig()
        if not isinstance(self.config, LearnerConfig):
            raise TypeError(f"config must be a LearnerConfig, got {type(self.config).__name__}")
        self.n_states = int(n_states)
        self.n_actions = int(n_actions)
        self.n_traces = int(n_traces)
        self.rebase_threshold = float(rebase_threshold)
        S, A, B = self.n_states, self.n_actions, self.n_traces
        A1 = A + 1
        # Column A of the (S, A+1) tables is the state value / state trace / K(s).
        self._val = _table((S, A1))  # q̂ (pairs) and v̂ (state), see module docstring
        self._bh = _table((S, A1, B))  # b = β/G, per pair/state and trace
        self._k = _table((S, A1), np.int64)
        if legal is None:
            self._legal = np.ones((S, A), dtype=bool)
        else:
            self._legal = np.array(legal, dtype=bool)
            if self._legal.shape != (S, A) or not self._legal.any(axis=1).all():
                raise ValueError(
                    f"legal must be a ({S}, {A}) boolean mask with a legal action in every state"
                )
        # π starts uniform over the legal actions and never gives an illegal one mass
        self._pi = _table((S, A))
        if initial is None:
            self._pi[...] = uniform_start(self._legal)
        else:
            init = np.asarray(initial, dtype=np.float64)
            if init.shape != (S, A) or not np.isfinite(init).all() or (init < 0).any():
                raise ValueError(f"initial must be a finite ({S}, {A}) array of probabilities")
            if not np.allclose(init.sum(axis=1), 1.0) or (init[~self._legal] > 0).any():
                raise ValueError("initial rows must sum to 1 and give illegal actions no mass")
            self._pi[...] = init
        self._ep = np.zeros(S, dtype=np.intp)  # epoch of the last touch
        self._P = np.ones(64)  # P(e0) for every epoch e0 ≤ current
        self._M = np.zeros((64, B))  # M_b(e0)
        self._e = 0  # current epoch
        self._lo = 0  # first epoch whose P is not 0
        self._G = 1.0  # Π γ within the current epoch
        self._W = np.zeros(B)  # Σ G·δ_b within the current epoch
        self._t = 0
        self._rsum_n = np.zeros(2)  # Σ r and the number of rewards so far
        self._dirty = False
        self._eps = float(self.config.epsilon)
        self._tol = float(self.config.tie_tolerance)
        self._avg_sum = np.zeros((0, A))  # (S, A) once averaging starts
        self._avg_n = np.zeros(0, dtype=np.int64)
        self._avg_min = 0
        self._last_s = np.zeros(B, dtype=np.int64)
        self._last_c = np.zeros(B, dtype=np.int64)
        self._last_h = np.zeros(B)
        self._n_last = 0

    # ------------------------------------------------------------------ acting
    def act(self, states: ArrayLike, rng: np.random.Generator) -> IntArray:
        """Sample one action per state from π, by inverse CDF with one uniform per state.

        Parameters
        ----------
        states : array_like of int, shape (n,)
            States (any n ≥ 0, typically the B traces' current states).
        rng : numpy.random.Generator
            Source of the uniforms.

        Returns
        -------
        numpy.ndarray of int64, shape (n,)
            a_i ~ π(·|states_i); zero-probability actions are never drawn.
        """
        s = np.asarray(states)
        if s.ndim != 1 or (s.size and s.dtype.kind not in "iu"):
            raise ValueError(
                f"states must be a 1-D integer array, got shape {s.shape} dtype {s.dtype}"
            )
        if s.size == 0:
            return np.zeros(0, dtype=np.int64)
        u = rng.random(s.size)
        out = np.empty(s.size, dtype=np.int64)
        if kernels.sample_actions(self._pi, np.ascontiguousarray(s, dtype=np.int64), u, out) >= 0:
            raise ValueError(
                f"states must be in [0, {self.n_states}), got values in [{s.min()}, {s.max()}]"
            )
        return out

    # ---------------------------------------------------------------- learning
    def _gamma(self, t: int) -> float:
        return self.config.gamma(t)

    def _room_for_epochs(self, n: int) -> None:
        """Grow P and M (doubling) to hold at least ``n`` epochs, keeping epochs 0..e."""
        if n <= self._P.shape[0]:
            return
        cap = max(n, 2 * self._P.shape[0])
        keep = self._e + 1
        P2 = np.ones(cap)
        P2[:keep] = self._P[:keep]
        M2 = np.zeros((cap, self.n_traces))
        M2[:keep] = self._M[:keep]
        self._P, self._M = P2, M2

    def _close_epoch(self) -> None:
        """Record the end of the current epoch (g = G, w = W) and start a new one."""
        self._room_for_epochs(self._e + 2)
        # Epochs whose P underflowed to 0 are frozen (P is nondecreasing in the epoch index).
        self._lo = kernels.close_epoch(self._P, self._M, self._W, self._G, self._lo, self._e)
        self._e += 1
        self._G = 1.0

    def observe(self, states: ArrayLike, actions: ArrayLike, rewards: ArrayLike) -> None:
        """Do global step t for all B traces (steps 1–5 of the module docstring), lazily.

        Parameters
        ----------
        states, actions : array_like of int, shape (B,)
            s_b and a_b of trace b (repeats across traces allowed).
        rewards : array_like of float, shape (B,)
            r_b, finite.

        Notes
        -----
        Cost O(U·(A+1)·B) for U distinct states in ``states``, independent of |S|.
        """
        B = self.n_traces
        s = np.ascontiguousarray(states)
        a = np.ascontiguousarray(actions)
        r = np.ascontiguousarray(rewards, dtype=np.float64)
        if s.shape != (B,) or a.shape != (B,) or r.shape != (B,):
            raise ValueError(
                f"states, actions and rewards must have shape ({B},), got "
                f"{s.shape}, {a.shape}, {r.shape}"
            )
        if s.dtype.kind not in "iu" or a.dtype.kind not in "iu":
            raise ValueError(f"states and actions must be integer arrays, got {s.dtype}, {a.dtype}")
        # 1. average reward (shared), then steps 2-5 and the store back in one kernel,
        # which checks the ranges and the rewards before it changes anything
        t = self._t + 1
        gamma = self._gamma(t)
        with PARALLEL_LOCK:
            n = kernels.observe_step(
                s if s.dtype == np.int64 else s.astype(np.int64),
                a if a.dtype == np.int64 else a.astype(np.int64),
                r, gamma, self._G, self._e, self.kernel_tables(),
            )  # fmt: skip
        if n < 0:
            raise self.observe_error(n, s, a)
        self._n_last = n
        G1 = self._G * gamma
        self._G = G1
        self._t = t
        self._dirty = True
        if G1 < self.rebase_threshold:
            self._close_epoch()

    def observe_error(
        self, code: int, states: IntArray | None = None, actions: IntArray | None = None
    ) -> ValueError:
        """The error of a negative code of the compiled observe step (with the offending
        values' range where the arrays are at hand)."""
        if code == -3:
            return ValueError("rewards must be finite")
        name, n, x = ("states", self.n_states, states) if code == -1 else (
            "actions", self.n_actions, actions)  # fmt: skip
        got = f", got values in [{x.min()}, {x.max()}]" if x is not None else ""
        return ValueError(f"{name} must be in [0, {n}){got}")

    # ---------------------------------------------------------------- compiled loops
    def kernel_tables(self, room_steps: int = 0) -> LearnerTables:
        """The live tables for the compiled observe step
        (:func:`trafficval.rl.kernels.observe_step`), with room for an epoch closure per
        step of a compiled loop of up to ``room_steps`` steps
        (:func:`trafficval.rl.episode.run_episode`); :meth:`after_episode` takes the
        loop's scalars back. The arrays are the learner's own, changed in place."""
        if room_steps:
            self._room_for_epochs(self._e + int(room_steps) + 2)
        return LearnerTables(
            rsum=self._rsum_n, W=self._W, val=self._val, bh=self._bh, k=self._k, pi=self._pi,
            legal=self._legal, ep=self._ep, P=self._P, M=self._M, avg_sum=self._avg_sum,
            avg_n=self._avg_n, last_s=self._last_s, last_c=self._last_c, last_h=self._last_h,
            eps=self._eps, tol=self._tol, avg_min=self._avg_min,
        )  # fmt: skip

    @property
    def epoch_scalars(self) -> tuple[float, int, int]:
        """``(G, epoch, first live epoch)``: the lazy update's scalars (module docstring)."""
        return self._G, self._e, self._lo

    def discounts(self, n_steps: int) -> FloatArray:
        """γ_t of the next ``n_steps`` global steps, from the configured schedule."""
        t0 = self._t
        return np.array([self._gamma(t) for t in range(t0 + 1, t0 + int(n_steps) + 1)])

    def after_episode(self, *, t: int, G: float, epoch: int, lo: int, n_last: int) -> None:
        """The scalars after a compiled loop changed the tables in place."""
        if t != self._t:
            self._dirty = True
        self._t, self._G, self._e, self._lo, self._n_last = t, G, epoch, lo, n_last

    def materialize(self) -> None:
        """Bring every stored pair and state to the current step (O(visited·(A+1)·B)).

        Closes the current epoch and converts every state to the new one, in which G = 1 and
        W = 0, so that the stored arrays are exactly Q, V and β. Cheap if nothing changed.
        """
        if not self._dirty:
            return
        self._close_epoch()
        # only states ever visited hold traces (the others are all zeros and stay so);
        # chunks bound the temporaries
        touched = np.flatnonzero(self._k[:, self.n_actions] > 0)
        step = 1 << 13
        for i in range(0, touched.size, step):
            idx = touched[i : i + step]
            ep = self._ep[idx]
            bh = self._bh[idx]
            self._val[idx] += np.matmul(bh, self._M[ep][:, :, None])[:, :, 0]
            bh *= self._P[ep][:, None, None]
            self._bh[idx] = bh
        # restart the epoch bookkeeping: everything is now in epoch 0 with G = 1, W = 0
        self._ep[:] = 0
        self._P = np.ones(64)
        self._M = np.zeros((64, self.n_traces))
        self._e = 0
        self._lo = 0
        self._G = 1.0
        self._W = np.zeros(self.n_traces)
        self._dirty = False

    def start_averaging(self, min_visits: int = 0) -> None:
        """From the next :meth:`observe` on, collect the visit-weighted mean of π.

        Each observed trace adds π(·|s_b) as it was when the trace acted (before the
        step's update) to the state's sum; :attr:`averaged_policy` is then exactly the
        expected action frequencies of the traces over the averaging window. Only
        visits of states already visited more than ``min_visits`` times count: π moves
        from the uniform start by ε per visit, so its first visits are not yet what
        the learner converges to.
        """
        if min_visits < 0:
            raise ValueError(f"min_visits must be >= 0, got {min_visits}")
        self._avg_min = int(min_visits)
        if self._avg_n.shape[0] == 0:
            self._avg_sum = _table((self.n_states, self.n_actions))
            self._avg_n = np.zeros(self.n_states, dtype=np.int64)

    @property
    def averaged_policy(self) -> tuple[FloatArray, IntArray]:
        """``(sum, n)``: Σ count·π(·|s) (S×A) and the visits (S) since :meth:`start_averaging`.

        Both are zero-size before averaging starts.
        """
        return _readonly(self._avg_sum), _readonly(self._avg_n)

    @property
    def last_visited(self) -> tuple[IntArray, IntArray, FloatArray]:
        """``(states, counts, entropy)`` of the last :meth:`observe`: its distinct states
        (sorted), how many traces were in each, and the entropy (nats) of π(·|s) after
        the update."""
        n = self._n_last
        return _readonly(self._last_s[:n]), _readonly(self._last_c[:n]), _readonly(self._last_h[:n])

    # ------------------------------------------------------------- read access
    @property
    def q(self) -> FloatArray:
        """Q(s,a), shape (S, A), read-only (materialises first)."""
        self.materialize()
        return _readonly(self._val[:, : self.n_actions])

    @property
    def v(self) -> FloatArray:
        """V(s), shape (S,), read-only (materialises first)."""
        self.materialize()
        return _readonly(self._val[:, self.n_actions])

    @property
    def beta_sa(self) -> FloatArray:
        """β_b(s,a), shape (B, S, A), read-only view (materialises first)."""
        self.materialize()
        return _readonly(self._bh[:, : self.n_actions, :].transpose(2, 0, 1))

    @property
    def beta_s(self) -> FloatArray:
        """β_b(s), shape (B, S), read-only view (materialises first)."""
        self.materialize()
        return _readonly(self._bh[:, self.n_actions, :].T)

    @property
    def policy(self) -> FloatArray:
        """π(a|s), shape (S, A), read-only (always current)."""
        return _readonly(self._pi)

    @property
    def visits(self) -> IntArray:
        """K(s), shape (S,), int64, read-only."""
        return _readonly(self._k[:, self.n_actions])

    @property
    def visits_sa(self) -> IntArray:
        """K(s,a), shape (S, A), int64, read-only."""
        return _readonly(self._k[:, : self.n_actions])

    @property
    def average_reward(self) -> float:
        """R: mean of all rewards observed so far (0.0 before the first step)."""
        total, n = self._rsum_n
        return float(total / n) if n else 0.0

    @property
    def t(self) -> int:
        """Number of global steps done."""
        return self._t

    def policy_entropy(self, states: ArrayLike | None = None) -> float:
        """Mean entropy (nats) of π(·|s) over the visited states, or over ``states``.

        Parameters
        ----------
        states : array_like of int, optional
            States to average over (repeats count). Default: every state with K(s) > 0; if none
            has been visited yet, every state (all uniform, so the result is ln A).

        Returns
        -------
        float
            Mean of −Σ_a π(a|s) ln π(a|s) (0 ln 0 = 0); nan for an empty ``states``.
        """
        if states is None:
            idx = np.flatnonzero(self._k[:, self.n_actions] > 0)
            if idx.size == 0:
                idx = np.arange(self.n_states)
        else:
            idx = np.asarray(states, dtype=np.intp).reshape(-1)
            if idx.size == 0:
                return float("nan")
        p = self._pi[idx]
        with np.errstate(divide="ignore", invalid="ignore"):
            h = -np.where(p > 0.0, p * np.log(p), 0.0).sum(axis=1)
        return float(h.mean())
