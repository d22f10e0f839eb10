"""``trafficval <command>``: one module per command, each with ``main(argv) -> int``.

The commands call the same functions as the Python API; this layer only parses
arguments, shows progress and turns known errors into one line on stderr and
exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import sys
import warnings
from collections.abc import Sequence
from typing import TextIO

from trafficval import __version__

# command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "ingest": ("trafficval.cli.ingest", "NGSIM files -> decision-step table (Parquet)"),
    "train": ("trafficval.cli.train", "train level-1..k policies in the simulator"),
    "sim": ("trafficval.cli.sim", "export simulated traffic in the NGSIM format"),
    "validate": ("trafficval.cli.validate", "KS-test drivers' actions against policies"),
    "report": ("trafficval.cli.report", "results table -> figures, HTML and tables"),
    "run": ("trafficval.cli.run", "ingest -> train -> validate -> report in one go"),
    "calibrate": ("trafficval.cli.calibrate", "search reward/traffic settings against the data"),
    "synth": ("trafficval.cli.synth", "synthetic NGSIM data from known level-k drivers"),
    "download": ("trafficval.cli.download", "fetch the official NGSIM US-101 data"),
    "config": ("trafficval.cli.config", "show the effective settings and their origin"),
}


def _available() -> dict[str, tuple[str, str]]:
    out = {}
    for name, (module, help_) in COMMANDS.items():
        if importlib.util.find_spec(module) is not None:
            out[name] = (module, help_)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``trafficval`` command.

    Ctrl-C at any moment (even while the libraries load) ends with one line and
    status 130; a closed output pipe (``trafficval config | head``) ends quietly with
    141, as a command killed by SIGPIPE would; warnings are one line each.
    """
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            return _main(argv)
    except KeyboardInterrupt:
        print("trafficval: interrupted", file=sys.stderr)
        return 130  # EXIT_INTERRUPTED (not imported: Ctrl-C may come while it loads)
    except BrokenPipeError:
        # stdout is gone: point it at /dev/null so the interpreter's final flush is quiet
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return 141  # EXIT_BROKEN_PIPE


def _show_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: TextIO | None = None,
    line: str | None = None,
) -> None:
    """A warning as one line, ``trafficval: warning: ...``, without the source line."""
    text = str(message).strip().splitlines()
    print(f"trafficval: warning: {text[0] if text else category.__name__}", file=sys.stderr)


def _main(argv: Sequence[str] | None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    commands = _available()
    parser = argparse.ArgumentParser(
        prog="trafficval",
        description="Validate level-k driver models against NGSIM traffic data.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="commands:\n"
        + "\n".join(f"  {n:<10} {h}" for n, (_, h) in commands.items())
        + "\n\n'trafficval <command> --help' for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"trafficval {__version__}")
    parser.add_argument("command", choices=sorted(commands), metavar="command")
    if not args or args[0] in ("-h", "--help", "--version"):
        parser.parse_args(args or ["--help"])
        return 0
    if args[0] not in commands:
        parser.error(f"unknown command {args[0]!r} (choose from {', '.join(commands)})")
    module = importlib.import_module(commands[args[0]][0])
    return int(module.main(args[1:]))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
