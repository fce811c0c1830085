"""Camera frames carry correct OpenCV intrinsics and poses: truth projects onto what was rendered."""
from __future__ import annotations

import numpy as np
import pytest

from services.robot_sim.sim import Simulator
from shared.runtime.config import Settings

REGULAR = {"hesitate": False, "change": False, "distract": False}


@pytest.fixture(scope="module")
def frames():
    sim = Simulator(Settings(), cameras=True)
    try:
        plan = sim.start_placement((1, 2), participant_seed=3, seed=1, force=REGULAR)
        sim.run_until(plan.t_start + 0.5 * (plan.t_arrive - plan.t_start))
        out = sim.step(1.0 / 30)
        yield sim, out
    finally:
        sim.close()


def _project(frame, p_world):
    T = np.linalg.inv(frame.world_from_camera)
    p = T[:3, :3] @ p_world + T[:3, 3]
    uv = frame.K @ (p / p[2])
    return uv[:2], p[2]


def test_step_with_cameras_on_yields_both_cameras_at_the_configured_size(frames):
    sim, out = frames
    names = sorted(f.name for f in out.frames)
    assert names == ["base", "overhead"]
    for f in out.frames:
        assert f.rgb.shape == (240, 320, 3) and f.rgb.dtype == np.uint8
        assert f.depth.shape == (240, 320) and f.depth.dtype == np.float32
        assert f.t == pytest.approx(sim.t, abs=0.04)
        R = f.world_from_camera[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
        f.encode()  # a valid message


@pytest.mark.parametrize("name", ["base", "overhead"])
def test_palm_marker_projects_onto_red_pixels_at_the_right_depth(frames, name):
    sim, out = frames
    frame = next(f for f in out.frames if f.name == name)
    palm = sim.person.pose(frame.t).palm  # the pose the frame shows (sim.t may be a frame later)
    (u, v), z = _project(frame, palm)
    h, w = frame.depth.shape
    assert 0 <= u < w and 0 <= v < h, f"palm projects outside the {name} image"
    r, g, b = frame.rgb[int(round(v)), int(round(u))].astype(int)
    assert r > 200 and g < 60 and b < 60, f"{name}: pixel at the projected palm is {r, g, b}"
    assert frame.depth[int(round(v)), int(round(u))] == pytest.approx(z, abs=0.03)


def test_overhead_depth_is_planar_distance_to_the_table(frames):
    sim, out = frames
    frame = next(f for f in out.frames if f.name == "overhead")
    cam_z = frame.world_from_camera[2, 3]
    corner = np.array([*sim.grid.cell_center(sim.grid.n - 1, sim.grid.m - 1), sim.grid.table_z])
    (u, v), z = _project(frame, corner)
    assert frame.depth[int(round(v)), int(round(u))] == pytest.approx(cam_z - sim.grid.table_z, abs=0.003)
    assert z == pytest.approx(cam_z - sim.grid.table_z, abs=1e-6)


def test_overhead_marker_centroid_lies_at_its_projection_within_a_quarter_pixel(frames):
    import mujoco

    sim, _ = frames
    frame = sim.render("overhead")  # the person posed at sim.t, as the skeleton below
    cam = sim.renderer("overhead")
    seg = cam.segmentation(sim.data)
    gid = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, "marker_palm")
    vs, us = np.nonzero((seg[..., 0] == gid) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)))
    assert len(us) > 50
    (u, v), _ = _project(frame, sim.skeleton().palm)
    assert abs(us.mean() - u) < 0.25 and abs(vs.mean() - v) < 0.25
