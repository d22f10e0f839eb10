"""Training diagnostics: what the level-k loop records per episode and per visit, on disk.

Two tables are written beside each policy ``DIR/level-k`` (atomically, CSV):

* ``level-k.diagnostics.csv``, one row per episode (:class:`EpisodeStats`): the
  learners' mean reward and its four terms, the mean entropy of the learner's
  policy over the visited states (the paper's training figure) and weighted by the
  visits (what the learners actually experience: the rarely visited states keep a
  near-uniform policy and dominate the unweighted mean), the number of visited
  states, the share of the learners' visible neighbours that are other learners,
  and the cumulative step counts;
* ``level-k.top-states.csv``: the entropy of π(·|s) after each global step that
  visited ``s``, against the visits of ``s`` so far, for the two most visited
  states (the paper's per-state convergence figure).

Which states end up most visited is only known at the end, while their
interesting history (the first few hundred visits, ε = 0.02 per visit) is at the
start, and in the higher levels the most visited states change during training
(the learners' own driving changes the traffic they see). :class:`TopStateTracker`
therefore logs every visited state per step until it has 5,000 visits, and the 32
most visited states at the end of every episode: the histories of the run's two
most visited states are exact per step up to 5,000 visits and per episode beyond.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numba as nb
import numpy as np
import numpy.typing as npt
import pandas as pd

from trafficval.artifacts import write_text_atomic
from trafficval.config import SpacesConfig
from trafficval.spaces import N_ACTIONS, StateSpace

if TYPE_CHECKING:
    from trafficval.sim.core import BatchedSim

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

EPISODES_SUFFIX = ".diagnostics.csv"
TOP_STATES_SUFFIX = ".top-states.csv"
UNIFORM_ENTROPY = math.log(N_ACTIONS)


@dataclass(frozen=True)
class EpisodeStats:
    """One episode of one level's training (one row of ``level-k.diagnostics.csv``).

    Rewards and terms are means over all learner decision steps of the episode;
    ``collision_rate`` is the share of those steps that ended in a collision;
    ``learner_neighbour_share`` is the share of the learners' occupied visible
    neighbour slots (gap within the sight range) held by another learner, sampled
    every few steps (NaN if not sampled). ``global_steps``/``learner_steps`` and
    ``wall_time_s`` are cumulative from the start of the level.
    """

    level: int
    episode: int
    global_steps: int
    learner_steps: int
    mean_reward: float
    collision_rate: float
    speed_term: float
    distance_term: float
    effort_term: float
    entropy_visited: float
    entropy_weighted: float
    visited_states: int
    learner_neighbour_share: float
    average_reward: float
    gamma: float
    wall_time_s: float


EPISODE_COLUMNS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(EpisodeStats))
TOP_STATE_COLUMNS: tuple[str, ...] = (
    "level",
    "rank",
    "state",
    "state_name",
    "visits",
    "entropy",
    "source",
)


def entropy_rows(probs: npt.ArrayLike) -> FloatArray:
    """Entropy (nats) of each row of a probability table, 0 ln 0 = 0."""
    p = np.asarray(probs, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return -np.where(p > 0.0, p * np.log(np.where(p > 0.0, p, 1.0)), 0.0).sum(axis=-1)


def weighted_entropy(probs: npt.ArrayLike, weights: npt.ArrayLike) -> float:
    """Mean row entropy weighted by ``weights`` (e.g. visits); NaN if all weights are 0."""
    w = np.asarray(weights, dtype=np.float64)
    idx = np.flatnonzero(w > 0)
    if idx.size == 0:
        return float("nan")
    h = entropy_rows(np.asarray(probs)[idx])
    return float(np.dot(h, w[idx]) / w[idx].sum())


class TopStateTracker:
    """Entropy of π(·|s) per visit for the most visited states (see the module docstring).

    Every global step, each visited state whose visits before the step were below
    ``cap_visits`` is logged (state, visits after the step, entropy after the
    update); at the end of every episode the ``n_snapshot`` most visited states are
    logged too. The history of any state is then exact per step up to ``cap_visits``
    (ε = 0.02: the policy of a state has converged long before 5,000 visits) and
    per episode beyond, so the two most visited states of the run are known exactly
    at the end, whenever they became the most visited.

    Parameters
    ----------
    n_states : int
        Size of the state space.
    cap_visits : int, default 5000
        Per-step logging stops for a state after this many visits.
    n_snapshot : int, default 32
        States logged at every episode end.
    """

    def __init__(self, n_states: int, cap_visits: int = 5000, n_snapshot: int = 32) -> None:
        self.n_states = int(n_states)
        self.cap_visits = int(cap_visits)
        self.n_snapshot = int(n_snapshot)
        self._parts: list[tuple[IntArray, IntArray, FloatArray, npt.NDArray[np.bool_]]] = []
        self._pending: list[tuple[IntArray, IntArray, FloatArray]] = []
        # the per-step log: a buffer filled by one compiled call per step
        self._log = (np.empty(1 << 16, np.int64), np.empty(1 << 16, np.int64), np.empty(1 << 16))
        self._n_log = 0

    def record(
        self, states: IntArray, counts: IntArray, visits: IntArray, entropy: FloatArray
    ) -> None:
        """After a global step: its distinct visited ``states``, their ``counts`` in it,
        the table K (all states, after the step) and the ``entropy`` of π(·|s) after the
        update (copied)."""
        if self._n_log + states.shape[0] > self._log[0].shape[0]:
            self._flush_log()
        self._n_log = log_visits(
            states, counts, visits, entropy, self.cap_visits, *self._log, self._n_log
        )

    def log_room(self, need: int) -> tuple[tuple[IntArray, IntArray, FloatArray], int]:
        """The visit-log buffers and their length, with room for ``need`` more entries,
        for a compiled loop that appends as :meth:`record` does (then
        :meth:`set_log_length`)."""
        if self._n_log + need > self._log[0].shape[0]:
            self._flush_log()
        if need > self._log[0].shape[0]:
            self._log = (np.empty(need, np.int64), np.empty(need, np.int64), np.empty(need))
        return self._log, self._n_log

    def set_log_length(self, n: int) -> None:
        """The log's length after a compiled loop appended to :meth:`log_room`'s buffers."""
        self._n_log = int(n)

    def _flush_log(self) -> None:
        n = self._n_log
        if n:
            self._pending.append((self._log[0][:n].copy(), self._log[1][:n].copy(),
                                  self._log[2][:n].copy()))  # fmt: skip
        self._n_log = 0

    def end_episode(self, policy: FloatArray, visits: IntArray) -> None:
        """Log the most visited states (and consolidate the per-step log)."""
        self._flush(step=True)
        n = min(self.n_snapshot, self.n_states)
        top = np.argpartition(-np.asarray(visits), n - 1)[:n]
        top = top[np.asarray(visits)[top] > 0]
        self._pending.append(
            (top, np.asarray(visits)[top].astype(np.int64), entropy_rows(policy[top]))
        )
        self._flush(step=False)

    def _flush(self, *, step: bool) -> None:
        if step:
            self._flush_log()
        if not self._pending:
            return
        s = np.concatenate([p[0] for p in self._pending])
        k = np.concatenate([p[1] for p in self._pending])
        h = np.concatenate([p[2] for p in self._pending])
        self._parts.append((s.astype(np.int64), k, h, np.full(s.size, step)))
        self._pending = []

    def frame(
        self, visits: IntArray, level: int, spaces: SpacesConfig, top: int = 2
    ) -> pd.DataFrame:
        """History of the ``top`` most visited states of the run, one row per logged point.

        Each history starts with (0 visits, ln 7), the uniform initial policy; per-step
        points (``source`` = ``step``) are thinned beyond 1,000 visits to the first
        point of every 1/50 decade, episode-end points (``episode``) above the last
        per-step point are kept.
        """
        self._flush(step=True)
        v = np.asarray(visits)
        chosen = np.argsort(-v, kind="stable")[:top]
        chosen = chosen[v[chosen] > 0]
        if not self._parts or chosen.size == 0:
            return pd.DataFrame({c: [] for c in TOP_STATE_COLUMNS})
        s = np.concatenate([p[0] for p in self._parts])
        k = np.concatenate([p[1] for p in self._parts])
        h = np.concatenate([p[2] for p in self._parts])
        step = np.concatenate([p[3] for p in self._parts])
        space = StateSpace(spaces)
        frames = []
        for rank, state in enumerate(chosen.tolist(), start=1):
            sel = s == state
            ks, hs, st = k[sel], h[sel], step[sel]
            last_step = ks[st].max(initial=0)
            keep = st | (ks > last_step)
            ks, hs, st = ks[keep], hs[keep], st[keep]
            order = np.argsort(ks, kind="stable")
            ks, hs, st = ks[order], hs[order], st[order]
            _, first = np.unique(ks, return_index=True)  # one point per visit count
            ks, hs, st = ks[first], hs[first], st[first]
            bins = np.floor(50.0 * np.log10(np.maximum(ks, 1)))
            new_bin = np.concatenate(([True], bins[1:] != bins[:-1]))
            keep = (ks <= 1000) | new_bin | ~st | (np.arange(ks.size) == ks.size - 1)
            frames.append(
                pd.DataFrame(
                    {
                        "level": level,
                        "rank": rank,
                        "state": state,
                        "state_name": space.name(state),
                        "visits": np.concatenate(([0], ks[keep])),
                        "entropy": np.concatenate(([UNIFORM_ENTROPY], hs[keep])),
                        "source": ["start", *np.where(st[keep], "step", "episode")],
                    }
                )
            )
        return pd.concat(frames, ignore_index=True)[list(TOP_STATE_COLUMNS)]


class NeighbourCounter:
    """How many of the learners' visible neighbour slots hold another learner.

    Reads the simulator's current scene (the same neighbours the states are built
    from); "visible" = a neighbour within the sight range (beyond it a slot reads as
    absent, so it does not influence the state). Learners are columns ``0..L-1``.
    """

    def __init__(self, sim: BatchedSim, n_learners: int) -> None:
        self._n = int(n_learners)
        self.sight_m = sim.spaces.sight_m

    def count(self, sim: BatchedSim) -> tuple[int, int]:
        """``(learner-occupied, occupied)`` visible neighbour slots of all learners now."""
        obs = sim.observation
        idx = obs.neighbour[:, : self._n]
        visible = (idx >= 0) & (obs.gap_m[:, : self._n] <= self.sight_m)
        other = visible & (idx < self._n)
        return int(other.sum()), int(visible.sum())


@dataclass(frozen=True)
class TrainingDiagnostics:
    """The two diagnostics tables of one level (as read back from disk)."""

    level: int
    episodes: pd.DataFrame
    top_states: pd.DataFrame
    stem: Path | None = None

    @property
    def label(self) -> str:
        return f"level-{self.level}"


def episodes_frame(stats: list[EpisodeStats]) -> pd.DataFrame:
    """Per-episode rows as a DataFrame with the :data:`EPISODE_COLUMNS`."""
    return pd.DataFrame([dataclasses.astuple(s) for s in stats], columns=list(EPISODE_COLUMNS))


def diagnostics_paths(stem: str | Path) -> tuple[Path, Path]:
    """``(<stem>.diagnostics.csv, <stem>.top-states.csv)`` of a policy stem."""
    p = Path(stem)
    p = p.with_suffix("") if p.suffix in (".npz", ".json") else p
    return p.with_name(p.name + EPISODES_SUFFIX), p.with_name(p.name + TOP_STATES_SUFFIX)


def write_diagnostics(stem: str | Path, diag: TrainingDiagnostics) -> tuple[Path, Path]:
    """Write both tables beside the policy ``stem`` (atomically); return their paths."""
    ep_path, top_path = diagnostics_paths(stem)
    write_text_atomic(ep_path, diag.episodes.to_csv(index=False))
    write_text_atomic(top_path, diag.top_states.to_csv(index=False))
    return ep_path, top_path


def read_diagnostics(stem: str | Path) -> TrainingDiagnostics | None:
    """The diagnostics beside a policy stem, or ``None`` if there are none (or unreadable)."""
    ep_path, top_path = diagnostics_paths(stem)
    if not ep_path.is_file():
        return None
    try:
        episodes = pd.read_csv(ep_path)
        top = pd.read_csv(top_path) if top_path.is_file() else pd.DataFrame()
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError):
        return None
    if not set(EPISODE_COLUMNS) <= set(episodes.columns) or episodes.empty:
        return None
    level = int(episodes["level"].iloc[0])
    return TrainingDiagnostics(level, episodes, top, Path(stem))


def find_diagnostics(directory: str | Path) -> list[TrainingDiagnostics]:
    """Every level's diagnostics in a policy directory, by level."""
    d = Path(directory)
    found = []
    for p in sorted(d.glob(f"level-*{EPISODES_SUFFIX}")):
        diag = read_diagnostics(p.with_name(p.name[: -len(EPISODES_SUFFIX)]))
        if diag is not None:
            found.append(diag)
    return sorted(found, key=lambda g: g.level)


