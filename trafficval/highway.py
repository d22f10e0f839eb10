"""Level-k drivers for any highway-env environment: :class:`LevelKVehicle`.

The people who would use trafficval's models most, autonomous-driving researchers who
test a policy against human-like traffic, already work in highway-env. This module lets
them put level-k drivers into ``highway-v0``, ``merge-v0`` or any other environment
that creates its traffic from ``config["other_vehicles_type"]``::

    import gymnasium as gym
    from trafficval.highway import use_policies

    use_policies("policies")            # the folder `trafficval train` wrote
    env = gym.make("highway-v0", config={
        "other_vehicles_type": "trafficval.highway.LevelKVehicle", "lanes_count": 5})

What a :class:`LevelKVehicle` does is what a trafficval driver does in the simulator,
in the same words as the NGSIM data (DESIGN.md, "The one idea that holds it together"):

* **It sees** the five neighbour slots (front, front_left, front_right, rear_left,
  rear_right: :data:`trafficval.scene.SLOT_GEOMETRY`) on highway-env's road: the gap is
  the absolute difference of front-bumper positions along the lane (NGSIM's
  ``Space_Headway``), the closing speed ``c = -d(gap)/dt`` is computed from the two
  speeds along the lane, a slot that is empty or beyond the sight range is NaN, and
  these go through :func:`trafficval.spaces.observe`, the one quantiser of the data and
  the simulator (:func:`observe_road`). Lanes are numbered from the left, 1-based, as
  NGSIM numbers them (highway-env's lane id 0 is the leftmost lane).
* **It decides** once per decision step (the policies' ``sim.step_s``, 1 s by default),
  whatever highway-env's simulation and policy frequencies: by the time elapsed on its
  own clock, so a 15 Hz simulation with a 1 Hz ego and a 5 Hz one with a 2 Hz ego both
  see it act once a second. The action is drawn from its policy's row ``pi(.|s)`` (or
  the level-0 rule) with its own seedable :class:`numpy.random.Generator`.
* **It moves** as the simulator moves a vehicle: the action samples an acceleration
  exactly as :func:`trafficval.sim.motion.sample_acceleration` does (the same function,
  the same draws), held over the step, the speed kept in the policies'
  ``[sim.v_min_mps, sim.v_max_mps]``; a lane change keeps the speed and sets
  highway-env's ``target_lane_index`` one lane over, so its lateral controller steers
  there (it completes within the step); a move off the road (or into a lane that cannot
  be reached, e.g. a forbidden merge lane) is refused and the vehicle keeps its lane at
  a = 0, as in the simulator. With ``sim.safe_following`` (the default the policies are
  trained with) the simulator's two safety rules apply too (:mod:`trafficval.sim.safety`:
  the Gipps safe speed behind the leader, and the lane-change gap check), computed by
  the same functions on highway-env's neighbours.

Which drivers new vehicles are is set once with :func:`use_policies` (the level-0 rule
and trained levels from a folder, each new vehicle drawing its level from the mixture
weights; :func:`current_traffic` returns it). Every decision is kept in
:attr:`LevelKVehicle.decisions`, so a test or an experiment can check what the traffic
saw and chose.

What stays the simulator's and may surprise in highway-env: the speed floor
``sim.v_min_mps`` (10 km/h; on the training ring nobody stops), so a level-k vehicle does
not come to a halt behind a stopped car or merge-v0's obstacle (``use_policies(...,
sim=...)`` sets other bounds); and a decision holds for the whole step, so a car that
brakes hard just after it is met a second late, as in the simulator.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
from highway_env.road.road import LaneIndex, Road
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle

from trafficval.config import SimConfig, SpacesConfig
from trafficval.policy import Policy, PolicyError, check_one_run, find_policies, load_policy
from trafficval.scene import SLOT_GEOMETRY
from trafficval.sim.drivers import Driver, driver_for
from trafficval.sim.motion import advance, sample_acceleration
from trafficval.sim.safety import safe_end_speed
from trafficval.spaces import N_SLOTS, Action, observe
from trafficval.synth import mixture_weights

FloatArray = npt.NDArray[np.float64]

CLOCK_TOL_S = 1e-6
"""Slack of the decision clock: 15 frames of 1/15 s add up to 0.9999999999999999 s."""

_LEFT, _RIGHT = int(Action.MOVE_LEFT), int(Action.MOVE_RIGHT)


# ----------------------------------------------------------------------------- seeing
class RoadObservation(NamedTuple):
    """What a vehicle sees of highway-env's road, in the words of the data.

    ``gap_m`` and ``closing_mps`` have shape (5,) in :class:`~trafficval.spaces.Slot`
    order, NaN for an empty slot or one beyond the sight range; ``lane`` is 1-based
    from the left; ``distance``, ``motion`` (5,), ``lane_pos`` and ``state`` are
    :func:`trafficval.spaces.observe` of them.
    """

    gap_m: FloatArray
    closing_mps: FloatArray
    lane: int
    speed_mps: float
    distance: npt.NDArray[np.int64]
    motion: npt.NDArray[np.int64]
    lane_pos: int
    state: int


class _Seen(NamedTuple):
    """A road object on a lane: its front bumper and speed along the lane (m, m/s)."""

    obj: Any
    front_m: float
    v_mps: float


def ngsim_lane(lane_id: int, edge_lanes: int, n_lanes: int) -> int:
    """The 1-based lane number (NGSIM's, 1 = leftmost) of highway-env lane ``lane_id``.

    On a road of ``n_lanes`` lanes (the policies' ``spaces.n_lanes``) this is
    ``lane_id + 1``. The state holds only the lane *position* (leftmost, middle,
    rightmost), which tells a policy that a move off the road is impossible; so on a
    road of another width (merge-v0 has 2 and 3 lanes, highway-v0 4 by default) the
    leftmost lane maps to 1, the rightmost to ``n_lanes`` and the others into
    ``2..n_lanes - 1``, and the position is right whatever the width. A one-lane road is
    lane 1 (leftmost): a move left is refused there like a move right.
    """
    if lane_id <= 0:
        return 1
    if lane_id >= edge_lanes - 1:
        return n_lanes
    return min(lane_id + 1, n_lanes - 1)


def _along(lane: Any, obj: Any, offset: float = 0.0) -> tuple[float, float]:
    """Front-bumper position and speed of ``obj`` along ``lane`` (plus ``offset`` m)."""
    s = float(lane.local_coordinates(obj.position)[0])
    heading = float(lane.heading_at(s))
    v = float(obj.speed) * math.cos(float(obj.heading) - heading)
    return s + offset + float(obj.LENGTH) / 2.0, v


def _chain(road: Road, lane_index: LaneIndex) -> dict[LaneIndex, tuple[Any, float]]:
    """The lane ``lane_index`` and its continuations before and after, with the offset
    that puts their longitudinal coordinates into its frame.

    A vehicle just past the end of a road segment (merge-v0's a->b->c->d) is still the
    one ahead; the continuation is the lane of the same id on the next / previous
    segment, or the only lane of a one-lane segment (a ramp).
    """
    graph = road.network.graph
    _from, _to, _id = lane_index
    lane = road.network.get_lane(lane_index)
    out: dict[LaneIndex, tuple[Any, float]] = {lane_index: (lane, 0.0)}

    def same(lanes: Sequence[Any]) -> int | None:
        if _id < len(lanes):
            return int(_id)
        return 0 if len(lanes) == 1 else None

    for nxt, lanes in graph.get(_to, {}).items():
        k = same(lanes)
        if k is not None:
            out.setdefault((_to, nxt, k), (lanes[k], float(lane.length)))
    for prv, to_dict in graph.items():
        lanes = to_dict.get(_from)
        if lanes:
            k = same(lanes)
            if k is not None:
                out.setdefault((prv, _from, k), (lanes[k], -float(lanes[k].length)))
    return out


def _others(road: Road, vehicle: Any) -> list[Any]:
    """Everything a driver can run into: the other vehicles and the solid objects
    (merge-v0's obstacle at the end of its ramp), not landmarks."""
    objs = [v for v in road.vehicles if v is not vehicle]
    return objs + [o for o in road.objects if getattr(o, "solid", False)]


def _lane_scan(
    road: Road, vehicle: Any, lane_index: LaneIndex, *, with_changers: bool = False
) -> tuple[_Seen, _Seen | None, _Seen | None]:
    """The ego projected on ``lane_index`` and the nearest object ahead and behind on it.

    An object is on the lane when its ``lane_index`` (highway-env's closest lane, what
    NGSIM's lane id is) is the lane or one of its continuations; ``with_changers`` adds
    the vehicles heading into it (``target_lane_index``), as the simulator's lane-change
    check counts them. "Ahead" is a strictly larger front-bumper position; a tie is
    behind (DESIGN.md, Slots).
    """
    chain = _chain(road, lane_index)
    lane = chain[lane_index][0]
    ego = _Seen(vehicle, *_along(lane, vehicle))
    ahead: _Seen | None = None
    behind: _Seen | None = None
    for obj in _others(road, vehicle):
        key = obj.lane_index
        if key not in chain and with_changers:
            target = getattr(obj, "target_lane_index", None)
            key = target if target in chain else key
        if key not in chain:
            continue
        on, offset = chain[key]
        seen = _Seen(obj, *_along(on, obj, offset))
        if seen.front_m > ego.front_m:
            if ahead is None or seen.front_m < ahead.front_m:
                ahead = seen
        elif behind is None or seen.front_m > behind.front_m:
            behind = seen
    return ego, ahead, behind


def _side(road: Road, lane_index: LaneIndex, offset: int) -> LaneIndex | None:
    """The lane ``offset`` (-1 left, +1 right) of ``lane_index`` on its segment, if any."""
    _from, _to, _id = lane_index
    k = int(_id) + offset
    if 0 <= k < len(road.network.graph[_from][_to]):
        return (_from, _to, k)
    return None


def neighbour_table(vehicle: Any, spaces: SpacesConfig) -> tuple[FloatArray, FloatArray, int]:
    """Gaps and closing speeds of the five slots of ``vehicle`` and its 1-based lane.

    The definitions of the data (:mod:`trafficval.scene`): gap = |difference of front
    bumpers| along the lane, closing speed ``v_ego - v_other`` for a vehicle ahead and
    ``v_other - v_ego`` for one behind (so ``c > 0``: the gap shrinks), both NaN for an
    empty slot or a gap beyond ``spaces.sight_m``. The adjacent lanes are seen in their
    own coordinates, the ego projected onto them (as highway-env's
    ``Road.neighbour_vehicles`` projects it).
    """
    road = vehicle.road
    gap = np.full(N_SLOTS, np.nan)
    closing = np.full(N_SLOTS, np.nan)
    scans: dict[int, tuple[_Seen, _Seen | None, _Seen | None]] = {}
    for slot, dlane, is_ahead in SLOT_GEOMETRY:
        lane_index = vehicle.lane_index if dlane == 0 else _side(road, vehicle.lane_index, dlane)
        if lane_index is None:
            continue
        if dlane not in scans:
            scans[dlane] = _lane_scan(road, vehicle, lane_index)
        ego, ahead, behind = scans[dlane]
        other = ahead if is_ahead else behind
        if other is None:
            continue
        g = abs(other.front_m - ego.front_m)
        if g > spaces.sight_m:
            continue
        gap[slot] = g
        closing[slot] = ego.v_mps - other.v_mps if is_ahead else other.v_mps - ego.v_mps
    _from, _to, _id = vehicle.lane_index
    lane = ngsim_lane(int(_id), len(road.network.graph[_from][_to]), spaces.n_lanes)
    return gap, closing, lane


def observe_road(vehicle: Any, spaces: SpacesConfig) -> RoadObservation:
    """The state of ``vehicle`` on its highway-env road, by :func:`trafficval.spaces.observe`.

    The own speed is always passed (``speed_mps``), so a policy trained with
    ``spaces.own_speed`` on sees its speed class and one trained without ignores it.
    """
    gap, closing, lane = neighbour_table(vehicle, spaces)
    speed = float(vehicle.speed)
    d, m, lp, st = observe(gap[None, :], closing[None, :], [lane], spaces, speed_mps=[speed])
    return RoadObservation(gap, closing, lane, speed, d[0], m[0], int(lp[0]), int(st[0]))


# ------------------------------------------------------------------------ the drivers
@dataclass
class LevelKTraffic:
    """The drivers new :class:`LevelKVehicle` instances are drawn from (:func:`use_policies`).

    ``drivers[k]`` drives level ``levels[k]`` and a new vehicle takes it with probability
    ``weights[k]``; ``spaces`` is the policies' state space (what the vehicles observe)
    and ``sim`` the simulator settings they were trained with (decision step, speed
    bounds, safety rules). Each vehicle gets its own random stream, spawned from
    ``seed`` in the order the vehicles are created, so a seeded environment with a
    seeded traffic repeats itself.
    """

    levels: tuple[int, ...]
    weights: tuple[float, ...]
    drivers: tuple[Driver, ...]
    spaces: SpacesConfig
    sim: SimConfig
    source: str
    seed: int | None
    seeds: np.random.SeedSequence = dataclasses.field(repr=False)
    rng: np.random.Generator = dataclasses.field(repr=False)
    created: int = 0

    def __deepcopy__(self, memo: dict[int, Any]) -> LevelKTraffic:
        # one registry shared by every copy: a deep copy of an environment (highway-env's
        # planners copy it) must not copy the policies' tables with each vehicle
        return self

    def driver(self, level: int) -> Driver:
        """The driver of ``level``; a :class:`ValueError` names the levels there are."""
        if level not in self.levels:
            raise ValueError(f"no level {level} in the traffic of {self.source} "
                             f"(levels {list(self.levels)})")  # fmt: skip
        return self.drivers[self.levels.index(level)]

    def draw(self) -> tuple[int, np.random.Generator]:
        """A new vehicle's level (from the mixture) and its own random stream."""
        k = int(self.rng.choice(len(self.levels), p=np.asarray(self.weights)))
        self.created += 1
        return self.levels[k], np.random.default_rng(self.seeds.spawn(1)[0])


_TRAFFIC: LevelKTraffic | None = None


def _folder_policies(
    folder: Path, levels: Sequence[int] | None
) -> tuple[dict[int, Policy], tuple[int, ...]]:
    """The trained policies of ``folder`` for ``levels`` (default: every level there, with
    the level-0 rule), checked to be of one training run and one state space."""
    stems = find_policies(folder)  # PolicyError naming the folder if it is not one
    policies: dict[int, Policy] = {}
    loaded = []
    for stem in stems:
        pol = load_policy(stem)  # PolicyError naming the file: missing half, corrupt, ...
        loaded.append((stem.with_suffix(".json"), pol.metadata))
        if pol.level >= 1:
            policies[pol.level] = pol
    check_one_run(folder, loaded)
    if levels is None:
        if not policies:
            raise PolicyError(
                f"{folder}: no trained policies (level-K.json/.npz, K >= 1) found; train them "
                f"with 'trafficval train --out {folder}', or use levels=[0] for the level-0 rule"
            )
        levels = (0, *sorted(policies))
    wanted = tuple(int(k) for k in levels)
    missing = sorted({k for k in wanted if k != 0} - set(policies))
    if missing:
        have = sorted(policies) or "none"
        raise PolicyError(
            f"{folder}: no policy for level(s) {missing} (trained levels there: {have}; train "
            f"them with 'trafficval train --levels {max(missing)} --out {folder}')"
        )
    return {k: policies[k] for k in wanted if k != 0}, wanted


def _sim_of(policies: Mapping[int, Policy], where: str) -> SimConfig:
    """The simulator settings the policies were trained with (their ``sim`` metadata),
    else the defaults; a :class:`PolicyError` if two policies disagree."""
    found: SimConfig | None = None
    for pol in policies.values():
        raw = pol.metadata.get("sim")
        if not isinstance(raw, dict):
            continue
        try:
            sim = SimConfig(**raw)
        except (TypeError, ValueError) as exc:
            raise PolicyError(f"{where}: {pol.label} has bad sim metadata ({exc})") from None
        if found is not None and sim != found:
            raise PolicyError(f"{where}: the policies were trained with different sim settings")
        found = sim
    return found or SimConfig()


def use_policies(
    folder: str | Path | Mapping[int, Policy | None] | None,
    levels: Sequence[int] | None = None,
    weights: Sequence[float] | None = None,
    seed: int | None = None,
    *,
    spaces: SpacesConfig | None = None,
    sim: SimConfig | None = None,
) -> LevelKTraffic:
    """Set which drivers the :class:`LevelKVehicle` instances created from now on are.

    Parameters
    ----------
    folder : path, mapping or None
        A folder of trained policies (``trafficval train --out FOLDER``: ``level-K.json``
        and ``.npz``); or a mapping level -> :class:`~trafficval.policy.Policy` (``None``
        for the level-0 rule), for policies made in Python; or ``None`` with
        ``levels=[0]``: the level-0 rule needs no file.
    levels : sequence of int, optional
        The levels of the traffic; level 0 is always the fixed rule of DESIGN.md
        (:class:`~trafficval.sim.level0.Level0Driver`). By default level 0 and every
        trained level of the folder (or every key of the mapping).
    weights : sequence of float, optional
        One positive weight per level, in ``levels``' order: each new vehicle draws its
        level with these probabilities (normalised). By default an equal mixture.
    seed : int, optional
        Root of the random streams: the level draws and every vehicle's own stream of
        action and acceleration draws. ``None``: fresh entropy.
    spaces : SpacesConfig, optional
        The state space; only for level-0-only traffic (trained policies bring theirs,
        and a different one is refused).
    sim : SimConfig, optional
        Overrides the simulator settings recorded in the policies (decision step
        ``step_s``, speed bounds, ``safe_following`` and its parameters).

    Returns
    -------
    LevelKTraffic
        The traffic now in use (also what :func:`current_traffic` returns).

    Raises
    ------
    PolicyError
        A folder that does not exist, holds no policy of a requested level, a corrupt or
        incomplete policy file, policies of two training runs or two state spaces: one
        line naming the folder or the file.
    ValueError
        Bad levels or weights.
    """
    global _TRAFFIC
    trained: dict[int, Policy]
    wanted: tuple[int, ...]
    if folder is None:
        if levels is None or any(int(k) != 0 for k in levels):
            raise ValueError("without a policy folder only the level-0 rule can drive: "
                             "use_policies(None, levels=[0])")  # fmt: skip
        trained, wanted, source = {}, (0,), "the level-0 rule"
    elif isinstance(folder, Mapping):
        given = {int(k): p for k, p in folder.items()}
        wanted = tuple(int(k) for k in (sorted(given) if levels is None else levels))
        missing = sorted(k for k in wanted if k != 0 and given.get(k) is None)
        if missing:
            raise ValueError(f"no policy given for level(s) {missing}")
        trained = {k: p for k in wanted if k != 0 and (p := given[k]) is not None}
        source = "the given policies"
    else:
        trained, wanted = _folder_policies(Path(folder), levels)
        source = str(folder)
    if not wanted or len(set(wanted)) != len(wanted) or min(wanted) < 0:
        raise ValueError(f"levels must be distinct and >= 0, got {list(wanted)}")
    w = tuple(mixture_weights(wanted, weights))
    spaces_found = {p.spaces for p in trained.values()}
    if len(spaces_found) > 1:
        raise PolicyError(f"{source}: the policies have different state spaces")
    pol_spaces = spaces_found.pop() if spaces_found else (spaces or SpacesConfig())
    if spaces is not None and spaces != pol_spaces:
        raise PolicyError(f"{source}: the policies' state space differs from the given spaces")
    sim_cfg = sim or _sim_of(trained, source)
    drivers = tuple(driver_for(trained.get(k), pol_spaces) for k in wanted)
    seeds = np.random.SeedSequence(seed)
    _TRAFFIC = LevelKTraffic(
        levels=wanted, weights=w, drivers=drivers, spaces=pol_spaces, sim=sim_cfg,
        source=source, seed=seed, seeds=seeds, rng=np.random.default_rng(seeds.spawn(1)[0]),
    )  # fmt: skip
    return _TRAFFIC


def current_traffic() -> LevelKTraffic:
    """The traffic :func:`use_policies` set; a :class:`RuntimeError` says how if none is."""
    if _TRAFFIC is None:
        raise RuntimeError(
            "no level-k traffic set: call trafficval.highway.use_policies(FOLDER) (a folder "
            "of 'trafficval train') or use_policies(None, levels=[0]) (the level-0 rule) "
            "before highway-env creates LevelKVehicles"
        )
    return _TRAFFIC


# ------------------------------------------------------------------------ the vehicle
class Decision(NamedTuple):
    """One decision of a :class:`LevelKVehicle`: what it saw, chose and did.

    ``action`` is the policy's choice (a refused lane change is still the choice: the
    policy is tested on what it chooses); ``sampled_mps2`` the acceleration
    :func:`~trafficval.sim.motion.sample_acceleration` drew for it and ``accel_mps2``
    the one applied over the step (after the safe-speed rule); ``moved`` the lane
    change made (-1 left, +1 right, 0 none or refused).
    """

    time_s: float
    level: int
    state: int
    action: int
    sampled_mps2: float
    accel_mps2: float
    lane: int
    speed_mps: float
    moved: int


class LevelKVehicle(IDMVehicle):
    """A highway-env vehicle driven by a trafficval level-k policy (module docstring).

    A subclass of highway-env's :class:`IDMVehicle` so that environments that build
    their traffic from ``other_vehicles_type`` (``create_random``, ``create_from``,
    ``randomize_behavior``, the constructor with ``speed=``) and IDM neighbours that
    reason about it (``target_speed``, ``target_lane_index``) work unchanged; but its
    acceleration and lane changes are the policy's, decided once per decision step, and
    its IDM/MOBIL are never used. Its level is drawn from the traffic set by
    :func:`use_policies` when it is created (:meth:`set_level` changes it).
    """

    def __init__(
        self,
        road: Road,
        position: Any,
        heading: float = 0,
        speed: float = 0,
        target_lane_index: LaneIndex | None = None,
        target_speed: float | None = None,
        route: Any = None,
        enable_lane_change: bool = True,
        timer: float | None = None,
        *,
        copy_of: LevelKVehicle | None = None,
    ) -> None:
        super().__init__(road, position, heading, speed, target_lane_index, target_speed,
                         route, enable_lane_change, timer)  # fmt: skip
        if copy_of is None:
            traffic = current_traffic()
            level, rng = traffic.draw()
        else:  # a snapshot (highway-env's trajectory history): the same driver, no draw
            traffic, level, rng = copy_of.traffic, copy_of.level, copy_of.rng
        self.traffic: LevelKTraffic = traffic
        self.level: int = level
        self.driver: Driver = traffic.driver(level)
        self.rng: np.random.Generator = rng
        self.clock_s: float = 0.0
        self.next_decision_s: float = 0.0
        self.accel_mps2: float = 0.0
        if copy_of is not None:
            self.clock_s, self.accel_mps2 = copy_of.clock_s, copy_of.accel_mps2
            self.next_decision_s = copy_of.next_decision_s
        self.decisions: list[Decision] = []

    @classmethod
    def create_from(cls, vehicle: ControlledVehicle) -> LevelKVehicle:
        """A new vehicle in ``vehicle``'s dynamical state.

        highway-env calls this every frame to record trajectories
        (``show_trajectories``): a copy of a level-k vehicle keeps its driver and draws
        nothing, so recording does not change the traffic. Any other vehicle becomes a
        level-k one of a level drawn from the mixture.
        """
        return cls(
            vehicle.road, vehicle.position, heading=vehicle.heading, speed=vehicle.speed,
            target_lane_index=getattr(vehicle, "target_lane_index", None),
            target_speed=getattr(vehicle, "target_speed", None),
            route=getattr(vehicle, "route", None), timer=getattr(vehicle, "timer", None),
            copy_of=vehicle if isinstance(vehicle, LevelKVehicle) else None,
        )  # fmt: skip

    def set_level(self, level: int) -> None:
        """Drive by another level of the current traffic from the next decision on."""
        self.driver = self.traffic.driver(level)
        self.level = int(level)

    def randomize_behavior(self) -> None:
        """Nothing to randomise: the behaviour is the policy's (IDM's exponent is unused)."""

    def act(self, action: dict[str, float] | str | None = None) -> None:
        """Decide when the decision step is due, then steer to the target lane and hold
        the step's acceleration (highway-env calls this every simulation frame)."""
        if self.crashed:
            return
        self.follow_road()
        if self.clock_s >= self.next_decision_s - CLOCK_TOL_S:
            self.decide()
            self.next_decision_s += self.traffic.sim.step_s
        steering = float(np.clip(self.steering_control(self.target_lane_index),
                                 -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE))  # fmt: skip
        Vehicle.act(self, {"steering": steering, "acceleration": self.accel_mps2})

    def step(self, dt: float) -> None:
        """Advance ``dt`` s with the step's acceleration, the speed kept within
        ``[sim.v_min_mps, sim.v_max_mps]`` (the simulator's bounds: accelerate to the
        bound, then cruise there)."""
        self.clock_s += dt
        if not self.crashed and dt > 0:
            v, a = float(self.speed), self.accel_mps2
            lo, hi = self.traffic.sim.v_min_mps, self.traffic.sim.v_max_mps
            if a > 0:
                a = min(a, max(hi - v, 0.0) / dt)
            elif a < 0:
                a = max(a, min(lo - v, 0.0) / dt)
            self.action["acceleration"] = a
        super().step(dt)

    def decide(self) -> Decision:
        """Observe, choose, sample the acceleration and set the lane target: one decision.

        Draws, in this order, from the vehicle's stream: the policy's uniform (none for
        the level-0 rule) and :func:`~trafficval.sim.motion.sample_acceleration`'s normal
        and uniform.
        """
        spaces, sim = self.traffic.spaces, self.traffic.sim
        obs = observe_road(self, spaces)
        action = int(self.driver.act(np.array([obs.state], dtype=np.int64), self.rng)[0])
        sampled = float(sample_acceleration(np.array([action]), self.rng, spaces)[0])
        target = None
        if action in (_LEFT, _RIGHT):
            target = self._lane_target(-1 if action == _LEFT else 1)
            if target is not None and sim.safe_following and not self._gap_ok(target):
                target = None
        end_lane = target if target is not None else self.lane_index
        accel = self._safe_acceleration(sampled, end_lane) if sim.safe_following else sampled
        moved = 0
        if target is not None:
            self.target_lane_index = target
            moved = -1 if action == _LEFT else 1
        self.accel_mps2 = accel
        d = Decision(self.clock_s, self.level, obs.state, action, sampled, accel, obs.lane,
                     obs.speed_mps, moved)  # fmt: skip
        self.decisions.append(d)
        return d

    def _lane_target(self, offset: int) -> LaneIndex | None:
        """The lane one over (-1 left, +1 right) of the current one, on the segment being
        followed, or None if it is off the road or cannot be reached from here (e.g. a
        forbidden lane); the simulator refuses such a move and keeps the lane."""
        _from, _to, _id = self.target_lane_index
        if self.lane_index[:2] == (_from, _to):
            _id = self.lane_index[2]
        side = _side(self.road, (_from, _to, _id), offset)
        if side is None or not self.road.network.get_lane(side).is_reachable_from(self.position):
            return None
        return side

    def _gap_ok(self, target: LaneIndex) -> bool:
        """The simulator's lane-change gap check (:func:`trafficval.sim.safety.safe_motion`):
        in ``target`` the changer can follow its new leader and the new follower the
        changer, braking no harder than ``sim.lane_change_brake_mps2``."""
        sim = self.traffic.sim
        ego, lead, foll = _lane_scan(self.road, self, target, with_changers=True)
        floor = sim.lane_change_brake_mps2 * sim.step_s
        if lead is not None:
            gap = lead.front_m - float(lead.obj.LENGTH) - ego.front_m
            if self._safe_speed(gap, ego.v_mps, lead.v_mps) < ego.v_mps - floor:
                return False
        if foll is not None:
            gap = ego.front_m - float(self.LENGTH) - foll.front_m
            if self._safe_speed(gap, foll.v_mps, ego.v_mps) < foll.v_mps - floor:
                return False
        return True

    def _safe_acceleration(self, a: float, end_lane: LaneIndex) -> float:
        """The simulator's safe-speed rule: the step ends no faster than the Gipps speed
        behind the leader of the lane it ends in, braking at most ``sim.brake_mps2``."""
        sim = self.traffic.sim
        dt, b = sim.step_s, sim.brake_mps2
        v = float(self.speed)
        a = max(a, -b)
        ego, lead, _ = _lane_scan(self.road, self, end_lane, with_changers=True)
        if lead is None:
            return a
        gap = lead.front_m - float(lead.obj.LENGTH) - ego.front_m
        u_max = self._safe_speed(gap, v, lead.v_mps)
        _, u_chosen = advance(v, a, dt, sim.v_min_mps, sim.v_max_mps)
        if float(u_chosen) <= u_max:
            return a
        u = max(u_max, v - b * dt, sim.v_min_mps)
        return (u - v) / dt

    def _safe_speed(self, gap_m: float, v: float, v_lead: float) -> float:
        sim = self.traffic.sim
        return float(
            safe_end_speed(
                gap_m,
                v,
                v_lead,
                dt_s=sim.step_s,
                v_min_mps=sim.v_min_mps,
                brake_mps2=sim.brake_mps2,
                min_gap_m=sim.min_gap_m,
            )
        )
