"""Reliability (#21): fail safe in flight. A non-finite depth cell reads as an obstacle at 0 m, never as free space;
non-finite kinematics make a contingency policy stop and hover for that step, never raise mid-flight."""

from __future__ import annotations

import logging
import math

import gymnasium as gym
import numpy as np
import pytest

from monoavoid.contingency.astar import AStarPlanner, Stage, occupancy
from monoavoid.contingency.expert import ImprovedExpert, PaperExpert, choose_side
from monoavoid.contingency.geometry import corridor_blocked, middle_row_depth
from monoavoid.contingency.trigger import CorridorTrigger
from monoavoid.sim.actions import velocity_action
from monoavoid.sim.env import StreetCourseEnv
from monoavoid.sim.pilots import DepthDodgePilot
from monoavoid.sim.wrappers import DepthEstimate, VectorDepthEstimate

from .conftest import CLEAR_CARS
from .synthetic import GEOMETRY, depth_map, obs_for

HOVER = velocity_action(0.0, 0.0, 0.0)
AHEAD = range(6, 10)  # the four columns straight ahead
NON_FINITE = {"nan": float("nan"), "inf": float("inf")}


# ---------------------------------------------------------------------------- non-finite depth = 0 m obstacle
@pytest.mark.parametrize("bad", NON_FINITE.values(), ids=NON_FINITE.keys())
def test_a_non_finite_block_ahead_reads_as_an_obstacle(bad):
    bad_map, near_map, clear_map = depth_map(AHEAD, bad), depth_map(AHEAD, 0.5), depth_map()
    d = middle_row_depth(bad_map)
    assert np.all(np.isfinite(d)) and d[list(AHEAD)].tolist() == [0.0] * 4 and d[0] == 30.0
    assert corridor_blocked(bad_map, GEOMETRY, 0.6, 8.0) and corridor_blocked(near_map, GEOMETRY, 0.6, 8.0)
    trigger = CorridorTrigger()
    assert trigger.probability(obs_for(bad_map), np.zeros(3)) == 1.0 == trigger.probability(obs_for(near_map), np.zeros(3))
    assert occupancy(bad_map).tolist() == occupancy(near_map).tolist() != occupancy(clear_map).tolist()
    for y in (-0.5, 0.0, 0.5):
        assert choose_side(bad_map, y) == choose_side(near_map, y)
    # One NaN row of the three is enough: the middle-row minimum is not poisoned into NaN (which compared far).
    one_row = depth_map(AHEAD, bad, rows=(4,))
    assert corridor_blocked(one_row, GEOMETRY, 0.6, 8.0)


def test_the_improved_expert_does_not_take_a_nan_block_for_a_false_alarm():
    # On a clear map, with pass_on_false_alarm=False, the expert hands back at once (a false alarm); with a NaN
    # block straight ahead it must see the obstacle and stay in charge, as it does for a block at 0.5 m.
    for depth, hands_back in ((depth_map(), True), (depth_map(AHEAD, 0.5), False), (depth_map(AHEAD, np.nan), False)):
        expert = ImprovedExpert(pass_on_false_alarm=False)
        expert.start(obs_for(depth))
        action = expert.act(obs_for(depth))
        assert expert.finished is hands_back
        assert np.all(np.isfinite(action))


@pytest.mark.parametrize("expert_class", [PaperExpert, ImprovedExpert])
def test_an_expert_yawed_over_a_radian_turns_home_instead_of_raising(expert_class):
    depth = depth_map(AHEAD, 6.0)
    expert = expert_class()
    expert.start(obs_for(depth, yaw=1.2))
    for _ in range(3):
        action = expert.act(obs_for(depth, yaw=1.2))  # raised "|yaw rate| <= 1.0 rad/s" before
        assert np.all(np.isfinite(action)) and action[2] < 0  # turning back towards the street's heading


