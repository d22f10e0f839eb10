"""The package's layering: no module imports from a layer above it, and no import cycles.

Every ``from trafficval... import`` in the package (at module level or inside a
function: a function-level import is still a dependency) must go to a module of a
lower layer, or of the same layer without closing a cycle. A new module must be given
a layer here, which is the point: where it sits is a decision, not an accident.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "trafficval"

# lowest first; a module may import from its own layer or any layer before it
LAYERS: tuple[tuple[str, ...], ...] = (
    ("trafficval", "trafficval.config", "trafficval.compiled", "trafficval.artifacts",
     "trafficval.calibration.space"),
    ("trafficval.spaces",),
    (
        "trafficval.scene",
        "trafficval.ingest",
        "trafficval.policy",
        "trafficval.stats",
        "trafficval.kinematics",
        "trafficval.measurement",
        "trafficval.realism",
    ),
    ("trafficval.steps", "trafficval.dataset", "trafficval.download"),
    (
        "trafficval.sim.streams",
        "trafficval.sim.level0",
        "trafficval.sim.drivers",
        "trafficval.sim.scene",
        "trafficval.sim.reward",
        "trafficval.sim.motion",
        "trafficval.sim.layout",
        "trafficval.sim.safety",
        "trafficval.sim.kernels",
        "trafficval.sim.core",
        "trafficval.sim.env",
        "trafficval.sim.export",
        "trafficval.sim.window",
        "trafficval.sim",
    ),
    (
        "trafficval.rl.kernels",
        "trafficval.rl.jaakkola",
        "trafficval.rl.backoff",
        "trafficval.rl.diagnostics",
        "trafficval.rl.episode",
        "trafficval.rl.levelk",
        "trafficval.rl",
    ),
    ("trafficval.validate", "trafficval.observable", "trafficval.synth", "trafficval.population",
     "trafficval.uncertainty", "trafficval.predictive",
     "trafficval.recovery", "trafficval.calibration.score"),
    ("trafficval.highway",),
    (
        "trafficval.report.model",
        "trafficval.report.figures",
        "trafficval.report.html",
        "trafficval.report.sections",
        "trafficval.report.pictures",
        "trafficval.report.recovery",
        "trafficval.report.population",
        "trafficval.report.verdict",
        "trafficval.report.training",
        "trafficval.report.calibration",
        "trafficval.report",
    ),
    ("trafficval.pipeline",),
    ("trafficval.calibration", "trafficval.calibration.search", "trafficval.calibrate"),
    ("trafficval.api",),
    ("trafficval.cli", "trafficval.__main__"),
)

LAZY_API = {"trafficval": "trafficval.api"}
"""The package offers the API's functions (``tv.validate``, ...) from the top layer: its
``__getattr__`` imports :mod:`trafficval.api` on first use, never at import, and its only
import of it is for type checkers (``if TYPE_CHECKING``). Checked below, then exempt."""


def _module(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _layer(module: str) -> int:
    for k, names in enumerate(LAYERS):
        if module in names or (names == LAYERS[-1] and module.startswith("trafficval.cli")):
            return k
    raise AssertionError(f"{module} has no layer in tests/test_layers.py: give it one")


def _imports() -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        mod = _module(path)
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("trafficval"):
                assert node.module is not None
                for alias in node.names:  # "from trafficval.sim import kernels": a module
                    sub = f"{node.module}.{alias.name}"
                    is_module = (PACKAGE.parent / sub.replace(".", "/")).with_suffix(".py")
                    deps.add(sub if is_module.exists() else node.module)
            elif isinstance(node, ast.Import):
                deps |= {a.name for a in node.names if a.name.startswith("trafficval")}
        out[mod] = deps - {mod, *([LAZY_API[mod]] if mod in LAZY_API else [])}
    return out


IMPORTS = _imports()


@pytest.mark.parametrize("module", sorted(IMPORTS))
def test_no_module_imports_from_a_layer_above_it(module: str) -> None:
    mine = _layer(module)
    above = sorted(d for d in IMPORTS[module] if _layer(d) > mine)
    assert not above, f"{module} (layer {mine}) imports from above: {above}"


def test_no_import_cycles() -> None:
    state: dict[str, int] = {}  # 1 visiting, 2 done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in sorted(IMPORTS.get(m, ())):
            if state.get(d) == 1:
                raise AssertionError("import cycle: " + " -> ".join([*path, m, d]))
            if d not in state:
                visit(d, [*path, m])
        state[m] = 2

    for m in sorted(IMPORTS):
        if m not in state:
            visit(m, [])


def test_the_settings_import_nothing_of_the_package() -> None:
    """``trafficval.config`` is the bottom: loading settings pulls in no simulator."""
    assert IMPORTS["trafficval.config"] == set()


MAX_PARAMETERS = 20


def test_no_function_takes_more_than_20_parameters() -> None:
    """Long argument lists are where two definitions drift apart: the compiled code takes
    named bundles (``trafficval.sim.layout``, ``trafficval.rl.kernels.LearnerTables``)."""
    long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                a = node.args
                n = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs)
                n += (a.vararg is not None) + (a.kwarg is not None)
                if n > MAX_PARAMETERS:
                    long.append(f"{_module(path)}.{node.name}: {n}")
    assert not long, long


def test_the_package_imports_the_api_for_type_checkers_only() -> None:
    """``import trafficval`` loads no layer above it: the API comes with the first use."""
    tree = ast.parse((PACKAGE / "__init__.py").read_text(encoding="utf-8"))
    guarded: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            guarded |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    imports = [n for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    upward = [n for n in imports if (n.module or "").startswith("trafficval.")]
    assert upward and all(id(n) in guarded for n in upward)
    assert {n.module for n in upward} == {LAZY_API["trafficval"]}
