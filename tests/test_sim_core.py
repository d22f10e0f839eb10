"""The batched core: kinematics, ring, lane changes, collisions, seeding, drivers, reward."""

from __future__ import annotations

import dataclasses
import itertools
import json

import numpy as np
import pytest

from trafficval.config import (
    PAPER_LEVEL0_RULE,
    QUEUE_LEVEL0_RULE,
    SPEED_LEVEL0_RULE,
    RewardConfig,
    SimConfig,
    SpacesConfig,
    load_config,
)
from trafficval.policy import Policy, load_policy, save_policy, uniform_policy
from trafficval.scene import find_neighbours
from trafficval.sim.core import BatchedSim
from trafficval.sim.drivers import EXTERNAL, PolicyDriver, assign, mixture_assignment
from trafficval.sim.level0 import (
    Level0Driver,
    level0_actions,
    level0_policy,
    level0_probs,
    level0_rule,
    level0_table,
)
from trafficval.sim.motion import advance
from trafficval.sim.reward import EFFORT, effort_table, reward_terms
from trafficval.sim.streams import BatchedGenerator, spawn_generators
from trafficval.spaces import Action, Distance, Motion, Slot, StateSpace, observe

SP = SpacesConfig()
PAPER = SpacesConfig(level0_rule=PAPER_LEVEL0_RULE)  # the rule LEVEL0_EXPECTED spells out
CFG = SimConfig()
VMIN, VMAX, L = CFG.v_min_mps, CFG.v_max_mps, CFG.road_length_m


def small_sim(n: int = 5, n_envs: int = 1, *, literal: bool = False, **kw: object) -> BatchedSim:
    """A ring of ``n`` vehicles; ``literal``: without the safety rules (the paper's physics)."""
    sim = SimConfig(n_vehicles=n, safe_following=not literal)
    return BatchedSim(n_envs, sim=sim, seed=0, **kw)  # type: ignore[arg-type]


def full(sim: BatchedSim, action: int) -> np.ndarray:
    return np.full((sim.n_envs, sim.n_vehicles), action, dtype=np.int64)


# ---------------------------------------------------------------- kinematics
def test_advance_free_motion_is_the_design_kinematics() -> None:
    disp, v = advance(np.array([10.0, 20.0]), np.array([0.5, -2.0]), 1.0, VMIN, VMAX)
    np.testing.assert_allclose(disp, [10.0 + 0.25, 20.0 - 1.0])
    np.testing.assert_allclose(v, [10.5, 18.0])


def test_advance_clamp_accelerates_to_the_bound_then_cruises() -> None:
    v0, a = VMAX - 0.5, 2.0
    t_star = 0.5 / a
    disp, v = advance(v0, a, 1.0, VMIN, VMAX)
    assert v == pytest.approx(VMAX)
    assert disp == pytest.approx(v0 * t_star + a * t_star**2 / 2 + VMAX * (1 - t_star))
    disp, v = advance(VMIN + 1.0, -4.0, 1.0, VMIN, VMAX)  # hard brake to the floor
    assert v == pytest.approx(VMIN)
    assert disp == pytest.approx((VMIN + 1.0) * 0.25 - 2.0 * 0.25**2 + VMIN * 0.75)
    disp, v = advance(VMAX, 1.0, 1.0, VMIN, VMAX)  # already at the bound
    assert (disp, v) == (pytest.approx(VMAX), pytest.approx(VMAX))


def test_advance_frames_lie_on_one_motion() -> None:
    """Position is the integral of the clamped speed at every frame (numerically)."""
    tau = np.linspace(0.0, 1.0, 1001)
    disp, v = advance(VMAX - 1.0, 3.7, tau, VMIN, VMAX)
    np.testing.assert_allclose(np.gradient(disp, tau)[1:-1], v[1:-1], atol=2e-3)
    assert np.all(v <= VMAX) and np.all(np.diff(disp) > 0)


def test_step_applies_sampled_acceleration_with_kinematics() -> None:
    sim = small_sim()
    sim.set_state(
        y=[0.0, 100.0, 200.0, 300.0, 400.0], v=[12.0, 14.0, 16.0, 18.0, 20.0], lane=[1, 2, 3, 4, 5]
    )
    acts = np.array([[0, 1, 2, 3, 4]])
    res = sim.step(acts)
    a = res.accel_mps2
    assert 0.5 <= a[0, 1] <= 2.5 and -2.5 <= a[0, 2] <= -0.5
    assert a[0, 3] >= 3.5 and a[0, 4] <= -3.5
    np.testing.assert_allclose(sim.v, res.v_mps + a)
    np.testing.assert_allclose(sim.y, res.y_m + res.v_mps + a / 2)
    np.testing.assert_array_equal(sim.lane, res.lane)
    assert not res.clamped.any() and not res.collided.any()
    np.testing.assert_array_equal(res.observed_actions, acts)


