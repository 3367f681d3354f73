"""The MuJoCo street scene: MJCF text, built once per environment, and the per-episode layout applier.

World frame: x down the street (start x = 0), y lateral (left +), z up. Static scenery (road, sidewalks,
lawns, houses, trees) belongs to the world body; cars are mocap bodies in a pool (one per car slot and car
model) and are parked far behind the start when unused; the drone is a free body with four rotor thrusts.

Collision filtering: the drone's sphere has contype 1, everything solid in the world has conaffinity 1 and
contype 0, so the only contacts MuJoCo ever generates involve the drone: any contact is a collision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from monoavoid.sim.config import EnvConfig
from monoavoid.sim.course import CAR_MODELS, PROP_KINDS, CourseLayout, prop_pool
from monoavoid.sim.meshes import Mesh
from monoavoid.sim.textures import FACADE_STYLES, ROAD_SHADES, build_texture_assets

DRONE_VISUAL_GROUP = 2  # hidden from the drone's own camera, shown in the chase view
HIDDEN_GROUP = 5  # unused cars and street plans: skipped by every view
COLLISION_GROUP = 3  # collision-only geoms: never drawn (MjvOption shows groups 0-2 by default)
CAR_CLEARANCE_M = 0.22
CHASE_SIZE_PX = (512, 288)
PARKED_X_M = -400.0  # unused cars wait here, far behind the camera
SOLID = 'contype="0" conaffinity="1"'
VISUAL = 'contype="0" conaffinity="0"'
# Houses and trees stand beyond the road (>= 5 m past the largest allowed track), so the out-of-bounds check
# always ends an episode before the drone could touch them: they are drawn but not collided with.
UNREACHABLE = VISUAL


N_SCENERY_VARIANTS = 6  # street plans (house and tree placements); each episode shows one


@dataclass(frozen=True)
class StaticLayout:
    """Houses and trees of one street plan."""

    houses: tuple[tuple[float, float, float, float, float, int], ...]  # x, y, half_x, half_y, half_z, facade
    trees: tuple[tuple[float, float, float], ...]  # x, y, crown radius


def static_layout(config: EnvConfig, variant: int) -> StaticLayout:
    """Street plan `variant` (a fixed draw: the plans are part of the model, the episode picks one)."""
    course = config.course
    start, end = -40.0, course.length_m + 45.0
    houses = []
    trees = []
    rng = np.random.default_rng(1000 + variant)
    for side in (1.0, -1.0):
        x = start + rng.uniform(0, 4)
        while x < end:
            half_x = rng.uniform(4.0, 6.5)
            half_y = rng.uniform(4.0, 5.5)
            half_z = rng.uniform(2.8, 4.2)
            front = course.road_half_width_m + rng.uniform(9.5, 13.0)
            facade = int(rng.integers(0, len(FACADE_STYLES)))
            houses.append((x + half_x, side * (front + half_y), half_x, half_y, half_z, facade))
            x += 2 * half_x + rng.uniform(3.0, 7.0)
        x = start + rng.uniform(0, 8)
        while x < end:
            trees.append((x, side * (course.road_half_width_m + rng.uniform(5.0, 8.0)), rng.uniform(1.2, 2.1)))
            x += rng.uniform(7.0, 16.0)
    return StaticLayout(tuple(houses), tuple(trees))


def scenery_meshes(config: EnvConfig, variant: int) -> dict[str, Mesh]:
    """Merged meshes of one street plan: one per facade style, roofs, tree crowns, trunks."""
    layout = static_layout(config, variant)
    meshes = {f"facade{f}": Mesh() for f in range(len(FACADE_STYLES))}
    meshes.update(roofs=Mesh(), crowns=Mesh(), trunks=Mesh())
    for x, y, hx, hy, hz, facade in layout.houses:
        # The facade texture shows one two-storey front, about 9 m wide: repeat it along long walls.
        meshes[f"facade{facade}"].add_box((x, y, hz), (hx, hy, hz), uv_scale=(1 / 9.0, 0.0), top=False)
        meshes["roofs"].add_gable_roof((x, y, 2 * hz), hx + 0.4, hy + 0.4, 2.2)
    for x, y, r in layout.trees:
        meshes["trunks"].add_cylinder((x, y, 1.3), 0.16, 1.3, sides=6)
        meshes["crowns"].add_ellipsoid((x, y, 2.4 + r), (r, r, 1.25 * r))
    return meshes


def car_meshes(model_index: int) -> dict[str, Mesh]:
    """Visual meshes of one car model in its body frame: paint, glass, dark (wheels, bumpers), lights."""
    spec = CAR_MODELS[model_index]
    half_l, half_w = spec.length_m / 2, spec.width_m / 2
    body_top = CAR_CLEARANCE_M + 0.55 * (spec.height_m - CAR_CLEARANCE_M)
    cabin_half_h = (spec.height_m - body_top) / 2
    cabin_x = -0.05 * spec.length_m
    paint, glass, dark, lights = Mesh(), Mesh(), Mesh(), Mesh()
    paint.add_box((0, 0, (body_top + CAR_CLEARANCE_M) / 2), (half_l, half_w, (body_top - CAR_CLEARANCE_M) / 2),
                  bottom=True)
    glass.add_box((cabin_x, 0, body_top + cabin_half_h), (0.27 * spec.length_m, 0.9 * half_w, cabin_half_h), top=False)
    paint.add_box((cabin_x, 0, spec.height_m - 0.025), (0.28 * spec.length_m, 0.92 * half_w, 0.03), bottom=True)
    wheel_r = 0.32
    for sx in (-1, 1):
        for sy in (-1, 1):
            dark.add_cylinder((sx * 0.33 * spec.length_m, sy * (half_w - 0.14), wheel_r), wheel_r, 0.11, axis="y")
        dark.add_box((sx * (half_l + 0.01), 0, CAR_CLEARANCE_M + 0.1), (0.04, half_w * 0.98, 0.08))
        for sy in (-1, 1):
            lights.add_box((sx * (half_l + 0.012), sy * (half_w - 0.3), body_top - 0.12), (0.015, 0.16, 0.06))
    return {"paint": paint, "glass": glass, "dark": dark, "lights": lights}


def _fmt(*values: float) -> str:
    return " ".join(f"{v:.4g}" for v in values)


def _car_body(slot: int, model_index: int) -> str:
    """A pool car: two collision boxes (never drawn) and four visual meshes (drawn when the car is in use)."""
    spec = CAR_MODELS[model_index]
    half_l, half_w = spec.length_m / 2, spec.width_m / 2
    body_top = CAR_CLEARANCE_M + 0.55 * (spec.height_m - CAR_CLEARANCE_M)
    cabin_half_h = (spec.height_m - body_top) / 2
    name = f"car{slot}_{model_index}"
    parked = _fmt(PARKED_X_M - 12 * (slot * len(CAR_MODELS) + model_index), 0, 0)
    collide = f'group="{COLLISION_GROUP}" rgba="1 0 1 0.3" {SOLID}'
    geoms = [
        f'<geom name="{name}_body" type="box" size="{_fmt(half_l, half_w, (body_top - CAR_CLEARANCE_M) / 2)}" '
        f'pos="0 0 {(body_top + CAR_CLEARANCE_M) / 2:.4g}" {collide}/>',
        f'<geom name="{name}_cabin" type="box" size="{_fmt(0.27 * spec.length_m, 0.9 * half_w, cabin_half_h)}" '
        f'pos="{-0.05 * spec.length_m:.4g} 0 {body_top + cabin_half_h:.4g}" {collide}/>',
    ]
    for part, material in (("paint", "paint"), ("glass", "glass"), ("dark", "tyre"), ("lights", "taillight")):
        geoms.append(
            f'<geom name="{name}_{part}" type="mesh" mesh="carmodel{model_index}_{part}" material="{material}" '
            f'group="{HIDDEN_GROUP}" {VISUAL}/>'
        )
    return f'<body name="{name}" mocap="true" pos="{parked}">' + "".join(geoms) + "</body>"


def _prop_geoms(kind: str) -> list[tuple[str, str]]:
    """(part, MJCF geom attributes) of one prop kind in its body frame; the "main" part takes the paint.

    Every part is solid: a prop is drawn and collided with as the same primitives (no meshes)."""
    spec = PROP_KINDS[kind]
    if kind == "post":
        return [("main", f'type="cylinder" size="0.12 {spec.height_m / 2:.4g}" pos="0 0 {spec.height_m / 2:.4g}"'),
                ("lamp", f'type="box" size="0.35 0.12 0.06" pos="0.2 0 {spec.height_m - 0.06:.4g}" '
                         'rgba="0.9 0.9 0.8 1"')]
    if kind == "bin":
        return [("main", 'type="box" size="0.35 0.35 0.5" pos="0 0 0.5"'),
                ("lid", 'type="box" size="0.37 0.37 0.075" pos="0 0 1.075" rgba="0.12 0.12 0.12 1"')]
    if kind == "person":
        return [("main", 'type="capsule" fromto="0 0 0.3 0 0 1.3" size="0.25"'),
                ("head", 'type="sphere" size="0.12" pos="0 0 1.63" rgba="0.85 0.65 0.5 1"')]
    if kind == "van":
        return [("main", 'type="box" size="2.6 1.0 1.025" pos="0 0 1.275"'),
                ("glass", 'type="box" size="0.05 0.9 0.35" pos="2.6 0 1.75" rgba="0.12 0.16 0.2 1"'),
                ("wheels", 'type="cylinder" size="0.33 1.02" pos="1.6 0 0.33" euler="90 0 0" rgba="0.06 0.06 0.06 1"'),
                ("wheels2", 'type="cylinder" size="0.33 1.02" pos="-1.6 0 0.33" euler="90 0 0" '
                            'rgba="0.06 0.06 0.06 1"')]
    return [("main", 'type="box" size="2.9 1.25 1.5" pos="-1.1 0 1.9"'),  # truck: the cargo box, then the cab
            ("cab", 'type="box" size="1.05 1.2 1.2" pos="2.95 0 1.6" rgba="0.8 0.8 0.82 1"'),
            ("glass", 'type="box" size="0.05 1.05 0.4" pos="4.0 0 2.2" rgba="0.12 0.16 0.2 1"'),
            ("wheels", 'type="cylinder" size="0.45 1.27" pos="2.6 0 0.45" euler="90 0 0" rgba="0.06 0.06 0.06 1"'),
            ("wheels2", 'type="cylinder" size="0.45 1.27" pos="-2.6 0 0.45" euler="90 0 0" rgba="0.06 0.06 0.06 1"')]


def _prop_parked(kind_index: int, slot: int) -> tuple[float, float, float]:
    return (PARKED_X_M - 150.0 - 12 * (kind_index * 12 + slot), 30.0, 0.0)


def _prop_body(kind: str, slot: int) -> str:
    """A pool prop: hidden until a layout places it. Compiled solid (MuJoCo's broad phase filters bodies by the
    contype/conaffinity their geoms had when compiled); apply_layout turns an unused one's geoms off."""
    name = f"prop_{kind}{slot}"
    parked = _fmt(*_prop_parked(list(PROP_KINDS).index(kind), slot))
    geoms = [f'<geom name="{name}_{part}" {attributes} group="{HIDDEN_GROUP}" {SOLID}/>'
             for part, attributes in _prop_geoms(kind)]
    return f'<body name="{name}" mocap="true" pos="{parked}">' + "".join(geoms) + "</body>"