__all__ = [
    "EPISODE_COLUMNS",
    "TOP_STATE_COLUMNS",
    "EpisodeStats",
    "NeighbourCounter",
    "TopStateTracker",
    "TrainingDiagnostics",
    "diagnostics_paths",
    "entropy_rows",
    "episodes_frame",
    "find_diagnostics",
    "read_diagnostics",
    "weighted_entropy",
    "write_diagnostics",
]


# ---------------------------------------------------------------- compiled parts
# what the compiled training episode (trafficval.rl.episode) computes of the above
@nb.njit(cache=True, nogil=True)
def log_visits(
    states: np.ndarray,
    counts: np.ndarray,
    visits: np.ndarray,
    entropy: np.ndarray,
    cap: int,
    out_s: np.ndarray,
    out_k: np.ndarray,
    out_h: np.ndarray,
    n: int,
) -> int:
    """Append (state, K(s), entropy) at ``n`` for the step's states with K(s) - count < cap.

    :meth:`trafficval.rl.diagnostics.TopStateTracker.record`; the caller guarantees room
    for all of ``states``. Returns the new length.
    """
    for j in range(states.shape[0]):
        st = states[j]
        k = visits[st]
        if k - counts[j] < cap:
            out_s[n] = st
            out_k[n] = k
            out_h[n] = entropy[j]
            n += 1
    return n