def test_clamped_step_is_flagged_and_classified_from_the_realised_motion() -> None:
    sim = small_sim()
    sim.set_state(y=[0.0, 100.0, 200.0, 300.0, 400.0], v=VMAX, lane=[1, 2, 3, 4, 5])
    res = sim.step(full(sim, Action.ACCELERATE))
    assert res.clamped.all()
    np.testing.assert_allclose(sim.v, VMAX)
    np.testing.assert_allclose(sim.y, np.mod(res.y_m + VMAX, L))
    assert (res.observed_actions == Action.MAINTAIN).all()


# ---------------------------------------------------------------- ring
def test_ring_wraps_positions_and_neighbours_across_the_seam() -> None:
    sim = small_sim(n=2)
    obs = sim.set_state(y=[595.0, 5.0], v=[20.0, 15.0], lane=[3, 3])
    assert obs.gap_m[0, 0, Slot.FRONT] == pytest.approx(10.0)
    assert obs.front_distance[0, 0] == Distance.CLOSE
    assert obs.motion[0, 0, Slot.FRONT] == Motion.APPROACHING
    assert obs.front[0, 0] == 1 and obs.front[0, 1] == 0  # the leader sees the follower ahead
    sim.set_state(y=[590.0, 300.0], v=[20.0, 15.0], lane=[1, 5])
    sim.step(full(sim, Action.MAINTAIN))
    assert 0.0 <= sim.y[0, 0] < 20.0  # crossed the seam
    assert sim.y[0, 0] == pytest.approx(np.mod(590.0 + 20.0, L), abs=0.2)


# ---------------------------------------------------------------- lane changes
def test_lane_change_keeps_speed_and_moves_one_lane() -> None:
    sim = small_sim(n=2)
    sim.set_state(y=[0.0, 300.0], v=[15.0, 15.0], lane=[2, 4])
    res = sim.step(np.array([[Action.MOVE_LEFT, Action.MOVE_RIGHT]]))
    np.testing.assert_array_equal(sim.lane, [[1, 5]])
    np.testing.assert_allclose(sim.v, 15.0)
    np.testing.assert_allclose(sim.y, [[15.0, 315.0]])
    np.testing.assert_array_equal(res.observed_actions, [[Action.MOVE_LEFT, Action.MOVE_RIGHT]])
    assert not res.blocked.any()


def test_lane_change_off_the_road_does_nothing_but_costs_effort() -> None:
    sim = small_sim(n=2)
    sim.set_state(y=[0.0, 300.0], v=[15.0, 15.0], lane=[1, 5])
    res = sim.step(np.array([[Action.MOVE_LEFT, Action.MOVE_RIGHT]]))
    np.testing.assert_array_equal(sim.lane, [[1, 5]])
    assert res.blocked.all()
    np.testing.assert_array_equal(res.observed_actions, Action.MAINTAIN)
    np.testing.assert_allclose(res.terms.effort, -1.0)


# ---------------------------------------------------------------- collisions
def test_overlap_at_the_end_of_the_step_is_a_collision() -> None:
    sim = small_sim(n=3)
    sim.set_state(y=[100.0, 106.0, 300.0], v=[20.0, 15.0, 15.0], lane=[2, 2, 2])
    res = sim.step(full(sim, Action.MAINTAIN))
    np.testing.assert_array_equal(res.collided, [[True, True, False]])
    np.testing.assert_allclose(res.terms.collision, [[-1.0, -1.0, 0.0]])


def test_pass_through_within_the_step_is_a_collision_even_across_the_seam() -> None:
    sim = small_sim(n=4)
    # 0 passes 1 in lane 1 (ends 10 m ahead, no overlap); 2 passes 3 across the seam
    sim.set_state(y=[100.0, 102.0, 595.0, 597.0], v=[24.0, VMIN, 24.0, VMIN], lane=[1, 1, 4, 4])
    res = sim.step(full(sim, Action.MAINTAIN))
    end_gap = (res.y_m[0, 0] + 24.0) - (res.y_m[0, 1] + VMIN)
    assert end_gap > CFG.vehicle_length_m
    assert res.collided.all()


