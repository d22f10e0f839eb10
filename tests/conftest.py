"""Shared fixtures: where the real NGSIM slices and oracles live, and small builders.

The real data are never copied into the repository: they are read from
``../shared`` beside the checkout, or from ``$TRAFFICVAL_SHARED``, or from the
``--shared`` pytest option.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

REPO = Path(__file__).resolve().parents[1]

# CI runs the property tests with a fixed seed sequence (reproducible verdicts);
# locally hypothesis explores new examples every run
settings.register_profile("ci", derandomize=True, deadline=None)
settings.register_profile("dev", deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--shared",
        default=None,
        help="folder holding data/ngsim and oracles (default: $TRAFFICVAL_SHARED or ../shared)",
    )


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch):
    """No test reads or writes the user's cache."""
    monkeypatch.setenv("TRAFFICVAL_CACHE", str(tmp_path_factory.mktemp("cache")))


@pytest.fixture(scope="session")
def shared_dir(request: pytest.FixtureRequest) -> Path:
    opt = request.config.getoption("--shared")
    path = Path(opt or os.environ.get("TRAFFICVAL_SHARED") or REPO.parent / "shared")
    if not (path / "data" / "ngsim").is_dir():
        pytest.fail(
            f"shared test data not found at {path} (expected {path}/data/ngsim): put the "
            "project's shared/ folder beside the checkout, or set TRAFFICVAL_SHARED=/path/to/shared"
            " or pass --shared",
            pytrace=False,
        )
    return path


@pytest.fixture(scope="session")
def ngsim_dir(shared_dir: Path) -> Path:
    return shared_dir / "data" / "ngsim"
