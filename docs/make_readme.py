#!/usr/bin/env python
"""Regenerate the README's numbers and figures from the commands the README shows.

::

    python docs/make_readme.py                # run them (~6-10 min on 2 cores), rewrite README.md
    python docs/make_readme.py --work DIR     # keep the runs in DIR (a second call reuses policies)
    python docs/make_readme.py --from DIR     # re-render from the runs kept in DIR, no re-run
    python docs/make_readme.py --check ...    # exit 1 with a diff if README.md or a figure differs

What it runs, in this process (``trafficval.cli.main``: the functions the shell
commands call), in the work folder DIR (default: a temporary folder, removed at the
end) as the working directory, with ``TRAFFICVAL_CACHE`` set to ``--cache`` (default
DIR/cache), so that the second run reuses the policies the first one trained, as a
user's second ``trafficval run`` would:

1. ``trafficval run --demo`` (default settings): trains the level-1..3 policies,
   synthesizes traffic from known level-0..3 drivers, validates it, writes
   ``reports/demo/`` with the recovery proof;
2. ``trafficval run --data tests/data/ngsim/us101_commonroad_scenes.txt.gz``: the
   real US-101 scenes bundled with the tests, against the same policies
   (``reports/us101/``);
   Both runs test the drivers against each level's observable action distribution
   and, as a secondary result kept in the results' metadata, against the policy
   tables (chosen actions: the README's caveat).

``DIR/make_readme.json`` records the commands, their wall times and their printed
summaries, ``DIR/<run>.log`` their output. Then every generated part of README.md,
between ``<!-- make_readme:NAME -->`` and ``<!-- /make_readme:NAME -->``, is rewritten
from what those runs wrote (the reports' CSV tables, the results' and step tables'
metadata, the policies' metadata), the figures the README shows are copied from the
demo report, and README.md is replaced atomically. Nothing outside the markers is
touched. The Performance table is not made here (the benchmarks take too long): each
of its rows names the ``python benchmarks/...`` command that measured it.

``--check`` renders into memory and compares; with ``--from DIR`` it checks the README
against the runs kept in DIR in seconds, without it it re-runs everything first (and the
quoted wall and CPU times of a new run always differ a little from the last).

``--set SECTION.KEY=VALUE`` (repeatable) is passed to both ``trafficval run``
commands; it is for testing this script with tiny settings (the generated text then
shows the settings it was made with). A README for the repository is made without it.
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
import io
import itertools
import json
import math
import os
import re
import sys
import tempfile
import textwrap
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
COMMAND = "python docs/make_readme.py"
MANIFEST = "make_readme.json"
REAL_DATA = "tests/data/ngsim/us101_commonroad_scenes.txt.gz"
MAIN_N_LIMIT = 3  # the n_limit the README quotes (issue 13's targets are stated there)

# name -> the command as the README shows it (run from the checkout; paths relative to it)
RUNS: dict[str, list[str]] = {
    "demo": ["run", "--demo"],
    "real": ["run", "--data", REAL_DATA],
}  # fmt: skip
OUTPUTS = {
    "demo": "reports/demo",
    "real": "reports/us101",
}
BLOCKS = ("demo", "learners", "observable", "real")
"""The generated parts of README.md, in page order."""
FIGURES = {
    "docs/demo-recovery-confusion.png": f"recovery_confusion_n{MAIN_N_LIMIT}.png",  # n_limit 3
    "docs/demo-training-reward.png": "training-reward.png",
}
"""README figure -> the demo report's PNG it is a copy of."""


class ReadmeError(RuntimeError):
    """A README without its markers, or a work folder without the runs it needs."""


# ------------------------------------------------------------------------------ markers


def _open(name: str) -> str:
    return f"<!-- make_readme:{name} -->"


def _close(name: str) -> str:
    return f"<!-- /make_readme:{name} -->"


def block_spans(text: str, names: Sequence[str] = BLOCKS) -> dict[str, tuple[int, int]]:
    """Span of each block's content (between its two markers); each pair exactly once."""
    spans = {}
    for name in names:
        opens = [m.end() for m in re.finditer(re.escape(_open(name)), text)]
        closes = [m.start() for m in re.finditer(re.escape(_close(name)), text)]
        if len(opens) != 1 or len(closes) != 1:
            raise ReadmeError(
                f"README: expected the markers {_open(name)} and {_close(name)} exactly once "
                f"each, found {len(opens)} and {len(closes)}"
            )
        if closes[0] < opens[0]:
            raise ReadmeError(f"README: {_close(name)} comes before {_open(name)}")
        spans[name] = (opens[0], closes[0])
    ordered = sorted(spans.values())
    if any(a[1] > b[0] for a, b in itertools.pairwise(ordered)):
        raise ReadmeError("README: generated blocks overlap")
    return spans


