"""lwhr_qp: balance control of a legged-wheel hybrid robot by regulating its ground reaction forces."""

import os as _os

# Offscreen rendering (--video) needs a GL backend chosen before MuJoCo is imported.  On a
# headless machine (no DISPLAY) default to EGL, which works here; an explicit MUJOCO_GL wins.
if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    _os.environ["MUJOCO_GL"] = "egl"

__version__ = "0.1.0"
