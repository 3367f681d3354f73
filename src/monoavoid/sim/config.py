"""Frozen, validated configuration of the street course, the drone and the environment.

Every length is in metres, every time in seconds, every angle in degrees unless the name says otherwise.
All values are JSON-serialisable so a run can write its resolved config next to its outputs.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import numbers
from dataclasses import dataclass, field
from typing import Any


class ActionMode(str, enum.Enum):  # noqa: UP042 - kept: str() of a member is recorded in old sidecars
    """How the environment reads an action."""

    VELOCITY = "velocity"  # continuous (forward m/s, lateral m/s, yaw rate rad/s) in the body frame
    DISCRETE = "discrete"  # the paper's Discrete(4) {LEFT, FORWARD, RIGHT, REVERSE}


def _require(condition: bool, name: str, message: str) -> None:
    if not condition:
        raise ValueError(f"{name}: {message}")


def _require_finite(config: object) -> None:
    """Every number (and every entry of a sequence of numbers) among the dataclass's own fields is finite.

    Runs first in each `__post_init__`, so a NaN or infinity is named as such rather than slipping past a range
    check (NaN compares False, inf passes `> 0`): inf course lengths built scenes forever, NaN cars, altitudes,
    control periods and camera poses gave NaN observations."""
    for f in dataclasses.fields(config):  # type: ignore[arg-type]
        value = getattr(config, f.name)
        if isinstance(value, numbers.Real) and not isinstance(value, bool):
            _require(math.isfinite(value), f.name, f"must be finite, got {value}")
        elif isinstance(value, (tuple, list)):
            for i, entry in enumerate(value):
                if isinstance(entry, numbers.Real) and not isinstance(entry, bool):
                    _require(math.isfinite(entry), f.name, f"must be finite, got {entry} (entry {i})")


LIGHTING_PRESETS = ("daylight", "overcast", "dusk", "random")


@dataclass(frozen=True)
class CourseConfig:
    """The 100 m street with parked cars (paper, "Policy Network" section)."""

    length_m: float = 100.0
    """Distance from the start (x = 0) to the goal line, along the street."""
    track_half_width_m: float = 5.0
    """Flyable track is |y| <= this; beyond it the episode ends out of bounds."""
    road_half_width_m: float = 6.0
    """Half width of the asphalt; sidewalks, lawns and houses lie beyond it."""
    car_x_m: tuple[float, ...] = (20.0, 35.0, 50.0, 65.0, 80.0, 95.0)
    """Longitudinal centres of the parked cars."""
    car_lateral_range_m: float = 3.5
    """Each car's lateral centre is drawn uniformly from [-this, +this] every episode."""
    car_yaw_jitter_deg: float = 4.0
    """Each car's heading is drawn uniformly from [-this, +this] (parked not quite parallel)."""
    altitude_m: float = 0.75
    """Height the drone holds (about half a car's height)."""
    lighting: str = "daylight"
    """Light preset: "daylight" (the paper's course), "overcast" (flat, dim sun), "dusk" (low, weak sun, dark
    ambient), or "random" (one of the three drawn per episode)."""
    fog_visibility_m: float = 0.0
    """0: clear air. Otherwise linear fog from the camera to this distance, where it becomes opaque (the camera
    image only: the true depth map is unchanged)."""
    name: str = "paper"
    """The course's name (a course file's stem), written with every output that flew it."""
    # ---- per-episode draws beyond the paper's (all off by default: the paper's course draws nothing more) ----
    car_count: tuple[int, ...] = ()
    """() keeps every car of car_x_m. (lo, hi): each episode parks a random lo..hi of them (a subset of car_x_m,
    drawn per episode), so one course spans several densities."""
    prop_kinds: tuple[str, ...] = ()
    """Obstacle kinds drawn besides the cars, each prop's kind uniformly among these: "post", "bin", "person",
    "van", "truck" (docs/courses.md gives their sizes)."""
    prop_count: tuple[int, ...] = (0, 0)
    """(lo, hi): each episode draws lo..hi props of prop_kinds (fewer when no free gap is left on the street)."""
    prop_lateral_range_m: float = 3.5
    """A drawn prop's lateral centre is drawn from [-this, +this] (a van or truck is kept inside the track)."""
    min_gap_m: float = 2.0
    """Clear distance along the street between a drawn prop and every other obstacle (car or prop)."""
    moving_fraction: float = 0.0
    """Probability that a drawn person crosses the street or a drawn van pulls out as the drone comes near."""
    fixed_props: tuple[tuple[Any, ...], ...] = ()
    """Props placed by hand: (kind, x_m, y_m) or (kind, x_m, y_m, moving); a course file writes them as
    `fixed_props = [{kind = "truck", x_m = 40, y_m = -1.5}, ...]`."""
    track_half_width_range_m: tuple[float, ...] = ()
    """() keeps track_half_width_m. (lo, hi): each episode's track half width is drawn from [lo, hi] (the
    observation's `track_half_width` says which); hi must not exceed road_half_width_m."""
    fog_probability: float = 0.0
    """Probability that an episode is foggy, its visibility drawn from fog_visibility_range_m."""
    fog_visibility_range_m: tuple[float, ...] = ()
    """(lo, hi) visibility of a foggy episode (with fog_probability > 0)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "car_x_m", tuple(float(x) for x in self.car_x_m))
        _require(self.lighting in LIGHTING_PRESETS, "lighting",
                 f"must be one of {', '.join(LIGHTING_PRESETS)}, got {self.lighting!r}")
        _require(isinstance(self.name, str) and bool(self.name), "name",
                 f"must be a non-empty string, got {self.name!r}")
        _require_finite(self)
        _require(self.length_m > 0, "length_m", f"must be positive, got {self.length_m}")
        _require(
            self.track_half_width_m > 0,
            "track_half_width_m",
            f"must be positive (the track is |y| <= track_half_width_m), got {self.track_half_width_m}",
        )
        _require(
            self.road_half_width_m >= self.track_half_width_m,
            "road_half_width_m",
            f"must be >= track_half_width_m ({self.track_half_width_m}), got {self.road_half_width_m}",
        )
        _require(
            0 <= self.car_lateral_range_m <= self.track_half_width_m,
            "car_lateral_range_m",
            f"must lie in [0, track_half_width_m], got {self.car_lateral_range_m}",
        )
        _require(
            0 <= self.car_yaw_jitter_deg < 90,
            "car_yaw_jitter_deg",
            f"must lie in [0, 90), got {self.car_yaw_jitter_deg}",
        )
        _require(self.altitude_m > 0.3, "altitude_m", f"must be > 0.3 (drone radius), got {self.altitude_m}")
        _require(len(self.car_x_m) <= 12, "car_x_m", f"at most 12 cars are modelled, got {len(self.car_x_m)}")
        off_street = [x for x in self.car_x_m if not 0 < x < self.length_m]
        _require(not off_street, "car_x_m",
                 f"every car must stand on the street (0 < x < length_m = {self.length_m}), got {off_street[:1]}")
        _require(self.fog_visibility_m == 0 or self.fog_visibility_m >= 2, "fog_visibility_m",
                 f"must be 0 (no fog) or >= 2 m, got {self.fog_visibility_m}")
        self._check_draws()

    def _check_draws(self) -> None:
        """The per-episode draws beyond the paper's: ranges ordered, kinds known, fixed props on the track."""
        # the kinds live with the layout code that places them
        from monoavoid.sim.course import MOVING_KINDS as MOVING_PROP_KINDS
        from monoavoid.sim.course import PROP_KINDS

        for name in ("car_count", "prop_count", "track_half_width_range_m", "fog_visibility_range_m"):
            value = getattr(self, name)
            empty_ok = name != "prop_count"
            _require((empty_ok and len(value) == 0) or (len(value) == 2 and 0 <= value[0] <= value[1]), name,
                     f"must be {'() or ' if empty_ok else ''}(lo, hi) with 0 <= lo <= hi, got {list(value)}")
        object.__setattr__(self, "car_count", tuple(int(v) for v in self.car_count))
        object.__setattr__(self, "prop_count", tuple(int(v) for v in self.prop_count))
        if self.car_count:
            _require(self.car_count[1] <= len(self.car_x_m), "car_count",
                     f"hi must not exceed the {len(self.car_x_m)} cars of car_x_m, got {list(self.car_count)}")
        unknown = [k for k in self.prop_kinds if k not in PROP_KINDS]
        _require(not unknown, "prop_kinds", f"unknown kind {unknown[:1]}; valid: {', '.join(PROP_KINDS)}")
        _require(bool(self.prop_kinds) or self.prop_count[1] == 0, "prop_kinds",
                 f"prop_count {list(self.prop_count)} draws props: name their kinds")
        _require(self.prop_count[1] <= 12, "prop_count", f"at most 12 drawn props, got {list(self.prop_count)}")
        if self.prop_count[1] > 0:  # the keys below only shape drawn props: checked where props are drawn
            from monoavoid.sim.course import FIRST_PROP_X_M

            _require(self.length_m > FIRST_PROP_X_M + 2, "length_m",
                     f"drawn props stand between {FIRST_PROP_X_M} m and length_m - 2 m: a street with prop_count "
                     f"{list(self.prop_count)} must be longer than {FIRST_PROP_X_M + 2} m, got {self.length_m}")
            _require(0 <= self.prop_lateral_range_m <= self.track_half_width_m, "prop_lateral_range_m",
                     f"must lie in [0, track_half_width_m = {self.track_half_width_m}], got "
                     f"{self.prop_lateral_range_m}")
            _require(self.min_gap_m < self.length_m, "min_gap_m",
                     f"must be shorter than the street (length_m = {self.length_m}), got {self.min_gap_m}")
        _require(self.min_gap_m >= 0, "min_gap_m", f"must be >= 0, got {self.min_gap_m}")
        movers = [k for k in self.prop_kinds if k in MOVING_PROP_KINDS]
        _require(self.moving_fraction == 0 or bool(movers), "moving_fraction",
                 f"only {' and '.join(MOVING_PROP_KINDS)} props move: prop_kinds {list(self.prop_kinds)} has none, so "
                 f"moving_fraction {self.moving_fraction} would do nothing")
        for name in ("moving_fraction", "fog_probability"):
            _require(0 <= getattr(self, name) <= 1, name, f"must lie in [0, 1], got {getattr(self, name)}")
        if self.track_half_width_range_m:
            lo, hi = self.track_half_width_range_m
            _require(lo > 0 and hi <= self.road_half_width_m, "track_half_width_range_m",
                     f"must lie in (0, road_half_width_m = {self.road_half_width_m}], got [{lo}, {hi}]")
            _require(self.car_lateral_range_m <= lo, "car_lateral_range_m",
                     f"must be <= the narrowest track ({lo}), got {self.car_lateral_range_m}")
        if self.fog_probability > 0:
            _require(len(self.fog_visibility_range_m) == 2, "fog_visibility_range_m",
                     f"fog_probability > 0 needs (lo, hi) with lo >= 2 m, got {list(self.fog_visibility_range_m)}")
        if self.fog_visibility_range_m:
            _require(self.fog_probability > 0, "fog_visibility_range_m",
                     "is drawn from only on foggy episodes: set fog_probability > 0 (or fog_visibility_m for fog "
                     "on every episode)")
            _require(self.fog_visibility_range_m[0] >= 2, "fog_visibility_range_m",
                     f"lo must be >= 2 m, got {list(self.fog_visibility_range_m)}")
        fixed = []
        for i, prop in enumerate(self.fixed_props):
            entry = tuple(prop.values()) if isinstance(prop, dict) else tuple(prop)
            if isinstance(prop, dict):
                extra = sorted(set(prop) - {"kind", "x_m", "y_m", "moving"})
                _require(not extra, "fixed_props", f"entry {i}: unknown key {extra[:1]}; valid: kind, x_m, y_m, moving")
                moving = prop.get("moving", False)
                _require(isinstance(moving, bool), "fixed_props",
                         f"entry {i}: moving must be true or false, got {moving!r}")
                entry = (prop.get("kind"), prop.get("x_m"), prop.get("y_m"), moving)
            _require(len(entry) in (3, 4) and isinstance(entry[0], str) and entry[0] in PROP_KINDS, "fixed_props",
                     f"entry {i} must be (kind, x_m, y_m[, moving]) with kind one of {', '.join(PROP_KINDS)}, "
                     f"got {list(entry)}")
            numbers_ok = all(isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
                             for v in entry[1:3])
            _require(numbers_ok, "fixed_props", f"entry {i}: x_m and y_m must be finite numbers, got {list(entry)}")
            x, y = float(entry[1]), float(entry[2])
            narrowest = self.track_half_width_range_m[0] if self.track_half_width_range_m else self.track_half_width_m
            _require(0 < x < self.length_m and abs(y) <= narrowest, "fixed_props",
                     f"entry {i}: must stand on the track of every episode (0 < x_m < {self.length_m}, |y_m| <= "
                     f"{narrowest}), got x_m = {x}, y_m = {y}")
            moving = len(entry) == 4 and entry[3]
            _require(isinstance(moving, bool), "fixed_props",
                     f"entry {i}: moving must be true or false, got {moving!r}")
            _require(not moving or entry[0] in MOVING_PROP_KINDS, "fixed_props",
                     f"entry {i}: only {' and '.join(MOVING_PROP_KINDS)} props move, got a moving {entry[0]!r}")
            fixed.append((str(entry[0]), x, y, moving))
        for kind, spec in PROP_KINDS.items():
            count = sum(f[0] == kind for f in fixed)
            _require(count <= spec.pool, "fixed_props", f"at most {spec.pool} of kind {kind!r}, got {count}")
        object.__setattr__(self, "fixed_props", tuple(fixed))

    @property
    def max_track_half_width_m(self) -> float:
        """The widest track an episode of this course can have."""
        return self.track_half_width_range_m[1] if self.track_half_width_range_m else self.track_half_width_m

    @property
    def fog_possible(self) -> bool:
        return self.fog_visibility_m > 0 or self.fog_probability > 0


