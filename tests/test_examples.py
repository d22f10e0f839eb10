"""The README's Python examples and ``examples/quickstart.py`` run as written.

Each ```python block of README.md, then the quickstart script, is executed in one folder
that holds the bundled test data at ``tests/data`` (as a checkout does) and a
``trafficval.toml`` of tiny training and report settings: the API reads
``./trafficval.toml`` as the commands do, so the code runs unchanged, in seconds instead
of minutes, and the quickstart finds the policies the README's example trained there (it
trains them itself when run alone). What is checked is that the code works and writes
what it says; the numbers of the default settings are the README's generated parts.
"""

from __future__ import annotations

import re
import runpy
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
QUICKSTART = REPO / "examples" / "quickstart.py"

TINY = """\
[train]
episodes = 4
steps_per_episode = 50
n_envs = 2
[synth]
model_minutes = 2.0
model_envs = 2
sensitivity_envs = 0
[population]
bootstrap = 50
[report]
dpi = 30
"""


def python_blocks(text: str) -> list[tuple[str, str]]:
    """``(id, code)`` of every ```python block: the id is its section's title and number."""
    blocks = []
    for m in re.finditer(r"^```python\n(.*?)^```\s*$", text, flags=re.S | re.M):
        headings = re.findall(r"^## (.+)$", text[: m.start()], flags=re.M)
        section = re.sub(r"[^a-z0-9]+", "-", (headings[-1] if headings else "top").lower())
        blocks.append((f"{section.strip('-')}-{len(blocks) + 1}", m.group(1)))
    return blocks


BLOCKS = python_blocks(README.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A user's working folder: the bundled data, tiny settings, a cache of its own."""
    d = tmp_path_factory.mktemp("examples")
    (d / "tests").mkdir()
    (d / "tests" / "data").symlink_to(REPO / "tests" / "data")
    (d / "trafficval.toml").write_text(TINY, encoding="utf-8")
    return d


@pytest.fixture
def inside(folder: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(folder)
    monkeypatch.setenv("TRAFFICVAL_CACHE", str(folder / "cache"))  # shared by the examples
    return folder


def test_the_usage_opens_with_a_python_example() -> None:
    text = README.read_text(encoding="utf-8")
    first_usage = text.index("\n## ", text.index("## Set-up"))  # the section after set-up
    assert text[first_usage:].lstrip().startswith("## From Python")
    assert BLOCKS and BLOCKS[0][0].startswith("from-python")
    assert "import trafficval as tv" in BLOCKS[0][1]


@pytest.mark.parametrize(("name", "code"), BLOCKS, ids=[n for n, _ in BLOCKS])
def test_readme_python_block_runs(name: str, code: str, inside: Path) -> None:
    exec(compile(code, f"README.md ({name})", "exec"), {"__name__": "__readme__"})
    for out in re.findall(r'tv\.write_report\([^,]+, "([^"]+)"', code):  # what it writes
        assert (inside / out / "index.html").is_file()
        assert (inside / out / "README.txt").is_file()


def test_quickstart_runs_and_draws_its_figure(
    inside: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = QUICKSTART.read_text(encoding="utf-8")
    assert text.count("\n# %%") >= 6  # a percent-script: cells
    runpy.run_path(str(QUICKSTART), run_name="__main__")
    assert "wrote quickstart.png" in capsys.readouterr().out
    png = (inside / "quickstart.png").read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 10_000
