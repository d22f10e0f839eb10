"""The batched ring-road core: B independent environments x N vehicles as numpy arrays.

Each environment is a straight road of ``n_lanes`` lanes closed into a ring of
``road_length_m`` (so the density stays constant without inflow/outflow
models). Vehicles are points at their front bumper ``y`` in [0, L) with a
length, a speed and a 1-based lane (1 = leftmost). One call of
:meth:`BatchedSim.step` is one decision step of ``step_s`` seconds for every
vehicle of every environment:

1. every vehicle picks an action: from its :class:`Driver` (level-0 rule, a
   tabular :class:`~trafficval.policy.Policy`, ...) or, for vehicles assigned
   :data:`EXTERNAL`, from the caller (the learner);
2. the action samples an acceleration (:func:`trafficval.spaces.sample_acceleration`);
   a lane change keeps the speed (a = 0) and the lane id changes within the step;
   a lane change off the road (left of lane 1, right of the last lane) does
   nothing: the vehicle keeps its lane (its reward is still charged E = -1);
3. kinematics (DESIGN.md): ``x += v dt + a dt^2/2``, ``v += a dt``, with the speed
   clamped to ``[v_min, v_max]`` *consistently*: if the bound is reached at
   ``t* < dt`` the vehicle accelerates until ``t*`` and cruises at the bound
   afterwards (:func:`advance`), so position and speed never disagree and the
   NGSIM export can interpolate the same motion frame by frame;
4. collisions: two vehicles collide if they end the step in the same lane and
   overlap (front-bumper distance < vehicle length) or passed through each
   other (their order along the lane differs between start and end, a lane
   changer counted in its target lane for the whole step). Every vehicle involved
   gets C = -1 and is then re-placed at the middle of the largest gap of a
   random lane of its environment (of the whole environment if that gap is
   shorter than two vehicle lengths), at the environment's mean speed;
5. the scene: the neighbours of all B*N vehicles and their state ids, with the
   definitions of :func:`trafficval.scene.find_neighbours` and
   :func:`trafficval.spaces.observe` that the NGSIM ingest uses (after re-placement:
   it is the state the step leads to);
6. the reward (:mod:`trafficval.sim.reward`): S from the speed reached at the end
   of the motion against the environment's mean of those speeds (before
   re-placement), D from the front slot of the new state, E from the chosen action.

Random numbers come from one :class:`numpy.random.Generator` per environment,
spawned from ``SeedSequence(seed)``, and its two children (one stream of standard
normals, one of uniforms; :class:`BatchedGenerator`); environment ``b`` draws only from
its own, so its trajectory does not depend on how many environments run beside it. Per
step and environment the uniform stream serves, in this order, N values per tabular
policy driver, N for the motion and one per collider (its lane); the normal stream N
(one per vehicle, for maintain and hard actions). The placement of a new episode comes
from the environment's generator itself.

The hot path has no Python loop over vehicles: a step is one compiled kernel
(:func:`trafficval.sim.kernels.step`: actions, motion, collisions, re-placement, scene,
reward), parallel over the environments, looping over the vehicles of each environment
sorted per lane, and drawing from the environment's streams as it goes.
``tests/numpy_core.py`` keeps the same step written with numpy calls over all
environments at once; the tests require identical runs from both.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from trafficval.config import RewardConfig, SimConfig, SpacesConfig
from trafficval.policy import Policy
from trafficval.scene import POSITION_RESOLUTION_M
from trafficval.sim import kernels
from trafficval.sim.level0 import Level0Driver, level0_table
from trafficval.sim.reward import EFFORT, RewardTerms
from trafficval.spaces import N_ACTIONS, N_SLOTS, Action, Slot, StateSpace

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

EXTERNAL = -1
"""Assignment value of a vehicle whose actions the caller gives (the learner)."""


class RandomSource(Protocol):
    """What drivers and :func:`sample_acceleration` draw from: a Generator or a batch of them."""

    def random(self, size: Any = ...) -> Any: ...

    def standard_normal(self, size: Any = ...) -> Any: ...

    def uniform(self, low: Any = ..., high: Any = ..., size: Any = ...) -> Any: ...


class Driver(Protocol):
    """A driver model: state ids (any shape) to action ids of the same shape."""

    @property
    def level(self) -> int:
        """Level-k of the model (the truth a synthetic run records), -1 if none."""
        ...

    def act(self, states: IntArray, rng: RandomSource) -> IntArray: ...


def spawn_generators(
    seed: int | np.random.SeedSequence | None, n: int
) -> list[np.random.Generator]:
    """``n`` independent generators; the b-th does not depend on ``n``."""
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    return [np.random.default_rng(child) for child in ss.spawn(n)]


class BatchedGenerator:
    """A :class:`RandomSource` whose draws of shape ``(B, ...)`` take row b from env b's streams.

    Shared code that takes one generator (``sample_acceleration``, drivers) can then
    serve all environments in one vectorised call while each environment's streams
    stay its own: row b is drawn from env b's generators only, so an environment's run
    does not depend on how many run beside it.

    Each kind of draw (``random``, ``standard_normal``) of env b has its own generator,
    a child of env b's generator (:meth:`numpy.random.Generator.spawn`; the parent's own
    stream is untouched). Per kind and env the values are then exactly that child's
    sequence, however the takes are cut: ``standard_normal(4)`` then ``(3)`` gives the
    first 7 values of ``standard_normal(7)``. The compiled step draws from the same
    children (:attr:`compiled`), inside the kernel, so a stream is one sequence
    whichever side takes from it.
    """

    def __init__(self, generators: Sequence[np.random.Generator]) -> None:
        self.generators = list(generators)
        kids = [g.spawn(2) for g in self.generators]
        self._kids = {"random": [k[0] for k in kids], "normal": [k[1] for k in kids]}
        self.compiled = (
            kernels.generator_list(self._kids["normal"]),
            kernels.generator_list(self._kids["random"]),
        )
        """``(normals, uniforms)``: the children as numba typed lists, for the kernel."""

    def _shape(self, size: Any) -> tuple[int, ...]:
        if isinstance(size, (int, np.integer)):
            shape: tuple[int, ...] = (int(size),)
        else:
            shape = tuple(int(s) for s in size)
        if not shape or shape[0] != len(self.generators):
            raise ValueError(
                f"draws must have shape (B, ...) with B = {len(self.generators)}, got {shape}"
            )
        return shape

    def _take(self, kind: str, size: Any) -> FloatArray:
        shape = self._shape(size)
        m = int(np.prod(shape[1:], dtype=np.int64))
        out = np.empty((shape[0], m))
        for b, g in enumerate(self._kids[kind]):
            if kind == "normal":
                g.standard_normal(out=out[b])
            else:
                g.random(out=out[b])
        return out.reshape(shape)

    def random(self, size: Any = None) -> FloatArray:
        return self._take("random", size)

    def standard_normal(self, size: Any = None) -> FloatArray:
        return self._take("normal", size)

    def random_ragged(self, counts: npt.ArrayLike) -> list[FloatArray]:
        """``counts[b]`` uniforms of env b each (e.g. one per collider of the env)."""
        c = np.asarray(counts, dtype=np.int64)
        if c.shape != (len(self.generators),) or (c.size and c.min() < 0):
            raise ValueError(f"counts must be {len(self.generators)} non-negative integers")
        return [g.random(int(n)) for g, n in zip(self._kids["random"], c.tolist(), strict=True)]

    def uniform(self, low: Any = 0.0, high: Any = 1.0, size: Any = None) -> FloatArray:
        if np.ndim(low) or np.ndim(high):
            raise ValueError("BatchedGenerator.uniform takes scalar bounds")
        # Generator.uniform is low + (high - low) * (the draw of random()): same values
        out = self.random(size)
        out *= float(high) - float(low)
        out += float(low)
        return out


class PolicyDriver:
    """A :class:`Driver` that samples ``a ~ pi(.|s)`` from a tabular policy.

    Sampling is a vectorised inverse CDF: one uniform per vehicle against the
    cumulative row of its state (precomputed once, the last column forced to 1).
    """

    def __init__(self, policy: Policy) -> None:
        cdf = np.cumsum(np.asarray(policy.probs, dtype=np.float64), axis=1)
        cdf /= cdf[:, -1:]
        self._cdf = np.ascontiguousarray(cdf[:, :-1])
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
        if s.size and (s.min() < 0 or s.max() >= self._cdf.shape[0]):
            raise IndexError(f"states must be in [0, {self._cdf.shape[0]})")
        out = np.empty(s.shape, dtype=np.int64)
        kernels.inverse_cdf(self._cdf, s.reshape(-1), u.reshape(-1), out.reshape(-1))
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


def advance(
    v0: npt.ArrayLike, a: npt.ArrayLike, tau: npt.ArrayLike, v_min: float, v_max: float
) -> tuple[FloatArray, FloatArray]:
    """Displacement and speed after ``tau`` s of acceleration ``a`` from ``v0``, speed clamped.

    ``v(t) = clip(v0 + a t, v_min, v_max)`` and the displacement is its integral:
    the vehicle accelerates until the bound is reached at ``t*``, then cruises. This
    single function serves the core (``tau = dt``) and the NGSIM export (``tau`` on
    the 10 Hz frame grid), so the frames lie exactly on the simulated motion.
    """
    v = np.asarray(v0, dtype=np.float64)
    acc = np.asarray(a, dtype=np.float64)
    t = np.asarray(tau, dtype=np.float64)
    bound = np.where(acc > 0, v_max, v_min)
    t_hit = np.divide(
        bound - v, acc, out=np.full(np.broadcast(v, acc).shape, np.inf), where=acc != 0
    )
    t_free = np.minimum(np.maximum(t_hit, 0.0), t)
    v_end = np.clip(v + acc * t_free, v_min, v_max)
    disp = v * t_free + 0.5 * acc * t_free * t_free + v_end * (t - t_free)
    return disp, v_end


class Observation:
    """The scene of every vehicle at a decision instant, arrays of shape (B, N[, 5]).

    Built by :func:`trafficval.sim.kernels.ring_scene` in (env, vehicle) order.
    """

    def __init__(self, arrays: dict[str, Any]) -> None:
        self._arrays = arrays
        self.states: IntArray = arrays["states"]

    @property
    def distance(self) -> IntArray:
        """Distance class per slot, (B, N, 5)."""
        return self._arrays["distance"]  # type: ignore[no-any-return]

    @property
    def motion(self) -> IntArray:
        """Motion class per slot, (B, N, 5)."""
        return self._arrays["motion"]  # type: ignore[no-any-return]

    @property
    def lane_position(self) -> IntArray:
        return self._arrays["lane_position"]  # type: ignore[no-any-return]

    @property
    def gap_m(self) -> FloatArray:
        """Gap per slot (NaN if absent), (B, N, 5)."""
        return self._arrays["gap_m"]  # type: ignore[no-any-return]

    @property
    def closing_mps(self) -> FloatArray:
        return self._arrays["closing_mps"]  # type: ignore[no-any-return]

    @property
    def index(self) -> IntArray:
        """Vehicle index (within the env) of the neighbour in each slot, -1 if none."""
        return self._arrays["index"]  # type: ignore[no-any-return]

    @property
    def front(self) -> IntArray:
        """Vehicle index (within the env) of the front neighbour, -1 if none."""
        return self._arrays["index"][:, :, Slot.FRONT]  # type: ignore[no-any-return]

    @property
    def front_distance(self) -> IntArray:
        """Distance class of the front slot, (B, N)."""
        return self._arrays["distance"][:, :, Slot.FRONT]  # type: ignore[no-any-return]


@dataclass(frozen=True)
class StepResult:
    """What one decision step did, arrays of shape (B, N).

    ``states``/``y_m``/``v_mps``/``lane`` are the start of the step; ``actions`` the
    chosen actions (E is charged on these); ``observed_actions`` what the data
    classifier (:func:`classify_action`) says of the realised motion, i.e. what an
    NGSIM ingest of the run recovers; they differ when a speed bound bites
    (``clamped``), a lane change is off the road (``blocked``) or a sampled maintain
    lands at ``|a| >= maintain_mps2``. ``v_end_mps``/``lane_end`` are the end of the
    motion, before colliders are re-placed; ``observation`` is the scene after it.
    """

    states: IntArray
    actions: IntArray
    observed_actions: IntArray
    accel_mps2: FloatArray
    y_m: FloatArray
    v_mps: FloatArray
    lane: IntArray
    v_end_mps: FloatArray
    lane_end: IntArray
    blocked: BoolArray
    clamped: BoolArray
    collided: BoolArray
    reward: FloatArray
    terms: RewardTerms
    observation: Observation


class BatchedSim:
    """B ring roads x N vehicles stepped together (see the module docstring).

    Parameters
    ----------
    n_envs : int
        Number of independent environments B.
    drivers : sequence of Driver, optional
        The driver models; default one level-0 driver.
    assignment : array of int, shape (B, N), optional
        Index into ``drivers`` of each vehicle's model, or :data:`EXTERNAL` for a
        vehicle whose actions the caller gives to :meth:`step`. Default: all 0.
    seed : int or SeedSequence, optional
        Root seed; environment b uses child b of ``SeedSequence(seed)``.
    sim, spaces, reward : configs
        Settings sections (defaults if omitted).
    external_level : int
        Level recorded in :attr:`levels` for external vehicles.
    """

    def __init__(
        self,
        n_envs: int = 1,
        *,
        drivers: Sequence[Driver] | None = None,
        assignment: npt.ArrayLike | None = None,
        seed: int | np.random.SeedSequence | None = None,
        sim: SimConfig | None = None,
        spaces: SpacesConfig | None = None,
        reward: RewardConfig | None = None,
        external_level: int = -1,
    ) -> None:
        self.sim = sim or SimConfig()
        self.spaces = spaces or SpacesConfig()
        self.reward_config = reward or RewardConfig()
        if self.sim.n_lanes != self.spaces.n_lanes:
            raise ValueError(
                f"sim.n_lanes = {self.sim.n_lanes} but spaces.n_lanes = {self.spaces.n_lanes}"
            )
        reach = (self.sim.v_max_mps - self.sim.v_min_mps) * self.sim.step_s
        if self.sim.road_length_m <= 2.0 * (reach + self.sim.vehicle_length_m):
            raise ValueError("sim.road_length_m too short for the collision test on the ring")
        self.n_envs = int(n_envs)
        self.n_vehicles = self.sim.n_vehicles
        if self.n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        self.drivers: list[Driver] = list(drivers) if drivers else [Level0Driver(self.spaces)]
        for d in self.drivers:
            dsp = getattr(d, "spaces", self.spaces)
            if dsp != self.spaces:
                raise ValueError(f"driver {getattr(d, 'name', d)!r} has another state space")
        shape = (self.n_envs, self.n_vehicles)
        asg = np.zeros(shape, np.int64) if assignment is None else np.asarray(assignment, np.int64)
        if asg.shape != shape:
            raise ValueError(f"assignment must have shape {shape}, got {asg.shape}")
        if asg.min() < EXTERNAL or asg.max() >= len(self.drivers):
            raise ValueError(f"assignment values must be in -1..{len(self.drivers) - 1}")
        self.assignment = asg
        self.external: BoolArray = asg == EXTERNAL
        level_of = np.array([d.level for d in self.drivers] + [external_level], dtype=np.int64)
        self.levels: IntArray = level_of[asg]  # the truth: vehicle -> driver level
        self.state_space = StateSpace(self.spaces)
        # a driver acts (and draws) in a step iff some vehicle is assigned to it
        self._assigned = [bool(np.any(asg == k)) for k in range(len(self.drivers))]
        self._compiled = _compiled_drivers(self.drivers, self._assigned, self.state_space.size)
        self._fp = step_parameters(self.sim, self.spaces, self.reward_config)
        self._given = np.full(shape, -1, dtype=np.int64)
        # columns of the external vehicles, (B, k), if every env has the same number k
        ext_counts = self.external.sum(axis=1)
        ext_cols = np.nonzero(self.external)[1]
        uniform = bool(np.all(ext_counts == ext_counts[0]))
        self._ext_cols = ext_cols.reshape(self.n_envs, -1) if uniform else None
        self._no_external = np.zeros((self.n_envs, 0), dtype=np.int64)
        self.t = 0
        self.y: FloatArray = np.zeros(shape)
        self.v: FloatArray = np.zeros(shape)
        self.lane: IntArray = np.ones(shape, dtype=np.int64)
        # rows of every env by (lane, position), kept by the kernels: it makes the next
        # step's sorts nearly linear (speed only, the results do not depend on it)
        self._lane_order: IntArray = np.tile(np.arange(self.n_vehicles), (self.n_envs, 1))
        self._generators: list[np.random.Generator] = []
        self._brng = BatchedGenerator([])
        self.observation: Observation
        self.reset(seed)

    # ------------------------------------------------------------------ setup
    @property
    def generators(self) -> list[np.random.Generator]:
        """The per-environment generators (env b draws only from the b-th)."""
        return self._generators

    def reset(self, seed: int | np.random.SeedSequence | None = None) -> Observation:
        """New random placement of every environment; reseed if ``seed`` is given.

        Without a seed the generators continue their streams (a new episode of the
        same run); the first reset of a sim built without a seed draws OS entropy.
        """
        if seed is not None or not self._generators:
            ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
            self.seed: int | Sequence[int] = ss.entropy  # type: ignore[assignment]
            self._generators = spawn_generators(ss, self.n_envs)
            self._brng = BatchedGenerator(self._generators)
        for b, rng in enumerate(self._generators):  # per env, once per episode
            self.y[b], self.v[b], self.lane[b] = self._place(rng)
        self.t = 0
        self.observation = self._observe()
        return self.observation

    def set_state(self, y: npt.ArrayLike, v: npt.ArrayLike, lane: npt.ArrayLike) -> Observation:
        """Impose positions, speeds and lanes (shape (B, N)), e.g. a hand-made scenario.

        Positions are taken modulo the ring, speeds must lie within the bounds and
        lanes on the road; the scene is recomputed. The random streams are untouched.
        """
        cfg = self.sim
        shape = (self.n_envs, self.n_vehicles)
        yy = np.mod(np.broadcast_to(np.asarray(y, dtype=np.float64), shape), cfg.road_length_m)
        vv = np.broadcast_to(np.asarray(v, dtype=np.float64), shape).copy()
        ll = np.broadcast_to(np.asarray(lane, dtype=np.int64), shape).copy()
        if vv.min() < cfg.v_min_mps - 1e-12 or vv.max() > cfg.v_max_mps + 1e-12:
            raise ValueError("speeds must lie within [v_min_mps, v_max_mps]")
        if ll.min() < 1 or ll.max() > cfg.n_lanes:
            raise ValueError(f"lanes must be in 1..{cfg.n_lanes}")
        self.y, self.v, self.lane = yy.copy(), vv, ll
        self.observation = self._observe()
        return self.observation

    def _place(self, rng: np.random.Generator) -> tuple[FloatArray, FloatArray, IntArray]:
        """Random non-overlapping placement of one environment.

        Lanes get ``N / n_lanes`` vehicles each (the remainder to random lanes);
        within a lane the front bumpers are random with at least
        ``min(2 * length, L / n)`` between consecutive ones (so no two overlap) and a
        random rotation of the ring. Speeds ~ N(v_init_mean, v_init_sd) clipped to
        the speed bounds.
        """
        cfg = self.sim
        n, nl, L = self.n_vehicles, cfg.n_lanes, cfg.road_length_m
        counts = np.full(nl, n // nl, dtype=np.int64)
        counts[rng.permutation(nl)[: n % nl]] += 1
        lane = rng.permutation(np.repeat(np.arange(1, nl + 1, dtype=np.int64), counts))
        y = np.zeros(n)
        for ln in range(1, nl + 1):  # lanes, not vehicles
            idx = np.flatnonzero(lane == ln)
            k = idx.size
            if k == 0:
                continue
            spacing = min(2.0 * cfg.vehicle_length_m, L / k)
            pts = np.sort(rng.uniform(0.0, L - k * spacing, k)) + spacing * np.arange(k)
            y[idx] = np.mod(pts + rng.uniform(0.0, L), L)
        v = np.clip(
            rng.normal(cfg.v_init_mean_mps, cfg.v_init_sd_mps, n), cfg.v_min_mps, cfg.v_max_mps
        )
        return y, v, lane

    # ------------------------------------------------------------------ stepping
    def given_actions(
        self, actions: npt.ArrayLike | None = None, external: npt.ArrayLike | None = None
    ) -> IntArray:
        """The imposed actions of a step, (B, N), -1 where the vehicle's driver acts.

        ``actions`` (B, N): entries >= 0 are imposed; ``external`` (B, k): the actions of
        the k :data:`EXTERNAL` vehicles of each env, in column order. Validated here.
        """
        given = self._imposed(actions).copy()
        if external is not None:
            ext, cols = self._external_actions(external)
            np.put_along_axis(given, cols, ext, axis=1)
        if given.max(initial=0) >= len(Action):
            raise ValueError(f"action ids must be in 0..{len(Action) - 1}")
        if (given[self.external] < 0).any():
            raise ValueError("external vehicles were given no action")
        return given

    def _imposed(self, actions: npt.ArrayLike | None) -> IntArray:
        """``actions`` as int64 of shape (B, N) (not copied if it is one), -1s if ``None``."""
        if actions is None:
            return self._given
        given = np.asarray(actions, dtype=np.int64)
        shape = (self.n_envs, self.n_vehicles)
        if given.shape != shape:
            raise ValueError(f"actions must have shape {shape}, got {given.shape}")
        return given

    def _external_actions(self, external: npt.ArrayLike) -> tuple[IntArray, IntArray]:
        """``(actions, columns)``, both (B, k): the external vehicles' actions and columns."""
        cols = self._ext_cols
        if cols is None:
            raise ValueError("external= needs the same number of external vehicles per env")
        ext = np.asarray(external, dtype=np.int64)
        if ext.size != cols.size:
            raise ValueError(
                f"external must hold {cols.shape[1]} actions per env, got shape {ext.shape}"
            )
        return np.ascontiguousarray(ext.reshape(cols.shape)), cols

    def choose(self, given: IntArray) -> IntArray:
        """Actions of every vehicle: the given ones (>= 0), the rest from the drivers.

        Every driver assigned to some vehicle acts on the states of all B x N vehicles
        and its actions are kept where it is assigned: a driver's random draws per step
        then depend neither on the assignment within the envs nor on the given actions.
        This is the definition the compiled step follows, and the path of drivers it
        cannot compile (anything but the level-0 rule and tabular policies).
        """
        out = given
        todo = given < 0
        states = self.observation.states
        for k, driver in enumerate(self.drivers):
            if self._assigned[k]:
                out = np.where(todo & (self.assignment == k), driver.act(states, self._brng), out)
        return out

    def step(
        self, actions: npt.ArrayLike | None = None, *, external: npt.ArrayLike | None = None
    ) -> StepResult:
        """One decision step of every environment.

        Parameters
        ----------
        actions : array of int, shape (B, N), optional
            Actions to impose; entries < 0 are left to the vehicle's driver.
        external : array of int, shape (B, k), optional
            Actions of the k :data:`EXTERNAL` vehicles of each env, in column order
            (e.g. the learner's action as ``a[:, None]``).
        """
        obs0 = self.observation
        y0, v0, lane0 = self.y, self.v, self.lane
        parts = self._advance(actions, external)
        self.y, self.v, self.lane = parts.y, parts.v, parts.lane
        self.observation = parts.observation
        self.t += 1
        return StepResult(
            states=obs0.states,
            actions=parts.actions,
            observed_actions=parts.observed,
            accel_mps2=parts.accel,
            y_m=y0,
            v_mps=v0,
            lane=lane0,
            v_end_mps=parts.v_end,
            lane_end=parts.lane_end,
            blocked=parts.blocked,
            clamped=parts.clamped,
            collided=parts.collided,
            reward=parts.terms.total,
            terms=parts.terms,
            observation=parts.observation,
        )

    # ------------------------------------------------------------------ internals
    # The step is one compiled kernel (trafficval.sim.kernels.step); tests/numpy_core.py
    # holds the numpy definition it is checked against, bit for bit.
    @property
    def _drivers_compiled(self) -> bool:
        """Whether the compiled step runs the drivers (else :meth:`choose` acts)."""
        return self._compiled[0].size > 0 or not self.drivers

    def _advance(self, actions: npt.ArrayLike | None, external: npt.ArrayLike | None) -> StepParts:
        """Actions, motion, collisions, re-placement, the new scene and the reward.

        See the module docstring for each part; the random draws are those of
        :meth:`choose`, :func:`~trafficval.spaces.sample_acceleration` and one uniform
        per collider (lane ``floor(u * n_lanes)``), in this order, from the env's
        streams, drawn inside the kernel. The actions are validated by the kernel,
        before it changes anything (:meth:`given_actions` says the same in numpy).
        """
        B, N = self.n_envs, self.n_vehicles
        kinds, slots, tables, cdfs = self._compiled
        ext, cols = self._no_external, self._no_external
        if not self._drivers_compiled:
            given = self.choose(self.given_actions(actions, external))
        else:
            given = self._imposed(actions)
            if external is not None:
                ext, cols = self._external_actions(external)
        normals, uniforms = self._brng.compiled
        fout = np.empty((kernels.N_FOUT, B, N))
        iout = np.empty((kernels.N_IOUT, B, N), np.int64)
        bout = np.empty((kernels.N_BOUT, B, N), np.bool_)
        sint = np.empty((3, B, N, N_SLOTS), np.int64)
        sflt = np.empty((2, B, N, N_SLOTS))
        vbar = np.empty(B)
        with kernels.PARALLEL_LOCK:
            status = kernels.step(
                given, ext, cols, self.external, self.assignment, kinds, slots, tables, cdfs,
                self.observation.states, normals, uniforms, self.y, self.v, self.lane,
                self.sim.n_lanes, self.spaces.lane_position, self._fp, EFFORT, fout, iout,
                bout, vbar, sint, sflt, self._lane_order,
            )  # fmt: skip
        if status:
            raise step_error(status)
        terms = RewardTerms(*fout[kernels.O_COLLISION : kernels.O_TOTAL + 1])
        return StepParts(
            actions=iout[kernels.I_ACT],
            accel=fout[kernels.O_ACCEL],
            lane_end=iout[kernels.I_LANE1],
            blocked=bout[kernels.B_BLOCKED],
            v_end=fout[kernels.O_V1],
            clamped=bout[kernels.B_CLAMPED],
            observed=iout[kernels.I_OBSERVED],
            collided=bout[kernels.B_COLLIDED],
            y=fout[kernels.O_Y],
            v=fout[kernels.O_V],
            lane=iout[kernels.I_LANE],
            observation=_observation(sint, sflt, iout[kernels.I_LANE_POS], iout[kernels.I_STATE]),
            terms=terms,
        )

    def _observe(self) -> Observation:
        """States of all vehicles: the ring scene and the spaces' classes, one kernel."""
        B, N = self.n_envs, self.n_vehicles
        sint = np.empty((3, B, N, N_SLOTS), np.int64)
        sflt = np.empty((2, B, N, N_SLOTS))
        lane_pos = np.empty((B, N), np.int64)
        states = np.empty((B, N), np.int64)
        with kernels.PARALLEL_LOCK:
            kernels.ring_scene(
                self.y, self.v, self.lane, self.sim.n_lanes, self.spaces.lane_position,
                self._fp, sint, sflt, lane_pos, states, self._lane_order,
            )  # fmt: skip
        return _observation(sint, sflt, lane_pos, states)