@dataclass(frozen=True)
class DroneConfig:
    """A ~1 kg quadrotor (AirSim's default quad) and its cascaded velocity controller."""

    mass_kg: float = 1.0
    arm_m: float = 0.23
    """Rotor distance from the centre (X configuration)."""
    collision_radius_m: float = 0.25
    """Radius of the sphere that touches the world; any contact is a collision."""
    max_thrust_per_rotor_n: float = 6.0
    motor_time_constant_s: float = 0.02
    yaw_torque_per_thrust_m: float = 0.016
    """Reaction torque about z per newton of rotor thrust."""
    velocity_gain: float = 4.0
    """Velocity loop: commanded acceleration = gain * velocity error (1/s)."""
    max_horizontal_accel_mps2: float = 6.0
    attitude_gain: float = 10.0
    """Attitude loop: commanded body rate = gain * angle error (1/s)."""
    rate_gain: float = 40.0
    """Rate loop: commanded angular acceleration = gain * rate error (1/s)."""
    yaw_gain: float = 4.0
    altitude_gain: float = 6.0
    altitude_damping: float = 4.0
    max_tilt_deg: float = 35.0

    def __post_init__(self) -> None:
        _require_finite(self)
        for name in (
            "mass_kg",
            "arm_m",
            "collision_radius_m",
            "max_thrust_per_rotor_n",
            "motor_time_constant_s",
            "yaw_torque_per_thrust_m",  # zero: no yaw authority (the rotor mixer is singular)
            "velocity_gain",
            "max_horizontal_accel_mps2",
            "attitude_gain",
            "rate_gain",
            "yaw_gain",
            "altitude_gain",
            "altitude_damping",
        ):
            value = getattr(self, name)
            _require(value > 0, name, f"must be positive, got {value}")
        _require(
            4 * self.max_thrust_per_rotor_n > 1.5 * 9.81 * self.mass_kg,
            "max_thrust_per_rotor_n",
            "four rotors must lift at least 1.5x the weight",
        )
        _require(0 < self.max_tilt_deg < 80, "max_tilt_deg", f"must lie in (0, 80), got {self.max_tilt_deg}")


