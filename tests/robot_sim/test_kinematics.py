"""The arm model reproduces the real Sawyer's kinematics and reaches every cell top-down."""
from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from services.robot_sim import ik
from services.robot_sim.world import build_model
from shared.workcell import arm, markers
from shared.runtime.config import Settings

from .conftest import pick_poses


def test_flange_forward_kinematics_matches_the_reference_within_1mm_and_0_01rad(reference_dir):
    ref = json.loads((reference_dir / "sawyer" / "fk_reference.json").read_text())
    model, ids = build_model(Settings())
    data = mujoco.MjData(model)
    assert len(ref["configs"]) >= 10
    for name, cfg in ref["configs"].items():
        data.qpos[ids.arm_qpos] = cfg["q"]
        mujoco.mj_kinematics(model, data)
        pos_err = np.linalg.norm(data.site_xpos[ids.flange_site] - np.array(cfg["site_pos"]))
        R = data.site_xmat[ids.flange_site].reshape(3, 3)
        R_ref = np.array(cfg["site_xmat"])
        ang_err = np.arccos(np.clip((np.trace(R_ref.T @ R) - 1) / 2, -1, 1))
        assert pos_err < 1e-3, f"{name}: flange position off by {pos_err * 1000:.3f} mm"
        assert ang_err < 0.01, f"{name}: flange orientation off by {ang_err:.4f} rad"
        for body, pos in cfg["body_pos"].items():
            bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
            assert np.linalg.norm(data.xpos[bid] - np.array(pos)) < 1e-3, f"{name}: body {body}"


def test_joint_limits_are_the_urdf_values():
    model, ids = build_model(Settings())
    for k, link in enumerate(arm.CHAIN):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, link.joint)
        assert model.jnt_limited[jid]
        np.testing.assert_allclose(model.jnt_range[jid], [link.lower, link.upper])
        np.testing.assert_allclose(model.actuator_forcerange[ids.arm_act[k]], [-link.max_effort, link.max_effort])


def test_ready_pose_points_the_gripper_down_above_the_grid():
    model, ids = build_model(Settings())
    data = mujoco.MjData(model)
    data.qpos[ids.arm_qpos] = arm.READY_Q
    mujoco.mj_forward(model, data)
    tcp = data.site_xpos[ids.tcp_site]
    z_axis = data.site_xmat[ids.tcp_site].reshape(3, 3)[:, 2]
    assert z_axis[2] < -0.999, "TCP z should point straight down"
    assert abs(tcp[0] - 0.38) < 0.01 and abs(tcp[1]) < 0.01
    assert tcp[2] - Settings().grid.table_z == pytest.approx(0.40 - arm.TCP_OFFSET, abs=0.01)
    flange = data.site_xpos[ids.flange_site]
    assert np.linalg.norm(tcp - flange) == pytest.approx(arm.TCP_OFFSET, abs=1e-9)
    assert data.ncon == 0


def _robot_contacts(model, data, ids):
    robot = set(ids.robot_geoms.tolist())
    out = []
    for c in data.contact[:data.ncon]:
        if c.geom1 in robot or c.geom2 in robot:
            out.append((mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, c.geom1),
                        mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, c.geom2), c.dist))
    return out


def test_every_cell_has_a_collision_free_top_down_grasp_and_pregrasp_within_limits(sim):
    model, ids = sim.model, sim.ids
    data = mujoco.MjData(model)
    g = sim.grid
    c = sim.put_cube(g.cell_center(0, 0))
    qa = ids.cube_qpos[c]
    for i in range(g.n):
        for j in range(g.m):
            x, y = g.cell_center(i, j)
            pre, grasp = pick_poses(sim, x, y)
            for q, what in ((pre, "pre-grasp"), (grasp, "grasp")):
                assert arm.within_limits(q), f"cell {(i, j)} {what} outside the joint limits"
                data.qpos[:] = sim.data.qpos
                data.qpos[ids.arm_qpos] = q
                data.qpos[ids.finger_qpos] = 0.0  # open
                data.qpos[qa:qa + 3] = [x, y, sim.layout.table_z + markers.CUBE_SIZE / 2]
                data.qpos[qa + 3:qa + 7] = [1, 0, 0, 0]
                mujoco.mj_forward(model, data)
                tcp = data.site_xpos[ids.tcp_site]
                want_z = sim.layout.table_z + markers.CUBE_SIZE / 2 + (0.10 if what == "pre-grasp" else 0.0)
                assert np.linalg.norm(tcp - [x, y, want_z]) < 1e-3
                assert data.site_xmat[ids.tcp_site].reshape(3, 3)[2, 2] < -0.999
                contacts = _robot_contacts(model, data, ids)
                assert not contacts, f"cell {(i, j)} {what} collides: {contacts}"


def test_inverse_kinematics_rejects_an_unreachable_point(sim):
    data = mujoco.MjData(sim.model)
    assert ik.top_down_ik(sim.model, data, sim.ids, [2.5, 0.0, 0.0], arm.READY_Q) is None
