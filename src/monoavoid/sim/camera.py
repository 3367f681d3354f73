"""Off-screen rendering of the drone's camera (RGB and metric depth in one pass) and of a chase view.

The GL context is created lazily in the process that renders (an OpenGL context does not survive fork()),
made current before each frame (several environments may share a process), and freed explicitly on close
(a context garbage-collected while another is current makes later frames come out black).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from monoavoid.sim.config import CameraConfig
from monoavoid.sim.scene import CHASE_SIZE_PX, DRONE_VISUAL_GROUP, HIDDEN_GROUP

_current_context: object | None = None  # the GLContext made current last in this process


def min_pool(depth: np.ndarray, block: int) -> np.ndarray:
    """Min over non-overlapping block x block pixel squares: (H, W) -> (H/block, W/block).

    Raises ValueError when the image does not divide into whole blocks.
    """
    height, width = depth.shape
    if height % block or width % block:
        raise ValueError(
            f"depth image {height}x{width} px does not divide into {block}x{block} px blocks; "
            "choose camera width_px/height_px that are multiples of depth_block_px"
        )
    return depth.reshape(height // block, block, width // block, block).min(axis=(1, 3))


def _camera_frame(forward: np.ndarray, up_hint: np.ndarray) -> np.ndarray:
    """3x3 world-from-camera rotation (row-major) of a MuJoCo camera looking along `forward`.

    MuJoCo cameras look along their local -z with +y up, so the columns are (right, up, -forward).
    """
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, up_hint)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return np.column_stack([right, up, -forward])


def _create_gl_context(width: int, height: int) -> object:
    import os

    from monoavoid._gl import gl_context_class

    try:
        context = gl_context_class()(width, height)
        context.make_current()
    except Exception as error:  # rewrap whatever the GL backend raised
        backend = os.environ.get("MUJOCO_GL", "(unset)")
        raise RuntimeError(
            f"could not create an off-screen OpenGL context with MUJOCO_GL={backend}: {error}. "
            "For EGL install Mesa's EGL (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1); "
            "or set MUJOCO_GL=osmesa after apt-get install libosmesa6."
        ) from error
    return context


class CameraRenderer:
    """Renders the front camera (RGB uint8 + metric planar depth) and the chase view of one model."""

    def __init__(self, model: mujoco.MjModel, camera: CameraConfig, front_id: int, chase_id: int,
                 fog: bool = False) -> None:
        """`fog`: render the model's fog (`model.vis.map.fogstart/fogend`, set by the env from the course)."""
        self.model = model
        self.fog = fog
        self.fog_on = fog
        self.camera = camera
        self.front_id = front_id
        self.chase_id = chase_id
        self._context: object | None = None
        self._rgb = np.zeros((camera.height_px, camera.width_px, 3), np.uint8)
        self._depth = np.zeros((camera.height_px, camera.width_px), np.float32)
        self._chase_rgb = np.zeros((CHASE_SIZE_PX[1], CHASE_SIZE_PX[0], 3), np.uint8)
        extent = model.stat.extent
        self.near_m = model.vis.map.znear * extent
        self.far_m = model.vis.map.zfar * extent

    def set_fog(self, on: bool) -> None:
        """Render the model's fog (`model.vis.map.fogstart/fogend`) from the next frame on, or none (a renderer
        made with fog=False never does). MuJoCo copies the fog distances into the GL context when it is made, so
        a change of distance between episodes is copied here too (without it every episode kept the first one's)."""
        self.fog_on = bool(on) and self.fog
        if self._context is not None:
            self._scene.flags[mujoco.mjtRndFlag.mjRND_FOG] = int(self.fog_on)
            extent = self.model.stat.extent
            self._mjr.fogStart = float(self.model.vis.map.fogstart * extent)
            self._mjr.fogEnd = float(self.model.vis.map.fogend * extent)
            if self.fog_on:  # the context set GL's fog state once, when it was made: set it again
                from OpenGL import GL

                self._activate()
                GL.glFogf(GL.GL_FOG_START, self._mjr.fogStart)
                GL.glFogf(GL.GL_FOG_END, self._mjr.fogEnd)

    def _activate(self) -> None:
        global _current_context
        if self._context is None:
            width = max(self.camera.width_px, CHASE_SIZE_PX[0])
            height = max(self.camera.height_px, CHASE_SIZE_PX[1])
            self._context = _create_gl_context(width, height)
            _current_context = self._context
            self._mjr = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_100)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
            self._scene = mujoco.MjvScene(self.model, maxgeom=2000)
            self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
            self._scene.flags[mujoco.mjtRndFlag.mjRND_FOG] = int(self.fog_on)
            self._mjv_camera = mujoco.MjvCamera()
            self._mjv_camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
            self._perturb = mujoco.MjvPerturb()
            self._front_option = mujoco.MjvOption()
            self._front_option.geomgroup[DRONE_VISUAL_GROUP] = 0
            self._chase_option = mujoco.MjvOption()
            for option in (self._front_option, self._chase_option):
                option.geomgroup[HIDDEN_GROUP] = 0
        if _current_context is not self._context:
            self._context.make_current()  # type: ignore[attr-defined]
            _current_context = self._context

    def _render(self, data: mujoco.MjData, camera_id: int, option: mujoco.MjvOption, width: int, height: int,
                rgb: np.ndarray, depth: np.ndarray | None) -> None:
        self._mjv_camera.fixedcamid = camera_id
        mujoco.mjv_updateScene(
            self.model, data, option, self._perturb, self._mjv_camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        viewport = mujoco.MjrRect(0, 0, width, height)
        mujoco.mjr_render(viewport, self._scene, self._mjr)
        mujoco.mjr_readPixels(rgb, depth, viewport, self._mjr)

    def place_front_camera(self, data: mujoco.MjData, position: np.ndarray, roll: float, pitch: float,
                           yaw: float) -> None:
        """Pose the front camera: ahead of the drone, yaw from the body, roll/pitch per the gimbal setting."""
        cam = self.camera
        tilt = math.radians(cam.pitch_up_deg)
        if not cam.gimbal_stabilised:
            tilt -= pitch  # body pitch is nose-down positive in our ZYX convention about +y
        forward = np.array([math.cos(yaw) * math.cos(tilt), math.sin(yaw) * math.cos(tilt), math.sin(tilt)])
        up_hint = np.array([0.0, 0.0, 1.0])
        if not cam.gimbal_stabilised:
            # Roll the up vector about the forward axis by the body roll.
            side = np.cross(forward, up_hint)
            side /= np.linalg.norm(side)
            up0 = np.cross(side, forward)
            up_hint = math.cos(roll) * up0 + math.sin(roll) * side  # roll about +x: right wing down, up tips right
        heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        data.cam_xpos[self.front_id] = position + cam.forward_offset_m * heading
        data.cam_xmat[self.front_id] = _camera_frame(forward, up_hint).reshape(-1)

    def render_front(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """RGB (H, W, 3) uint8 and planar depth (H, W) float32 in metres along the optical axis.

        The returned arrays are fresh copies, top row first.
        """
        self._activate()
        cam = self.camera
        self._render(data, self.front_id, self._front_option, cam.width_px, cam.height_px, self._rgb, self._depth)
        # OpenGL stores the non-linear depth buffer value d in [0, 1]; invert the perspective mapping.
        near, far = self.near_m, self.far_m
        metric = near / (1.0 - self._depth * (1.0 - near / far))
        return self._rgb[::-1].copy(), metric[::-1].astype(np.float32)

    def render_chase(self, data: mujoco.MjData, position: np.ndarray, yaw: float) -> np.ndarray:
        """A 3rd-person view from behind and above the drone, (288, 512, 3) uint8."""
        self._activate()
        heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        eye = position - 4.5 * heading + np.array([0.0, 0.0, 1.8])
        target = position + 6.0 * heading
        data.cam_xpos[self.chase_id] = eye
        data.cam_xmat[self.chase_id] = _camera_frame(target - eye, np.array([0.0, 0.0, 1.0])).reshape(-1)
        width, height = CHASE_SIZE_PX
        self._render(data, self.chase_id, self._chase_option, width, height, self._chase_rgb, None)
        return self._chase_rgb[::-1].copy()

    def close(self) -> None:
        """Free the GL resources; safe to call twice."""
        global _current_context
        if self._context is None:
            return
        if _current_context is not self._context:
            self._context.make_current()  # type: ignore[attr-defined]
        self._mjr.free()
        del self._mjr, self._scene
        self._context.free()  # type: ignore[attr-defined]
        self._context = None
        _current_context = None
