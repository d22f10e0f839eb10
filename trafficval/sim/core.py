"""The batched ring-road simulator: B independent environments x N vehicles as arrays.

Each environment is a straight road of ``spaces.n_lanes`` lanes closed into a ring of
``road_length_m`` (so the density stays constant without inflow/outflow models).
Vehicles are points at their front bumper ``y`` in [0, L) with a length, a speed and a
1-based lane (1 = leftmost). One call of :meth:`BatchedSim.step` is one decision step
of ``step_s`` seconds for every vehicle of every environment; the parts live by domain:

1. every vehicle picks an action: from its driver (:mod:`trafficval.sim.drivers`) or,
   for vehicles assigned :data:`~trafficval.sim.drivers.EXTERNAL`, from the caller
   (the learner);
2. it moves (:mod:`trafficval.sim.motion`: the sampled acceleration, the kinematics
   with consistent speed bounds, lane changes);
3. collisions and the re-placement of colliders (:mod:`trafficval.sim.motion`);
4. the scene: the neighbours of all B*N vehicles and their state ids
   (:mod:`trafficval.sim.scene`, with the quantisers of :mod:`trafficval.spaces` that
   the NGSIM ingest uses), after re-placement: it is the state the step leads to;
5. the reward (:mod:`trafficval.sim.reward`): S from the speed reached at the end of
   the motion against the environment's mean of those speeds (before re-placement), D
   from the front slot of the new state, E from the chosen action.

Random numbers: :mod:`trafficval.sim.streams`. The hot path has no Python loop over
vehicles: a step is one compiled kernel (:func:`trafficval.sim.kernels.step`), parallel
over the environments; ``tests/support/numpy_sim.py`` runs the same step with the
numpy definitions of every part, and the tests require identical runs from both.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from trafficval.config import Config, RewardConfig, SimConfig, SpacesConfig
from trafficval.sim import kernels
from trafficval.sim.drivers import EXTERNAL, Driver, DriverTables, choose, driver_tables
from trafficval.sim.layout import (
    SimArrays,
    StepBuffers,
    VehicleState,
    empty_blocks,
    step_parameters,
    views_of,
)
from trafficval.sim.level0 import Level0Driver
from trafficval.sim.reward import RewardTerms
from trafficval.sim.scene import Observation, empty_observation, ring_scene
from trafficval.sim.streams import BatchedGenerator, spawn_generators
from trafficval.spaces import Action, StateSpace, quantiser

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class StepResult:
    """What one decision step did, arrays of shape (B, N).

    ``states``/``y_m``/``v_mps``/``lane`` are the start of the step; ``actions`` the
    chosen actions (E is charged on these); ``observed_actions`` what the data
    classifier (:func:`~trafficval.spaces.classify_action`) says of the realised motion,
    i.e. what an NGSIM ingest of the run recovers; they differ when a speed bound bites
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

    @classmethod
    def of(cls, start: VehicleState, out: StepBuffers, scene: Observation) -> StepResult:
        """The result of a compiled step that started at ``start``."""
        return cls(
            states=start.states, actions=out.actions, observed_actions=out.observed_actions,
            accel_mps2=out.accel_mps2, y_m=start.y_m, v_mps=start.v_mps, lane=start.lane,
            v_end_mps=out.v_end_mps, lane_end=out.lane_end, blocked=out.blocked,
            clamped=out.clamped, collided=out.collided, reward=out.total,
            terms=RewardTerms(out.collision, out.speed, out.distance, out.effort, out.total),
            observation=scene,
        )  # fmt: skip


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
        Settings sections (defaults if omitted); :meth:`from_config` takes them from a
        :class:`~trafficval.config.Config`.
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
        self.sim.check_fits(self.spaces.n_lanes)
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
        self.driver_tables: DriverTables = driver_tables(self.drivers, asg, self.state_space.size)
        self.params = step_parameters(self.sim, self.spaces, self.reward_config)
        self.quantiser = quantiser(self.spaces)
        self._no_actions = np.full(shape, -1, dtype=np.int64)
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
        self._sim_arrays = self._arrays()
        # the same bundles as plain tuples, for the per-step call (kernels.step says why)
        self._sim_tuple = tuple(self._sim_arrays)
        self._params_tuple = tuple(self.params)
        self._quantiser_tuple = tuple(self.quantiser)
        self._generators: list[np.random.Generator] = []
        self._brng = BatchedGenerator([])
        self.observation: Observation
        self.reset(seed)

    @classmethod
    def from_config(
        cls,
        config: Config,
        n_envs: int = 1,
        *,
        drivers: Sequence[Driver] | None = None,
        assignment: npt.ArrayLike | None = None,
        seed: int | np.random.SeedSequence | None = None,
        external_level: int = -1,
    ) -> BatchedSim:
        """A simulator with the ``sim``, ``spaces`` and ``reward`` sections of ``config``."""
        return cls(
            n_envs, drivers=drivers, assignment=assignment, seed=seed, sim=config.sim,
            spaces=config.spaces, reward=config.reward, external_level=external_level,
        )  # fmt: skip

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
        if ll.min() < 1 or ll.max() > self.spaces.n_lanes:
            raise ValueError(f"lanes must be in 1..{self.spaces.n_lanes}")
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
        n, nl, L = self.n_vehicles, self.spaces.n_lanes, cfg.road_length_m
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
            return self._no_actions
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
        :func:`trafficval.sim.drivers.choose`: the definition the compiled step
        follows, and the path of drivers it cannot compile.
        """
        return choose(self.drivers, self.assignment, given, self.observation.states, self._brng)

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
        start = self.vehicle_state()
        out, scene = self._advance(actions, external)
        self.adopt(out.y_m, out.v_mps, out.lane, scene, steps=1)
        return StepResult.of(start, out, scene)

    # ------------------------------------------------------------------ compiled path
    def vehicle_state(self) -> VehicleState:
        """Positions, speeds, lanes and states now, as the compiled step reads them."""
        return VehicleState(self.y, self.v, self.lane, self.observation.states)

    def kernel_state(self) -> SimArrays:
        """The run's fixed arrays, for a compiled loop over steps (with :attr:`streams`)
        (:func:`trafficval.sim.kernels.step`; :func:`trafficval.rl.episode.run_episode`).

        The arrays are the simulator's own (the lane order is updated in place by the
        kernels); :meth:`adopt` takes the state a compiled loop ends in.

        Raises
        ------
        ValueError
            If a driver is not one the compiled step runs (the level-0 rule, tabular
            policies): :meth:`step` then lets the drivers act from Python.
        """
        if not self.driver_tables.compiled:
            raise ValueError(
                "a compiled loop needs drivers the compiled step runs (level 0, policies)"
            )
        return self._sim_arrays

    @property
    def streams(self) -> Any:
        """The rings' streams as one numba typed list (ring b's normals at b, its uniforms
        at B + b), for a compiled loop (with :meth:`kernel_state`); drawing from them
        advances :attr:`generators`' children."""
        return self._brng.compiled

    @property
    def external_columns(self) -> IntArray | None:
        """Columns (B, k) of the external vehicles, ``None`` unless every ring has k."""
        return self._ext_cols

    def adopt(
        self, y: FloatArray, v: FloatArray, lane: IntArray, scene: Observation, *, steps: int
    ) -> None:
        """Take the state ``steps`` compiled steps led to (positions, speeds, lanes, scene)."""
        self.y, self.v, self.lane = y, v, lane
        self.observation = scene
        self.t += int(steps)

    def spread_columns(self, n: int) -> None:
        """Move columns ``0..n-1`` to vehicles spread over lanes and positions.

        In every ring the vehicles are ordered by (lane, position); the vehicles at ranks
        ``(j + 1/2) N / n`` move into columns ``0..n-1`` (the others keep their relative
        column order). A permutation of who is where: positions, speeds and lanes of the
        ring are unchanged as a set. Training puts its learners in those columns, so they
        start spread over all lanes and along the ring.
        """
        B, N = self.n_envs, self.n_vehicles
        key = self.lane * (2.0 * self.sim.road_length_m) + self.y
        order = np.argsort(key, axis=1, kind="stable")
        ranks = ((np.arange(n) + 0.5) * N / n).astype(np.int64)
        chosen = order[:, ranks]
        rest = np.ones((B, N), dtype=bool)
        rest[np.arange(B)[:, None], chosen] = False
        perm = np.concatenate([chosen, np.nonzero(rest)[1].reshape(B, N - n)], axis=1)
        self.set_state(
            np.take_along_axis(self.y, perm, axis=1),
            np.take_along_axis(self.v, perm, axis=1),
            np.take_along_axis(self.lane, perm, axis=1),
        )

    # ------------------------------------------------------------------ internals
    def _advance(
        self, actions: npt.ArrayLike | None, external: npt.ArrayLike | None
    ) -> tuple[StepBuffers, Observation]:
        """Actions, motion, collisions, re-placement, the new scene and the reward.

        The random draws are those of :meth:`choose`,
        :func:`~trafficval.sim.motion.sample_acceleration` and one uniform per collider
        (lane ``floor(u * n_lanes)``), in this order, from the env's streams, drawn
        inside the kernel. The actions are validated by the kernel, before it changes
        anything (:meth:`given_actions` says the same in numpy).
        """
        ext = self._no_external
        if not self.driver_tables.compiled:
            given = self.choose(self.given_actions(actions, external))
        else:
            given = self._imposed(actions)
            if external is not None:
                ext, _ = self._external_actions(external)
        blocks = empty_blocks(self.n_envs, self.n_vehicles)
        with kernels.PARALLEL_LOCK:
            status = kernels.step(
                given, ext, self._sim_tuple, self._brng.compiled,
                (self.y, self.v, self.lane, self.observation.states), self._params_tuple,
                self._quantiser_tuple, tuple(blocks),
            )  # fmt: skip
        if status:
            raise step_error(status)
        return views_of(blocks)

    def _arrays(self) -> SimArrays:
        """:meth:`kernel_state`, whatever the drivers (with no compiled drivers the
        kernel gets the actions chosen by :meth:`choose`): made once, in ``__init__``."""
        cols = self._ext_cols if self._ext_cols is not None else self._no_external
        t = self.driver_tables
        return SimArrays(
            assignment=self.assignment, external=self.external, ext_cols=cols,
            no_actions=self._no_actions, kinds=t.kinds, slots=t.slots, tables=t.tables,
            cdfs=t.cdfs, order=self._lane_order,
        )  # fmt: skip

    def _observe(self) -> Observation:
        """States of all vehicles: the ring scene and the spaces' classes, one kernel."""
        scene = empty_observation(self.n_envs, self.n_vehicles)
        with kernels.PARALLEL_LOCK:
            ring_scene(
                self.y, self.v, self.lane, self.params, self.quantiser, scene, self._lane_order
            )
        return scene


def step_error(status: int) -> ValueError:
    """The error of a non-zero status of :func:`trafficval.sim.kernels.step`."""
    if status == 1:
        return ValueError(f"action ids must be in 0..{len(Action) - 1}")
    return ValueError("external vehicles were given no action")
