"""The search space of ``trafficval calibrate``: which settings vary, over what.

A space is a list of entries, one per setting (``calibrate.params``)::

    "reward.w_distance=0.25:8:log"    a number, log-uniform in [0.25, 8]
    "reward.w_speed=0.25:20"          a number, uniform in [0.25, 20]
    "sim.n_vehicles=75:175:int"       a whole number in [75, 175]
    "train.mixture=true|false"        one of the values (categorical)

Entries are strings so that one TOML list or one ``--set calibrate.params=[...]``
holds the whole space, and so that the space can be stored and compared as text when
a calibration is resumed. Every entry is checked against the settings it names when
it is parsed: an unknown section or key, a range on a setting that is not a number,
``low >= high``, a log range that reaches 0, a value the setting refuses
(``reward.w_speed=-1:2``) are one :class:`~trafficval.config.ConfigError` that quotes
the entry.

This module imports nothing heavy (no optuna): :class:`~trafficval.config.CalibrateConfig`
parses its ``params`` with it whenever settings are loaded.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, get_type_hints

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from trafficval.config import Config, ConfigError

FLAGS = ("log", "int")
NOT_SEARCHED = {
    "calibrate": "the search's own settings cannot be searched",
    "report": "report settings do not change the score",
    "validate": "validate settings do not change the calibration score",
}
"""Sections a search may not vary, and why."""
DATA_SECTIONS = ("spaces", "ingest")
"""Sections that change the data's decision steps: a trial that varies them ingests anew."""

Value = bool | int | float | str


