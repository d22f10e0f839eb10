"""Benchmark of a fresh ``trafficval run --demo``: wall time per stage, training included.

Run: ``python benchmarks/demo.py`` (a fresh policy cache and output folder in a temporary
directory, so the training is part of it; ~3 min on a 2-core machine). ``--runs N``
repeats it; ``--set SECTION.KEY=VALUE`` (repeatable) passes settings through.

Prints one table: per run, the wall time of every stage (train, synthesize, ingest,
observable models, validate, report) and the total, and the ratio of the observable
models' time to the training's. Targets (issue 13): total <= 180 s on this 2-core
machine; observable models <= training.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

TARGET_TOTAL_S = 180.0


def one_run(sets: list[str]) -> tuple[dict[str, float], float]:
    from trafficval.config import load_config
    from trafficval.pipeline import run

    config, _ = load_config(overrides=sets)
    with tempfile.TemporaryDirectory(prefix="trafficval-demo-bench-") as tmp:
        old = os.environ.get("TRAFFICVAL_CACHE")
        os.environ["TRAFFICVAL_CACHE"] = str(Path(tmp) / "cache")
        try:
            t0 = time.perf_counter()
            summary = run(config, Path(tmp) / "demo", demo=True)
            total = time.perf_counter() - t0
        finally:
            if old is None:
                os.environ.pop("TRAFFICVAL_CACHE", None)
            else:
                os.environ["TRAFFICVAL_CACHE"] = old
    return dict(summary.stage_s), total


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=1)
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args(argv)
    stages = ["train", "synthesize", "ingest", "observable models", "validate", "report"]
    rows = []
    for _ in range(args.runs):
        st, total = one_run(args.sets)
        rows.append((st, total))
    head = " | ".join(stages)
    print(f"| run | {head} | total | models / train |")
    print("|---|" + "---|" * (len(stages) + 2))
    for i, (st, total) in enumerate(rows, 1):
        cells = " | ".join(f"{st.get(s, float('nan')):.1f} s" for s in stages)
        ratio = st.get("observable models", float("nan")) / st.get("train", float("nan"))
        print(f"| {i} | {cells} | {total:.1f} s | {ratio:.2f} |")
    best = min(t for _, t in rows)
    print(f"\nfastest total {best:.1f} s (target <= {TARGET_TOTAL_S:.0f} s): "
          f"{'met' if best <= TARGET_TOTAL_S else 'NOT met'}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