def replace_blocks(text: str, blocks: dict[str, str]) -> str:
    """``text`` with the content of each named block replaced (markers kept, rest untouched)."""
    spans = block_spans(text, list(blocks))
    out, pos = [], 0
    for name, (start, end) in sorted(spans.items(), key=lambda kv: kv[1]):
        out += [text[pos:start], "\n", blocks[name].strip("\n"), "\n"]
        pos = end
    out.append(text[pos:])
    return "".join(out)


# ------------------------------------------------------------------------------ running


class _Tee(io.TextIOBase):
    """A text stream writing to a log and, unless quiet, to the terminal (never a tty)."""

    def __init__(self, *streams: TextIO) -> None:
        self.streams = streams

    def write(self, s: str) -> int:
        for st in self.streams:
            st.write(s)
            if st is sys.__stdout__:
                st.flush()
        return len(s)

    def flush(self) -> None:
        for st in self.streams:
            st.flush()

    def isatty(self) -> bool:  # no progress bars in the logs
        return False


class _LoadSampler:
    """The 1-minute load average every few seconds while a command runs (others' jobs too)."""

    def __init__(self, every_s: float = 5.0) -> None:
        self.every_s = every_s
        self.samples: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)

    def _sample(self) -> None:
        while True:
            with contextlib.suppress(OSError, AttributeError):  # no getloadavg: no samples
                self.samples.append(os.getloadavg()[0])
            if self._stop.wait(self.every_s):
                return

    def __enter__(self) -> _LoadSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def summary(self) -> dict[str, float] | None:
        if not self.samples:
            return None
        return {"mean": float(np.mean(self.samples)), "max": float(np.max(self.samples))}


@contextlib.contextmanager
def _inside(work: Path, cache: Path) -> Iterator[None]:
    """The work folder as working directory, ``cache`` as TRAFFICVAL_CACHE; restored after."""
    old_cwd, old_cache = Path.cwd(), os.environ.get("TRAFFICVAL_CACHE")
    os.environ["TRAFFICVAL_CACHE"] = str(cache)
    os.chdir(work)
    try:
        yield
    finally:
        os.chdir(old_cwd)
        if old_cache is None:
            os.environ.pop("TRAFFICVAL_CACHE", None)
        else:
            os.environ["TRAFFICVAL_CACHE"] = old_cache


def _summary_rows(printed: str) -> dict[str, str]:
    """The ``  key  value`` rows a command's summary printed."""
    rows = {}
    for line in printed.splitlines():
        m = re.match(r"^  (\S(?:.*?\S)?)\s{2,}(\S.*)$", line)
        if m:
            rows[m.group(1)] = m.group(2).strip()
    return rows


