"""Seeded runs against recorded digests: did a change alter any result, to the bit?

Run ``python benchmarks/reproduce.py`` (``--record`` rewrites the digests). It runs, in
a temporary folder, the seeded commands below (two trainings, a synthetic mixture, two
simulations, two ingests and a validation), digests what they write (the arrays of every
policy file, the trajectory and truth files, the training diagnostics without their wall
times, the step and results tables) and prints a table: each output, its digest and
whether it equals the one in ``benchmarks/reproduce.sha256``.

The recorded digests were first made at commit 69e5073 (before issue 12's restructuring
of ``trafficval.sim`` and ``trafficval.rl``, which left all 31 unchanged) and recorded
again after issue 13, which changed the results on purpose (the synthetic file through
the 640 m window and NGSIM noise, smoothed kinematics, censored edges, stable band
0.5 m/s, the converged part of the policy averaged), on the reference machine (x86-64,
2 cores, numpy 2 / numba 0.6x). The learner's kernel may reassociate sums (``fastmath``), so
another CPU or compiler version may legitimately give other digests: record them there
first (``--record``) on a known-good commit, then compare.
"""

from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
RECORD = HERE / "reproduce.sha256"
REAL = HERE.parent / "tests" / "data" / "ngsim" / "us101_commonroad_scenes.txt.gz"

COMMANDS = (
    "train --out {R}/pol --levels 2 --episodes 20 --envs 2 --seed 7"
    " --set train.steps_per_episode=50",
    "train --out {R}/polmix --levels 2 --episodes 6 --envs 2 --learners 3 --seed 11"
    " --mixture --set train.steps_per_episode=40",
    "synth --out {R}/syn --minutes 1 --levels 0 1 2 --envs 2 --policies {R}/pol --seed 5",
    "sim --policy {R}/pol/level-2 --out {R}/sim.txt --minutes 1 --envs 2 --seed 3",
    "sim --out {R}/simcut.txt --minutes 1 --seed 4 --seam cut",
    "ingest {R}/syn/synthetic-us101.txt.gz --out {R}/steps.parquet --no-cache",
    "ingest {REAL} --out {R}/realsteps.parquet --no-cache",
    "validate --steps {R}/steps.parquet --policies {R}/pol --truth {R}/syn/truth.csv"
    " --out {R}/val.parquet",
)


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def digests(root: Path) -> dict[str, str]:
    """Digest of every result under ``root`` (arrays, tables; not timings or metadata)."""
    out: dict[str, str] = {}
    for p in sorted(root.rglob("*")):
        name = str(p.relative_to(root))
        if p.is_dir() or p.name.startswith("."):
            continue
        if p.suffix == ".npz":
            with np.load(p) as z:
                for k in sorted(z.files):
                    out[f"{name}:{k}"] = _sha(np.ascontiguousarray(z[k]).tobytes())
        elif p.name.endswith(".diagnostics.csv"):
            d = pd.read_csv(p).drop(columns=["wall_time_s"])
            out[name] = _sha(d.to_csv(index=False).encode())
        elif p.suffix in (".txt", ".csv", ".gz"):  # gzip headers carry no name or time
            out[name] = _sha(p.read_bytes())
        elif p.suffix == ".parquet":
            d = pd.read_parquet(p)
            out[name] = _sha(pd.util.hash_pandas_object(d, index=True).to_numpy().tobytes())
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--record", action="store_true", help=f"rewrite {RECORD.name}")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for cmd in COMMANDS:
            line = cmd.format(R=root, REAL=REAL).split()
            subprocess.run([sys.executable, "-m", "trafficval", *line, "--quiet"], check=True)
        got = digests(root)
    if args.record:
        RECORD.write_text("".join(f"{v}  {k}\n" for k, v in got.items()))
        print(f"recorded {len(got)} digests in {RECORD}")
        return 0
    want = dict(reversed(line.split("  ", 1)) for line in RECORD.read_text().splitlines())
    width = max(map(len, got | want))
    print(f"{'output':<{width}}  digest            same as recorded")
    bad = 0
    for k in sorted(got | want):
        same = got.get(k) == want.get(k)
        bad += not same
        print(f"{k:<{width}}  {got.get(k, '-'):<16}  {'yes' if same else 'NO'}")
    print(f"{len(got | want) - bad} of {len(got | want)} identical")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
