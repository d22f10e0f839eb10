"""Settings: one frozen dataclass per stage, loaded from one TOML file.

Every default lives in a dataclass below, and ``trafficval/defaults.toml`` repeats
each one with its justification (a test checks the two agree). A settings file
has one table per section (``[spaces]``, ``[ingest]``, ``[sim]``, ``[reward]``,
``[learner]``, ``[train]``, ``[validate]``, ``[report]``); command lines override
single values with ``--set section.key=value``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

FEET_TO_M = 0.3048  # exact, by definition of the international foot
FRAME_S = 0.1  # NGSIM frame period (10 Hz)
DPI_RANGE = (20, 1200)  # report.dpi bounds (dots per inch)
FIGURE_FORMATS = ("png", "svg", "pdf")  # report.formats


NOISE_MODELS = ("ngsim", "none")  # synth.noise
MODEL_KINDS = ("observable", "chosen")  # validate.models
KS_METHODS = ("exact", "conover")  # validate.method: the discrete KS test
INVARIANT_METHODS = ("prob", "llr", "chisq")  # validate.method: order-invariant tests
VALIDATE_METHODS = KS_METHODS + INVARIANT_METHODS
MODEL_TRAFFIC = ("mixture", "previous")  # synth.model_traffic

_MOVED = {"sim.n_lanes": "spaces.n_lanes"}
"""Settings that moved to another section (the message says where)."""


class ConfigError(ValueError):
    """A settings file or override that cannot be used; the message names file and key."""


LEVEL0_ACTIONS = ("maintain", "accelerate", "decelerate", "hard_accelerate", "hard_decelerate")
"""Actions the level-0 rule may take: the longitudinal ones (trafficval.spaces.Action)."""

PAPER_LEVEL0_RULE: tuple[str, ...] = (
    "hard_decelerate", "decelerate", "maintain",  # close: approaching, stable, distancing
    "decelerate", "maintain", "accelerate",  # nominal
    "accelerate", "accelerate", "accelerate",  # far
)  # fmt: skip
"""The paper's level-0 rule (DESIGN.md), by front (distance, motion) class."""

QUEUE_LEVEL0_RULE: tuple[str, ...] = (*PAPER_LEVEL0_RULE[:2], "accelerate", *PAPER_LEVEL0_RULE[3:])
"""The paper's rule, but a close leader that pulls away is followed (a queue discharges).

A lever of issue 14, not the default: see ``spaces.level0_rule`` in defaults.toml."""

SPEED_LEVEL0_RULE: tuple[str, ...] = (
    # slow (< spaces.slow_mps): the desired gap is short, any room is taken
    "decelerate", "maintain", "accelerate",  # close: approaching, stable, distancing
    "maintain", "accelerate", "accelerate",  # nominal
    "accelerate", "accelerate", "accelerate",  # far
    *PAPER_LEVEL0_RULE,  # medium: the paper's rule
    # fast (> spaces.fast_mps): cruise; a nominal gap is the desired one
    "hard_decelerate", "decelerate", "maintain",  # close
    "decelerate", "maintain", "maintain",  # nominal
    "maintain", "maintain", "maintain",  # far
)  # fmt: skip
"""A speed-dependent level-0 rule: slow, medium, fast x 9 (the paper's rule when medium).

Without ``spaces.own_speed`` every state's speed class is medium
(:meth:`~trafficval.spaces.StateSpace.decode_speed`), so the rule is the paper's.

The paper's rule has one desired gap at every speed: a jam at the speed floor with
nominal gaps is as steady for it as flow at 15 m/s (stable & nominal maintains), and
nothing makes it accelerate on a free road but a far gap, so it cruises to the 88 km/h
cap. A car-following model's desired gap grows with speed (the IDM's s0 + v T,
Treiber et al. 2000: ~12 m at 8 m/s, ~22 m at 16 m/s with T = 1.2 s): slow, a
nominal gap (11-27 m) is more than wanted and is closed; fast, it is the wanted one,
and a far gap is no reason to go faster. The medium speed class keeps the paper's
rule. See ``spaces.level0_rule`` in defaults.toml for what it does to the traffic."""

LEVEL0_RULES: dict[str, tuple[str, ...]] = {
    "paper": PAPER_LEVEL0_RULE,
    "queue": QUEUE_LEVEL0_RULE,
    "speed": SPEED_LEVEL0_RULE,
}
"""The named level-0 rules: ``spaces.level0_rule = "speed"`` is ``SPEED_LEVEL0_RULE``."""


