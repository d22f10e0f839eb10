"""``import trafficval as tv``: the Python API, the same functions the commands call."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from support.validation import SPACES, make_policy, onehot, write_policies, write_step_file

import trafficval as tv
from trafficval import api
from trafficval.config import ValidateConfig
from trafficval.dataset import StepTable, read_steps
from trafficval.policy import PolicyError, load_policy
from trafficval.validate import validate_files


def _rows() -> list[tuple[int, int, int]]:
    return [(v, s, (s + v) % 3) for v in range(1, 9) for s in range(1, 7) for _ in range(3)]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("api")
    steps = write_step_file(d / "steps.parquet", _rows())
    states = range(1, 7)
    pols = [
        make_policy(1, {s: onehot(s % 3) for s in states}, {s: 60 for s in states}),
        make_policy(2, {s: [1, 1, 1, 0, 0, 0, 0] for s in states}, {s: 60 for s in states}),
    ]
    return steps, write_policies(d / "policies", pols)


def test_the_package_offers_the_api_functions() -> None:
    for name in tv.API:
        assert getattr(tv, name) is getattr(api, name)
    assert set(tv.API) <= set(dir(tv)) and set(tv.API) <= set(tv.__all__)
    # the module trafficval.validate, imported (again) after the first use, does not
    # shadow the function; its contents are reached by from-imports
    from trafficval.validate import read_results

    assert callable(tv.validate) and tv.validate is api.validate and callable(read_results)
    with pytest.raises(AttributeError):
        tv.no_such_function  # noqa: B018


def test_import_trafficval_loads_no_heavy_module() -> None:
    heavy = ("numpy", "pandas", "numba", "matplotlib", "trafficval.api", "trafficval.validate")
    code = f"import sys, trafficval; print([m for m in {heavy!r} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_load_config_reads_the_working_folders_settings_like_the_commands(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    assert tv.load_config().validate.alpha == 0.05
    (tmp_path / "trafficval.toml").write_text("[validate]\nalpha = 0.01\n")
    assert tv.load_config().validate.alpha == 0.01
    assert tv.load_config(overrides=["validate.alpha=0.2"]).validate.alpha == 0.2
    other = tmp_path / "other.toml"
    other.write_text("[train]\nseed = 7\n")
    config = tv.load_config(other, values={"validate": {"alpha": 0.1}})
    assert config.train.seed == 7 and config.validate.alpha == 0.1


def test_validate_takes_files_tables_and_policy_objects_alike(files: tuple[Path, Path]) -> None:
    steps_path, folder = files
    reference = validate_files(steps_path, folder, ValidateConfig()).results
    table, meta = read_steps(steps_path)
    stems = sorted(folder.glob("level-*.json"))
    pols = [load_policy(p.with_suffix(""), spaces=SPACES) for p in stems]
    for steps, policies in [
        (steps_path, folder),  # what `trafficval validate` runs
        (str(steps_path), [str(p) for p in stems]),  # policy files (.json named)
        (StepTable(table, meta, None), folder),  # type: ignore[arg-type]
        (table, pols),  # a bare table and Policy objects (spaces from the settings: none)
        (steps_path, pols[0]),
    ]:
        if isinstance(steps, pd.DataFrame):
            res = tv.validate(steps, policies, tv.load_config(values={"spaces": {
                "lane_position": False}}))  # fmt: skip
        else:
            res = tv.validate(steps, policies)
        got = res.results
        if policies is pols[0]:
            assert set(got["model"].cat.categories) == {"level-1", "uniform"}
            continue
        pd.testing.assert_frame_equal(got, reference)
        assert res.metadata["config"]["spaces"]["lane_position"] is False
    truth = pd.DataFrame({"vehicle_id": range(1, 9), "level": [1] * 8})  # as a truth.csv
    with_truth = tv.validate(steps_path, pols, truth=truth).results
    assert (with_truth["true_level"] == 1).all()
    with pytest.raises(PolicyError, match="other state-space"):
        tv.validate(table, pols)  # the default spaces (lane position) are not the policies'


def test_write_report_takes_the_validation_and_steps_in_memory(
    files: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """What reaches the report (the page itself: tests/test_report.py, the README's example)."""
    import trafficval.report as report

    steps_path, folder = files
    table, meta = read_steps(steps_path)
    steps = StepTable(table, meta, None)  # type: ignore[arg-type]
    res = tv.validate(steps, folder)
    seen: list[report.ReportContext] = []
    monkeypatch.setattr(report, "build_report", lambda ctx, out: seen.append(ctx))
    tv.write_report(res, tmp_path / "report", steps=steps, config=tv.load_config(
        overrides=["report.dpi=30"]))  # fmt: skip
    (ctx,) = seen
    assert ctx.results is res.results and ctx.steps is table and ctx.config.dpi == 30
    assert ctx.meta["inputs"]["policies"][0]["path"].endswith("level-1.npz")
    with pytest.raises(ValueError, match="not both"):
        report.write_report(res, tmp_path / "r", steps=steps, steps_path=steps_path)


def test_run_refuses_demo_with_data(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="exclude"):
        tv.run(["x.txt"], tmp_path, demo=True)
    assert api.run_out(None, demo=True) == Path("reports/demo")
    assert api.run_out(None, demo=False) == Path("reports/us101")
