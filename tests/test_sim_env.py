"""The highway-env face: gymnasium API, registration, rendering, equality with the core."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import trafficval.sim  # registers the environment
from trafficval.config import RewardConfig, SimConfig, SpacesConfig
from trafficval.policy import uniform_policy
from trafficval.sim import ENV_ID, register_env
from trafficval.sim.core import BatchedSim
from trafficval.sim.drivers import PolicyDriver, assign
from trafficval.spaces import N_ACTIONS, StateSpace

pytest.importorskip("highway_env")


@pytest.fixture
def env():  # type: ignore[no-untyped-def]
    e = gym.make(ENV_ID, render_mode="rgb_array")
    yield e
    e.close()


def test_registered_once_and_idempotent() -> None:
    register_env()
    register_env()
    assert ENV_ID in gym.registry
    assert trafficval.sim.ENV_ID == "trafficval/LevelKHighway-v0"


def test_passes_the_gymnasium_env_checker(env) -> None:  # type: ignore[no-untyped-def]
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped)
    assert env.observation_space == gym.spaces.Discrete(StateSpace(SpacesConfig()).size)
    assert env.action_space == gym.spaces.Discrete(N_ACTIONS)


def test_stepping_the_env_gives_the_core_trajectories(env) -> None:  # type: ignore[no-untyped-def]
    raw = env.unwrapped
    obs, info = env.reset(seed=17)
    core = BatchedSim(1, assignment=assign(1, SimConfig().n_vehicles, external=[0]), seed=17)
    assert obs == core.observation.states[0, 0] and info["state"] == obs
    rng = np.random.default_rng(0)
    for _ in range(25):
        a = int(rng.integers(0, N_ACTIONS))
        obs, reward, terminated, truncated, info = env.step(a)
        res = core.step(external=np.array([[a]]))
        np.testing.assert_array_equal(raw.core.y, core.y)
        np.testing.assert_array_equal(raw.core.v, core.v)
        np.testing.assert_array_equal(raw.core.lane, core.lane)
        assert obs == res.observation.states[0, 0]
        assert reward == pytest.approx(res.reward[0, 0])
        assert info["rewards"]["total"] == pytest.approx(reward)
        assert not terminated and not truncated


def test_highway_env_vehicles_follow_the_core(env) -> None:  # type: ignore[no-untyped-def]
    raw = env.unwrapped
    env.reset(seed=3)
    for _ in range(3):
        env.step(0)
    lanes = raw.road.network.graph["ring-a"]["ring-b"]
    assert len(lanes) == 5 and lanes[0].width == pytest.approx(3.7)
    assert len(raw.road.vehicles) == SimConfig().n_vehicles and raw.vehicle is raw.road.vehicles[0]
    for i, veh in enumerate(raw.road.vehicles):
        assert veh.lane_index[2] == raw.core.lane[0, i] - 1
        assert veh.position[0] == pytest.approx(raw.core.y[0, i])
        assert veh.position[1] == pytest.approx((raw.core.lane[0, i] - 1) * 3.7)
        assert veh.speed == pytest.approx(raw.core.v[0, i])


def test_render_draws_the_scene(env) -> None:  # type: ignore[no-untyped-def]
    env.reset(seed=1)
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    assert img.std() > 5  # not a blank surface


def test_info_reward_terms_and_truncation() -> None:
    e = gym.make(ENV_ID, config={"duration": 3, "sim": SimConfig(n_vehicles=40)})
    e.reset(seed=2)
    rc = RewardConfig()
    w = (rc.w_collision, rc.w_speed, rc.w_distance, rc.w_effort)
    for k in range(3):
        _, r, term, trunc, info = e.step(5)
        t = info["rewards"]
        total = w[0] * t["collision"] + w[1] * t["speed"] + w[2] * t["distance"]
        assert r == pytest.approx(total + w[3] * t["effort"])
        assert t["effort"] == -1.0
        assert len(info["distance"]) == 5 and info["action_name"] == "move_left"
        assert trunc == (k == 2) and not term
    e.close()


def test_other_drivers_from_a_policy_and_level_check() -> None:
    pol = uniform_policy(SpacesConfig())
    e = gym.make(ENV_ID, config={"other_policy": pol, "sim": SimConfig(n_vehicles=30)})
    e.reset(seed=4)
    assert isinstance(e.unwrapped.core.drivers[0], PolicyDriver)
    e.close()
    with pytest.raises(ValueError, match="other_policy"):
        gym.make(ENV_ID, config={"other_level": 2})