@dataclass(frozen=True)
class SpacesConfig:
    """Thresholds of the state and action spaces (DESIGN.md, Vocabulary)."""

    close_m: float = 11.0
    far_m: float = 27.0
    sight_m: float = 45.0
    stable_mps: float = 0.5
    maintain_mps2: float = 0.25
    hard_mps2: float = 3.0
    lane_position: bool = True
    own_speed: bool = True
    slow_mps: float = 8.0
    fast_mps: float = 16.0
    n_lanes: int = 5
    maintain_sd_mps2: float = 0.075
    accel_low_mps2: float = 0.5
    accel_high_mps2: float = 2.5
    hard_base_mps2: float = 3.5
    hard_sd_mps2: float = 0.3
    level0_rule: tuple[str, ...] = SPEED_LEVEL0_RULE

    def __post_init__(self) -> None:
        _positive(self, "spaces", "close_m", "far_m", "sight_m", "hard_mps2", "n_lanes")
        # a list from JSON metadata or TOML: a tuple keeps the config hashable
        object.__setattr__(self, "level0_rule", tuple(self.level0_rule))
        if len(self.level0_rule) not in (9, 27):
            raise ConfigError(
                "spaces.level0_rule needs 9 actions, one per front (distance, motion) class "
                f"(close, nominal, far x approaching, stable, distancing), or 27 (the same "
                f"for each own-speed class: slow, medium, fast), got {len(self.level0_rule)}"
            )
        unknown = sorted({a for a in self.level0_rule if a not in LEVEL0_ACTIONS})
        if unknown:
            raise ConfigError(
                f"spaces.level0_rule: unknown action(s) {unknown}; the rule keeps its lane, "
                f"choose from {list(LEVEL0_ACTIONS)}"
            )
        _nonnegative(self, "spaces", "stable_mps", "maintain_mps2", "maintain_sd_mps2")
        _nonnegative(self, "spaces", "accel_low_mps2", "hard_base_mps2", "hard_sd_mps2")
        if not self.close_m <= self.far_m <= self.sight_m:
            raise ConfigError(
                "spaces: need close_m <= far_m <= sight_m, got "
                f"{self.close_m}, {self.far_m}, {self.sight_m}"
            )
        if not self.maintain_mps2 < self.hard_mps2:
            raise ConfigError("spaces: need maintain_mps2 < hard_mps2")
        _nonnegative(self, "spaces", "slow_mps", "fast_mps")
        if not self.slow_mps <= self.fast_mps:
            raise ConfigError(
                f"spaces: need slow_mps <= fast_mps, got {self.slow_mps}, {self.fast_mps}"
            )
        if not self.accel_low_mps2 <= self.accel_high_mps2:
            raise ConfigError("spaces: need accel_low_mps2 <= accel_high_mps2")
        if self.n_lanes < 2:
            raise ConfigError(f"spaces.n_lanes must be >= 2, got {self.n_lanes}")


@dataclass(frozen=True)
class IngestConfig:
    """How NGSIM files become frame and decision-step tables."""

    location: str = "us-101"
    step_frames: int = 10
    accel_source: str = "velocity"
    modelled_lanes: tuple[int, ...] = (1, 2, 3, 4, 5)
    cache: bool = True
    censor_edges: bool = True
    kinematics: str = "savgol"
    smooth_window_frames: int = 13
    smooth_order: int = 3

    def __post_init__(self) -> None:
        _positive(self, "ingest", "step_frames", "smooth_window_frames")
        _nonnegative(self, "ingest", "smooth_order")
        if self.kinematics not in ("savgol", "raw"):
            raise ConfigError(
                f"ingest.kinematics must be 'savgol' or 'raw', got {self.kinematics!r}"
            )
        w, k = self.smooth_window_frames, self.smooth_order
        if self.kinematics == "savgol" and (w % 2 == 0 or w <= k):
            raise ConfigError(
                f"ingest.smooth_window_frames must be odd and > smooth_order, got {w} and {k}"
            )
        if self.accel_source not in ("velocity", "v_acc"):
            raise ConfigError(
                f"ingest.accel_source must be 'velocity' or 'v_acc', got {self.accel_source!r}"
            )
        lanes = self.modelled_lanes
        if not lanes or list(lanes) != list(range(1, len(lanes) + 1)):
            raise ConfigError(f"ingest.modelled_lanes must be 1..n consecutive, got {list(lanes)}")


@dataclass(frozen=True)
class RewardConfig:
    """Reward r = w_c C + w_s S + w_d D + w_e E (DESIGN.md); the defaults and how they
    depart from the authors' weights: defaults.toml, [reward]."""

    w_collision: float = 1000.0
    w_speed: float = 16.0
    w_distance: float = 1.0
    w_effort: float = 10.0
    desired_speed_mps: float = 20.0  # 0: S against the traffic's mean speed (the paper's)
    hard_effort: float = 0.5  # -E of a hard action (DESIGN.md: 0.5, twice a normal one)

    def __post_init__(self) -> None:
        _nonnegative(self, "reward", "w_collision", "w_speed", "w_distance", "w_effort",
                     "desired_speed_mps", "hard_effort")  # fmt: skip


