"""The level-0 driver: a fixed rule on the front slot (DESIGN.md, Vocabulary).

Level-0 is the anchor of the level-k hierarchy: level-1 is trained against it.
The paper's rule (``trafficval.config.PAPER_LEVEL0_RULE``):

* approaching & close -> hard decelerate;
* approaching & nominal, or stable & close -> decelerate;
* distancing & nominal, or far -> accelerate;
* otherwise (stable & nominal, distancing & close) -> maintain.

The rule is data (``spaces.level0_rule``: an action per front distance x motion
class, or per own-speed class too), the paper's by default.
``trafficval.config.SPEED_LEVEL0_RULE`` depends on the own speed like a
car-following model's desired gap. ``trafficval.config.QUEUE_LEVEL0_RULE`` differs in
one class, distancing & close -> accelerate (a queue discharges; the paper's rule
maintains until the gap is nominal), a lever measured for the speed target (the
setting's comment in defaults.toml).

Only the front slot matters; the other four slots and the lane position are
ignored. The rule is evaluated once per state id (a table of ``S`` actions,
cached per state-space config), so acting is a single gather however many
vehicles drive by it, and the same table doubles as a deterministic ``S x 7``
probability table usable wherever a :class:`~trafficval.policy.Policy` is.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
import numpy.typing as npt

from trafficval.config import PAPER_LEVEL0_RULE, SpacesConfig
from trafficval.policy import Policy
from trafficval.spaces import N_ACTIONS, Action, Distance, Motion, Slot, StateSpace

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]


def level0_rule(
    distance: npt.ArrayLike,
    motion: npt.ArrayLike,
    rule: Sequence[str] = PAPER_LEVEL0_RULE,
    speed: npt.ArrayLike | None = None,
) -> IntArray:
    """Level-0 action from the front slot's distance and motion classes (any shape).

    Parameters
    ----------
    distance, motion : array of int
        :class:`~trafficval.spaces.Distance` and :class:`~trafficval.spaces.Motion`
        classes of the front slot, broadcastable to one shape.
    rule : sequence of 9 str
        The action (a lower-case :class:`~trafficval.spaces.Action` name) of each
        front class, distance-major: close x (approaching, stable, distancing),
        nominal x ..., far x ... (``spaces.level0_rule``); the paper's by default.
        27 actions are the same for each own-speed class (slow, medium, fast), and
        need ``speed``.
    speed : array of int, optional
        :class:`~trafficval.spaces.Speed` classes of the vehicles, for a 27-action rule.

    Returns
    -------
    array of int
        :class:`~trafficval.spaces.Action` ids.
    """
    lookup = np.array([Action[a.upper()] for a in rule], dtype=np.int64)
    per_speed = len(Distance) * len(Motion)
    if lookup.size not in (per_speed, 3 * per_speed):
        raise ValueError(f"a level-0 rule has 9 or 27 actions, got {lookup.size}")
    if lookup.size == per_speed:
        d, m = np.broadcast_arrays(np.asarray(distance, np.int64), np.asarray(motion, np.int64))
        return lookup[d * len(Motion) + m]
    if speed is None:
        raise ValueError("a 27-action level-0 rule needs the own-speed classes (speed=...)")
    d, m, sp = np.broadcast_arrays(
        np.asarray(distance, np.int64), np.asarray(motion, np.int64), np.asarray(speed, np.int64)
    )
    return lookup[sp * per_speed + d * len(Motion) + m]


@lru_cache(maxsize=8)
def _table(spaces: SpacesConfig) -> IntArray:
    space = StateSpace(spaces)
    d, m, _ = space.decode(np.arange(space.size, dtype=np.int64))
    speed = space.decode_speed(np.arange(space.size, dtype=np.int64))
    table = level0_rule(d[:, Slot.FRONT], m[:, Slot.FRONT], spaces.level0_rule, speed)
    table.setflags(write=False)  # shared by every caller through the cache
    return table


def level0_table(spaces: SpacesConfig) -> IntArray:
    """The level-0 action of every state id, shape ``(S,)`` (read-only, cached)."""
    return _table(spaces)


def level0_actions(states: npt.ArrayLike, spaces: SpacesConfig) -> IntArray:
    """Level-0 actions of state ids of any shape (decoded with :meth:`StateSpace.decode`)."""
    s = np.asarray(states, dtype=np.int64)
    return _table(spaces)[s]


def level0_probs(spaces: SpacesConfig) -> FloatArray:
    """The rule as a deterministic ``S x 7`` table (one-hot rows), a policy like any other."""
    table = _table(spaces)
    probs = np.zeros((table.size, N_ACTIONS), dtype=np.float64)
    probs[np.arange(table.size), table] = 1.0
    return probs


def level0_policy(spaces: SpacesConfig) -> Policy:
    """The rule as a :class:`~trafficval.policy.Policy` (level 0, no visit counts).

    It is marked ``rule_based``: defined in every state, it has no visit filter in
    the validation (like the uniform baseline).
    """
    size = StateSpace(spaces).size
    return Policy(
        level=0,
        probs=level0_probs(spaces),
        visits=np.zeros(size, dtype=np.int64),
        spaces=spaces,
        metadata={"kind": "level-0 rule (DESIGN.md)", "rule_based": True},
        name="level-0",
    )


@dataclass(frozen=True)
class Level0Driver:
    """A :class:`~trafficval.sim.drivers.Driver` that follows the level-0 rule.

    The rule is deterministic, so ``rng`` is not used: the random streams of a run
    do not depend on how many vehicles drive by the rule.
    """

    spaces: SpacesConfig = field(default_factory=SpacesConfig)

    @property
    def level(self) -> int:
        return 0

    @property
    def name(self) -> str:
        return "level-0"

    def act(self, states: IntArray, rng: Any = None) -> IntArray:
        """Level-0 actions of ``states`` (any shape)."""
        return _table(self.spaces)[states]