def test_the_astar_planner_does_not_fly_forward_into_a_nan_block():
    planner = AStarPlanner()
    for depth in (depth_map(AHEAD, 0.5), depth_map(AHEAD, np.nan)):
        planner.start(obs_for(depth))
        assert planner.procedure_a(obs_for(depth)).status == "no_path"  # not "no_obstacles" (fly 4 m ahead)


# ------------------------------------------------------------------------------------ the DepthEstimate wrapper
def test_depth_estimate_wrapper_reads_non_finite_cells_as_zero_and_counts_them(caplog):
    def broken(images):  # a NaN block ahead and an inf cell; the rest 12.5 m
        out = np.full((images.shape[0], 9, 16), 12.5, np.float32)
        out[:, 3:6, 6:10] = np.nan
        out[:, 0, 0] = np.inf
        return out

    env = DepthEstimate(StreetCourseEnv(), broken)
    try:
        with caplog.at_level(logging.WARNING, logger="monoavoid.sim.wrappers"):
            obs, _ = env.reset(seed=0)
            estimate = obs["depth_estimate"]
            assert np.all(np.isfinite(estimate)) and env.observation_space.contains(obs)
            assert np.all(estimate[3:6, 6:10] == 0.0) and estimate[0, 0] == 0.0
            assert np.count_nonzero(estimate == 12.5) == 9 * 16 - 13
            assert env.nonfinite_cells == 13
            env.step(velocity_action(3.0))
            assert env.nonfinite_cells == 26
            warnings = [r for r in caplog.records if "non-finite" in r.getMessage()]
            assert len(warnings) == 1  # once per episode, not every step
            env.reset(seed=1)
            assert env.nonfinite_cells == 13  # counted per episode
            assert len([r for r in caplog.records if "non-finite" in r.getMessage()]) == 2
            assert env.total_nonfinite_cells == 39
    finally:
        env.close()


def test_vector_depth_estimate_reads_non_finite_cells_as_zero():
    def broken(images):
        out = np.full((images.shape[0], 9, 16), 7.0, np.float32)
        out[1, 4, 8] = np.nan
        return out

    envs = VectorDepthEstimate(gym.vector.SyncVectorEnv([lambda: StreetCourseEnv(), lambda: StreetCourseEnv()]), broken)
    try:
        obs, _ = envs.reset(seed=[1, 2])
        assert np.all(np.isfinite(obs["depth_estimate"])) and obs["depth_estimate"][1, 4, 8] == 0.0
        assert obs["depth_estimate"][0, 4, 8] == 7.0 and envs.nonfinite_cells == 1
    finally:
        envs.close()


# ------------------------------------------------------------------------------- non-finite kinematics: hover
def _with_bad_kinematics(obs, index, bad):
    kin = obs["kinematics"].copy()
    kin[index] = bad
    return {**obs, "kinematics": kin}


BAD_KINEMATICS = [(0, math.nan), (1, math.nan), (9, math.inf), (15, math.nan)]  # p_y, v_x, yaw, yaw accel


@pytest.mark.parametrize(("index", "bad"), BAD_KINEMATICS)
@pytest.mark.parametrize("make", [PaperExpert, ImprovedExpert], ids=["paper", "improved"])
def test_the_expert_hovers_on_non_finite_kinematics_mid_sidestep(make, index, bad, caplog):
    depth = depth_map(AHEAD, 6.0)
    expert = make()
    expert.start(obs_for(depth, y=0.3))
    y = 0.3
    for _ in range(3):  # a normal start: stopped, decided, sidestepping
        action = expert.act(obs_for(depth, y=y))
        y += float(action[1]) * 3.0 * 0.1
    assert expert.phase.value == "sidestep" and abs(float(action[1])) > 0
    with caplog.at_level(logging.WARNING, logger="monoavoid.contingency"):
        action = expert.act(_with_bad_kinematics(obs_for(depth, y=y), index, bad))
    assert np.array_equal(action, HOVER) and not expert.finished
    assert any("non-finite kinematics" in r.getMessage() for r in caplog.records)
    action = expert.act(obs_for(depth, y=y))  # the next good step carries on sidestepping
    assert expert.phase.value == "sidestep" and abs(float(action[1])) > 0


