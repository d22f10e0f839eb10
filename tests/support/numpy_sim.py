"""The simulator step composed of the numpy definitions of its parts: what the kernels match.

:class:`NumpyBatchedSim` is :class:`~trafficval.sim.core.BatchedSim` with the compiled
step (:func:`trafficval.sim.kernels.step`) replaced by the readable definitions of
each part, vectorised over all environments at once: the drivers'
:func:`~trafficval.sim.drivers.choose`, :func:`~trafficval.sim.motion.sample_acceleration`,
:func:`~trafficval.sim.motion.advance`, :func:`~trafficval.spaces.classify_action`,
:func:`~trafficval.sim.motion.collisions`, :func:`~trafficval.sim.motion.replace_colliders`,
:func:`~trafficval.scene.find_neighbours` with :func:`~trafficval.spaces.observe` (the
NGSIM ingest's), and :func:`~trafficval.sim.reward.reward_terms`. Same seed, same random
draws: the tests require bit-identical trajectories.
"""

from __future__ import annotations

from functools import cached_property
from typing import Any

import numpy as np

from trafficval.scene import find_neighbours
from trafficval.sim.core import BatchedSim
from trafficval.sim.layout import StepBuffers, empty_buffers
from trafficval.sim.motion import (
    advance,
    collisions,
    lane_order,
    replace_colliders,
    sample_acceleration,
)
from trafficval.sim.reward import reward_terms
from trafficval.sim.safety import safe_motion
from trafficval.sim.scene import Observation
from trafficval.spaces import Action, classify_action, observe

IntArray = np.ndarray


class NumpyBatchedSim(BatchedSim):
    @cached_property
    def _env_of_row(self) -> IntArray:
        return np.repeat(np.arange(self.n_envs, dtype=np.int64), self.n_vehicles)

    def _geometry(self) -> dict[str, Any]:
        return {
            "n_lanes": self.spaces.n_lanes,
            "ring_m": self.sim.road_length_m,
            "length_m": self.sim.vehicle_length_m,
        }

    def _advance(self, actions: Any, external: Any) -> tuple[StepBuffers, Observation]:
        act = self.choose(self.given_actions(actions, external))
        cfg, nl = self.sim, self.spaces.n_lanes
        L, dt = cfg.road_length_m, cfg.step_s
        y0, v0, lane0 = self.y, self.v, self.lane
        accel = sample_acceleration(act, self._brng, self.spaces)
        target = lane0 + (act == Action.MOVE_RIGHT) - (act == Action.MOVE_LEFT)
        blocked = (target < 1) | (target > nl)
        lane1 = np.where(blocked, lane0, target)
        if cfg.safe_following:
            accel, lane1, blocked = safe_motion(y0, v0, lane0, lane1, accel, blocked, cfg)
        disp, v1 = advance(v0, accel, dt, cfg.v_min_mps, cfg.v_max_mps)
        clamped = (v0 + accel * dt > cfg.v_max_mps) | (v0 + accel * dt < cfg.v_min_mps)
        y1 = y0 + disp
        y1 = np.where(y1 >= L, y1 - L, y1)
        observed = classify_action((v1 - v0) / dt, lane1 - lane0, self.spaces)
        collided = collisions(y1, disp, lane1, **self._geometry())
        vbar = np.cumsum(v1, axis=1)[:, -1] / self.n_vehicles  # summed in vehicle order
        y_new, v_new, lane_new = y1.copy(), v1.copy(), lane1.copy()
        if collided.any():
            replace_colliders(collided, y_new, v_new, lane_new, vbar, self._brng,
                              **self._geometry())  # fmt: skip
        self.y, self.v, self.lane = y_new, v_new, lane_new  # the scene of the new state
        scene = self._observe()
        terms = reward_terms(collided, v1, vbar[:, None], scene.front_distance, act,
                             self.reward_config)  # fmt: skip
        out, _ = empty_buffers(self.n_envs, self.n_vehicles)
        out = out._replace(
            actions=act, accel_mps2=accel, disp_m=disp, v_end_mps=v1, y_end_m=y1,
            lane_end=lane1, observed_actions=observed, blocked=blocked, clamped=clamped,
            collided=collided, vbar_mps=vbar, y_m=y_new, v_mps=v_new, lane=lane_new,
            collision=terms.collision, speed=terms.speed, distance=terms.distance,
            effort=terms.effort, total=terms.total,
        )  # fmt: skip
        return out, scene

    def _observe(self) -> Observation:
        order = lane_order(self.y, self.lane, self.spaces.n_lanes, self.sim.road_length_m)
        lane_s = self.lane.ravel()[order]
        nb = find_neighbours(
            self._env_of_row[order],
            lane_s,
            self.y.ravel()[order],
            self.v.ravel()[order],
            ring_length_m=self.sim.road_length_m,
        )
        d, m, lp, st = observe(
            nb.gap_m, nb.closing_mps, lane_s, self.spaces, speed_mps=self.v.ravel()[order]
        )
        index = np.where(nb.index >= 0, order[nb.index] % self.n_vehicles, -1)
        shape = (self.n_envs, self.n_vehicles)

        def unsort(src: Any) -> Any:
            out = np.empty_like(src)
            out[order] = src
            return out.reshape(shape + src.shape[1:])

        return Observation(
            states=unsort(st), distance=unsort(d), motion=unsort(m), lane_position=unsort(lp),
            gap_m=unsort(nb.gap_m), closing_mps=unsort(nb.closing_mps), neighbour=unsort(index),
        )  # fmt: skip
