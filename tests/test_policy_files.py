"""Policy files as a whole: atomic retraining, one run per folder, hostile files, the cache.

Each test here is the regression test of one fault an adversarial review found:
an interrupted retrain mixing two runs, folders that mix runs being validated,
policy files that crash or exhaust the loader, a corrupt cache entry being used,
and cached policies of other code being reused.
"""

from __future__ import annotations

import dataclasses
import io
import json
import shutil
import tracemalloc
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support.validation import make_steps, steps_metadata

import trafficval.artifacts as artifacts
import trafficval.pipeline as pipeline
import trafficval.rl.levelk as lk
from trafficval.cli import main
from trafficval.config import Config, SpacesConfig, ValidateConfig, load_config
from trafficval.dataset import write_steps
from trafficval.policy import (
    Policy,
    PolicyError,
    find_policies,
    folder_run_id,
    load_policy,
    save_policy,
)
from trafficval.spaces import N_ACTIONS, StateSpace
from trafficval.synth import load_level_policies
from trafficval.validate import load_models, validate_files

SPACES = SpacesConfig(lane_position=False)  # 9**5 states: small files
S = StateSpace(SPACES).size


def tiny(**train: Any) -> Config:
    """Two levels in well under a second of training."""
    values = {
        "train": {"levels": 2, "episodes": 2, "steps_per_episode": 15, "n_envs": 2,
                  "learners_per_env": 3, **train},
        "sim": {"n_vehicles": 30, "road_length_m": 200.0},
        "spaces": {"lane_position": False},
    }  # fmt: skip
    return load_config(values=values)[0]


def snapshot(directory: Path) -> dict[str, bytes]:
    """Every entry of ``directory`` (hidden ones too) with its bytes."""
    return {
        p.name: (p.read_bytes() if p.is_file() else b"<dir>") for p in sorted(directory.iterdir())
    }


def run_ids(directory: Path) -> set[Any]:
    return {json.loads(s.with_suffix(".json").read_text()).get("run_id")
            for s in find_policies(directory)}  # fmt: skip


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Config, Path, Path]:
    """Two complete trainings of the same settings but other seeds (``a``, ``b``), and a
    third one (``c``) of exactly ``a``'s settings."""
    base = tmp_path_factory.mktemp("runs")
    config = tiny()
    lk.train_levels(config, base / "a")
    other = dataclasses.replace(config, train=dataclasses.replace(config.train, seed=7))
    lk.train_levels(other, base / "b")
    lk.train_levels(config, base / "c")
    return config, base / "a", base / "b"


# ---------------------------------------------------------------------- 1. atomic retrain
@pytest.mark.parametrize("error", [KeyboardInterrupt, RuntimeError])
def test_an_interrupted_retrain_leaves_the_previous_set_untouched(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, error: type[BaseException]
) -> None:
    out = tmp_path / "policies"
    lk.train_levels(tiny(levels=3, episodes=1), out, progress=None)
    (out / "notes.txt").write_text("the user's own file")
    before = snapshot(out)
    real = lk.train_level

    def stop_at_level_2(level: int, *args: Any, **kw: Any) -> Any:
        if level == 2:
            raise error("stop")
        return real(level, *args, **kw)

    monkeypatch.setattr(lk, "train_level", stop_at_level_2)
    with pytest.raises(error):
        lk.train_levels(tiny(levels=3, episodes=1, seed=99), out)
    assert snapshot(out) == before  # byte-identical, and no staging folder left


def test_a_retrain_replaces_the_set_as_a_whole_and_keeps_other_files(tmp_path: Path) -> None:
    out = tmp_path / "policies"
    lk.train_levels(tiny(levels=3, episodes=1), out)
    (old,) = run_ids(out)
    (out / "notes.txt").write_text("mine")
    stems = lk.train_levels(tiny(levels=2, episodes=1, seed=5), out)
    assert [s.name for s in stems] == ["level-1", "level-2"]
    assert sorted(p.name for p in out.iterdir()) == [
        "level-1.diagnostics.csv", "level-1.json", "level-1.npz", "level-1.top-states.csv",
        "level-2.diagnostics.csv", "level-2.json", "level-2.npz", "level-2.top-states.csv",
        "notes.txt",
    ]  # fmt: skip
    (new,) = run_ids(out)
    assert new != old and json.loads((out / "level-1.json").read_text())["train"]["seed"] == 5


