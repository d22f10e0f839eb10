"""Who is which level: per-driver type posteriors and the population mixture of types.

A driver is taken to be of one *type* for its whole track: one of the level-0..K
models, or an "other" type (the uniform baseline, and optionally the empirical
state-conditional action distribution of the other drivers). Every type is an
observable model ``pi(a | s)``: the likelihood of a driver under a type is the
product over all its decision steps of ``pi(a_t | s_t)``, each pmf floored the way
the validation floors it (:func:`trafficval.validate.floor_pmf`), so one step the
data record differently (a measurement or classification error) costs a bounded
``log(floor)`` instead of ruling a type out. This uses every step of a driver,
where the KS tests only see the states a driver visited ``n_limit`` times.

From the ``(n_drivers, n_types)`` log-likelihood matrix:

* :func:`fit_mixture`: the population shares of the types by maximum likelihood,
  the EM algorithm for mixing proportions with fixed components (Dempster, Laird
  and Rubin 1977), accelerated by SQUAREM (Varadhan and Roland 2008), vectorised
  over any number of weightings of the drivers at once;
* :func:`population_mixture`: those shares with driver-level bootstrap intervals
  (drivers resampled with replacement, the EM refitted per replicate: a
  replicate is a vector of multinomial counts of the drivers, and all
  replicates are fitted together as weighted EM problems; Efron and Tibshirani
  1993, percentile intervals);
* :func:`type_posterior`: each driver's posterior over the types, with the
  fitted shares (or a uniform prior) as the prior;
* :func:`dynamic_posterior`: *dynamic level-k*: the same posterior after each
  decision step along a driver's track (cumulative over the steps so far, in time
  order), and how many drivers' most likely type changes along the track.

The approach is that of mixture-of-types estimation in behavioural game theory
(Stahl and Wilson 1995; Costa-Gomes, Crawford and Broseta 2001), with the models'
observable action distributions in place of the experiments' choice rules.

References
----------
Costa-Gomes, M., Crawford, V. P., Broseta, B. (2001). Cognition and behavior in
normal-form games: an experimental study. Econometrica 69(5), 1193-1235.
Dempster, A. P., Laird, N. M., Rubin, D. B. (1977). Maximum likelihood from
incomplete data via the EM algorithm. JRSS B 39(1), 1-38.
Efron, B., Tibshirani, R. J. (1993). An Introduction to the Bootstrap. Chapman & Hall.
McLachlan, G., Peel, D. (2000). Finite Mixture Models. Wiley, ch. 2.
Stahl, D. O., Wilson, P. W. (1995). On players' models of other players: theory and
experimental evidence. Games and Economic Behavior 10(1), 218-254.
Varadhan, R., Roland, C. (2008). Simple and globally convergent methods for
accelerating the convergence of any EM algorithm. Scand. J. Statistics 35(2), 335-353.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from trafficval.artifacts import write_text_atomic
from trafficval.policy import Policy
from trafficval.validate import DRIVER_KEYS, floor_pmf

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

UNIFORM = "uniform"
EMPIRICAL = "empirical"
POPULATION_COLUMNS: tuple[str, ...] = ("level", "share", "ci_low", "ci_high")
"""The columns of ``population.csv`` (:func:`write_population`)."""
POPULATION_NAME = "population.csv"
POSTERIORS_NAME = "population_posteriors.csv"
_TINY = 1e-300  # below every floored probability; keeps log() finite


def level_label(level: int) -> str:
    """The type name of a level (the validation's model name): ``level-k``."""
    return f"level-{int(level)}"


# ----------------------------------------------------------------- step likelihoods


def _driver_index(steps: pd.DataFrame) -> tuple[IntArray, pd.DataFrame]:
    """Driver index of each step and the drivers' keys (the DRIVER_KEYS present), sorted."""
    keys = [k for k in DRIVER_KEYS if k in steps.columns]
    if not keys:
        raise ValueError(f"steps need driver keys (some of {', '.join(DRIVER_KEYS)})")
    g = steps.groupby(keys, sort=True, observed=True)
    codes = np.asarray(g.ngroup().to_numpy(), dtype=np.int64)
    drivers = g.size().index.to_frame(index=False)
    return codes, drivers


def step_log_probs(
    steps: pd.DataFrame, models: Mapping[Any, npt.ArrayLike], *, floor: float
) -> FloatArray:
    """``log max(pi_k(a_t | s_t), floor)`` of every decision step under every model.

    Parameters
    ----------
    steps : DataFrame
        ``state`` and ``action`` per decision step.
    models : mapping of name to array, shape (S, A)
        Action probabilities by state of each model, in the mapping's order.
    floor : float, keyword-only
        Smallest probability of a step, in (0, 1).

    Returns
    -------
    ndarray, shape (n_steps, n_models)

    Raises
    ------
    ValueError
        If there are no models, they differ in shape, a state or action is out of
        range, or ``floor`` is not in (0, 1).
    """
    if not models:
        raise ValueError("no models to classify between")
    if not 0.0 < floor < 1.0:
        raise ValueError(f"floor must be in (0, 1), got {floor}")
    tables = [np.asarray(t, dtype=np.float64) for t in models.values()]
    shape = tables[0].shape
    if len(shape) != 2 or any(t.shape != shape for t in tables):
        raise ValueError(f"models must all have shape (S, A); got {[t.shape for t in tables]}")
    s = steps["state"].to_numpy(np.int64)
    a = steps["action"].to_numpy(np.int64)
    if s.size and (s.min() < 0 or s.max() >= shape[0] or a.min() < 0 or a.max() >= shape[1]):
        raise ValueError(f"states must be in [0, {shape[0]}) and actions in [0, {shape[1]})")
    out = np.empty((s.size, len(tables)))
    for j, t in enumerate(tables):  # a handful of models; the steps are vectorised
        out[:, j] = np.log(np.maximum(t[s, a], floor))
    return out


def driver_log_likelihood(
    steps: pd.DataFrame, models: Mapping[Any, npt.ArrayLike], *, floor: float
) -> pd.DataFrame:
    """Per driver, the sum of :func:`step_log_probs` over its steps.

    Returns a frame indexed by the driver keys of ``steps`` (sorted; a plain index
    when only ``vehicle_id`` is there), one column per model (the mapping's keys).
    """
    logp = step_log_probs(steps, models, floor=floor)
    codes, drivers = _driver_index(steps)
    ll = _sum_by(codes, logp, len(drivers))
    if drivers.shape[1] == 1:
        index: pd.Index = pd.Index(drivers.iloc[:, 0], name=drivers.columns[0])
    else:
        index = pd.MultiIndex.from_frame(drivers)
    return pd.DataFrame(ll, index=index, columns=list(models))


def _sum_by(codes: IntArray, values: FloatArray, n: int) -> FloatArray:
    """Column sums of ``values`` by group ``codes`` (0..n-1): ``(n, values.shape[1])``."""
    out = np.empty((n, values.shape[1]))
    for j in range(values.shape[1]):  # per type, not per row
        out[:, j] = np.bincount(codes, weights=values[:, j], minlength=n)
    return out


def _empirical_log_probs(
    state: IntArray,
    action: IntArray,
    driver: IntArray,
    *,
    floor: float,
    smoothing: float,
    n_actions: int,
) -> FloatArray:
    """Leave-one-driver-out empirical model: log pi_{-i}(a_t | s_t) of every step.

    ``pi_{-i}(. | s)`` is the other drivers' action counts in s smoothed with
    ``smoothing`` pseudo-steps toward the overall action distribution (one
    pseudo-count per action), then floored like the models. A driver's own steps
    never predict themselves (the model is cross-validated, not fitted in-sample).
    """  # fmt: skip
    n = state.size
    overall = np.bincount(action, minlength=n_actions).astype(np.float64) + 1.0
    overall /= overall.sum()
    _, s_idx = np.unique(state, return_inverse=True)
    s_idx = s_idx.ravel()
    n_s = int(s_idx.max()) + 1 if n else 0
    all_rows = np.bincount(s_idx * n_actions + action, minlength=n_s * n_actions)
    all_rows = all_rows.reshape(n_s, n_actions).astype(np.float64)
    _, ds_idx = np.unique(driver * max(n_s, 1) + s_idx, return_inverse=True)
    ds_idx = ds_idx.ravel()
    n_ds = int(ds_idx.max()) + 1 if n else 0
    own = np.bincount(ds_idx * n_actions + action, minlength=n_ds * n_actions)
    own = own.reshape(n_ds, n_actions).astype(np.float64)
    rows = all_rows[s_idx] - own[ds_idx]  # the other drivers' counts in the step's state
    pmf = (rows + smoothing * overall) / (rows.sum(axis=1, keepdims=True) + smoothing)
    pmf = floor_pmf(pmf, floor)
    return np.log(pmf[np.arange(n), action])


def _model_probs(model: npt.ArrayLike | Policy, smoothing: float) -> FloatArray:
    """A model's pmf table: smoothed by its visits if it was estimated from them."""
    if isinstance(model, Policy):
        if model.visit_filter:
            from trafficval.calibration.score import smoothed_probs

            return smoothed_probs(model, smoothing)
        return np.asarray(model.probs, dtype=np.float64)
    return np.asarray(model, dtype=np.float64)


@dataclass(frozen=True)
class TypeLikelihood:
    """The log-likelihood of every driver (and every step) under every type."""

    types: tuple[str, ...]
    drivers: pd.DataFrame  # driver keys, one row per driver (the rows of loglik)
    loglik: FloatArray  # (n_drivers, n_types): sum over the driver's steps
    n_steps: IntArray  # decision steps per driver
    step_logp: FloatArray  # (n_steps, n_types), in the rows' order of the steps given
    step_driver: IntArray  # driver (row of loglik) of each step
    step_time: FloatArray  # t_s of each step (the order within a driver)

    @property
    def n_drivers(self) -> int:
        return int(self.loglik.shape[0])


def type_likelihood(
    steps: pd.DataFrame,
    models: Mapping[int, npt.ArrayLike | Policy],
    *,
    floor: float = 0.01,
    uniform: bool = True,
    empirical: bool = False,
    smoothing: float = 1.0,
) -> TypeLikelihood:
    """The log-likelihood of each driver's observed actions under each type.

    Parameters
    ----------
    steps : DataFrame
        Decision steps (:func:`trafficval.steps.decision_steps`): the driver keys
        (some of ``location, period, vehicle_id``), ``state``, ``action`` and, for
        the order along a track, ``t_s`` (the row order if absent).
    models : mapping of int to Policy or array, shape (S, 7)
        The observable action distributions of the levels (rows summing to 1). A
        :class:`~trafficval.policy.Policy` estimated from visits (``visit_filter``: an
        observable model, a trained policy) is first smoothed with ``smoothing``
        pseudo-steps toward its overall action distribution
        (:func:`trafficval.calibration.score.smoothed_probs`), so a state the model
        saw once or never counts for what it is worth, not as a sure pmf; rules and
        arrays are taken as they are.
    floor : float, keyword-only
        Every pmf is then floored with :func:`~trafficval.validate.floor_pmf` at this
        value (``validate.floor``, 0.01), in (0, 1).
    uniform : bool, keyword-only
        Add the uniform "other" type (1/7 everywhere).
    empirical : bool, keyword-only
        Add the empirical state-conditional type: per driver, the other drivers'
        action distribution in each state, smoothed with ``smoothing`` pseudo-steps
        toward the overall action distribution (leave-one-driver-out).
    smoothing : float, keyword-only
        Pseudo-steps of the models estimated from visits and of the empirical type, > 0.

    Returns
    -------
    TypeLikelihood
        Types ``level-k`` (in level order), then ``uniform`` and ``empirical``.

    Raises
    ------
    ValueError
        If there are no steps or no models, a level is negative, the tables differ
        in shape, a state or action is out of range, or ``floor`` or ``smoothing``
        is out of range.

    References
    ----------
    Stahl, D. O., Wilson, P. W. (1995). On players' models of other players: theory
    and experimental evidence. Games and Economic Behavior 10(1), 218-254.

    Examples
    --------
    >>> import numpy as np, pandas as pd
    >>> p0 = np.tile([0.9, 0.1, 0, 0, 0, 0, 0], (2, 1))
    >>> steps = pd.DataFrame({"vehicle_id": [1, 1, 2], "state": [0, 1, 0], "action": [0, 0, 6]})
    >>> lik = type_likelihood(steps, {0: p0})
    >>> lik.types, lik.loglik.shape
    (('level-0', 'uniform'), (2, 2))
    """
    if len(steps) == 0:
        raise ValueError("no decision steps")
    if not models:
        raise ValueError("no models to classify between")
    if any(int(k) < 0 for k in models):
        raise ValueError(f"levels must be >= 0, got {sorted(models)}")
    if not 0.0 < floor < 1.0:
        raise ValueError(f"floor must be in (0, 1), got {floor}")
    if not smoothing > 0:
        raise ValueError(f"smoothing must be > 0, got {smoothing}")
    levels = sorted(int(k) for k in models)
    tables: dict[str, FloatArray] = {
        level_label(k): floor_pmf(_model_probs(models[k], smoothing), floor) for k in levels
    }
    logp = step_log_probs(steps, tables, floor=_TINY)  # the tables are floored already
    n_actions = next(iter(tables.values())).shape[1]
    codes, drivers = _driver_index(steps)
    cols = [logp]
    types = list(tables)
    if uniform:
        cols.append(np.full((len(steps), 1), math.log(1.0 / n_actions)))
        types.append(UNIFORM)
    if empirical:
        emp = _empirical_log_probs(
            steps["state"].to_numpy(np.int64), steps["action"].to_numpy(np.int64), codes,
            floor=floor, smoothing=smoothing, n_actions=n_actions,
        )  # fmt: skip
        cols.append(emp[:, None])
        types.append(EMPIRICAL)
    step_logp = np.hstack(cols) if len(cols) > 1 else logp
    time = (
        steps["t_s"].to_numpy(np.float64)
        if "t_s" in steps.columns
        else np.arange(len(steps), dtype=np.float64)
    )
    return TypeLikelihood(
        types=tuple(types),
        drivers=drivers,
        loglik=_sum_by(codes, step_logp, len(drivers)),
        n_steps=np.bincount(codes, minlength=len(drivers)).astype(np.int64),
        step_logp=step_logp,
        step_driver=codes,
        step_time=time,
    )


# ----------------------------------------------------------------------- posteriors


def _check_loglik(loglik: npt.ArrayLike) -> FloatArray:
    ll = np.asarray(loglik, dtype=np.float64)
    if ll.ndim != 2 or ll.shape[0] < 1 or ll.shape[1] < 1:
        raise ValueError(
            f"loglik must be a 2-d array (n_drivers, n_types) with at least one of each, "
            f"got shape {ll.shape}"
        )
    if not np.all(np.isfinite(ll)):
        bad = int((~np.isfinite(ll)).sum())
        raise ValueError(f"loglik must be finite; {bad} entries are not (floor the models)")
    return ll


def _check_simplex(p: npt.ArrayLike, k: int, name: str) -> FloatArray:
    q = np.asarray(p, dtype=np.float64)
    if q.shape != (k,):
        raise ValueError(f"{name} must have one entry per type ({k}), got shape {q.shape}")
    if not np.all(np.isfinite(q)) or q.min() < 0 or not q.sum() > 0:
        raise ValueError(f"{name} must be non-negative with a positive sum, got {q.tolist()}")
    return q / q.sum()


def _softmax_rows(x: FloatArray) -> FloatArray:
    z = np.exp(x - x.max(axis=1, keepdims=True))
    out: FloatArray = z / z.sum(axis=1, keepdims=True)
    return out


def type_posterior(loglik: npt.ArrayLike, *, prior: npt.ArrayLike | None = None) -> FloatArray:
    """Each driver's posterior probability of each type.

    ``P(type k | driver i) = prior_k L_ik / sum_j prior_j L_ij``, computed in log
    space (a log-sum-exp per row), so drivers of hundreds of steps do not underflow.

    Parameters
    ----------
    loglik : array_like, shape (n_drivers, n_types)
        Log-likelihood of each driver under each type (:attr:`TypeLikelihood.loglik`).
    prior : array_like, shape (n_types,), optional, keyword-only
        Prior type probabilities (normalised here), e.g. the population shares of
        :func:`population_mixture`; uniform by default. A zero entry gives that type
        posterior 0.

    Returns
    -------
    ndarray, shape (n_drivers, n_types)
        Rows summing to 1.

    Raises
    ------
    ValueError
        If ``loglik`` is not a finite 2-d array, or ``prior`` has the wrong length,
        a negative entry or a zero sum.

    References
    ----------
    McLachlan, G., Peel, D. (2000). Finite Mixture Models. Wiley, sec. 1.15.

    Examples
    --------
    >>> type_posterior([[0.0, -np.log(3.0)]]).round(3)
    array([[0.75, 0.25]])
    """
    ll = _check_loglik(loglik)
    k = ll.shape[1]
    pi = np.full(k, 1.0 / k) if prior is None else _check_simplex(prior, k, "prior")
    with np.errstate(divide="ignore"):
        return _softmax_rows(ll + np.log(pi))


# ------------------------------------------------------------------------------ EM


@dataclass(frozen=True)
class MixtureFit:
    """Maximum-likelihood mixing proportions of fixed components (:func:`fit_mixture`).

    With several weightings at once (``weights`` of shape (B, n_drivers)), every
    array has a leading axis of length B.
    """

    share: FloatArray  # (n_types,) or (B, n_types)
    log_likelihood: FloatArray | float  # at ``share`` (with the weights)
    iterations: int  # SQUAREM cycles (3 EM steps each) until the last one converged
    converged: npt.NDArray[np.bool_] | bool


def _scaled(ll: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``L = exp(ll - rowmax)`` (entries in (0, 1], one 1 per row) and the row maxima."""
    m = ll.max(axis=1, keepdims=True)
    return np.exp(ll - m), m[:, 0]


def _em_weighted(
    P: FloatArray, W: FloatArray, theta: FloatArray, *, tol: float, max_iter: int
) -> tuple[FloatArray, FloatArray, int, npt.NDArray[np.bool_]]:
    """EM of mixing proportions, B weightings of the drivers at once, SQUAREM-accelerated.

    ``P`` (N, K): scaled likelihoods; ``W`` (B, N): driver weights (counts); ``theta``
    (B, K): start. One EM step is two matrix products, ``D = theta P^T`` (the mixture
    density of every driver under every weighting) and ``theta (W / D) P / n``.
    Rows stop when their largest change of a share is below ``tol``.
    Returns the shares, the weighted log-likelihoods (scaled, without the row maxima),
    the cycles run and the converged mask.
    """
    B = W.shape[0]
    n = W.sum(axis=1)
    theta = theta.copy()
    ll = np.full(B, -np.inf)
    done = np.zeros(B, dtype=bool)
    it = 0

    def step(th: FloatArray, w: FloatArray, nn: FloatArray) -> tuple[FloatArray, FloatArray]:
        d = np.maximum(th @ P.T, _TINY)
        new = th * ((w / d) @ P) / nn[:, None]
        return new, (w * np.log(d)).sum(axis=1)

    while it < max_iter and not done.all():
        it += 1
        act = np.flatnonzero(~done)
        w, nn, t0 = W[act], n[act], theta[act]
        t1, _ = step(t0, w, nn)
        t2, ll1 = step(t1, w, nn)
        r = t1 - t0
        v = t2 - t1 - r
        rn, vn = np.sqrt((r * r).sum(axis=1)), np.sqrt((v * v).sum(axis=1))
        with np.errstate(divide="ignore", invalid="ignore"):
            alpha = np.where(vn > 0, -rn / vn, -1.0)
        alpha = np.minimum(alpha, -1.0)[:, None]  # alpha = -1 is two plain EM steps (t2)
        tp = t0 - 2.0 * alpha * r + alpha * alpha * v
        bad = (tp <= 0).any(axis=1)
        tp[bad] = t2[bad]  # outside the simplex: fall back to the plain steps
        tp /= tp.sum(axis=1, keepdims=True)
        t3, llp = step(tp, w, nn)
        worse = llp < ll1 - 1e-10 * np.abs(ll1)  # extrapolation lost likelihood: plain steps
        new = np.where(worse[:, None], t2, t3)
        new /= new.sum(axis=1, keepdims=True)
        delta = np.abs(new - t0).max(axis=1)
        theta[act] = new
        ll[act] = np.where(worse, ll1, llp)
        done[act] = delta < tol
    # the log-likelihood at the final shares
    d = np.maximum(theta @ P.T, _TINY)
    ll = (W * np.log(d)).sum(axis=1)
    return theta, ll, it, done


def _check_em_options(tol: float, max_iter: int) -> None:
    if not (isinstance(tol, (int, float)) and 0.0 < tol < 1.0):
        raise ValueError(f"tol must be in (0, 1), got {tol}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}")


def fit_mixture(
    loglik: npt.ArrayLike,
    *,
    weights: npt.ArrayLike | None = None,
    init: npt.ArrayLike | None = None,
    tol: float = 1e-8,
    max_iter: int = 5000,
) -> MixtureFit:
    """Maximum-likelihood population shares of the types, by EM.

    Maximises ``sum_i w_i log sum_k pi_k L_ik`` over the simplex, the components
    ``L_ik = exp(loglik[i, k])`` being fixed (the drivers' likelihoods under each
    type). Each EM step is ``pi_k <- pi_k sum_i w_i L_ik / (n sum_j pi_j L_ij)``;
    SQUAREM extrapolates every two steps (falling back to the plain steps whenever
    that leaves the simplex or loses likelihood, so the likelihood never decreases).

    Parameters
    ----------
    loglik : array_like, shape (n_drivers, n_types)
        Log-likelihood of each driver under each type, finite.
    weights : array_like, shape (n_drivers,) or (B, n_drivers), optional, keyword-only
        Non-negative driver weights (counts of a bootstrap resample); several rows
        fit B weightings at once. All ones by default.
    init : array_like, shape (n_types,) or (B, n_types), optional, keyword-only
        Starting shares, all > 0; uniform by default.
    tol : float, keyword-only
        Convergence: the largest change of a share in a SQUAREM cycle, in (0, 1).
    max_iter : int, keyword-only
        Largest number of SQUAREM cycles, >= 1.

    Returns
    -------
    MixtureFit

    Raises
    ------
    ValueError
        If ``loglik`` is not a finite 2-d array, ``weights`` or ``init`` have the
        wrong shape or invalid entries, or ``tol`` or ``max_iter`` are out of range.

    References
    ----------
    Dempster, A. P., Laird, N. M., Rubin, D. B. (1977). Maximum likelihood from
    incomplete data via the EM algorithm. JRSS B 39(1), 1-38.
    Varadhan, R., Roland, C. (2008). Simple and globally convergent methods for
    accelerating the convergence of any EM algorithm. Scand. J. Statistics 35(2),
    335-353.

    Examples
    --------
    >>> import numpy as np
    >>> ll = np.log([[0.9, 0.1], [0.8, 0.2], [0.1, 0.9], [0.9, 0.1]])
    >>> fit_mixture(ll).share.round(2)
    array([0.8, 0.2])
    """
    ll = _check_loglik(loglik)
    _check_em_options(tol, max_iter)
    N, K = ll.shape
    if weights is None:
        W = np.ones((1, N))
        single = True
    else:
        W = np.asarray(weights, dtype=np.float64)
        single = W.ndim == 1
        W = np.atleast_2d(W)
        if W.ndim != 2 or W.shape[1] != N:
            raise ValueError(f"weights must have shape ({N},) or (B, {N}), got {W.shape}")
        if not np.all(np.isfinite(W)) or W.min() < 0 or not (W.sum(axis=1) > 0).all():
            raise ValueError("weights must be finite, non-negative, with a positive sum per row")
    B = W.shape[0]
    if init is None:
        theta = np.full((B, K), 1.0 / K)
    else:
        t = np.asarray(init, dtype=np.float64)
        t = np.broadcast_to(t, (B, K)) if t.shape in ((K,), (1, K)) else t
        if t.shape != (B, K) or not np.all(np.isfinite(t)) or t.min() <= 0:
            raise ValueError(f"init must have shape ({K},) or ({B}, {K}) with entries > 0")
        theta = t / t.sum(axis=1, keepdims=True)
    P, m = _scaled(ll)
    share, llw, it, done = _em_weighted(P, W, theta, tol=tol, max_iter=int(max_iter))
    llw = llw + W @ m
    if single:
        return MixtureFit(share[0], float(llw[0]), it, bool(done[0]))
    return MixtureFit(share, llw, it, done)


@dataclass(frozen=True)
class PopulationMixture:
    """The population shares of the types with driver-level bootstrap intervals."""

    types: tuple[str, ...]
    share: FloatArray  # maximum-likelihood shares (EM on all drivers)
    ci_low: FloatArray
    ci_high: FloatArray
    confidence: float
    n_drivers: int
    n_boot: int
    boot: FloatArray  # (n_boot, n_types): the replicates' shares
    log_likelihood: float
    converged: bool  # the fit on all drivers
    boot_converged: float  # share of the replicates whose EM converged

    def table(self) -> pd.DataFrame:
        """``population.csv``: :data:`POPULATION_COLUMNS`, one row per type."""
        return pd.DataFrame(
            {
                "level": list(self.types),
                "share": self.share,
                "ci_low": self.ci_low,
                "ci_high": self.ci_high,
            }
        )[list(POPULATION_COLUMNS)]


def population_mixture(
    loglik: npt.ArrayLike,
    *,
    types: Sequence[str] | None = None,
    n_boot: int = 1000,
    confidence: float = 0.95,
    seed: int | np.random.Generator | None = 2019,
    tol: float = 1e-8,
    max_iter: int = 5000,
    chunk: int = 250,
) -> PopulationMixture:
    """Population shares of the types (EM) and their driver-level bootstrap intervals.

    The drivers are resampled with replacement ``n_boot`` times; a replicate is the
    vector of counts of each driver in the resample (multinomial), and all replicates
    are fitted together by weighted EM (:func:`fit_mixture` with a ``(B, n_drivers)``
    weight matrix, ``chunk`` replicates per batch), each started near the full fit.
    The interval of a share is the percentile interval of its replicates, widened to
    the estimate where that lies outside it (a share at the edge of the simplex). Drivers,
    not steps, are resampled: a driver's steps are dependent (a driver repeats its
    action in a state far more often than chance), its type is one draw.

    Parameters
    ----------
    loglik : array_like, shape (n_drivers, n_types)
        Log-likelihood of each driver under each type, finite.
    types : sequence of str, optional, keyword-only
        Type names (``level`` column of :meth:`PopulationMixture.table`); ``type-0``,
        ... by default.
    n_boot : int, keyword-only
        Bootstrap replicates, >= 1.
    confidence : float, keyword-only
        Coverage of the intervals, in (0, 1).
    seed : int, Generator or None, keyword-only
        Seed of the resampling (a :class:`numpy.random.Generator` is used as is).
    tol, max_iter : keyword-only
        EM convergence (:func:`fit_mixture`).
    chunk : int, keyword-only
        Replicates fitted per batch (memory: ``chunk x n_drivers`` floats), >= 1.

    Returns
    -------
    PopulationMixture

    Raises
    ------
    ValueError
        If ``loglik`` is not a finite 2-d array, ``types`` does not name each column
        once, or an option is out of range.

    References
    ----------
    Efron, B., Tibshirani, R. J. (1993). An Introduction to the Bootstrap. Chapman &
    Hall, ch. 13 (percentile intervals).

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> ll = np.log(rng.dirichlet([1, 1], 200))
    >>> mix = population_mixture(ll, types=["a", "b"], n_boot=200, seed=1)
    >>> list(mix.table().columns)
    ['level', 'share', 'ci_low', 'ci_high']
    >>> bool(np.all((mix.ci_low <= mix.share) & (mix.share <= mix.ci_high)))
    True
    """
    ll = _check_loglik(loglik)
    N, K = ll.shape
    names = tuple(f"type-{k}" for k in range(K)) if types is None else tuple(map(str, types))
    if len(names) != K or len(set(names)) != K:
        raise ValueError(f"types must name each of the {K} columns once, got {list(names)}")
    if isinstance(n_boot, bool) or not isinstance(n_boot, (int, np.integer)) or n_boot < 1:
        raise ValueError(f"n_boot must be an integer >= 1, got {n_boot!r}")
    if not (isinstance(confidence, (int, float)) and 0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise ValueError(f"chunk must be an integer >= 1, got {chunk!r}")
    _check_em_options(tol, max_iter)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    full = fit_mixture(ll, tol=tol, max_iter=max_iter)
    P, _ = _scaled(ll)
    start = 0.9 * np.asarray(full.share) + 0.1 / K  # near the fit, every share > 0
    boot = np.empty((int(n_boot), K))
    conv = np.empty(int(n_boot), dtype=bool)
    for lo in range(0, int(n_boot), int(chunk)):  # batches of replicates, not one by one
        b = min(int(chunk), int(n_boot) - lo)
        draw = rng.integers(0, N, size=(b, N))
        counts = np.bincount((draw + N * np.arange(b)[:, None]).ravel(), minlength=b * N)
        W = counts.reshape(b, N).astype(np.float64)
        th, _, _, done = _em_weighted(P, W, np.tile(start, (b, 1)), tol=tol, max_iter=int(max_iter))
        boot[lo : lo + b], conv[lo : lo + b] = th, done
    a = (1.0 - confidence) / 2.0
    low, high = np.quantile(boot, [a, 1.0 - a], axis=0)
    share = np.asarray(full.share)
    return PopulationMixture(
        types=names,
        share=share,
        ci_low=np.minimum(low, share),
        ci_high=np.maximum(high, share),
        confidence=float(confidence),
        n_drivers=N,
        n_boot=int(n_boot),
        boot=boot,
        log_likelihood=float(full.log_likelihood),
        converged=bool(full.converged),
        boot_converged=float(conv.mean()),
    )


# ----------------------------------------------------------------- dynamic level-k


@dataclass(frozen=True)
class DynamicPosterior:
    """The type posterior along each driver's track, after each of its decision steps."""

    types: tuple[str, ...]
    track: pd.DataFrame  # driver (row of the likelihood), step (1..n), t_s, one column a type
    most_likely: IntArray  # type index of the largest posterior, per track row
    changes: IntArray  # per driver: times the most likely type changed along the track
    late: npt.NDArray[np.bool_]  # per driver: it changed after the posterior was >= confident
    changed: float  # share of drivers (>= 2 steps) whose most likely type ever changes
    changed_after_confident: float  # ... changes after the posterior was >= confident once
    confident: float
    drivers: int  # drivers with >= 2 steps


def dynamic_posterior(
    likelihood: TypeLikelihood,
    *,
    prior: npt.ArrayLike | None = None,
    confident: float = 0.9,
) -> DynamicPosterior:
    """Dynamic level-k: the posterior over types after each step along a driver's track.

    After the driver's t-th decision step (its steps in time order), the posterior is
    :func:`type_posterior` of the log-likelihood of its first t steps, a cumulative sum
    per driver. A driver of one fixed type has a posterior that settles on one type;
    one whose most likely type keeps changing, in particular after the posterior had
    already put ``confident`` on one type, behaves like different levels on different
    parts of its track.

    Parameters
    ----------
    likelihood : TypeLikelihood
        From :func:`type_likelihood` (the per-step log-probabilities and times).
    prior : array_like, shape (n_types,), optional, keyword-only
        As in :func:`type_posterior` (e.g. the population shares); uniform by default.
    confident : float, keyword-only
        The posterior of one type that counts as confident, in (0.5, 1).

    Returns
    -------
    DynamicPosterior

    Raises
    ------
    ValueError
        If ``prior`` is invalid (:func:`type_posterior`) or ``confident`` is not in
        (0.5, 1).

    References
    ----------
    Camerer, C. F., Ho, T.-H., Chong, J.-K. (2004). A cognitive hierarchy model of
    games. QJE 119(3), 861-898 (levels as types; here tested along the track).

    Examples
    --------
    >>> import numpy as np, pandas as pd
    >>> p0 = np.tile([0.9, 0.1, 0, 0, 0, 0, 0], (1, 1))
    >>> steps = pd.DataFrame({"vehicle_id": [1, 1, 1], "t_s": [0.0, 1.0, 2.0],
    ...                       "state": [0, 0, 0], "action": [0, 0, 0]})
    >>> dyn = dynamic_posterior(type_likelihood(steps, {0: p0}))
    >>> dyn.track["step"].tolist(), dyn.changed
    ([1, 2, 3], 0.0)
    """
    if not (isinstance(confident, (int, float)) and 0.5 < confident < 1.0):
        raise ValueError(f"confident must be in (0.5, 1), got {confident}")
    K = len(likelihood.types)
    pi = np.full(K, 1.0 / K) if prior is None else _check_simplex(prior, K, "prior")
    drv = likelihood.step_driver
    order = np.lexsort((likelihood.step_time, drv))
    d = drv[order]
    n = likelihood.n_drivers
    cs = np.cumsum(likelihood.step_logp[order], axis=0)
    start = np.searchsorted(d, np.arange(n))  # first row of each driver (sorted by driver)
    before = np.vstack([np.zeros((1, K)), cs])[start]  # the cumulative sum before it
    cum = cs - before[d]
    with np.errstate(divide="ignore"):
        post = _softmax_rows(cum + np.log(pi))
    step = np.arange(d.size) - start[d] + 1
    best = post.argmax(axis=1).astype(np.int64)
    same = np.zeros(d.size, dtype=bool)
    same[1:] = d[1:] == d[:-1]
    change = same & np.r_[False, best[1:] != best[:-1]]
    sure = post.max(axis=1) >= confident
    sure_cum = np.cumsum(sure) - np.r_[0, np.cumsum(sure)][start][d]  # sure so far, per driver
    was_sure = np.zeros(d.size, dtype=bool)
    was_sure[1:] = same[1:] & (sure_cum[:-1] > 0)
    changes = np.bincount(d, weights=change, minlength=n).astype(np.int64)
    late = np.bincount(d, weights=change & was_sure, minlength=n) > 0
    multi = likelihood.n_steps >= 2
    m = int(multi.sum())
    track = pd.DataFrame({"driver": d, "step": step, "t_s": likelihood.step_time[order]})
    for j, name in enumerate(likelihood.types):
        track[name] = post[:, j]
    return DynamicPosterior(
        types=likelihood.types,
        track=track,
        most_likely=best,
        changes=changes,
        late=late,
        changed=float((changes[multi] > 0).mean()) if m else float("nan"),
        changed_after_confident=float(late[multi].mean()) if m else float("nan"),
        confident=float(confident),
        drivers=m,
    )


# ------------------------------------------------------------------- known answers


def sample_steps(
    models: Mapping[int, npt.ArrayLike],
    shares: npt.ArrayLike,
    *,
    n_drivers: int,
    steps_per_driver: int | npt.ArrayLike,
    state_probs: npt.ArrayLike | None = None,
    seed: int | np.random.Generator | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Decision steps of drivers drawn from a known mixture of level models.

    Each driver's level is drawn with probabilities ``shares`` (levels in sorted
    order), its states independently from ``state_probs`` (uniform by default) and
    its action in each from its level's ``pi(. | s)``. A known answer for
    :func:`population_mixture` (tests, benchmarks, power: how many steps tell the
    levels apart), without the simulator.

    Returns the steps (``vehicle_id, t_s, state, action``) and the truth
    (``vehicle_id, level``).

    Raises
    ------
    ValueError
        If ``shares`` does not have one non-negative entry per level, the tables
        differ in shape, or the counts are invalid.

    Examples
    --------
    >>> import numpy as np
    >>> p = {0: np.tile(np.eye(7)[0], (3, 1)), 1: np.tile(np.eye(7)[1], (3, 1))}
    >>> steps, truth = sample_steps(p, [0.5, 0.5], n_drivers=4, steps_per_driver=2, seed=0)
    >>> len(steps), sorted(truth.columns)
    (8, ['level', 'vehicle_id'])
    """
    levels = sorted(int(k) for k in models)
    if not levels:
        raise ValueError("no models to sample from")
    tables = [np.asarray(models[k], dtype=np.float64) for k in levels]
    if tables[0].ndim != 2 or any(t.shape != tables[0].shape for t in tables):
        raise ValueError(f"models must all have shape (S, A); got {[t.shape for t in tables]}")
    w = _check_simplex(shares, len(levels), "shares")
    if isinstance(n_drivers, bool) or not isinstance(n_drivers, (int, np.integer)) or n_drivers < 1:
        raise ValueError(f"n_drivers must be an integer >= 1, got {n_drivers!r}")
    n_steps = np.broadcast_to(np.asarray(steps_per_driver, dtype=np.int64), (int(n_drivers),))
    if n_steps.min() < 1:
        raise ValueError("steps_per_driver must be >= 1")
    S, A = tables[0].shape
    q = (
        np.full(S, 1.0 / S)
        if state_probs is None
        else _check_simplex(state_probs, S, "state_probs")
    )
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    level = rng.choice(len(levels), size=int(n_drivers), p=w)
    vid = np.repeat(np.arange(int(n_drivers), dtype=np.int64), n_steps)
    state = rng.choice(S, size=vid.size, p=q)
    cdf = np.cumsum(np.stack(tables)[level[vid], state], axis=1)
    u = rng.random(vid.size) * cdf[:, -1]
    action = np.minimum((u[:, None] >= cdf).sum(axis=1), A - 1)
    first = np.r_[0, np.cumsum(n_steps)[:-1]]
    steps = pd.DataFrame({
        "vehicle_id": vid, "t_s": (np.arange(vid.size) - first[vid]).astype(np.float64),
        "state": state.astype(np.int64), "action": action.astype(np.int64),
    })  # fmt: skip
    truth = pd.DataFrame({"vehicle_id": np.arange(int(n_drivers), dtype=np.int64),
                          "level": np.asarray(levels, dtype=np.int64)[level]})  # fmt: skip
    return steps, truth


# ------------------------------------------------------------------------- outputs


def posterior_table(
    likelihood: TypeLikelihood, posterior: npt.ArrayLike, *, truth: pd.DataFrame | None = None
) -> pd.DataFrame:
    """Per driver: keys, decision steps, the posterior of each type and the most likely.

    With ``truth`` (:func:`trafficval.validate.read_truth`, or ``vehicle_id`` and
    ``level`` as in ``truth.csv``), a ``true_level`` column.
    """
    post = np.asarray(posterior, dtype=np.float64)
    if post.shape != likelihood.loglik.shape:
        raise ValueError(f"posterior must have shape {likelihood.loglik.shape}, got {post.shape}")
    out = likelihood.drivers.copy()
    out["steps"] = likelihood.n_steps
    for j, name in enumerate(likelihood.types):
        out[f"p_{name}"] = post[:, j]
    out["most_likely"] = np.asarray(likelihood.types, dtype=object)[post.argmax(axis=1)]
    if truth is not None:
        from trafficval.validate import true_levels

        if "true_level" not in truth.columns and "level" in truth.columns:
            truth = truth.rename(columns={"level": "true_level"})
        out["true_level"] = true_levels(out, truth)
    return out


def write_population(mixture: PopulationMixture, path: str | Path) -> Path:
    """Write ``population.csv`` (:data:`POPULATION_COLUMNS`) atomically (temp + rename)."""
    p = Path(path)
    write_text_atomic(p, mixture.table().to_csv(index=False))
    return p


__all__ = [
    "EMPIRICAL",
    "POPULATION_COLUMNS",
    "UNIFORM",
    "DynamicPosterior",
    "MixtureFit",
    "PopulationMixture",
    "TypeLikelihood",
    "driver_log_likelihood",
    "dynamic_posterior",
    "fit_mixture",
    "population_mixture",
    "posterior_table",
    "sample_steps",
    "step_log_probs",
    "type_likelihood",
    "type_posterior",
    "write_population",
]
