"""The compiled core (trafficval.sim.kernels) against its numpy definition, bit for bit.

tests/support/numpy_sim.py composes the numpy definitions of the step parts (one global
sort, scene.find_neighbours, spaces.observe); the kernels must give identical trajectories,
scenes, collisions and re-placements, including ties and the seam of the ring.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from support.numpy_sim import NumpyBatchedSim

from trafficval.config import SimConfig, SpacesConfig
from trafficval.policy import uniform_policy
from trafficval.sim.core import BatchedSim
from trafficval.sim.drivers import PolicyDriver
from trafficval.sim.level0 import Level0Driver
from trafficval.spaces import Action

STEP_FIELDS = (
    "states", "actions", "observed_actions", "accel_mps2", "reward", "collided", "blocked",
    "clamped", "v_end_mps", "lane_end",
)  # fmt: skip
OBS_FIELDS = ("neighbour", "gap_m", "closing_mps", "distance", "motion", "lane_position", "states")


def assert_same(a: BatchedSim, b: BatchedSim, where: str) -> None:
    for name in ("y", "v", "lane"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=where + name)
    for name in OBS_FIELDS:
        np.testing.assert_array_equal(
            getattr(a.observation, name), getattr(b.observation, name), err_msg=where + name
        )


def pair(n_envs: int, sp: SpacesConfig, sim: SimConfig, seed: int) -> tuple[BatchedSim, ...]:
    drivers = [Level0Driver(sp), PolicyDriver(uniform_policy(sp))]
    asg = np.random.default_rng(seed).integers(0, 2, (n_envs, sim.n_vehicles))
    kw = dict(drivers=drivers, assignment=asg, seed=seed, sim=sim, spaces=sp)
    return BatchedSim(n_envs, **kw), NumpyBatchedSim(n_envs, **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("safe", [False, True])
@pytest.mark.parametrize(
    ("lanes", "vehicles", "lane_position", "own_speed", "min_collisions"),
    [(5, 125, True, False, 50), (3, 40, False, True, 10), (2, 7, True, True, 0)],
)
def test_trajectories_identical(
    lanes: int, vehicles: int, lane_position: bool, own_speed: bool, min_collisions: int,
    safe: bool,
) -> None:
    """Both physics: the chosen accelerations as they are, and with the safety rules
    (trafficval/sim/safety.py), whose refusals and speed caps must then occur."""
    sp = SpacesConfig(n_lanes=lanes, lane_position=lane_position, own_speed=own_speed)
    sim = dataclasses.replace(SimConfig(), n_vehicles=vehicles, safe_following=safe)
    a, b = pair(4, sp, sim, seed=lanes)
    assert_same(a, b, "reset: ")
    collisions = refused = capped = 0
    for t in range(60):
        lane0 = a.lane.copy()
        ra, rb = a.step(), b.step()
        for name in STEP_FIELDS:
            np.testing.assert_array_equal(getattr(ra, name), getattr(rb, name), err_msg=name)
        assert_same(a, b, f"step {t}: ")
        collisions += int(ra.collided.sum())
        target = lane0 + (ra.actions == Action.MOVE_RIGHT) - (ra.actions == Action.MOVE_LEFT)
        on_road = (target != lane0) & (target >= 1) & (target <= lanes)
        refused += int((on_road & ra.blocked).sum())
        longitudinal = ra.actions < Action.MOVE_LEFT
        capped += int((ra.observed_actions != ra.actions)[longitudinal].sum())
    if not safe:
        assert collisions >= min_collisions  # uniform drivers collide: re-placement exercised
    elif vehicles > 7:
        assert refused > 0 and capped > 0


def test_ties_and_seam_identical() -> None:
    """Equal positions (ties broken by row), a vehicle at 0 and one a hair below L."""
    sp = SpacesConfig(n_lanes=3)
    sim = dataclasses.replace(SimConfig(), n_vehicles=8)
    L = sim.road_length_m
    y = np.array([[0.0, 0.0, 10.0, 10.0, L - 1e-9, L - 3e-5, 300.0, 300.00004]])
    v = np.array([[20.0, 21.0, 22.0, 23.0, 24.0, 23.0, 22.0, 21.0]])
    lane = np.array([[1, 2, 1, 2, 3, 2, 2, 2]])
    a, b = pair(1, sp, sim, seed=3)
    a.set_state(y, v, lane)
    b.set_state(y, v, lane)
    assert_same(a, b, "tied scene: ")
    assert (a.observation.neighbour >= 0).sum() > 10
    for _ in range(3):
        a.step()
        b.step()
        assert_same(a, b, "after a step: ")


def test_policy_driver_is_the_inverse_cdf_of_its_table() -> None:
    """The compiled sampler counts cdf[s, j] <= u like the numpy formula, ties included."""
    sp = SpacesConfig()
    rng = np.random.default_rng(8)
    probs = rng.dirichlet(np.ones(7) * 0.3, size=9**5 * 3)
    probs[:5] = np.eye(7)[:5]  # one-hot rows: u never lands past their single action
    from trafficval.policy import Policy

    driver = PolicyDriver(Policy(level=1, probs=probs, visits=np.ones(len(probs)), spaces=sp))
    states = rng.integers(0, len(probs), (6, 125))
    states[0, :5] = np.arange(5)
    got = driver.act(states, np.random.default_rng(3))
    u = np.random.default_rng(3).random(states.shape)
    cdf = np.cumsum(probs, axis=1)
    cdf /= cdf[:, -1:]
    np.testing.assert_array_equal(got, (cdf[states][..., :-1] <= u[..., None]).sum(axis=-1))
    np.testing.assert_array_equal(got[0, :5], np.arange(5))
    with pytest.raises(IndexError):
        driver.act(np.array([len(probs)]), np.random.default_rng(0))


def test_kept_lane_order_is_only_a_hint() -> None:
    """The rows' order kept between steps speeds the sorts up; any order gives the same run."""
    sp = SpacesConfig()
    sim = SimConfig()
    a, b = pair(3, sp, sim, seed=11)
    rng = np.random.default_rng(0)
    for t in range(25):
        b._lane_order[:] = np.array([rng.permutation(sim.n_vehicles) for _ in range(3)])
        ra, rb = a.step(), b.step()
        for name in STEP_FIELDS:
            np.testing.assert_array_equal(getattr(ra, name), getattr(rb, name), err_msg=name)
        assert_same(a, b, f"step {t}: ")


def test_seam_and_tie_scenes_identical() -> None:
    """Many vehicles within a tick (0.1 mm) of each other and of both ends of the ring:
    the compiled scene, which lays out only the ghosts a search can return, gives the
    shared definition's neighbours (find_neighbours with its full ghost copies)."""
    sp = SpacesConfig(n_lanes=3)
    sim = dataclasses.replace(SimConfig(), n_vehicles=30)
    L = sim.road_length_m
    rng = np.random.default_rng(4)
    spots = np.array([0.0, 1e-9, 3e-5, 4.9e-5, 5.1e-5, L - 1e-9, L - 3e-5, L - 5e-5, 7.0])
    a, b = pair(2, sp, sim, seed=5)
    for trial in range(40):
        y = rng.choice(spots, (2, 30)) + rng.choice([0.0, 0.0, 2e-5], (2, 30))
        y = np.where(y >= L, y - L, y)
        v = rng.uniform(sim.v_min_mps, sim.v_max_mps, (2, 30))
        lane = rng.integers(1, 4, (2, 30))
        a.set_state(y, v, lane)
        b.set_state(y, v, lane)
        assert_same(a, b, f"trial {trial}: ")