@dataclass(frozen=True)
class Param:
    """One searched setting.

    ``kind`` is ``"float"``, ``"int"`` or ``"categorical"``; ranges have ``low``,
    ``high`` and ``log``, categorical ones ``choices``. ``field_type`` is the type of the
    setting (a float setting may be searched over whole numbers: ``":int"``).
    """

    section: str
    key: str
    kind: str
    field_type: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    choices: tuple[Value, ...] = ()
    text: str = ""

    @property
    def name(self) -> str:
        """``section.key``: the parameter's name in Optuna, the trials table and TOML."""
        return f"{self.section}.{self.key}"

    def suggest(self, trial: Any) -> Value:
        """Draw this parameter's value for an Optuna trial (``trial.suggest_*``)."""
        if self.kind == "categorical":
            return self.convert(trial.suggest_categorical(self.name, list(self.choices)))
        assert self.low is not None and self.high is not None
        if self.kind == "int":
            value = trial.suggest_int(self.name, int(self.low), int(self.high), log=self.log)
        else:
            value = trial.suggest_float(self.name, self.low, self.high, log=self.log)
        return self.convert(value)

    def convert(self, value: Any) -> Value:
        """``value`` as the setting's own type (an int-searched float setting stays a float)."""
        if self.field_type == "float":
            return float(value)
        if self.field_type == "int":
            return int(value)
        if self.field_type == "bool":
            return bool(value)
        return str(value)

    def grid(self, points: int) -> list[Value]:
        """The values a grid search visits: the choices, or ``points`` values of the range.

        A log range is spaced geometrically, a linear one evenly; whole-number ranges keep
        the distinct rounded values (so there may be fewer than ``points``). Floats are
        rounded to 6 significant digits, which keeps ``best.toml`` readable.
        """
        if self.kind == "categorical":
            return list(self.choices)
        assert self.low is not None and self.high is not None
        if points < 2:
            raise ConfigError(f"{self.text!r}: a grid needs at least 2 points per range")
        if self.log:
            ratio = (self.high / self.low) ** (1.0 / (points - 1))
            raw = [self.low * ratio**i for i in range(points)]
        else:
            raw = [self.low + (self.high - self.low) * i / (points - 1) for i in range(points)]
        raw[0], raw[-1] = self.low, self.high
        if self.kind == "int":
            return [self.convert(v) for v in sorted({round(v) for v in raw})]
        return [self.convert(min(max(float(f"{v:.6g}"), self.low), self.high)) for v in raw]

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class SearchSpace:
    """The parsed ``calibrate.params``, in their given order."""

    params: tuple[Param, ...]

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.params]

    @property
    def categorical(self) -> bool:
        """Every parameter is categorical: the space is a finite grid of its own."""
        return all(p.kind == "categorical" for p in self.params)

    @property
    def touches_data(self) -> bool:
        """Whether a trial changes how the data are quantised (then it ingests anew)."""
        return any(p.section in DATA_SECTIONS for p in self.params)

    def grid(self, points: int) -> dict[str, list[Value]]:
        """The grid of a grid search (:meth:`Param.grid` of each parameter)."""
        return {p.name: p.grid(points) for p in self.params}

    def suggest(self, trial: Any) -> dict[str, Value]:
        """One value per parameter for an Optuna trial, by name."""
        return {p.name: p.suggest(trial) for p in self.params}

    def digest(self, grid_points: int = 0) -> str:
        """SHA-256 of the parsed space (and the grid): a resumed search must be this one."""
        blob = json.dumps([[p.as_dict() for p in self.params], grid_points], sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()

    def check(self, config: Config) -> None:
        """Raise :class:`ConfigError` unless both ends of every range and every choice make
        a valid config together with the other settings of ``config``.

        The settings are checked one parameter at a time (the others at ``config``'s
        values): a combination that only fails together fails its trial instead.
        """
        for p in self.params:
            values = [p.low, p.high] if p.kind != "categorical" else list(p.choices)
            for v in values:
                try:
                    overrides(config, {p.name: p.convert(v)})
                except ConfigError as exc:
                    raise ConfigError(
                        f"calibrate.params entry {p.text!r}: {p.name} = {v!r} does not go with "
                        f"the other settings ({exc})"
                    ) from None


def _section_types() -> dict[str, type]:
    hints = get_type_hints(Config)
    return {f.name: hints[f.name] for f in dataclasses.fields(Config)}


def _type_name(typ: Any) -> str:
    return typ.__name__ if isinstance(typ, type) else str(typ)


def _number(text: str, entry: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(
            f"calibrate.params entry {entry!r}: {what} {text!r} is not a number"
        ) from None
    if not math.isfinite(value):
        raise ConfigError(f"calibrate.params entry {entry!r}: {what} must be finite, got {text}")
    return value


def _literal(text: str) -> Any:
    """A categorical value as TOML reads it (``true``, ``3``, ``0.5``); else the bare text."""
    raw = text.strip()
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def parse_param(entry: str) -> Param:
    """Parse one ``calibrate.params`` entry (see the module docstring).

    Raises
    ------
    ConfigError
        Naming the entry and what is wrong with it.
    """
    if not isinstance(entry, str):
        raise ConfigError(f"calibrate.params: entries are strings, got {entry!r}")
    name, sep, spec = entry.partition("=")
    section, dot, key = name.strip().partition(".")
    spec = spec.strip()
    if not sep or not dot or not key or not spec:
        raise ConfigError(
            f"calibrate.params entry {entry!r}: expected 'section.key=low:high[:log|:int]' or "
            "'section.key=a|b|c'"
        )
    types = _section_types()
    if section not in types:
        raise ConfigError(
            f"calibrate.params entry {entry!r}: unknown section [{section}] "
            f"(known: {', '.join(types)})"
        )
    if section in NOT_SEARCHED:
        raise ConfigError(f"calibrate.params entry {entry!r}: {NOT_SEARCHED[section]}")
    hints = get_type_hints(types[section])
    if key not in hints:
        known = ", ".join(f.name for f in dataclasses.fields(types[section]))
        raise ConfigError(
            f"calibrate.params entry {entry!r}: unknown setting {section}.{key} (known: {known})"
        )
    ftype = _type_name(hints[key])
    if ftype not in ("bool", "int", "float", "str"):
        raise ConfigError(
            f"calibrate.params entry {entry!r}: {section}.{key} is a {ftype}, which cannot be "
            "searched (numbers, true/false and text can)"
        )
    if "|" in spec:
        param = _categorical(entry, section, key, ftype, spec)
    else:
        param = _range(entry, section, key, ftype, spec)
    _check_values(param)
    return param


def _categorical(entry: str, section: str, key: str, ftype: str, spec: str) -> Param:
    from trafficval.config import _coerce

    where = f"calibrate.params entry {entry!r}"
    parts = [s for s in spec.split("|")]
    if any(not s.strip() for s in parts):
        raise ConfigError(f"{where}: an empty choice")
    choices = []
    typ = {"bool": bool, "int": int, "float": float, "str": str}[ftype]
    for s in parts:
        value = _coerce(_literal(s), typ, f"{where}: {section}.{key}")
        if value in choices:
            raise ConfigError(f"{where}: the choice {s.strip()!r} is given twice")
        choices.append(value)
    if len(choices) < 2:
        raise ConfigError(f"{where}: a categorical parameter needs at least 2 choices")
    return Param(section, key, "categorical", ftype, choices=tuple(choices), text=entry)


def _range(entry: str, section: str, key: str, ftype: str, spec: str) -> Param:
    where = f"calibrate.params entry {entry!r}"
    if ftype not in ("int", "float"):
        raise ConfigError(
            f"{where}: {section}.{key} is a {ftype} setting; give its choices as 'a|b'"
        )
    low_s, colon, rest = spec.partition(":")
    if not colon:
        raise ConfigError(f"{where}: expected low:high, got {spec!r}")
    high_s, _, flag_s = rest.partition(":")
    flags = [f.strip().lower() for f in flag_s.split(":")] if flag_s else []
    for f in flags:
        if f not in FLAGS:
            raise ConfigError(f"{where}: unknown flag {f!r} (known: log, int)")
    if len(set(flags)) != len(flags):
        raise ConfigError(f"{where}: a flag is given twice")
    low, high = _number(low_s, entry, "low"), _number(high_s, entry, "high")
    if not low < high:
        raise ConfigError(f"{where}: need low < high, got {low:g} >= {high:g}")
    log = "log" in flags
    if log and low <= 0:
        raise ConfigError(f"{where}: a log range needs low > 0, got {low:g}")
    kind = "int" if ftype == "int" or "int" in flags else "float"
    if kind == "int":
        if low != math.floor(low) or high != math.floor(high):
            raise ConfigError(f"{where}: a whole-number range needs whole ends, got {spec!r}")
        low, high = float(int(low)), float(int(high))
    return Param(section, key, kind, ftype, low=low, high=high, log=log, text=entry)


def overrides(config: Config, values: Mapping[str, Value]) -> Config:
    """``config`` with the settings ``{"section.key": value}`` replaced (re-validated).

    Each section is rebuilt with :func:`dataclasses.replace`, so its own checks run,
    and then the whole :class:`Config`, for the checks across sections.
    """
    by_section: dict[str, dict[str, Value]] = {}
    for name, value in values.items():
        section, _, key = name.partition(".")
        by_section.setdefault(section, {})[key] = value
    changed = {s: dataclasses.replace(getattr(config, s), **kv) for s, kv in by_section.items()}
    return dataclasses.replace(config, **changed)


def _check_values(p: Param) -> None:
    """Each end of the range or each choice must be a value the setting's section accepts.

    Only the section is rebuilt (from its defaults): a whole :class:`Config` would make a
    default :class:`~trafficval.config.CalibrateConfig`, which parses its space with this
    function. The checks across sections are :meth:`SearchSpace.check`'s.
    """
    values = [p.low, p.high] if p.kind != "categorical" else list(p.choices)
    cls = _section_types()[p.section]
    for v in values:
        try:
            dataclasses.replace(cls(), **{p.key: p.convert(v)})
        except ConfigError as exc:
            raise ConfigError(f"calibrate.params entry {p.text!r}: {exc}") from None
        except TypeError as exc:  # a value of another type than the setting's
            raise ConfigError(f"calibrate.params entry {p.text!r}: {exc}") from None


def parse_space(entries: Sequence[str]) -> SearchSpace:
    """Parse ``calibrate.params``: each entry (:func:`parse_param`), no setting twice."""
    if isinstance(entries, str):
        raise ConfigError("calibrate.params must be a list of strings, got one string")
    params = tuple(parse_param(e) for e in entries)
    if not params:
        raise ConfigError("calibrate.params: the search space is empty")
    seen: dict[str, str] = {}
    for p in params:
        if p.name in seen:
            raise ConfigError(
                f"calibrate.params: {p.name} is searched twice ({seen[p.name]!r} and {p.text!r})"
            )
        seen[p.name] = p.text
    return SearchSpace(params)