def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def run_all(
    work: Path,
    *,
    cache: Path | None = None,
    sets: Sequence[str] = (),
    quiet: bool = False,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run :data:`RUNS` in ``work`` and write its manifest; returns the manifest."""
    from trafficval import __version__
    from trafficval.cli import main as trafficval

    work = work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    if (work / "trafficval.toml").exists():
        raise ReadmeError(f"{work}/trafficval.toml would change the default settings")
    cache = (cache or work / "cache").resolve()
    overrides = [a for s in sets for a in ("--set", s)]
    manifest: dict[str, Any] = {
        "made_by": COMMAND,
        "trafficval_version": __version__,
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "cpus": _cpus(),
        "cache": str(cache),
        "sets": list(sets),
        "runs": {},
    }
    for name, readme_argv in RUNS.items():
        shown = list(readme_argv) + (overrides if readme_argv[0] == "run" else [])
        argv = [str(REPO / a) if a == REAL_DATA else a for a in shown]
        log(f"make_readme: trafficval {' '.join(shown)}  (in {work})")
        buf = io.StringIO()
        with open(work / f"{name}.log", "w", encoding="utf-8") as fh, _inside(work, cache):
            streams: tuple[TextIO, ...] = (fh, buf) if quiet else (fh, buf, sys.__stdout__)
            tee = _Tee(*streams)
            t0, c0 = time.perf_counter(), time.process_time()
            with (
                contextlib.redirect_stdout(tee),
                contextlib.redirect_stderr(tee),
                _LoadSampler() as load,
            ):
                code = trafficval(argv)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if code != 0:
            raise ReadmeError(f"trafficval {' '.join(shown)} failed (exit {code}); see {fh.name}")
        manifest["runs"][name] = {
            "command": "trafficval " + " ".join(shown),
            "argv": argv,
            "out": OUTPUTS[name],
            "wall_s": wall,
            "cpu_s": cpu,  # all threads of this process
            "load_average": load.summary(),
            "summary": _summary_rows(buf.getvalue()),
        }
    from trafficval.artifacts import write_text_atomic

    write_text_atomic(work / MANIFEST, json.dumps(manifest, indent=1) + "\n")
    return manifest


# ------------------------------------------------------------------------------ reading


@dataclass
class Work:
    """A work folder made by :func:`run_all`: its manifest and what the runs wrote."""

    root: Path
    manifest: dict[str, Any]

    @classmethod
    def load(cls, root: Path) -> Work:
        path = root / MANIFEST
        if not path.is_file():
            raise ReadmeError(f"{root}: no {MANIFEST} (not a work folder of {COMMAND})")
        manifest = json.loads(path.read_text(encoding="utf-8"))
        missing = [n for n in RUNS if n not in manifest.get("runs", {})]
        if missing:
            raise ReadmeError(f"{path}: the runs {', '.join(missing)} are missing")
        return cls(root, manifest)

    def run(self, name: str) -> dict[str, Any]:
        return self.manifest["runs"][name]

    def out(self, name: str) -> Path:
        return self.root / self.run(name)["out"]

    def csv(self, name: str, table: str) -> pd.DataFrame:
        return pd.read_csv(self.out(name) / f"{table}.csv")

    def meta(self, path: Path) -> dict[str, Any]:
        from trafficval.artifacts import read_parquet_metadata

        return read_parquet_metadata(path)

    def policies(self, name: str = "demo") -> list[dict[str, Any]]:
        """Metadata of the trained level-1..K policies the run used."""
        out = []
        for p in sorted((self.out(name) / "policies").glob("level-*.json")):
            md = json.loads(p.read_text(encoding="utf-8"))
            if int(md.get("level", 0)) >= 1:
                out.append(md)
        if not out:
            raise ReadmeError(f"{self.out(name)}/policies: no trained level-k policies")
        return sorted(out, key=lambda m: int(m["level"]))

    @property
    def version(self) -> str:
        return str(self.manifest.get("trafficval_version", "?"))


# ------------------------------------------------------------------------------ formatting


def _pct(x: float, digits: int = 1) -> str:
    return "n/a" if x is None or not math.isfinite(float(x)) else f"{float(x):.{digits}f}%"


def _num(x: float, digits: int = 1) -> str:
    return "–" if x is None or not math.isfinite(float(x)) else f"{float(x):.{digits}f}"


def _duration(s: float) -> str:
    s = round(s)
    return f"{s // 60} min {s % 60} s" if s >= 60 else f"{s} s"


def _range(values: Sequence[float], digits: int = 0) -> str:
    lo, hi = f"{min(values):.{digits}f}", f"{max(values):.{digits}f}"
    return lo if lo == hi else f"{lo}–{hi}"


def _settings(work: Work) -> str:
    return "" if work.manifest.get("sets") else "default settings, "


WIDTH = 88


def _para(text: str, bullet: bool = False) -> str:
    """One Markdown paragraph (or list item) of ``text``, filled to :data:`WIDTH` columns."""
    words = " ".join(text.split())
    return textwrap.fill(
        words, WIDTH, initial_indent="- " if bullet else "", subsequent_indent="  " if bullet
        else "", break_long_words=False, break_on_hyphens=False,
    )  # fmt: skip


def _timing(work: Work, run: dict[str, Any]) -> str:
    """Wall and CPU time of a run, and whether other jobs shared the machine."""
    cpus = int(work.manifest.get("cpus", 0)) or None
    text = f"{_duration(run['wall_s'])}"
    if "cpu_s" in run:
        text += f" of wall time and {_duration(run['cpu_s'])} of CPU time"
    text += f" on this {cpus or '?'}-core machine"
    load = run.get("load_average") or {}
    # the run itself keeps up to all cores busy; beyond 1.5 times that, others were running
    if cpus and load.get("max", 0.0) > 1.5 * cpus:
        text += f" while other jobs were running (load average up to {load['max']:.1f})"
    return text


def _stamp(work: Work, *runs: str, source: str | None = None) -> str:
    made = source or " and ".join(f"`{work.run(r)['command']}`" for r in runs)
    return f"*Generated by `{COMMAND}` from {made} (trafficval {work.version}).*"


def _count_words(n: int) -> str:
    return {1: "one", 2: "two", 3: "three", 4: "four", 5: "five"}.get(n, str(n))


def _ordinal_words(n: int) -> str:
    words = {1: "once", 2: "twice", 3: "three times", 4: "four times", 5: "five times"}
    return words.get(n, f"{n} times")


# ------------------------------------------------------------------------------ blocks


def demo_block(work: Work) -> str:
    run = work.run("demo")
    out = work.out("demo")
    steps = work.meta(out / "steps.parquet").get("summary", {})
    validate = work.meta(out / "results.parquet").get("config", {}).get("validate", {})
    rec = work.csv("demo", "recovery").set_index("n_limit")
    n = MAIN_N_LIMIT if MAIN_N_LIMIT in rec.index else int(rec.index.max())
    r = rec.loc[n]
    bayes = work.csv("demo", "recovery_bayes").set_index("n_limit").loc[n]
    drivers_col = next(c for c in rec.columns if c.startswith("drivers (>="))
    min_states = int(re.search(r">= (\d+)", drivers_col).group(1))  # type: ignore[union-attr]
    if run["summary"].get("policies", "").startswith("trained"):
        trained = "the policies trained in the run"
    else:
        trained = "the policies reused from an earlier run, so without the training"
    first = _para(
        f"From the demo report (`{run['command']}`, {_settings(work)}{_timing(work, run)}, "
        f"{trained}; "
        f"{int(steps.get('drivers', 0)):,} synthetic drivers (passages of the 640 m window), "
        f"{int(steps.get('decision_steps', 0)):,} decision steps), run exactly as real data "
        "are: the synthetic file is recorded through the observation window with NGSIM's "
        "measurement noise, ingested by the same code, and tested against each level's "
        f"observable model ({validate.get('method', '?')} test, alpha = "
        f"{validate.get('alpha', '?')}, n_limit = {n}). The generating level is accepted in "
        f"{_pct(r['true level accepted %'])} of {int(r['states compared (true level)']):,} "
        f"compared states, the uniform baseline in {_pct(r['uniform accepted %'])}, and "
        f"{_pct(r['drivers identified %'])} of the {int(r[drivers_col]):,} drivers with >= "
        f"{min_states} states compared for every level are identified; the Bayes-optimal "
        "classifier (likelihood ratio with the true observable models) identifies "
        f"{_pct(bayes['Bayes, compared cells %'])} of them from the same cells and "
        f"{_pct(bayes['Bayes, all steps %'])} from all their steps."
    )
    return f"""\
{first}

![true level x best-supported level in the demo](docs/demo-recovery-confusion.png)

The training curves of the {_count_words(len(work.policies("demo")))} levels in that run \
(`trafficval train --plots`
draws them too):

![learners' reward per episode and collisions](docs/demo-training-reward.png)

{_stamp(work, "demo")}"""


def learners_block(work: Work) -> str:
    pols = work.policies("demo")
    md = pols[0]
    envs, learners, vehicles = int(md["n_envs"]), int(md["learners_per_env"]), int(md["n_vehicles"])
    share = [100 * float(p["learner_neighbour_share"]) for p in pols]
    frac = float(md.get("train", {}).get("average_fraction", float("nan")))
    last = "half" if frac == 0.5 else f"{100 * frac:.0f}%"
    levels = ", ".join(f"level-{int(p['level'])} {100 * float(p['learner_neighbour_share']):.1f}%"
                       for p in pols)  # fmt: skip
    return _para(
        f"**Several learners per road.** Each of the {envs} training rings has {learners} "
        f"learners among {vehicles} vehicles ({100 * learners / vehicles:.0f}%), each with its "
        f"own eligibility trace in one shared table, so about {100 - max(share):.0f}% of a "
        "learner's neighbours are level-(k−1) drivers (measured in the demo's training: "
        f"{_range(share)}% are learners; {levels}); `train.learners_per_env = 1` is the literal "
        "one-learner version. The exported policy is the visit-weighted mean of the learner's "
        f"policy over the last {last} of training (the policy oscillates around the optimum, "
        f"its mean converges). {_stamp(work, 'demo')}",
        bullet=True,
    )


def observable_block(work: Work) -> str:
    meta = work.meta(work.out("demo") / "results.parquet")
    obs = [
        m.get("metadata", {}) for m in meta.get("models", [])
        if "observable" in str(m.get("metadata", {}).get("kind", ""))
    ]  # fmt: skip
    if not obs:
        raise ReadmeError(f"{work.out('demo')}/results.parquet: no observable-action models")
    agree = obs[0].get("agreement", {})
    chosen = pd.DataFrame(meta.get("chosen_actions", []))
    if chosen.empty:
        raise ReadmeError(f"{work.out('demo')}/results.parquet: no chosen-action results")
    c = chosen[(chosen["n_limit"] == MAIN_N_LIMIT) & (chosen["model"] != "uniform")]
    own = float(np.average(c["true level accepted %"], weights=c["states compared"]))
    return _para(
        "**Chosen and observed actions differ.** A policy gives the action a driver chooses; "
        "a trajectory file shows what it did, through the speed bounds, collisions, NGSIM's "
        "measurement noise and the section's ends. In the demo's model recording the chosen "
        f"action matches the recorded class in {_pct(100 * float(agree['chosen']))} of "
        f"{int(agree['steps']):,} steps (the ingest recovers the simulated class in "
        f"{_pct(100 * float(agree['action']))} and the simulated state in "
        f"{_pct(100 * float(agree['state']))}: the noise is in the band of a 1 s step). So "
        "real data and the demo are tested against each level's *observable* action "
        'distribution (`validate.models = "observable"`), made by the same recording and '
        "ingest from an independent simulation. Against the policy tables (the paper's "
        "literal procedure, kept as a secondary result in every report) the demo's generating "
        f"level is accepted in only about {_pct(own, 0)} of its compared states at n_limit = "
        f"{MAIN_N_LIMIT}, for this reason alone. {_stamp(work, 'demo')}",
        bullet=True,
    )


def scenes_of(steps: pd.DataFrame, step_frames: int) -> int:
    """Pieces of the recording disjoint in time: no decision step for more than one step."""
    n = 0
    for _, g in steps.groupby(["location", "period"], observed=True):
        frames = np.unique(g["frame"].to_numpy(np.int64))
        n += 1 + int((np.diff(frames) > step_frames).sum())
    return n


def _level_number(model: str) -> int | None:
    m = re.fullmatch(r"level-(\d+)", model)
    return int(m.group(1)) if m else None


def _pooled_ci(row: Any) -> str:
    """``pooled % [ci_low, ci_high]`` of a headline row (the pooled % alone without an
    interval, or in a headline.csv from before the intervals)."""
    cell = _num(row["pooled_pct"])
    lo, hi = float(row.get("ci_low", math.nan)), float(row.get("ci_high", math.nan))
    if math.isfinite(lo) and math.isfinite(hi):
        cell += f" [{lo:.1f}, {hi:.1f}]"
    return cell


NO_COMMON = "no common set"
"""A headline cell of an n_limit without a state compared for every model."""
NOT_COMPARED = "not compared"
"""A headline cell of a model compared in no state at that n_limit."""


def real_table(
    headline: pd.DataFrame, models: Sequence[str] = (), alpha: float | None = None
) -> tuple[str, dict[int, int]]:
    """The README's real-data headline: Markdown, and the drivers per n_limit.

    First each single level and uniform on the common set (the states compared for every
    model, so all count the same states), per n_limit the common states, their drivers
    and each model's pooled % with its interval (``headline.csv``, set ``common``); an
    n_limit without a common set says so in its cells (and which models were compared in
    no state there). Then, in a table of its own after the words that say why it is no
    like-for-like comparison, the combined rows on the same states. ``models``: the
    single models validated (the ones of ``headline`` are added), for naming those
    compared nowhere; ``alpha``: the tests' alpha, to quote alpha/L. The drivers per
    n_limit are those with a compared state for some model (set ``all``).
    """
    from trafficval.validate import COMBINED, COMBINED_BONFERRONI, display_name

    combined = (COMBINED, COMBINED_BONFERRONI)
    h = headline.assign(model=headline["model"].astype(str), set=headline["set"].astype(str))
    names = list(dict.fromkeys([*map(str, models), *h["model"]]))

    def order(m: str) -> tuple[int, int, str]:
        k = _level_number(m)
        return (0, k, m) if k is not None else (1 + (m == "uniform"), 0, m)

    singles = sorted((m for m in names if m not in combined), key=order)
    trained = sorted(k for m in singles if (k := _level_number(m)) is not None and k >= 1)
    # with levels >= 1 validated there are combined rows (where a level was compared)
    extra = [m for m in combined if m in names or trained]
    limits = sorted(int(x) for x in h["n_limit"].unique())
    drivers = {
        lim: int(h[(h["n_limit"] == lim) & (h["set"] == "all")]["drivers"].max()) for lim in limits
    }
    head = ["n_limit", "common states", "drivers", *singles]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    more = ["| n_limit | " + " | ".join(display_name(m) for m in extra) + " |",
            "|---|" + "---|" * len(extra)]  # fmt: skip
    notes: dict[tuple[str, ...], list[int]] = {}  # models compared nowhere -> n_limits
    for lim in limits:
        common = h[(h["n_limit"] == lim) & (h["set"] == "common")].set_index("model")
        seen = set(h[(h["n_limit"] == lim) & (h["set"] == "all")]["model"])
        if common.empty:
            never = [m for m in singles if m not in seen]
            cells = ["none", "–", *(NOT_COMPARED if m in never else NO_COMMON for m in singles)]
            more.append(f"| {lim} | " + " | ".join(NO_COMMON for _ in extra) + " |")
            notes.setdefault(tuple(never), []).append(lim)
        else:

            def cell(m: str, c: pd.DataFrame = common, seen: set[str] = seen) -> str:
                if m in c.index:
                    return _pooled_ci(c.loc[m])
                return "–" if m in seen else NOT_COMPARED

            cells = [
                f"{int(common['compared_states'].max()):,}",
                f"{int(common['drivers'].max()):,}",
                *map(cell, singles),
            ]
            more.append(f"| {lim} | " + " | ".join(map(cell, extra)) + " |")
        lines.append(f"| {lim} | " + " | ".join(cells) + " |")
    text = "\n".join(lines)
    if notes:
        said = []
        for never, lims in notes.items():
            which = ", ".join(map(str, lims[:-1])) + " and " if len(lims) > 1 else ""
            said.append(
                f"n_limit = {which}{lims[-1]} {'have' if len(lims) > 1 else 'has'} no common "
                "set " + (f"({', '.join(never)} compared in no state)" if never else
                          "(no state compared for every model)")
            )  # fmt: skip
        text += "\n\n" + _para(
            "; ".join(said) + ": no like-for-like comparison there (each model's own states "
            "differ; they are in the report's 'Headline tables')."
        )
    if extra:
        n = len(trained)
        if n:
            if n == 1:
                span = f"level {trained[0]}"
            elif trained == list(range(trained[0], trained[-1] + 1)):
                span = f"any of levels {trained[0]}–{trained[-1]}"
            else:
                span = "any of levels " + ", ".join(map(str, trained))
            chances = f"{span} is not rejected there: one chance per level, {n} against"
        else:
            chances = "any level is not rejected there: one chance per level against"
        a_txt = (
            f"alpha/{n} = {alpha / n:.3g} instead of alpha = {alpha:g}"
            if alpha is not None and n
            else "alpha/L instead of alpha (L levels)"
        )
        text += "\n\n" + _para(
            f"After the single levels, and not like for like: '{display_name(COMBINED)}' "
            f"counts a state as modelled if {chances} uniform's one; "
            f"'{display_name(COMBINED_BONFERRONI)}' tests each level at {a_txt}, and a "
            "smaller alpha rejects less often: it is more lenient still, not a correction. "
            "On the same common states as above:"
        )
        text += "\n\n" + "\n".join(more)
    return text, drivers


def realism_words(out: Path) -> str:
    """The realism table's speed and front gap of a run's report, in words."""
    table = pd.read_csv(out / "realism.csv").set_index("quantity")
    speed = table.loc["speed"]
    gap = table.loc["front gap (capped at 45 m)"]
    return (f"its mean speed is {float(speed['simulation']):.1f} against "
            f"{float(speed['data']):.1f} m/s, speed W1 {float(speed['distance']):.1f} m/s, "
            f"front-gap W1 {float(gap['distance']):.1f} m: the report's realism table")  # fmt: skip


def real_block(work: Work) -> str:
    from trafficval.artifacts import read_parquet

    run = work.run("real")
    out = work.out("real")
    steps, smeta = read_parquet(out / "steps.parquet")
    summary = smeta.get("summary", {})
    ingest = smeta.get("config", {}).get("ingest", {})
    excluded = summary.get("excluded", {})
    lanes = [int(x) for x in ingest.get("modelled_lanes", [])]
    lanes_txt = f"{min(lanes)}–{max(lanes)}" if lanes else "?"
    step_frames = int(ingest.get("step_frames", 10))
    from trafficval.report.verdict import uncertainty_settings

    rmeta = work.meta(out / "results.parquet")
    validate = rmeta.get("config", {}).get("validate", {})
    u = uncertainty_settings(rmeta)
    headline = work.csv("real", "headline")
    alpha = validate.get("alpha")
    table, drivers = real_table(
        headline, [str(m["name"]) for m in rmeta.get("models", [])],
        alpha=float(alpha) if alpha is not None else None,
    )  # fmt: skip
    levels = [int(p["level"]) for p in work.policies("real")]
    missing = int(excluded.get("missing_frames", 0))
    last = max(drivers)
    reused = run["summary"].get("policies", "").startswith("reused")
    origin = "reused from the demo run" if reused else "trained in this run"
    first = _para(
        f"That gives {scenes_of(steps, step_frames)} scenes (pieces of the recording disjoint "
        f"in time), {int(summary.get('vehicles', 0)):,} vehicle tracks and "
        f"{int(summary.get('decision_steps', 0)):,} decision steps of "
        f"{int(summary.get('drivers', 0)):,} drivers "
        f"({int(excluded.get('partial_first', 0)):,} partial first and "
        f"{int(excluded.get('partial_last', 0)):,} partial last steps, "
        f"{int(excluded.get('off_mainline', 0)):,} steps off the modelled lanes {lanes_txt} "
        "(the auxiliary lane and the ramps), "
        f"{int(excluded.get('censored_edge', 0)):,} steps with a neighbour slot censored by "
        "the scene's end (the scenes are 100–300 m of road, the sight range 45 m)"
        + (f" and {missing:,} with missing frames" if missing else "")
        + " excluded), so a driver has only a few steps and very few states reach n_limit = 3 "
        "or 5: these numbers show what the output looks like, they are **not** a validation "
        f"of the models. Models: the observable action distributions of levels 0–{max(levels)} "
        f"(the default `trafficval train`, {origin}, "
        "recorded and ingested like the data); "
        f"{str(validate.get('method', '?')).capitalize()} p-values, alpha = "
        f"{validate.get('alpha', '?')}. Each single level and uniform on the common set of "
        "states, those compared for every model, so that all count the same states with one "
        "test per state each (a level's state is compared only if its model is estimated "
        f"from at least max(n_limit, {validate.get('min_model_visits', '?')}) recorded "
        "steps): the drivers with a common state, and the pooled percentage of the common "
        f"states successfully modelled with its {100 * u.ci:g}% interval from "
        f"{u.n_boot:,} bootstrap resamples of the drivers (a driver's steps are dependent):"
    )
    first_lim = min(drivers)
    h1 = headline[headline["n_limit"] == first_lim]
    levels_1 = h1["model"].astype(str).str.startswith("level-")
    lv = h1[(h1["set"] == "all") & levels_1]["drivers"].astype(int)
    common = h1[h1["set"] == "common"]["drivers"]
    if len(lv):
        compared = (
            f"And only {_range(lv.tolist())} of the {drivers[first_lim]:,} drivers have a "
            f"state compared with a given level at n_limit = {first_lim}, and "
            + (f"{int(common.max()):,} one compared for every model (the common set)"
               if len(common) else "none has one compared for every model (no common set)")
        )  # fmt: skip
    else:  # tiny models: maybe no level compared anywhere
        compared = (
            f"And none of the {drivers[first_lim]:,} drivers has a state compared with any "
            f"level at n_limit = {first_lim}"
        )
    after = _para(
        "With a handful of steps in a state, almost no action distribution can be rejected "
        f"(n_limit = 1), and the {drivers[last]:,} drivers with a state visited "
        f"{_ordinal_words(last)} are far too few to rank the models. {compared}: the "
        "observable models are estimated from simulated traffic that does not yet look like "
        f"US-101's ({realism_words(out)}), so many real states are rare or absent in it."
    )
    return f"{first}\n\n{table}\n\n{after}\n\n{_stamp(work, 'real')}"


RENDERERS: dict[str, Callable[[Work], str]] = {
    "demo": demo_block,
    "learners": learners_block,
    "observable": observable_block,
    "real": real_block,
}


def render(text: str, work: Work) -> tuple[str, dict[str, Path]]:
    """The README text with every block regenerated, and figure (relative path) -> source."""
    new = replace_blocks(text, {name: RENDERERS[name](work) for name in BLOCKS})
    figures = {}
    for dest, src in FIGURES.items():
        if dest in new:
            path = work.out("demo") / src
            if not path.is_file():
                raise ReadmeError(f"{path}: the figure for {dest} is missing")
            figures[dest] = path
    return new, figures


# ------------------------------------------------------------------------------ writing


def _write_bytes_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def update(readme: Path, work: Work, *, check: bool, out: TextIO | None = None) -> int:
    """Render ``readme`` from ``work``; write it (and the figures) or, with ``check``, compare."""
    out = out or sys.stdout
    old = readme.read_text(encoding="utf-8")
    new, figures = render(old, work)
    stale = [f"{dest} differs from {src}" for dest, src in figures.items()
             if not (readme.parent / dest).is_file()
             or (readme.parent / dest).read_bytes() != src.read_bytes()]  # fmt: skip
    if check:
        if new != old:
            out.writelines(difflib.unified_diff(
                old.splitlines(keepends=True), new.splitlines(keepends=True),
                f"{readme.name} (on disk)", f"{readme.name} (generated)",
            ))  # fmt: skip
        for line in stale:
            out.write(f"{line}\n")
        return int(new != old or bool(stale))
    for dest, src in figures.items():
        _write_bytes_atomic(readme.parent / dest, src.read_bytes())
    if new != old:
        _write_bytes_atomic(readme, new.encode("utf-8"))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog=COMMAND,
        description="Run the commands the README shows and regenerate its numbers and "
        "figures (the parts between <!-- make_readme:NAME --> markers).",
    )
    p.add_argument(
        "--work",
        type=Path,
        default=None,
        help="work folder for the runs (default: a temporary one, removed after)",
    )
    p.add_argument(
        "--cache",
        type=Path,
        default=None,
        help="TRAFFICVAL_CACHE for the runs (default: WORK/cache); a cache with "
        "policies of the same settings and code makes the demo skip the training",
    )
    p.add_argument(
        "--from",
        dest="from_dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="re-render from a work folder made before, without running anything",
    )
    p.add_argument(
        "--check",
        action="store_true",
        help="write nothing; exit 1 with a diff if README.md or a figure differs",
    )
    p.add_argument("--readme", type=Path, default=README, help="default: the repository's")
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="passed to both trafficval run commands (for tests; not for the README)",
    )
    p.add_argument("--quiet", action="store_true", help="print only problems and the diff")
    args = p.parse_args(argv)
    if args.from_dir is not None and (args.work or args.cache or args.sets):
        p.error("--from re-renders an existing work folder: no --work, --cache or --set")

    def log(msg: str) -> None:
        if not args.quiet:
            print(msg, file=sys.stderr)

    try:
        if args.from_dir is not None:
            return _finish(args, Work.load(args.from_dir), log)
        with contextlib.ExitStack() as stack:
            work_dir = args.work
            if work_dir is None:
                work_dir = Path(stack.enter_context(tempfile.TemporaryDirectory("-make_readme")))
            t0 = time.perf_counter()
            run_all(work_dir, cache=args.cache, sets=args.sets, quiet=args.quiet, log=log)
            log(f"make_readme: runs done in {_duration(time.perf_counter() - t0)}")
            return _finish(args, Work.load(work_dir), log)
    except ReadmeError as exc:
        print(f"make_readme: error: {exc}", file=sys.stderr)
        return 2


def _finish(args: argparse.Namespace, work: Work, log: Callable[[str], None]) -> int:
    code = update(args.readme, work, check=args.check)
    if args.check:
        log(f"make_readme: {args.readme} is {'STALE' if code else 'up to date'} ({work.root})")
    else:
        log(f"make_readme: {args.readme} regenerated from {work.root}")
    return code


if __name__ == "__main__":
    sys.exit(main())