def _drone_body(config: EnvConfig) -> str:
    drone = config.drone
    arm = drone.arm_m / math.sqrt(2)
    # Diagonal inertia of a 1 kg quad (AirSim's default: Ixx = Iyy ~ 0.0067, Izz ~ 0.0123, scaled by mass).
    ixx = 0.0067 * drone.mass_kg
    izz = 0.0123 * drone.mass_kg
    geoms = [
        f'<geom type="box" size="0.09 0.06 0.03" rgba="0.15 0.15 0.18 1" group="{DRONE_VISUAL_GROUP}" {VISUAL}/>',
        f'<geom name="drone_collision" type="sphere" size="{drone.collision_radius_m}" rgba="0 0 0 0" group="4" '
        'contype="1" conaffinity="0"/>',
    ]
    sites = []
    for i, (sx, sy) in enumerate(((1, -1), (-1, -1), (-1, 1), (1, 1))):
        x, y = sx * arm, sy * arm
        geoms.append(
            f'<geom type="capsule" fromto="0 0 0 {_fmt(x, y, 0)}" size="0.012" rgba="0.2 0.2 0.2 1" '
            f'group="{DRONE_VISUAL_GROUP}" {VISUAL}/>'
        )
        geoms.append(
            f'<geom type="cylinder" size="0.11 0.004" pos="{_fmt(x, y, 0.03)}" rgba="0.6 0.8 1 0.35" '
            f'group="{DRONE_VISUAL_GROUP}" {VISUAL}/>'
        )
        sites.append(f'<site name="rotor{i}" pos="{_fmt(x, y, 0.03)}" size="0.01"/>')
    return (
        f'<body name="drone" pos="0 0 {config.course.altitude_m}">'
        '<freejoint name="drone_free"/>'
        f'<inertial pos="0 0 0" mass="{drone.mass_kg}" diaginertia="{_fmt(ixx, ixx, izz)}"/>'
        + "".join(geoms)
        + "".join(sites)
        + "</body>"
    )


