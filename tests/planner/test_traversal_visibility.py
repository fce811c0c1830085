"""A predictive traversal never hides its cell from the overhead camera.

Hovering right above a cell puts the gripper and the arm between the overhead camera and the cube:
it would delay its detection, and with it the definitive action, by as long as the robot hovers.
The traversal pose therefore stops short of the cell (planner.traverse_offset_near/far).
"""
import mujoco
import numpy as np
import pytest

from services.perception.detection import CubeFinder
from services.planner.kinematics import build_goal_cache, solve_ik, tcp_pose
from services.planner.ssm import VIEW_CLEARANCE_M, SeparationGuard
from services.robot_sim.sim import Simulator
from shared.runtime.config import Settings
from shared.workcell.geometry import top_down_rotation
from shared.workcell.overhead import overhead_camera_pos


def visible_cells(settings: Settings, offset: tuple[float, float]) -> tuple[int, list[tuple[int, int]]]:
    grid = settings.grid
    goals = build_goal_cache(grid, settings.planner.traverse_height, settings.planner.pregrasp_clearance,
                             traverse_offset=offset)
    finder = CubeFinder(settings.perception.detection, grid.table_z)
    sim = Simulator(settings, cameras=True)
    hidden = []
    try:
        for i in range(grid.n):
            for j in range(grid.m):
                sim.reset()
                x, y = grid.cell_center(i, j)
                sim.put_cube((x, y))
                sim.data.qpos[sim.ids.arm_qpos] = goals.goal("traverse", (i, j))
                mujoco.mj_kinematics(sim.model, sim.data)
                seen = [c for c in finder.find_resting_cubes(sim.render("overhead"))
                        if np.hypot(c.pos[0] - x, c.pos[1] - y) < 0.02]
                if not seen:
                    hidden.append((i, j))
    finally:
        sim.close()
    return grid.n * grid.m, hidden


def test_with_the_arm_at_any_traversal_pose_the_overhead_camera_still_sees_a_cube_in_that_cell():
    s = Settings()
    cells, hidden = visible_cells(s, (s.planner.traverse_offset_near, s.planner.traverse_offset_far))
    assert hidden == [], f"{len(hidden)} of {cells} cells hidden"


@pytest.mark.slow
def test_hovering_right_above_the_cell_would_hide_most_cells():
    cells, hidden = visible_cells(Settings(), (0.0, 0.0))
    assert len(hidden) > cells // 2  # why the offset exists


def test_a_pose_the_planners_ray_check_passes_leaves_the_cube_in_the_cameras_view():
    """The SSM waiting poses are shifted from the traversal pose (services/planner/ssm.py); the
    planner keeps only those whose spheres keep `VIEW_CLEARANCE_M` from the overhead camera's ray to
    the cube. Rendered with the cube in place, every such pose leaves it detected; and the check
    is not empty: most poses pass it, and some the renderer hides are refused."""
    s = Settings()
    grid = s.grid
    goals = build_goal_cache(grid, s.planner.traverse_height, s.planner.pregrasp_clearance,
                             traverse_offset=(s.planner.traverse_offset_near, s.planner.traverse_offset_far))
    guard = SeparationGuard(None, grid.table_z, goals.yaw, overhead_camera_pos(grid))
    finder = CubeFinder(s.perception.detection, grid.table_z)
    sim = Simulator(s, cameras=True)
    passed, refused_hidden = 0, 0
    try:
        for cell in [(0, 0), (1, 6), (2, 3), (2, 9), (3, 5), (4, 1), (4, 7)]:
            x, y = grid.cell_center(*cell)
            ref = goals.goal("traverse", cell)
            shifts = np.array([[dx, 0.0, dz] for dx in (0.0, -0.08, 0.08, 0.15) for dz in (0.0, 0.08, 0.16, 0.24)])
            q, e = solve_ik(tcp_pose(ref)[1] + shifts, top_down_rotation(goals.yaw), ref[None], nominal=ref[None])
            gap = guard.view_gap(q, guard.hand_point(x, y))
            for qk, ek, gk in zip(q, e, gap):
                if ek > 1e-3:
                    continue
                sim.reset()
                sim.put_cube((x, y))
                sim.data.qpos[sim.ids.arm_qpos] = qk
                mujoco.mj_kinematics(sim.model, sim.data)
                seen = any(np.hypot(c.pos[0] - x, c.pos[1] - y) < 0.02
                           for c in finder.find_resting_cubes(sim.render("overhead")))
                if gk >= VIEW_CLEARANCE_M:
                    assert seen, f"cell {cell}: a pose {gk:.3f} m off the ray hides the cube"
                    passed += 1
                refused_hidden += gk < VIEW_CLEARANCE_M and not seen
    finally:
        sim.close()
    assert passed >= 50 and refused_hidden >= 5
