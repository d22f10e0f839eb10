"""What every command shares: settings flags, progress bars and error reporting."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import Any, TypeVar

from trafficval.config import Config, ConfigError, load_config, settings_file

T = TypeVar("T")

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a command stopped by Ctrl-C
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE: the reader of the output went away (``| head``)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """``--help`` with the description wrapped to the terminal and the examples as written.

    A text without line breaks (a command's description) is wrapped; one with line
    breaks (the ``examples:`` epilog, laid out by hand) is printed as it is.
    """

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if "\n" in text.strip("\n"):
            return super()._fill_text(text, width, indent)
        return argparse.HelpFormatter._fill_text(self, text, width, indent)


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
    path = settings_file(args.config)
    clean = {s: {k: v for k, v in t.items() if v is not None} for s, t in (values or {}).items()}
    return load_config(path, args.overrides, values={s: t for s, t in clean.items() if t})


def error_line(exc: BaseException) -> str:
    """One line for an error: an ``OSError`` as ``path: reason``, others by their message."""
    if isinstance(exc, OSError) and exc.strerror:
        names = [str(n) for n in (exc.filename, exc.filename2) if n is not None]
        return f"{' -> '.join(names) + ': ' if names else ''}{exc.strerror}"
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def run_guarded(func: Callable[[], int], *, known: tuple[type[BaseException], ...] = ()) -> int:
    """Run a command body; input and file-system errors become one line on stderr and exit 2.

    ``OSError`` is always one of them: a folder that cannot be written, a full disk,
    a file that vanished are the user's to fix, and a traceback does not help.
    """
    try:
        from trafficval.artifacts import OutputError  # pandas: not for --help

        errors: tuple[type[BaseException], ...] = (ConfigError, OutputError, OSError, *known)
        try:
            return func()
        except BrokenPipeError:
            raise  # the reader went away (``| head``): handled once, in trafficval.cli.main
        except errors as exc:
            print(f"trafficval: error: {error_line(exc)}", file=sys.stderr)
            return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("trafficval: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (a count: trials, workers, seeds)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text}")
    return value


def seed_arg(text: str) -> int:
    """An argparse type: a seed is a non-negative integer below 2^63 (numpy's SeedSequence)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text}")
    return value


MAX_MINUTES = 24 * 60.0
"""Longest simulation a command accepts: a day of traffic is ~10^8 NGSIM rows per ring."""


def minutes_arg(text: str) -> float:
    """An argparse type: simulated minutes, finite, > 0 and at most :data:`MAX_MINUTES`."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of minutes, got {text!r}") from None
    if not 0.0 < value <= MAX_MINUTES:  # also rejects nan and inf
        raise argparse.ArgumentTypeError(f"must be in (0, {MAX_MINUTES:g}] minutes, got {text}")
    return value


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