@dataclass(frozen=True)
class StepParts:
    """What :meth:`BatchedSim._advance` computes, arrays (B, N): see :class:`StepResult`."""

    actions: IntArray
    accel: FloatArray
    lane_end: IntArray
    blocked: BoolArray
    v_end: FloatArray
    clamped: BoolArray
    observed: IntArray
    collided: BoolArray
    y: FloatArray
    v: FloatArray
    lane: IntArray
    observation: Observation
    terms: RewardTerms


def step_error(status: int) -> ValueError:
    """The error of a non-zero status of :func:`trafficval.sim.kernels.step`."""
    if status == 1:
        return ValueError(f"action ids must be in 0..{len(Action) - 1}")
    return ValueError("external vehicles were given no action")


def _observation(
    sint: IntArray, sflt: FloatArray, lane_pos: IntArray, states: IntArray
) -> Observation:
    return Observation(
        {
            "index": sint[kernels.S_INDEX],
            "distance": sint[kernels.S_DISTANCE],
            "motion": sint[kernels.S_MOTION],
            "gap_m": sflt[kernels.S_GAP],
            "closing_mps": sflt[kernels.S_CLOSING],
            "lane_position": lane_pos,
            "states": states,
        }
    )


def step_parameters(sim: SimConfig, spaces: SpacesConfig, reward: RewardConfig) -> FloatArray:
    """The float settings of :func:`trafficval.sim.kernels.step`, in its ``F_`` layout."""
    k = kernels
    fp = np.empty(k.N_FP)
    for index, value in (
        (k.F_RING, sim.road_length_m), (k.F_DT, sim.step_s), (k.F_VMIN, sim.v_min_mps),
        (k.F_VMAX, sim.v_max_mps), (k.F_LENGTH, sim.vehicle_length_m),
        (k.F_MAINTAIN, spaces.maintain_mps2), (k.F_HARD, spaces.hard_mps2),
        (k.F_SD, spaces.maintain_sd_mps2), (k.F_LOW, spaces.accel_low_mps2),
        (k.F_HIGH, spaces.accel_high_mps2), (k.F_HBASE, spaces.hard_base_mps2),
        (k.F_HSD, spaces.hard_sd_mps2), (k.F_RES, POSITION_RESOLUTION_M),
        (k.F_SIGHT, spaces.sight_m), (k.F_FAR, spaces.far_m), (k.F_CLOSE, spaces.close_m),
        (k.F_STABLE, spaces.stable_mps), (k.F_WC, reward.w_collision),
        (k.F_WS, reward.w_speed), (k.F_WD, reward.w_distance), (k.F_WE, reward.w_effort),
    ):  # fmt: skip
        fp[index] = value
    return fp


