"""What varies from one episode to the next, drawn from the episode's generator (pure numpy, no MuJoCo).

A `CourseLayout` is the complete, serialisable description of one course: where each car is parked, which
model and paint it has, which street plan (houses and trees) is shown, how it is tinted and lit. The scene applies
it by moving bodies and swapping materials, never by rebuilding the model (rebuilding costs ~270 ms and leaks;
moving costs nothing).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import cast

import numpy as np

from monoavoid.sim.config import CourseConfig


@dataclass(frozen=True)
class CarModel:
    """Outer dimensions of one car model, metres."""

    name: str
    length_m: float
    width_m: float
    height_m: float


CAR_MODELS: tuple[CarModel, ...] = (
    CarModel("sedan", 4.6, 1.80, 1.45),
    CarModel("hatchback", 4.2, 1.75, 1.50),
    CarModel("suv", 4.8, 1.95, 1.85),
    CarModel("wagon", 5.0, 1.90, 1.65),
)

CAR_PAINTS: tuple[tuple[float, float, float], ...] = (
    (0.75, 0.08, 0.08),
    (0.10, 0.20, 0.55),
    (0.85, 0.85, 0.85),
    (0.10, 0.10, 0.10),
    (0.55, 0.57, 0.60),
    (0.10, 0.40, 0.20),
    (0.90, 0.75, 0.20),
    (0.45, 0.25, 0.15),
)


@dataclass(frozen=True)
class CarPlacement:
    """One parked car: centre (x, y) on the road, heading, model index and paint (RGB in [0, 1])."""

    x_m: float
    y_m: float
    yaw_deg: float
    model: int
    paint: tuple[float, float, float]

    @property
    def spec(self) -> CarModel:
        return CAR_MODELS[self.model]

    def footprint(self) -> np.ndarray:
        """Corners of the car's rectangle seen from above, (4, 2) world x, y in metres."""
        half = np.array([self.spec.length_m, self.spec.width_m]) / 2
        corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half
        c, s = np.cos(np.radians(self.yaw_deg)), np.sin(np.radians(self.yaw_deg))
        return corners @ np.array([[c, s], [-s, c]]) + np.array([self.x_m, self.y_m])


@dataclass(frozen=True)
class PropKind:
    """An obstacle other than a parked car: its footprint (length along x, width along y) and height, metres."""

    name: str
    length_m: float
    width_m: float
    height_m: float
    pool: int
    """Bodies of this kind the scene holds at most (a course may not place more)."""


PROP_KINDS: dict[str, PropKind] = {
    kind.name: kind
    for kind in (
        PropKind("post", 0.24, 0.24, 2.8, 12),  # a street-light pole (cylinder, 0.12 m radius)
        PropKind("bin", 0.7, 0.7, 1.15, 12),  # a wheelie bin or a stack of boxes
        PropKind("person", 0.5, 0.5, 1.75, 12),  # a standing adult (capsule, 0.25 m radius)
        PropKind("van", 5.2, 2.0, 2.3, 6),
        PropKind("truck", 8.0, 2.5, 3.4, 4),
    )
}
PROP_PAINTS: dict[str, tuple[tuple[float, float, float], ...]] = {
    "post": ((0.35, 0.36, 0.38), (0.2, 0.22, 0.2)),
    "bin": ((0.1, 0.35, 0.15), (0.15, 0.2, 0.45), (0.3, 0.3, 0.32), (0.6, 0.45, 0.25)),
    "person": ((0.7, 0.15, 0.1), (0.15, 0.25, 0.6), (0.2, 0.2, 0.2), (0.8, 0.7, 0.3), (0.3, 0.5, 0.3)),
    "van": ((0.9, 0.9, 0.9), (0.2, 0.3, 0.6), (0.6, 0.1, 0.1), (0.5, 0.5, 0.52)),
    "truck": ((0.85, 0.85, 0.8), (0.75, 0.45, 0.1), (0.2, 0.35, 0.25)),
}
MOVING_KINDS = {"person": 1.3, "van": 0.9}
"""Kinds that can move, and their speed across the street (m/s): a person crossing, a van pulling out."""
def prop_pool(config: CourseConfig) -> dict[str, int]:
    """Bodies of each kind a course's scene needs: its fixed props plus the most it can draw (capped by the
    kind's pool); kinds the course never places get none, so the paper's scene holds no props at all."""
    sizes = {}
    for kind, spec in PROP_KINDS.items():
        fixed = sum(p[0] == kind for p in config.fixed_props)
        drawn = config.prop_count[1] if kind in config.prop_kinds else 0
        sizes[kind] = min(fixed + drawn, spec.pool)
    return sizes


