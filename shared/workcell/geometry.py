"""Rotations for every part of the workcell: unit quaternions ``w x y z`` and 3x3 matrices.

One copy of each helper for the simulator, perception and the planner (NumPy only, no MuJoCo), so
that the frame conventions of docs/contract.md are written once.
"""
from __future__ import annotations

import math

import numpy as np


def normalised_quat(q) -> np.ndarray:
    arr = np.asarray(q, dtype=float)
    return arr / np.linalg.norm(arr)


def quat_to_mat(q) -> np.ndarray:
    """Rotation matrix of a unit quaternion w x y z."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def mat_to_quat(mat) -> np.ndarray:
    """Unit quaternion w x y z (w >= 0) of a rotation matrix (Shepperd's method: stable everywhere)."""
    m = np.asarray(mat, dtype=float).reshape(3, 3)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    out = normalised_quat(q)
    return -out if out[0] < 0 else out


def x_axis(q) -> np.ndarray:
    """The +x axis of the frame of quaternion ``q`` (the head normal of a head quaternion)."""
    return quat_to_mat(normalised_quat(q))[:, 0]


def yaw_pitch_quat(yaw: float, pitch: float = 0.0) -> np.ndarray:
    """Quaternion of Rz(yaw) Ry(pitch): +x maps to (cos p cos y, cos p sin y, -sin p)."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    return np.array([cy * cp, -sy * sp, cy * sp, sy * cp])


def top_down_rotation(yaw: float) -> np.ndarray:
    """The gripper's grasp orientation: tool +z pointing straight down (world -z), the fingers
    closing along (cos yaw, sin yaw)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def quat_z_to(direction) -> np.ndarray:
    """The shortest rotation taking +z onto ``direction``."""
    d = np.asarray(direction, dtype=float)
    d = d / max(float(np.linalg.norm(d)), 1e-12)
    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ d)
    if c < -1.0 + 1e-12:  # opposite: half a turn about x
        return np.array([0.0, 1.0, 0.0, 0.0])
    axis = np.cross(z, d)
    return normalised_quat([1.0 + c, *axis])


def look_at_quat(pos, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Quaternion of a camera at ``pos`` looking at ``target`` along its -z, +y up (MuJoCo's camera
    convention). Looking straight down, image up is world -x."""
    f = np.asarray(target, float) - np.asarray(pos, float)
    f /= np.linalg.norm(f)
    up = np.asarray(up, float)
    if abs(np.dot(f, up)) > 0.99:
        up = np.array([-1.0, 0.0, 0.0])
    x = np.cross(f, up)
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    return mat_to_quat(np.column_stack([x, y, -f]))
