"""The policy file: what training writes and validation reads.

A policy is stored as two files with a common stem, e.g. ``policies/level-2``:

* ``level-2.npz``: arrays ``probs`` (S x 7, float64, rows sum to 1: pi(a|s)),
  ``visits`` (S, int64: how often the state was visited in training, the
  n_model(s) of the validation filter), and optionally ``q`` (S x 7) and ``v`` (S);
* ``level-2.json``: metadata: ``format`` (``trafficval-policy``), ``format_version``,
  ``level``, ``spaces`` (the state-space config, checked against the data's on load),
  and whatever the trainer records (reward weights, hyper-parameters, seed,
  episodes, steps, wall time, trafficval version, code digest, ``run_id``).

The JSON is written last, so a policy whose JSON exists is complete.

Policy files come from outside (other machines, caches, hand edits), so
:func:`load_policy` trusts nothing in them: the JSON is size-capped and must be
UTF-8 with a whole-number level in range, and each array's shape and dtype are read
from its ``.npy`` header inside the archive *before* the array is, so a header that
declares 10^11 rows is refused without allocating them. Every problem is one
:class:`PolicyError` line naming the file.

The policies of one ``trafficval train`` share a ``run_id``; :func:`check_one_run`
refuses a folder that mixes runs (half of an interrupted retrain beside the old
set), and :func:`install_policy_set` replaces a folder's set as a whole.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import signal
import struct
import threading
import zipfile
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from numpy.lib import format as npy_format

from trafficval.artifacts import atomic_path, write_text_atomic
from trafficval.config import PAPER_LEVEL0_RULE, SpacesConfig
from trafficval.spaces import N_ACTIONS, StateSpace

FORMAT = "trafficval-policy"
FORMAT_VERSION = 1
PROB_TOL = 1e-6  # rows of probs must sum to 1 within this
MIN_LEVEL = -1
"""Lowest level a policy file may have: -1 is the uniform baseline (:func:`uniform_policy`)."""
MAX_LEVEL = 1000
"""Highest level a policy file may have; anything above is a corrupt or hostile file."""
MAX_JSON_BYTES = 16 * 2**20
"""Largest policy JSON read (a trained policy's is ~5 kB)."""
RUN_ID = "run_id"
"""Metadata key of the training run a policy belongs to (shared by the set of one run)."""
ARRAY_KINDS = {"probs": "fiu", "visits": "iuf", "q": "fiu", "v": "fiu"}
"""The numpy dtype kinds each array may have (numbers; no strings, objects or bools)."""


class PolicyError(ValueError):
    """A policy file that cannot be used; the message names the file and the problem."""


@dataclass(frozen=True)
class Policy:
    """A tabular stochastic policy pi(a|s) with its training visit counts."""

    level: int
    probs: npt.NDArray[np.float64]
    visits: npt.NDArray[np.int64]
    spaces: SpacesConfig
    q: npt.NDArray[np.float64] | None = None
    v: npt.NDArray[np.float64] | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    name: str = ""

    @property
    def label(self) -> str:
        return self.name or f"level-{self.level}"

    @property
    def visit_filter(self) -> bool:
        """Whether validation requires n_model(s) >= n_limit for this model.

        A trained policy is only trusted where training visited a state often
        enough. The uniform baseline (level < 0) and a rule defined everywhere
        (metadata ``rule_based: true``, e.g. level-0) have no such limit.
        """
        return self.level >= 0 and not bool(self.metadata.get("rule_based", False))


def _stem(path: str | Path) -> Path:
    p = Path(path)
    return p.with_suffix("") if p.suffix in (".npz", ".json") else p


def save_policy(policy: Policy, path: str | Path) -> Path:
    """Write ``<stem>.npz`` and ``<stem>.json`` atomically; return the stem."""
    stem = _stem(path)
    _check_level(str(stem), policy.level)
    _check_arrays(str(stem), policy.probs, policy.visits, StateSpace(policy.spaces).size)
    arrays: dict[str, np.ndarray] = {"probs": policy.probs, "visits": policy.visits}
    if policy.q is not None:
        arrays["q"] = policy.q
    if policy.v is not None:
        arrays["v"] = policy.v
    npz = stem.with_suffix(".npz")
    with atomic_path(npz) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]
    meta = {
        **policy.metadata,
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "level": policy.level,
        "name": policy.label,
        "spaces": dataclasses.asdict(policy.spaces),
    }
    write_text_atomic(stem.with_suffix(".json"), json.dumps(meta, indent=2, sort_keys=True))
    return stem


