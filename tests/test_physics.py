import pytest

from monoavoid.sim.actions import velocity_action
from monoavoid.sim.env import StreetCourseEnv
from tests.conftest import CLEAR_CARS


def test_tracks_forward_speed_and_holds_altitude(env):
    env.reset(seed=0, options={"car_lateral_m": CLEAR_CARS})
    speeds, heights = [], []
    for _ in range(30):
        obs, _, terminated, _, info = env.step(velocity_action(3.0, 0.0, 0.0))
        assert not terminated
        speeds.append(float(obs["kinematics"][1]))
        heights.append(info["z_m"])
    assert all(abs(v - 3.0) <= 0.2 for v in speeds[10:]), speeds  # within 0.2 m/s after 1 s
    assert all(abs(z - 0.75) <= 0.1 for z in heights), heights


def test_lateral_command_and_yaw_rate(env):
    env.reset(seed=0, options={"car_lateral_m": CLEAR_CARS})
    for _ in range(20):
        obs, *_ = env.step(velocity_action(0.0, 1.0, 0.0))
    assert obs["kinematics"][2] == pytest.approx(1.0, abs=0.1)  # v_y
    env.reset(seed=0, options={"car_lateral_m": CLEAR_CARS})
    for _ in range(10):
        obs, _, _, _, info = env.step(velocity_action(0.0, 0.0, 0.5))
    assert info["yaw_rad"] == pytest.approx(0.5, abs=0.1)  # 1 s at 0.5 rad/s


def test_flying_into_a_car_collides_where_the_geometry_says(env):
    _obs, _ = env.reset(seed=2, options={"car_lateral_m": [0.0, 3.5, -3.5, 3.5, -3.5, 3.5], "car_yaw_deg": [0.0] * 6})
    car = env.layout.cars[0]
    expected_x = car.x_m - car.spec.length_m / 2 - env.config.drone.collision_radius_m
    for _ in range(200):
        _, reward, terminated, truncated, info = env.step(velocity_action(3.0, 0.0, 0.0))
        if terminated or truncated:
            break
    assert info["outcome"] == "collision"
    assert info["collision_with"].startswith("car0_")
    assert reward == -env.config.collision_penalty
    assert info["x_m"] == pytest.approx(expected_x, abs=0.3)


def test_course_with_cars_moved_aside_completes(env):
    env.reset(seed=3, options={"car_lateral_m": CLEAR_CARS, "car_yaw_deg": [0.0] * 6})
    total = 0.0
    for _ in range(400):
        _, reward, terminated, truncated, info = env.step(velocity_action(3.0, 0.0, 0.0))
        total += reward
        if terminated or truncated:
            break
    assert info["outcome"] == "completed"
    assert terminated and not truncated
    assert total == pytest.approx(info["x_m"], abs=1e-6)  # reward is forward progress
    assert 330 <= info["steps"] <= 345  # 100 m at 3 m/s plus the spin-up


def test_flying_sideways_leaves_the_track(env):
    env.reset(seed=0, options={"car_lateral_m": CLEAR_CARS})
    for _ in range(100):
        _, reward, terminated, _, info = env.step(velocity_action(0.0, 3.0, 0.0))
        if terminated:
            break
    assert info["outcome"] == "out_of_bounds"
    assert reward == -env.config.collision_penalty
    assert 5.0 < info["y_m"] < 5.4


def test_timeout_counts_nominal_steps_only():
    env = StreetCourseEnv(max_nominal_steps=5, max_total_steps=12)
    try:
        env.reset(seed=0, options={"car_lateral_m": CLEAR_CARS})
        env.set_contingency_active(True)
        for _ in range(6):
            _, _, terminated, truncated, info = env.step(velocity_action(1.0, 0.0, 0.0))
            assert not (terminated or truncated)
        env.set_contingency_active(False)
        for _i in range(5):
            _, _, terminated, truncated, info = env.step(velocity_action(1.0, 0.0, 0.0))
        assert truncated and not terminated and info["outcome"] == "timeout"
        assert info["steps"] == 11 and info["nominal_steps"] == 5
        # The hard cap counts every step.
        env.reset(seed=0, options={"car_lateral_m": CLEAR_CARS})
        env.set_contingency_active(True)
        for _i in range(12):
            _, _, terminated, truncated, info = env.step(velocity_action(1.0, 0.0, 0.0))
        assert truncated and info["outcome"] == "timeout" and info["steps"] == 12
    finally:
        env.close()
