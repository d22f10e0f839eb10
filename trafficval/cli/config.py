"""``trafficval config``: the effective settings (``--show``) or a starter file (``--init``).

``--init FILE`` writes a commented ``trafficval.toml``: ``trafficval/defaults.toml``
itself, every setting commented out at its default beside the reason for it, so the
starter changes nothing until a line is uncommented, and cannot drift from the defaults.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Sequence

from trafficval import __version__
from trafficval.cli.common import (
    EXIT_BAD_INPUT,
    EXIT_OK,
    HelpFormatter,
    add_config_arguments,
    resolve_config,
    run_guarded,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

EPILOG = """\
examples:
  trafficval config                                  # every setting, its value and origin
  trafficval config --set validate.alpha=0.01 --config mine.toml
  trafficval config --init trafficval.toml           # a commented starter settings file
  trafficval config --init trafficval.toml --force   # ... replacing an existing one
"""

STARTER_HEADER = """\
# trafficval settings: a starter written by `trafficval config --init` (trafficval {version}).
#
# Every setting is below at its default, with the reason for it, commented out: this
# file changes nothing until you uncomment a line (delete the '#' before the key) and
# edit its value. Commands read ./trafficval.toml by themselves (or --config FILE), as
# does the Python API (trafficval.load_config()); `trafficval config --show` prints the
# effective value of each setting and where it came from; `--set section.key=value`
# overrides one value for one command.
"""

_ASSIGNMENT = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*\s*=")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="trafficval config",
        description="Print the effective configuration (defaults < settings file < --set) as "
        "TOML, each value with its origin. Defaults and their reasons: trafficval/defaults.toml. "
        "--init FILE writes a starter settings file instead.",
        formatter_class=HelpFormatter,
        epilog=EPILOG,
    )
    p.add_argument("--show", action="store_true", help="print the settings (the default action)")
    p.add_argument(
        "--init", metavar="FILE", default=None,
        help="write a commented starter settings file (every default, commented out)",
    )  # fmt: skip
    p.add_argument("--force", action="store_true", help="with --init: replace an existing FILE")
    add_config_arguments(p)
    return p


def defaults_text() -> str:
    """``trafficval/defaults.toml``, the documented defaults, as installed with the package."""
    from importlib.resources import files

    return (files("trafficval") / "defaults.toml").read_text(encoding="utf-8")


def starter_toml() -> str:
    """The starter settings file: ``defaults.toml`` with every assignment commented out.

    Its explanations stay as they are; each ``key = value`` becomes ``#key = value`` (no
    space after the ``#``, so uncommenting is deleting one character; a value over several
    lines is written on one). The file's own header (about the defaults file) is replaced.
    """
    lines = defaults_text().splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("["))
    out = STARTER_HEADER.format(version=__version__).splitlines()
    out.append("")
    i = first
    while i < len(lines):
        line = lines[i]
        if not _ASSIGNMENT.match(line):
            out.append(line)
            i += 1
            continue
        j = i + 1
        while True:  # an assignment ends where its lines parse as TOML
            try:
                parsed = tomllib.loads("\n".join(lines[i:j]))
                break
            except tomllib.TOMLDecodeError:
                if j >= len(lines):
                    raise
                j += 1
        if j == i + 1:
            out.append("#" + line)
        else:
            ((key, value),) = parsed.items()
            out.append(f"#{key} = {_toml_value(value)}")
        i = j
    return "\n".join(out) + "\n"


def write_starter(path: str, *, force: bool) -> bool:
    """Write :func:`starter_toml` to ``path`` atomically; False if it exists and not ``force``."""
    from pathlib import Path

    from trafficval.artifacts import check_output_file, write_text_atomic

    check_output_file(path, what="--init")
    if Path(path).exists() and not force:
        return False
    write_text_atomic(path, starter_toml())
    return True


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and value == float("inf"):
        return "inf"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return json.dumps(value)


def render(args: argparse.Namespace) -> str:
    config, origin = resolve_config(args)
    lines = []
    for section, table in config.to_dict().items():
        lines.append(f"[{section}]")
        width = max((len(k) for k in table), default=0)
        for key, value in table.items():
            text = f"{key:<{width}} = {_toml_value(value)}"
            lines.append(f"{text:<48} # {origin[f'{section}.{key}']}")
        lines.append("")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.init is None and args.force:
        parser.error("--force goes with --init FILE")
    if args.init is not None and (args.show or args.config or args.overrides):
        parser.error("--init writes the documented defaults: --show, --config and --set do "
                     "not go with it (edit the file it writes)")  # fmt: skip

    def body() -> int:
        if args.init is not None:
            if not write_starter(args.init, force=args.force):
                print(f"trafficval: error: {args.init}: exists; --force replaces it",
                      file=sys.stderr)  # fmt: skip
                return EXIT_BAD_INPUT
            if not args.quiet:
                print(f"trafficval config --init -> {args.init} (every setting at its "
                      "default, commented out: uncomment a line to change it)")  # fmt: skip
            return EXIT_OK
        print(render(args))
        return EXIT_OK

    return run_guarded(body)
