"""``trafficval config``: ``--show`` and the starter settings file of ``--init``."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

from trafficval.cli import main
from trafficval.cli.config import defaults_text
from trafficval.config import Config, load_config

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def _uncommented(text: str) -> str:
    """The starter with every setting switched on: ``#key = value`` -> ``key = value``."""
    return re.sub(r"(?m)^#(?=[A-Za-z_][A-Za-z0-9_-]*\s*=)", "", text)


def test_init_writes_a_commented_starter_that_loads_as_the_defaults(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "trafficval.toml"
    assert main(["config", "--init", str(f)]) == 0
    assert str(f) in capsys.readouterr().out
    text = f.read_text(encoding="utf-8")
    config, origin = load_config(f)
    assert config == Config() and set(origin.values()) == {"default"}  # changes nothing
    assert main(["config", "--show", "--config", str(f)]) == 0  # and loads with --config
    # every setting is there at its default: switched on, the file is defaults.toml's values
    on = tmp_path / "on.toml"
    on.write_text(_uncommented(text), encoding="utf-8")
    assert tomllib.loads(on.read_text()) == tomllib.loads(defaults_text())
    config, origin = load_config(on)
    assert config == Config() and set(origin.values()) == {str(on)}
    # with the explanations of defaults.toml, and every section header active
    assert "Savitzky-Golay" in text and text.count("\n[") == len(Config().to_dict())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["on.toml", "trafficval.toml"]


def test_init_refuses_to_replace_a_file_without_force(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "trafficval.toml"
    f.write_text("[validate]\nalpha = 0.01\n")
    assert main(["config", "--init", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "exists" in err and "--force" in err
    assert f.read_text() == "[validate]\nalpha = 0.01\n"
    assert main(["config", "--init", str(f), "--force", "--quiet"]) == 0
    assert capsys.readouterr().out == ""
    assert load_config(f)[0] == Config()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trafficval.toml"]  # no temp file
    assert main(["config", "--init", str(tmp_path)]) == 2  # a folder is not a file name
    assert "is a directory" in capsys.readouterr().err


def test_init_takes_no_settings(tmp_path: Path) -> None:
    for extra in (["--set", "validate.alpha=0.1"], ["--show"]):
        with pytest.raises(SystemExit) as exit_:
            main(["config", "--init", str(tmp_path / "x.toml"), *extra])
        assert exit_.value.code == 2
    with pytest.raises(SystemExit):
        main(["config", "--force"])
    assert not (tmp_path / "x.toml").exists()
