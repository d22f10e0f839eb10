"""Drivers: who decides what each vehicle does, and the compiled choice of actions.

A driver model maps state ids to action ids (:class:`Driver`): the level-0 rule
(:class:`~trafficval.sim.level0.Level0Driver`), a tabular policy sampled by inverse
CDF (:class:`PolicyDriver`) or anything else with an ``act`` method. An *assignment*
(B x N ints) says which driver each vehicle follows, :data:`EXTERNAL` for a vehicle
whose actions the caller gives (a learner): :func:`assign`, :func:`mixture_assignment`.

:func:`choose` is the definition of a step's actions; :func:`choose_env` is the same
for one ring, compiled, for the drivers the step can run itself (the level-0 rule as
a table of actions by state, policies as CDF tables: :func:`driver_tables`). Any other
driver makes the simulator call :func:`choose` from Python instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple, Protocol

import numba as nb
import numpy as np
import numpy.typing as npt

from trafficval.config import SpacesConfig
from trafficval.policy import Policy
from trafficval.sim.level0 import Level0Driver, level0_table
from trafficval.sim.streams import RandomSource
from trafficval.spaces import N_ACTIONS

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

EXTERNAL = -1
"""Assignment value of a vehicle whose actions the caller gives (the learner)."""

K_TABLE, K_CDF = 0, 1
"""Driver kinds of :class:`DriverTables`: a table of actions by state, a policy's CDF."""


class Driver(Protocol):
    """A driver model: state ids (any shape) to action ids of the same shape."""

    @property
    def level(self) -> int:
        """Level-k of the model (the truth a synthetic run records), -1 if none."""
        ...

    def act(self, states: IntArray, rng: RandomSource) -> IntArray: ...


class PolicyDriver:
    """A :class:`Driver` that samples ``a ~ pi(.|s)`` from a tabular policy.

    Sampling is a vectorised inverse CDF: one uniform per vehicle against the
    cumulative row of its state (precomputed once, the last column forced to 1).
    """

    def __init__(self, policy: Policy) -> None:
        cdf = np.cumsum(np.asarray(policy.probs, dtype=np.float64), axis=1)
        cdf /= cdf[:, -1:]
        self.cdf = np.ascontiguousarray(cdf[:, :-1])
        self.policy = policy
        self.spaces = policy.spaces

    @property
    def level(self) -> int:
        return int(self.policy.level)

    @property
    def name(self) -> str:
        return self.policy.label

    def act(self, states: IntArray, rng: RandomSource) -> IntArray:
        s = np.asarray(states, dtype=np.int64)
        u = np.asarray(rng.random(s.shape), dtype=np.float64)
        if s.size and (s.min() < 0 or s.max() >= self.cdf.shape[0]):
            raise IndexError(f"states must be in [0, {self.cdf.shape[0]})")
        out = np.empty(s.shape, dtype=np.int64)
        inverse_cdf(self.cdf, s.reshape(-1), u.reshape(-1), out.reshape(-1))
        return out


def driver_for(policy: Policy | None, spaces: SpacesConfig) -> Driver:
    """Level-0 rule for ``None`` (or a policy named level-0 without table), else the policy."""
    return Level0Driver(spaces) if policy is None else PolicyDriver(policy)


def assign(
    n_envs: int, n_vehicles: int, *, driver: int = 0, external: Sequence[int] = ()
) -> IntArray:
    """An assignment where every vehicle follows ``driver`` except the ``external`` columns."""
    out = np.full((n_envs, n_vehicles), driver, dtype=np.int64)
    out[:, list(external)] = EXTERNAL
    return out


