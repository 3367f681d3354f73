import numpy as np
import pytest

from monoavoid.sim.camera import min_pool
from monoavoid.sim.env import StreetCourseEnv


def test_min_pool_matches_brute_force_loop():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0, 50, (144, 256)).astype(np.float32)
    pooled = min_pool(depth, 16)
    assert pooled.shape == (9, 16)
    for r in range(9):
        for c in range(16):
            assert pooled[r, c] == depth[16 * r : 16 * r + 16, 16 * c : 16 * c + 16].min()


def test_min_pool_rejects_indivisible_image():
    with pytest.raises(ValueError, match="does not divide"):
        min_pool(np.zeros((100, 256)), 16)


def test_depth_of_a_car_at_a_known_distance_is_within_one_percent():
    # Level camera so a vertical face reads one planar depth; the first car's rear face is then at a known x.
    env = StreetCourseEnv(car_x_m=(6.0, 35.0, 50.0, 65.0, 80.0, 95.0), pitch_up_deg=0.0)
    try:
        obs, _ = env.reset(seed=0, options={"car_lateral_m": [0.0, 3.5, -3.5, 3.5, -3.5, 3.5], "car_yaw_deg": [0.0] * 6})
        car = env.layout.cars[0]
        expected = car.x_m - car.spec.length_m / 2 - env.config.camera.forward_offset_m
        full = env.full_depth()
        assert full[72, 128] == pytest.approx(expected, rel=0.01)  # optical axis hits the rear face
        # Horizon row, central columns: the min-pooled cells read the face.
        assert obs["depth"][4, 7] == pytest.approx(expected, rel=0.01)
        assert obs["depth"][4, 8] == pytest.approx(expected, rel=0.01)
        # Sky cells are clipped to max_depth_m.
        assert obs["depth"][0].max() == pytest.approx(env.config.camera.max_depth_m)
    finally:
        env.close()


def test_depth_map_is_in_range_and_float32(env):
    obs, _ = env.reset(seed=9)
    depth = obs["depth"]
    assert depth.dtype == np.float32 and depth.shape == (9, 16)
    assert depth.min() > 0 and depth.max() <= env.config.camera.max_depth_m
