"""Reinforcement learning: the Jaakkola, Singh & Jordan (1994) learner."""

from trafficval.rl.jaakkola import JaakkolaConfig, JaakkolaLearner

__all__ = ["JaakkolaConfig", "JaakkolaLearner"]
