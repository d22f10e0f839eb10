"""trafficval.validate: filters, floor, tests, summaries and files, on cases known by construction.

The scenario (``SCENARIO``) has three drivers, six states and three one-hot level
policies, chosen so that every comparison is either clearly accepted (p > 0.2) or
clearly rejected (p < 0.005) under both methods and both floor variants, except one
cell whose p-value (0.031) sits between alpha / 3 and alpha and so separates the
Bonferroni variant from the plain combined one.

The scenario's policies have at most 10 visits per state, so the tests of its filters and
outcomes run with ``MECHANICS`` (``min_model_visits = 0``): only the paper's visit filter
``n_model >= n_limit`` applies. The ``min_model_visits`` floor has a test of its own.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import multinomial
from support.validation import (
    SPACES,
    make_policy,
    make_steps,
    onehot,
    steps_metadata,
    write_policies,
    write_step_file,
)

from trafficval.artifacts import file_sha256
from trafficval.cli.validate import main as validate_main
from trafficval.config import ConfigError, SpacesConfig, ValidateConfig, load_config
from trafficval.dataset import write_steps
from trafficval.policy import PolicyError, uniform_policy
from trafficval.stats import discrete_ks_batch
from trafficval.validate import (
    COUNT_COLUMNS,
    OTHER_PVALUE,
    RESULT_COLUMNS,
    ValidationError,
    compare,
    comparisons,
    count_cells,
    floor_pmf,
    headline,
    ks_pvalues,
    read_results,
    summarize,
    validate,
    validate_files,
    write_results,
)

A, B, C, D, E, F = 10, 20, 30, 40, 50, 60
L1 = make_policy(
    1, {A: onehot(0), B: onehot(1), C: onehot(3), D: onehot(6)}, {A: 10, B: 2, C: 10, D: 10, F: 10}
)
L2 = make_policy(
    2, {A: onehot(1), B: onehot(1), C: onehot(3), D: onehot(6)}, {A: 10, B: 10, C: 0, D: 10}
)
L3 = make_policy(
    3, {A: onehot(3), B: onehot(3), C: onehot(0), D: onehot(6)}, {A: 10, B: 10, C: 10, D: 10}
)
SCENARIO = (
    [(1, A, 0)] * 5
    + [(1, B, 1)] * 5
    + [(1, C, 3)] * 4
    + [(1, D, 6)]
    + [(1, E, 0), (1, E, 3), (1, E, 6)]
    + [(2, A, 6)] * 5
    + [(2, B, 3)] * 4
    + [(2, D, 6)] * 5
    + [(3, F, 4)] * 5  # L1 and uniform: p = 0.031, between alpha / 3 and alpha
)
# accepted (True) / rejected (False) at alpha = 0.05, for n_limit = 1
OUTCOME = {
    (1, A): {"level-1": True, "level-2": False, "level-3": False, "uniform": False},
    (1, B): {"level-1": True, "level-2": True, "level-3": False, "uniform": False},
    (1, C): {"level-1": True, "level-3": False, "uniform": True},  # level-2: no visits
    (1, D): {"level-1": True, "level-2": True, "level-3": True, "uniform": True},
    (1, E): {"uniform": True},  # no level visited E
    (2, A): {"level-1": False, "level-2": False, "level-3": False, "uniform": False},
    (2, B): {"level-1": False, "level-2": False, "level-3": True, "uniform": True},
    (2, D): {"level-1": True, "level-2": True, "level-3": True, "uniform": False},
    (3, F): {"level-1": False, "uniform": False},
}
N_DRIVER = {
    (1, A): 5,
    (1, B): 5,
    (1, C): 4,
    (1, D): 1,
    (1, E): 3,
    (2, A): 5,
    (2, B): 4,
    (2, D): 5,
    (3, F): 5,
}
VISITS = {"level-1": L1.visits, "level-2": L2.visits, "level-3": L3.visits}
VARIANTS = list(itertools.product(("conover", "exact"), (True, False)))
# The hand-made models have few visits: no floor on the model's visits beyond n_limit.
MECHANICS = {"min_model_visits": 0}


def models() -> list:
    return [L1, L2, L3, uniform_policy(SPACES)]


@pytest.fixture(scope="module")
def scenario() -> pd.DataFrame:
    return make_steps(SCENARIO)


def test_floor_pmf_raises_small_entries_and_renormalises_once() -> None:
    out = floor_pmf([[1, 0, 0, 0, 0, 0, 0], [0.5, 0.5, 0, 0, 0, 0, 0]], 0.01)
    np.testing.assert_allclose(out[0], np.array([1] + [0.01] * 6) / 1.06)
    np.testing.assert_allclose(out[1], np.array([0.5, 0.5] + [0.01] * 5) / 1.05)
    np.testing.assert_allclose(out.sum(axis=1), 1.0)
    np.testing.assert_allclose(floor_pmf([[2.0, 2.0]], 0.0), [[0.5, 0.5]])


def test_cells_are_keyed_by_location_period_and_vehicle() -> None:
    a = make_steps([(7, A, 0), (7, A, 2), (7, B, 1)], period="p1")
    b = make_steps([(7, A, 2)], period="p2")  # same vehicle id in another period
    steps = pd.concat([a, b], ignore_index=True)
    steps["period"] = pd.Categorical(steps["period"].astype(str))
    cells = count_cells(steps)
    got = {
        (str(r.period), int(r.state)): tuple(c)
        for r, c in zip(cells.keys.itertuples(), cells.counts, strict=True)
    }
    assert got == {
        ("p1", A): (1, 0, 1, 0, 0, 0, 0),
        ("p1", B): (0, 1, 0, 0, 0, 0, 0),
        ("p2", A): (0, 0, 1, 0, 0, 0, 0),
    }
    assert list(cells.driver) == [0, 0, 1]


@pytest.mark.parametrize(("method", "floor_driver"), VARIANTS)
def test_filters_and_outcomes_known_by_construction(
    scenario: pd.DataFrame, method: str, floor_driver: bool
) -> None:
    cfg = ValidateConfig(method=method, floor_driver=floor_driver, **MECHANICS)
    res = compare(scenario, models(), cfg)
    assert list(res.columns) == [*RESULT_COLUMNS, OTHER_PVALUE]
    for lim in (1, 3, 5):
        got = {
            (int(r.vehicle_id), int(r.state), str(r.model)): not r.rejected
            for r in res[res["n_limit"] == lim].itertuples()
        }
        want = {
            (v, s, m): ok
            for (v, s), per in OUTCOME.items()
            for m, ok in per.items()
            if N_DRIVER[(v, s)] >= lim and (m == "uniform" or VISITS[m][s] >= lim)
        }
        assert got == want, f"n_limit {lim}"
    one = res[(res["n_limit"] == 1)].set_index(["vehicle_id", "state", "model"])
    assert one.loc[(1, B, "level-1"), "n_model"] == 2
    assert pd.isna(one.loc[(1, B, "uniform"), "n_model"])  # the baseline has no visit filter
    assert one.loc[(1, C, "uniform"), "n_driver"] == 4
    assert list(one.loc[(1, C, "uniform"), list(COUNT_COLUMNS)]) == [0, 0, 0, 4, 0, 0, 0]
    np.testing.assert_allclose(one.loc[(3, F, "level-1"), "pvalue"], 0.0312965, atol=1e-6)
    assert (res["rejected"] == (res["pvalue"] <= cfg.alpha)).all()


def pct(summary: pd.DataFrame, lim: int, set_: str, model: str) -> list[float]:
    s = summary[
        (summary["n_limit"] == lim) & (summary["set"] == set_) & (summary["model"] == model)
    ].sort_values("vehicle_id")
    return list(s["pct"].round(3))


def test_percentages_combined_bonferroni_and_common_set(scenario: pd.DataFrame) -> None:
    res = compare(scenario, models(), ValidateConfig(**MECHANICS))
    summary = summarize(res, alpha=0.05)
    nan = float("nan")
    # n_limit 1; drivers 1, 2, 3 (see OUTCOME)
    np.testing.assert_allclose(pct(summary, 1, "all", "level-1"), [100.0, 33.333, 0.0])
    np.testing.assert_allclose(pct(summary, 1, "all", "level-2"), [66.667, 33.333, nan])
    np.testing.assert_allclose(pct(summary, 1, "all", "level-3"), [25.0, 66.667, nan])
    np.testing.assert_allclose(pct(summary, 1, "all", "uniform"), [60.0, 33.333, 0.0])
    np.testing.assert_allclose(pct(summary, 1, "all", "combined"), [100.0, 66.667, 0.0])
    # driver 3's only level comparison has p = 0.031 > 0.05 / 3
    np.testing.assert_allclose(
        pct(summary, 1, "all", "combined_bonferroni"), [100.0, 66.667, 100.0]
    )
    # common set: driver 1 {A, B, D}, driver 2 {A, B, D}, driver 3 none
    for model, want in (
        ("level-1", [100.0, 33.333, nan]),
        ("level-2", [66.667, 33.333, nan]),
        ("level-3", [33.333, 66.667, nan]),
        ("uniform", [33.333, 33.333, nan]),
        ("combined", [100.0, 66.667, nan]),
    ):
        np.testing.assert_allclose(pct(summary, 1, "common", model), want, err_msg=model)
    compared = summary[(summary["n_limit"] == 1) & (summary["set"] == "all")]
    got = compared.set_index(["vehicle_id", "model"])["compared"]
    assert got[(1, "combined")] == 4 and got[(1, "uniform")] == 5 and got[(3, "level-2")] == 0
    # n_limit 5: driver 1 {A, B}: level-1 only A (B has 2 visits); driver 2 {A, D}
    np.testing.assert_allclose(pct(summary, 5, "all", "level-1"), [100.0, 50.0, 0.0])
    np.testing.assert_allclose(pct(summary, 5, "all", "uniform"), [0.0, 0.0, 0.0])
    np.testing.assert_allclose(pct(summary, 5, "all", "combined"), [100.0, 50.0, 0.0])
    np.testing.assert_allclose(pct(summary, 5, "common", "combined"), [100.0, 50.0, nan])  # A; A, D


def test_headline_and_comparisons(scenario: pd.DataFrame) -> None:
    summary = summarize(compare(scenario, models(), ValidateConfig(**MECHANICS)), alpha=0.05)
    h = headline(summary).set_index(["n_limit", "set", "model"])
    row = h.loc[(1, "all", "uniform")]
    assert row["drivers"] == 3 and row["compared_states"] == 5 + 3 + 1
    np.testing.assert_allclose(row["mean_pct"], (60 + 100 / 3 + 0) / 3)
    np.testing.assert_allclose(row["pooled_pct"], 100 * 4 / 9)
    assert h.loc[(1, "all", "level-2"), "drivers"] == 2  # driver 3 never compared with L2
    c = comparisons(summary).set_index(["n_limit", "set", "model"])
    row = c.loc[(1, "all", "combined")]
    assert row["drivers"] == 3
    np.testing.assert_allclose(row["mean_diff_pct"], (40 + 100 / 3 + 0) / 3)
    np.testing.assert_allclose([row["better"], row["worse"]], [2 / 3, 0.0])
    np.testing.assert_allclose(c.loc[(1, "common", "level-3"), "mean_diff_pct"], 100 / 6)


def test_textbook_variant_is_discrete_ks_batch() -> None:
    rng = np.random.default_rng(5)
    pmf = floor_pmf(rng.dirichlet(np.full(7, 0.5), size=300), 0.01)
    counts = np.array(
        [rng.multinomial(k, p) for k, p in zip(rng.integers(1, 12, 300), pmf, strict=True)]
    )
    for method in ("conover", "exact"):
        d, p = ks_pvalues(counts, pmf, method=method, floor_driver=False, floor=0.01)
        ref = discrete_ks_batch(counts, pmf, method=method)
        np.testing.assert_array_equal(p, ref.pvalue)
        np.testing.assert_array_equal(d, ref.statistic)
        # with floor 0 the floored driver distribution is the raw one: same test
        d0, p0 = ks_pvalues(counts, pmf, method=method, floor_driver=True, floor=0.0)
        np.testing.assert_allclose(p0, ref.pvalue, rtol=1e-12)
        np.testing.assert_allclose(d0, ref.statistic, atol=1e-12)


def test_floored_driver_statistic() -> None:
    model = floor_pmf(np.array([onehot(0)]), 0.01)
    d, p = ks_pvalues(
        np.array([[5, 0, 0, 0, 0, 0, 0]]), model, method="exact", floor_driver=True, floor=0.01
    )
    assert d[0] == pytest.approx(0.0, abs=1e-15) and p[0] == 1.0  # S_f equals H_f exactly
    d, _ = ks_pvalues(
        np.array([[5, 0, 0, 0, 0, 0, 0]]), model, method="exact", floor_driver=False, floor=0.01
    )
    assert d[0] == pytest.approx(1 - 1 / 1.06)  # raw: S(0) = 1 against H(0) = 1/1.06


def _exact_size(pmf: np.ndarray, n: int, floor_driver: bool) -> float:
    comps = np.array([c for c in itertools.product(range(n + 1), repeat=7) if sum(c) == n])
    prob = multinomial.pmf(comps, n, pmf)
    _, p = ks_pvalues(
        comps,
        np.broadcast_to(pmf, comps.shape).copy(),
        method="exact",
        floor_driver=floor_driver,
        floor=0.01,
    )
    return float(prob[p <= 0.05].sum())


def test_level_of_the_two_floor_variants_by_exact_enumeration() -> None:
    """The documented finding: the textbook test holds its level, the floored one may not."""
    peaked = floor_pmf(np.array([0.9, 0.1, 0, 0, 0, 0, 0]), 0.01)
    assert _exact_size(peaked, 5, floor_driver=False) == pytest.approx(0.0375, abs=5e-4)
    assert _exact_size(peaked, 5, floor_driver=True) == pytest.approx(0.1518, abs=5e-4)
    spread = floor_pmf(np.array([0.3, 0.25, 0.2, 0.1, 0.1, 0.05, 0.0]), 0.01)
    for n in (3, 5):
        for fd in (False, True):
            assert _exact_size(spread, n, floor_driver=fd) <= 0.05


def test_level_on_a_small_simulation() -> None:
    rng = np.random.default_rng(11)
    pmf = floor_pmf(rng.dirichlet(np.full(7, 0.3), size=4000), 0.01)
    for n in (5, 10):
        counts = np.array([rng.multinomial(n, p) for p in pmf])
        for fd in (False, True):
            _, p = ks_pvalues(counts, pmf, method="exact", floor_driver=fd, floor=0.01)
            assert np.mean(p <= 0.05) <= 0.05 + 3 * np.sqrt(0.05 * 0.95 / 4000), (n, fd)


def test_duplicate_cells_are_tested_once_with_the_same_answer() -> None:
    rows = [(v, A, 0) for v in range(1, 40)] + [(v, A, 6) for v in range(1, 40)]
    res = compare(make_steps(rows), [L1, uniform_policy(SPACES)], ValidateConfig(**MECHANICS))
    assert res.groupby("model", observed=True)["pvalue"].nunique().tolist() == [1, 1]
    assert len(res) == 2 * 39  # n_driver = 2: compared at n_limit 1 only


def test_min_model_visits_floor() -> None:
    """A model state is compared only if its visits are >= max(n_limit, min_model_visits)."""
    below, at, above, few = 70, 80, 90, 100  # model visits 49, 50, 51 and 4
    level1 = make_policy(
        1, {s: onehot(0) for s in (below, at, above, few)}, {below: 49, at: 50, above: 51, few: 4}
    )
    steps = make_steps([(1, s, 0) for s in (below, at, above, few) for _ in range(5)])
    pair = [level1, uniform_policy(SPACES)]

    def compared(res: pd.DataFrame, model: str) -> set[tuple[int, int]]:
        rows = res[res["model"] == model]
        return {(int(s), int(n)) for s, n in zip(rows["state"], rows["n_limit"], strict=True)}

    res = compare(steps, pair, ValidateConfig(n_limits=(1, 5), min_model_visits=50))
    # 49 visits pass both n_limits but not the floor; exactly 50 is compared
    assert compared(res, "level-1") == {(at, 1), (at, 5), (above, 1), (above, 5)}
    assert compared(res, "uniform") == {(s, n) for s in (below, at, above, few) for n in (1, 5)}
    lv = res[res["model"] == "level-1"].set_index(["state", "n_limit"])
    assert lv.loc[(at, 1), "n_model"] == 50 and not lv["rejected"].any()
    # a floor below n_limit leaves n_limit to decide: 4 visits pass at n_limit 1 (and the
    # floor 3), not at 5
    res = compare(steps, pair, ValidateConfig(n_limits=(1, 5), min_model_visits=3))
    want = {(s, n) for s in (below, at, above) for n in (1, 5)} | {(few, 1)}
    assert compared(res, "level-1") == want
    # floors 0 and 4 (= the visits of `few`) select the same cells as 3
    zero = compare(steps, pair, ValidateConfig(n_limits=(1, 5), min_model_visits=0))
    four = compare(steps, pair, ValidateConfig(n_limits=(1, 5), min_model_visits=4))
    assert compared(zero, "level-1") == compared(four, "level-1") == compared(res, "level-1")


def test_validate_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match=r"validate\.models.*'tables'"):
        ValidateConfig(models="tables")
    with pytest.raises(ConfigError, match=r"command line.*validate\.models"):
        load_config(overrides=["validate.models=tables"])
    for kind in ("observable", "chosen"):
        assert load_config(overrides=[f"validate.models={kind}"])[0].validate.models == kind
    with pytest.raises(ConfigError, match=r"validate\.min_model_visits"):
        load_config(overrides=["validate.min_model_visits=-1"])
    with pytest.raises(ConfigError, match=r"validate\.min_model_visits"):
        load_config(overrides=["validate.min_model_visits=many"])


def test_truth_adds_true_level(scenario: pd.DataFrame) -> None:
    truth = pd.DataFrame({"vehicle_id": [1, 2], "true_level": [1, 3]})
    res = compare(scenario, models(), ValidateConfig(), truth=truth)
    by = res.groupby("vehicle_id")["true_level"].first()
    assert by[1] == 1 and by[2] == 3 and pd.isna(by[3])
    summary = summarize(res, alpha=0.05)
    assert set(summary.loc[summary["vehicle_id"] == 2, "true_level"]) == {3}


@pytest.fixture()
def files(tmp_path: Path) -> tuple[Path, Path]:
    steps = write_step_file(tmp_path / "steps.parquet", SCENARIO)
    pol = write_policies(tmp_path / "policies", [L1, L2, L3])
    return steps, pol


def test_results_round_trip_with_provenance(files: tuple[Path, Path], tmp_path: Path) -> None:
    steps, pol = files
    truth = tmp_path / "truth.csv"
    truth.write_text("vehicle_id,level\n1,1\n2,3\n3,2\n")
    val = validate_files(steps, pol, ValidateConfig(method="exact"), truth_path=truth)
    out = tmp_path / "results.parquet"
    write_results(val, out)
    back, meta = read_results(out)
    pd.testing.assert_frame_equal(back, val.results)
    assert meta["kind"] == "validation-results"
    assert meta["config"]["validate"]["method"] == "exact"
    assert meta["config"]["validate"]["floor_driver"] is False  # the textbook test (default)
    assert meta["config"]["spaces"]["lane_position"] is False
    assert meta["inputs"]["steps"]["sha256"] == file_sha256(steps)
    assert meta["inputs"]["steps"]["metadata"]["kind"] == "decision-steps"
    assert meta["inputs"]["truth"]["sha256"] == file_sha256(truth)
    pols = {Path(p["path"]).name: p["sha256"] for p in meta["inputs"]["policies"]}
    assert pols["level-2.npz"] == file_sha256(pol / "level-2.npz")
    assert [m["name"] for m in meta["models"]] == ["level-1", "level-2", "level-3", "uniform"]
    assert meta["combined_models"] == ["level-1", "level-2", "level-3"]
    assert "trafficval_version" in meta
    assert back["true_level"].tolist().count(3) > 0


def test_mismatched_state_space_names_the_policy_file(files: tuple[Path, Path]) -> None:
    steps, pol = files
    other = make_policy(4, {}, {}, spaces=SpacesConfig())  # lane position on: 3 x 9**5 states
    write_policies(pol, [other])
    with pytest.raises(PolicyError, match=r"level-4\.json.*lane_position"):
        validate_files(steps, pol, ValidateConfig())


def test_corrupt_policy_file(files: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    steps, pol = files
    (pol / "level-2.npz").write_bytes(b"not a zip archive")
    with pytest.raises(PolicyError, match=r"level-2\.npz"):
        validate_files(steps, pol, ValidateConfig())
    rc = validate_main(
        [
            "--steps",
            str(steps),
            "--policies",
            str(pol),
            "--out",
            str(pol.parent / "r.parquet"),
            "--quiet",
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "level-2.npz" in err[0]


def test_steps_without_spaces_metadata(tmp_path: Path) -> None:
    path = tmp_path / "steps.parquet"
    write_steps(make_steps(SCENARIO), {"kind": "decision-steps"}, path)
    write_policies(tmp_path / "pol", [L1])
    with pytest.raises(ValidationError, match=r"steps\.parquet.*spaces"):
        validate_files(path, tmp_path / "pol", ValidateConfig())


def test_cli_validate(
    files: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    steps, pol = files
    out = tmp_path / "res.parquet"
    rc = validate_main(
        [
            "--steps",
            str(steps),
            "--policies",
            str(pol),
            "--out",
            str(out),
            "--method",
            "exact",
            "--n-limit",
            "1",
            "5",
            "--set",
            "validate.min_model_visits=0",  # the scenario's models have <= 10 visits
        ]
    )
    text = capsys.readouterr().out
    assert rc == 0 and out.exists()
    assert "3 drivers" in text and "n_limit 5" in text
    # the combined rows by the reports' names, not the CSVs' machine names
    assert "all: combined (any level) " in text
    assert "all: combined (any level at alpha/L, more lenient)" in text
    assert "common: combined (any level) " in text and "combined_bonferroni" not in text
    res, meta = read_results(out)
    assert sorted(res["n_limit"].unique()) == [1, 5]
    assert meta["config"]["validate"]["n_limits"] == [1, 5]
    assert meta["config"]["validate"]["min_model_visits"] == 0  # the --set reached the run
    rc = validate_main(
        ["--steps", str(steps), "--policies", str(pol), "--out", str(out), "--quiet"]
    )
    assert rc == 0 and capsys.readouterr().out == ""


@pytest.mark.parametrize("problem", ["missing steps", "not parquet", "no policies", "truth"])
def test_cli_validate_errors(
    files: tuple[Path, Path], tmp_path: Path, problem: str, capsys: pytest.CaptureFixture[str]
) -> None:
    steps, pol = files
    args = {"--steps": str(steps), "--policies": str(pol), "--out": str(tmp_path / "o.parquet")}
    extra: list[str] = []
    if problem == "missing steps":
        args["--steps"] = str(tmp_path / "nope.parquet")
    elif problem == "not parquet":
        (tmp_path / "bad.parquet").write_text("hello")
        args["--steps"] = str(tmp_path / "bad.parquet")
    elif problem == "no policies":
        (tmp_path / "empty").mkdir()
        args["--policies"] = str(tmp_path / "empty")
    else:
        (tmp_path / "truth.csv").write_text("id,lvl\n1,2\n")
        extra = ["--truth", str(tmp_path / "truth.csv")]
    rc = validate_main([x for kv in args.items() for x in kv] + extra + ["--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("trafficval: error: ")
    name = (
        Path(
            args["--steps"]
            if "steps" in problem or problem == "not parquet"
            else args["--policies"]
        ).name
        if problem != "truth"
        else "truth.csv"
    )
    assert name in err[0]
    assert not (tmp_path / "o.parquet").exists()


def test_validate_returns_metadata_for_in_memory_inputs(scenario: pd.DataFrame) -> None:
    val = validate(scenario, models(), ValidateConfig(), metadata={"note": "x"})
    assert val.metadata["note"] == "x" and val.metadata["kind"] == "validation-results"
    assert json.dumps(val.metadata, default=str)
    assert steps_metadata()["config"]["spaces"]["lane_position"] is False
