"""The bundled test data are what tests/data/README.md says they are, and stand alone."""

from __future__ import annotations

import gzip
import re
from pathlib import Path

import pandas as pd

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data"


def test_bundled_data_stay_under_3_mb() -> None:
    total = sum(p.stat().st_size for p in DATA.rglob("*") if p.is_file())
    assert total < 3_000_000, f"tests/data holds {total:,} bytes"


def test_scenes_and_slices_have_the_documented_sizes(ngsim_dir: Path) -> None:
    scenes = pd.read_csv(ngsim_dir / "us101_commonroad_scenes.txt.gz", sep=r"\s+", header=None)
    assert scenes.shape == (46_233, 18)
    assert scenes[0].nunique() == 681  # vehicle tracks (ids unique across scenes)
    assert pd.read_csv(ngsim_dir / "us101_commonroad_scene_index.csv").shape[0] == 18
    follow = pd.read_csv(ngsim_dir / "us101_i80_carfollowing_slice.csv.gz")
    assert len(follow) == 1_070 + 3_296
    dot = (ngsim_dir / "dot_export_peachtree_first1000.csv").read_bytes()
    assert dot.startswith(b"\xef\xbb\xbf")  # unaltered: the export's byte-order mark
    assert dot.count(b"\n") in (1_000, 1_001)


def test_oracles_have_the_documented_cases(oracle_dir: Path) -> None:
    def rows(name: str) -> int:
        path = oracle_dir / name
        opener = gzip.open if path.suffix == ".gz" else open
        with opener(path, "rt") as fh:
            return sum(1 for _ in fh) - 1

    assert rows("discrete_ks_small.csv.gz") == 300
    assert rows("discrete_ks_large.csv") == 30
    assert rows("exact_multinomial_small.csv.gz") == 160


def test_every_bundled_file_has_its_provenance_in_the_readme() -> None:
    readme = (DATA / "README.md").read_text(encoding="utf-8")
    for p in DATA.rglob("*"):
        if p.is_file() and p.name != "README.md":
            assert f"`{p.name}`" in readme, f"{p.relative_to(REPO)} is not described"


def test_nothing_reads_a_folder_beside_the_checkout() -> None:
    """A user's clone has no ../shared: the tests and CI read only what the repo holds."""
    pattern = re.compile(r"\.\./shared|TRAFFICVAL_SHARED|parents\[1\]\.parent")
    offenders = []
    for p in [*REPO.joinpath("tests").glob("*.py"), REPO / ".ci" / "run"]:
        if p.name == Path(__file__).name:
            continue
        for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1):
            if pattern.search(line) and not line.lstrip().startswith(("unset", "#")):
                offenders.append(f"{p.relative_to(REPO)}:{i}: {line.strip()}")
    assert not offenders, "\n".join(offenders)
