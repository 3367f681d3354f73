import ctypes.util

from monoavoid import _gl


def test_backend_defaults_to_egl_and_falls_back_to_osmesa(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: "lib" + name)
    assert _gl.configure_gl_backend() == "egl"
    monkeypatch.delenv("MUJOCO_GL")
    monkeypatch.delenv("PYOPENGL_PLATFORM")
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None if name == "EGL" else "lib" + name)
    assert _gl.configure_gl_backend() == "osmesa"


def test_a_user_choice_of_backend_is_kept(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "glfw")
    assert _gl.configure_gl_backend() == "glfw"


def test_a_context_that_cannot_be_created_names_mujoco_gl_and_the_fix(monkeypatch):
    import pytest

    from monoavoid.sim import camera

    class Broken:
        def __init__(self, *args):
            raise OSError("eglInitialize failed")

    monkeypatch.setattr(_gl, "gl_context_class", lambda: Broken)
    with pytest.raises(RuntimeError, match=r"MUJOCO_GL=.*eglInitialize failed.*libegl1.*MUJOCO_GL=osmesa"):
        camera._create_gl_context(64, 64)