def _check_arrays(where: str, probs: np.ndarray, visits: np.ndarray, size: int) -> None:
    if probs.ndim != 2 or probs.shape != (size, N_ACTIONS):
        raise PolicyError(f"{where}: probs has shape {probs.shape}, expected ({size}, {N_ACTIONS})")
    if visits.shape != (size,):
        raise PolicyError(f"{where}: visits has shape {visits.shape}, expected ({size},)")
    if not np.all(np.isfinite(probs)) or probs.min() < 0:
        raise PolicyError(f"{where}: probs must be finite and non-negative")
    dev = np.abs(probs.sum(axis=1) - 1.0)
    if dev.max() > PROB_TOL:
        s = int(dev.argmax())
        raise PolicyError(f"{where}: probabilities of state {s} sum to {probs[s].sum():.9g}, not 1")
    if visits.min() < 0:
        raise PolicyError(f"{where}: visits must be non-negative")


def _check_level(where: str, level: object) -> int:
    # bool is an int in Python, and json gives floats for 2.0, 1e300, Infinity, NaN
    if not isinstance(level, int) or isinstance(level, bool):
        raise PolicyError(f"{where}: level {level!r} is not a whole number")
    if not MIN_LEVEL <= level <= MAX_LEVEL:
        raise PolicyError(f"{where}: level {level} is outside {MIN_LEVEL}..{MAX_LEVEL}")
    return level


