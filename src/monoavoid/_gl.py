"""Choose MuJoCo's off-screen GL backend before mujoco is imported: EGL, else OSMesa where only it exists."""

from __future__ import annotations

import ctypes.util
import os


def configure_gl_backend() -> str:
    """Set MUJOCO_GL (and PyOpenGL's platform) if the user has not; returns the backend in force."""
    backend = os.environ.get("MUJOCO_GL")
    if not backend:
        backend = "egl"
        if ctypes.util.find_library("EGL") is None and ctypes.util.find_library("OSMesa") is not None:
            backend = "osmesa"
        os.environ["MUJOCO_GL"] = backend
    if backend in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


def gl_context_class() -> type:
    """The GLContext class of the configured backend, chosen explicitly so that importing mujoco before
    monoavoid (which binds mujoco.GLContext to GLFW when MUJOCO_GL is unset) still renders headless."""
    backend = configure_gl_backend()
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        from mujoco import GLContext
    return GLContext
