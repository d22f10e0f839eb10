"""Reinforcement learning: the Jaakkola, Singh & Jordan (1994) learner and the level-k loop."""

from __future__ import annotations

from trafficval.rl.diagnostics import (
    EpisodeStats,
    TrainingDiagnostics,
    find_diagnostics,
    read_diagnostics,
)
from trafficval.rl.jaakkola import JaakkolaLearner
from trafficval.rl.levelk import (
    LevelResult,
    TrainingProgress,
    config_digest,
    policies_match,
    policy_mismatch,
    train_level,
    train_levels,
)

__all__ = [
    "EpisodeStats",
    "JaakkolaLearner",
    "LevelResult",
    "TrainingDiagnostics",
    "TrainingProgress",
    "config_digest",
    "find_diagnostics",
    "policies_match",
    "policy_mismatch",
    "read_diagnostics",
    "train_level",
    "train_levels",
]
