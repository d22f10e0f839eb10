"""Recovery on the real-data path, beyond the demo's own seed and mixture.

Run: ``python benchmarks/recovery.py`` (trains the default policies into the policy
cache first if they are not there, ~2 min; then ~1 min per scenario on 2 cores).
``--policies DIR`` uses a trained policy folder instead; ``--set SECTION.KEY=VALUE``
(repeatable) passes settings through.

For each scenario, synthetic traffic of a known mixture is recorded as NGSIM would
(the default 640 m window and NGSIM noise), written as a file, ingested, and tested
against the observable models of every level (made from an independent simulation,
``synth.model_traffic`` traffic), exactly as ``trafficval run --data FILE`` does. Prints
one table, at n_limit 3: the generating level's acceptance, the uniform baseline's,
the identification of drivers with >= 3 states compared for every level, and the
Bayes-optimal classifier on the same drivers (compared cells; all steps). Scenarios:

* ``demo``: levels 0-3 equally mixed, the demo's seeds;
* ``seed``: the same mixture, other seeds for the data and the models;
* ``levels 1-3``: level-1..3 traffic (the issue's measurement), models of 1-3 only;
* ``unequal``: 15/45/25/15% of levels 0-3;
* ``previous``: the demo's data against models made in level-(k-1) traffic
  (the sensitivity to the traffic the models drive in).

Targets (issue 13): accepted >= 90%, >= 10 points above uniform, identified >= 50%
and within 10 points of the Bayes-optimal classifier on the compared cells.
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import pandas as pd

from trafficval.config import Config, load_config
from trafficval.recovery import IDENTIFY_MIN_STATES, bayes_identification, recovery
from trafficval.validate import DRIVER_KEYS, read_truth, validate_files

N_LIMIT = 3


@dataclass(frozen=True)
class Scenario:
    name: str
    levels: tuple[int, ...]
    weights: tuple[float, ...] | None
    data_seed: int
    model_seed: int
    traffic: str = "mixture"


def _policies(config: Config, given: str | None) -> Path:
    if given:
        return Path(given)
    from trafficval.pipeline import _add_level0, ensure_trained

    out = Path(tempfile.mkdtemp(prefix="trafficval-recovery-"))
    folder, _ = ensure_trained(config, out)
    _add_level0(folder, config)
    return folder


def run_scenario(sc: Scenario, config: Config, pol_dir: Path, work: Path) -> dict[str, Any]:
    from trafficval.dataset import build_steps, write_steps
    from trafficval.observable import observable_models
    from trafficval.policy import load_policy, save_policy
    from trafficval.synth import load_level_policies, synthesize

    out = work / sc.name.replace(" ", "_")
    gen = load_level_policies(pol_dir, list(sc.levels), config)
    syn = synthesize(out / "synthetic", gen, config, seed=sc.data_seed, weights=sc.weights)
    steps, meta, _ = build_steps([syn.trajectories], config, use_cache=False)
    write_steps(steps, meta, out / "steps.parquet")
    om = observable_models(gen, config, seed=sc.model_seed, traffic=sc.traffic)
    for k, m in om.models.items():
        save_policy(m, out / "models" / f"level-{k}")
    res = validate_files(out / "steps.parquet", out / "models", config.validate,
                         truth_path=syn.truth).results  # fmt: skip
    rec = recovery(res, n_limit=N_LIMIT, min_states=IDENTIFY_MIN_STATES)
    uni = res[(res["n_limit"] == N_LIMIT) & (res["model"].astype(str) == "uniform")]
    keys = list(DRIVER_KEYS)
    assert rec.driver_keys is not None and rec.cells is not None
    models = {k: load_policy(out / "models" / f"level-{k}").probs for k in om.models}
    truth = read_truth(syn.truth)
    seen = bayes_identification(steps.merge(rec.cells, on=[*keys, "state"]), models, truth)
    full = bayes_identification(steps.merge(rec.driver_keys, on=keys), models, truth)
    return {
        "scenario": sc.name,
        "drivers in data": int(steps[keys].drop_duplicates().shape[0]),
        "states compared": rec.compared_states,
        "true level accepted %": 100 * rec.acceptance,
        "uniform accepted %": 100 * (1 - float(uni["rejected"].mean())),
        f"drivers (>= {IDENTIFY_MIN_STATES} states)": rec.drivers,
        "identified %": 100 * rec.identified,
        "Bayes, compared cells %": 100 * seen.identified,
        "Bayes, all steps %": 100 * full.identified,
        "action agreement %": 100 * om.agreement.action,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policies", default=None, metavar="DIR")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--only", action="append", default=[], help="scenario names to run")
    args = p.parse_args(argv)
    config, _ = load_config(overrides=args.sets)
    pol_dir = _policies(config, args.policies)
    s = config.train.seed
    scenarios = [
        Scenario("demo", (0, 1, 2, 3), None, s + 1, s + 2),
        Scenario("seed", (0, 1, 2, 3), None, s + 101, s + 102),
        Scenario("levels 1-3", (1, 2, 3), None, s + 201, s + 202),
        Scenario("unequal", (0, 1, 2, 3), (0.15, 0.45, 0.25, 0.15), s + 301, s + 302),
        Scenario("previous", (0, 1, 2, 3), None, s + 1, s + 2, traffic="previous"),
    ]
    if args.only:
        scenarios = [sc for sc in scenarios if sc.name in args.only]
    rows = []
    with tempfile.TemporaryDirectory(prefix="trafficval-recovery-") as tmp:
        for sc in scenarios:
            rows.append(run_scenario(sc, replace(config), pol_dir, Path(tmp)))
            print(f"  {sc.name}: done", flush=True)
    table = pd.DataFrame(rows)
    print(f"\nn_limit = {N_LIMIT}, {config.validate.method} test, alpha = "
          f"{config.validate.alpha}; policies {pol_dir}\n")  # fmt: skip
    cols = list(table.columns)
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for row in table.itertuples(index=False):
        cells = [f"{v:.1f}" if isinstance(v, float) else f"{v:,}" if isinstance(v, int) else
                 str(v) for v in row]  # fmt: skip
        print("| " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
