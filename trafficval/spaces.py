"""The shared vocabulary: distance/motion classes, lane positions, actions and the state space.

Real drivers (ingest) and simulated drivers (sim) are both described with these
functions; there is deliberately exactly one implementation of each quantiser so
that a KS comparison measures drivers against models, not one code against
another (see DESIGN.md, "The one idea that holds it together").

State ids use a mixed radix: each of the five slots contributes the digit
``3 * distance + motion`` (0..8) with weight ``9 ** slot``; the lane position,
when enabled, contributes ``9 ** 5 * lane_position``. So the state space has
``9 ** 5 = 59,049`` states (the paper's) or ``3 * 9 ** 5 = 177,147``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import numpy.typing as npt

from trafficval.config import SpacesConfig

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]


class Distance(IntEnum):
    """Distance class of a neighbour slot (gap between front bumpers)."""

    CLOSE = 0
    NOMINAL = 1
    FAR = 2


class Motion(IntEnum):
    """Motion class of a neighbour slot (sign of the closing speed)."""

    APPROACHING = 0
    STABLE = 1
    DISTANCING = 2


class LanePosition(IntEnum):
    """Where the ego's lane is, so a policy can know a move off the road is impossible."""

    LEFTMOST = 0
    MIDDLE = 1
    RIGHTMOST = 2


class Slot(IntEnum):
    """The five neighbours a driver watches; the order fixes the state-id digits."""

    FRONT = 0
    FRONT_LEFT = 1
    FRONT_RIGHT = 2
    REAR_LEFT = 3
    REAR_RIGHT = 4


class Action(IntEnum):
    """The seven actions; the order is the one the ordered KS test runs over."""

    MAINTAIN = 0
    ACCELERATE = 1
    DECELERATE = 2
    HARD_ACCELERATE = 3
    HARD_DECELERATE = 4
    MOVE_LEFT = 5
    MOVE_RIGHT = 6


N_SLOTS = len(Slot)
N_ACTIONS = len(Action)
SLOT_NAMES: tuple[str, ...] = tuple(s.name.lower() for s in Slot)
ACTION_NAMES: tuple[str, ...] = tuple(a.name.lower() for a in Action)
_DIGIT = 9  # 3 distance classes x 3 motion classes per slot


def classify_distance(gap_m: npt.ArrayLike, config: SpacesConfig) -> IntArray:
    """Distance class of gaps; NaN (absent) and gaps beyond the sight range are FAR.

    close < ``close_m`` <= nominal <= ``far_m`` < far (DESIGN.md).
    """
    gap = np.asarray(gap_m, dtype=np.float64)
    visible = gap <= config.sight_m  # False for NaN
    out = np.full(gap.shape, int(Distance.FAR), dtype=np.int64)
    out[visible & (gap <= config.far_m)] = Distance.NOMINAL
    out[visible & (gap < config.close_m)] = Distance.CLOSE
    return out


def classify_motion(
    closing_mps: npt.ArrayLike, gap_m: npt.ArrayLike, config: SpacesConfig
) -> IntArray:
    """Motion class from the closing speed c = -d(gap)/dt (c > 0: the gap shrinks).

    A neighbour that is absent or beyond the sight range cannot be seen, so it is
    DISTANCING, like an absent one (DESIGN.md: absent vehicles are distancing).
    """
    c = np.asarray(closing_mps, dtype=np.float64)
    gap = np.asarray(gap_m, dtype=np.float64)
    out = np.full(c.shape, int(Motion.STABLE), dtype=np.int64)
    out[c > config.stable_mps] = Motion.APPROACHING
    out[c < -config.stable_mps] = Motion.DISTANCING
    out[~(gap <= config.sight_m) | np.isnan(c)] = Motion.DISTANCING
    return out


def lane_position(lane: npt.ArrayLike, config: SpacesConfig) -> IntArray:
    """Lane position of 1-based lane ids (1 = leftmost, ``config.n_lanes`` = rightmost)."""
    ln = np.asarray(lane, dtype=np.int64)
    out = np.full(ln.shape, int(LanePosition.MIDDLE), dtype=np.int64)
    out[ln <= 1] = LanePosition.LEFTMOST
    out[ln >= config.n_lanes] = LanePosition.RIGHTMOST
    return out


def classify_action(
    accel_mps2: npt.ArrayLike, lane_change: npt.ArrayLike, config: SpacesConfig
) -> IntArray:
    """Action of a decision step from its mean acceleration and lane change.

    ``lane_change`` is the signed change of lane id over the step (negative: to a
    lower id, i.e. left). A lane change wins over the longitudinal class.
    """
    a = np.asarray(accel_mps2, dtype=np.float64)
    dl = np.asarray(lane_change, dtype=np.int64)
    mag = np.abs(a)
    out = np.full(a.shape, int(Action.MAINTAIN), dtype=np.int64)
    soft = (mag >= config.maintain_mps2) & (mag < config.hard_mps2)
    hard = mag >= config.hard_mps2
    out[soft & (a > 0)] = Action.ACCELERATE
    out[soft & (a < 0)] = Action.DECELERATE
    out[hard & (a > 0)] = Action.HARD_ACCELERATE
    out[hard & (a < 0)] = Action.HARD_DECELERATE
    out[dl < 0] = Action.MOVE_LEFT
    out[dl > 0] = Action.MOVE_RIGHT
    return out


