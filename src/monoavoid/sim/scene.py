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
from monoavoid.sim.course import CAR_MODELS, CourseLayout
from monoavoid.sim.textures import FACADE_STYLES, ROAD_SHADES, build_texture_assets

DRONE_VISUAL_GROUP = 2  # hidden from the drone's own camera, shown in the chase view
HIDDEN_GROUP = 5  # parked (unused) cars: skipped by every view, which saves most of the render time
CHASE_SIZE_PX = (512, 288)
PARKED_X_M = -400.0  # unused cars wait here, far behind the camera
SOLID = 'contype="0" conaffinity="1"'
VISUAL = 'contype="0" conaffinity="0"'
# Houses and trees stand beyond the road (>= 5 m past the largest allowed track), so the out-of-bounds check
# always ends an episode before the drone could touch them: leaving them out of collision detection halves
# the cost of a physics step.
UNREACHABLE = VISUAL


@dataclass(frozen=True)
class StaticLayout:
    """Fixed positions of houses and trees (episode draws shift and tint them)."""

    houses: tuple[tuple[float, float, float, float, float], ...]  # x, y, half_x, half_y, half_z
    trees: tuple[tuple[float, float, float], ...]  # x, y, crown radius


def static_layout(config: EnvConfig) -> StaticLayout:
    course = config.course
    start, end = -40.0, course.length_m + 45.0
    houses = []
    trees = []
    rng = np.random.default_rng(7)  # fixed street plan; per-episode variety comes from CourseLayout
    for side in (1.0, -1.0):
        x = start
        while x < end:
            half_x = rng.uniform(4.0, 6.0)
            half_z = rng.uniform(2.8, 4.2)
            front = course.road_half_width_m + 10.0 + rng.uniform(0, 2.0)
            houses.append((x + half_x, side * (front + 4.5), half_x, 4.5, half_z))
            x += 2 * half_x + rng.uniform(3.0, 6.0)
        x = start + rng.uniform(0, 6)
        while x < end:
            trees.append((x, side * (course.road_half_width_m + rng.uniform(5.0, 7.5)), rng.uniform(1.3, 2.0)))
            x += rng.uniform(9.0, 15.0)
    return StaticLayout(tuple(houses), tuple(trees))


def _fmt(*values: float) -> str:
    return " ".join(f"{v:.4g}" for v in values)