def _compiled_drivers(
    drivers: Sequence[Driver], assigned: Sequence[bool], n_states: int
) -> tuple[IntArray, IntArray, IntArray, FloatArray]:
    """The drivers as data for the compiled step: ``(kinds, slots, tables, cdfs)``.

    Only drivers assigned to some vehicle are listed (kind -1 for the others, which
    neither act nor draw). Empty ``kinds`` if a driver is neither the level-0 rule nor
    a :class:`PolicyDriver`: :meth:`BatchedSim.choose` acts for all of them then.
    """
    kinds = np.full(len(drivers), -1, dtype=np.int64)
    slots = np.zeros(len(drivers), dtype=np.int64)
    tables: list[IntArray] = []
    cdfs: list[FloatArray] = []
    for k, d in enumerate(drivers):
        if not assigned[k]:
            continue
        if isinstance(d, Level0Driver):
            kinds[k], slots[k] = kernels.K_TABLE, len(tables)
            tables.append(level0_table(d.spaces))
        elif isinstance(d, PolicyDriver):
            kinds[k], slots[k] = kernels.K_CDF, len(cdfs)
            cdfs.append(d._cdf)
        else:  # choose() draws for every driver, the kernel for the motion only
            e = np.zeros(0, dtype=np.int64)
            return e, e, np.zeros((0, n_states), np.int64), np.zeros((0, 1, 1))
    tab = np.stack(tables) if tables else np.zeros((0, n_states), np.int64)
    cdf = np.stack(cdfs) if cdfs else np.zeros((0, n_states, N_ACTIONS - 1))
    return kinds, slots, tab, cdf
