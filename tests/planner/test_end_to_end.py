"""End to end in the simulator (lockstep, in-process): the planner picks up the person's cube.

The harness stands in for perception and intent with oracles built from the simulator's truth, so
this tests the planner and its contract with robot_sim, not prediction: the heatmap names the true
cell with p_hat rising over the reach; the detection fires 0.1 s after the cube rests on the table.
Outputs take effect at their ``available_t`` (the latency charge). The simulator's trial events
reach the planner first in each step, as the service subscribes to them (``tell_planner``).
"""
from __future__ import annotations

import numpy as np
import pytest

from services.planner.motion import InProcessOmpl, MotionPlanner
from services.planner.manager import ActionManager
from shared.workcell import arm
from shared.runtime.config import Settings
from shared.workcell.markers import CUBE_SIZE
from shared.contract.messages import Heatmap, ObjectDetection

sim_module = pytest.importorskip("services.robot_sim.sim")
executor_module = pytest.importorskip("services.robot_sim.executor")

NO_IRREGULARITIES = {"hesitate": False, "change": False, "distract": False}


def run_placement(mode: str, cell=(2, 3), participant_seed=7, seed=42, horizon=9.0, reset_then_cell=None,
                  tell_planner=True, then_cell=None, guess_cell=None):
    """One placement; with ``reset_then_cell`` the simulator is reset (keeping its clock, as the
    control service does at a trial start) half-way through the first predictive motion and the
    person then places a cube in that cell. With ``then_cell`` a second placement follows once the
    arm is back at ready, and from the first grasp until the person starts again the heatmap stays
    confident about the first cell (an intent model's stale hidden state while the person rests).
    Returns (plan, first time of each event, rejections, trajectories sent, the reset's sim time or
    None, the manager's counters); with ``then_cell`` the events are the second placement's and
    ``events["first"]`` holds the first one's. With ``guess_cell`` the heatmap names that cell
    instead of the true one (a wrong prediction the definitive action has to correct)."""
    settings = Settings(planner={"mode": mode, "ompl_process": False}, sim={"cameras": False})
    sim = sim_module.Simulator(settings, cameras=False)
    try:
        sim.reset(0)
        manager = ActionManager(settings, MotionPlanner(settings.planner, InProcessOmpl()))
        plan = sim.start_placement(cell, participant_seed=participant_seed, seed=seed, force=NO_IRREGULARITIES)
        pending, events, rejected, sent = [], {}, [], []
        resting_since = None
        detected = False
        t_reset = None
        first_events = None
        n, m = settings.grid.shape
        while sim.t < plan.t_done + horizon:
            if reset_then_cell is not None and t_reset is None and sent and sent[0].kind == "predictive" \
                    and sim.t >= 0.5 * (sent[0].times[0] + sent[0].times[-1]):
                assert sim.robot_state().trajectory_id == sent[0].id  # really mid-motion
                sim.reset(0, keep_time=True)
                t_reset = sim.t
                pending = []  # robot_sim drops the trajectories it has not picked up yet
                cell = tuple(reset_then_cell)
                plan = sim.start_placement(cell, participant_seed=participant_seed, seed=seed + 1,
                                           force=NO_IRREGULARITIES)
                events, resting_since, detected = {}, None, False
            out = sim.step(0.01)
            for ev in out.events:
                events.setdefault(ev.event, ev.t)
                if ev.event == "trajectory_rejected":
                    rejected.append(ev.data)
                if tell_planner:
                    pending += manager.on_trial_event(ev)
            for rs in out.robot_states:
                manager.on_robot_state(rs)
            for sk in out.skeletons:
                manager.on_skeleton(sk)
                guess, p_hat = None, 0.0
                if sk.t >= plan.t_start:
                    guess = cell if guess_cell is None else tuple(guess_cell)
                    p_hat = 0.9 * float(np.clip((sk.t - plan.t_start) / (plan.t_release - plan.t_start), 0, 1))
                elif then_cell is not None and ("grasp" in events or first_events is not None):
                    guess, p_hat = (tuple(first_cell) if first_events is not None else cell), 0.9  # stale
                if guess is not None:
                    p = np.zeros((n, m), np.float32)
                    p[guess] = p_hat
                    pending += manager.on_heatmap(Heatmap(t=sk.t, p=p, p_bar=p, p_hat=p_hat, cell=list(guess)))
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
            pending += manager.tick(sim.t)
            sim.planner_alive()
            due = [o for o in pending if o.available_t <= sim.t + 1e-9]
            pending = [o for o in pending if o.available_t > sim.t + 1e-9]
            for o in due:
                if o.trajectory is not None:
                    sent.append(o.trajectory)
                    try:
                        sim.submit_trajectory(o.trajectory)
                    except executor_module.TrajectoryRejected:
                        pass  # as in the service: the running motion goes on, the event tells why
            if "returned_ready" in events and events["returned_ready"] > events.get("grasp", np.inf):
                if then_cell is None or first_events is not None:
                    break
                first_events, first_cell, cell = events, cell, tuple(then_cell)
                plan = sim.start_placement(cell, participant_seed=participant_seed, seed=seed + 2,
                                           force=NO_IRREGULARITIES)
                events, resting_since, detected = {}, None, False
        if first_events is not None:
            events["first"] = first_events
        return plan, events, rejected, sent, t_reset, dict(manager.counters)
    finally:
        sim.close()


