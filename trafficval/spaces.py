"""The shared vocabulary: distance/motion classes, lane positions, actions and the state space.

Real drivers (ingest) and simulated drivers (sim) are both described with these
functions; there is deliberately exactly one implementation of each quantiser so
that a KS comparison measures drivers against models, not one code against
another (see DESIGN.md, "The one idea that holds it together"). Each class is one
compiled scalar function (:func:`distance_class`, :func:`motion_class`,
:func:`lane_position_class`, :func:`action_class`, and :func:`slot_digit` /
:func:`lane_digit` for the state id): the array functions the ingest calls
(:func:`classify_distance`, :func:`observe`, :meth:`StateSpace.encode`, ...) loop over
them, and the simulator's compiled ring scene (:mod:`trafficval.sim.scene`) and motion
(:mod:`trafficval.sim.motion`) call the very same functions per vehicle.

State ids use a mixed radix: each of the five slots contributes the digit
``3 * distance + motion`` (0..8) with weight ``9 ** slot``; the lane position,
when enabled, contributes ``9 ** 5 * lane_position``, and the ego's own speed
class, when enabled, ``9 ** 5 * 3 ** lane * speed`` (``lane`` 1 with the lane
component, else 0). So the state space has ``9 ** 5 = 59,049`` states (the
paper's), ``3 * 9 ** 5 = 177,147`` with the lane position or ``9 * 9 ** 5 =
531,441`` with both.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any, NamedTuple

import numba as nb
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


class Speed(IntEnum):
    """The ego's own speed class, so a policy can tell a jam from a free road.

    The paper's five slots see only relative motion: a driver crawling behind a far
    front neighbour and one cruising behind it are in the same state, so no policy can
    learn "slow on a free road: accelerate". The authors' released code observes more
    than the five slots; this is the smallest such addition (DESIGN.md, Vocabulary).
    """

    SLOW = 0
    MEDIUM = 1
    FAST = 2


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
_BASE = _DIGIT**N_SLOTS  # weight of the lane-position digit
_POW = np.array([_DIGIT**s for s in range(N_SLOTS)], dtype=np.int64)
# plain ints for the compiled quantisers
_CLOSE, _NOMINAL, _FAR = int(Distance.CLOSE), int(Distance.NOMINAL), int(Distance.FAR)
_APPROACHING, _STABLE, _DISTANCING = (
    int(Motion.APPROACHING), int(Motion.STABLE), int(Motion.DISTANCING),
)  # fmt: skip
_LEFTMOST, _MIDDLE, _RIGHTMOST = (
    int(LanePosition.LEFTMOST), int(LanePosition.MIDDLE), int(LanePosition.RIGHTMOST),
)  # fmt: skip
_SLOW, _MEDIUM, _FAST = int(Speed.SLOW), int(Speed.MEDIUM), int(Speed.FAST)
_MAINTAIN, _ACC, _DEC = int(Action.MAINTAIN), int(Action.ACCELERATE), int(Action.DECELERATE)
_HACC, _HDEC = int(Action.HARD_ACCELERATE), int(Action.HARD_DECELERATE)
_LEFT, _RIGHT = int(Action.MOVE_LEFT), int(Action.MOVE_RIGHT)


class Quantiser(NamedTuple):
    """The thresholds of the quantisers as plain numbers, for the compiled code.

    :func:`quantiser` builds it from a :class:`~trafficval.config.SpacesConfig`; the
    simulator's ring scene (:mod:`trafficval.sim.scene`) carries one in its step
    parameters, so both paths classify with the same numbers and the same functions.
    """

    close_m: float
    far_m: float
    sight_m: float
    stable_mps: float
    maintain_mps2: float
    hard_mps2: float
    n_lanes: int
    with_lane_position: bool
    with_own_speed: bool
    slow_mps: float
    fast_mps: float


def quantiser(config: SpacesConfig) -> Quantiser:
    """The :class:`Quantiser` of a spaces config."""
    return Quantiser(
        close_m=float(config.close_m), far_m=float(config.far_m), sight_m=float(config.sight_m),
        stable_mps=float(config.stable_mps), maintain_mps2=float(config.maintain_mps2),
        hard_mps2=float(config.hard_mps2), n_lanes=int(config.n_lanes),
        with_lane_position=bool(config.lane_position),
        with_own_speed=bool(config.own_speed), slow_mps=float(config.slow_mps),
        fast_mps=float(config.fast_mps),
    )  # fmt: skip


# ---------------------------------------------------------------- the quantisers
# One compiled definition of each class, called element by element by the array
# functions below (the NGSIM ingest) and by the simulator's ring scene.  Selects rather
# than branches where the data decide; NaN compares false, so an absent neighbour
# (gap and closing NaN) is FAR and DISTANCING without a special case.
@nb.njit(cache=True, nogil=True)
def distance_class(gap_m: float, q: Quantiser) -> int:
    """close < ``close_m`` <= nominal <= ``far_m`` < far; NaN (absent) is FAR.

    ``close_m <= far_m <= sight_m`` (:class:`~trafficval.config.SpacesConfig` checks
    it), so a gap beyond the sight range is FAR too.
    """
    return _FAR - (1 if gap_m <= q.far_m else 0) - (1 if gap_m < q.close_m else 0)


@nb.njit(cache=True, nogil=True)
def motion_class(closing_mps: float, gap_m: float, q: Quantiser) -> int:
    """Sign of the closing speed ``c = -d(gap)/dt`` with a dead band of ``stable_mps``.

    A neighbour that is absent or beyond the sight range cannot be seen, so it is
    DISTANCING, like an absent one (DESIGN.md: absent vehicles are distancing).
    """
    c = closing_mps
    trend = (1 if c < -q.stable_mps else 0) - (1 if c > q.stable_mps else 0)
    seen = gap_m <= q.sight_m and not np.isnan(c)
    return _STABLE + trend if seen else _DISTANCING


@nb.njit(cache=True, nogil=True)
def lane_position_class(lane: int, q: Quantiser) -> int:
    """LEFTMOST for lane <= 1, RIGHTMOST for lane >= ``n_lanes``, else MIDDLE."""
    if lane >= q.n_lanes:
        return _RIGHTMOST
    if lane <= 1:
        return _LEFTMOST
    return _MIDDLE


@nb.njit(cache=True, nogil=True)
def speed_class(speed_mps: float, q: Quantiser) -> int:
    """slow < ``slow_mps`` <= medium <= ``fast_mps`` < fast; NaN is MEDIUM."""
    if speed_mps < q.slow_mps:
        return _SLOW
    if speed_mps > q.fast_mps:
        return _FAST
    return _MEDIUM


@nb.njit(cache=True, nogil=True)
def slot_digit(distance: int, motion: int, slot: int) -> int:
    """The contribution ``(3 distance + motion) 9 ** slot`` of one slot to the state id."""
    return (3 * distance + motion) * _POW[slot]


@nb.njit(cache=True, nogil=True)
def lane_digit(lane_pos: int, q: Quantiser) -> int:
    """The contribution ``9 ** 5 lane_position`` of the lane position (0 without it)."""
    return lane_pos * _BASE if q.with_lane_position else 0


@nb.njit(cache=True, nogil=True)
def speed_digit(speed: int, q: Quantiser) -> int:
    """The contribution ``9 ** 5 * 3 ** lane * speed`` of the own-speed class (0 without
    it); ``lane`` is 1 with the lane-position component."""
    if not q.with_own_speed:
        return 0
    return speed * _BASE * (3 if q.with_lane_position else 1)


@nb.njit(cache=True, nogil=True)
def action_class(accel_mps2: float, lane_change: int, q: Quantiser) -> int:
    """Action of a decision step from its mean acceleration and signed lane change.

    A lane change wins over the longitudinal class; NaN is MAINTAIN.
    """
    if lane_change < 0:
        return _LEFT
    if lane_change > 0:
        return _RIGHT
    mag = abs(accel_mps2)
    if mag >= q.hard_mps2:
        return _HACC if accel_mps2 > 0 else (_HDEC if accel_mps2 < 0 else _MAINTAIN)
    if mag >= q.maintain_mps2:
        return _ACC if accel_mps2 > 0 else (_DEC if accel_mps2 < 0 else _MAINTAIN)
    return _MAINTAIN


@nb.njit(cache=True, nogil=True)
def _distance_rows(gap: np.ndarray, q: Quantiser, out: np.ndarray) -> None:
    for i in range(gap.shape[0]):
        out[i] = distance_class(gap[i], q)


@nb.njit(cache=True, nogil=True)
def _motion_rows(c: np.ndarray, gap: np.ndarray, q: Quantiser, out: np.ndarray) -> None:
    for i in range(c.shape[0]):
        out[i] = motion_class(c[i], gap[i], q)


@nb.njit(cache=True, nogil=True)
def _lane_rows(lane: np.ndarray, q: Quantiser, out: np.ndarray) -> None:
    for i in range(lane.shape[0]):
        out[i] = lane_position_class(lane[i], q)


@nb.njit(cache=True, nogil=True)
def _speed_rows(v: np.ndarray, q: Quantiser, out: np.ndarray) -> None:
    for i in range(v.shape[0]):
        out[i] = speed_class(v[i], q)


@nb.njit(cache=True, nogil=True)
def _action_rows(a: np.ndarray, dl: np.ndarray, q: Quantiser, out: np.ndarray) -> None:
    for i in range(a.shape[0]):
        out[i] = action_class(a[i], dl[i], q)


@nb.njit(cache=True, nogil=True)
def _encode_rows(
    d: np.ndarray, m: np.ndarray, lp: np.ndarray, sp: np.ndarray, q: Quantiser, out: np.ndarray
) -> None:
    for i in range(d.shape[0]):
        st = lane_digit(lp[i], q) + speed_digit(sp[i], q)
        for s in range(d.shape[1]):
            st += slot_digit(d[i, s], m[i, s], s)
        out[i] = st


def _flat_map(kernel: Any, q: Quantiser, *arrays: Any, dtypes: tuple[Any, ...]) -> IntArray:
    """``kernel`` over the broadcast ``arrays`` (flattened), shaped back."""
    parts = np.broadcast_arrays(
        *(np.asarray(a, dtype=t) for a, t in zip(arrays, dtypes, strict=True))
    )
    shape = parts[0].shape
    flat = [np.ascontiguousarray(p.reshape(-1)) for p in parts]
    out = np.empty(flat[0].size, dtype=np.int64)
    kernel(*flat, q, out)
    return out.reshape(shape)


def classify_distance(gap_m: npt.ArrayLike, config: SpacesConfig) -> IntArray:
    """Distance class of gaps (:func:`distance_class`); NaN (absent) and gaps beyond
    the sight range are FAR."""
    return _flat_map(_distance_rows, quantiser(config), gap_m, dtypes=(np.float64,))


def classify_motion(
    closing_mps: npt.ArrayLike, gap_m: npt.ArrayLike, config: SpacesConfig
) -> IntArray:
    """Motion class from the closing speed c = -d(gap)/dt (c > 0: the gap shrinks);
    :func:`motion_class`."""
    return _flat_map(
        _motion_rows, quantiser(config), closing_mps, gap_m, dtypes=(np.float64, np.float64)
    )


def lane_position(lane: npt.ArrayLike, config: SpacesConfig) -> IntArray:
    """Lane position of 1-based lane ids (1 = leftmost, ``config.n_lanes`` = rightmost)."""
    return _flat_map(_lane_rows, quantiser(config), lane, dtypes=(np.int64,))


def own_speed_class(speed_mps: npt.ArrayLike, config: SpacesConfig) -> IntArray:
    """Own-speed class of speeds (:func:`speed_class`), whether or not the state uses it."""
    return _flat_map(_speed_rows, quantiser(config), speed_mps, dtypes=(np.float64,))


def classify_action(
    accel_mps2: npt.ArrayLike, lane_change: npt.ArrayLike, config: SpacesConfig
) -> IntArray:
    """Action of a decision step from its mean acceleration and lane change.

    ``lane_change`` is the signed change of lane id over the step (negative: to a
    lower id, i.e. left). A lane change wins over the longitudinal class
    (:func:`action_class`, which the simulator calls for its observed actions).
    """
    return _flat_map(
        _action_rows, quantiser(config), accel_mps2, lane_change, dtypes=(np.float64, np.int64)
    )


@dataclass(frozen=True)
class StateSpace:
    """Mixed-radix encoding of (5 slot classes, lane position, own speed) into one id."""

    config: SpacesConfig

    @property
    def size(self) -> int:
        """Number of states: 9**5, times 3 with the lane position, times 3 with the speed."""
        lane = 3 if self.config.lane_position else 1
        speed = 3 if self.config.own_speed else 1
        return _DIGIT**N_SLOTS * lane * speed

    def encode(
        self,
        distance: npt.ArrayLike,
        motion: npt.ArrayLike,
        lane_pos: npt.ArrayLike,
        speed: npt.ArrayLike | None = None,
    ) -> IntArray:
        """State ids from classes: ``distance``/``motion`` shape (n, 5), ``lane_pos`` and
        ``speed`` (:class:`Speed` classes) (n,); ``speed`` is needed only with
        ``config.own_speed``."""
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
        if speed is None:
            if self.config.own_speed:
                raise ValueError("spaces.own_speed is on: encode needs the speed classes")
            sp = np.full(lp.shape, _MEDIUM, dtype=np.int64)
        else:
            sp = np.asarray(speed, dtype=np.int64)
            if sp.shape != lp.shape:
                raise ValueError(f"speed must have shape ({d.shape[0]},), got {sp.shape}")
        for name, arr in (("distance", d), ("motion", m), ("lane_pos", lp), ("speed", sp)):
            if arr.size and (arr.min() < 0 or arr.max() > 2):
                raise ValueError(f"{name} classes must be in 0..2")
        state = np.empty(d.shape[0], dtype=np.int64)
        _encode_rows(
            np.ascontiguousarray(d), np.ascontiguousarray(m), np.ascontiguousarray(lp),
            np.ascontiguousarray(sp), quantiser(self.config), state,
        )  # fmt: skip
        return state

    def _checked(self, state: npt.ArrayLike) -> IntArray:
        s = np.asarray(state, dtype=np.int64)
        if s.ndim != 1:
            raise ValueError(f"state ids must be 1-D, got shape {s.shape}")
        if s.size and (s.min() < 0 or s.max() >= self.size):
            raise ValueError(f"state ids must be in 0..{self.size - 1}")
        return s

    def decode(self, state: npt.ArrayLike) -> tuple[IntArray, IntArray, IntArray]:
        """Classes ``(distance (n,5), motion (n,5), lane_pos (n,))`` of state ids.

        Without the lane component the lane position decodes as MIDDLE (unknown);
        :meth:`decode_speed` gives the own-speed class.
        """
        s = self._checked(state)
        base = s % _DIGIT**N_SLOTS
        digits = (base[:, None] // _DIGIT ** np.arange(N_SLOTS, dtype=np.int64)) % _DIGIT
        if self.config.lane_position:
            lp = (s // _DIGIT**N_SLOTS) % 3
        else:
            lp = np.full(s.shape, int(LanePosition.MIDDLE), dtype=np.int64)
        return digits // 3, digits % 3, lp

    def decode_speed(self, state: npt.ArrayLike) -> IntArray:
        """Own-speed classes of state ids; MEDIUM (unknown) without the speed component."""
        s = self._checked(state)
        if not self.config.own_speed:
            return np.full(s.shape, _MEDIUM, dtype=np.int64)
        return s // (_DIGIT**N_SLOTS * (3 if self.config.lane_position else 1))

    def name(self, state: int) -> str:
        """A readable name such as ``front=close/approaching ... lane=middle speed=slow``."""
        d, m, lp = self.decode(np.array([state]))
        parts = [
            f"{SLOT_NAMES[k]}={Distance(int(d[0, k])).name.lower()}/"
            f"{Motion(int(m[0, k])).name.lower()}"
            for k in range(N_SLOTS)
        ]
        if self.config.lane_position:
            parts.append(f"lane={LanePosition(int(lp[0])).name.lower()}")
        if self.config.own_speed:
            sp = int(self.decode_speed(np.array([state]))[0])
            parts.append(f"speed={Speed(sp).name.lower()}")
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
    gap_m: npt.ArrayLike,
    closing_mps: npt.ArrayLike,
    lane: npt.ArrayLike,
    config: SpacesConfig,
    *,
    speed_mps: npt.ArrayLike | None = None,
) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """Quantise a neighbour table into ``(distance, motion, lane_pos, state)``.

    ``gap_m`` and ``closing_mps`` have shape (n, 5) in :class:`Slot` order with NaN
    for an absent neighbour (as returned by :func:`trafficval.scene.find_neighbours`);
    ``speed_mps`` (n,) is the ego's own speed, needed only with ``config.own_speed``.
    One compiled pass of the functions the simulator's ring scene calls.
    """
    gap = np.ascontiguousarray(gap_m, dtype=np.float64)
    c = np.ascontiguousarray(closing_mps, dtype=np.float64)
    ln = np.ascontiguousarray(lane, dtype=np.int64)
    if gap.ndim != 2 or gap.shape[1] != N_SLOTS or c.shape != gap.shape:
        raise ValueError(
            f"gap_m and closing_mps must both have shape (n, {N_SLOTS}); "
            f"got {gap.shape} and {c.shape}"
        )
    if ln.shape != gap.shape[:1]:
        raise ValueError(f"lane must have shape ({gap.shape[0]},), got {ln.shape}")
    if speed_mps is None:
        if config.own_speed:
            raise ValueError("spaces.own_speed is on: observe needs speed_mps")
        v = np.full(ln.shape, np.nan)
    else:
        v = np.ascontiguousarray(speed_mps, dtype=np.float64)
        if v.shape != ln.shape:
            raise ValueError(f"speed_mps must have shape ({gap.shape[0]},), got {v.shape}")
    n = gap.shape[0]
    d = np.empty((n, N_SLOTS), dtype=np.int64)
    m = np.empty((n, N_SLOTS), dtype=np.int64)
    lp = np.empty(n, dtype=np.int64)
    state = np.empty(n, dtype=np.int64)
    _observe_rows(gap, c, ln, v, quantiser(config), d, m, lp, state)
    return d, m, lp, state


@nb.njit(cache=True, nogil=True)
def _observe_rows(
    gap: np.ndarray,
    c: np.ndarray,
    lane: np.ndarray,
    speed: np.ndarray,
    q: Quantiser,
    d: np.ndarray,
    m: np.ndarray,
    lp: np.ndarray,
    state: np.ndarray,
) -> None:
    for i in range(gap.shape[0]):
        lpi = lane_position_class(lane[i], q)
        st = lane_digit(lpi, q) + speed_digit(speed_class(speed[i], q), q)
        for s in range(gap.shape[1]):
            dc = distance_class(gap[i, s], q)
            mc = motion_class(c[i, s], gap[i, s], q)
            d[i, s] = dc
            m[i, s] = mc
            st += slot_digit(dc, mc, s)
        lp[i] = lpi
        state[i] = st
