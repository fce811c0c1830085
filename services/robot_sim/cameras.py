"""Headless RGB-D camera rendering with OpenCV-convention intrinsics and poses.

``MUJOCO_GL`` must be chosen before mujoco is imported: `select_gl` sets ``egl`` unless the user set
something else (``osmesa`` is the fallback when EGL cannot start). Scenes render with shadows,
reflections and skybox off (simple geometry: ~10x faster on Mesa's llvmpipe).

A MuJoCo camera looks along its -z axis with +y up; the OpenCV camera frame (+z forward, +y down) is
``R_cv = cam_xmat @ diag(1, -1, -1)``. ``fy = fx = (H/2) / tan(fovy/2)``, principal point at the image
centre ((W-1)/2, (H-1)/2) in OpenCV pixel coordinates (pixel centres on integers).
"""
from __future__ import annotations

import math
import os


def select_gl() -> str:
    """Set MUJOCO_GL (default egl) before mujoco is imported; returns the choice."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    if os.environ["MUJOCO_GL"] == "egl":
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    elif os.environ["MUJOCO_GL"] == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    return os.environ["MUJOCO_GL"]


select_gl()

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

FLIP = np.diag([1.0, -1.0, -1.0])
MAX_DEPTH = 10.0  # metres; farther pixels (background) report 0 = no return


def intrinsics(width: int, height: int, fovy_deg: float) -> np.ndarray:
    f = 0.5 * height / math.tan(math.radians(fovy_deg) / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def world_from_camera(data: mujoco.MjData, cam_id: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = data.cam_xmat[cam_id].reshape(3, 3) @ FLIP
    T[:3, 3] = data.cam_xpos[cam_id]
    return T


class CameraRenderer:
    """Renders one named camera of a model to (rgb uint8[H,W,3], depth float32[H,W])."""

    def __init__(self, model: mujoco.MjModel, name: str, width: int, height: int) -> None:
        self.model = model
        self.name = name
        self.cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
        if self.cam_id < 0:
            raise ValueError(f"no camera {name!r} in the model")
        self.width, self.height = width, height
        self.renderer = mujoco.Renderer(model, height=height, width=width)
        self.K = intrinsics(width, height, float(model.cam_fovy[self.cam_id]))
        self._opt = mujoco.MjvOption()
        self.frames = 0

    def _update(self, data: mujoco.MjData) -> None:
        self.renderer.update_scene(data, camera=self.cam_id, scene_option=self._opt)
        flags = self.renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False

    def render(self, data: mujoco.MjData, depth: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        self._update(data)
        rgb = self.renderer.render().copy()
        d = None
        if depth:
            self.renderer.enable_depth_rendering()
            try:
                d = self.renderer.render().astype(np.float32, copy=True)
            finally:
                self.renderer.disable_depth_rendering()
            d[(d > MAX_DEPTH) | ~np.isfinite(d)] = 0.0
        self.frames += 1
        return rgb, d

    def segmentation(self, data: mujoco.MjData) -> np.ndarray:
        """Per-pixel (object id, object type), for tests (perception never uses it)."""
        self._update(data)
        self.renderer.enable_segmentation_rendering()
        try:
            return self.renderer.render().copy()
        finally:
            self.renderer.disable_segmentation_rendering()

    def pose(self, data: mujoco.MjData) -> np.ndarray:
        return world_from_camera(data, self.cam_id)

    def close(self) -> None:
        try:
            self.renderer.close()
        except Exception:  # already closed or the context is gone
            pass
