"""The policy file: what training writes and validation reads.

A policy is stored as two files with a common stem, e.g. ``policies/level-2``:

* ``level-2.npz``: arrays ``probs`` (S x 7, float64, rows sum to 1: pi(a|s)),
  ``visits`` (S, int64: how often the state was visited in training, the
  n_model(s) of the validation filter), and optionally ``q`` (S x 7) and ``v`` (S);
* ``level-2.json``: metadata: ``format`` (``trafficval-policy``), ``format_version``,
  ``level``, ``spaces`` (the state-space config, checked against the data's on load),
  and whatever the trainer records (reward weights, hyper-parameters, seed,
  episodes, steps, wall time, trafficval version).

The JSON is written last, so a policy whose JSON exists is complete.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from trafficval.artifacts import atomic_path, write_text_atomic
from trafficval.config import SpacesConfig
from trafficval.spaces import N_ACTIONS, StateSpace

FORMAT = "trafficval-policy"
FORMAT_VERSION = 1
PROB_TOL = 1e-6  # rows of probs must sum to 1 within this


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


def load_policy(path: str | Path, *, spaces: SpacesConfig | None = None) -> Policy:
    """Read and check a policy; with ``spaces``, require that state space."""
    stem = _stem(path)
    js, npz = stem.with_suffix(".json"), stem.with_suffix(".npz")
    for p in (js, npz):
        if not p.exists():
            raise PolicyError(f"{p}: policy file not found")
    try:
        meta = json.loads(js.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PolicyError(f"{js}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise PolicyError(f"{js}: not a trafficval policy (format field missing or wrong)")
    try:
        pol_spaces = SpacesConfig(**meta["spaces"])
        level = int(meta["level"])
    except (KeyError, TypeError, ValueError) as exc:
        raise PolicyError(f"{js}: bad metadata ({exc})") from None
    if spaces is not None and pol_spaces != spaces:
        diff = [
            f"{k}: policy {getattr(pol_spaces, k)!r} vs data {getattr(spaces, k)!r}"
            for k in (f.name for f in dataclasses.fields(SpacesConfig))
            if getattr(pol_spaces, k) != getattr(spaces, k)
        ]
        raise PolicyError(f"{js}: state-space config differs from the data's ({'; '.join(diff)})")
    try:
        with np.load(npz) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError) as exc:
        raise PolicyError(f"{npz}: not a readable npz archive ({exc})") from None
    for key in ("probs", "visits"):
        if key not in arrays:
            raise PolicyError(f"{npz}: array {key!r} missing")
    probs = np.asarray(arrays["probs"], dtype=np.float64)
    visits_raw = np.asarray(arrays["visits"])
    if visits_raw.size and not np.all(np.mod(visits_raw, 1) == 0):
        raise PolicyError(f"{npz}: visits must be whole numbers")
    visits = visits_raw.astype(np.int64)
    _check_arrays(str(npz), probs, visits, StateSpace(pol_spaces).size)
    return Policy(
        level=level,
        probs=probs,
        visits=visits,
        spaces=pol_spaces,
        q=arrays.get("q"),
        v=arrays.get("v"),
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
