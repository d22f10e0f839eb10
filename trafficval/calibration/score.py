"""The calibration score of a set of observable models on decision steps (pure functions).

A trial of ``trafficval calibrate`` makes the observable models of levels 0..K with its
settings (:func:`trafficval.pipeline.make_observable_models`) and is scored on the
drivers of one split by :func:`score`:

    score = mean over steps of log p_mix(a | s)  -  realism_weight x mean_q(d_q / target_q)

where ``p_mix`` is the equal mixture of the levels' smoothed observable models,

    p_k(a | s) = (n_k(s) pi_k(a | s) + m q_k(a)) / (n_k(s) + m),

``n_k(s)`` the model's recorded steps in ``s``, ``m`` the ``calibrate.smoothing``
pseudo-steps and ``q_k`` the model's own overall action distribution (its recorded
action counts over all states, plus one pseudo-count per action so that an action the
model never recorded keeps a finite, tiny probability); a state the model never saw
therefore scores with ``q_k``. The realism distances ``d_q`` are those of
:func:`trafficval.realism.realism_table` between the split's steps and the models'
recording: speed W1, front-gap W1, action-class total variation and the collision rate,
each divided by its target in :class:`~trafficval.config.CalibrateConfig`.

:func:`split_drivers` splits the drivers (whole drivers, never steps of one driver on
both sides) into the calibration and held-out parts.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from trafficval.config import CalibrateConfig
from trafficval.policy import Policy
from trafficval.spaces import N_ACTIONS

DRIVER_KEYS: tuple[str, ...] = ("location", "period", "vehicle_id")
"""What identifies a driver in a decision-step table (as in :mod:`trafficval.validate`)."""

REALISM_ROWS: dict[str, str] = {
    "speed_w1": "speed",
    "gap_w1": "front gap (capped at 45 m)",
    "action_tv": "action class (shown: the maintain share)",
    "collision": "collisions per vehicle-step",
}
"""Score component -> the row of :func:`trafficval.realism.realism_table` it reads."""


class ScoreError(ValueError):
    """Steps or models that cannot be scored; the message says what is missing."""


@dataclass(frozen=True)
class Split:
    """The drivers of the calibration and the held-out part (``DRIVER_KEYS`` columns)."""

    calibration: pd.DataFrame
    heldout: pd.DataFrame

    def steps_of(self, steps: pd.DataFrame, part: str) -> pd.DataFrame:
        """The rows of ``steps`` whose driver is in ``part`` (``"calibration"``/``"heldout"``)."""
        drivers = self.calibration if part == "calibration" else self.heldout
        keys = list(DRIVER_KEYS)
        index = pd.MultiIndex.from_frame(steps[keys].astype(object))
        wanted = pd.MultiIndex.from_frame(drivers[keys].astype(object))
        return steps[index.isin(wanted)].reset_index(drop=True)


def split_drivers(steps: pd.DataFrame, holdout_fraction: float, rng: np.random.Generator) -> Split:
    """Split the drivers of ``steps`` into a calibration and a held-out part.

    Parameters
    ----------
    steps : DataFrame
        Decision steps with the ``DRIVER_KEYS`` columns.
    holdout_fraction : float
        Share of the drivers held out, in (0, 1); rounded to whole drivers, at least one
        driver on each side.
    rng : numpy.random.Generator
        The permutation's stream (seeded by the caller: the same seed, the same split).

    Returns
    -------
    Split
        The two sets of drivers, each sorted by ``DRIVER_KEYS``.

    Raises
    ------
    ScoreError
        If the steps have fewer than two drivers or lack a driver column.
    """
    if not 0.0 < holdout_fraction < 1.0:
        raise ScoreError(f"holdout_fraction must be in (0, 1), got {holdout_fraction}")
    missing = [k for k in DRIVER_KEYS if k not in steps.columns]
    if missing:
        raise ScoreError(f"decision steps need the driver columns {missing}")
    drivers = (
        steps[list(DRIVER_KEYS)]
        .astype({"location": str, "period": str})
        .drop_duplicates()
        .sort_values(list(DRIVER_KEYS), kind="stable")
        .reset_index(drop=True)
    )
    n = len(drivers)
    if n < 2:
        raise ScoreError(f"the data have {n} driver(s); a split needs at least 2")
    n_out = min(max(1, round(holdout_fraction * n)), n - 1)
    held = np.zeros(n, dtype=bool)
    held[rng.permutation(n)[:n_out]] = True
    return Split(
        calibration=drivers[~held].reset_index(drop=True),
        heldout=drivers[held].reset_index(drop=True),
    )


@dataclass(frozen=True)
class Score:
    """The score of one split and its components (see the module docstring)."""

    score: float
    log_likelihood: float  # mean log p_mix(a | s) per step (nats)
    realism_penalty: float  # realism_weight x mean(distance / target)
    speed_w1: float  # m/s
    gap_w1: float  # m
    action_tv: float
    collision: float  # share of simulated vehicle-steps that are collisions
    steps: int
    drivers: int

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def smoothed_probs(model: Policy, smoothing: float) -> npt.NDArray[np.float64]:
    """The model's ``pi(a | s)`` smoothed with ``smoothing`` pseudo-steps toward its overall
    action distribution (one pseudo-count per action in the latter): ``S x 7``, rows sum to 1.
    """
    if not smoothing > 0:
        raise ScoreError(f"smoothing must be > 0, got {smoothing}")
    n = model.visits.astype(np.float64)
    counts = model.probs * n[:, None]
    overall = counts.sum(axis=0) + 1.0
    overall /= overall.sum()
    return (counts + smoothing * overall[None, :]) / (n + smoothing)[:, None]


def log_likelihood(
    steps: pd.DataFrame, models: Sequence[Policy], smoothing: float
) -> npt.NDArray[np.float64]:
    """``log p_mix(a_t | s_t)`` of every step under the equal mixture of ``models``."""
    if not models:
        raise ScoreError("no models to score against")
    state = steps["state"].to_numpy(np.int64)
    action = steps["action"].to_numpy(np.int64)
    size = models[0].probs.shape[0]
    if state.size and (state.min() < 0 or state.max() >= size or action.min() < 0
                       or action.max() >= N_ACTIONS):  # fmt: skip
        raise ScoreError(f"steps have states outside 0..{size - 1} or actions outside 0..6")
    p = np.zeros(state.size)
    for m in models:  # a handful of levels; the steps are vectorised
        p += smoothed_probs(m, smoothing)[state, action]
    return np.log(p / len(models))


def score(
    steps: pd.DataFrame,
    models: Mapping[int, Policy],
    recording: pd.DataFrame,
    collision_share: float,
    config: CalibrateConfig,
) -> Score:
    """Score observable models on the decision steps of one split.

    Parameters
    ----------
    steps : DataFrame
        The split's decision steps (``state``, ``action``, the realism columns of
        :data:`trafficval.realism.STEP_COLUMNS` and ``DRIVER_KEYS``).
    models : mapping level -> Policy
        The observable models of levels 0..K (visits = recorded steps per state).
    recording : DataFrame
        The models' recorded decision steps (the simulated side of the realism table).
    collision_share : float
        Share of the models' simulated vehicle-steps that were collisions.
    config : CalibrateConfig
        ``smoothing``, ``realism_weight`` and the realism targets.

    Returns
    -------
    Score
        The score (higher is better) and its components. A realism distance that cannot
        be computed (no steps on one side) makes the score ``-inf``, not ``nan``, so the
        search ranks such a trial last.
    """
    if len(steps) == 0:
        raise ScoreError("no decision steps to score")
    from trafficval.realism import realism_table

    ll = float(log_likelihood(steps, [models[k] for k in sorted(models)], config.smoothing).mean())
    table = realism_table(steps, recording, sim_collision_share=collision_share)
    dist = table.set_index("quantity")["distance"]
    d = {name: float(dist.get(row, np.nan)) for name, row in REALISM_ROWS.items()}
    targets = np.array([config.speed_w1_target_mps, config.gap_w1_target_m,
                        config.action_tv_target, config.collision_target])  # fmt: skip
    ratios = np.array([d[k] for k in REALISM_ROWS]) / targets
    penalty = config.realism_weight * float(ratios.mean())
    total = ll - penalty if np.isfinite(penalty) else -np.inf
    drivers = len(steps[list(DRIVER_KEYS)].drop_duplicates())
    return Score(score=float(total), log_likelihood=ll, realism_penalty=penalty, **d,
                 steps=len(steps), drivers=drivers)  # fmt: skip