@dataclass(frozen=True)
class CameraConfig:
    """The forward camera (AirSim's default 256x144, 90 deg horizontal FOV)."""

    width_px: int = 256
    height_px: int = 144
    horizontal_fov_deg: float = 90.0
    pitch_up_deg: float = 8.0
    """Camera tilt above the horizon. Level, the ground 4 m ahead would fill the lower of the middle three
    depth rows that the paper's rules read; 8 deg puts it beyond 16 m there."""
    gimbal_stabilised: bool = True
    """Hold roll and pitch level (yaw follows the body), as AirSim's gimbal setting does."""
    depth_block_px: int = 16
    """Side of the square pixel block min-pooled into one depth cell (paper: 16 -> 9x16)."""
    max_depth_m: float = 30.0
    """Depth cells are clipped to [0, max_depth_m]; the sky reads as max_depth_m."""
    forward_offset_m: float = 0.12
    """Camera position ahead of the drone's centre."""

    def __post_init__(self) -> None:
        _require_finite(self)
        _require(self.width_px > 0, "width_px", f"must be positive, got {self.width_px}")
        _require(self.height_px > 0, "height_px", f"must be positive, got {self.height_px}")
        _require(self.depth_block_px > 0, "depth_block_px", f"must be positive, got {self.depth_block_px}")
        for name, size in (("width_px", self.width_px), ("height_px", self.height_px)):
            _require(
                size % self.depth_block_px == 0,
                name,
                f"{size} px is not divisible by depth_block_px={self.depth_block_px}; the depth min-pooling "
                f"needs whole blocks (e.g. 256x144 with 16 px blocks gives the paper's 9x16 map)",
            )
        _require(0 < self.horizontal_fov_deg < 170, "horizontal_fov_deg",
                 f"must lie in (0, 170), got {self.horizontal_fov_deg}")
        _require(self.max_depth_m > 0, "max_depth_m", f"must be positive, got {self.max_depth_m}")
        _require(-90 < self.pitch_up_deg < 90, "pitch_up_deg", f"must lie in (-90, 90), got {self.pitch_up_deg}")

    @property
    def depth_shape(self) -> tuple[int, int]:
        """(rows, cols) of the min-pooled depth map."""
        return self.height_px // self.depth_block_px, self.width_px // self.depth_block_px

    @property
    def vertical_fov_deg(self) -> float:
        half = math.radians(self.horizontal_fov_deg) / 2
        return math.degrees(2 * math.atan(math.tan(half) * self.height_px / self.width_px))

    @property
    def focal_px(self) -> float:
        """Pinhole focal length in pixels."""
        return (self.width_px / 2) / math.tan(math.radians(self.horizontal_fov_deg) / 2)


