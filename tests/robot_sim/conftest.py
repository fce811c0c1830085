"""Shared helpers for the robot_sim tests: a simulator without cameras and scripted arm moves."""
from __future__ import annotations

import services.robot_sim  # noqa: F401  (chooses MUJOCO_GL before mujoco is imported)
import mujoco
import numpy as np
import pytest

from services.robot_sim import ik
from services.robot_sim.executor import joint_move
from services.robot_sim.sim import Simulator
from shared.workcell import arm, markers
from shared.runtime.config import Settings


@pytest.fixture
def sim():
    s = Simulator(Settings(), cameras=False)
    try:
        yield s
    finally:
        s.close()


def run_alive(sim: Simulator, t_end: float, chunk: float = 0.05):
    """Step to ``t_end`` while feeding the watchdog, as a live planner would; returns the outputs."""
    outs = []
    while sim.t < t_end - 1e-9:
        sim.planner_alive()
        outs.append(sim.step(min(chunk, t_end - sim.t)))
    return outs


def pick_poses(sim: Simulator, x: float, y: float, cube_yaw: float = 0.0):
    """(pre-grasp, grasp) joint configurations for a cube centred at (x, y) on the table."""
    scratch = mujoco.MjData(sim.model)
    zc = sim.layout.table_z + markers.CUBE_SIZE / 2
    pre = ik.top_down_ik(sim.model, scratch, sim.ids, [x, y, zc + 0.10], arm.READY_Q, cube_yaw)
    assert pre is not None, f"no pre-grasp for ({x:.3f}, {y:.3f})"
    grasp = ik.top_down_ik(sim.model, scratch, sim.ids, [x, y, zc], pre[0], cube_yaw)
    assert grasp is not None, f"no grasp for ({x:.3f}, {y:.3f})"
    return pre[0], grasp[0]


def scripted_pick(sim: Simulator, x: float, y: float):
    """Ready -> pre-grasp -> grasp -> close -> lift 10 cm; returns every event seen."""
    pre, grasp = pick_poses(sim, x, y)
    events = []

    def go(traj, settle=0.2):
        sim.submit_trajectory(traj)
        for o in run_alive(sim, float(traj.times[-1]) + settle):
            events.extend(o.events)

    go(joint_move(sim.robot_state().q, pre, sim.t, speed=0.6, traj_id="pre"))
    go(joint_move(pre, grasp, sim.t, speed=0.2, traj_id="down"))
    close = joint_move(grasp, grasp, sim.t, gripper=0.0, traj_id="close")
    close.times = np.linspace(sim.t, sim.t + 0.4, len(close.times))
    go(close)
    go(joint_move(grasp, pre, sim.t, speed=0.3, gripper=0.0, traj_id="lift"))
    return events
