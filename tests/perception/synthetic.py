"""A tiny MuJoCo scene of our own for perception tests: table, cube, colour markers, two cameras.

It renders `CameraFrame`s exactly as the contract describes them (planar depth in metres, K,
OpenCV world_from_camera), independently of services/robot_sim, so the perception cores are tested
on images whose truth we control. MUJOCO_GL defaults to egl (set before mujoco is imported).
"""
from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from services.perception.camera import (BODY_MARKERS, FACE_MARKER_RADIUS, FACE_MARKERS,  # noqa: E402
                                        FACE_MODEL)
from shared.workcell.markers import HEAD_RADIUS, CUBE_RGBA, CUBE_SIZE, MARKER_RADIUS, MARKER_RGBA, TABLE_RGBA  # noqa: E402
from shared.contract.messages import CameraFrame  # noqa: E402

SKIN_RGBA = (0.80, 0.66, 0.56, 1.0)


def _rgba(c) -> str:
    return " ".join(f"{x:.4f}" for x in c)


def scene_xml(table_z: float = 0.0, fovy: float = 58.0, overhead_fovy: float = 55.0) -> str:
    mats = "\n".join(f'<material name="flat_{n}" emission="1" specular="0" shininess="0" '
                     f'rgba="{_rgba(c)}"/>' for n, c in MARKER_RGBA.items())
    no = 'contype="0" conaffinity="0"'
    body_markers = "\n".join(
        f'<body name="m_{n}" mocap="true" pos="0 0 -5"><geom type="sphere" size="{MARKER_RADIUS}" '
        f'material="flat_{n}" {no}/></body>' for n in BODY_MARKERS)
    face = "\n".join(
        f'<geom name="g_{n}" type="sphere" size="{FACE_MARKER_RADIUS[n]}" pos="{_rgba(FACE_MODEL[n])}" '
        f'material="flat_{n}" {no}/>' for n in FACE_MARKERS)
    return f"""
<mujoco>
  <visual><global offwidth="640" offheight="480"/><quality shadowsize="0"/>
    <map znear="0.01" zfar="20"/></visual>
  <asset>{mats}
    <material name="wood" rgba="{_rgba(CUBE_RGBA)}" specular="0" emission="0.3"/>
    <material name="skin" rgba="{_rgba(SKIN_RGBA)}" specular="0"/>
  </asset>
  <worldbody>
    <light pos="0.8 0 2.5" dir="0 0 -1" directional="true" castshadow="false"/>
    <geom name="table" type="box" pos="0.65 0 {table_z - 0.02}" size="0.45 0.7 0.02"
          rgba="{_rgba(TABLE_RGBA)}" {no}/>
    <body name="cube" mocap="true" pos="0 0 -5">
      <geom type="box" size="{CUBE_SIZE / 2} {CUBE_SIZE / 2} {CUBE_SIZE / 2}" material="wood" {no}/>
    </body>
    <body name="hand" mocap="true" pos="0 0 -5">
      <geom type="box" size="0.045 0.04 0.01" material="skin" {no}/>
    </body>
    <body name="head" mocap="true" pos="0 0 -5">
      <geom type="sphere" size="{HEAD_RADIUS}" material="skin" {no}/>
      {face}
    </body>
    <body name="occluder" mocap="true" pos="0 0 -5">
      <geom type="box" size="0.005 0.05 0.05" rgba="0.4 0.4 0.4 1" {no}/>
    </body>
    {body_markers}
    <camera name="base" mode="fixed" pos="-0.05 0 {table_z + 0.75}" xyaxes="0 -1 0 0.35 0 1" fovy="{fovy}"/>
    <camera name="overhead" mode="fixed" pos="0.65 0 {table_z + 1.2}" xyaxes="0 -1 0 1 0 0"
            fovy="{overhead_fovy}"/>
  </worldbody>
</mujoco>"""


class SyntheticScene:
    """Set marker / cube poses, render `CameraFrame`s of the base or overhead camera."""

    def __init__(self, width: int = 320, height: int = 240, table_z: float = 0.0) -> None:
        self.model = mujoco.MjModel.from_xml_string(scene_xml(table_z))
        self.data = mujoco.MjData(self.model)
        self.table_z = table_z
        self.width, self.height = width, height
        self.renderer = mujoco.Renderer(self.model, height, width)
        self.frame_no = 0

    def close(self) -> None:
        self.renderer.close()

    def _mocap(self, body: str) -> int:
        return int(self.model.body_mocapid[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, body)])

    def set_body(self, body: str, pos, quat=(1.0, 0.0, 0.0, 0.0)) -> None:
        k = self._mocap(body)
        self.data.mocap_pos[k] = pos
        self.data.mocap_quat[k] = quat

    def hide(self, body: str) -> None:
        self.set_body(body, (0.0, 0.0, -5.0))

    def set_marker(self, name: str, pos) -> None:
        self.set_body(f"m_{name}", pos)

    def camera_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        mujoco.mj_forward(self.model, self.data)
        cid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, name)
        fovy = float(self.model.cam_fovy[cid])
        f = 0.5 * self.height / math.tan(math.radians(fovy) / 2)
        k = np.array([[f, 0.0, (self.width - 1) / 2], [0.0, f, (self.height - 1) / 2], [0.0, 0.0, 1.0]])
        pose = np.eye(4)
        pose[:3, :3] = self.data.cam_xmat[cid].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
        pose[:3, 3] = self.data.cam_xpos[cid]
        return k, pose

    def render(self, camera: str, t: float = 0.0) -> CameraFrame:
        k, pose = self.camera_pose(camera)
        opt = mujoco.MjvOption()
        self.renderer.update_scene(self.data, camera=camera, scene_option=opt)
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        rgb = self.renderer.render().copy()
        self.renderer.enable_depth_rendering()
        self.renderer.update_scene(self.data, camera=camera, scene_option=opt)
        depth = self.renderer.render().astype(np.float32)
        self.renderer.disable_depth_rendering()
        self.frame_no += 1
        return CameraFrame(t=t, name=camera, rgb=rgb, depth=depth, K=k, world_from_camera=pose,
                           frame=self.frame_no)