def test_lane_change_into_a_vehicle_collides_and_neighbours_do_not() -> None:
    """The collision test itself: the literal physics (no safety rule refuses the move)."""
    sim = small_sim(n=4, literal=True)
    sim.set_state(y=[100.0, 101.0, 300.0, 330.0], v=15.0, lane=[2, 3, 2, 3])
    res = sim.step(np.array([[Action.MOVE_RIGHT, 0, Action.MOVE_RIGHT, 0]]))
    np.testing.assert_array_equal(res.collided, [[True, True, False, False]])


def _brute_force_collisions(res, sim: BatchedSim) -> np.ndarray:  # type: ignore[no-untyped-def]
    disp, _ = advance(res.v_mps, res.accel_mps2, sim.sim.step_s, VMIN, VMAX)
    y1 = np.mod(res.y_m + disp, L)
    out = np.zeros(res.y_m.shape, dtype=bool)
    for b in range(sim.n_envs):
        for i, j in itertools.combinations(range(sim.n_vehicles), 2):
            if res.lane_end[b, i] != res.lane_end[b, j]:
                continue
            d1w = np.mod(y1[b, i] - y1[b, j] + L / 2, L) - L / 2
            d0 = np.mod(res.y_m[b, i] - res.y_m[b, j] + L / 2, L) - L / 2
            d1 = d0 + disp[b, i] - disp[b, j]
            if abs(d1w) < sim.sim.vehicle_length_m or d0 * d1 < 0:
                out[b, [i, j]] = True
    return out


def test_collision_test_matches_brute_force_on_dense_random_scenes() -> None:
    rng = np.random.default_rng(7)
    sim = BatchedSim(3, sim=SimConfig(n_vehicles=60), seed=1)
    n_hits = 0
    for _ in range(15):
        sim.set_state(
            y=rng.uniform(0, L, (3, 60)),
            v=rng.uniform(VMIN, VMAX, (3, 60)),
            lane=rng.integers(1, 6, (3, 60)),
        )
        res = sim.step(rng.integers(0, 7, (3, 60)))
        expected = _brute_force_collisions(res, sim)
        np.testing.assert_array_equal(res.collided, expected)
        n_hits += int(expected.sum())
    assert n_hits > 50  # the scenes did exercise collisions


def test_colliders_are_replaced_without_overlap_at_the_mean_speed() -> None:
    sim = small_sim(n=40, literal=True)  # uniform actions collide only without the safety rules
    rng = np.random.default_rng(3)
    for _ in range(20):
        res = sim.step(rng.integers(0, 7, (1, 40)))
        if res.collided.any():
            vbar = res.v_end_mps.mean()
            np.testing.assert_allclose(sim.v[res.collided], vbar)
            for ln in range(1, 6):
                ys = np.sort(sim.y[0][sim.lane[0] == ln])
                if ys.size > 1:
                    gaps = np.diff(np.append(ys, ys[0] + L))
                    assert gaps.min() >= CFG.vehicle_length_m - 1e-9
            return
    pytest.fail("no collision happened")


# ---------------------------------------------------------------- placement, seeding
def test_initial_placement_is_balanced_without_overlaps() -> None:
    sim = BatchedSim(4, seed=11)
    counts = np.stack([np.bincount(sim.lane[b], minlength=6)[1:] for b in range(4)])
    n = SimConfig().n_vehicles
    assert counts.max() - counts.min() <= 1 and (counts.sum(axis=1) == n).all()
    for b, ln in itertools.product(range(4), range(1, 6)):
        ys = np.sort(sim.y[b][sim.lane[b] == ln])
        assert np.diff(np.append(ys, ys[0] + L)).min() >= 2 * CFG.vehicle_length_m - 1e-9
    assert VMIN <= sim.v.min() and sim.v.max() <= VMAX
    assert abs(sim.v.mean() - CFG.v_init_mean_mps) < 0.5


def _run(n_envs: int, seed: int, steps: int = 15) -> list[np.ndarray]:
    sim = BatchedSim(n_envs, seed=seed, drivers=[PolicyDriver(uniform_policy(SP))])
    out = []
    for _ in range(steps):
        r = sim.step()
        out.append(np.stack([sim.y, sim.v, sim.lane, r.actions, r.reward]))
    return out


def test_same_seed_same_run_and_env_b_does_not_depend_on_b() -> None:
    a, b = _run(3, 42), _run(3, 42)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    wide = _run(5, 42)
    for x, y in zip(a, wide, strict=True):
        np.testing.assert_array_equal(x[:, :3], y[:, :3])
    other = _run(3, 43)
    assert not np.array_equal(a[-1], other[-1])


