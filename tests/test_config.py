import pytest

from monoavoid.sim.config import ActionMode, CameraConfig, CourseConfig, EnvConfig
from monoavoid.sim.env import StreetCourseEnv


def test_negative_track_width_names_the_field():
    with pytest.raises(ValueError, match="track_half_width_m"):
        CourseConfig(track_half_width_m=-1.0)


def test_unknown_action_mode_lists_choices():
    with pytest.raises(ValueError, match=r"action_mode: unknown mode 'joystick'.*'velocity'.*'discrete'"):
        EnvConfig(action_mode="joystick")


def test_image_size_the_pooling_cannot_divide():
    with pytest.raises(ValueError, match=r"width_px.*250 px is not divisible by depth_block_px=16"):
        CameraConfig(width_px=250)


def test_env_keyword_overrides_route_to_components():
    config = EnvConfig.from_overrides(track_half_width_m=4.0, collision_penalty=30.0, width_px=128, height_px=64)
    assert config.course.track_half_width_m == 4.0
    assert config.collision_penalty == 30.0
    assert config.camera.depth_shape == (4, 8)
    assert config.action_mode is ActionMode.VELOCITY


def test_unknown_override_is_rejected():
    with pytest.raises(ValueError, match="unknown config field 'track_width'"):
        EnvConfig.from_overrides(track_width=4.0)


def test_env_rejects_bad_config_before_building():
    with pytest.raises(ValueError, match="track_half_width_m"):
        StreetCourseEnv(track_half_width_m=-2.0)


def test_config_is_json_serialisable():
    import json

    text = json.dumps(EnvConfig().to_dict())
    assert '"action_mode": "velocity"' in text


def test_vertical_fov_matches_airsim():
    # 90 deg horizontal at 16:9 is 58.72 deg vertical.
    assert CameraConfig().vertical_fov_deg == pytest.approx(58.7155, abs=1e-3)