@dataclass(frozen=True)
class SimConfig:
    """The batched ring-road simulator."""

    n_vehicles: int = 112
    lane_width_m: float = 3.7
    road_length_m: float = 600.0
    step_s: float = 1.0
    v_min_mps: float = 10.0 / 3.6
    v_max_mps: float = 88.0 / 3.6
    v_init_mean_mps: float = 16.0
    v_init_sd_mps: float = 3.0
    vehicle_length_m: float = 4.5
    safe_following: bool = True
    brake_mps2: float = 4.5
    min_gap_m: float = 2.0
    lane_change_brake_mps2: float = 2.0

    def __post_init__(self) -> None:
        _positive(self, "sim", "n_vehicles", "lane_width_m", "road_length_m")
        _positive(self, "sim", "step_s", "v_min_mps", "v_max_mps", "vehicle_length_m")
        _positive(self, "sim", "brake_mps2", "lane_change_brake_mps2")
        _nonnegative(self, "sim", "min_gap_m")
        _nonnegative(self, "sim", "v_init_sd_mps")
        if self.v_min_mps >= self.v_max_mps:
            raise ConfigError("sim: need v_min_mps < v_max_mps")

    def check_fits(self, n_lanes: int) -> None:
        """Raise :class:`ConfigError` unless the vehicles fit on ``n_lanes`` lanes of the
        ring (``spaces.n_lanes``: one lane count for the road and the state space)."""
        capacity = int(n_lanes * self.road_length_m // (2.0 * self.vehicle_length_m))
        if self.n_vehicles > capacity:
            raise ConfigError(
                f"sim.n_vehicles = {self.n_vehicles} does not fit on spaces.n_lanes = {n_lanes} "
                f"lanes of {self.road_length_m} m (at most {capacity} with one vehicle length "
                "of spacing)"
            )


@dataclass(frozen=True)
class LearnerConfig:
    r"""Hyper-parameters of the Jaakkola learner (:class:`~trafficval.rl.jaakkola.JaakkolaLearner`).

    Parameters
    ----------
    gamma0 : float, default 0.9
        Initial discount γ_1, in (0, 1). A decision step is 1 s, so 1/(1 − γ0) = 10 steps is an
        initial credit horizon of about 10 s: long enough to connect an action with the gap and
        speed changes it causes (a closing gap, a lane change completing, a collision a few
        seconds later), short enough that the early, noisy average reward R does not dominate
        the returns.
    gamma_tau_steps : float, default 10_000
        Time constant τ (in global steps) of the schedule

            γ_t = 1 − (1 − γ0) · τ / (τ + t − 1),   t = 1, 2, …

        so γ_1 = γ0 and γ_t → 1 as t → ∞ (the method requires γ to converge to 1, so that Q
        becomes the undiscounted, average-reward-relative value). With the defaults γ is 0.95 at
        t = 10^4, 0.991 at 10^5 and 0.999 at 10^6: training runs of 10^5–10^6 global steps end
        with a horizon of 100–1,000 s, far beyond the interactions that matter in traffic,
        while the discount has changed slowly enough for Q (an average over all visits) to
        follow. ``math.inf`` gives a constant γ = γ0 (not the method; useful for analysis).
    epsilon : float, default 0.02
        Policy step ε in [0, 1]: at every visit π(·|s) moves a fraction ε toward the greedy
        policy in Q(s,·). A state visited n times has moved 1 − (1 − ε)^n of the way: with
        0.02, about 33 % after 20 visits, 87 % after 100, 98 % after 200. The method needs the
        policy to change slowly relative to the Q estimates (Q(s,a) averages the returns of all
        K(s,a) visits, noise ~ 1/√K), so that a few lucky returns do not make π deterministic
        at a state; yet fast enough that frequently visited traffic states (thousands of
        visits in a run) do converge. Values of 0.01–0.05 trade these; 0 freezes π (policy
        evaluation only), 1 makes π greedy at once.
    tie_tolerance : float, default 1e-12
        Actions whose Q(s,a) is within ``tie_tolerance · max(1, |max_a Q(s,a)|)`` of the maximum
        share the greedy mass equally. Relative above 1 so that the tolerance stays meaningful
        for large rewards (the collision weight is 1000); tiny, so that only numerically equal
        values (e.g. never-tried actions, Q exactly 0) tie. Must be ≥ 0 and finite.
    prior_level0 : float, default 0.0
        Share w in [0, 1) of the level-0 rule in the initial policy,
        π_0(·|s) = (1 − w) · uniform + w · level-0(s), instead of the method's uniform start
        (w = 0). Not part of the method as published. The uniform start drifts a learner to
        the speed floor (decelerations always take effect, accelerations are refused behind a
        slower vehicle), and a state visited a few times keeps close to its start, so with
        w = 0 rarely visited states act at random in the simulated traffic; a share of a
        sensible rule starts the local improvement from a driver, keeping every action's
        probability ≥ (1 − w) / 7 for exploration.

    Raises
    ------
    ConfigError
        If a setting is out of range or not a real number; the message names the setting
        (``learner.<name>``).

    References
    ----------
    .. [1] T. Jaakkola, S. P. Singh and M. I. Jordan, "Reinforcement learning algorithm for
       partially observable Markov decision problems", NIPS 7, 1995, pp. 345-352.
    """

    gamma0: float = 0.9
    gamma_tau_steps: float = 10_000.0
    epsilon: float = 0.02
    tie_tolerance: float = 1e-12
    prior_level0: float = 0.0

    def __post_init__(self) -> None:
        w = self.prior_level0
        if not _is_real(w) or not 0.0 <= float(w) < 1.0:
            raise ConfigError(f"learner.prior_level0 must be in [0, 1), got {w!r}")
        if not _is_real(self.gamma0) or not 0.0 < float(self.gamma0) < 1.0:
            raise ConfigError(f"learner.gamma0 must be in (0, 1), got {self.gamma0!r}")
        tau = self.gamma_tau_steps
        if not _is_real(tau) or math.isnan(float(tau)) or not float(tau) > 0.0:
            raise ConfigError(
                f"learner.gamma_tau_steps must be > 0 (math.inf for a constant discount), "
                f"got {tau!r}"
            )
        if not _is_real(self.epsilon) or not 0.0 <= float(self.epsilon) <= 1.0:
            raise ConfigError(f"learner.epsilon must be in [0, 1], got {self.epsilon!r}")
        tol = self.tie_tolerance
        if not _is_real(tol) or not math.isfinite(float(tol)) or float(tol) < 0.0:
            raise ConfigError(f"learner.tie_tolerance must be finite and >= 0, got {tol!r}")

    def gamma(self, t: int) -> float:
        """Discount γ_t of global step ``t`` (1-based): 1 − (1 − γ0)·τ/(τ + t − 1)."""
        tau = float(self.gamma_tau_steps)
        if math.isinf(tau):
            return float(self.gamma0)
        return 1.0 - (1.0 - float(self.gamma0)) * tau / (tau + (t - 1))


@dataclass(frozen=True)
class TrainConfig:
    """The level-k training loop (:mod:`trafficval.rl.levelk`).

    Level k = 1..``levels`` is trained as the best response to drivers that all
    follow level k-1 (``mixture``: an equal mixture of levels 0..k-1). Experience
    comes from ``n_envs`` rings of ``sim.n_vehicles`` vehicles, ``learners_per_env``
    of which are learners; every learner has its own eligibility trace in one
    shared Jaakkola table. An episode is ``steps_per_episode`` decision steps after
    a re-placement of the traffic; the traces carry over (a continuing task).

    Defaults (measured, ``benchmarks/train.py``): 12 rings x 8 learners = 96 traces
    (1.0 GiB of traces over the 177,147 states; the simulator is ~70 % of a step, the
    learner's cost per step grows with the number of traces, and fewer traces give
    more policy updates per learner step); 200 episodes of 200 s = 3.8 M learner steps
    per level, after which the reward curves of all three levels have flattened;
    about 100 s for the three levels on a 2-core machine, margin for a busy one
    within 10 min.

    ``learners_per_env``: a small minority of the vehicles (8 of 112, 7 %), so a
    learner's visible neighbours are level-(k-1) drivers ~95 % of the time while one
    sim step yields 8 learner steps (1 gives the literal one-learner-per-road
    version). ``average_fraction``: the exported policy is the visit-weighted mean of
    the learner's policy over the last ``average_fraction`` of the episodes (0: the
    final policy), because the learner's policy oscillates around the optimum while
    its time average converges. ``save_level0``: also write the level-0 rule as
    ``level-0`` with its visits in the level-1 training traffic (validation then
    compares it too). ``backoff_visits``: the weight, in visits, of a state's context
    in the exported policy (:mod:`trafficval.rl.backoff`; 0 the paper's table).
    """

    levels: int = 3
    episodes: int = 200
    steps_per_episode: int = 200
    n_envs: int = 12
    learners_per_env: int = 8
    seed: int = 2019
    mixture: bool = False
    average_fraction: float = 0.5
    average_min_visits: int = 50
    backoff_visits: float = 500.0
    save_level0: bool = False

    def __post_init__(self) -> None:
        _positive(
            self, "train", "levels", "episodes", "steps_per_episode", "n_envs", "learners_per_env"
        )
        if not 0 <= self.seed < 2**63:  # numpy's SeedSequence takes non-negative integers
            raise ConfigError(f"train.seed must be a non-negative integer, got {self.seed}")
        _nonnegative(self, "train", "average_min_visits", "backoff_visits")
        if not 0.0 <= self.average_fraction <= 1.0:
            raise ConfigError(
                f"train.average_fraction must be in [0, 1], got {self.average_fraction}"
            )


@dataclass(frozen=True)
class ValidateConfig:
    """The per-driver, per-state comparison of the paper (see :mod:`trafficval.validate`).

    ``method``: one of :data:`KS_METHODS` (the discrete KS test over the actions' order)
    or :data:`INVARIANT_METHODS` (:func:`trafficval.stats.multinomial_test`, whose
    decisions do not depend on the order of the actions). ``floor_driver``: floor the
    driver's empirical distribution too before the KS statistic is taken (the paper's
    procedure); ``False`` gives the textbook test, whose statistic comes from the raw
    counts. The order-invariant tests always use the raw counts (a floored
    distribution is no outcome of n draws), so ``floor_driver = True`` with one of them
    is refused. ``seed`` seeds their Monte Carlo p-values (cells beyond the exact
    enumeration, n > 100), so a validation repeats exactly.
    """

    method: str = "exact"
    alpha: float = 0.05
    n_limits: tuple[int, ...] = (1, 3, 5)
    floor: float = 0.01
    floor_driver: bool = False
    models: str = "observable"
    min_model_visits: int = 50
    seed: int = 2019

    def __post_init__(self) -> None:
        if self.models not in MODEL_KINDS:
            raise ConfigError(
                f"validate.models must be one of {list(MODEL_KINDS)}, got {self.models!r}"
            )
        _nonnegative(self, "validate", "min_model_visits", "seed")
        if self.method not in VALIDATE_METHODS:
            raise ConfigError(
                f"validate.method must be one of {list(VALIDATE_METHODS)}, got {self.method!r}"
            )
        if self.floor_driver and self.method in INVARIANT_METHODS:
            raise ConfigError(
                f"validate.floor_driver = true floors the driver's distribution for the KS "
                f"statistic; validate.method = {self.method!r} tests the raw counts (set "
                "floor_driver = false)"
            )
        if not 0.0 < self.alpha < 1.0:
            raise ConfigError(f"validate.alpha must be in (0, 1), got {self.alpha}")
        if not self.n_limits or min(self.n_limits) < 1:
            raise ConfigError(f"validate.n_limits must be >= 1, got {list(self.n_limits)}")
        if not 0.0 <= self.floor < 1.0 / 7.0:
            raise ConfigError(f"validate.floor must be in [0, 1/7), got {self.floor}")


@dataclass(frozen=True)
class PopulationConfig:
    """Who is which level (:mod:`trafficval.population`): type posteriors and the mixture.

    ``bootstrap`` driver-level replicates give intervals of ``confidence``; the types
    are the levels' observable models and uniform, plus, with ``empirical``, the other
    drivers' state-conditional action distribution; the models estimated from visits
    and the empirical type are smoothed with ``smoothing`` pseudo-steps. ``tol`` and
    ``max_iter`` bound the EM; ``seed`` the resampling; ``confident`` is the posterior
    that counts as sure of a type along a track; the report draws the tracks of
    ``examples`` drivers.
    """

    bootstrap: int = 1000
    confidence: float = 0.95
    empirical: bool = False
    smoothing: float = 1.0
    tol: float = 1e-8
    max_iter: int = 5000
    seed: int = 2019
    confident: float = 0.9
    examples: int = 4

    def __post_init__(self) -> None:
        _positive(self, "population", "bootstrap", "smoothing", "max_iter")
        _nonnegative(self, "population", "seed", "examples")
        if not 0.0 < self.confidence < 1.0:
            raise ConfigError(f"population.confidence must be in (0, 1), got {self.confidence}")
        if not 0.0 < self.tol < 1.0:
            raise ConfigError(f"population.tol must be in (0, 1), got {self.tol}")
        if not 0.5 < self.confident < 1.0:
            raise ConfigError(f"population.confident must be in (0.5, 1), got {self.confident}")


@dataclass(frozen=True)
class UncertaintyConfig:
    """Intervals on the headline numbers (:mod:`trafficval.uncertainty`) and the held-out
    predictive log-likelihood (:mod:`trafficval.predictive`).

    ``n_boot`` driver-level (block) bootstrap replicates give percentile intervals of
    ``ci``; ``seed`` seeds the resampling and the split of the drivers into ``folds``
    held-out folds. The empirical state-conditional model of the other drivers is
    smoothed toward their marginal action distribution with a strength chosen from
    ``smoothing_grid`` (pseudo-steps) by ``inner_folds``-fold cross-validation over the
    training drivers. ``seed_stride`` separates the training seeds of ``run --seeds N``:
    seed, seed + stride, seed + 2 stride, ...
    """

    n_boot: int = 1000
    ci: float = 0.95
    seed: int = 2019
    folds: int = 5
    inner_folds: int = 3
    smoothing_grid: tuple[float, ...] = (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)
    seed_stride: int = 1000

    def __post_init__(self) -> None:
        _positive(self, "uncertainty", "n_boot", "seed_stride")
        _nonnegative(self, "uncertainty", "seed")
        if not 0.0 < self.ci < 1.0:
            raise ConfigError(f"uncertainty.ci must be in (0, 1), got {self.ci}")
        if self.folds < 2 or self.inner_folds < 2:
            raise ConfigError(
                f"uncertainty.folds and inner_folds must be >= 2, got {self.folds}, "
                f"{self.inner_folds}"
            )
        if not self.smoothing_grid or not all(a > 0 for a in self.smoothing_grid):
            raise ConfigError(
                f"uncertainty.smoothing_grid must be positive numbers, got "
                f"{list(self.smoothing_grid)}"
            )


@dataclass(frozen=True)
class SynthConfig:
    """Synthetic traffic shaped like NGSIM, and the observable models made from it.

    The same settings make ``trafficval synth``'s files and the observable models of
    every level (:mod:`trafficval.observable`): the models are what such a file
    would show of each level, so a synthetic file tests exactly the real-data path.
    """

    window_m: float = 640.0
    ring_m: float = 1800.0
    noise: str = "ngsim"
    minutes: float = 10.0
    envs: int = 4
    model_minutes: float = 10.0
    model_envs: int = 8
    model_traffic: str = "mixture"
    sensitivity_envs: int = 2
    weights: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if any(not 0.0 < w < math.inf for w in self.weights):
            raise ConfigError(f"synth.weights must all be > 0, got {list(self.weights)}")
        _nonnegative(self, "synth", "window_m", "sensitivity_envs")
        _positive(self, "synth", "ring_m", "minutes", "envs", "model_minutes", "model_envs")
        if self.noise not in NOISE_MODELS:
            raise ConfigError(
                f"synth.noise must be one of {list(NOISE_MODELS)}, got {self.noise!r}"
            )
        if self.model_traffic not in MODEL_TRAFFIC:
            raise ConfigError(
                f"synth.model_traffic must be one of {list(MODEL_TRAFFIC)}, "
                f"got {self.model_traffic!r}"
            )


DEFAULT_SEARCH_SPACE: tuple[str, ...] = (
    "reward.w_distance=0.25:8:log",
    "reward.w_effort=0.5:20:log",
    "reward.w_speed=0.25:20:log",
    "sim.n_vehicles=75:175:int",
)
"""``calibrate.params``: the reward weights that shape behaviour and the traffic density."""


@dataclass(frozen=True)
class CalibrateConfig:
    """``trafficval calibrate``: a search of model settings against the data.

    Each trial trains levels 1..K with settings drawn from ``params``, makes their
    observable models and scores them on a calibration part of the drivers; the
    held-out part is scored the same way (:mod:`trafficval.calibration`). The score is
    the predictive log-likelihood per step of the drivers' actions under the equal
    mixture of the levels' observable models (each smoothed toward its overall action
    distribution with ``smoothing`` pseudo-steps) minus ``realism_weight`` times the mean
    of the realism distances in units of their targets (``*_target``).

    ``params``: entries ``"section.key=low:high"`` (``:log`` for a log-uniform, ``:int``
    for whole numbers) or ``"section.key=a|b|c"`` (categorical); checked when a
    calibration starts, before it reads any data
    (:func:`trafficval.calibration.space.parse_space`). ``grid_points`` >= 2 searches a
    grid (``optuna.samplers.GridSampler``) of that many points per range instead of TPE;
    an all-categorical space is always a grid. ``startup_trials``: the TPE sampler's
    random trials before it models the scores.
    """

    budget: int = 100
    holdout_fraction: float = 0.5
    realism_weight: float = 1.0
    smoothing: float = 1.0
    cpus_per_trial: int = 1
    startup_trials: int = 10
    grid_points: int = 0
    speed_w1_target_mps: float = 2.0
    gap_w1_target_m: float = 5.0
    action_tv_target: float = 0.15
    collision_target: float = 0.001
    params: tuple[str, ...] = DEFAULT_SEARCH_SPACE

    def __post_init__(self) -> None:
        _positive(self, "calibrate", "budget", "smoothing", "cpus_per_trial")
        _nonnegative(self, "calibrate", "realism_weight", "startup_trials", "grid_points")
        _positive(self, "calibrate", "speed_w1_target_mps", "gap_w1_target_m")
        _positive(self, "calibrate", "action_tv_target", "collision_target")
        if not 0.0 < self.holdout_fraction < 1.0:
            raise ConfigError(
                f"calibrate.holdout_fraction must be in (0, 1), got {self.holdout_fraction}"
            )
        if self.grid_points == 1:
            raise ConfigError("calibrate.grid_points must be 0 (TPE) or >= 2, got 1")
        if not all(math.isfinite(float(getattr(self, f.name))) for f in fields(self)
                   if f.type in ("float", float)):  # fmt: skip
            raise ConfigError("calibrate: every number must be finite")
        if isinstance(self.params, str) or not all(isinstance(e, str) for e in self.params):
            raise ConfigError("calibrate.params must be a list of strings")
        # the entries themselves are parsed and checked against the settings they name by
        # trafficval.calibration.space.parse_space, when a calibration starts (before it
        # reads any data): this module imports nothing of the package


@dataclass(frozen=True)
class ReportConfig:
    """How reports are drawn."""

    dpi: int = 110
    title: str = "trafficval validation report"
    formats: tuple[str, ...] = ("png",)
    width_in: float = 3.5
    font_pt: float = 7.0

    def __post_init__(self) -> None:
        if isinstance(self.formats, str) or not self.formats:
            raise ConfigError(
                f"report.formats must be a non-empty list of {list(FIGURE_FORMATS)}, "
                f"got {self.formats!r}"
            )
        bad = [f for f in self.formats if f not in FIGURE_FORMATS]
        if bad or len(set(self.formats)) != len(self.formats):
            raise ConfigError(
                f"report.formats: each of {list(FIGURE_FORMATS)} at most once, got "
                f"{list(self.formats)!r}"
            )
        if not (math.isfinite(self.width_in) and 1.0 <= self.width_in <= 20.0):
            raise ConfigError(f"report.width_in must be in 1..20 (inches), got {self.width_in}")
        if not (math.isfinite(self.font_pt) and 4.0 <= self.font_pt <= 30.0):
            raise ConfigError(f"report.font_pt must be in 4..30 (points), got {self.font_pt}")
        # 1,200 dpi is beyond any journal's print requirement (300-600 dpi); more only
        # makes figures of gigabytes (a 3.5 x 2.5 in figure at 100,000 dpi is 3.5e10 pixels)
        if not DPI_RANGE[0] <= self.dpi <= DPI_RANGE[1]:
            raise ConfigError(
                f"report.dpi must be in {DPI_RANGE[0]}..{DPI_RANGE[1]}, got {self.dpi}"
            )


@dataclass(frozen=True)
class Config:
    """All settings of all stages."""

    spaces: SpacesConfig = field(default_factory=SpacesConfig)
    ingest: IngestConfig = field(default_factory=IngestConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    validate: ValidateConfig = field(default_factory=ValidateConfig)
    population: PopulationConfig = field(default_factory=PopulationConfig)
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)
    synth: SynthConfig = field(default_factory=SynthConfig)
    report: ReportConfig = field(default_factory=ReportConfig)
    calibrate: CalibrateConfig = field(default_factory=CalibrateConfig)

    def __post_init__(self) -> None:
        self.sim.check_fits(self.spaces.n_lanes)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Plain nested dict (tuples as lists): what artefacts record as their config."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    def digest(self, *sections: str) -> str:
        """Short SHA-256 of the given sections (all if none), for cache keys."""
        d = self.to_dict()
        keep = {k: d[k] for k in (sections or tuple(d))}
        return hashlib.sha256(json.dumps(keep, sort_keys=True).encode()).hexdigest()[:16]


def _section_types() -> dict[str, type]:
    hints = get_type_hints(Config)
    return {f.name: hints[f.name] for f in fields(Config)}


def _coerce(value: Any, typ: Any, where: str) -> Any:
    origin = get_origin(typ)
    if origin is tuple and where.endswith("spaces.level0_rule") and isinstance(value, str):
        if value not in LEVEL0_RULES:
            raise ConfigError(
                f"{where}: unknown rule {value!r}; a list of actions or one of "
                f"{sorted(LEVEL0_RULES)}"
            )
        return LEVEL0_RULES[value]
    if origin is tuple:
        (inner, *_rest) = get_args(typ)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        return tuple(_coerce(v, inner, where) for v in value)
    if typ is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
        raise ConfigError(f"{where}: expected true or false, got {value!r}")
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, (int, str)):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        try:
            return int(value)
        except ValueError:
            raise ConfigError(f"{where}: expected an integer, got {value!r}") from None
    if typ is float:
        if isinstance(value, bool):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: expected a number, got {value!r}") from None
    if typ is str:
        return str(value)
    return value


