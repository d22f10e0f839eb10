"""Who is which level: type posteriors, the population mixture by EM and its intervals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from trafficval.population import (
    POPULATION_COLUMNS,
    dynamic_posterior,
    fit_mixture,
    population_mixture,
    posterior_table,
    sample_steps,
    step_log_probs,
    type_likelihood,
    type_posterior,
    write_population,
)
from trafficval.validate import floor_pmf

S, A = 30, 7
SHARES = np.array([0.15, 0.45, 0.25, 0.15])  # the unequal mixture of levels 0-3


def _models(rng: np.random.Generator, sharpness: float, k: int = 4) -> dict[int, np.ndarray]:
    return {lv: rng.dirichlet(np.full(A, sharpness), S) for lv in range(k)}


def _loglik(seed: int, n_drivers: int, n_steps: int, sharpness: float) -> tuple[np.ndarray, ...]:
    """A likelihood matrix of drivers drawn from the known mixture, and their true levels."""
    rng = np.random.default_rng(seed)
    models = _models(rng, sharpness)
    steps, truth = sample_steps(
        models, SHARES, n_drivers=n_drivers, steps_per_driver=n_steps, seed=rng
    )
    lik = type_likelihood(steps, models, uniform=False)
    return lik.loglik, truth["level"].to_numpy()


# ---------------------------------------------------------------- likelihoods


def test_the_type_loglik_is_the_sum_of_the_floored_log_probabilities() -> None:
    p0 = np.tile([0.9, 0.1, 0, 0, 0, 0, 0], (2, 1))
    p1 = np.tile([0.2, 0.2, 0.2, 0.1, 0.1, 0.1, 0.1], (2, 1))
    steps = pd.DataFrame({"vehicle_id": [4, 4, 9], "state": [0, 1, 1], "action": [0, 6, 1]})
    lik = type_likelihood(steps, {1: p1, 0: p0}, floor=0.01)
    assert lik.types == ("level-0", "level-1", "uniform")
    f0, f1 = floor_pmf(p0, 0.01), floor_pmf(p1, 0.01)
    assert lik.loglik[0, 0] == pytest.approx(np.log(f0[0, 0]) + np.log(f0[1, 6]))
    assert f0[1, 6] < 0.01 and lik.loglik[0, 0] > np.log(0.9) + np.log(1e-3)
    assert lik.loglik[1, 1] == pytest.approx(np.log(f1[1, 1]))
    assert lik.loglik[:, 2] == pytest.approx([2 * np.log(1 / 7), np.log(1 / 7)])
    assert lik.n_steps.tolist() == [2, 1] and lik.drivers["vehicle_id"].tolist() == [4, 9]


def test_the_empirical_type_predicts_each_driver_from_the_others_only() -> None:
    # drivers 1 and 2 both in state 0; driver 1 always maintains, driver 2 accelerates
    steps = pd.DataFrame(
        {"vehicle_id": [1, 1, 1, 2], "state": [0, 0, 0, 0], "action": [0, 0, 0, 1]}
    )
    lik = type_likelihood(steps, {0: np.full((1, A), 1 / A)}, empirical=True, smoothing=1.0)
    assert lik.types[-1] == "empirical"
    overall = (np.bincount(steps["action"], minlength=A) + 1.0) / (4 + A)
    # driver 1 is predicted by driver 2's single accelerate, and the other way round
    p_for_1 = floor_pmf((np.eye(A)[1] + overall) / 2.0, 0.01)
    p_for_2 = floor_pmf((3 * np.eye(A)[0] + overall) / 4.0, 0.01)
    assert lik.loglik[0, -1] == pytest.approx(3 * np.log(p_for_1[0]))
    assert lik.loglik[1, -1] == pytest.approx(np.log(p_for_2[1]))


def test_a_model_estimated_from_visits_is_smoothed_by_them() -> None:
    """A state the model saw once is not a sure pmf; one it never saw is its overall pmf."""
    from trafficval.calibration.score import smoothed_probs
    from trafficval.config import SpacesConfig
    from trafficval.policy import Policy

    probs = np.tile(np.eye(A)[0], (3, 1))  # maintain everywhere, as estimated
    visits = np.array([1000, 1, 0])
    model = Policy(level=1, probs=probs, visits=visits, spaces=SpacesConfig())
    steps = pd.DataFrame({"vehicle_id": [1, 2, 3], "state": [0, 1, 2], "action": [1, 1, 1]})
    lik = type_likelihood(steps, {1: model}, uniform=False, smoothing=2.0)
    expect = np.log(floor_pmf(smoothed_probs(model, 2.0), 0.01)[[0, 1, 2], 1])
    np.testing.assert_allclose(lik.loglik[:, 0], expect)
    assert lik.loglik[0, 0] < lik.loglik[1, 0] < lik.loglik[2, 0]  # less sure, less penalty
    raw = type_likelihood(steps, {1: probs}, uniform=False)  # an array is taken as it is
    np.testing.assert_allclose(raw.loglik[:, 0], np.log(floor_pmf(probs, 0.01)[0, 1]))


# ------------------------------------------------------------------- posterior


def test_posteriors_sum_to_one_and_are_bayes_rule() -> None:
    ll, _ = _loglik(1, 200, 30, 0.5)
    prior = np.array([0.1, 0.2, 0.3, 0.4])
    post = type_posterior(ll, prior=prior)
    assert post.shape == ll.shape
    np.testing.assert_allclose(post.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    direct = prior * np.exp(ll[:5] - ll[:5].max(axis=1, keepdims=True))
    np.testing.assert_allclose(post[:5], direct / direct.sum(axis=1, keepdims=True), rtol=1e-12)
    # log-likelihoods of thousands of steps do not underflow
    far = type_posterior([[-20000.0, -20003.0]])
    np.testing.assert_allclose(far, [[1 / (1 + np.exp(-3)), 1 - 1 / (1 + np.exp(-3))]])
    assert type_posterior(ll, prior=[0, 1, 1, 1])[:, 0].max() == 0.0


# -------------------------------------------------------------------------- EM


def test_em_recovers_known_shares() -> None:
    ll, level = _loglik(2, 4000, 25, 0.5)
    fit = fit_mixture(ll)
    sample = np.bincount(level, minlength=4) / level.size
    assert fit.converged
    assert np.abs(fit.share - SHARES).max() < 0.03
    assert np.abs(fit.share - sample).max() < 0.02
    # it is the maximum: the score equations hold (sum_i L_ik / D_i = n for every share > 0)
    lk = np.exp(ll - ll.max(axis=1, keepdims=True))
    score = (lk / (lk @ fit.share)[:, None]).sum(axis=0) / ll.shape[0]
    np.testing.assert_allclose(score, 1.0, atol=1e-5)


def test_weighted_em_equals_em_on_the_repeated_drivers() -> None:
    ll, _ = _loglik(3, 100, 5, 1.0)
    counts = np.random.default_rng(0).integers(0, 4, size=(3, ll.shape[0]))
    batch = fit_mixture(ll, weights=counts, tol=1e-12)
    for b in range(3):
        one = fit_mixture(np.repeat(ll, counts[b], axis=0), tol=1e-12)
        np.testing.assert_allclose(batch.share[b], one.share, atol=1e-8)
        assert batch.log_likelihood[b] == pytest.approx(one.log_likelihood, rel=1e-10)


def test_squarem_never_loses_to_plain_em() -> None:
    """Weakly separated types (EM crawls): the accelerated fit is at least as likely."""
    ll, _ = _loglik(4, 500, 3, 5.0)
    fast = fit_mixture(ll, tol=1e-10)
    theta = np.full(4, 0.25)
    lk = np.exp(ll - ll.max(axis=1, keepdims=True))
    for _ in range(3 * fast.iterations):  # as many plain EM steps as SQUAREM made
        theta = theta * (lk / (lk @ theta)[:, None]).mean(axis=0)
    plain = float(np.log(lk @ theta).sum() + ll.max(axis=1).sum())
    assert fast.log_likelihood >= plain - 1e-9


def test_bootstrap_intervals_cover_the_true_shares() -> None:
    """40 data sets of 300 drivers from the known mixture: 95% intervals cover ~95%."""
    hits, widths = [], []
    for rep in range(40):
        ll, _ = _loglik(100 + rep, 300, 12, 1.0)
        mix = population_mixture(ll, n_boot=300, seed=rep)
        hits.append((mix.ci_low <= SHARES) & (SHARES <= mix.ci_high))
        widths.append(mix.ci_high - mix.ci_low)
        assert np.all(mix.ci_low <= mix.share) and np.all(mix.share <= mix.ci_high)
    coverage = float(np.mean(hits))
    assert 0.85 <= coverage <= 0.995, coverage
    # not covering by being vague: about 2 x 1.96 x the binomial standard error of a share
    se = np.sqrt(SHARES * (1 - SHARES) / 300)
    assert np.all(np.mean(widths, axis=0) < 2 * 2 * 1.96 * se)


def test_population_mixture_is_reproducible_and_its_replicates_differ() -> None:
    ll, _ = _loglik(5, 300, 10, 1.0)
    a = population_mixture(ll, n_boot=50, seed=7, chunk=16)
    b = population_mixture(ll, n_boot=50, seed=7)
    np.testing.assert_allclose(a.boot, b.boot, atol=1e-7)  # chunking does not change draws
    assert a.boot.std(axis=0).min() > 0
    assert a.boot_converged == 1.0 and a.converged


def test_population_csv_has_exactly_the_columns(tmp_path: Path) -> None:
    ll, _ = _loglik(6, 200, 10, 1.0)
    mix = population_mixture(ll, types=["level-0", "level-1", "level-2", "uniform"], n_boot=20)
    path = write_population(mix, tmp_path / "population.csv")
    table = pd.read_csv(path)
    assert tuple(table.columns) == POPULATION_COLUMNS == ("level", "share", "ci_low", "ci_high")
    assert table["level"].tolist() == ["level-0", "level-1", "level-2", "uniform"]
    assert table["share"].sum() == pytest.approx(1.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["population.csv"]  # no temp file


# ------------------------------------------------------------------- dynamic


def test_dynamic_posterior_follows_the_track_and_sees_a_switch() -> None:
    p0 = np.tile(np.eye(A)[0] * 0.9 + 0.1 / A, (1, 1))
    p1 = np.tile(np.eye(A)[1] * 0.9 + 0.1 / A, (1, 1))
    # driver 1 maintains throughout; driver 2 maintains for 5 s, then accelerates for 10 s;
    # the rows are not in time order (the order along the track is by t_s)
    t1, t2 = np.arange(15.0), np.arange(15.0)
    a2 = np.r_[np.zeros(5), np.ones(10)].astype(int)
    steps = pd.DataFrame({
        "vehicle_id": np.r_[np.ones(15, int), np.full(15, 2)],
        "t_s": np.r_[t1[::-1], t2], "state": 0,
        "action": np.r_[np.zeros(15, int), a2],
    })  # fmt: skip
    lik = type_likelihood(steps, {0: p0, 1: p1}, uniform=False)
    dyn = dynamic_posterior(lik)
    track = dyn.track
    assert track.groupby("driver")["step"].max().tolist() == [15, 15]
    assert np.all(np.diff(track.loc[track["driver"] == 0, "t_s"]) > 0)
    np.testing.assert_allclose(track[["level-0", "level-1"]].sum(axis=1), 1.0)
    assert dyn.changes.tolist() == [0, 1] and dyn.changed == 0.5
    assert dyn.changed_after_confident == 0.5  # driver 2 was sure of level-0 before
    last = track.groupby("driver").tail(1)[["level-0", "level-1"]].to_numpy()
    np.testing.assert_allclose(last, type_posterior(lik.loglik), atol=1e-12)


def test_posterior_table(tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    models = _models(rng, 0.5, k=2)
    steps, truth = sample_steps(models, [0.5, 0.5], n_drivers=20, steps_per_driver=30, seed=rng)
    lik = type_likelihood(steps, models)
    table = posterior_table(lik, type_posterior(lik.loglik), truth=truth)
    assert list(table.columns) == ["vehicle_id", "steps", "p_level-0", "p_level-1",
                                   "p_uniform", "most_likely", "true_level"]  # fmt: skip
    hits = table["most_likely"] == "level-" + table["true_level"].astype(str)
    assert hits.mean() > 0.9


# ---------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: type_posterior(np.zeros(3)), "2-d array"),
        (lambda: type_posterior(np.zeros((0, 2))), "at least one"),
        (lambda: type_posterior([[0.0, -np.inf]]), "must be finite"),
        (lambda: type_posterior([[0.0, np.nan]]), "must be finite"),
        (lambda: type_posterior([[0.0, 0.0]], prior=[1.0]), "one entry per type"),
        (lambda: type_posterior([[0.0, 0.0]], prior=[1.0, -0.5]), "non-negative"),
        (lambda: type_posterior([[0.0, 0.0]], prior=[0.0, 0.0]), "positive sum"),
        (lambda: fit_mixture([[0.0, 0.0]], tol=0.0), "tol must be in"),
        (lambda: fit_mixture([[0.0, 0.0]], max_iter=0), "max_iter must be"),
        (lambda: fit_mixture([[0.0, 0.0]], max_iter=2.5), "max_iter must be"),
        (lambda: fit_mixture([[0.0, 0.0]], weights=[1.0, 2.0]), r"weights must have shape \(1,\)"),
        (lambda: fit_mixture([[0.0, 0.0]], weights=[-1.0]), "non-negative"),
        (lambda: fit_mixture([[0.0, 0.0]], weights=[0.0]), "positive sum"),
        (lambda: fit_mixture([[0.0, 0.0]], init=[1.0, 0.0]), "init must have"),
        (lambda: population_mixture([[0.0, 0.0]], n_boot=0), "n_boot must be"),
        (lambda: population_mixture([[0.0, 0.0]], confidence=1.0), "confidence must be"),
        (lambda: population_mixture([[0.0, 0.0]], types=["a"]), "types must name"),
        (lambda: population_mixture([[0.0, 0.0]], types=["a", "a"]), "types must name"),
        (lambda: population_mixture([[0.0, 0.0]], chunk=0), "chunk must be"),
    ],
)
def test_bad_arguments_raise_a_precise_value_error(call, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        call()


STEPS = pd.DataFrame({"vehicle_id": [1], "state": [0], "action": [0]})


@pytest.mark.parametrize(
    "steps, models, kw, message",
    [
        (STEPS.iloc[:0], {0: np.full((2, A), 1 / A)}, {}, "no decision steps"),
        (STEPS, {}, {}, "no models"),
        (STEPS, {-1: np.full((2, A), 1 / A)}, {}, "levels must be >= 0"),
        (STEPS, {0: np.full((2, A), 1 / A)}, {"floor": 0.0}, "floor must be in"),
        (STEPS, {0: np.full((2, A), 1 / A)}, {"smoothing": 0}, "smoothing must be > 0"),
        (STEPS, {0: np.full((2, A), 1 / A), 1: np.full((3, A), 1 / A)}, {}, "shape"),
        (STEPS.assign(state=5), {0: np.full((2, A), 1 / A)}, {}, "states must be in"),
        (STEPS.drop(columns="vehicle_id"), {0: np.full((2, A), 1 / A)}, {}, "driver keys"),
    ],
)
def test_bad_likelihood_input_is_refused(steps, models, kw, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        type_likelihood(steps, models, **kw)


def test_step_log_probs_and_dynamic_options_are_checked() -> None:
    with pytest.raises(ValueError, match="floor must be in"):
        step_log_probs(STEPS, {0: np.full((2, A), 1 / A)}, floor=1.0)
    lik = type_likelihood(STEPS, {0: np.full((2, A), 1 / A)})
    with pytest.raises(ValueError, match="confident must be in"):
        dynamic_posterior(lik, confident=0.5)
    with pytest.raises(ValueError, match="one entry per type"):
        dynamic_posterior(lik, prior=[1.0])
    with pytest.raises(ValueError, match="shares must have one entry"):
        sample_steps({0: np.full((2, A), 1 / A)}, [0.5, 0.5], n_drivers=2, steps_per_driver=1)


# --------------------------------------------------------------- synth --weights


def test_synth_weights_set_the_mixture_that_truth_csv_records(tmp_path: Path) -> None:
    from dataclasses import replace

    from support.validation import make_policy

    from trafficval.config import SpacesConfig, load_config
    from trafficval.synth import mixture_weights, synthesize

    spaces = SpacesConfig(lane_position=False)
    config = load_config(overrides=["spaces.lane_position=false"])[0]
    config = replace(config, synth=replace(config.synth, window_m=0.0))  # one id per driver
    level1 = make_policy(1, {}, {}, spaces)  # uniform everywhere: a driver of its own kind
    policies = {0: None, 1: level1}
    shares = []
    for weights in ([3.0, 1.0], [1.0, 3.0]):
        out = tmp_path / "-".join(map(str, weights))
        syn = synthesize(out, policies, config, minutes=0.2, envs=2, seed=1, weights=weights)
        truth = pd.read_csv(syn.truth)
        shares.append(float((truth["level"] == 0).mean()))
    n = config.sim.n_vehicles  # exactly round(w * n) vehicles of each level on every ring
    assert shares[0] == pytest.approx(round(0.75 * n) / n)
    assert shares[1] == pytest.approx(round(0.25 * n) / n)
    # synth.weights is the default of the weights argument
    cfg = replace(config, synth=replace(config.synth, weights=(1.0, 3.0)))
    syn = synthesize(tmp_path / "cfg", policies, cfg, minutes=0.2, envs=2, seed=1)
    assert float((pd.read_csv(syn.truth)["level"] == 0).mean()) == shares[1]
    assert mixture_weights([0, 1, 2], [2, 1, 1]) == [0.5, 0.25, 0.25]
    assert mixture_weights([0, 1], None) == [0.5, 0.5]
    with pytest.raises(ValueError, match=r"1 weight\(s\) for 2 level\(s\)"):
        synthesize(tmp_path / "bad", policies, config, minutes=0.2, envs=1, weights=[1.0])
    with pytest.raises(ValueError, match="positive"):
        mixture_weights([0, 1], [1.0, 0.0])


@pytest.mark.parametrize(
    "args, message",
    [
        (["--weights", "1", "2"], "--weights: 2 weight(s) for 4 level(s)"),
        (["--levels", "0", "1", "--weights", "1", "0"], "a weight must be positive"),
        (["--levels", "0", "1", "--weights", "1", "nan"], "a weight must be positive"),
        (["--levels", "0", "0", "--weights", "1", "1"], "a level appears twice"),
    ],
)
def test_synth_command_refuses_wrong_weights_before_doing_anything(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    from trafficval.cli import main

    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exit_:
        main(["synth", "--out", str(out), "--quiet", *args])
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()  # nothing trained, nothing written


def test_synth_setting_with_the_wrong_count_is_one_line_and_status_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from trafficval.cli import main

    out = tmp_path / "out"
    code = main(["synth", "--out", str(out), "--levels", "0", "--quiet",
                 "--set", "synth.weights=[1, 2]"])  # fmt: skip
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "2 weight(s) for 1 level(s)" in err[0]
    assert not (out / "truth.csv").exists()