def mixture_assignment(
    n_envs: int,
    n_vehicles: int,
    weights: Sequence[float],
    rng: np.random.Generator,
    *,
    external: Sequence[int] = (),
) -> IntArray:
    """A random assignment with an exact known mixture of drivers in every environment.

    Driver ``k`` gets ``round(weights[k] * n)`` of the ``n`` non-external vehicles
    (largest remainders), placed at random columns by ``rng``.
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 1 or w.size == 0 or w.min() < 0 or w.sum() <= 0:
        raise ValueError(f"weights must be non-negative with a positive sum, got {list(weights)}")
    free = np.setdiff1d(np.arange(n_vehicles), np.asarray(external, dtype=np.int64))
    share = w / w.sum() * free.size
    counts = np.floor(share).astype(np.int64)
    counts[np.argsort(-(share - counts), kind="stable")[: free.size - counts.sum()]] += 1
    labels = np.repeat(np.arange(w.size), counts)
    out = np.full((n_envs, n_vehicles), EXTERNAL, dtype=np.int64)
    for b in range(n_envs):  # once per run, not per step
        out[b, free] = rng.permutation(labels)
    return out


def choose(
    drivers: Sequence[Driver],
    assignment: IntArray,
    given: IntArray,
    states: IntArray,
    rng: RandomSource,
) -> IntArray:
    """Actions of every vehicle: the given ones (>= 0), the rest from the drivers.

    Every driver assigned to some vehicle acts on the states of all B x N vehicles
    and its actions are kept where it is assigned: a driver's random draws per step
    then depend neither on the assignment within the envs nor on the given actions.
    This is the definition :func:`choose_env` follows, and the path of drivers it
    cannot compile (anything but the level-0 rule and tabular policies).
    """
    out = given
    todo = given < 0
    for k, driver in enumerate(drivers):
        if np.any(assignment == k):
            out = np.where(todo & (assignment == k), driver.act(states, rng), out)
    return out


class DriverTables(NamedTuple):
    """The drivers as data for the compiled step (:func:`driver_tables`).

    ``kinds[k]``: :data:`K_TABLE`, :data:`K_CDF` or -1 (no vehicle follows driver k: it
    neither acts nor draws); ``slots[k]`` its row in ``tables`` (S,) actions by state or
    ``cdfs`` (S, A-1) cumulative probabilities without the last column.
    """

    kinds: IntArray
    slots: IntArray
    tables: IntArray
    cdfs: FloatArray

    @property
    def compiled(self) -> bool:
        """Whether the compiled step runs these drivers (else :func:`choose` acts)."""
        return self.kinds.size > 0


def driver_tables(drivers: Sequence[Driver], assignment: IntArray, n_states: int) -> DriverTables:
    """The drivers of a run as :class:`DriverTables`.

    Empty ``kinds`` if a driver is neither the level-0 rule nor a :class:`PolicyDriver`:
    :func:`choose` acts for all of them then, and the compiled step only moves.
    """
    kinds = np.full(len(drivers), -1, dtype=np.int64)
    slots = np.zeros(len(drivers), dtype=np.int64)
    tables: list[IntArray] = []
    cdfs: list[FloatArray] = []
    for k, d in enumerate(drivers):
        if not np.any(assignment == k):
            continue
        if isinstance(d, Level0Driver):
            kinds[k], slots[k] = K_TABLE, len(tables)
            tables.append(level0_table(d.spaces))
        elif isinstance(d, PolicyDriver):
            kinds[k], slots[k] = K_CDF, len(cdfs)
            cdfs.append(d.cdf)
        else:  # choose() draws for every driver, the kernel for the motion only
            e = np.zeros(0, dtype=np.int64)
            return DriverTables(e, e, np.zeros((0, n_states), np.int64), np.zeros((0, 1, 1)))
    tab = np.stack(tables) if tables else np.zeros((0, n_states), np.int64)
    cdf = np.stack(cdfs) if cdfs else np.zeros((0, n_states, N_ACTIONS - 1))
    return DriverTables(kinds, slots, tab, cdf)


@nb.njit(cache=True, nogil=True)
def choose_env(
    b: int,
    assignment: np.ndarray,
    drivers: DriverTables,
    states: np.ndarray,
    uniforms: np.random.Generator,
    act: np.ndarray,
) -> None:
    """Ring ``b``'s actions: the imposed ones in ``act`` (>= 0), the drivers' where < 0.

    Driver k is a table of actions by state (``kinds[k] == K_TABLE``, no draws), a
    policy's CDF (``K_CDF``: N uniforms of the env per step, vehicle i taking the i-th,
    whether or not its action is imposed) or idle (any other kind: no vehicle is
    assigned to it).
    """
    N = act.shape[1]
    kinds, slots, tables, cdfs = drivers
    for k in range(kinds.shape[0]):
        if kinds[k] == K_TABLE:
            tab = tables[slots[k]]
            for i in range(N):
                if act[b, i] < 0 and assignment[b, i] == k:
                    act[b, i] = tab[states[b, i]]
        elif kinds[k] == K_CDF:
            cdf = cdfs[slots[k]]
            for i in range(N):
                u = uniforms.random()
                if act[b, i] < 0 and assignment[b, i] == k:
                    act[b, i] = _inverse_cdf_one(cdf, states[b, i], u)


@nb.njit(cache=True, nogil=True)
def inverse_cdf(cdf: np.ndarray, states: np.ndarray, u: np.ndarray, out: np.ndarray) -> None:
    """``out = #{j : cdf[state, j] <= u}`` elementwise (flat arrays): a ~ π(·|s) by inverse CDF.

    ``cdf`` (S, A-1) holds the cumulative probabilities without the last column.
    """
    for i in range(states.shape[0]):
        out[i] = _inverse_cdf_one(cdf, states[i], u[i])


@nb.njit(cache=True, nogil=True)
def _inverse_cdf_one(cdf: np.ndarray, state: int, u: float) -> int:
    """``#{j : cdf[state, j] <= u}``: one draw of :func:`inverse_cdf`."""
    n = 0
    for j in range(cdf.shape[1]):
        if cdf[state, j] <= u:
            n += 1
    return n