def sample_acceleration(
    actions: npt.ArrayLike, rng: np.random.Generator, config: SpacesConfig
) -> FloatArray:
    """Acceleration (m/s^2) the simulator applies for each action over one step.

    maintain N(0, sd); (de)accelerate U[low, high] with sign; hard +-(base + |N(0, sd)|);
    lane changes keep the speed (0). Every vehicle takes one standard normal z (maintain
    uses z, hard |z|: a vehicle takes one action, so one draw serves both) and one
    uniform, whatever its action: the random streams do not depend on the action mix,
    so changing one vehicle's action leaves every other vehicle's draws as they were.
    """
    act = np.asarray(actions, dtype=np.int64)
    n = act.shape
    normal = rng.standard_normal(n)
    uniform = rng.uniform(config.accel_low_mps2, config.accel_high_mps2, n)
    hard = config.hard_base_mps2 + np.abs(normal) * config.hard_sd_mps2
    out = np.zeros(n, dtype=np.float64)
    out = np.where(act == Action.MAINTAIN, normal * config.maintain_sd_mps2, out)
    out = np.where(act == Action.ACCELERATE, uniform, out)
    out = np.where(act == Action.DECELERATE, -uniform, out)
    out = np.where(act == Action.HARD_ACCELERATE, hard, out)
    out = np.where(act == Action.HARD_DECELERATE, -hard, out)
    return out


@dataclass(frozen=True)
class StateSpace:
    """Mixed-radix encoding of (5 slot classes, lane position) into one state id."""

    config: SpacesConfig

    @property
    def size(self) -> int:
        """Number of states: 9**5, times 3 with the lane-position component."""
        return _DIGIT**N_SLOTS * (3 if self.config.lane_position else 1)

    def encode(
        self, distance: npt.ArrayLike, motion: npt.ArrayLike, lane_pos: npt.ArrayLike
    ) -> IntArray:
        """State ids from classes: ``distance``/``motion`` shape (n, 5), ``lane_pos`` (n,)."""
        d = np.asarray(distance, dtype=np.int64)
        m = np.asarray(motion, dtype=np.int64)
        lp = np.asarray(lane_pos, dtype=np.int64)
        if d.shape != m.shape or d.ndim != 2 or d.shape[1] != N_SLOTS:
            raise ValueError(
                f"distance and motion must both have shape (n, {N_SLOTS}); "
                f"got {d.shape} and {m.shape}"
            )
        if lp.shape != d.shape[:1]:
            raise ValueError(f"lane_pos must have shape ({d.shape[0]},), got {lp.shape}")
        for name, arr in (("distance", d), ("motion", m), ("lane_pos", lp)):
            if arr.size and (arr.min() < 0 or arr.max() > 2):
                raise ValueError(f"{name} classes must be in 0..2")
        weights = _DIGIT ** np.arange(N_SLOTS, dtype=np.int64)
        state = ((3 * d + m) * weights).sum(axis=1)
        if self.config.lane_position:
            state = state + lp * _DIGIT**N_SLOTS
        return state.astype(np.int64)

    def decode(self, state: npt.ArrayLike) -> tuple[IntArray, IntArray, IntArray]:
        """Classes ``(distance (n,5), motion (n,5), lane_pos (n,))`` of state ids.

        Without the lane component the lane position decodes as MIDDLE (unknown).
        """
        s = np.asarray(state, dtype=np.int64)
        if s.ndim != 1:
            raise ValueError(f"state ids must be 1-D, got shape {s.shape}")
        if s.size and (s.min() < 0 or s.max() >= self.size):
            raise ValueError(f"state ids must be in 0..{self.size - 1}")
        base = s % _DIGIT**N_SLOTS
        digits = (base[:, None] // _DIGIT ** np.arange(N_SLOTS, dtype=np.int64)) % _DIGIT
        if self.config.lane_position:
            lp = s // _DIGIT**N_SLOTS
        else:
            lp = np.full(s.shape, int(LanePosition.MIDDLE), dtype=np.int64)
        return digits // 3, digits % 3, lp

    def name(self, state: int) -> str:
        """A readable name such as ``front=close/approaching ... lane=middle``."""
        d, m, lp = self.decode(np.array([state]))
        parts = [
            f"{SLOT_NAMES[k]}={Distance(int(d[0, k])).name.lower()}/"
            f"{Motion(int(m[0, k])).name.lower()}"
            for k in range(N_SLOTS)
        ]
        if self.config.lane_position:
            parts.append(f"lane={LanePosition(int(lp[0])).name.lower()}")
        return " ".join(parts)


def legal_actions(config: SpacesConfig) -> npt.NDArray[np.bool_]:
    """Which actions exist in each state, shape (S, 7).

    With the lane-position component, moving left from the leftmost lane and right
    from the rightmost lane leave the road: such a "lane change" can only be a
    no-op, which the data classify as maintain or (de)acceleration, never as the
    chosen action. Without it every action is legal in every state.
    """
    space = StateSpace(config)
    legal = np.ones((space.size, N_ACTIONS), dtype=bool)
    if config.lane_position:
        _, _, lp = space.decode(np.arange(space.size))
        legal[lp == LanePosition.LEFTMOST, Action.MOVE_LEFT] = False
        legal[lp == LanePosition.RIGHTMOST, Action.MOVE_RIGHT] = False
    return legal


def observe(
    gap_m: npt.ArrayLike, closing_mps: npt.ArrayLike, lane: npt.ArrayLike, config: SpacesConfig
) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """Quantise a neighbour table into ``(distance, motion, lane_pos, state)``.

    ``gap_m`` and ``closing_mps`` have shape (n, 5) in :class:`Slot` order with NaN
    for an absent neighbour (as returned by :func:`trafficval.scene.find_neighbours`).
    """
    d = classify_distance(gap_m, config)
    m = classify_motion(closing_mps, gap_m, config)
    lp = lane_position(lane, config)
    return d, m, lp, StateSpace(config).encode(d, m, lp)