def rotor_layout(config: EnvConfig) -> tuple[np.ndarray, np.ndarray]:
    """Rotor (x, y) positions (4, 2) in the body frame and their yaw-torque signs (4,)."""
    arm = config.drone.arm_m / math.sqrt(2)
    positions = np.array([[arm, -arm], [-arm, -arm], [-arm, arm], [arm, arm]])
    spin = np.array([1.0, -1.0, 1.0, -1.0])  # front-right and rear-left spin one way, the others the other
    return positions, spin


def build_scene_xml(config: EnvConfig) -> tuple[str, dict[str, bytes]]:
    """The MJCF text and its texture assets."""
    course, cam, drone = config.course, config.camera, config.drone
    length = course.length_m
    x_lo, x_hi = -45.0, length + 50.0
    x_mid, x_half = (x_lo + x_hi) / 2, (x_hi - x_lo) / 2
    road_w = course.road_half_width_m
    sidewalk_w = 2.5

    assets = build_texture_assets()
    textures = []
    materials = []
    for i in range(len(ROAD_SHADES)):
        textures.append(f'<texture name="road{i}" type="2d" file="road{i}.png"/>')
        materials.append(f'<material name="road{i}" texture="road{i}" texrepeat="{x_half / 6:.4g} 1" specular="0.1"/>')
    for i in range(len(FACADE_STYLES)):
        textures.append(f'<texture name="facade{i}" type="2d" file="facade{i}.png"/>')
        materials.append(f'<material name="facade{i}" texture="facade{i}" specular="0.05"/>')
    textures += [
        '<texture name="sidewalk" type="2d" file="sidewalk.png"/>',
        '<texture name="grass" type="2d" file="grass.png"/>',
        '<texture name="roof" type="2d" file="roof.png"/>',
        '<texture name="foliage" type="2d" file="foliage.png"/>',
        '<texture name="bark" type="2d" file="bark.png"/>',
        '<texture name="sky" type="skybox" builtin="gradient" rgb1="0.45 0.65 0.9" rgb2="0.92 0.95 1" '
        'width="512" height="512"/>',
    ]
    materials += [
        f'<material name="sidewalk" texture="sidewalk" texrepeat="{x_half / 1.5:.4g} 1" specular="0.05"/>',
        '<material name="grass" texture="grass" texrepeat="40 20" specular="0"/>',
        '<material name="roof" texture="roof" specular="0.05"/>',
        '<material name="foliage" texture="foliage" specular="0"/>',
        '<material name="bark" texture="bark" specular="0"/>',
        '<material name="paint" specular="0.6" shininess="0.6" reflectance="0"/>',
        '<material name="glass" rgba="0.12 0.16 0.2 1" specular="0.8" shininess="0.9"/>',
        '<material name="tyre" rgba="0.06 0.06 0.06 1" specular="0.1"/>',
        '<material name="taillight" rgba="0.8 0.05 0.05 1" specular="0.5" emission="0.3"/>',
    ]
    meshes = []
    for model_index in range(len(CAR_MODELS)):
        for part, mesh in car_meshes(model_index).items():
            meshes.append(mesh.mjcf(f"carmodel{model_index}_{part}"))

    world = [
        '<light name="sun" directional="true" castshadow="false" pos="0 0 50" dir="0.3 0.2 -1" '
        'diffuse="0.7 0.7 0.7" specular="0.2 0.2 0.2"/>',
        f'<geom name="ground" type="plane" size="{_fmt(x_half + 60, 80, 40)}" pos="{_fmt(x_mid, 0, 0)}" '
        f'material="grass" {SOLID}/>',
        f'<geom name="road" type="plane" size="{_fmt(x_half, road_w, 12)}" pos="{_fmt(x_mid, 0, 0.005)}" '
        f'material="road0" {SOLID}/>',
    ]
    for side in (1, -1):
        world.append(
            f'<geom name="sidewalk_{"l" if side > 0 else "r"}" type="box" size="{_fmt(x_half, sidewalk_w / 2, 0.075)}" '
            f'pos="{_fmt(x_mid, side * (road_w + sidewalk_w / 2), 0.075)}" material="sidewalk" {SOLID}/>'
        )
    scenery_materials = {f"facade{f}": f"facade{f}" for f in range(len(FACADE_STYLES))}
    scenery_materials.update(roofs="roof", crowns="foliage", trunks="bark")
    for variant in range(N_SCENERY_VARIANTS):
        group = 0 if variant == 0 else HIDDEN_GROUP
        for part, mesh in scenery_meshes(config, variant).items():
            meshes.append(mesh.mjcf(f"plan{variant}_{part}"))
            world.append(
                f'<geom name="plan{variant}_{part}" type="mesh" mesh="plan{variant}_{part}" '
                f'material="{scenery_materials[part]}" rgba="1 1 1 1" group="{group}" {UNREACHABLE}/>'
            )
    # Buildings closing the street at both ends so the view down the street is never empty sky.
    for x in (x_lo - 5.0, x_hi + 5.0):
        world.append(
            f'<geom type="box" size="{_fmt(5, 30, 7)}" pos="{_fmt(x, 0, 7)}" material="facade2" {SOLID}/>'
        )
    for slot in range(len(course.car_x_m)):
        for model_index in range(len(CAR_MODELS)):
            world.append(_car_body(slot, model_index))
    for kind, count in prop_pool(course).items():
        for slot in range(count):
            world.append(_prop_body(kind, slot))
    world.append(_drone_body(config))
    world.append(f'<camera name="front" mode="fixed" fovy="{cam.vertical_fov_deg:.6f}"/>')
    world.append(f'<camera name="chase" mode="fixed" fovy="{60.0:.6f}"/>')

    actuators = []
    _, spin = rotor_layout(config)
    for i in range(4):
        actuators.append(
            f'<general name="rotor{i}" site="rotor{i}" gear="0 0 1 0 0 {spin[i] * drone.yaw_torque_per_thrust_m:.5g}" '
            f'ctrllimited="true" ctrlrange="0 {drone.max_thrust_per_rotor_n}" dyntype="filter" '
            f'dynprm="{drone.motor_time_constant_s}" gainprm="1" biastype="none"/>'
        )

    off_w = max(cam.width_px, CHASE_SIZE_PX[0])
    off_h = max(cam.height_px, CHASE_SIZE_PX[1])
    xml = f"""<mujoco model="monoavoid_street_course">
  <compiler angle="degree"/>
  <option timestep="{config.physics_dt_s:.6g}" integrator="implicitfast"/>
  <statistic extent="50" center="{_fmt(length / 2, 0, 1)}"/>
  <visual>
    <global offwidth="{off_w}" offheight="{off_h}"/>
    <quality shadowsize="0" offsamples="0" numslices="10" numstacks="6"/>
    <map znear="0.002" zfar="4" haze="0.25"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
    <rgba haze="0.85 0.9 0.95 1"/>
  </visual>
  <asset>
    {"".join(meshes)}
    {"".join(textures)}
    {"".join(materials)}
  </asset>
  <worldbody>
    {"".join(world)}
  </worldbody>
  <actuator>
    {"".join(actuators)}
  </actuator>
</mujoco>"""
    return xml, assets