@pytest.mark.parametrize(("index", "bad"), BAD_KINEMATICS)
def test_the_astar_planner_hovers_on_non_finite_kinematics_mid_path(index, bad, caplog):
    depth = depth_map([7, 8], 5.0)  # a narrow obstacle 5 m ahead: a path round it
    planner = AStarPlanner()
    planner.start(obs_for(depth))
    for _ in range(3):
        action = planner.act(obs_for(depth, vx=0.0))
        if planner.stage is Stage.FOLLOW:
            break
    assert planner.stage is Stage.FOLLOW
    x_before = planner.x_m
    with caplog.at_level(logging.WARNING, logger="monoavoid.contingency"):
        action = planner.act(_with_bad_kinematics(obs_for(depth, vx=1.0), index, bad))
    assert np.array_equal(action, HOVER) and planner.stage is Stage.FOLLOW
    assert math.isfinite(planner.x_m) and planner.x_m - x_before <= 0.1 + 1e-9  # dead reckoning not poisoned
    assert any("non-finite kinematics" in r.getMessage() for r in caplog.records)
    action = planner.act(obs_for(depth, vx=1.0))
    assert np.all(np.isfinite(action)) and not np.array_equal(action, HOVER) and math.isfinite(planner.x_m)


def test_the_dodge_pilot_stops_on_non_finite_input():
    pilot = DepthDodgePilot()
    clear = depth_map()
    assert pilot.act(obs_for(clear))[0] > 0
    kin_bad = _with_bad_kinematics(obs_for(clear), 0, math.nan)
    assert np.array_equal(pilot.act(kin_bad), HOVER) and math.isfinite(pilot.x_m)
    assert np.array_equal(pilot.act(obs_for(depth_map(AHEAD, np.nan))), HOVER)  # an obstacle at 0 m: stop
    assert pilot.act(obs_for(clear))[0] > 0


# ------------------------------------------------------------------------ a one-step glitch in a real episode
def test_a_one_step_all_nan_estimate_mid_flight_is_survived(caplog):
    """The straight pilot guarded by the corridor trigger, with the improved expert, on an estimate that equals
    the true depth except for one all-NaN frame at x ~ 15 m: the glitch is read as an obstacle (one activation, a
    stop), and the episode still completes."""
    from monoavoid.sim.pilots import StraightPilot
    from monoavoid.sim.rollout import rollout
    from monoavoid.system.hybrid import HybridPilot

    class Tap(gym.ObservationWrapper):
        depth = np.zeros((9, 16), np.float32)

        def observation(self, observation):
            self.depth = observation["depth"]
            return observation

    calls = []
    glitch = 50

    def estimator(images):
        calls.append(None)
        return np.full((1, 9, 16), np.nan, np.float32) if len(calls) == glitch else tap.depth[None]

    tap = Tap(StreetCourseEnv())
    env = DepthEstimate(tap, estimator)
    config = tap.unwrapped.config
    pilot = HybridPilot(StraightPilot(), CorridorTrigger(config, depth_key="depth_estimate"),
                        ImprovedExpert(config, depth_key="depth_estimate"))
    try:
        with caplog.at_level(logging.WARNING, logger="monoavoid.sim.wrappers"):
            row = rollout(env, pilot, seed=0, options={"car_lateral_m": CLEAR_CARS})
    finally:
        env.close()
    assert env.nonfinite_cells == 9 * 16
    assert row["outcome"] == "completed"
    assert row["activations"] == 1 and row["contingency_steps"] >= 2
    assert pilot.log.controller[glitch - 2] == "nominal" and pilot.log.controller[glitch - 1] == "contingency"