def _car_body(slot: int, model_index: int) -> str:
    spec = CAR_MODELS[model_index]
    half_l, half_w = spec.length_m / 2, spec.width_m / 2
    clearance = 0.22
    body_top = clearance + 0.55 * (spec.height_m - clearance)
    cabin_half_h = (spec.height_m - body_top) / 2
    wheel_r = 0.32
    name = f"car{slot}_{model_index}"
    parked = _fmt(PARKED_X_M - 12 * (slot * len(CAR_MODELS) + model_index), 0, 0)
    geoms = [
        f'<geom name="{name}_body" type="box" size="{_fmt(half_l, half_w, (body_top - clearance) / 2)}" '
        f'pos="0 0 {body_top / 2 + clearance / 2:.4g}" material="paint" rgba="0.7 0.1 0.1 1" {SOLID}/>',
        f'<geom name="{name}_cabin" type="box" size="{_fmt(0.27 * spec.length_m, 0.9 * half_w, cabin_half_h)}" '
        f'pos="{-0.05 * spec.length_m:.4g} 0 {body_top + cabin_half_h:.4g}" material="glass" {SOLID}/>',
        f'<geom name="{name}_roof" type="box" size="{_fmt(0.24 * spec.length_m, 0.88 * half_w, 0.03)}" '
        f'pos="{-0.05 * spec.length_m:.4g} 0 {spec.height_m - 0.025:.4g}" material="paint" rgba="0.7 0.1 0.1 1" {VISUAL}/>',
    ]
    for sx in (-1, 1):
        for sy in (-1, 1):
            geoms.append(
                f'<geom type="cylinder" size="{wheel_r} 0.11" euler="90 0 0" '
                f'pos="{_fmt(sx * 0.33 * spec.length_m, sy * (half_w - 0.14), wheel_r)}" rgba="0.05 0.05 0.05 1" {VISUAL}/>'
            )
        light_rgba = "1 1 0.85 1" if sx > 0 else "0.8 0.05 0.05 1"
        for sy in (-1, 1):
            geoms.append(
                f'<geom type="box" size="0.02 0.16 0.06" pos="{_fmt(sx * (half_l - 0.015), sy * (half_w - 0.3), body_top - 0.12)}" '
                f'rgba="{light_rgba}" {VISUAL}/>'
            )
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
    layout = static_layout(config)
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
        '<texture name="sky" type="skybox" builtin="gradient" rgb1="0.45 0.65 0.9" rgb2="0.92 0.95 1" width="512" height="512"/>',
    ]
    materials += [
        f'<material name="sidewalk" texture="sidewalk" texrepeat="{x_half / 1.5:.4g} 1" specular="0.05"/>',
        '<material name="grass" texture="grass" texrepeat="40 20" specular="0"/>',
        '<material name="roof" texture="roof" specular="0.05"/>',
        '<material name="foliage" texture="foliage" specular="0"/>',
        '<material name="bark" texture="bark" specular="0"/>',
        '<material name="paint" specular="0.6" shininess="0.6" reflectance="0"/>',
        '<material name="glass" rgba="0.12 0.16 0.2 1" specular="0.8" shininess="0.9"/>',
    ]

    world = [
        '<light name="sun" directional="true" castshadow="false" pos="0 0 50" dir="0.3 0.2 -1" diffuse="0.7 0.7 0.7" specular="0.2 0.2 0.2"/>',
        f'<geom name="ground" type="plane" size="{_fmt(x_half + 60, 80, 40)}" pos="{_fmt(x_mid, 0, 0)}" material="grass" {SOLID}/>',
        f'<geom name="road" type="plane" size="{_fmt(x_half, road_w, 12)}" pos="{_fmt(x_mid, 0, 0.005)}" material="road0" {SOLID}/>',
    ]
    for side in (1, -1):
        world.append(
            f'<geom name="sidewalk_{"l" if side > 0 else "r"}" type="box" size="{_fmt(x_half, sidewalk_w / 2, 0.075)}" '
            f'pos="{_fmt(x_mid, side * (road_w + sidewalk_w / 2), 0.075)}" material="sidewalk" {SOLID}/>'
        )
    for i, (x, y, hx, hy, hz) in enumerate(layout.houses):
        world.append(
            f'<geom name="house{i}" type="box" size="{_fmt(hx, hy, hz)}" pos="{_fmt(x, y, hz)}" material="facade0" rgba="1 1 1 1" {UNREACHABLE}/>'
        )
        world.append(
            f'<geom name="roof{i}" type="box" size="{_fmt(hx + 0.4, hy + 0.4, 0.35)}" pos="{_fmt(x, y, 2 * hz + 0.35)}" '
            f'material="roof" {UNREACHABLE}/>'
        )
    for i, (x, y, r) in enumerate(layout.trees):
        world.append(
            f'<geom name="trunk{i}" type="cylinder" size="0.16 1.3" pos="{_fmt(x, y, 1.3)}" material="bark" {UNREACHABLE}/>'
        )
        world.append(
            f'<geom name="crown{i}" type="ellipsoid" size="{_fmt(r, r, 1.25 * r)}" pos="{_fmt(x, y, 2.4 + r)}" rgba="1 1 1 1" '
            f'material="foliage" {UNREACHABLE}/>'
        )
    # Buildings closing the street at both ends so the view down the street is never empty sky.
    for x in (x_lo - 5.0, x_hi + 5.0):
        world.append(
            f'<geom type="box" size="{_fmt(5, 30, 7)}" pos="{_fmt(x, 0, 7)}" material="facade2" {SOLID}/>'
        )
    for slot in range(len(course.car_x_m)):
        for model_index in range(len(CAR_MODELS)):
            world.append(_car_body(slot, model_index))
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

        layout = static_layout(config)
        self.n_slots = len(config.course.car_x_m)
        self.car_mocap = np.array(
            [
                [model.body_mocapid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"car{s}_{m}")] for m in range(len(CAR_MODELS))]
                for s in range(self.n_slots)
            ]
        )
        self.car_geoms = [
            [np.flatnonzero(model.geom_bodyid == mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"car{s}_{m}"))
             for m in range(len(CAR_MODELS))]
            for s in range(self.n_slots)
        ]
        self.car_solid_geoms = [
            [gids[model.geom_conaffinity[gids] > 0] for gids in per_slot] for per_slot in self.car_geoms
        ]
        self.car_paint_geoms = [
            [[gid(f"car{s}_{m}_body"), gid(f"car{s}_{m}_roof")] for m in range(len(CAR_MODELS))] for s in range(self.n_slots)
        ]
        self.parked_pos = {}
        self.houses = [gid(f"house{i}") for i in range(len(layout.houses))]
        self.roofs = [gid(f"roof{i}") for i in range(len(layout.houses))]
        self.trunks = [gid(f"trunk{i}") for i in range(len(layout.trees))]
        self.crowns = [gid(f"crown{i}") for i in range(len(layout.trees))]
        self.road = gid("road")
        self.road_materials = [mid(f"road{i}") for i in range(len(ROAD_SHADES))]
        self.facade_materials = [mid(f"facade{i}") for i in range(len(FACADE_STYLES))]
        self.sun = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_LIGHT, "sun")
        self.collision_geom = gid("drone_collision")
        self.drone_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "drone")
        self.front_camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "front")
        self.chase_camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "chase")
        self.house_pos0 = model.geom_pos[self.houses].copy()
        self.roof_pos0 = model.geom_pos[self.roofs].copy()
        self.trunk_pos0 = model.geom_pos[self.trunks].copy()
        self.crown_pos0 = model.geom_pos[self.crowns].copy()
        self.house_rgba0 = model.geom_rgba[self.houses].copy()
        self.crown_rgba0 = model.geom_rgba[self.crowns].copy()
        self.geom_names = {i: model.geom(i).name for i in range(model.ngeom)}

    @property
    def n_houses(self) -> int:
        return len(self.houses)

    @property
    def n_trees(self) -> int:
        return len(self.trunks)


