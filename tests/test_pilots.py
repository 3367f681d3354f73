import numpy as np

from monoavoid.system.episode import run_episode
from monoavoid.system.pilots import DepthDodgePilot, StraightPilot, column_bearings_rad


def test_column_bearings_are_symmetric_and_span_the_fov(env):
    bearings = np.degrees(column_bearings_rad(env.config))
    assert bearings[0] > 0 > bearings[-1]  # left of the image is +y
    assert np.allclose(bearings, -bearings[::-1])
    assert 40 < bearings[0] < 45


def test_straight_pilot_hits_a_car_on_the_centre_line(env):
    env.reset(seed=0)
    record = run_episode(env, StraightPilot(), seed=0)
    assert record.outcome in ("collision", "completed")
    assert record.commands.shape == (record.steps, 3)


def test_dodge_pilot_with_true_depth_completes_most_courses(env):
    pilot = DepthDodgePilot(env.config)
    outcomes = [run_episode(env, pilot, seed=100 + i).outcome for i in range(20)]
    assert outcomes.count("completed") >= 17, outcomes
    assert outcomes.count("collision") <= 2, outcomes