def test_batched_generator_rows_are_the_generators_own_streams() -> None:
    """Row b of a kind is the sequence of env b's child stream of that kind, however the
    takes are cut and interleaved; ragged takes keep every env's own sequence."""
    bg = BatchedGenerator(spawn_generators(5, 3))
    normals = [bg.standard_normal((3, 4)), bg.standard_normal((3, 10, 2))]
    uniforms = [bg.uniform(1.0, 2.0, (3, 4)), bg.random((3,)), bg.random((3, 20))]
    ragged = bg.random_ragged([0, 30, 2])  # env 1 refills alone
    after = bg.random((3, 3))
    # the parent generator's own stream is untouched by the children
    parent = spawn_generators(5, 3)[2]
    first = parent.random(4)
    kid_u, kid_n = spawn_generators(5, 3)[2].spawn(2)
    np.testing.assert_array_equal(bg.generators[2].random(4), first)
    seq_n = kid_n.standard_normal(24)
    np.testing.assert_array_equal(normals[0][2], seq_n[:4])
    np.testing.assert_array_equal(normals[1][2].ravel(), seq_n[4:24])
    seq_u = kid_u.random(30)
    np.testing.assert_array_equal(uniforms[0][2], 1.0 + (2.0 - 1.0) * seq_u[:4])
    assert uniforms[1][2] == seq_u[4]
    np.testing.assert_array_equal(uniforms[2][2], seq_u[5:25])
    np.testing.assert_array_equal(ragged[2], seq_u[25:27])
    np.testing.assert_array_equal(after[2], seq_u[27:30])
    kid_u1 = spawn_generators(5, 3)[1].spawn(2)[0]
    seq_u1 = kid_u1.random(58)
    np.testing.assert_array_equal(ragged[1], seq_u1[25:55])
    np.testing.assert_array_equal(after[1], seq_u1[55:58])
    assert ragged[0].size == 0
    with pytest.raises(ValueError):
        bg.random((2, 4))
    with pytest.raises(ValueError):
        bg.random_ragged([1, -1, 0])


def test_compiled_draws_continue_the_same_streams() -> None:
    """The kernel's typed lists are the children themselves: numba's draws take the
    next values of numpy's sequences (same algorithms), and numpy's continue after."""
    import numba

    @numba.njit
    def draw(gens: object, b: int, n: int, normal: bool) -> np.ndarray:
        out = np.empty(n)
        for i in range(n):
            out[i] = gens[b].standard_normal() if normal else gens[b].random()  # type: ignore[index]
        return out

    bg = BatchedGenerator(spawn_generators(8, 2))
    streams = bg.compiled  # env b's normals at b, its uniforms at B + b
    first_u, first_n = bg.random((2, 3)), bg.standard_normal((2, 2))
    mid_u, mid_n = draw(streams, 2 + 1, 1000, False), draw(streams, 1, 1000, True)
    last_u, last_n = bg.random((2, 4)), bg.standard_normal((2, 5))
    kid_u, kid_n = spawn_generators(8, 2)[1].spawn(2)
    seq_u, seq_n = kid_u.random(1007), kid_n.standard_normal(1007)
    np.testing.assert_array_equal(np.concatenate([first_u[1], mid_u, last_u[1]]), seq_u)
    np.testing.assert_array_equal(np.concatenate([first_n[1], mid_n, last_n[1]]), seq_n)
    # env 0 was not drawn from by the kernel
    np.testing.assert_array_equal(
        np.concatenate([first_u[0], last_u[0]]), spawn_generators(8, 2)[0].spawn(2)[0].random(7)
    )


def test_sorted_rows_give_the_shared_neighbour_search_results() -> None:
    """The core feeds find_neighbours pre-sorted rows: same scene as unsorted input."""
    rng = np.random.default_rng(5)
    sim = BatchedSim(4, seed=2, sim=SimConfig(n_vehicles=125))
    y, v, ln = (
        rng.uniform(0, L, (4, 125)),
        rng.uniform(VMIN, VMAX, (4, 125)),
        rng.integers(1, 6, (4, 125)),
    )
    obs = sim.set_state(y, v, ln)
    g = np.repeat(np.arange(4), 125)
    nb = find_neighbours(g, ln.ravel(), y.ravel(), v.ravel(), ring_length_m=L)
    d, m, _, st = observe(nb.gap_m, nb.closing_mps, ln.ravel(), SP, speed_mps=v.ravel())
    np.testing.assert_array_equal(obs.states.ravel(), st)
    np.testing.assert_array_equal(obs.distance.reshape(-1, 5), d)
    np.testing.assert_array_equal(obs.motion.reshape(-1, 5), m)
    np.testing.assert_array_equal(obs.gap_m.reshape(-1, 5), nb.gap_m)
    np.testing.assert_array_equal(obs.closing_mps.reshape(-1, 5), nb.closing_mps)
    front = np.where(nb.index[:, 0] >= 0, nb.index[:, 0] % 125, -1)
    np.testing.assert_array_equal(obs.front.ravel(), front)