def apply_layout(model: mujoco.MjModel, data: mujoco.MjData, handles: SceneHandles, layout: CourseLayout) -> None:
    """Move cars, swap materials and set the light for one episode (no model rebuild)."""
    for slot, car in enumerate(layout.cars):
        for model_index in range(len(CAR_MODELS)):
            mocap = handles.car_mocap[slot, model_index]
            if model_index == car.model:
                half = math.radians(car.yaw_deg) / 2
                data.mocap_pos[mocap] = (car.x_m, car.y_m, 0.0)
                data.mocap_quat[mocap] = (math.cos(half), 0.0, 0.0, math.sin(half))
                for geom in handles.car_paint_geoms[slot][model_index]:
                    model.geom_rgba[geom, :3] = car.paint
                model.geom_group[handles.car_geoms[slot][model_index]] = 0
                model.geom_conaffinity[handles.car_solid_geoms[slot][model_index]] = 1
            else:
                model.geom_group[handles.car_geoms[slot][model_index]] = HIDDEN_GROUP
                model.geom_conaffinity[handles.car_solid_geoms[slot][model_index]] = 0
                data.mocap_pos[mocap] = (PARKED_X_M - 12 * (slot * len(CAR_MODELS) + model_index), 0.0, 0.0)
                data.mocap_quat[mocap] = (1.0, 0.0, 0.0, 0.0)
    for i, geom in enumerate(handles.houses):
        model.geom_matid[geom] = handles.facade_materials[layout.house_material[i]]
        model.geom_rgba[geom, :3] = layout.house_tint[i]
        shift = np.array([layout.house_shift_m[i], 0.0, 0.0])
        model.geom_pos[geom] = handles.house_pos0[i] + shift
        model.geom_pos[handles.roofs[i]] = handles.roof_pos0[i] + shift
    for i, (trunk, crown) in enumerate(zip(handles.trunks, handles.crowns)):
        shift = np.array([layout.tree_shift_m[i][0], layout.tree_shift_m[i][1] * 0.5, 0.0])
        model.geom_pos[trunk] = handles.trunk_pos0[i] + shift
        model.geom_pos[crown] = handles.crown_pos0[i] + shift
        model.geom_rgba[crown, :3] = np.clip(handles.crown_rgba0[i, :3] * np.array(layout.tree_tint[i]), 0, 1)
    model.geom_matid[handles.road] = handles.road_materials[layout.road_material]
    az, el = math.radians(layout.sun_azimuth_deg), math.radians(layout.sun_elevation_deg)
    model.light_dir[handles.sun] = (-math.cos(el) * math.cos(az), -math.cos(el) * math.sin(az), -math.sin(el))
    model.light_diffuse[handles.sun] = (layout.sun_intensity,) * 3
    model.vis.headlight.ambient[:] = (layout.ambient,) * 3
