"""Quaternion helpers of the simulator (w x y z, MuJoCo's order): the one copy inside robot_sim."""
from __future__ import annotations

import math

import mujoco
import numpy as np


def yaw_quat(yaw: float) -> np.ndarray:
    """Rotation by ``yaw`` about world +z."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def yaw_pitch_quat(yaw: float, pitch: float) -> np.ndarray:
    """Quaternion of Rz(yaw) Ry(pitch): +x maps to (cos p cos y, cos p sin y, -sin p)."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    return np.array([cy * cp, -sy * sp, cy * sp, sy * cp])


def quat_z_to(direction: np.ndarray) -> np.ndarray:
    """Quaternion rotating +z onto ``direction``."""
    d = direction / max(np.linalg.norm(direction), 1e-12)
    q = np.zeros(4)
    mujoco.mju_quatZ2Vec(q, d)
    return q


def quat_from_axes(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Quaternion of the rotation whose columns (the frame's axes in world coordinates) are x, y, z."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.column_stack([x, y, z]).reshape(-1))
    return q


def look_at_quat(pos, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Quaternion of a MuJoCo camera at ``pos`` looking at ``target`` (camera -z forward)."""
    f = np.asarray(target, float) - np.asarray(pos, float)
    f /= np.linalg.norm(f)
    up = np.asarray(up, float)
    if abs(np.dot(f, up)) > 0.99:
        up = np.array([-1.0, 0.0, 0.0])  # looking straight down: image up is world -x
    x = np.cross(f, up)
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    return quat_from_axes(x, y, -f)


def head_normal(quat: np.ndarray) -> np.ndarray:
    """The head frame's +x axis in the world frame."""
    w, x, y, z = quat
    return np.array([1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w)])