@pytest.mark.slow
def test_the_preemptive_planner_picks_up_a_cube_placed_by_the_simulated_person():
    plan, events, rejected, sent, _, counters = run_placement("preemptive")
    assert rejected == [] and "reconciled" not in counters  # the simulator ran every plan: no false alarm
    assert "grasp" in events, events
    assert events["left_ready"] < plan.t_release  # it moved before the object was even released
    assert sent[0].kind == "predictive"
    assert [t.kind for t in sent if t.kind != "predictive"][:2] == ["definitive", "return"]
    assert events["returned_ready"] > events["grasp"]


@pytest.mark.slow
def test_a_wrong_prediction_corrected_mid_motion_still_grasps_at_the_first_attempt():
    # the definitive action preempts the predictive traversal while the arm moves fast
    plan, events, rejected, sent, _, counters = run_placement("preemptive", cell=(3, 8), guess_cell=(3, 4),
                                                              participant_seed=1)
    assert sent[0].kind == "predictive" and sent[0].goal_cell == [3, 4]
    assert rejected == [] and "reconciled" not in counters, counters  # the arm stayed on every plan
    assert "grasp" in events and events["returned_ready"] > events["grasp"]
    picks = [t for t in sent if t.kind == "definitive" and "grasp" in t.stage]
    assert len(picks) == 1, [t.stage for t in sent]


@pytest.mark.slow
def test_the_reactive_baseline_moves_only_after_the_detection_and_grasps_later():
    plan, events, rejected, sent, _, counters = run_placement("reactive")
    assert rejected == [] and "reconciled" not in counters and "grasp" in events
    assert events["left_ready"] > events["detected"]
    assert all(t.kind != "predictive" for t in sent)
    pre = run_placement("preemptive")[1]
    assert pre["grasp"] <= events["grasp"]


@pytest.mark.slow
@pytest.mark.parametrize("tell_planner", [True, False], ids=["with_reset_event", "measured_state_only"])
def test_a_sim_reset_during_a_predictive_motion_leads_to_a_fresh_start_and_the_next_pick(tell_planner):
    plan, events, rejected, sent, t_reset, counters = run_placement(
        "preemptive", cell=(0, 9), reset_then_cell=(4, 2), tell_planner=tell_planner)
    assert t_reset is not None and events.get("sim_reset") == pytest.approx(t_reset)
    after = [t for t in sent if t.times[0] > t_reset]
    assert after and after[0].kind == "predictive" and after[0].goal_cell == [4, 2]
    # planned from where the reset put the arm (ready), not from the predictive motion it cut short
    np.testing.assert_allclose(after[0].q[0], arm.READY_Q, atol=0.02)
    assert rejected == []
    # told: the reset event drops everything; not told: the robot state reveals it (no id reported)
    assert counters.get("sim_resets", 0) == (2 if tell_planner else 0)  # the harness's first reset, at t=0, too
    assert tell_planner or counters["reconciled"] == 1
    assert "grasp" in events and events["returned_ready"] > events["grasp"] > t_reset, events


@pytest.mark.slow
def test_between_placements_stale_confident_heatmaps_move_nothing_until_the_arm_is_back_and_the_next_cube_is_picked():
    plan, events, rejected, sent, _, counters = run_placement("preemptive", cell=(1, 6), then_cell=(3, 2))
    first = events["first"]
    assert rejected == [] and "reconciled" not in counters
    assert "grasp" in first and "grasp" in events, (first, events)
    # no predictive motion while the arm holds the cube and goes to the bin and back to ready
    busy = [t for t in sent if t.kind == "predictive" and first["grasp"] <= t.times[0] <= first["returned_ready"]]
    assert busy == []
    # back at ready, the next placement's cube is picked (its definitive action targets the new cell)
    second = [t for t in sent if t.kind == "definitive" and t.times[0] > first["returned_ready"]]
    assert second and second[0].goal_cell == [3, 2]
    assert events["returned_ready"] > events["grasp"] > first["returned_ready"]
