"""What every command shares: settings flags, progress bars and error reporting."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import Any, TypeVar

from trafficval.config import Config, ConfigError, load_config

T = TypeVar("T")

EXIT_OK = 0
EXIT_BAD_INPUT = 2


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config", metavar="FILE.toml", default=None,
        help="settings file (default: ./trafficval.toml if present)",
    )  # fmt: skip
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
        help="override one setting, e.g. --set validate.alpha=0.01 (repeatable)",
    )  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="no progress bars or summary")


def resolve_config(
    args: argparse.Namespace, values: Mapping[str, Mapping[str, Any]] | None = None
) -> tuple[Config, dict[str, str]]:
    """The effective config: defaults < settings file < dedicated flags < --set."""
    from pathlib import Path

    path = args.config
    if path is None and Path("trafficval.toml").is_file():
        path = "trafficval.toml"
    clean = {s: {k: v for k, v in t.items() if v is not None} for s, t in (values or {}).items()}
    return load_config(path, args.overrides, values={s: t for s, t in clean.items() if t})


def run_guarded(func: Callable[[], int], *, known: tuple[type[BaseException], ...] = ()) -> int:
    """Run a command body; known input errors become one line on stderr and exit 2."""
    errors: tuple[type[BaseException], ...] = (ConfigError, FileNotFoundError, *known)
    try:
        return func()
    except errors as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"trafficval: error: {msg}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("trafficval: interrupted", file=sys.stderr)
        return 130


def progress(
    iterable: Iterable[T], *, quiet: bool, desc: str, total: int | None = None, unit: str = "it"
) -> Iterator[T]:
    """A tqdm progress bar on a terminal (stderr), silent with ``quiet`` or when piped."""
    from tqdm import tqdm

    disable = quiet or not sys.stderr.isatty()
    yield from tqdm(iterable, desc=desc, total=total, unit=unit, disable=disable, leave=False)


def print_summary(title: str, rows: Sequence[tuple[str, Any]], *, quiet: bool) -> None:
    if quiet:
        return
    width = max(len(k) for k, _ in rows) if rows else 0
    print(title)
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")
