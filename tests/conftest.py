"""Shared fixtures: the real NGSIM slices and the p-value oracles in ``tests/data``.

The test data live in the repository (``tests/data/README.md`` states where each
file comes from), so a fresh clone with nothing beside it runs every test.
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


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch):
    """No test reads or writes the user's cache."""
    monkeypatch.setenv("TRAFFICVAL_CACHE", str(tmp_path_factory.mktemp("cache")))


DATA = REPO / "tests" / "data"
"""The bundled test data: ``ngsim/`` (real US-101 slices) and ``oracles/`` (reference p-values)."""


@pytest.fixture(scope="session")
def ngsim_dir() -> Path:
    return DATA / "ngsim"


@pytest.fixture(scope="session")
def oracle_dir() -> Path:
    return DATA / "oracles"