def _parse_override(text: str) -> tuple[str, str, Any]:
    key, sep, raw = text.partition("=")
    section, dot, name = key.strip().partition(".")
    if not sep or not dot or not name:
        raise ConfigError(f"--set {text!r}: expected section.key=value")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return section, name, value


SETTINGS_FILE = "trafficval.toml"
"""The settings file every command (and the Python API) reads from the working folder."""


def settings_file(path: str | Path | None = None) -> Path | None:
    """The settings file to read: ``path``, else ``./trafficval.toml`` if it exists, else None.

    What every command does without ``--config`` and :func:`trafficval.load_config` (the
    Python API's default settings) does without a path, so the two agree.
    """
    if path is not None:
        return Path(path)
    here = Path(SETTINGS_FILE)
    return here if here.is_file() else None


def load_config(
    path: str | Path | None = None,
    overrides: Sequence[str] = (),
    *,
    values: Mapping[str, Mapping[str, Any]] | None = None,
) -> tuple[Config, dict[str, str]]:
    """Build the effective :class:`Config` and the origin of every value.

    Layers, later wins: defaults, the TOML file ``path``, ``values`` (what a command
    line sets through dedicated flags), then ``--set`` style ``overrides``. Returns
    the config and a map ``"section.key" -> origin`` (``default``, the file path,
    ``command line``).
    """
    types = _section_types()
    layers: list[tuple[str, Mapping[str, Any]]] = []
    if path is not None:
        p = Path(path)
        if p.is_dir():
            raise ConfigError(f"{p}: is a directory, expected a TOML settings file")
        try:
            file_data = tomllib.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"{p}: settings file not found") from None
        except UnicodeDecodeError as exc:
            raise ConfigError(
                f"{p}: not UTF-8 text (byte {exc.start}); TOML must be UTF-8"
            ) from None
        except OSError as exc:
            raise ConfigError(f"{p}: cannot read the settings file ({exc.strerror})") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{p}: not valid TOML ({exc})") from None
        layers.append((str(p), file_data))
    if values:
        layers.append(("command line", values))
    if overrides:
        ov: dict[str, dict[str, Any]] = {}
        for text in overrides:
            section, name, value = _parse_override(text)
            ov.setdefault(section, {})[name] = value
        layers.append(("command line", ov))

    merged: dict[str, dict[str, Any]] = {s: {} for s in types}
    origin: dict[str, str] = {}
    for section, cls in types.items():
        for f in fields(cls):
            origin[f"{section}.{f.name}"] = "default"
    for where, data in layers:
        for section, table in data.items():
            if section not in types:
                raise ConfigError(
                    f"{where}: unknown section [{section}] (known: {', '.join(types)})"
                )
            if not isinstance(table, Mapping):
                raise ConfigError(f"{where}: [{section}] must be a table")
            cls = types[section]
            hints = get_type_hints(cls)
            for name, value in table.items():
                if name not in hints:
                    if f"{section}.{name}" in _MOVED:
                        raise ConfigError(
                            f"{where}: {section}.{name} is now {_MOVED[f'{section}.{name}']}"
                        )
                    known = ", ".join(f.name for f in fields(cls))
                    raise ConfigError(f"{where}: unknown setting {section}.{name} (known: {known})")
                merged[section][name] = _coerce(value, hints[name], f"{where}: {section}.{name}")
                origin[f"{section}.{name}"] = where
    built: dict[str, Any] = {}
    for section, cls in types.items():
        try:
            built[section] = cls(**merged[section])
        except ConfigError as exc:
            src = sorted({origin[f"{section}.{k}"] for k in merged[section]}) or ["defaults"]
            raise ConfigError(f"{', '.join(src)}: {exc}") from None
    try:
        return Config(**built), origin
    except ConfigError as exc:  # settings of several sections that do not go together
        keys = [f"{sec}.{k}" for sec in ("sim", "spaces") for k in merged[sec]]
        src = sorted({origin[k] for k in keys}) or ["defaults"]
        raise ConfigError(f"{', '.join(src)}: {exc}") from None


def config_from_dict(data: Mapping[str, Mapping[str, Any]]) -> Config:
    """Rebuild a :class:`Config` from :meth:`Config.to_dict` output (artefact metadata)."""
    config, _ = load_config(values=data)
    return config


def _positive(obj: Any, section: str, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value > 0:
            raise ConfigError(f"{section}.{name} must be > 0, got {value}")


def _nonnegative(obj: Any, section: str, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value >= 0:
            raise ConfigError(f"{section}.{name} must be >= 0, got {value}")


def _is_real(x: object) -> bool:
    """A real number (numpy's scalars included), not a bool: what the learner's checks accept."""
    return isinstance(x, numbers.Real) and not isinstance(x, bool)
