"""The highway-env face of the batched core: ``trafficval/LevelKHighway-v0``.

A gymnasium environment (a highway-env :class:`AbstractEnv`) for one controlled
ego vehicle among ``N - 1`` drivers of a given level, so that standard RL tooling
and highway-env's renderer work on the project's simulator. The dynamics are not
highway-env's: every step is one step of a :class:`~trafficval.sim.core.BatchedSim`
with B = 1 whose vehicle 0 is the ego (its action comes from :meth:`step`); the
highway-env road (``RoadNetwork`` of ``n_lanes`` ``StraightLane`` of
``lane_width_m``) and ``Vehicle`` objects are only kept in sync with the core
after each step (longitudinal position = front bumper ``y`` mod L, lane index =
lane - 1, speed), for rendering and inspection. So stepping this environment
gives exactly the trajectories of the core for the same seed.

* observation: ``Discrete(S)``, the ego's state id (its classes are in ``info``);
* action: ``Discrete(7)``, the :class:`~trafficval.spaces.Action` ids;
* reward: DESIGN.md's r = w_c C + w_s S + w_d D + w_e E, terms in ``info["rewards"]``;
* episodes: truncated after ``duration`` decision steps; a collision does not end
  an episode (colliders are re-placed) unless ``terminate_on_collision``.

Config keys besides highway-env's: ``duration``, ``other_level`` (0 = the rule),
``other_policy`` (a :class:`~trafficval.policy.Policy` or a policy path; wins over
``other_level``), ``sim``, ``spaces``, ``reward`` (config dataclasses or dicts),
``terminate_on_collision``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

from trafficval.config import RewardConfig, SimConfig, SpacesConfig
from trafficval.policy import Policy, load_policy
from trafficval.sim.core import BatchedSim, StepResult
from trafficval.sim.drivers import Driver, assign, driver_for
from trafficval.spaces import ACTION_NAMES, N_ACTIONS, StateSpace

_NODES = ("ring-a", "ring-b")
EGO = 0  # the ego is vehicle 0 of the core


def _section(value: Any, cls: type) -> Any:
    if isinstance(value, cls):
        return value
    if isinstance(value, dict):
        return cls(**value)
    raise TypeError(f"expected a {cls.__name__} or a dict, got {type(value).__name__}")


def _headless_video() -> None:
    """Let pygame draw without a display server (CI), unless the user chose a driver."""
    if not any(k in os.environ for k in ("SDL_VIDEODRIVER", "DISPLAY", "WAYLAND_DISPLAY")):
        os.environ["SDL_VIDEODRIVER"] = "offscreen"


class LevelKHighwayEnv(AbstractEnv):
    """One ego among level-k drivers on the trafficval ring (see the module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 2}

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        config: dict[str, Any] = super().default_config()
        config.update(
            {
                "observation": {"type": "trafficval-state-id"},
                "action": {"type": "trafficval-action-id"},
                "simulation_frequency": 1,  # one core step per decision (1 s)
                "policy_frequency": 1,
                "duration": 200,
                "other_level": 0,
                "other_policy": None,
                "sim": SimConfig(),
                "spaces": SpacesConfig(),
                "reward": RewardConfig(),
                "terminate_on_collision": False,
                "screen_width": 900,
                "screen_height": 200,
                "scaling": 4.5,
                "centering_position": [0.3, 0.5],
            }
        )
        return config

    def __init__(self, config: dict[str, Any] | None = None, render_mode: str | None = None):
        self.core: BatchedSim | None = None
        self._driver: Driver | None = None
        self._driver_key: Any = None
        self._last: StepResult | None = None
        super().__init__(config, render_mode)

    # ------------------------------------------------------------------ spaces
    @property
    def sim_config(self) -> SimConfig:
        return _section(self.config["sim"], SimConfig)  # type: ignore[no-any-return]

    @property
    def spaces_config(self) -> SpacesConfig:
        return _section(self.config["spaces"], SpacesConfig)  # type: ignore[no-any-return]

    @property
    def reward_config(self) -> RewardConfig:
        return _section(self.config["reward"], RewardConfig)  # type: ignore[no-any-return]

    def define_spaces(self) -> None:
        """Discrete state ids in, discrete action ids out (no highway-env obs/action types)."""
        self.observation_type = None  # type: ignore[assignment]
        self.action_type = None  # type: ignore[assignment]
        self.observation_space = gym.spaces.Discrete(StateSpace(self.spaces_config).size)
        self.action_space = gym.spaces.Discrete(N_ACTIONS)

    def _other_driver(self) -> Driver:
        pol = self.config["other_policy"]
        key = (
            id(pol) if isinstance(pol, Policy) else pol,
            self.config["other_level"],
            self.spaces_config,
        )
        if self._driver is None or key != self._driver_key:
            if isinstance(pol, (str, os.PathLike)):
                pol = load_policy(Path(pol), spaces=self.spaces_config)
            if pol is None and int(self.config["other_level"]) != 0:
                raise ValueError("other_level > 0 needs other_policy (a level-k policy table)")
            self._driver = driver_for(pol, self.spaces_config)
            self._driver_key = key
        return self._driver

    # ------------------------------------------------------------------ episodes
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[int, dict[str, Any]]:
        """New episode; ``seed`` seeds the core exactly as ``BatchedSim(1, seed=seed)``."""
        gym.Env.reset(self, seed=seed)
        if options and "config" in options:
            self.configure(options["config"])
        self.update_metadata()
        self.define_spaces()
        self.time = self.steps = 0
        self.done = False
        core_seed = seed if seed is not None else int(self.np_random.integers(2**63))
        sim = self.sim_config
        self.core = BatchedSim(
            1,
            drivers=[self._other_driver()],
            assignment=assign(1, sim.n_vehicles, external=[EGO]),
            seed=core_seed,
            sim=sim,
            spaces=self.spaces_config,
            reward=self.reward_config,
        )
        self._last = None
        self._reset()
        obs = int(self.core.observation.states[0, EGO])
        info = self._info(obs, None)
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _reset(self) -> None:
        """Build the highway-env road and one ``Vehicle`` per core vehicle."""
        cfg = self.sim_config
        n_lanes = self.spaces_config.n_lanes
        net = RoadNetwork()
        for i in range(n_lanes):
            lines = (
                LineType.CONTINUOUS_LINE if i == 0 else LineType.STRIPED,
                LineType.CONTINUOUS_LINE if i == n_lanes - 1 else LineType.NONE,
            )
            net.add_lane(
                *_NODES,
                StraightLane(
                    [0.0, i * cfg.lane_width_m],
                    [cfg.road_length_m, i * cfg.lane_width_m],
                    width=cfg.lane_width_m,
                    line_types=lines,
                    speed_limit=cfg.v_max_mps,
                ),
            )
        self.road = Road(
            network=net, np_random=self.np_random, record_history=self.config["show_trajectories"]
        )
        assert self.core is not None
        lanes = net.graph[_NODES[0]][_NODES[1]]
        vehicles = []
        for i in range(cfg.n_vehicles):  # the face, not the hot path
            ln = int(self.core.lane[0, i]) - 1
            veh = Vehicle(
                self.road,
                lanes[ln].position(float(self.core.y[0, i]), 0.0),
                0.0,
                float(self.core.v[0, i]),
            )
            veh.LENGTH = cfg.vehicle_length_m
            vehicles.append(veh)
        vehicles[EGO].color = (50, 200, 0)
        self.road.vehicles = vehicles
        self.controlled_vehicles = [vehicles[EGO]]

    def _sync(self, collided: np.ndarray | None) -> None:
        """Copy the core's positions, lanes and speeds onto the highway-env vehicles."""
        assert self.core is not None and self.road is not None
        lanes = self.road.network.graph[_NODES[0]][_NODES[1]]
        y, v, lane = self.core.y[0], self.core.v[0], self.core.lane[0]
        for i, veh in enumerate(self.road.vehicles):
            ln = int(lane[i]) - 1
            veh.position = lanes[ln].position(float(y[i]), 0.0)
            veh.speed = float(v[i])
            veh.lane_index = (*_NODES, ln)
            veh.lane = lanes[ln]
            veh.crashed = bool(collided[i]) if collided is not None else False

    def step(self, action: Any) -> tuple[int, float, bool, bool, dict[str, Any]]:
        """One decision step of the core with the ego's ``action``."""
        if self.core is None:
            raise RuntimeError("call reset() before step()")
        a = int(action)
        if not 0 <= a < N_ACTIONS:
            raise ValueError(f"action must be in 0..{N_ACTIONS - 1}, got {action!r}")
        res = self.core.step(external=np.array([[a]], dtype=np.int64))
        self._last = res
        self.time += self.sim_config.step_s  # type: ignore[assignment]
        self.steps += 1
        self._sync(res.collided[0])
        obs = int(res.observation.states[0, EGO])
        reward = self._reward(a)
        terminated = self._is_terminated()
        truncated = self._is_truncated()
        info = self._info(obs, a)
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    def _reward(self, action: Any) -> float:
        return 0.0 if self._last is None else float(self._last.reward[0, EGO])

    def _rewards(self, action: Any) -> dict[str, float]:
        if self._last is None:
            return {}
        return self._last.terms.as_dict((0, EGO))

    def _is_terminated(self) -> bool:
        crashed = self._last is not None and bool(self._last.collided[0, EGO])
        return bool(self.config["terminate_on_collision"]) and crashed

    def _is_truncated(self) -> bool:
        return self.steps >= int(self.config["duration"])

    def _info(self, obs: Any, action: Any = None) -> dict[str, Any]:
        """Fresh objects every call: the ego's classes, motion, reward terms."""
        assert self.core is not None
        o = self.core.observation
        last = self._last
        info: dict[str, Any] = {
            "state": int(obs),
            "distance": [int(x) for x in o.distance[0, EGO]],
            "motion": [int(x) for x in o.motion[0, EGO]],
            "lane_position": int(o.lane_position[0, EGO]),
            "lane": int(self.core.lane[0, EGO]),
            "y_m": float(self.core.y[0, EGO]),
            "speed": float(self.core.v[0, EGO]),
            "crashed": bool(last is not None and last.collided[0, EGO]),
            "action": None if action is None else int(action),
            "action_name": None if action is None else ACTION_NAMES[int(action)],
            "rewards": self._rewards(action),
        }
        if last is not None:
            info["observed_action"] = int(last.observed_actions[0, EGO])
            info["blocked"] = bool(last.blocked[0, EGO])
            info["collisions"] = int(last.collided.sum())
        return info

    def render(self) -> np.ndarray | None:
        """Draw with highway-env's renderer (offscreen for ``rgb_array``)."""
        if self.render_mode is not None and getattr(self, "viewer", None) is None:
            from highway_env.envs.common.graphics import EnvViewer

            _headless_video()
            viewer = EnvViewer(self)
            if viewer.offscreen:
                viewer.enabled = True  # drawing on surfaces works with any SDL driver
            self.viewer = viewer
        return super().render()  # type: ignore[no-any-return]