FIRST_PROP_X_M = 10.0  # drawn props stand at least this far down the street (the paper's first car is at 20 m)


@dataclass(frozen=True)
class PropPlacement:
    """One prop: centre (x, y), heading, kind, paint; a moving one starts across the street (at `speed_mps`
    towards `end_y_m`) when the drone is `trigger_m` short of it."""

    kind: str
    x_m: float
    y_m: float
    yaw_deg: float
    paint: tuple[float, float, float]
    end_y_m: float | None = None
    speed_mps: float = 0.0
    trigger_m: float = 0.0

    @property
    def moving(self) -> bool:
        return self.end_y_m is not None

    def footprint(self, y_m: float | None = None) -> np.ndarray:
        """Corners of the prop's rectangle seen from above (at lateral centre `y_m`, default its start)."""
        spec = PROP_KINDS[self.kind]
        half = np.array([spec.length_m, spec.width_m]) / 2
        corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half
        c, s = np.cos(np.radians(self.yaw_deg)), np.sin(np.radians(self.yaw_deg))
        return corners @ np.array([[c, s], [-s, c]]) + np.array([self.x_m, self.y_m if y_m is None else y_m])


@dataclass(frozen=True)
class CourseLayout:
    """Everything drawn for one episode."""

    cars: tuple[CarPlacement, ...]
    street_plan: int
    facade_tint: tuple[tuple[float, float, float], ...]
    foliage_tint: tuple[float, float, float]
    road_material: int
    sun_azimuth_deg: float
    sun_elevation_deg: float
    sun_intensity: float
    ambient: float
    track_half_width_m: float = 5.0
    fog_visibility_m: float = 0.0
    props: tuple[PropPlacement, ...] = ()
    car_in_use: tuple[bool, ...] = ()
    """Per car slot: parked this episode (empty: every slot, the paper's course)."""

    def cars_in_use(self) -> tuple[CarPlacement, ...]:
        return tuple(c for i, c in enumerate(self.cars) if not self.car_in_use or self.car_in_use[i])

    def footprints(self) -> list[np.ndarray]:
        """(4, 2) corners of every obstacle this episode (props at their start), for plots."""
        return [c.footprint() for c in self.cars_in_use()] + [p.footprint() for p in self.props]

    def to_dict(self) -> dict:
        return {
            "cars": [
                {"x_m": c.x_m, "y_m": c.y_m, "yaw_deg": c.yaw_deg, "model": CAR_MODELS[c.model].name}
                for c in self.cars_in_use()
            ],
            "props": [
                {"kind": p.kind, "x_m": p.x_m, "y_m": p.y_m, "moving": p.moving} for p in self.props
            ],
            "track_half_width_m": self.track_half_width_m,
            "fog_visibility_m": self.fog_visibility_m,
            "street_plan": self.street_plan,
            "road_material": self.road_material,
            "sun_azimuth_deg": self.sun_azimuth_deg,
            "sun_elevation_deg": self.sun_elevation_deg,
        }


def _rgb(values: np.ndarray) -> tuple[float, float, float]:
    """An RGB triple of Python floats from a 3-element array."""
    return cast("tuple[float, float, float]", tuple(float(v) for v in values))


