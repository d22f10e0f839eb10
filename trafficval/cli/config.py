"""``trafficval config --show``: the effective settings and where each value came from."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence

from trafficval.cli.common import EXIT_OK, add_config_arguments, resolve_config, run_guarded


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="trafficval config",
        description="Print the effective configuration (defaults < settings file < --set) as "
        "TOML, each value with its origin. Defaults and their reasons: trafficval/defaults.toml.",
    )
    p.add_argument("--show", action="store_true", help="print the settings (the default action)")
    add_config_arguments(p)
    return p


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and value == float("inf"):
        return "inf"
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
    args = build_parser().parse_args(argv)

    def body() -> int:
        print(render(args))
        return EXIT_OK

    return run_guarded(body)
