import numpy as np
import pytest

from monoavoid.sim.pilots import DepthDodgePilot, StraightPilot, column_bearings_rad
from monoavoid.sim.rollout import rollout


def test_column_bearings_are_symmetric_and_span_the_fov(env):
    bearings = np.degrees(column_bearings_rad(env.config))
    assert bearings[0] > 0 > bearings[-1]  # left of the image is +y
    assert np.allclose(bearings, -bearings[::-1])
    assert 40 < bearings[0] < 45


def test_straight_pilot_hits_a_car_on_the_centre_line(env):
    row = rollout(env, StraightPilot(), seed=0, record=True, options={"car_lateral_m": [0, 3.5, -3.5, 3.5, -3.5, 3.5]})
    assert row["outcome"] == "collision" and row["collision_with"].startswith("car0_")
    car = env.layout.cars[0]
    # It stops at the first car's rear bumper (one drone radius short of it), never past it.
    assert car.x_m - car.spec.length_m / 2 - 0.6 < row["final_x_m"] < car.x_m - car.spec.length_m / 2
    assert row["xy"].shape == (row["steps"] + 1, 2) and row["controllers"] == ["nominal"] * row["steps"]
    assert row["last_controller"] == "nominal" and row["shield_steps"] == 0


def test_the_row_says_who_flew_into_the_car_and_shield_steps_count_as_nominal(env):
    class Shielded(StraightPilot):
        controller = "shield"  # as a hybrid whose shield flies every step

    row = rollout(env, Shielded(), seed=0, options={"car_lateral_m": [0, 3.5, -3.5, 3.5, -3.5, 3.5]})
    assert row["outcome"] == "collision" and row["last_controller"] == "shield"
    assert row["nominal_steps"] == row["steps"] and row["contingency_steps"] == 0  # the timeout counts them


def test_straight_pilot_completes_a_clear_centre_line(env):
    row = rollout(env, StraightPilot(), seed=0, options={"car_lateral_m": [3.5, -3.5, 3.5, -3.5, 3.5, -3.5]})
    assert row["outcome"] == "completed" and row["final_x_m"] >= 100


@pytest.mark.slow
def test_dodge_pilot_with_true_depth_completes_most_courses(env):
    pilot = DepthDodgePilot(env.config)
    outcomes = [rollout(env, pilot, seed=100 + i)["outcome"] for i in range(20)]
    assert outcomes.count("completed") >= 17, outcomes
    assert outcomes.count("collision") <= 2, outcomes