def sample_layout(
    config: CourseConfig,
    rng: np.random.Generator,
    n_plans: int,
    n_facades: int,
    n_roads: int,
    car_lateral_m: list[float] | None = None,
    car_yaw_deg: list[float] | None = None,
) -> CourseLayout:
    """Draw one course. `car_lateral_m` / `car_yaw_deg` pin the cars (tests, hand-made courses)."""
    n_cars = len(config.car_x_m)
    for name, pinned in (("car_lateral_m", car_lateral_m), ("car_yaw_deg", car_yaw_deg)):
        if pinned is not None and len(pinned) != n_cars:
            raise ValueError(f"reset option {name} needs {n_cars} values (one per car), got {len(pinned)}")
        if pinned is not None and not np.all(np.isfinite(np.asarray(pinned, float))):
            raise ValueError(f"reset option {name} must hold finite numbers, got {list(pinned)}")
    lateral = rng.uniform(-config.car_lateral_range_m, config.car_lateral_range_m, n_cars)
    yaw = rng.uniform(-config.car_yaw_jitter_deg, config.car_yaw_jitter_deg, n_cars)
    models = rng.integers(0, len(CAR_MODELS), n_cars)
    paints = rng.integers(0, len(CAR_PAINTS), n_cars)
    paint_jitter = rng.uniform(0.85, 1.1, (n_cars, 3))
    if car_lateral_m is not None:
        lateral = np.asarray(car_lateral_m, float)
    if car_yaw_deg is not None:
        yaw = np.asarray(car_yaw_deg, float)
    cars = tuple(
        CarPlacement(
            x_m=float(config.car_x_m[i]),
            y_m=float(lateral[i]),
            yaw_deg=float(yaw[i]),
            model=int(models[i]),
            paint=_rgb(np.clip(np.array(CAR_PAINTS[paints[i]]) * paint_jitter[i], 0, 1)),
        )
        for i in range(n_cars)
    )
    layout = CourseLayout(
        cars=cars,
        street_plan=int(rng.integers(0, n_plans)),
        facade_tint=tuple(_rgb(t) for t in rng.uniform(0.7, 1.0, (n_facades, 3))),
        foliage_tint=_rgb(rng.uniform(0.65, 1.0, 3)),
        road_material=int(rng.integers(0, n_roads)),
        sun_azimuth_deg=float(rng.uniform(0, 360)),
        sun_elevation_deg=float(rng.uniform(25, 70)),
        sun_intensity=float(rng.uniform(0.45, 0.85)),
        ambient=float(rng.uniform(0.25, 0.45)),
    )
    layout = _lit(layout, config.lighting, rng)
    layout = dataclasses.replace(layout, track_half_width_m=config.track_half_width_m,
                                 fog_visibility_m=config.fog_visibility_m)
    return _beyond_the_paper(layout, config, rng)


def _beyond_the_paper(layout: CourseLayout, config: CourseConfig, rng: np.random.Generator) -> CourseLayout:
    """The draws a course file can add (car count, props, track width, fog). They come after every draw of the
    paper's course and only when asked for, so a course without them is the paper's draw for draw."""
    changes: dict = {}
    if config.car_count:
        lo, hi = config.car_count
        n = int(rng.integers(lo, hi + 1))
        keep = set(rng.choice(len(layout.cars), size=n, replace=False).tolist())
        changes["car_in_use"] = tuple(i in keep for i in range(len(layout.cars)))
    if config.track_half_width_range_m:
        narrow, wide = config.track_half_width_range_m
        changes["track_half_width_m"] = float(rng.uniform(narrow, wide))
    if config.fog_probability > 0 and rng.random() < config.fog_probability:
        near, far = config.fog_visibility_range_m
        changes["fog_visibility_m"] = float(rng.uniform(near, far))
    if config.fixed_props or config.prop_count[1] > 0:
        in_use = changes.get("car_in_use", ())
        cars = tuple(c for i, c in enumerate(layout.cars) if not in_use or in_use[i])
        track = changes.get("track_half_width_m", layout.track_half_width_m)
        changes["props"] = _draw_props(config, cars, track, rng)
    return dataclasses.replace(layout, **changes) if changes else layout


