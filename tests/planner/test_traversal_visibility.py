"""A predictive traversal never hides its cell from the overhead camera.

Hovering right above a cell puts the gripper and the arm between the overhead camera and the cube:
it would delay its detection, and with it the definitive action, by as long as the robot hovers.
The traversal pose therefore stops short of the cell (planner.traverse_offset_near/far).
"""
import mujoco
import numpy as np
import pytest

from services.perception.detection import CubeFinder
from services.planner.kinematics import build_goal_cache
from services.robot_sim.sim import Simulator
from shared.runtime.config import Settings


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