class SceneHandles:
    """Ids of what the episode layout touches, looked up once."""

    def __init__(self, model: mujoco.MjModel, config: EnvConfig) -> None:
        def gid(name: str) -> int:
            return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)

        def mid(name: str) -> int:
            return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, name)

        def body(name: str) -> int:
            return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)

        models = range(len(CAR_MODELS))
        self.n_slots = len(config.course.car_x_m)
        self.car_mocap = np.array([[model.body_mocapid[body(f"car{s}_{m}")] for m in models]
                                   for s in range(self.n_slots)])
        parts = ("paint", "glass", "dark", "lights")
        self.car_visual_geoms = [[np.array([gid(f"car{s}_{m}_{p}") for p in parts]) for m in models]
                                 for s in range(self.n_slots)]
        self.car_solid_geoms = [[np.array([gid(f"car{s}_{m}_body"), gid(f"car{s}_{m}_cabin")]) for m in models]
                                for s in range(self.n_slots)]
        self.car_paint_geoms = [[gid(f"car{s}_{m}_paint") for m in models] for s in range(self.n_slots)]
        self.plan_facades = [[gid(f"plan{v}_facade{f}") for f in range(len(FACADE_STYLES))]
                             for v in range(N_SCENERY_VARIANTS)]
        self.plan_geoms = [
            np.array(self.plan_facades[v] + [gid(f"plan{v}_{p}") for p in ("roofs", "crowns", "trunks")])
            for v in range(N_SCENERY_VARIANTS)
        ]
        self.plan_crowns = [gid(f"plan{v}_crowns") for v in range(N_SCENERY_VARIANTS)]
        self.road = gid("road")
        self.road_materials = [mid(f"road{i}") for i in range(len(ROAD_SHADES))]
        self.sun = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_LIGHT, "sun")
        self.collision_geom = gid("drone_collision")
        self.drone_body = body("drone")
        self.front_camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "front")
        self.chase_camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "chase")
        self.prop_mocap: dict[str, list[int]] = {}
        self.prop_geoms: dict[str, list[np.ndarray]] = {}
        self.prop_paint_geoms: dict[str, list[int]] = {}
        for kind, count in prop_pool(config.course).items():
            prop_parts = [part for part, _ in _prop_geoms(kind)]
            self.prop_mocap[kind] = [int(model.body_mocapid[body(f"prop_{kind}{i}")]) for i in range(count)]
            self.prop_geoms[kind] = [np.array([gid(f"prop_{kind}{i}_{p}") for p in prop_parts]) for i in range(count)]
            self.prop_paint_geoms[kind] = [gid(f"prop_{kind}{i}_main") for i in range(count)]
        self.geom_names = {i: model.geom(i).name for i in range(model.ngeom)}
        self.n_facades = len(FACADE_STYLES)
        self.n_plans = N_SCENERY_VARIANTS


