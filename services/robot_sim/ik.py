"""Top-down inverse kinematics of the gripper's tool centre point on the MuJoCo model.

Damped least squares on the 6-D TCP error (position + orientation), with joint limits enforced by
clamping. Used by the tests (every cell has a grasp and a pre-grasp) and by simple scripted motions;
the planner has its own kinematics.
"""
from __future__ import annotations

import math

import mujoco
import numpy as np

from shared.workcell import arm
from shared.workcell.geometry import top_down_rotation

from services.robot_sim.world import WorldIds


def solve_tcp(model: mujoco.MjModel, data: mujoco.MjData, ids: WorldIds, pos: np.ndarray, rot: np.ndarray,
              q_seed: np.ndarray, iters: int = 200, tol: float = 1e-4) -> tuple[np.ndarray, float]:
    """Joint angles placing the TCP at ``pos`` with orientation ``rot``; returns (q, residual).

    Uses (and overwrites) ``data.qpos`` of the arm; other joints are untouched.
    """
    q = np.clip(np.asarray(q_seed, float).copy(), arm.LOWER, arm.UPPER)
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    err = np.zeros(6)
    lam = 1e-2
    for _ in range(iters):
        data.qpos[ids.arm_qpos] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        cur_p = data.site_xpos[ids.tcp_site]
        cur_r = data.site_xmat[ids.tcp_site].reshape(3, 3)
        err[:3] = pos - cur_p
        err[3:] = 0.5 * sum(np.cross(cur_r[:, i], rot[:, i]) for i in range(3))
        res = float(np.linalg.norm(err[:3]) + 0.1 * np.linalg.norm(err[3:]))
        if res < tol:
            return q, res
        mujoco.mj_jacSite(model, data, jacp, jacr, ids.tcp_site)
        J = np.vstack([jacp[:, ids.arm_dof], jacr[:, ids.arm_dof]])
        dq = J.T @ np.linalg.solve(J @ J.T + lam * np.eye(6), err)
        step = np.max(np.abs(dq))
        if step > 0.2:
            dq *= 0.2 / step
        q = np.clip(q + dq, arm.LOWER, arm.UPPER)
    data.qpos[ids.arm_qpos] = q
    mujoco.mj_kinematics(model, data)
    cur_p = data.site_xpos[ids.tcp_site]
    cur_r = data.site_xmat[ids.tcp_site].reshape(3, 3)
    res = float(np.linalg.norm(pos - cur_p) + 0.1 * np.linalg.norm(
        0.5 * sum(np.cross(cur_r[:, i], rot[:, i]) for i in range(3))))
    return q, res


def grasp_yaws(cube_yaw: float = 0.0) -> list[float]:
    """Finger-closing directions that suit a cube of yaw ``cube_yaw`` (it has 90-degree symmetry)."""
    base = math.pi / 2 + cube_yaw  # the ready pose closes along world y
    return [base, base - math.pi / 2, base + math.pi / 2, base + math.pi]


def top_down_ik(model, data, ids, pos, q_seed, cube_yaw: float = 0.0, tol: float = 1e-3):
    """Best top-down solution over the cube's symmetric yaws: (q, yaw, residual) or None."""
    best = None
    for yaw in grasp_yaws(cube_yaw):
        q, res = solve_tcp(model, data, ids, np.asarray(pos, float), top_down_rotation(yaw), q_seed)
        if res < tol:
            cost = float(np.sum((q - q_seed) ** 2))
            if best is None or cost < best[3]:
                best = (q, yaw, res, cost)
    return None if best is None else best[:3]
