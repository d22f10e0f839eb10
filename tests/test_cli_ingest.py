"""``trafficval ingest`` and the command table, run in-process."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from support.ngsim import Track, literal_flags, raw_table, write_whitespace

from trafficval import __version__
from trafficval.artifacts import read_parquet
from trafficval.cli import COMMANDS, _available, main


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.strip() == f"trafficval {__version__}"


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_has_help(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    if command not in _available():
        pytest.skip(f"{command} is not built yet")
    with pytest.raises(SystemExit) as exit_:
        main([command, "--help"])
    assert exit_.value.code == 0
    assert f"trafficval {command}" in capsys.readouterr().out


def test_ingest_writes_the_step_table_and_prints_a_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = write_whitespace(raw_table([Track(1, range(0, 51), 2, 10.0, 20.0, 0.5)]),
                           tmp_path / "trajectories-0750am-0805am.txt")  # fmt: skip
    out = tmp_path / "steps.parquet"
    # the literal procedure: a lone vehicle's 5 steps are used (the defaults censor them)
    assert main(["ingest", str(src), "--out", str(out), *literal_flags()]) == 0
    text = capsys.readouterr().out
    for word in ("rows read", "vehicles", "frames", "decision steps", "excluded", "wall time"):
        assert word in text
    steps, meta = read_parquet(out)
    assert len(steps) == 5 and meta["trafficval_version"] == __version__
    assert meta["config"]["ingest"]["location"] == "us-101"
    assert meta["config"]["ingest"]["censor_edges"] is False
    assert main(["ingest", str(src), "--out", str(out), "--quiet"]) == 0
    assert capsys.readouterr().out == ""


def test_with_the_defaults_a_lone_vehicles_steps_are_censored(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Alone on the recorded road, every empty slot's sight range leaves it: the summary
    counts the 5 steps as censored_edge and the table is empty."""
    src = write_whitespace(raw_table([Track(1, range(0, 51), 2, 10.0, 20.0, 0.5)]),
                           tmp_path / "trajectories-0750am-0805am.txt")  # fmt: skip
    out = tmp_path / "steps.parquet"
    assert main(["ingest", str(src), "--out", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert next(ln for ln in lines if "censored_edge" in ln).split()[-1] == "5"
    assert next(ln for ln in lines if "decision steps" in ln).split()[-3] == "0"
    steps, meta = read_parquet(out)
    assert len(steps) == 0 and meta["config"]["ingest"]["censor_edges"] is True


def test_bad_input_exits_2_with_one_line_and_no_output(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3\n")
    out = tmp_path / "steps.parquet"
    assert main(["ingest", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("trafficval: error: ") and str(bad) in err and "\n" not in err
    assert not out.exists() and list(tmp_path.iterdir()) == [bad]  # no temp files left
    assert main(["ingest", str(tmp_path / "missing.txt"), "--out", str(out)]) == 2
    assert "file not found" in capsys.readouterr().err
    assert main(["ingest", str(bad), "--out", str(out), "--set", "spaces.close_m=-1"]) == 2
    assert "spaces.close_m must be > 0" in capsys.readouterr().err


def test_settings_file_and_overrides(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = write_whitespace(raw_table([Track(1, range(0, 31), 2, 10.0, 20.0, 0.5)]),
                           tmp_path / "a.txt")  # fmt: skip
    cfg = tmp_path / "s.toml"
    # the literal procedure (v_acc is read with the file's kinematics; a lone vehicle's
    # steps are used only without censored edges), and a raised maintain threshold
    cfg.write_text(
        "[ingest]\naccel_source = 'v_acc'\nkinematics = 'raw'\ncensor_edges = false\n"
        "[spaces]\nmaintain_mps2 = 0.6\n"
    )
    out = tmp_path / "o.parquet"
    assert main(["ingest", str(src), "--out", str(out), "--config", str(cfg), "--quiet"]) == 0
    steps, meta = read_parquet(out)
    assert meta["config"]["ingest"]["accel_source"] == "v_acc"
    assert meta["config"]["ingest"]["kinematics"] == "raw"
    assert len(steps) == 3  # frames 0-30: steps 0-10, 10-20, 20-30
    assert set(steps.action) == {0}  # 0.5 m/s^2 is below the raised maintain threshold
    # a --set on top of the file wins: the authors' 0.25 m/s^2 makes it "accelerate"
    argv = ["ingest", str(src), "--out", str(out), "--config", str(cfg), "--quiet"]
    assert main([*argv, "--set", "spaces.maintain_mps2=0.25"]) == 0
    assert set(read_parquet(out)[0].action) == {1}
    cfg.write_text("[spaces]\nclose = 3\n")
    assert main(["ingest", str(src), "--out", str(out), "--config", str(cfg)]) == 2
    assert "unknown setting spaces.close" in capsys.readouterr().err


def test_console_script_runs() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "trafficval", "--version"], capture_output=True, text=True
    )
    assert done.returncode == 0 and __version__ in done.stdout
