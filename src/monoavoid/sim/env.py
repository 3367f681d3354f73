"""The street-course Gymnasium environment.

## Description
A ~1 kg quadrotor flies a 100 m street past six parked cars at a fixed altitude (paper: Hatch, Mern,
Kochenderfer, "Obstacle Avoidance Using a Monocular Camera"). It sees the world through one forward camera.

## Action Space
`monoavoid/StreetCourseVelocity-v0`: Box(-1, 1, (3,)) normalised body-frame velocity command; the drone flies
`action * VELOCITY_SCALE` = (forward m/s, lateral m/s, yaw rate rad/s), full scale (4 m/s, 3 m/s, 1 rad/s),
tracked by a cascaded controller at the physics rate. `actions.velocity_action(3.0, 0.5)` builds one.
`monoavoid/StreetCourse-v0`: Discrete(4) {LEFT, FORWARD, RIGHT, REVERSE} mapped by
`actions.paper_action_to_velocity` (3 m/s at +15 deg, 3 m/s, 3 m/s at -15 deg, -0.5 m/s).

## Observation Space
Dict:
- `image` uint8 (144, 256, 3): the camera's RGB frame, top row first.
- `depth` float32 (9, 16): true planar depth (metres along the optical axis), min-pooled over 16x16 blocks,
  clipped to [0, max_depth_m].
- `kinematics` float32 (16,): (p_y, v_x, v_y, v_z, a_x, a_y, a_z, roll, pitch, yaw, roll rate, pitch rate,
  yaw rate, their angular accelerations). Position, velocity and acceleration are in the world frame
  (acceleration = mean over the last control step); angles are ZYX Euler (radians, pitch positive nose-down);
  rates and angular accelerations are body-frame (rad/s, rad/s^2).
- `track_half_width` float32 (1,): this episode's track half width, metres (fixed by most courses; drawn per
  episode by a course with `track_half_width_range_m`): with p_y it says where the edges are.

## Rewards
`x_t - x_{t-1}` (forward progress, metres) while flying; `-collision_penalty` (lambda) on collision or out of bounds.

## Starting State
x = 0, y = 0, at the course altitude, level, at rest, heading down the street.

## Episode End
Terminated: `completed` (x >= length), `collision` (any contact with a car or scenery), `out_of_bounds`
(|y| > the episode's track half width). Truncated: `timeout` after `max_nominal_steps` steps flown by the
nominal pilot (steps flown while `set_contingency_active(True)` do not count) or `max_total_steps` steps in all.
The last step's `info["outcome"]` says which. Props that move (course files) move at the start of each step.

## Arguments
`config: EnvConfig`, or `course="dense"` (a shipped course name or a .toml course file, `sim/courses.py`) and/or
flat keyword overrides of the config's fields (`collision_penalty=30`, `track_half_width_m=4`),
`render_mode="rgb_array"` for `render()` (camera view beside a chase view), one frame per control step
(`metadata["render_fps"]` = 1 / control_dt_s); `monoavoid.write_video(frames, "out.mp4")` writes them.
`reset(options={"car_lateral_m": [...], "car_yaw_deg": [...]})` pins the cars.

## Version History
v0: first release.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from monoavoid.sim.actions import VELOCITY_SCALE, PaperAction, action_to_velocity, paper_action_to_velocity
from monoavoid.sim.camera import CameraRenderer, min_pool
from monoavoid.sim.config import ActionMode, EnvConfig
from monoavoid.sim.course import CourseLayout, sample_layout
from monoavoid.sim.quadrotor import VelocityController, quat_to_euler
from monoavoid.sim.scene import SceneHandles, apply_layout, build_scene_xml, move_props

KINEMATICS_NAMES = (
    "p_y", "v_x", "v_y", "v_z", "a_x", "a_y", "a_z", "roll", "pitch", "yaw",
    "roll_rate", "pitch_rate", "yaw_rate", "roll_accel", "pitch_accel", "yaw_accel",
)  # fmt: skip
KINEMATICS_BOUND = np.array(
    [50, 20, 20, 20, 100, 100, 100, math.pi, math.pi, math.pi, 50, 50, 50, 2000, 2000, 2000], np.float32
)
OUTCOMES = ("completed", "collision", "out_of_bounds", "timeout")
FOG_RGBA = (0.78, 0.8, 0.82, 1.0)  # a pale grey, near the sky's haze


@dataclass(frozen=True)
class EnvSnapshot:
    """A point of an episode to come back to (`StreetCourseEnv.snapshot` / `restore`)."""

    physics: np.ndarray
    controller: tuple[float, float, float, float, float]
    python: dict[str, Any]
    episode: int


class StreetCourseEnv(gym.Env):
    """See the module docstring (Gymnasium's sections)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012 - gymnasium's instance-overridable dict

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None, course: str | None = None,
                 **overrides: Any) -> None:
        if config is not None and (set(overrides) - {"action_mode"} or course is not None):
            raise ValueError("pass either config=EnvConfig(...) or a course and/or keyword overrides, not both")
        if config is not None and overrides:  # gym.make(ID, config=...): the registered id's action mode
            config = config.with_overrides(**overrides)
        if config is None:
            from monoavoid.sim.courses import resolve_course

            config = resolve_course(course).with_overrides(**overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.config = config
        self.render_mode = render_mode
        # Frames come one per control step: a video of them plays in real time at 1 / control_dt_s.
        self.metadata = {**self.metadata, "render_fps": round(1.0 / config.control_dt_s)}
        xml, assets = build_scene_xml(config)
        self.model = mujoco.MjModel.from_xml_string(xml, assets)
        self.data = mujoco.MjData(self.model)
        self.handles = SceneHandles(self.model, config)
        self.controller = VelocityController(config)
        self.model.vis.rgba.fog[:] = FOG_RGBA
        self.renderer = CameraRenderer(self.model, config.camera, self.handles.front_camera, self.handles.chase_camera,
                                       fog=config.course.fog_possible)
        cam = config.camera
        if config.action_mode is ActionMode.DISCRETE:
            self.action_space: gym.Space = gym.spaces.Discrete(len(PaperAction))
        else:
            self.action_space = gym.spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
        self.observation_space: gym.spaces.Dict = gym.spaces.Dict(
            {
                "image": gym.spaces.Box(0, 255, (cam.height_px, cam.width_px, 3), np.uint8),
                "depth": gym.spaces.Box(0.0, cam.max_depth_m, cam.depth_shape, np.float32),
                "kinematics": gym.spaces.Box(-KINEMATICS_BOUND, KINEMATICS_BOUND, dtype=np.float32),
                "track_half_width": gym.spaces.Box(0.0, config.course.road_half_width_m, (1,), np.float32),
            }
        )
        self.layout: CourseLayout | None = None
        self._prop_mocaps: list[int] = []
        self._props_started_s: list[float | None] = []
        self._episode = 0  # counts resets: a snapshot belongs to one episode
        self.contingency_active = False
        self._last_image: np.ndarray | None = None
        # Odometry noise has its own generator, drawn from the course seed's stream once the layout is drawn: sharing
        # np_random made the next unseeded reset's course depend on how many steps the last episode flew.
        self._noise_rng = np.random.default_rng(0)
        self._reset_counters()

    # ----------------------------------------------------------------------------------------------- episode
    def _reset_counters(self) -> None:
        self.steps = 0
        self.nominal_steps = 0
        self.outcome: str | None = None
        self._prev_velocity = np.zeros(3)
        self._prev_rates = np.zeros(3)
        self._accel = np.zeros(3)
        self._angular_accel = np.zeros(3)

    # ----------------------------------------------------------------------------------------------- branching
    def snapshot(self) -> EnvSnapshot:
        """Everything the next steps depend on: MuJoCo's integration state (`mj_getState`: time, qpos, qvel,
        actuator states, controls, mocap poses), the velocity controller, the step counters, the finite-difference
        memory, the movers' start times and the noise generator. `restore` returns the env to it exactly, so a
        "what if" branch (the nominal pilot's counterfactual flight) can be flown and undone."""
        if self.layout is None:
            raise RuntimeError("call reset() before snapshot()")
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        physics = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, physics, spec)
        controller = (self.controller.forward_mps, self.controller.lateral_mps, self.controller.yaw_rate_rps,
                      self.controller.yaw_ref, self.controller.altitude_integral)
        python = {"steps": self.steps, "nominal_steps": self.nominal_steps, "outcome": self.outcome,
                  "contingency_active": self.contingency_active, "props_started_s": list(self._props_started_s),
                  "derivatives": [a.copy() for a in (self._prev_velocity, self._prev_rates, self._accel,
                                                     self._angular_accel)],
                  "rng": self.np_random.bit_generator.state, "noise_rng": self._noise_rng.bit_generator.state,
                  "last_image": self._last_image}
        return EnvSnapshot(physics, controller, python, self._episode)

    def restore(self, snapshot: EnvSnapshot) -> None:
        """Return to `snapshot` (taken on this episode: a snapshot of another episode is refused)."""
        if self.layout is None or snapshot.episode != self._episode:
            raise ValueError("restore() takes a snapshot of the current episode (taken after its reset)")
        mujoco.mj_setState(self.model, self.data, snapshot.physics, mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(self.model, self.data)
        c = self.controller
        c.forward_mps, c.lateral_mps, c.yaw_rate_rps, c.yaw_ref, c.altitude_integral = snapshot.controller
        p = snapshot.python
        self.steps, self.nominal_steps, self.outcome = p["steps"], p["nominal_steps"], p["outcome"]
        self.contingency_active = p["contingency_active"]
        self._props_started_s = list(p["props_started_s"])
        self._prev_velocity, self._prev_rates, self._accel, self._angular_accel = (a.copy() for a in p["derivatives"])
        self.np_random.bit_generator.state = p["rng"]
        self._noise_rng.bit_generator.state = p["noise_rng"]
        self._last_image = p["last_image"]

    def set_contingency_active(self, active: bool) -> None:
        """Mark the next steps as flown by a contingency policy (they do not count towards the timeout)."""
        self.contingency_active = bool(active)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"car_lateral_m", "car_yaw_deg"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; valid: car_lateral_m, car_yaw_deg")
        self.layout = sample_layout(
            self.config.course,
            self.np_random,
            n_plans=self.handles.n_plans,
            n_facades=self.handles.n_facades,
            n_roads=len(self.handles.road_materials),
            car_lateral_m=options.get("car_lateral_m"),
            car_yaw_deg=options.get("car_yaw_deg"),
        )
        if self.config.kinematics_noise_std > 0:  # a noise-free course draws nothing more: its stream is as before
            self._noise_rng = np.random.default_rng(int(self.np_random.integers(2**63)))
        mujoco.mj_resetData(self.model, self.data)
        self._episode += 1
        self._prop_mocaps = apply_layout(self.model, self.data, self.handles, self.layout)
        self._props_started_s = [None] * len(self.layout.props)
        self._set_fog(self.layout.fog_visibility_m)
        self.data.qpos[:3] = (0.0, 0.0, self.config.course.altitude_m)
        self.data.qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
        self.data.act[:] = self.controller.hover_thrust_per_rotor
        self.data.ctrl[:] = self.controller.hover_thrust_per_rotor
        mujoco.mj_forward(self.model, self.data)
        self.controller.reset(yaw=0.0)
        self.contingency_active = False
        self._reset_counters()
        return self._observation(), self._info()

    def _set_fog(self, visibility_m: float) -> None:
        """Linear fog opaque at `visibility_m` (0: clear); MuJoCo's fog distances are in units of the extent."""
        if visibility_m > 0:
            self.model.vis.map.fogstart = 0.1 * visibility_m / self.model.stat.extent
            self.model.vis.map.fogend = visibility_m / self.model.stat.extent
        self.renderer.set_fog(visibility_m > 0)

    @property
    def track_half_width_m(self) -> float:
        """This episode's track half width (a course can draw it per episode)."""
        return self.layout.track_half_width_m if self.layout is not None else self.config.course.track_half_width_m

    def _velocity_command(self, action: Any) -> np.ndarray:
        if self.config.action_mode is ActionMode.DISCRETE:
            if not self.action_space.contains(action) and not (
                isinstance(action, (int, np.integer)) and 0 <= int(action) < 4
            ):
                raise ValueError(f"action must be an integer in 0..3 (LEFT, FORWARD, RIGHT, REVERSE), got {action!r}")
            return paper_action_to_velocity(action)
        command = np.asarray(action, dtype=np.float64)
        if command.shape != (3,) or not np.all(np.isfinite(command)):
            raise ValueError(
                "action must be 3 finite numbers in [-1, 1] (normalised forward, lateral, yaw rate; "
                f"see monoavoid.sim.actions.velocity_action), got {action!r}"
            )
        if np.any(np.abs(command) > 1 + 1e-5):
            raise ValueError(
                f"action {command.tolist()} is outside the action space [-1, 1]^3; it is scaled by "
                f"{VELOCITY_SCALE.tolist()} to (forward m/s, lateral m/s, yaw rate rad/s): "
                "build it with monoavoid.sim.actions.velocity_action(forward_mps, lateral_mps, yaw_rate_rps)"
            )
        return action_to_velocity(command)

    def step(self, action: Any):
        if self.layout is None:
            raise RuntimeError("call reset() before step()")
        if self.outcome is not None:
            raise RuntimeError(f"the episode has ended ({self.outcome}); call reset() before step()")
        command = self._velocity_command(action)
        self.controller.set_command(*command)
        model, data = self.model, self.data
        course = self.config.course
        x_before = float(data.qpos[0])
        outcome = None
        self.collision_geom: str | None = None
        track = self.track_half_width_m
        if self._prop_mocaps:
            move_props(data, self.layout, self._prop_mocaps, self._props_started_s, x_before, float(data.time))
        for _ in range(self.config.physics_substeps):
            data.ctrl[:] = self.controller.thrusts(data.qpos, data.qvel)
            mujoco.mj_step(model, data)
            if data.ncon:
                outcome = "collision"
                contact = data.contact[0]
                other = contact.geom2 if contact.geom1 == self.handles.collision_geom else contact.geom1
                self.collision_geom = self.handles.geom_names.get(int(other)) or f"geom{int(other)}"
                break
            if abs(data.qpos[1]) > track:
                outcome = "out_of_bounds"
                break
            if data.qpos[0] >= course.length_m:
                outcome = "completed"
                break
        self.steps += 1
        if not self.contingency_active:
            self.nominal_steps += 1
        self._update_derivatives()
        if outcome in ("collision", "out_of_bounds"):
            reward = -self.config.collision_penalty
        else:
            reward = float(data.qpos[0]) - x_before
        terminated = outcome is not None
        truncated = False
        if not terminated and (
            self.nominal_steps >= self.config.max_nominal_steps or self.steps >= self.config.max_total_steps
        ):
            outcome, truncated = "timeout", True
        self.outcome = outcome
        return self._observation(), float(reward), terminated, truncated, self._info()

    # ----------------------------------------------------------------------------------------------- sensing
    def _update_derivatives(self) -> None:
        dt = self.config.control_dt_s
        velocity = self.data.qvel[:3].copy()
        rates = self.data.qvel[3:6].copy()
        self._accel = (velocity - self._prev_velocity) / dt
        self._angular_accel = (rates - self._prev_rates) / dt
        self._prev_velocity, self._prev_rates = velocity, rates

    def kinematics(self) -> np.ndarray:
        """The 16-vector of the paper (see module docstring for frames), float32, noise added if configured."""
        qpos, qvel = self.data.qpos, self.data.qvel
        roll, pitch, yaw = quat_to_euler(*qpos[3:7])
        vector = np.concatenate(
            [[qpos[1]], qvel[:3], self._accel, [roll, pitch, yaw], qvel[3:6], self._angular_accel]
        )
        if self.config.kinematics_noise_std > 0:
            vector = vector + self._noise_rng.normal(0.0, self.config.kinematics_noise_std, vector.shape)
        return np.clip(vector, -KINEMATICS_BOUND, KINEMATICS_BOUND).astype(np.float32)

    def _place_cameras(self) -> tuple[np.ndarray, float]:
        qpos = self.data.qpos
        roll, pitch, yaw = quat_to_euler(*qpos[3:7])
        position = qpos[:3].copy()
        self.renderer.place_front_camera(self.data, position, roll, pitch, yaw)
        return position, yaw

    def _observation(self) -> dict[str, np.ndarray]:
        self._place_cameras()
        image, depth = self.renderer.render_front(self.data)
        self._last_image = image
        cam = self.config.camera
        pooled = np.clip(min_pool(depth, cam.depth_block_px), 0.0, cam.max_depth_m).astype(np.float32)
        return {"image": image, "depth": pooled, "kinematics": self.kinematics(),
                "track_half_width": np.array([self.track_half_width_m], np.float32)}

    def _info(self) -> dict[str, Any]:
        info: dict[str, Any] = {
            "x_m": float(self.data.qpos[0]),
            "y_m": float(self.data.qpos[1]),
            "z_m": float(self.data.qpos[2]),
            "yaw_rad": float(quat_to_euler(*self.data.qpos[3:7])[2]),
            "steps": self.steps,
            "nominal_steps": self.nominal_steps,
        }
        if self.outcome is not None:
            info["outcome"] = self.outcome
            if self.outcome == "collision":
                info["collision_with"] = self.collision_geom
        return info

    def full_depth(self) -> np.ndarray:
        """Full-resolution (H, W) planar depth of the current camera pose, metres (for figures and data sets)."""
        self._place_cameras()
        _, depth = self.renderer.render_front(self.data)
        return np.clip(depth, 0.0, self.config.camera.max_depth_m)

    def render(self) -> np.ndarray | None:
        """rgb_array: the camera view (scaled x2) beside the chase view, (288, 1024, 3) uint8."""
        if self.render_mode != "rgb_array":
            return None
        if self.layout is None:
            raise RuntimeError("call reset() before render()")
        position, yaw = self._place_cameras()
        if self._last_image is None:
            self._last_image, _ = self.renderer.render_front(self.data)
        chase = self.renderer.render_chase(self.data, position, yaw)
        front = np.repeat(np.repeat(self._last_image, 2, axis=0), 2, axis=1)
        height = chase.shape[0]
        front = front[:height]
        return np.concatenate([front, chase], axis=1)

    def close(self) -> None:
        self.renderer.close()

    # ----------------------------------------------------------------------------------------------- pickling
    def __getstate__(self) -> dict[str, Any]:
        """Config, generator and the full simulation state; the GL context is rebuilt where it is unpickled."""
        state_size = mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_INTEGRATION)
        sim_state = np.empty(state_size)
        mujoco.mj_getState(self.model, self.data, sim_state, mujoco.mjtState.mjSTATE_INTEGRATION)
        return {
            "config": self.config,
            "render_mode": self.render_mode,
            "np_random": None if self._np_random is None else self._np_random.bit_generator.state,
            "layout": self.layout,
            "sim_state": sim_state,
            "counters": (self.steps, self.nominal_steps, self.outcome, self.contingency_active),
            "derivatives": (self._prev_velocity, self._prev_rates, self._accel, self._angular_accel),
            "controller": dict(vars(self.controller)),
            "noise_rng": self._noise_rng.bit_generator.state,
            "props_started_s": list(self._props_started_s),
            "last_image": self._last_image,
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        type(self).__init__(self, state["config"], state["render_mode"])
        if state["np_random"] is not None:
            self._np_random = np.random.Generator(np.random.PCG64())
            self._np_random.bit_generator.state = state["np_random"]
        self.layout = state["layout"]
        if self.layout is not None:  # an env pickled before its first reset has no course yet
            self._episode += 1
            self._prop_mocaps = apply_layout(self.model, self.data, self.handles, self.layout)
            # where the movers are in their crossing, not restarted
            self._props_started_s = list(state.get("props_started_s", [None] * len(self.layout.props)))
            self._set_fog(self.layout.fog_visibility_m)
        if "noise_rng" in state:
            self._noise_rng.bit_generator.state = state["noise_rng"]
        self._last_image = state.get("last_image")
        mujoco.mj_setState(self.model, self.data, state["sim_state"], mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(self.model, self.data)
        self.steps, self.nominal_steps, self.outcome, self.contingency_active = state["counters"]
        self._prev_velocity, self._prev_rates, self._accel, self._angular_accel = state["derivatives"]
        vars(self.controller).update(state["controller"])
