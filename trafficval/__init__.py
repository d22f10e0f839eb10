"""trafficval: validate level-k game-theoretic driver models against NGSIM traffic data.

::

    import trafficval as tv

    steps = tv.build_steps(["trajectories-0750am-0805am.txt"])
    tv.train_levels("policies")
    res = tv.validate(steps, "policies")
    tv.write_report(res, "reports/mine", steps=steps)

``tv.run``, ``tv.build_steps``, ``tv.train_levels``, ``tv.validate``, ``tv.write_report``
and ``tv.load_config`` are the functions of :mod:`trafficval.api`, the ones the commands
call. They load on first use, so ``import trafficval`` stays cheap (no numpy, pandas or
numba until then).

``trafficval.validate`` is the function, also after the module of that name has been
imported; the module's contents are reached with ``from trafficval.validate import ...``.
"""

from __future__ import annotations

import sys as _sys
from importlib.metadata import PackageNotFoundError, version
from types import ModuleType as _ModuleType
from typing import TYPE_CHECKING, Any

try:
    __version__ = version("trafficval")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.1.0"

__all__ = [
    "__version__",
    "build_steps",
    "load_config",
    "run",
    "train_levels",
    "validate",
    "write_report",
]
API = tuple(__all__[1:])
"""The names of :mod:`trafficval.api` that the package itself offers (loaded lazily)."""

if TYPE_CHECKING:  # what type checkers and editors see; at run time: __getattr__
    from trafficval.api import build_steps, load_config, run, train_levels, validate, write_report


def __getattr__(name: str) -> Any:
    if name in API:
        from importlib import import_module

        value = getattr(import_module("trafficval.api"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *API})


class _Package(_ModuleType):
    """The package module: its API names are never replaced by a submodule of that name.

    Importing ``trafficval.validate`` (the module) makes the import system set the
    package attribute ``validate`` to it, which would shadow the function.
    """

    def __setattr__(self, name: str, value: Any) -> None:
        if name in API and isinstance(value, _ModuleType):
            return
        super().__setattr__(name, value)


_sys.modules[__name__].__class__ = _Package
