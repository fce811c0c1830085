"""End to end in the simulator (lockstep, in-process): the planner picks up the person's cube.

The harness stands in for perception and intent with oracles built from the simulator's truth, so
this tests the planner and its contract with robot_sim, not prediction: the heatmap names the true
cell with p_hat rising over the reach; the detection fires 0.1 s after the cube rests on the table.
Outputs take effect at their ``available_t`` (the latency charge).
"""
from __future__ import annotations

import numpy as np
import pytest

from services.planner.motion import InProcessOmpl, MotionPlanner
from services.planner.policy import ActionManager
from shared.config import Settings
from shared.markers import CUBE_SIZE
from shared.schemas import Heatmap, ObjectDetection

sim_module = pytest.importorskip("services.robot_sim.sim")

NO_IRREGULARITIES = {"hesitate": False, "change": False, "distract": False}


def run_placement(mode: str, cell=(2, 3), participant_seed=7, seed=42, horizon=9.0):
    settings = Settings(planner={"mode": mode, "ompl_process": False}, sim={"cameras": False})
    sim = sim_module.Simulator(settings, cameras=False)
    try:
        sim.reset(0)
        manager = ActionManager(settings, MotionPlanner(settings.planner, InProcessOmpl()))
        plan = sim.start_placement(cell, participant_seed=participant_seed, seed=seed, force=NO_IRREGULARITIES)
        pending, events, rejected, sent = [], {}, [], []
        resting_since = None
        detected = False
        n, m = settings.grid.shape
        while sim.t < plan.t_done + horizon:
            out = sim.step(0.01)
            for rs in out.robot_states:
                manager.on_robot_state(rs)
            for sk in out.skeletons:
                manager.on_skeleton(sk)
                if sk.t >= plan.t_start:
                    p_hat = 0.9 * float(np.clip((sk.t - plan.t_start) / (plan.t_release - plan.t_start), 0, 1))
                    p = np.zeros((n, m), np.float32)
                    p[cell] = p_hat
                    pending += manager.on_heatmap(Heatmap(t=sk.t, p=p, p_bar=p, p_hat=p_hat, cell=list(cell)))
            for ob in out.objects:
                resting = [k for k in range(len(ob.ids)) if not ob.held_by_human[k] and not ob.held_by_robot[k]
                           and abs(ob.pos[k][2] - settings.grid.table_z - CUBE_SIZE / 2) < 0.003
                           and settings.grid.cell_of(*ob.pos[k][:2]) is not None]
                if resting and resting_since is None:
                    resting_since = ob.t
                if resting and not detected and ob.t - resting_since >= 0.1:
                    detected = True
                    pos = ob.pos[resting[0]]
                    events.setdefault("detected", ob.t)
                    pending += manager.on_detection(ObjectDetection(
                        t=ob.t, detected=True, event="detected", pos=pos,
                        cell=list(settings.grid.cell_of(pos[0], pos[1]))))
            for ev in out.events:
                events.setdefault(ev.event, ev.t)
                if ev.event == "trajectory_rejected":
                    rejected.append(ev.data)
            pending += manager.tick(sim.t)
            sim.planner_alive()
            due = [o for o in pending if o.available_t <= sim.t + 1e-9]
            pending = [o for o in pending if o.available_t > sim.t + 1e-9]
            for o in due:
                if o.trajectory is not None:
                    sent.append(o.trajectory)
                    sim.submit_trajectory(o.trajectory)
            if "returned_ready" in events and events["returned_ready"] > events.get("grasp", np.inf):
                break
        return plan, events, rejected, sent
    finally:
        sim.close()


@pytest.mark.slow
def test_the_preemptive_planner_picks_up_a_cube_placed_by_the_simulated_person():
    plan, events, rejected, sent = run_placement("preemptive")
    assert rejected == []
    assert "grasp" in events, events
    assert events["left_ready"] < plan.t_release  # it moved before the object was even released
    assert sent[0].kind == "predictive"
    assert [t.kind for t in sent if t.kind != "predictive"][:2] == ["definitive", "return"]
    assert events["returned_ready"] > events["grasp"]


@pytest.mark.slow
def test_the_reactive_baseline_moves_only_after_the_detection_and_grasps_later():
    plan, events, rejected, sent = run_placement("reactive")
    assert rejected == [] and "grasp" in events
    assert events["left_ready"] > events["detected"]
    assert all(t.kind != "predictive" for t in sent)
    _, pre, _, _ = run_placement("preemptive")
    assert pre["grasp"] <= events["grasp"]