def _quat_z(yaw_deg: float) -> tuple[float, float, float, float]:
    half = math.radians(yaw_deg) / 2
    return (math.cos(half), 0.0, 0.0, math.sin(half))


def apply_layout(model: mujoco.MjModel, data: mujoco.MjData, handles: SceneHandles,
                 layout: CourseLayout) -> list[int]:
    """Move cars and props, show one street plan, tint and light the scene for one episode (no model rebuild).
    Returns the mocap id of each of `layout.props` (what `move_props` moves)."""
    for slot, car in enumerate(layout.cars):
        slot_used = not layout.car_in_use or layout.car_in_use[slot]
        for model_index in range(len(CAR_MODELS)):
            mocap = handles.car_mocap[slot, model_index]
            in_use = slot_used and model_index == car.model
            model.geom_group[handles.car_visual_geoms[slot][model_index]] = 0 if in_use else HIDDEN_GROUP
            model.geom_conaffinity[handles.car_solid_geoms[slot][model_index]] = 1 if in_use else 0
            if in_use:
                data.mocap_pos[mocap] = (car.x_m, car.y_m, 0.0)
                data.mocap_quat[mocap] = _quat_z(car.yaw_deg)
                model.geom_rgba[handles.car_paint_geoms[slot][model_index]] = (*car.paint, 1.0)
            else:
                data.mocap_pos[mocap] = (PARKED_X_M - 12 * (slot * len(CAR_MODELS) + model_index), 0.0, 0.0)
                data.mocap_quat[mocap] = (1.0, 0.0, 0.0, 0.0)
    prop_mocaps = _place_props(model, data, handles, layout)
    for plan in range(handles.n_plans):
        model.geom_group[handles.plan_geoms[plan]] = 0 if plan == layout.street_plan else HIDDEN_GROUP
    for facade, geom in enumerate(handles.plan_facades[layout.street_plan]):
        model.geom_rgba[geom, :3] = layout.facade_tint[facade]
    model.geom_rgba[handles.plan_crowns[layout.street_plan], :3] = layout.foliage_tint
    model.geom_matid[handles.road] = handles.road_materials[layout.road_material]
    az, el = math.radians(layout.sun_azimuth_deg), math.radians(layout.sun_elevation_deg)
    model.light_dir[handles.sun] = (-math.cos(el) * math.cos(az), -math.cos(el) * math.sin(az), -math.sin(el))
    model.light_diffuse[handles.sun] = (layout.sun_intensity,) * 3
    model.vis.headlight.ambient[:] = (layout.ambient,) * 3
    return prop_mocaps


