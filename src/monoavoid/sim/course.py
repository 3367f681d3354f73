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

    def to_dict(self) -> dict:
        return {
            "cars": [
                {"x_m": c.x_m, "y_m": c.y_m, "yaw_deg": c.yaw_deg, "model": CAR_MODELS[c.model].name}
                for c in self.cars
            ],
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
    return _lit(layout, config.lighting, rng)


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
