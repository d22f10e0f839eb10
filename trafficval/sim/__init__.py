"""The simulator: batched ring roads cut by domain, as highway-env cuts ``road/`` and ``vehicle/``.

* :mod:`trafficval.sim.core`: :class:`BatchedSim` (B environments x N vehicles) and
  :class:`StepResult`;
* :mod:`trafficval.sim.drivers`: driver models (:class:`PolicyDriver`, the level-0
  rule of :mod:`trafficval.sim.level0`), assignments (:func:`assign`,
  :func:`mixture_assignment`) and the compiled choice of actions;
* :mod:`trafficval.sim.motion`: accelerations, kinematics (:func:`advance`), collisions
  and re-placement;
* :mod:`trafficval.sim.scene`: the ring scene (neighbours and states) and
  :class:`Observation`;
* :mod:`trafficval.sim.reward`: DESIGN.md's reward and its terms;
* :mod:`trafficval.sim.streams`: the per-ring random streams;
* :mod:`trafficval.sim.layout`: the named bundles of the compiled step;
* :mod:`trafficval.sim.kernels`: the compiled step, composed of the parts above;
* :mod:`trafficval.sim.env`: the gymnasium environment ``trafficval/LevelKHighway-v0``
  (registered when this package is imported; highway-env is imported only when
  the environment is made);
* :mod:`trafficval.sim.export`: a simulated run as an NGSIM trajectory file.

Every compiled part sits in the module of the readable (numpy) definition it must
equal; ``tests/support/numpy_sim.py`` composes those definitions into a numpy
simulator and the tests require the same runs from both, to the bit.
"""

from __future__ import annotations

from trafficval.sim.core import BatchedSim, StepResult
from trafficval.sim.drivers import (
    EXTERNAL,
    Driver,
    PolicyDriver,
    assign,
    driver_for,
    mixture_assignment,
)
from trafficval.sim.level0 import Level0Driver, level0_actions, level0_policy, level0_probs
from trafficval.sim.motion import advance, sample_acceleration
from trafficval.sim.reward import RewardTerms, reward_terms
from trafficval.sim.scene import Observation
from trafficval.sim.streams import BatchedGenerator, spawn_generators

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
    "sample_acceleration",
    "spawn_generators",
]


def register_env() -> None:
    """Register ``trafficval/LevelKHighway-v0`` with gymnasium (idempotent)."""
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="trafficval.sim.env:LevelKHighwayEnv")


register_env()