def _place_props(model: mujoco.MjModel, data: mujoco.MjData, handles: SceneHandles,
                 layout: CourseLayout) -> list[int]:
    """Pool props in use take their place, group 0 and collisions on; the rest wait parked and hidden."""
    next_slot = dict.fromkeys(handles.prop_mocap, 0)
    mocaps = []
    for prop in layout.props:
        slot = next_slot[prop.kind]
        next_slot[prop.kind] += 1
        mocap = handles.prop_mocap[prop.kind][slot]
        data.mocap_pos[mocap] = (prop.x_m, prop.y_m, 0.0)
        data.mocap_quat[mocap] = _quat_z(prop.yaw_deg)
        model.geom_group[handles.prop_geoms[prop.kind][slot]] = 0
        model.geom_conaffinity[handles.prop_geoms[prop.kind][slot]] = 1
        model.geom_rgba[handles.prop_paint_geoms[prop.kind][slot]] = (*prop.paint, 1.0)
        mocaps.append(mocap)
    for kind_index, (kind, slots) in enumerate(handles.prop_mocap.items()):
        for slot in range(next_slot[kind], len(slots)):
            data.mocap_pos[slots[slot]] = _prop_parked(kind_index, slot)
            model.geom_group[handles.prop_geoms[kind][slot]] = HIDDEN_GROUP
            model.geom_conaffinity[handles.prop_geoms[kind][slot]] = 0
    return mocaps


def move_props(data: mujoco.MjData, layout: CourseLayout, prop_mocaps: list[int], started_at_s: list[float | None],
               drone_x_m: float, time_s: float) -> None:
    """Advance the moving props: each starts across the street when the drone is its `trigger_m` short of it
    and stops at its `end_y_m`. `started_at_s` (one per prop, None until it starts) is the caller's state."""
    for i, prop in enumerate(layout.props):
        if prop.end_y_m is None:
            continue
        if started_at_s[i] is None:
            if drone_x_m < prop.x_m - prop.trigger_m:
                continue
            started_at_s[i] = time_s
        start = started_at_s[i]
        assert start is not None
        travel = abs(prop.end_y_m - prop.y_m)
        moved = min(prop.speed_mps * (time_s - start), travel)
        direction = 1.0 if prop.end_y_m >= prop.y_m else -1.0
        data.mocap_pos[prop_mocaps[i], 1] = prop.y_m + direction * moved