def read_policy_metadata(path: str | Path) -> dict[str, Any]:
    """The JSON of a policy (stem, ``.json`` or ``.npz`` path), checked but without arrays.

    Raises :class:`PolicyError` unless it is a file of at most :data:`MAX_JSON_BYTES`,
    UTF-8 JSON of a trafficval policy with a ``level`` in ``MIN_LEVEL..MAX_LEVEL``.
    """
    js = _stem(path).with_suffix(".json")
    if not js.exists():
        raise PolicyError(f"{js}: policy file not found")
    if not js.is_file():
        raise PolicyError(f"{js}: not a file")
    try:
        size = js.stat().st_size
        if size > MAX_JSON_BYTES:
            raise PolicyError(f"{js}: {size:,} bytes, too large for a policy's metadata")
        text = js.read_bytes().decode("utf-8")
        meta = json.loads(text)
    except UnicodeDecodeError as exc:
        raise PolicyError(f"{js}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise PolicyError(f"{js}: not valid JSON ({exc})") from None
    except (ValueError, RecursionError) as exc:  # e.g. integers too long, nesting too deep
        raise PolicyError(f"{js}: not usable JSON ({type(exc).__name__})") from None
    except OSError as exc:
        raise PolicyError(f"{js}: cannot be read ({exc.strerror or exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise PolicyError(f"{js}: not a trafficval policy (format field missing or wrong)")
    if "level" not in meta:
        raise PolicyError(f"{js}: bad metadata (no level)")
    _check_level(str(js), meta["level"])
    return meta


def _npy_header(npz: Path, member: zipfile.ZipInfo, zf: zipfile.ZipFile) -> tuple[Any, np.dtype]:
    """Shape and dtype from the ``.npy`` header of an archive member, without its data."""
    with zf.open(member) as fh:
        version = npy_format.read_magic(fh)
        if version == (1, 0):
            shape, _, dtype = npy_format.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, _, dtype = npy_format.read_array_header_2_0(fh)
        else:
            raise PolicyError(f"{npz}: {member.filename} has unsupported .npy version {version}")
    return shape, dtype


def _read_arrays(npz: Path, size: int) -> dict[str, np.ndarray]:
    """The policy arrays of ``npz``, each checked from its header before it is read."""
    expected = {"probs": (size, N_ACTIONS), "visits": (size,), "q": (size, N_ACTIONS), "v": (size,)}
    if not npz.exists():
        raise PolicyError(f"{npz}: policy file not found")
    if not npz.is_file():
        raise PolicyError(f"{npz}: not a file")
    arrays: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(npz) as zf:
            members = {i.filename: i for i in zf.infolist()}
            for key in ("probs", "visits"):
                if f"{key}.npy" not in members:
                    raise PolicyError(f"{npz}: array {key!r} missing")
            for key, shape in expected.items():
                member = members.get(f"{key}.npy")
                if member is None:
                    continue
                got, dtype = _npy_header(npz, member, zf)
                if got != shape:
                    raise PolicyError(f"{npz}: {key} has shape {got}, expected {shape}")
                if dtype.kind not in ARRAY_KINDS[key] or dtype.hasobject:
                    raise PolicyError(f"{npz}: {key} has dtype {dtype}, expected numbers")
                with zf.open(member) as fh:
                    arrays[key] = npy_format.read_array(fh, allow_pickle=False)
    except PolicyError:
        raise
    except (
        zipfile.BadZipFile, zlib.error, struct.error, OSError, EOFError, ValueError,
        NotImplementedError, RuntimeError,
    ) as exc:  # fmt: skip
        detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise PolicyError(f"{npz}: not a readable npz archive ({detail})") from None
    return arrays


def load_policy(path: str | Path, *, spaces: SpacesConfig | None = None) -> Policy:
    """Read and check a policy; with ``spaces``, require that state space.

    Any problem with the files is a one-line :class:`PolicyError` naming the file
    (module docstring: nothing in the files is trusted).
    """
    stem = _stem(path)
    js, npz = stem.with_suffix(".json"), stem.with_suffix(".npz")
    meta = read_policy_metadata(js)  # each file's absence is found where it is read
    level = int(meta["level"])
    try:
        # files from before spaces.level0_rule were trained against the paper's rule
        pol_spaces = SpacesConfig(**{"level0_rule": PAPER_LEVEL0_RULE, **meta["spaces"]})
    except (KeyError, TypeError, ValueError) as exc:
        raise PolicyError(f"{js}: bad metadata ({str(exc).splitlines()[0]})") from None
    if spaces is not None and pol_spaces != spaces:
        diff = [
            f"{k}: policy {getattr(pol_spaces, k)!r} vs data {getattr(spaces, k)!r}"
            for k in (f.name for f in dataclasses.fields(SpacesConfig))
            if getattr(pol_spaces, k) != getattr(spaces, k)
        ]
        raise PolicyError(f"{js}: state-space config differs from the data's ({'; '.join(diff)})")
    arrays = _read_arrays(npz, StateSpace(pol_spaces).size)
    probs = np.asarray(arrays["probs"], dtype=np.float64)
    visits_raw = np.asarray(arrays["visits"])
    if visits_raw.size and not np.all(np.isfinite(visits_raw)):
        raise PolicyError(f"{npz}: visits must be finite")
    if visits_raw.size and not np.all(np.mod(visits_raw, 1) == 0):
        raise PolicyError(f"{npz}: visits must be whole numbers")
    if visits_raw.size and visits_raw.dtype.kind == "f" and visits_raw.max() >= 2.0**63:
        raise PolicyError(f"{npz}: visits too large")
    visits = visits_raw.astype(np.int64)
    _check_arrays(str(npz), probs, visits, StateSpace(pol_spaces).size)
    q, v = arrays.get("q"), arrays.get("v")
    return Policy(
        level=level,
        probs=probs,
        visits=visits,
        spaces=pol_spaces,
        q=None if q is None else np.asarray(q, dtype=np.float64),
        v=None if v is None else np.asarray(v, dtype=np.float64),
        metadata=meta,
        name=str(meta.get("name", "")),
    )


def find_policies(directory: str | Path) -> list[Path]:
    """Policy stems (``level-*.json``) in a directory, by level."""
    d = Path(directory)
    if not d.is_dir():
        raise PolicyError(f"{d}: policy directory not found")
    stems = sorted(p.with_suffix("") for p in d.glob("level-*.json"))
    return sorted(stems, key=lambda s: (len(s.name), s.name))


def uniform_policy(spaces: SpacesConfig) -> Policy:
    """The uniform baseline: 1/7 everywhere; it has no visit filter (visits unused)."""
    size = StateSpace(spaces).size
    return Policy(
        level=-1,
        probs=np.full((size, N_ACTIONS), 1.0 / N_ACTIONS),
        visits=np.zeros(size, dtype=np.int64),
        spaces=spaces,
        name="uniform",
    )


# ---------------------------------------------------------------------- one run per folder
def check_one_run(
    directory: str | Path, metadata: Sequence[tuple[Path, Mapping[str, Any]]]
) -> str | None:
    """The ``run_id`` shared by the policies of ``directory``, or ``None`` if none has one.

    ``metadata`` holds ``(json path, metadata)`` of each policy of the folder. A
    folder whose policies carry different run ids, or where some carry one and some
    none, mixes training runs (e.g. an interrupted retrain beside the old set), and
    validating it would compare models that were never trained together: a
    :class:`PolicyError` names the folder, both files and both run ids.
    """
    first: tuple[Path, object] | None = None
    for path, meta in metadata:
        rid = meta.get(RUN_ID)
        if first is None:
            first = (path, rid)
        elif rid != first[1]:
            a, b = first
            raise PolicyError(
                f"{directory}: policies of different training runs ({a.name}: run "
                f"{b or 'none'}, {path.name}: run {rid or 'none'}); retrain the folder or "
                "keep one run per folder"
            )
    return None if first is None or first[1] is None else str(first[1])


def folder_run_id(directory: str | Path) -> str | None:
    """The run id of the policies in ``directory`` (their JSON only); see :func:`check_one_run`."""
    stems = find_policies(directory)
    metas = [(s.with_suffix(".json"), read_policy_metadata(s)) for s in stems]
    return check_one_run(directory, metas)


@contextlib.contextmanager
def deferred_interrupt() -> Iterator[None]:
    """Hold back SIGINT (Ctrl-C) for the block and deliver it after, in the main thread.

    The swap of a policy set is a few renames; an interrupt between two of them would
    leave half of each set, exactly what the staging folder is there to avoid.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        # None: a handler installed outside Python; the default is the closest we can restore
        signal.signal(signal.SIGINT, signal.SIG_DFL if previous is None else previous)
        if caught:
            signal.raise_signal(signal.SIGINT)


def install_policy_set(staging: Path, target: Path, old: Iterable[Path]) -> list[Path]:
    """Move every file of ``staging`` into ``target`` and remove the ``old`` files not replaced.

    ``old`` are the files of the set ``target`` held before (only those are removed:
    the folder may hold the user's other files). The new files go in non-JSON first,
    JSON last, so a policy whose JSON is the new one is complete; then the leftovers
    of the old set, JSON first, so none is left without its arrays. SIGINT is held
    back meanwhile (:func:`deferred_interrupt`). ``staging`` is removed. Returns the
    installed paths.
    """
    new = sorted((p for p in staging.iterdir() if p.is_file()), key=lambda p: p.name)
    names = {p.name for p in new}
    stale = [p for p in old if p.parent == target and p.name not in names]
    installed = []
    target.mkdir(parents=True, exist_ok=True)
    with deferred_interrupt():
        for p in sorted(new, key=lambda p: p.suffix == ".json"):
            os.replace(p, target / p.name)
            installed.append(target / p.name)
        for p in sorted(stale, key=lambda p: p.suffix != ".json"):
            p.unlink(missing_ok=True)
    shutil.rmtree(staging, ignore_errors=True)
    return installed