def test_ctrl_c_during_the_swap_is_delivered_after_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import os
    import signal

    import trafficval.policy as policy_module

    out = tmp_path / "policies"
    lk.train_levels(tiny(levels=2, episodes=1), out)
    real = os.replace
    calls = []

    def replace_and_interrupt(src: Any, dst: Any) -> None:
        if Path(dst).parent == out:  # a rename of the swap (not a file write in staging)
            if not calls:
                signal.raise_signal(signal.SIGINT)  # Ctrl-C between two renames
            calls.append(dst)
        real(src, dst)

    monkeypatch.setattr(policy_module.os, "replace", replace_and_interrupt)
    with pytest.raises(KeyboardInterrupt):
        lk.train_levels(tiny(levels=2, episodes=1, seed=3), out)
    monkeypatch.setattr(policy_module.os, "replace", real)
    assert len(calls) == 8  # every file of the new set went in
    assert len(run_ids(out)) == 1 and not list(out.glob(".*"))
    assert json.loads((out / "level-2.json").read_text())["train"]["seed"] == 3


# ---------------------------------------------------------------------- 2. one run per folder
def test_every_policy_of_a_training_has_one_run_id(tmp_path: Path) -> None:
    config = tiny(levels=2, episodes=1, save_level0=True)
    lk.train_levels(config, tmp_path)
    ids = run_ids(tmp_path)
    assert len(ids) == 1 and None not in ids and len(next(iter(ids))) == 32
    assert folder_run_id(tmp_path) == next(iter(ids))
    assert [m.label for m in load_models(tmp_path, config.spaces)] == [
        "level-0", "level-1", "level-2", "uniform",
    ]  # fmt: skip


def _mix(two_runs: tuple[Config, Path, Path], tmp_path: Path, b: Path | None = None) -> Path:
    """Level 1 of run a beside level 2 of run b: what an interrupted retrain left."""
    _, a, b_ = two_runs
    b = b or b_
    mixed = tmp_path / f"mixed-{b.name}"
    mixed.mkdir()
    for name in ("level-1.npz", "level-1.json"):
        shutil.copy2(a / name, mixed / name)
    for name in ("level-2.npz", "level-2.json"):
        shutil.copy2(b / name, mixed / name)
    return mixed


