"""The robot_sim service (see its README.md).

MuJoCo picks its OpenGL backend at import time, so the package chooses it first: ``MUJOCO_GL=egl``
unless the user already set one; when libEGL cannot be loaded but libOSMesa can, ``osmesa``.
"""
import ctypes as _ctypes
import os as _os


def _loadable(name: str) -> bool:
    try:
        _ctypes.CDLL(name)
        return True
    except OSError:
        return False


if "MUJOCO_GL" not in _os.environ:
    _os.environ["MUJOCO_GL"] = "egl" if _loadable("libEGL.so.1") or not _loadable("libOSMesa.so.8") else "osmesa"
if _os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    _os.environ.setdefault("PYOPENGL_PLATFORM", _os.environ["MUJOCO_GL"])
