"""Reliability (#21): config values that are NaN or infinite are refused at config time, naming the field.

The numeric fields are discovered from the dataclasses (nested ones included), so a new field is covered
without touching this file."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import typing

import pytest

from monoavoid.sim.config import CameraConfig, CourseConfig, DroneConfig, EnvConfig
from monoavoid.sim.env import StreetCourseEnv

NUMERIC = (float, int, tuple[float, ...], tuple[int, ...])


def _numeric_fields(cls: type, seen: set[type] | None = None) -> list[tuple[type, str]]:
    """(config class, field name) of every float / int / tuple-of-numbers field of `cls` and its nested configs."""
    seen = set() if seen is None else seen
    if cls in seen:
        return []
    seen.add(cls)
    hints = typing.get_type_hints(cls)
    out: list[tuple[type, str]] = []
    for f in dataclasses.fields(cls):
        kind = hints[f.name]
        if isinstance(kind, type) and dataclasses.is_dataclass(kind):
            out += _numeric_fields(kind, seen)
        elif kind in NUMERIC:
            out.append((cls, f.name))
    return out


FIELDS = _numeric_fields(EnvConfig)
BAD = {"nan": float("nan"), "inf": float("inf"), "-inf": float("-inf")}


def test_discovery_covers_every_component():
    owners = {cls for cls, _ in FIELDS}
    assert owners == {EnvConfig, CourseConfig, DroneConfig, CameraConfig}
    names = {name for _, name in FIELDS}
    assert {"length_m", "car_x_m", "altitude_m", "control_dt_s", "pitch_up_deg", "forward_offset_m"} <= names
    assert len(names) == len(FIELDS), "field names are unique across components (from_overrides routes by name)"


def _bad_value(cls: type, name: str, bad: float) -> object:
    default = getattr(cls(), name)
    if isinstance(default, tuple):
        values = list(default) or [1.0, 2.0]  # an empty default range: a valid (lo, hi) to spoil
        values[len(values) // 2] = bad  # one bad entry in an otherwise valid sequence
        return tuple(values)
    return bad


@pytest.mark.parametrize("bad", BAD.values(), ids=BAD.keys())
@pytest.mark.parametrize(("cls", "name"), FIELDS, ids=[f"{c.__name__}.{n}" for c, n in FIELDS])
def test_non_finite_value_is_refused_naming_the_field(cls, name, bad):
    value = _bad_value(cls, name, bad)
    with pytest.raises(ValueError, match=rf"^{name}: must be finite, got"):
        cls(**{name: value})
    with pytest.raises(ValueError, match=rf"^{name}: must be finite, got"):
        EnvConfig.from_overrides(**{name: value})


def test_the_message_shows_the_bad_value():
    with pytest.raises(ValueError, match=r"^altitude_m: must be finite, got nan$"):
        CourseConfig(altitude_m=float("nan"))
    with pytest.raises(ValueError, match=r"^car_x_m: must be finite, got inf \(entry 2\)$"):
        CourseConfig(car_x_m=(20.0, 35.0, float("inf")))


@pytest.mark.parametrize(
    ("overrides", "name"),
    [
        ({"altitude_m": -0.75}, "altitude_m"),
        ({"control_dt_s": 0.0}, "control_dt_s"),
        ({"control_dt_s": -0.1}, "control_dt_s"),
        ({"car_yaw_jitter_deg": -1.0}, "car_yaw_jitter_deg"),
        ({"car_yaw_jitter_deg": 90.0}, "car_yaw_jitter_deg"),
        ({"pitch_up_deg": 90.0}, "pitch_up_deg"),
        ({"pitch_up_deg": -95.0}, "pitch_up_deg"),
        ({"yaw_torque_per_thrust_m": 0.0}, "yaw_torque_per_thrust_m"),  # no yaw authority: a singular mixer
    ],
)
def test_physically_meaningless_values_are_refused(overrides, name):
    with pytest.raises(ValueError, match=rf"^{name}: "):
        EnvConfig.from_overrides(**overrides)


def test_finite_values_still_build():
    config = EnvConfig.from_overrides(pitch_up_deg=0.0, car_yaw_jitter_deg=0.0, car_x_m=(6.0, 35.0), altitude_m=1.2,
                                      forward_offset_m=-0.05, kinematics_noise_std=0.1)
    assert config.course.car_x_m == (6.0, 35.0) and config.camera.pitch_up_deg == 0.0
    assert EnvConfig() == EnvConfig.from_overrides()


def test_infinite_course_length_fails_fast_instead_of_building_forever():
    # Before the check, scene construction looped without end on length_m=inf: run it where a hang is a failure.
    code = (
        "import monoavoid\n"
        "from monoavoid.sim.env import StreetCourseEnv\n"
        "try:\n"
        "    StreetCourseEnv(length_m=float('inf'))\n"
        "except ValueError as error:\n"
        "    print('refused:', error)\n"
    )
    try:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    except subprocess.TimeoutExpired:
        pytest.fail("StreetCourseEnv(length_m=inf) did not return within 30 s")
    assert out.returncode == 0, out.stderr
    assert "refused: length_m: must be finite, got inf" in out.stdout


def test_env_refuses_nan_cars_before_building():
    with pytest.raises(ValueError, match="car_x_m: must be finite"):
        StreetCourseEnv(car_x_m=(20.0, float("nan"), 50.0))
