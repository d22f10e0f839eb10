"""Reinforcement learning: the Jaakkola, Singh & Jordan (1994) learner and the level-k loop.

The level-k names (:mod:`trafficval.rl.levelk`, :mod:`trafficval.rl.diagnostics`) are
imported on first use: ``trafficval.config`` imports this package for the learner's
settings, and the loop pulls in the simulator (and gymnasium through it).
"""

from __future__ import annotations

from typing import Any

from trafficval.rl.jaakkola import JaakkolaConfig, JaakkolaLearner

_LAZY = {
    "LevelResult": "trafficval.rl.levelk",
    "TrainingProgress": "trafficval.rl.levelk",
    "config_digest": "trafficval.rl.levelk",
    "policies_match": "trafficval.rl.levelk",
    "policy_mismatch": "trafficval.rl.levelk",
    "train_level": "trafficval.rl.levelk",
    "train_levels": "trafficval.rl.levelk",
    "EpisodeStats": "trafficval.rl.diagnostics",
    "TrainingDiagnostics": "trafficval.rl.diagnostics",
    "find_diagnostics": "trafficval.rl.diagnostics",
    "read_diagnostics": "trafficval.rl.diagnostics",
}

__all__ = ["JaakkolaConfig", "JaakkolaLearner", *sorted(_LAZY)]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'trafficval.rl' has no attribute {name!r}")