def _mover(kind: str, y: float, track: float, rng: np.random.Generator) -> dict:
    """Where a moving prop goes: a person crosses towards the far side, a van pulls out 1.5-2.5 m."""
    side = 1.0 if y >= 0 else -1.0
    crossing = kind == "person"
    end = -side * float(rng.uniform(0.5, track - 0.5)) if crossing else y - side * float(rng.uniform(1.5, 2.5))
    return {"end_y_m": end, "speed_mps": MOVING_KINDS[kind], "trigger_m": float(rng.uniform(8.0, 16.0))}


def _draw_props(config: CourseConfig, cars: tuple[CarPlacement, ...], track: float,
                rng: np.random.Generator) -> tuple[PropPlacement, ...]:
    """The fixed props, then lo..hi drawn ones, each at least min_gap_m clear along x of every other obstacle."""
    taken = [(c.x_m - c.spec.length_m / 2, c.x_m + c.spec.length_m / 2) for c in cars]
    props = []
    for kind, x, y, moving in config.fixed_props:
        paint = PROP_PAINTS[kind][int(rng.integers(0, len(PROP_PAINTS[kind])))]
        motion = _mover(kind, y, track, rng) if moving and kind in MOVING_KINDS else {}
        props.append(PropPlacement(kind, x, y, 0.0, paint, **motion))
        half = PROP_KINDS[kind].length_m / 2
        taken.append((x - half, x + half))
    lo, hi = config.prop_count
    pool = prop_pool(config)
    used = {k: sum(p.kind == k for p in props) for k in PROP_KINDS}
    for _ in range(int(rng.integers(lo, hi + 1))):
        kind = config.prop_kinds[int(rng.integers(0, len(config.prop_kinds)))]
        spec = PROP_KINDS[kind]
        half_l, half_w = spec.length_m / 2, spec.width_m / 2
        lateral = min(config.prop_lateral_range_m, max(track - half_w - 0.1, 0.0))
        for _attempt in range(20):
            x = float(rng.uniform(FIRST_PROP_X_M, config.length_m - 2.0))
            if all(x + half_l + config.min_gap_m <= a or x - half_l - config.min_gap_m >= b for a, b in taken):
                break
        else:
            continue  # no free gap for it: the street is full
        if used[kind] >= pool[kind]:
            continue
        y = float(rng.uniform(-lateral, lateral))
        yaw = float(rng.uniform(-config.car_yaw_jitter_deg, config.car_yaw_jitter_deg))
        paint = PROP_PAINTS[kind][int(rng.integers(0, len(PROP_PAINTS[kind])))]
        moves = kind in MOVING_KINDS and rng.random() < config.moving_fraction
        motion = _mover(kind, y, track, rng) if moves else {}
        props.append(PropPlacement(kind, x, y, yaw, paint, **motion))
        taken.append((x - half_l, x + half_l))
        used[kind] += 1
    return tuple(props)


def _lit(layout: CourseLayout, lighting: str, rng: np.random.Generator) -> CourseLayout:
    """The layout under a light preset. The daylight draws above are mapped, not redrawn, so that a daylight
    course is the paper's course draw for draw; only "random" draws once more (after everything else)."""
    if lighting == "random":
        lighting = ("daylight", "overcast", "dusk")[int(rng.integers(0, 3))]
    if lighting == "overcast":  # a flat, dim sun; bright sky light
        return dataclasses.replace(layout, sun_intensity=0.3 * layout.sun_intensity,
                                   ambient=0.55 + 0.5 * (layout.ambient - 0.25))
    if lighting == "dusk":  # a low, weak sun (4-12 deg) and dark ambient light
        return dataclasses.replace(layout, sun_elevation_deg=4 + (layout.sun_elevation_deg - 25) * 8 / 45,
                                   sun_intensity=0.35 * layout.sun_intensity, ambient=0.3 * layout.ambient)
    return layout
