"""Settings: the documented defaults file, loading, overrides and their errors."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest

from trafficval.config import Config, ConfigError, load_config

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

DEFAULTS = Path(__file__).resolve().parents[1] / "trafficval" / "defaults.toml"


def test_defaults_file_documents_every_setting_with_its_value() -> None:
    documented = tomllib.loads(DEFAULTS.read_text())
    actual = Config().to_dict()
    assert documented.keys() == actual.keys()
    for section, table in actual.items():
        assert documented[section].keys() == table.keys(), section
        for key, value in table.items():
            doc = documented[section][key]
            assert doc == pytest.approx(value) if isinstance(value, float) else doc == value, (
                f"{section}.{key}: defaults.toml says {doc!r}, the code {value!r}"
            )
    # and every setting has a comment above it or its group
    assert DEFAULTS.read_text().count("#") > 40


def test_loading_the_defaults_file_changes_nothing() -> None:
    config, origin = load_config(DEFAULTS)
    assert config == Config()
    assert set(origin.values()) == {str(DEFAULTS)}


def test_layers_and_origins(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text("[validate]\nalpha = 0.01\nn_limits = [2, 4]\n")
    config, origin = load_config(f, ["validate.alpha=0.1"], values={"train": {"seed": 7}})
    assert config.validate.alpha == 0.1 and origin["validate.alpha"] == "command line"
    assert config.validate.n_limits == (2, 4) and origin["validate.n_limits"] == str(f)
    assert config.train.seed == 7 and origin["train.seed"] == "command line"
    assert origin["spaces.close_m"] == "default"
    assert dataclasses.is_dataclass(config) and hash(config.spaces)  # frozen


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[nope]\nx = 1\n", "unknown section [nope]"),
        ("[spaces]\nclose = 1\n", "unknown setting spaces.close"),
        ("[spaces]\nclose_m = 'near'\n", "spaces.close_m: expected a number"),
        ("[spaces]\nclose_m = 30.0\n", "need close_m <= far_m <= sight_m"),
        ("[reward]\nw_speed = -1.0\n", "reward.w_speed must be >= 0"),
        ("[learner]\nepsilon = 1.5\n", "learner.epsilon must be in [0, 1]"),
        ("[sim]\nn_vehicles = 400\n", "does not fit on spaces.n_lanes = 5 lanes"),
        ("[sim]\nn_lanes = 4\n", "sim.n_lanes is now spaces.n_lanes"),
        ("[validate]\nmethod = 'monte-carlo'\n", "validate.method must be"),
        ("this is not toml", "not valid TOML"),
    ],
)
def test_bad_settings_name_the_file_and_the_setting(tmp_path: Path, text: str, message: str):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(f)
    assert message in str(err.value) and str(f) in str(err.value)


def test_bad_override() -> None:
    with pytest.raises(ConfigError, match=r"expected section\.key=value"):
        load_config(overrides=["alpha=0.1"])
    config, _ = load_config(overrides=["learner.gamma_tau_steps=inf"])
    assert config.learner.gamma_tau_steps == float("inf")
    with pytest.raises(ConfigError) as err:
        load_config(overrides=["learner.gamma0=2"])
    assert str(err.value) == "command line: learner.gamma0 must be in (0, 1), got 2.0"


def test_a_trafficval_toml_in_the_working_directory_is_picked_up(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from trafficval.cli import main

    (tmp_path / "trafficval.toml").write_text("[validate]\nalpha = 0.01\n")
    monkeypatch.chdir(tmp_path)
    assert main(["config", "--show", "--set", "train.seed=5"]) == 0
    out = capsys.readouterr().out
    alpha = next(line for line in out.splitlines() if line.startswith("alpha"))
    seed = next(line for line in out.splitlines() if line.startswith("seed"))
    assert "0.01" in alpha and alpha.endswith("# trafficval.toml")
    assert "5" in seed and seed.endswith("# command line")