@dataclass(frozen=True)
class EnvConfig:
    """Everything the street-course environment needs; `StreetCourseEnv(**overrides)` or a course file
    (`monoavoid.sim.courses.load_course`) builds one."""

    course: CourseConfig = field(default_factory=CourseConfig)
    drone: DroneConfig = field(default_factory=DroneConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    action_mode: ActionMode = ActionMode.VELOCITY
    control_dt_s: float = 0.1
    """Setpoints change at 10 Hz (the paper's rate)."""
    physics_substeps: int = 25
    """Physics steps per control step (0.1 s / 25 = 4 ms)."""
    collision_penalty: float = 20.0
    """lambda: reward on collision or out of bounds is -lambda (paper: 20, 30, 40)."""
    max_nominal_steps: int = 600
    """Timeout over steps flown by the nominal pilot (docs/DESIGN.md: contingency steps do not count)."""
    max_total_steps: int = 1200
    """Hard cap on all steps of an episode."""
    kinematics_noise_std: float = 0.0
    """Std of Gaussian noise added to every kinematics entry (odometry noise); 0 = exact."""

    def __post_init__(self) -> None:
        try:
            mode = ActionMode(self.action_mode)
        except ValueError:
            choices = ", ".join(repr(m.value) for m in ActionMode)
            raise ValueError(f"action_mode: unknown mode {self.action_mode!r}; choose one of {choices}") from None
        object.__setattr__(self, "action_mode", mode)
        _require_finite(self)
        _require(self.control_dt_s > 0, "control_dt_s", f"must be positive, got {self.control_dt_s}")
        _require(self.physics_substeps >= 1, "physics_substeps", f"must be >= 1, got {self.physics_substeps}")
        _require(self.collision_penalty >= 0, "collision_penalty", f"must be >= 0, got {self.collision_penalty}")
        _require(self.max_nominal_steps >= 1, "max_nominal_steps", f"must be >= 1, got {self.max_nominal_steps}")
        _require(
            self.max_total_steps >= self.max_nominal_steps,
            "max_total_steps",
            f"must be >= max_nominal_steps ({self.max_nominal_steps}), got {self.max_total_steps}",
        )
        _require(self.kinematics_noise_std >= 0, "kinematics_noise_std",
                 f"must be >= 0, got {self.kinematics_noise_std}")

    @property
    def physics_dt_s(self) -> float:
        return self.control_dt_s / self.physics_substeps

    def to_dict(self) -> dict:
        """JSON-serialisable dict of the resolved config."""
        out = dataclasses.asdict(self)
        out["action_mode"] = self.action_mode.value
        return out

    @classmethod
    def from_overrides(cls, **overrides: object) -> EnvConfig:
        """Build a config from flat keyword overrides, routing each to its component.

        ``EnvConfig.from_overrides(track_half_width_m=4, collision_penalty=30)`` sets the course's track width
        and the env's penalty. Unknown names raise ValueError listing the valid ones.
        """
        return cls().with_overrides(**overrides)

    def with_overrides(self, **overrides: object) -> EnvConfig:
        """This config with flat keyword overrides routed to their components (as `from_overrides`)."""
        cls = type(self)
        parts: dict[str, dict[str, object]] = {"course": {}, "drone": {}, "camera": {}}
        top: dict[str, Any] = {}
        component_types = {"course": CourseConfig, "drone": DroneConfig, "camera": CameraConfig}
        top_names = {f.name for f in dataclasses.fields(cls)}
        for key, value in overrides.items():
            if key in top_names:
                top[key] = value
                continue
            for part, ctype in component_types.items():
                if key in {f.name for f in dataclasses.fields(ctype)}:
                    parts[part][key] = value
                    break
            else:
                valid = sorted(top_names | {f.name for t in component_types.values() for f in dataclasses.fields(t)})
                raise ValueError(f"unknown config field {key!r}; valid fields: {', '.join(valid)}")
        for part in component_types:
            if parts[part]:
                base = top.get(part, getattr(self, part))
                top[part] = dataclasses.replace(base, **parts[part])
        return dataclasses.replace(self, **top)
