"""Course files: a TOML spec of everything the course, drone, camera and env configs hold, by name or path.

    description = "the paper's street with twice the cars"
    [course]
    car_x_m = [12, 20, 28, 35, 43, 50, 58, 65, 73, 80, 88, 95]
    fog_visibility_m = 40
    [env]
    kinematics_noise_std = 0.02

Sections: `[course]` (CourseConfig), `[drone]` (DroneConfig), `[camera]` (CameraConfig), `[env]` (EnvConfig's own
fields); every key is optional (a missing one keeps the paper's value). An unknown section or key, a value of the
wrong type or out of range is refused with one line naming the file and the key. `load_course("dense")` reads a
shipped course (`list_courses()`), `load_course("my_street.toml")` a user's.
"""

from __future__ import annotations

import dataclasses
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, get_type_hints

from monoavoid.sim.config import CameraConfig, CourseConfig, DroneConfig, EnvConfig

SHIPPED_DIR = Path(str(resources.files("monoavoid") / "courses"))
SECTIONS: dict[str, type] = {"course": CourseConfig, "drone": DroneConfig, "camera": CameraConfig, "env": EnvConfig}
TOP_LEVEL = ("description",)
SUITE = ("paper", "dense", "narrow", "long", "obstacles", "clutter", "moving", "noisy-odometry", "overcast", "dusk",
         "fog")
"""The distribution-shift suite, in table order: the paper's course, then one shift along one axis each."""
NOT_COURSE_KEYS = {"env": {"action_mode": "the action space is the env id's (StreetCourse-v0: the paper's Discrete(4), "
                                        "StreetCourseVelocity-v0: velocity) and each system's own"}}
"""EnvConfig fields a course file may not set, and why."""


class CourseFileError(ValueError):
    """A course file that cannot be read or does not describe a valid course."""


def list_courses() -> list[str]:
    """The shipped course names."""
    return sorted(path.stem for path in SHIPPED_DIR.glob("*.toml"))


def course_path(name_or_path: str | Path) -> Path:
    """The file of a shipped course name, or `name_or_path` itself when it names a .toml file."""
    text = str(name_or_path)
    if text.endswith(".toml") or "/" in text:
        path = Path(text)
        if not path.is_file():
            raise CourseFileError(f"course file {path} not found")
        return path
    path = SHIPPED_DIR / f"{text}.toml"
    if not path.is_file():
        raise CourseFileError(f"no course named {text!r}; shipped: {', '.join(list_courses())} (or pass a path to "
                              "a .toml course file)")
    return path


def _own_fields(cls: type) -> dict[str, Any]:
    """Field name -> type hint, without EnvConfig's component fields (those are sections of their own)."""
    hints = get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.name not in SECTIONS}


def _checked(where: str, key: str, value: Any, hint: Any) -> Any:
    """`value` as the field's type, or CourseFileError naming the key."""
    text = str(hint)
    if hint is bool:
        ok = isinstance(value, bool)
    elif hint is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif hint is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif text.startswith("tuple[float"):
        ok = isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
        value = tuple(float(v) for v in value) if ok else value
    elif text.startswith("tuple[int"):
        ok = isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
        value = tuple(value) if ok else value
    elif text.startswith("tuple[str"):
        ok = isinstance(value, list) and all(isinstance(v, str) for v in value)
        value = tuple(value) if ok else value
    elif text.startswith("tuple[tuple"):  # fixed_props: a list of tables, checked entry by entry by the config
        ok = isinstance(value, list) and all(isinstance(v, dict) for v in value)
        value = tuple(value) if ok else value
    else:  # str and str-valued enums
        ok = isinstance(value, str)
    if not ok:
        kind = getattr(hint, "__name__", text)
        if text.startswith("tuple["):
            kind = {"float": "a list of numbers", "int": "a list of integers", "str": "a list of strings",
                    "tuple": "a list of tables"}[text[6:].split(",")[0].split("[")[0].rstrip("]")]
        raise CourseFileError(f"{where} {key}: expected {kind}, got {value!r} ({type(value).__name__})")
    return value


def course_from_dict(spec: dict[str, Any], source: str = "course", name: str = "custom") -> EnvConfig:
    """The EnvConfig a parsed course spec describes (see the module docstring); `source` names it in errors."""
    unknown = sorted(set(spec) - set(SECTIONS) - set(TOP_LEVEL))
    if unknown:
        raise CourseFileError(f"{source}: unknown key {unknown[0]!r} at the top level; valid: "
                              f"{', '.join(sorted((*TOP_LEVEL, *(f'[{s}]' for s in SECTIONS))))}")
    if not isinstance(spec.get("description", ""), str):
        raise CourseFileError(f"{source}: description: expected a string, got {spec['description']!r}")
    parts: dict[str, Any] = {}
    for section, cls in SECTIONS.items():
        values = spec.get(section, {})
        if not isinstance(values, dict):
            raise CourseFileError(f"{source}: [{section}] must be a table of keys, got {values!r}")
        fields = _own_fields(cls)
        where = f"{source}: [{section}]"
        for key in values:
            if key in NOT_COURSE_KEYS.get(section, {}):
                raise CourseFileError(f"{where} {key}: not a course setting; {NOT_COURSE_KEYS[section][key]}")
            if key not in fields:
                raise CourseFileError(f"{where} unknown key {key!r}; valid: {', '.join(sorted(fields))}")
        parts[section] = {key: _checked(where, key, value, fields[key]) for key, value in values.items()}
    parts["course"].setdefault("name", name)
    try:
        components = {s: SECTIONS[s](**parts[s]) for s in ("course", "drone", "camera")}
        return EnvConfig(**components, **parts["env"])
    except ValueError as error:  # the configs name the field: "length_m: must be positive, got -1.0"
        field_name = str(error).split(":", 1)[0]
        section = next((s for s in SECTIONS if field_name in _own_fields(SECTIONS[s])), "course")
        raise CourseFileError(f"{source}: [{section}] {error}") from None


def load_course(name_or_path: str | Path) -> EnvConfig:
    """The EnvConfig of a shipped course name or a course file; CourseFileError (one line) naming what is wrong."""
    path = course_path(name_or_path)
    try:
        spec = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise CourseFileError(f"{path}: not valid TOML ({error})") from None
    except (OSError, UnicodeDecodeError) as error:
        raise CourseFileError(f"{path}: cannot be read ({error})") from None
    return course_from_dict(spec, str(path), name=path.stem)


def resolve_course(course: str | Path | EnvConfig | None) -> EnvConfig:
    """An EnvConfig from a course name, a course file, an EnvConfig (as it is) or None (the paper's course)."""
    if course is None:
        return EnvConfig()
    if isinstance(course, EnvConfig):
        return course
    return load_course(course)


def course_values(course: str | Path | EnvConfig | None) -> dict[str, Any]:
    """Every value of a resolved course as a JSON file holds it (tuples as lists): what outputs record and a
    resume compares, so that an edited course file under the same name is caught."""
    import json

    return json.loads(json.dumps(resolve_course(course).to_dict()))

