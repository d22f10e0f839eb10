"""The batched core's step parts written with numpy calls: the definition the kernels match.

:class:`NumpyBatchedSim` is :class:`~trafficval.sim.core.BatchedSim` with the compiled
kernels (:mod:`trafficval.sim.kernels`) replaced by the numpy code the core used before
them (vectorised over all environments with one global stable sort by (env, lane,
position), :func:`trafficval.scene.find_neighbours` and :func:`trafficval.spaces.observe`).
Same seed, same random draws: the tests require bit-identical trajectories.
"""

from __future__ import annotations

from functools import cached_property
from typing import Any

import numpy as np

from trafficval.scene import find_neighbours
from trafficval.sim.core import (
    BatchedSim,
    BoolArray,
    FloatArray,
    IntArray,
    Observation,
    StepParts,
    advance,
)
from trafficval.sim.reward import RewardTerms, reward_terms
from trafficval.spaces import Action, classify_action, observe, sample_acceleration


class NumpyBatchedSim(BatchedSim):
    @cached_property
    def _env_of_row(self) -> IntArray:
        return np.repeat(np.arange(self.n_envs, dtype=np.int64), self.n_vehicles)

    @cached_property
    def _seg_base(self) -> IntArray:
        """(env, lane 1) segment code of each vehicle: the base of the global sort key."""
        return self._env_of_row.reshape(self.n_envs, self.n_vehicles) * self.sim.n_lanes

    def _order(self, y: FloatArray, lane: IntArray) -> IntArray:
        key = (self._seg_base + (lane - 1)) * (2.0 * self.sim.road_length_m) + y
        return np.argsort(key, axis=None, kind="stable")

    def _motion(self, act: IntArray) -> tuple[Any, ...]:
        accel = sample_acceleration(act, self._brng, self.spaces)  # type: ignore[arg-type]
        cfg = self.sim
        L, dt, nl = cfg.road_length_m, cfg.step_s, cfg.n_lanes
        y0, v0, lane0 = self.y, self.v, self.lane
        target = lane0 + (act == Action.MOVE_RIGHT) - (act == Action.MOVE_LEFT)
        blocked = (target < 1) | (target > nl)
        lane1 = np.where(blocked, lane0, target)
        disp, v1 = advance(v0, accel, dt, cfg.v_min_mps, cfg.v_max_mps)
        clamped = (v0 + accel * dt > cfg.v_max_mps) | (v0 + accel * dt < cfg.v_min_mps)
        y1 = y0 + disp
        y1 = np.where(y1 >= L, y1 - L, y1)
        observed = classify_action((v1 - v0) / dt, lane1 - lane0, self.spaces)
        collided = self._collisions(y1, disp, lane1)
        return accel, lane1, blocked, disp, v1, clamped, y1, observed, collided

    def _collisions(self, y1: FloatArray, disp: FloatArray, lane1: IntArray) -> BoolArray:
        order = self._order(y1, lane1)
        L, length = self.sim.road_length_m, self.sim.vehicle_length_m
        n = order.size
        seg = (self._seg_base + (lane1 - 1)).ravel()[order]
        ys = y1.ravel()[order]
        ws = ys - disp.ravel()[order]
        counts = np.bincount(seg, minlength=self.n_envs * self.sim.n_lanes)
        starts = np.cumsum(counts) - counts
        orig = np.arange(n) + starts[seg]
        ghost = orig + counts[seg]
        Y, W = np.empty(2 * n), np.empty(2 * n)
        S, V = np.empty(2 * n, dtype=np.int64), np.empty(2 * n, dtype=np.int64)
        Y[orig], Y[ghost] = ys, ys + L
        W[orig], W[ghost] = ws, ws + L
        S[orig] = S[ghost] = seg
        V[orig] = V[ghost] = order
        close = (S[1:] == S[:-1]) & (Y[1:] - Y[:-1] < length)
        Wo = W + S * (4.0 * L)
        passed_ahead = np.maximum.accumulate(Wo)[:-1] > Wo[1:]
        passed_behind = np.minimum.accumulate(Wo[::-1])[::-1][1:] < Wo[:-1]
        hit = np.zeros(2 * n, dtype=bool)
        hit[1:] |= close | passed_ahead
        hit[:-1] |= close | passed_behind
        out = np.zeros(n, dtype=bool)
        out[V[hit]] = True
        return out.reshape(self.n_envs, self.n_vehicles)

    def _replace(
        self, collided: BoolArray, y: FloatArray, v: FloatArray, lane: IntArray, vbar: FloatArray
    ) -> None:
        cfg = self.sim
        B, nl, L, two_len = self.n_envs, cfg.n_lanes, cfg.road_length_m, 2 * cfg.vehicle_length_m
        order = self._order(y, lane)
        keep = order[~collided.ravel()[order]]
        seg = (self._seg_base + (lane - 1)).ravel()[keep]
        ys = y.ravel()[keep]
        counts = np.bincount(seg, minlength=B * nl)
        starts = np.cumsum(counts) - counts
        rank = np.arange(keep.size) - starts[seg]
        nxt = np.arange(keep.size) + 1
        wrap = rank == counts[seg] - 1
        nxt[wrap] = starts[seg[wrap]]
        glen = np.mod(ys[nxt] - ys, L)
        glen[counts[seg] == 1] = L
        n_col = collided.sum(axis=1)
        cap = int(counts.max()) + int(n_col.max()) + 1
        G = np.full((B, nl, cap), -np.inf)
        R = np.zeros((B, nl, cap))
        G2, R2 = G.reshape(B * nl, cap), R.reshape(B * nl, cap)
        G2[seg, rank], R2[seg, rank] = glen, ys
        G2[counts == 0, 0] = L
        fill = np.maximum(counts, 1).reshape(B, nl)
        cb, ci = np.nonzero(collided)
        r_in_env = np.arange(cb.size) - (np.cumsum(n_col) - n_col)[cb]
        drawn = {
            b: np.minimum((u * nl).astype(np.int64), nl - 1)
            for b, u in enumerate(self._brng.random_ragged(n_col))
        }
        for r in range(int(n_col.max())):
            sel = r_in_env == r
            eb, ei = cb[sel], ci[sel]
            k = np.arange(eb.size)
            want = np.array([drawn[b][r] for b in eb], dtype=np.int64)
            Ge = G[eb]
            in_lane = Ge[k, want].argmax(axis=1)
            best = Ge.reshape(eb.size, -1).argmax(axis=1)
            use_env = Ge[k, want, in_lane] < two_len
            li = np.where(use_env, best // cap, want)
            si = np.where(use_env, best % cap, in_lane)
            half = 0.5 * G[eb, li, si]
            pos = R[eb, li, si] + half
            pos = np.where(pos >= L, pos - L, pos)
            y[eb, ei], lane[eb, ei], v[eb, ei] = pos, li + 1, vbar[eb]
            G[eb, li, si] = half
            f = fill[eb, li]
            G[eb, li, f], R[eb, li, f] = half, pos
            fill[eb, li] += 1

    def _reward(
        self, collided: BoolArray, v1: FloatArray, vbar: FloatArray, act: IntArray, obs: Observation
    ) -> RewardTerms:
        front = obs.front_distance
        return reward_terms(collided, v1, vbar[:, None], front, act, self.reward_config)

    def _advance(self, actions: Any, external: Any) -> StepParts:
        act = self.choose(self.given_actions(actions, external))
        accel, lane1, blocked, _disp, v1, clamped, y1, observed, collided = self._motion(act)
        vbar = np.cumsum(v1, axis=1)[:, -1] / self.n_vehicles  # summed in vehicle order
        y_new, v_new, lane_new = y1.copy(), v1.copy(), lane1.copy()
        if collided.any():
            self._replace(collided, y_new, v_new, lane_new, vbar)
        self.y, self.v, self.lane = y_new, v_new, lane_new  # the scene of the new state
        obs = self._observe()
        return StepParts(
            actions=act, accel=accel, lane_end=lane1, blocked=blocked, v_end=v1,
            clamped=clamped, observed=observed, collided=collided, y=y_new, v=v_new,
            lane=lane_new, observation=obs, terms=self._reward(collided, v1, vbar, act, obs),
        )  # fmt: skip

    def _observe(self) -> Observation:
        order = self._order(self.y, self.lane)
        lane_s = self.lane.ravel()[order]
        nb = find_neighbours(
            self._env_of_row[order],
            lane_s,
            self.y.ravel()[order],
            self.v.ravel()[order],
            ring_length_m=self.sim.road_length_m,
        )
        d, m, lp, st = observe(nb.gap_m, nb.closing_mps, lane_s, self.spaces)
        index = np.where(nb.index >= 0, order[nb.index] % self.n_vehicles, -1)
        shape = (self.n_envs, self.n_vehicles)

        def unsort(src: Any) -> Any:
            out = np.empty_like(src)
            out[order] = src
            return out.reshape(shape + src.shape[1:])

        arrays = {
            "index": index, "gap_m": nb.gap_m, "closing_mps": nb.closing_mps,
            "distance": d, "motion": m, "lane_position": lp, "states": st,
        }  # fmt: skip
        return Observation({k: unsort(a) for k, a in arrays.items()})
