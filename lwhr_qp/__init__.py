"""lwhr_qp: balance control of a legged-wheel hybrid robot by regulating its ground reaction forces."""

import os as _os

# Offscreen rendering (--video) needs a GL backend chosen before MuJoCo is imported.  On a
# headless machine (no DISPLAY) default to EGL, which works here; an explicit MUJOCO_GL wins.
if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    _os.environ["MUJOCO_GL"] = "egl"

# An unusable MUJOCO_GL makes ``import mujoco`` itself raise, even for commands that never render.
# Rendering is then disabled for MuJoCo, and only --video reports the value (sim._open_video).
UNUSABLE_MUJOCO_GL: str | None = None
_gl = _os.environ.get("MUJOCO_GL", "").lower().strip()
_GL_VALUES = ("", "glfw", "egl", "osmesa", "glx", "wgl", "cgl", "enable", "enabled", "on", "true", "1")
if _gl not in _GL_VALUES + ("disable", "disabled", "off", "false", "0") or (
    _gl == "osmesa" and __import__("ctypes.util").util.find_library("OSMesa") is None
):
    UNUSABLE_MUJOCO_GL = _os.environ["MUJOCO_GL"]
    _os.environ["MUJOCO_GL"] = "disable"

__version__ = "0.1.0"