@nb.njit(cache=True, nogil=True)
def add_learner_terms(
    total: np.ndarray,
    collision: np.ndarray,
    speed: np.ndarray,
    distance: np.ndarray,
    effort: np.ndarray,
    n_learners: int,
    sums: np.ndarray,
) -> None:
    """``sums`` += the sums of the reward and its four terms over columns ``0..L-1``."""
    for b in range(total.shape[0]):
        for i in range(n_learners):
            sums[0] += total[b, i]
            sums[1] += collision[b, i]
            sums[2] += speed[b, i]
            sums[3] += distance[b, i]
            sums[4] += effort[b, i]


@nb.njit(cache=True, nogil=True)
def visited_entropy(pi: np.ndarray, visits: np.ndarray) -> tuple[float, float]:
    """Mean entropy (nats) of π(·|s) over the states with K(s) > 0, and its K-weighted mean.

    One pass over the table (:func:`trafficval.rl.diagnostics.entropy_rows` and
    :func:`~trafficval.rl.diagnostics.weighted_entropy` of the visited rows, 0 ln 0 = 0):
    the trainer's per-episode diagnostics. NaN for both if nothing was visited.
    """
    n = 0
    h_sum = 0.0
    hk_sum = 0.0
    k_sum = 0.0
    for s in range(pi.shape[0]):
        k = visits[s]
        if k <= 0:
            continue
        h = 0.0
        for x in range(pi.shape[1]):
            p = pi[s, x]
            if p > 0.0:
                h -= p * np.log(p)
        n += 1
        h_sum += h
        hk_sum += h * k
        k_sum += k
    if n == 0:
        return np.nan, np.nan
    return h_sum / n, hk_sum / k_sum
