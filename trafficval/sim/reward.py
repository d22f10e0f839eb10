"""The reward of DESIGN.md: r = w_c C + w_s S + w_d D + w_e E.

* C in {-1, 0}: the vehicle was in a collision during the step;
* S = -|v - v_ref| / v_ref: the speed at the end of the step against a reference:
  the mean traffic speed v_bar of its environment at that instant (the paper's: a
  driver is rewarded for flowing with the traffic, not for speed itself), or, with
  ``desired_speed_mps`` > 0, that desired speed (a driver wants to make progress:
  a jam at the speed floor is then costly for every driver in it, which the
  traffic-relative term, zero when everyone crawls alike, never makes it);
* D in {-1, 0, 1}: the front distance class after the step (close, nominal,
  far), i.e. the front slot of the state the transition leads to;
* E: the effort of the *chosen* action: 0 maintain, -0.25 (de)accelerate,
  -0.5 hard (``reward.hard_effort``), -1 lane change. A lane change off the road (left
  of lane 1, right of the last lane) does nothing but still costs -1: the driver tried it, and
  charging the attempt is what teaches a learner not to try.

The terms are returned separately as well as combined (they go into ``info``
and into training diagnostics), all as arrays of any common shape.
:func:`reward_terms` is the definition; :func:`reward_env` the same for one ring of
the compiled step (the tests require the same terms to the bit).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np
import numpy.typing as npt

from trafficval.config import RewardConfig
from trafficval.spaces import Action, Distance, Slot

FloatArray = npt.NDArray[np.float64]

EFFORT: npt.NDArray[np.float64] = np.array(
    [
        0.0,  # maintain
        -0.25,  # accelerate
        -0.25,  # decelerate
        -0.5,  # hard accelerate
        -0.5,  # hard decelerate
        -1.0,  # move left
        -1.0,  # move right
    ]
)
assert EFFORT.size == len(Action)
EFFORT.setflags(write=False)


@dataclass(frozen=True)
class RewardTerms:
    """The four unweighted terms and the weighted total, arrays of one shape."""

    collision: FloatArray
    speed: FloatArray
    distance: FloatArray
    effort: FloatArray
    total: FloatArray

    def as_dict(self, index: tuple[int, ...] | int | None = None) -> dict[str, float]:
        """Plain floats of one element (for a gymnasium ``info`` dict)."""
        names = ("collision", "speed", "distance", "effort", "total")
        if index is None:
            return {k: float(np.asarray(getattr(self, k))) for k in names}
        return {k: float(getattr(self, k)[index]) for k in names}


def distance_term(front_distance: npt.ArrayLike) -> FloatArray:
    """D of front distance classes: close -1, nominal 0, far +1."""
    d = np.asarray(front_distance, dtype=np.int64)
    return (d - int(Distance.NOMINAL)).astype(np.float64)


def speed_term(v_mps: npt.ArrayLike, v_mean_mps: npt.ArrayLike) -> FloatArray:
    """S = -|v - v_bar| / v_bar (``v_mean_mps`` broadcast against ``v_mps``)."""
    v = np.asarray(v_mps, dtype=np.float64)
    vbar = np.asarray(v_mean_mps, dtype=np.float64)
    return -np.abs(v - vbar) / vbar


def effort_table(config: RewardConfig | None = None) -> FloatArray:
    """E of each action: :data:`EFFORT`, with ``-config.hard_effort`` for the hard ones."""
    table = EFFORT.copy()
    if config is not None:
        table[[Action.HARD_ACCELERATE, Action.HARD_DECELERATE]] = -config.hard_effort
    table.setflags(write=False)
    return table


def effort_term(actions: npt.ArrayLike, config: RewardConfig | None = None) -> FloatArray:
    """E of chosen action ids (:func:`effort_table` of ``config``; DESIGN.md's without)."""
    return effort_table(config)[np.asarray(actions, dtype=np.int64)]


def reward_terms(
    collided: npt.ArrayLike,
    v_mps: npt.ArrayLike,
    v_mean_mps: npt.ArrayLike,
    front_distance: npt.ArrayLike,
    actions: npt.ArrayLike,
    config: RewardConfig,
) -> RewardTerms:
    """All terms and the weighted reward of one step.

    Parameters
    ----------
    collided : array of bool
        Whether each vehicle was in a collision during the step.
    v_mps : array of float
        Speed at the end of the step.
    v_mean_mps : array of float
        Mean traffic speed, broadcastable to ``v_mps`` (e.g. shape ``(B, 1)``); the
        reference of S unless ``config.desired_speed_mps`` > 0.
    front_distance : array of int
        Front distance class of the state after the step.
    actions : array of int
        The chosen actions.
    config : RewardConfig
        The weights.
    """
    c = np.where(np.asarray(collided, dtype=bool), -1.0, 0.0)
    ref = config.desired_speed_mps if config.desired_speed_mps > 0 else v_mean_mps
    s = speed_term(v_mps, ref)
    d = distance_term(front_distance)
    e = effort_term(actions, config)
    total = (
        config.w_collision * c + config.w_speed * s + config.w_distance * d + config.w_effort * e
    )
    return RewardTerms(collision=c, speed=s, distance=d, effort=e, total=total)


_NOMINAL = int(Distance.NOMINAL)
_FRONT = int(Slot.FRONT)


@nb.njit(cache=True, nogil=True)
def reward_env(b: int, vbar: float, p: Any, scene: Any, out: Any) -> None:
    """:func:`reward_terms` for ring ``b`` of the compiled step, into ``out``'s terms.

    D is taken from the front slot of the state the step leads to (``scene``, the
    :class:`~trafficval.sim.scene.Observation` after the step), S from the speed at the
    end of the motion against the ring's mean ``vbar`` (or ``p.desired_speed_mps`` when it
    is > 0); ``p`` holds the weights and the effort table
    (:class:`~trafficval.sim.layout.StepParams`).
    """
    N = out.total.shape[1]
    wc, ws, wd, we = p.w_collision, p.w_speed, p.w_distance, p.w_effort
    ref = p.desired_speed_mps if p.desired_speed_mps > 0 else vbar
    for i in range(N):
        c = -1.0 if out.collided[b, i] else 0.0
        s = -abs(out.v_end_mps[b, i] - ref) / ref
        d = float(scene.distance[b, i, _FRONT] - _NOMINAL)
        e = p.effort[out.actions[b, i]]
        out.collision[b, i] = c
        out.speed[b, i] = s
        out.distance[b, i] = d
        out.effort[b, i] = e
        out.total[b, i] = wc * c + ws * s + wd * d + we * e
