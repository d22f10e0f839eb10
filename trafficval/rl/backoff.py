"""What a trained level does in a state it hardly ever met: back off to similar states.

A tabular learner's policy is only learnt where the learner went. Level k is trained
among level-(k-1) drivers, but it is *used* elsewhere too: in the observable models'
mixture of levels 0..K and in the synthetic data, where many of its states are ones
its training traffic seldom produced. Measured on the real-scene settings with
``spaces.own_speed``: in the level 0-3 mixture 65% of level-1's steps fell in states
it had visited fewer than 50 times in training, where its policy is still the
uniform start: a hard acceleration or hard braking in 2 of every 7 steps, a driver no
data show (the real US-101 scenes: 0% hard actions), and the stop-and-go waves that
came with it (13-26% of vehicle-steps at the 10 km/h floor, data 6%).

The back-off (``train.backoff_visits`` = k) shrinks each state's policy toward the
visit-weighted mean policy of its *context*: the states that share its front slot
(distance, motion), its lane position and its own-speed class, the parts of the state
that decide the longitudinal action and which moves exist:

    pi'(.|s) = (K(s) pi(.|s) + k pi_context(.|s)) / (K(s) + k),

with K(s) the learner's visits of s. A state visited much more than k times keeps its
own policy; a state never visited takes its context's, i.e. the driver does there
what it learnt to do in like situations. This is the additive-smoothing estimate of a
hierarchical (back-off) model, as in n-gram language models (Katz 1987). k = 0 is the
paper's literal table (unvisited states stay uniform).

The visits are not changed: the validation's visit filter on a policy table still
counts what the learner itself saw.

References
----------
Katz, S. M. (1987). Estimation of probabilities from sparse data for the language
model component of a speech recogniser. IEEE Transactions on Acoustics, Speech, and
Signal Processing 35(3), 400-401.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from trafficval.config import SpacesConfig
from trafficval.spaces import Slot, StateSpace

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


def context_ids(spaces: SpacesConfig) -> IntArray:
    """The context of every state id: front distance x motion x lane position x own speed."""
    space = StateSpace(spaces)
    s = np.arange(space.size, dtype=np.int64)
    d, m, lp = space.decode(s)
    speed = space.decode_speed(s)
    front = d[:, Slot.FRONT] * 3 + m[:, Slot.FRONT]
    return np.asarray((speed * 3 + lp) * 9 + front, dtype=np.int64)


def backoff_policy(
    probs: npt.ArrayLike, visits: npt.ArrayLike, spaces: SpacesConfig, *, strength: float
) -> FloatArray:
    """Shrink each state's policy toward its context's visit-weighted mean.

    Parameters
    ----------
    probs : array, shape (S, 7)
        The policy table (rows sum to 1).
    visits : array of int, shape (S,)
        The learner's visits K(s).
    spaces : SpacesConfig
        The state space of the table.
    strength : float
        k >= 0, in visits: the weight of the context (0 returns ``probs`` unchanged).

    Returns
    -------
    array, shape (S, 7)
        The backed-off table; a context no learner visited leaves its states as they were.

    Examples
    --------
    >>> import numpy as np
    >>> from trafficval.config import SpacesConfig
    >>> sp = SpacesConfig(lane_position=False, own_speed=False)  # 9**5 states
    >>> p = np.full((9**5, 7), 1 / 7); k = np.zeros(9**5, dtype=np.int64)
    >>> p[0] = [1, 0, 0, 0, 0, 0, 0]; k[0] = 100  # one well-learnt state
    >>> out = backoff_policy(p, k, sp, strength=50)
    >>> same_front = context_ids(sp) == context_ids(sp)[0]
    >>> bool(np.allclose(out[same_front][1:, 0], 1.0)), round(float(out[0, 0]), 6)
    (True, 1.0)
    """
    p = np.asarray(probs, dtype=np.float64)
    n = np.asarray(visits, dtype=np.float64)
    if p.ndim != 2 or n.shape != (p.shape[0],):
        raise ValueError(f"probs (S, A) and visits (S,) needed, got {p.shape} and {n.shape}")
    if not (np.isfinite(strength) and strength >= 0):
        raise ValueError(f"strength must be a finite number >= 0, got {strength!r}")
    if strength == 0:
        return p.copy()
    ctx = context_ids(spaces)
    if ctx.size != p.shape[0]:
        raise ValueError(f"the table has {p.shape[0]} states, the state space {ctx.size}")
    n_ctx = np.bincount(ctx, weights=n)
    sums = np.stack(
        [np.bincount(ctx, weights=n * p[:, a], minlength=n_ctx.size) for a in range(p.shape[1])],
        axis=1,
    )
    known = n_ctx > 0
    mean = np.zeros_like(sums)
    mean[known] = sums[known] / n_ctx[known, None]
    w = np.where(known[ctx], strength, 0.0)
    out = p.copy()  # an unvisited state of an unvisited context stays as it was
    denom = n + w
    upd = denom > 0
    mixed = (n[upd, None] * p[upd] + w[upd, None] * mean[ctx[upd]]) / denom[upd, None]
    out[upd] = mixed / mixed.sum(axis=1, keepdims=True)
    return out