# ---------------------------------------------------------------- drivers, assignment
def test_external_vehicles_take_the_callers_actions() -> None:
    asg = assign(2, 30, external=[0])
    sim = BatchedSim(2, sim=SimConfig(n_vehicles=30), assignment=asg, seed=3)
    with pytest.raises(ValueError, match="external"):
        sim.step()
    res = sim.step(external=np.array([[Action.HARD_DECELERATE], [Action.ACCELERATE]]))
    np.testing.assert_array_equal(res.actions[:, 0], [Action.HARD_DECELERATE, Action.ACCELERATE])
    np.testing.assert_array_equal(res.actions[:, 1:], level0_actions(res.states[:, 1:], SP))
    assert (sim.levels[:, 0] == -1).all() and (sim.levels[:, 1:] == 0).all()
    assert (sim.assignment[:, 0] == EXTERNAL).all()


def test_mixture_assignment_has_exact_counts() -> None:
    asg = mixture_assignment(3, 125, [0.5, 0.3, 0.2], np.random.default_rng(0), external=[0])
    for b in range(3):
        assert (asg[b, 0] == EXTERNAL) and sorted(np.bincount(asg[b, 1:])) == [25, 37, 62]
    assert not np.array_equal(asg[0], asg[1])


def test_policy_driver_samples_the_table() -> None:
    size = StateSpace(SP).size
    probs = np.zeros((size, 7))
    probs[:, Action.MAINTAIN] = 1.0
    probs[7, :] = [0.1, 0.0, 0.2, 0.0, 0.3, 0.0, 0.4]
    pol = Policy(level=2, probs=probs, visits=np.zeros(size, np.int64), spaces=SP)
    drv = PolicyDriver(pol)
    rng = np.random.default_rng(0)
    acts = drv.act(np.full(200_000, 7), rng)
    freq = np.bincount(acts, minlength=7) / acts.size
    np.testing.assert_allclose(freq, probs[7], atol=0.005)
    assert drv.act(np.arange(7).reshape(1, 7), rng).tolist() == [[0] * 7]
    assert drv.level == 2


# ---------------------------------------------------------------- level-0
LEVEL0_EXPECTED = {
    (Distance.CLOSE, Motion.APPROACHING): Action.HARD_DECELERATE,
    (Distance.NOMINAL, Motion.APPROACHING): Action.DECELERATE,
    (Distance.CLOSE, Motion.STABLE): Action.DECELERATE,
    (Distance.NOMINAL, Motion.DISTANCING): Action.ACCELERATE,
    (Distance.FAR, Motion.APPROACHING): Action.ACCELERATE,
    (Distance.FAR, Motion.STABLE): Action.ACCELERATE,
    (Distance.FAR, Motion.DISTANCING): Action.ACCELERATE,
    (Distance.NOMINAL, Motion.STABLE): Action.MAINTAIN,
    (Distance.CLOSE, Motion.DISTANCING): Action.MAINTAIN,
}


@pytest.mark.parametrize(("front", "expected"), list(LEVEL0_EXPECTED.items()))
def test_level0_rule_on_every_front_class(front: tuple[int, int], expected: int) -> None:
    assert level0_rule(front[0], front[1]).item() == expected


def test_level0_over_all_states_depends_on_the_front_slot_only() -> None:
    space = StateSpace(SP)
    s = np.arange(space.size)
    d, m, _ = space.decode(s)
    acts = level0_actions(s, PAPER)
    want = np.array(
        [LEVEL0_EXPECTED[(Distance(a), Motion(b))] for a, b in zip(d[:, 0], m[:, 0], strict=True)]
    )
    np.testing.assert_array_equal(acts, want)
    probs = level0_probs(PAPER)
    np.testing.assert_array_equal(probs.argmax(axis=1), acts)
    assert np.all(probs.sum(axis=1) == 1.0)
    np.testing.assert_array_equal(Level0Driver(PAPER).act(s[:100], None), acts[:100])


