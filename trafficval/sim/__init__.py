"""The simulator: a batched numpy ring-road core and its highway-env face.

* :mod:`trafficval.sim.core`: :class:`BatchedSim` (B environments x N vehicles),
  drivers (:class:`PolicyDriver`, :class:`~trafficval.sim.level0.Level0Driver`),
  assignments (:func:`assign`, :func:`mixture_assignment`);
* :mod:`trafficval.sim.level0`: the level-0 rule;
* :mod:`trafficval.sim.reward`: DESIGN.md's reward and its terms;
* :mod:`trafficval.sim.env`: the gymnasium environment ``trafficval/LevelKHighway-v0``
  (registered when this package is imported; highway-env is imported only when
  the environment is made);
* :mod:`trafficval.sim.export`: a simulated run as an NGSIM trajectory file.
"""

from __future__ import annotations

from trafficval.sim.core import (
    EXTERNAL,
    BatchedGenerator,
    BatchedSim,
    Driver,
    Observation,
    PolicyDriver,
    StepResult,
    advance,
    assign,
    driver_for,
    mixture_assignment,
    spawn_generators,
)
from trafficval.sim.level0 import Level0Driver, level0_actions, level0_policy, level0_probs
from trafficval.sim.reward import RewardTerms, reward_terms

ENV_ID = "trafficval/LevelKHighway-v0"

__all__ = [
    "ENV_ID",
    "EXTERNAL",
    "BatchedGenerator",
    "BatchedSim",
    "Driver",
    "Level0Driver",
    "Observation",
    "PolicyDriver",
    "RewardTerms",
    "StepResult",
    "advance",
    "assign",
    "driver_for",
    "level0_actions",
    "level0_policy",
    "level0_probs",
    "mixture_assignment",
    "register_env",
    "reward_terms",
    "spawn_generators",
]


def register_env() -> None:
    """Register ``trafficval/LevelKHighway-v0`` with gymnasium (idempotent)."""
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="trafficval.sim.env:LevelKHighwayEnv")


register_env()