def test_validate_refuses_a_folder_of_two_runs(
    two_runs: tuple[Config, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config, a, b = two_runs
    mixed = _mix(two_runs, tmp_path)
    (id_a,), (id_b,) = run_ids(a), run_ids(b)
    with pytest.raises(PolicyError) as exc:
        load_models(mixed, config.spaces)
    msg = str(exc.value)
    assert msg.startswith(f"{mixed}: ") and "\n" not in msg
    assert id_a in msg and id_b in msg and "level-1.json" in msg and "level-2.json" in msg
    # a list of stems is the caller's explicit choice
    assert len(load_models([mixed / "level-1", mixed / "level-2"], config.spaces)) == 3
    # the same settings and seed, but two runs: not the set one training makes
    same = _mix(two_runs, tmp_path, a.parent / "c")
    assert "level-2.json: run" in str(lk.policy_mismatch(same, config))
    assert "not one training run" in str(lk.policy_mismatch(same, config))
    assert lk.policies_match(a, config)
    with pytest.raises(PolicyError, match="different training runs"):
        load_level_policies(mixed, [0, 1, 2], config)

    steps = tmp_path / "steps.parquet"
    write_steps(make_steps([(1, 10, 0)] * 3), steps_metadata(config.spaces), steps)
    with pytest.raises(PolicyError, match="different training runs"):
        validate_files(steps, mixed, ValidateConfig())
    rc = main(["validate", "--steps", str(steps), "--policies", str(mixed),
               "--out", str(tmp_path / "r.parquet"), "--quiet"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and str(mixed) in err[0] and id_b in err[0]
    # the folders of one run each validate
    assert len(validate_files(steps, a, ValidateConfig()).metadata["models"]) == 3


def test_validate_refuses_a_folder_where_some_policies_have_no_run_id(
    two_runs: tuple[Config, Path, Path], tmp_path: Path
) -> None:
    config, a, _ = two_runs
    d = tmp_path / "some"
    shutil.copytree(a, d)
    meta = json.loads((d / "level-2.json").read_text())
    del meta["run_id"]
    (d / "level-2.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyError, match=r"level-2\.json: run none"):
        load_models(d, config.spaces)


def test_saved_demo_models_carry_the_run_id_of_their_policies(
    two_runs: tuple[Config, Path, Path], tmp_path: Path
) -> None:
    config, a, _ = two_runs
    trained = tmp_path / "policies"
    shutil.copytree(a, trained)
    pipeline._add_level0(trained, config)
    (rid,) = run_ids(trained)
    # observable-action models have their own metadata (no run id of their own)
    models = {
        k: dataclasses.replace(p, metadata={"kind": "observable"}) if p is not None else
        dataclasses.replace(load_policy(trained / "level-0"), metadata={"kind": "observable"})
        for k, p in load_level_policies(trained, [0, 1, 2], config).items()
    }  # fmt: skip
    out = tmp_path / "models"
    out.mkdir()
    stale = dataclasses.replace(models[2], level=3, name="level-3",
                                metadata={"kind": "observable", "run_id": "old"})  # fmt: skip
    save_policy(stale, out / "level-3")  # from an earlier run with more levels
    pipeline._save_models(models, trained, out)
    assert run_ids(out) == {rid}
    assert [m.label for m in load_models(out, config.spaces)][:3] == [
        "level-0", "level-1", "level-2",
    ]  # fmt: skip
    assert not (out / "level-3.json").exists() and not list(out.glob(".*"))


def test_a_retrain_replaces_the_level0_rule_the_demo_added(tmp_path: Path) -> None:
    config = tiny(levels=1, episodes=1)
    target, _ = pipeline.ensure_trained(config, tmp_path, use_cache=False)
    pipeline._add_level0(target, config)
    assert len(run_ids(target)) == 1
    pipeline.ensure_trained(config, tmp_path, retrain=True, use_cache=False)
    assert [s.name for s in find_policies(target)] == ["level-1"]  # the old rule is gone
    pipeline._add_level0(target, config)
    assert len(run_ids(target)) == 1 and len(load_models(target, config.spaces)) == 3


# ---------------------------------------------------------------------- 3. hostile files
@pytest.fixture
def good(tmp_path: Path) -> Path:
    """A small valid policy ``level-1`` (with q and v)."""
    probs = np.full((S, N_ACTIONS), 1.0 / N_ACTIONS)
    pol = Policy(1, probs, np.ones(S, dtype=np.int64), SPACES,
                 q=np.zeros((S, N_ACTIONS)), v=np.zeros(S))  # fmt: skip
    return save_policy(pol, tmp_path / "pol" / "level-1")


def one_line_error(stem: Path, file: Path) -> str:
    with pytest.raises(PolicyError) as exc:
        load_policy(stem, spaces=SPACES)
    msg = str(exc.value)
    assert msg.startswith(f"{file}: ") and "\n" not in msg, msg
    return msg


def write_npz(path: Path, members: dict[str, bytes]) -> None:
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)


def npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=True)
    return buf.getvalue()


def test_truncated_npz(good: Path) -> None:
    npz = good.with_suffix(".npz")
    data = npz.read_bytes()
    npz.write_bytes(data[: len(data) // 2])
    assert "not a readable npz archive" in one_line_error(good, npz)


def test_string_and_object_arrays(good: Path) -> None:
    npz = good.with_suffix(".npz")
    visits = npy_bytes(np.ones(S, dtype=np.int64))
    # numeric strings would have been converted to numbers silently
    write_npz(npz, {"probs.npy": npy_bytes(np.full((S, N_ACTIONS), "0.5")), "visits.npy": visits})
    assert "probs has dtype <U3" in one_line_error(good, npz)
    write_npz(npz, {"probs.npy": npy_bytes(np.empty((S, N_ACTIONS), dtype=object)),
                    "visits.npy": visits})  # fmt: skip
    assert "probs has dtype object" in one_line_error(good, npz)
    probs = npy_bytes(np.full((S, N_ACTIONS), 1.0 / N_ACTIONS))
    write_npz(npz, {"probs.npy": probs, "visits.npy": npy_bytes(np.full(S, "1"))})
    assert "visits has dtype" in one_line_error(good, npz)


def test_a_header_declaring_a_huge_array_is_refused_before_reading(good: Path) -> None:
    npz = good.with_suffix(".npz")
    buf = io.BytesIO()
    header = {"descr": "<f8", "fortran_order": False, "shape": (100_000_000_000, 7)}
    np.lib.format.write_array_header_1_0(buf, header)
    buf.write(b"\0" * 64)
    write_npz(npz, {"probs.npy": buf.getvalue(), "visits.npy": npy_bytes(np.ones(S, np.int64))})
    tracemalloc.start()
    try:
        msg = one_line_error(good, npz)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert f"probs has shape (100000000000, 7), expected ({S}, 7)" in msg
    assert peak < 50 * 2**20  # no allocation of the declared 5.6 TB
    # the optional arrays are checked too
    write_npz(npz, {"probs.npy": npy_bytes(np.full((S, N_ACTIONS), 1.0 / N_ACTIONS)),
                    "visits.npy": npy_bytes(np.ones(S, np.int64)),
                    "q.npy": npy_bytes(np.zeros((3, 7)))})  # fmt: skip
    assert "q has shape (3, 7)" in one_line_error(good, npz)


@pytest.mark.parametrize(
    ("level", "message"),
    [
        ("Infinity", "level inf is not a whole number"),
        ("-Infinity", "level -inf is not a whole number"),
        ("NaN", "level nan is not a whole number"),
        ("1e300", "level 1e+300 is not a whole number"),
        ('"two"', "level 'two' is not a whole number"),
        ("2.5", "level 2.5 is not a whole number"),
        ("true", "level True is not a whole number"),
        ("null", "level None is not a whole number"),
        ("-2", "level -2 is outside -1..1000"),
        ("1" + "0" * 300, "outside -1..1000"),
    ],
)
def test_bad_levels(good: Path, level: str, message: str) -> None:
    js = good.with_suffix(".json")
    text = js.read_text()
    js.write_text(text.replace('"level": 1', f'"level": {level}'))
    assert message in one_line_error(good, js)


def test_json_not_utf8_or_a_directory(good: Path) -> None:
    js = good.with_suffix(".json")
    js.write_bytes(js.read_text().replace("level-1", "l\xe9vel-1").encode("latin-1"))
    assert "not UTF-8" in one_line_error(good, js)
    js.unlink()
    js.mkdir()
    assert "not a file" in one_line_error(good, js)
    js.rmdir()
    js.write_text("[" * 100_000 + "]" * 100_000)  # nesting deeper than the parser's stack
    one_line_error(good, js)


def test_a_directory_where_the_npz_should_be(good: Path) -> None:
    npz = good.with_suffix(".npz")
    npz.unlink()
    npz.mkdir()
    assert "not a file" in one_line_error(good, npz)


def test_hostile_file_gives_one_line_from_the_cli(
    good: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    js = good.with_suffix(".json")
    js.write_text(js.read_text().replace('"level": 1', '"level": Infinity'))
    steps = tmp_path / "steps.parquet"
    write_steps(make_steps([(1, 10, 0)] * 3), steps_metadata(SPACES), steps)
    rc = main(["validate", "--steps", str(steps), "--policies", str(good.parent),
               "--out", str(tmp_path / "r.parquet"), "--quiet"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and str(js) in err[0]


# ---------------------------------------------------------------------- 4. the policy cache
class Count:
    """Counts the trainings ``ensure_trained`` starts."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.n = 0
        real = lk.train_levels

        def counted(*args: Any, **kw: Any) -> list[Path]:
            self.n += 1
            return real(*args, **kw)

        monkeypatch.setattr(lk, "train_levels", counted)


def test_cache_is_written_as_a_set_with_checksums_and_reused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = tiny(levels=2, episodes=1)
    count = Count(monkeypatch)
    assert pipeline.ensure_trained(config, tmp_path / "r1")[1] is False
    cached = pipeline.policy_cache_dir(config)
    sums = (cached / pipeline.CACHE_MANIFEST).read_text().splitlines()
    assert sorted(line.split("  ")[1] for line in sums) == sorted(
        p.name for p in cached.iterdir() if p.name != pipeline.CACHE_MANIFEST
    )
    assert [p.name for p in cached.parent.iterdir()] == [cached.name]  # no staging left
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        target, reused = pipeline.ensure_trained(config, tmp_path / "r2")
    assert reused and count.n == 1
    assert snapshot(target) == snapshot(tmp_path / "r1" / "policies")


@pytest.mark.parametrize("damage", ["truncate", "replace", "no-manifest"])
def test_a_damaged_cache_entry_is_ignored_with_a_warning_and_retrained(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, damage: str
) -> None:
    config = tiny(levels=2, episodes=1)
    count = Count(monkeypatch)
    pipeline.ensure_trained(config, tmp_path / "r1")
    cached = pipeline.policy_cache_dir(config)
    if damage == "truncate":
        bad = cached / "level-2.npz"
        bad.write_bytes(bad.read_bytes()[: bad.stat().st_size // 2])
    elif damage == "replace":  # a valid policy JSON, but not the one that was cached
        bad = cached / "level-1.json"
        meta = json.loads(bad.read_text())
        bad.write_text(json.dumps({**meta, "wall_time_s": 0.0}))
    else:
        bad = cached / pipeline.CACHE_MANIFEST
        bad.unlink()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        target, reused = pipeline.ensure_trained(config, tmp_path / "r2")
    assert len(caught) == 1 and str(bad) in str(caught[0].message), [str(w) for w in caught]
    assert not reused and count.n == 2
    assert lk.policies_match(target, config) and not list(target.glob(".*"))
    # the retraining rewrote the entry: it is whole again and used without a warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert pipeline.ensure_trained(config, tmp_path / "r3")[1] and count.n == 2


def test_an_interrupted_cache_write_leaves_no_entry(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = tiny(levels=1, episodes=1)

    def interrupted(new: Path, dst: Path) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "_replace_dir", interrupted)
    with pytest.raises(KeyboardInterrupt):
        pipeline.ensure_trained(config, tmp_path / "r1")
    cached = pipeline.policy_cache_dir(config)
    assert not cached.parent.exists() or not list(cached.parent.iterdir())


# ---------------------------------------------------------------------- 5. keyed by code
def test_code_digest_is_a_stable_hex_digest_of_the_package() -> None:
    d = artifacts.code_digest()
    assert len(d) == 64 and int(d, 16) >= 0 and artifacts.code_digest() == d


def test_policies_of_other_code_are_not_reused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = tiny(levels=1, episodes=1)
    count = Count(monkeypatch)
    target, _ = pipeline.ensure_trained(config, tmp_path)
    meta = json.loads((target / "level-1.json").read_text())
    assert meta["code_digest"] == artifacts.code_digest()
    assert lk.policies_match(target, config)
    old_cache = pipeline.policy_cache_dir(config)
    monkeypatch.setattr(artifacts, "code_digest", lambda: "f" * 64)
    assert "made by other code" in str(lk.policy_mismatch(target, config))
    assert pipeline.policy_cache_dir(config) != old_cache
    # neither the output's copy nor the cache entry of the old code is used
    assert pipeline.ensure_trained(config, tmp_path)[1] is False and count.n == 2
    assert pipeline.ensure_trained(config, tmp_path / "other")[1] is True and count.n == 2
    assert json.loads((target / "level-1.json").read_text())["code_digest"] == "f" * 64
