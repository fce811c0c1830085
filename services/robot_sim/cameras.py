"""Headless RGB-D camera rendering with OpenCV-convention intrinsics and poses.

The package's ``__init__`` picks ``MUJOCO_GL`` (egl, or osmesa when only OSMesa is there) before
mujoco is imported. Scenes render with shadows, reflections, skybox and multisampling off (simple
geometry: ~10x faster on Mesa's llvmpipe), RGB and depth from one render pass.

A MuJoCo camera looks along its -z axis with +y up; the OpenCV camera frame (+z forward, +y down) is
``R_cv = cam_xmat @ diag(1, -1, -1)``. ``fy = fx = (H/2) / tan(fovy/2)``, principal point at the image
centre ((W-1)/2, (H-1)/2) in OpenCV pixel coordinates (pixel centres on integers).
"""
from __future__ import annotations

import math

import mujoco
import numpy as np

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
        if depth and self._single_pass_ok():
            rgb, d = self._render_rgbd()
        else:
            rgb = self.renderer.render().copy()
            d = None
            if depth:
                self.renderer.enable_depth_rendering()
                try:
                    d = self.renderer.render().astype(np.float32, copy=True)
                finally:
                    self.renderer.disable_depth_rendering()
        if d is not None:
            d[(d > MAX_DEPTH) | ~np.isfinite(d)] = 0.0
        self.frames += 1
        return rgb, d

    def _single_pass_ok(self) -> bool:
        r = self.renderer
        return all(hasattr(r, a) for a in ("_rect", "_scene", "_mjr_context", "_gl_context"))

    def _render_rgbd(self) -> tuple[np.ndarray, np.ndarray]:
        """RGB and depth from one render pass (mujoco.Renderer needs two); same depth conversion."""
        r = self.renderer
        if r._gl_context:
            r._gl_context.make_current()
        rgb = np.empty((self.height, self.width, 3), np.uint8)
        raw = np.empty((self.height, self.width), np.float32)
        mujoco.mjr_render(r._rect, r._scene, r._mjr_context)
        mujoco.mjr_readPixels(rgb, raw, r._rect, r._mjr_context)
        extent = self.model.stat.extent
        znear = np.float32(self.model.vis.map.znear * extent)
        zfar = np.float32(self.model.vis.map.zfar * extent)
        # reversed-Z perspective projection undone as mujoco.Renderer does it
        c = -(zfar + znear) / (zfar - znear)
        dd = -(np.float32(2) * zfar * znear) / (zfar - znear)
        c = np.float32(-0.5) * c - np.float32(0.5)
        dd = np.float32(-0.5) * dd
        depth = dd / (raw + c)  # float32 is ample with a reversed-Z float depth buffer
        if r._gl_context:  # EGL / OSMesa images come bottom-up
            rgb, depth = np.flipud(rgb), np.flipud(depth)
        return np.ascontiguousarray(rgb), np.ascontiguousarray(depth)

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