def test_level0_policy_is_a_valid_policy_file(tmp_path) -> None:  # type: ignore[no-untyped-def]
    pol = load_policy(save_policy(level0_policy(SP), tmp_path / "level-0"), spaces=SP)
    assert pol.level == 0 and pol.label == "level-0"
    rng = np.random.default_rng(1)
    s = rng.integers(0, StateSpace(SP).size, 500)
    np.testing.assert_array_equal(PolicyDriver(pol).act(s, rng), level0_actions(s, SP))


def test_the_queue_rule_differs_from_the_papers_in_one_class(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """spaces.level0_rule is followed; the queue rule differs in distancing & close only."""
    space = StateSpace(SP)
    s = np.arange(space.size)
    d, m, _ = space.decode(s)
    assert SP.level0_rule == SPEED_LEVEL0_RULE  # the default
    # a rule written in TOML (a list) is the same config, hashable, as the tuple
    cfg, _ = load_config(
        overrides=[f"spaces.level0_rule={list(QUEUE_LEVEL0_RULE)!r}".replace("'", '"')]
    )
    assert cfg.spaces.level0_rule == QUEUE_LEVEL0_RULE and hash(cfg.spaces)
    changed = level0_actions(s, cfg.spaces) != level0_actions(s, PAPER)
    queue = (d[:, Slot.FRONT] == Distance.CLOSE) & (m[:, Slot.FRONT] == Motion.DISTANCING)
    np.testing.assert_array_equal(changed, queue)
    assert np.all(level0_actions(s[queue], cfg.spaces) == Action.ACCELERATE)
    assert np.all(Level0Driver(cfg.spaces).act(s[queue], None) == Action.ACCELERATE)
    # a policy file from before the setting was trained against the paper's rule
    path = save_policy(level0_policy(PAPER), tmp_path / "level-0")
    meta = json.loads(path.with_suffix(".json").read_text())
    del meta["spaces"]["level0_rule"]
    path.with_suffix(".json").write_text(json.dumps(meta))
    assert load_policy(path).spaces.level0_rule == PAPER_LEVEL0_RULE


def test_the_speed_rule_conditions_on_the_own_speed_class() -> None:
    """27 actions: one 9-action rule per own-speed class, medium is the paper's."""
    sp = SpacesConfig(own_speed=True, level0_rule=SPEED_LEVEL0_RULE)
    space = StateSpace(sp)
    s = np.arange(space.size)
    d, m, _ = space.decode(s)
    speed = space.decode_speed(s)
    acts = level0_actions(s, sp)
    front = d[:, Slot.FRONT] * 3 + m[:, Slot.FRONT]
    for k in range(3):  # slow, medium, fast
        want = np.array([Action[a.upper()] for a in SPEED_LEVEL0_RULE[9 * k : 9 * k + 9]])
        np.testing.assert_array_equal(acts[speed == k], want[front[speed == k]])
    medium = speed == 1
    paper = np.array([LEVEL0_EXPECTED[(Distance(a // 3), Motion(a % 3))] for a in range(9)])
    np.testing.assert_array_equal(acts[medium], paper[front[medium]])
    # slow on a nominal, stable gap closes it; fast on a free road cruises
    stable_nominal = (d[:, Slot.FRONT] == Distance.NOMINAL) & (m[:, Slot.FRONT] == Motion.STABLE)
    assert np.all(acts[stable_nominal & (speed == 0)] == Action.ACCELERATE)
    assert np.all(acts[(d[:, Slot.FRONT] == Distance.FAR) & (speed == 2)] == Action.MAINTAIN)
    np.testing.assert_array_equal(level0_probs(sp).argmax(axis=1), acts)
    with pytest.raises(ValueError, match="needs the own-speed classes"):
        level0_rule(0, 0, SPEED_LEVEL0_RULE)
    # without the own-speed class every state is "medium": the paper's rule
    blind = SpacesConfig(own_speed=False, level0_rule=SPEED_LEVEL0_RULE)
    paper_blind = SpacesConfig(own_speed=False, level0_rule=PAPER_LEVEL0_RULE)
    np.testing.assert_array_equal(level0_table(blind), level0_table(paper_blind))
    # by name in a settings file or override
    cfg, _ = load_config(overrides=["spaces.own_speed=true", "spaces.level0_rule=speed"])
    assert cfg.spaces == sp
    with pytest.raises(ValueError, match=r"unknown rule 'idm'.*'paper', 'queue', 'speed'"):
        load_config(overrides=["spaces.level0_rule=idm"])


@pytest.mark.parametrize(
    ("rule", "message"),
    [(PAPER_LEVEL0_RULE[:8], "needs 9 actions"),
     (("move_left", *PAPER_LEVEL0_RULE[1:]), r"unknown action\(s\) \['move_left'\]"),
     (("brake", *PAPER_LEVEL0_RULE[1:]), "unknown action")],
)  # fmt: skip
def test_a_bad_level0_rule_is_refused(rule: tuple[str, ...], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        SpacesConfig(level0_rule=rule)


# ---------------------------------------------------------------- reward
def test_reward_terms_by_construction() -> None:
    cfg = RewardConfig(w_speed=1.0, w_distance=4.0, desired_speed_mps=0.0, hard_effort=0.5)
    t = reward_terms(
        collided=np.array([True, False, False, False]),
        v_mps=np.array([10.0, 20.0, 15.0, 15.0]),
        v_mean_mps=np.array(15.0),
        front_distance=np.array([Distance.CLOSE, Distance.NOMINAL, Distance.FAR, Distance.FAR]),
        actions=np.array(
            [Action.MAINTAIN, Action.ACCELERATE, Action.HARD_DECELERATE, Action.MOVE_LEFT]
        ),
        config=cfg,
    )
    np.testing.assert_array_equal(t.collision, [-1, 0, 0, 0])
    np.testing.assert_allclose(t.speed, [-1 / 3, -1 / 3, 0, 0])
    np.testing.assert_array_equal(t.distance, [-1, 0, 1, 1])
    np.testing.assert_array_equal(t.effort, [0, -0.25, -0.5, -1])
    np.testing.assert_allclose(
        t.total, 1000 * t.collision + t.speed + 4 * t.distance + 10 * t.effort
    )
    assert EFFORT.tolist() == [0, -0.25, -0.25, -0.5, -0.5, -1, -1]


def test_the_hard_actions_effort_is_a_setting_in_both_paths() -> None:
    """reward.hard_effort replaces DESIGN.md's 0.5 for hard actions, numpy and compiled."""
    cfg = dataclasses.replace(RewardConfig(), hard_effort=1.5, desired_speed_mps=0.0)
    assert effort_table(cfg).tolist() == [0, -0.25, -0.25, -1.5, -1.5, -1, -1]
    assert effort_table().tolist() == EFFORT.tolist()
    sim = BatchedSim(2, seed=4, drivers=[PolicyDriver(uniform_policy(SP))], reward=cfg)
    hard = 0
    for _ in range(3):
        res = sim.step()
        np.testing.assert_array_equal(res.terms.effort, effort_table(cfg)[res.actions])
        mine = reward_terms(res.collided, res.v_end_mps, res.v_end_mps.mean(1, keepdims=True),
                            res.observation.front_distance, res.actions, cfg)  # fmt: skip
        np.testing.assert_allclose(res.terms.effort, mine.effort)
        hard += int(np.isin(res.actions, [Action.HARD_ACCELERATE, Action.HARD_DECELERATE]).sum())
    assert hard > 0
    with pytest.raises(ValueError, match="hard_effort"):
        RewardConfig(hard_effort=-1.0)


def test_reward_speed_term_against_a_desired_speed() -> None:
    """desired_speed_mps > 0 replaces the traffic's mean as the reference of S: a jam in
    which everyone crawls alike costs every driver, which the relative term never makes."""
    cfg = dataclasses.replace(RewardConfig(), desired_speed_mps=20.0)
    v = np.array([[5.0, 5.0, 20.0, 24.0]])
    t = reward_terms(collided=np.zeros((1, 4), bool), v_mps=v, v_mean_mps=np.array([[5.0]]),
                     front_distance=np.full((1, 4), Distance.NOMINAL),
                     actions=np.zeros((1, 4), np.int64), config=cfg)  # fmt: skip
    np.testing.assert_allclose(t.speed, [[-0.75, -0.75, 0.0, -0.2]])
    relative = reward_terms(collided=np.zeros((1, 4), bool), v_mps=v,
                            v_mean_mps=np.array([[5.0]]),
                            front_distance=np.full((1, 4), Distance.NOMINAL),
                            actions=np.zeros((1, 4), np.int64),
                            config=dataclasses.replace(cfg, desired_speed_mps=0.0))  # fmt: skip
    np.testing.assert_allclose(relative.speed, [[0.0, 0.0, -3.0, -3.8]])
    sim = BatchedSim(2, seed=9, drivers=[PolicyDriver(uniform_policy(SP))], reward=cfg)
    for _ in range(3):
        res = sim.step()
        np.testing.assert_allclose(res.terms.speed, -np.abs(res.v_end_mps - 20.0) / 20.0)


def test_step_reward_uses_the_state_after_the_step_and_the_env_mean_speed() -> None:
    relative = dataclasses.replace(RewardConfig(), desired_speed_mps=0.0)  # the paper's S
    sim = BatchedSim(2, seed=9, drivers=[PolicyDriver(uniform_policy(SP))], reward=relative)
    for _ in range(3):
        res = sim.step()
        vbar = res.v_end_mps.mean(axis=1, keepdims=True)
        np.testing.assert_allclose(res.terms.speed, -np.abs(res.v_end_mps - vbar) / vbar)
        np.testing.assert_array_equal(res.terms.distance, res.observation.front_distance - 1)
        np.testing.assert_array_equal(res.terms.effort, effort_table(relative)[res.actions])
        np.testing.assert_array_equal(res.terms.collision, -res.collided.astype(float))
        np.testing.assert_array_equal(res.observation.states, sim.observation.states)


def _lane_gaps(ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ys = np.sort(ys)
    if ys.size == 0:
        return np.array([0.0]), np.array([L])
    return ys, np.diff(np.append(ys, ys[0] + L))


def test_colliders_go_to_the_middle_of_the_largest_gap_of_their_lane() -> None:
    """Each collider (in vehicle order) halves the largest gap of its lane, or the env's."""
    rng = np.random.default_rng(4)
    sim = small_sim(n=60)
    checked = 0
    for _ in range(10):
        sim.set_state(
            y=rng.uniform(0, L, (1, 60)),
            v=rng.uniform(VMIN, VMAX, (1, 60)),
            lane=rng.integers(1, 6, (1, 60)),
        )
        res = sim.step(rng.integers(0, 7, (1, 60)))
        placed = ~res.collided[0]
        for i in np.flatnonzero(res.collided[0]):
            per_lane = {
                ln: _lane_gaps(sim.y[0, placed & (sim.lane[0] == ln)]) for ln in range(1, 6)
            }
            rear, gaps = per_lane[int(sim.lane[0, i])]
            k = int(np.argmin(np.abs(np.mod(rear + gaps / 2, L) - sim.y[0, i])))
            assert np.mod(rear[k] + gaps[k] / 2, L) == pytest.approx(sim.y[0, i], abs=1e-9)
            env_max = max(g.max() for _, g in per_lane.values())
            assert gaps[k] == pytest.approx(gaps.max()) or gaps[k] == pytest.approx(env_max)
            if gaps[k] < env_max - 1e-9:
                assert gaps[k] >= 2 * CFG.vehicle_length_m
            assert sim.v[0, i] == pytest.approx(res.v_end_mps.mean())
            placed[i] = True
            checked += 1
    assert checked > 20


def test_spread_columns_covers_every_lane() -> None:
    """Training's learners (columns 0..7) start on every lane, far apart within one."""
    config = load_config()[0]  # the default ring: 5 lanes, 8 learners
    sim = BatchedSim.from_config(config, 4, seed=3)
    before = sorted(zip(sim.y[0], sim.lane[0], strict=True))
    sim.spread_columns(8)
    assert sorted(zip(sim.y[0], sim.lane[0], strict=True)) == before  # a permutation
    for b in range(4):
        lanes = sim.lane[b, :8]
        assert set(lanes.tolist()) == {1, 2, 3, 4, 5}
        for ln in set(lanes.tolist()):  # learners in one lane are far apart
            y = np.sort(sim.y[b, :8][lanes == ln])
            gaps = np.diff(np.concatenate([y, y[:1] + config.sim.road_length_m]))
            assert len(y) == 1 or gaps.min() > 60.0


def test_step_views_name_every_row_of_the_blocks_once() -> None:
    """The one row-to-field map (layout.flat_views): no two fields share memory, every
    row of every block is some field, and the compiled map is the Python one."""
    from trafficval.sim.layout import StepBuffers, empty_blocks, flat_views, step_views

    blocks = empty_blocks(2, 7)
    views = flat_views.py_func(blocks)
    assert len(views) == len(StepBuffers._fields) + 7
    cells = sum(b.size for b in blocks)
    assert sum(v.size for v in views) == cells
    for k, a in enumerate(views):
        for b in views[k + 1 :]:
            assert not np.shares_memory(a, b)
    for block in blocks:
        block[...] = 0
    for k, v in enumerate(views):  # write the field's index, read it back through names
        v[...] = k + 1
    out, scene = step_views(blocks)
    assert int(out.actions[0, 0]) == 1 and float(out.total[1, 6]) == len(StepBuffers._fields)
    assert int(scene.neighbour[1, 6, 4]) == len(views)
    assert all((block != 0).all() for block in blocks)
