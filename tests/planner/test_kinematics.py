"""Kinematics: FK equals the reference model, spheres cover the capsules, IK reaches every cell's goals."""
from __future__ import annotations

import json

import numpy as np

from services.planner import kinematics as K
from shared.workcell import arm
from shared.runtime.config import GridConfig
from shared.workcell.markers import CUBE_SIZE


def test_forward_kinematics_matches_the_mujoco_reference(reference_dir):
    ref = json.loads((reference_dir / "sawyer" / "fk_reference.json").read_text())
    for name, c in ref["configs"].items():
        R, p = K.flange_pose(np.array(c["q"]))
        np.testing.assert_allclose(p, c["site_pos"], atol=1e-9, err_msg=name)
        np.testing.assert_allclose(R, c["site_xmat"], atol=1e-9, err_msg=name)
        _, ps = K.link_frames(np.array(c["q"]))
        for k, link in enumerate(arm.CHAIN):
            np.testing.assert_allclose(ps[k], c["body_pos"][link.name], atol=1e-9, err_msg=f"{name} {link.name}")


def test_forward_kinematics_is_vectorised_over_rollouts_and_timesteps():
    rng = np.random.default_rng(0)
    q = rng.uniform(arm.LOWER, arm.UPPER, size=(4, 6, 7))
    R, p = K.tcp_pose(q)
    assert R.shape == (4, 6, 3, 3) and p.shape == (4, 6, 3)
    for a in range(4):
        for b in range(6):
            Ri, pi = K.tcp_pose(q[a, b])
            np.testing.assert_allclose(p[a, b], pi, atol=1e-12)
            np.testing.assert_allclose(R[a, b], Ri, atol=1e-12)
    centres = K.sphere_centres(q)
    xyz = K.sphere_xyz(q.reshape(-1, 7))
    np.testing.assert_allclose(np.moveaxis(xyz, 0, -1).reshape(centres.shape), centres, atol=1e-12)


def test_collision_spheres_cover_every_capsule_axis():
    q = arm.READY_Q
    Rs, ps = K.link_frames(q)
    Rf, pf = K.flange_pose(q)
    centres = K.sphere_centres(q)
    capsules = [(Rs[k], ps[k], cap) for k, link in enumerate(arm.CHAIN) for cap in link.capsules]
    capsules.append((Rf, pf, arm.GRIPPER_CAPSULE))
    for R, p, (a, b, r) in capsules:
        for s in np.linspace(0, 1, 25):
            x = p + R @ (np.asarray(a) + s * (np.asarray(b) - np.asarray(a)))
            d2 = np.sum((centres - x) ** 2, axis=1)
            covered = np.sqrt(np.maximum(K.SPHERES.radius**2 - d2, 0.0)).max()
            # the spheres cover the capsule's cross-section at every axis point to >= 0.85 of its radius
            assert covered >= 0.85 * r


def test_goal_cache_reaches_every_cell_top_down_within_limits():
    grid = GridConfig()
    cache = K.build_goal_cache(grid, traverse_height=0.20, pregrasp_clearance=0.05)
    for name in K.GOAL_NAMES:
        assert cache.ok[name].all(), name
        q = cache.q[name]
        assert np.all(q >= arm.LOWER) and np.all(q <= arm.UPPER)
        R, p = K.tcp_pose(q)
        xy = np.array([[grid.cell_center(i, j) for j in range(grid.m)] for i in range(grid.n)])
        np.testing.assert_allclose(p[..., :2], xy, atol=1e-4)
        np.testing.assert_allclose(p[..., 2], grid.table_z + cache.heights[name], atol=1e-4)
        np.testing.assert_allclose(R[..., :, 2], np.broadcast_to([0, 0, -1.0], R.shape[:-1]), atol=1e-4)
    assert cache.heights["grasp"] == CUBE_SIZE / 2
    # neighbouring cells get neighbouring joint goals (one configuration family)
    step = np.abs(np.diff(cache.q["traverse"], axis=1)).max()
    assert step < 0.5


def test_goal_cache_builds_for_a_10_by_20_grid():
    grid = GridConfig(n=10, m=20, cell=0.04)
    cache = K.build_goal_cache(grid)
    assert all(cache.ok[name].all() for name in K.GOAL_NAMES)
    assert cache.q["grasp"].shape == (10, 20, 7)
