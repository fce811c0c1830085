"""The robot_sim service (see its README.md).

MuJoCo picks its OpenGL backend at import time, so the package chooses it first: ``MUJOCO_GL=egl``
unless the user already set one (``osmesa`` also works).
"""
import os as _os

_os.environ.setdefault("MUJOCO_GL", "egl")
if _os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    _os.environ.setdefault("PYOPENGL_PLATFORM", _os.environ["MUJOCO_GL"])
