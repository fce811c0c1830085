"""The planner follows what the simulator really executes: rejected trajectories, trajectories the
robot does not report as running, a measured state far from the plan, unexpected stops and resets
all lead to a plan from the measured state. Scripted inputs, no simulator."""
from __future__ import annotations

import numpy as np

from services.planner.motion import sample
from services.robot_sim import executor
from shared.workcell import arm
from shared.contract.messages import ObjectDetection, RobotState, TrialEvent
from tests.planner.conftest import reaching_person
from tests.planner.test_policy import detection, heatmap, make_manager, trajectories


def on_plan(traj, t, at=None, **kw) -> RobotState:
    """The robot measured at t exactly where ``traj`` has it at ``at`` (default t), reporting ``traj``
    as running (fields in ``kw`` override)."""
    q, v = sample(traj, t if at is None else at)
    fields = dict(t=t, q=q, dq=v, trajectory_id=traj.id if t < traj.times[-1] else None, holding=False)
    fields.update(kw)
    return RobotState(**fields)


def rejected(t, traj, reason="starts 1.200 rad from the current state (limit 0.5 rad): plan from the robot state"):
    return TrialEvent(t=t, event="trajectory_rejected", source="robot_sim", data={"id": traj.id, "reason": reason})


def test_a_rejected_trajectory_is_planned_again_from_the_measured_state(goals):
    m, s = make_manager(goals)
    (first,) = trajectories(m.on_heatmap(heatmap(1.0, (0, 9), 0.7)))
    for k in range(1, 6):  # the simulator executes the first guess
        m.on_robot_state(on_plan(first, first.times[0] + 0.05 * k))
    t = first.times[0] + 0.25  # mid-motion
    trajectories(m.on_heatmap(heatmap(t, (4, 0), 0.7)))  # a far cell, not yet persistent
    (second,) = trajectories(m.on_heatmap(heatmap(t + 0.04, (4, 0), 0.7)))
    # the simulator refuses it and goes on with the first one
    measured = on_plan(first, t + 0.1)
    m.on_robot_state(measured)
    (out,) = m.on_trial_event(rejected(t + 0.1, second))
    assert "reconcile" in out.status.note and out.trajectory is None
    assert m.active is None and m.counters["rejected"] == 1
    # the next heatmap plans again, from where the arm really is (and moves), not from the refused plan
    t_next = t + 0.11 + s.planner.retry_s
    lag = 0.15  # the arm runs a little behind its schedule
    measured = on_plan(first, t_next, at=t_next - lag)
    m.on_robot_state(measured)
    (third,) = trajectories(m.on_heatmap(heatmap(t_next, (4, 0), 0.7)))
    assert third.kind == "predictive" and third.goal_cell == [4, 0]
    t0 = third.times[0]
    q_expected = np.asarray(measured.q) + np.asarray(measured.dq) * (t0 - measured.t)
    np.testing.assert_allclose(third.q[0], q_expected, atol=1e-9)
    q_refused, _ = sample(second, t0)
    assert np.abs(third.q[0] - q_refused).max() > 0.05  # not where the refused plan would have the arm
    q_sim, _ = sample(first, t0 - lag)
    executor.validate(third, t0, q_sim)  # the simulator accepts it


def test_a_rejection_of_someone_elses_or_an_older_trajectory_changes_nothing(goals):
    m, s = make_manager(goals)
    (pred,) = trajectories(m.on_heatmap(heatmap(1.0, (2, 3), 0.7)))
    other = TrialEvent(t=1.1, event="trajectory_rejected", data={"id": "too-fast", "reason": "speed"})
    assert m.on_trial_event(other) == []
    assert m.active is not None and m.active.trajectory.id == pred.id and "rejected" not in m.counters


def test_a_trajectory_the_robot_does_not_report_running_is_dropped_after_the_grace(goals):
    m, s = make_manager(goals)
    (pred,) = trajectories(m.on_heatmap(heatmap(1.0, (2, 3), 0.7)))
    grace = s.planner.reconcile_grace_s
    # the arm is where we planned it, but the robot says it runs another trajectory (ours got lost)
    m.on_robot_state(on_plan(pred, pred.times[0] + 0.5 * grace, trajectory_id="predictive-0"))
    assert m.tick(pred.times[0] + 0.5 * grace) == [] and m.active is not None  # within the grace
    m.on_robot_state(on_plan(pred, pred.times[0] + 0.5 * grace + 0.01))  # ours, as expected
    assert m.tick(pred.times[0] + grace + 0.02) == [] and m.active is not None
    t = pred.times[0] + grace + 0.05
    m.on_robot_state(on_plan(pred, t, trajectory_id="predictive-0"))
    (out,) = m.tick(t)
    assert "instead of" in out.status.note and m.active is None and m.counters["reconciled"] == 1


def test_a_measured_state_far_from_the_plan_drops_the_action_also_after_its_end(goals):
    m, s = make_manager(goals)
    (pred,) = trajectories(m.on_heatmap(heatmap(1.0, (4, 9), 0.7)))
    t = pred.times[-1] + 0.5  # the arm waits above the guessed cell
    m.on_robot_state(on_plan(pred, t))
    assert m.tick(t) == [] and m.active is not None
    # then it is back at ready (a reset whose event the planner missed): nothing runs, so no id to compare
    m.on_robot_state(RobotState(t=t + 0.01, q=arm.READY_Q, dq=np.zeros(7)))
    (out,) = m.tick(t + 0.01)
    assert "rad from" in out.status.note and m.active is None
    (new,) = trajectories(m.on_heatmap(heatmap(t + 0.5, (4, 9), 0.7)))
    np.testing.assert_allclose(new.q[0], arm.READY_Q)
    executor.validate(new, t + 0.5, arm.READY_Q)


def test_small_tracking_errors_do_not_drop_the_action(goals):
    m, s = make_manager(goals)
    (pred,) = trajectories(m.on_heatmap(heatmap(1.0, (4, 9), 0.7)))
    lag = 0.3  # rad on one joint: more than the blends of a preemption put the measured arm off our plan
    for k in range(1, 12):
        t = pred.times[0] + 0.1 * k
        st = on_plan(pred, t)
        st.q = st.q + np.r_[lag, np.zeros(6)]
        m.on_robot_state(st)
        assert m.tick(t) == []
    assert m.active is not None and "reconciled" not in m.counters


def stopped_mid_definitive(goals, reason: str):
    """A manager whose definitive action to (2, 6) the simulator stopped 0.4 s in, for ``reason``;
    returns (manager, settings, where the arm stopped, when)."""
    m, s = make_manager(goals)
    (defi,) = trajectories(m.on_detection(detection(s, 1.0, (2, 6))))
    t = defi.times[0] + 0.4
    q_stop, _ = sample(defi, t)
    m.on_robot_state(RobotState(t=t, q=q_stop, dq=np.zeros(7), stopped_reason=reason))
    return m, s, q_stop, t


def test_an_unexpected_stop_drops_the_definitive_action_which_is_planned_again_from_the_measured_state(goals):
    m, s, q_stop, t = stopped_mid_definitive(goals, "watchdog: no planner message")
    outs = m.tick(t)
    assert "reconcile: robot stopped" in outs[0].status.note
    (again,) = trajectories(outs)  # the definitive action again, from where the arm stopped
    assert again.kind == "definitive" and again.goal_cell == [2, 6] and again.stage.startswith("pregrasp")
    np.testing.assert_allclose(again.q[0], q_stop)
    executor.validate(again, t, q_stop)


def test_a_dropped_return_is_planned_again_and_still_takes_the_cube_to_the_bin(goals):
    m, s = make_manager(goals)
    (defi,) = trajectories(m.on_detection(detection(s, 1.0, (2, 4))))
    t = defi.times[-1] + 0.01
    m.on_robot_state(on_plan(defi, t, gripper=0.0, holding=True))
    (ret,) = trajectories(m.tick(t))
    assert ret.kind == "return"
    m.on_robot_state(on_plan(ret, t + 0.05, gripper=0.0, holding=True, trajectory_id=defi.id))
    outs = m.on_trial_event(rejected(t + 0.05, ret))
    assert "reconcile" in outs[0].status.note and m.active is None
    assert m.on_heatmap(heatmap(t + 0.2, (2, 4), 0.9)) == []  # still holding the cube: no predictive action
    (again,) = trajectories(m.tick(t + 0.2))
    assert again.kind == "return" and again.stage == "bin+drop+ready"
    np.testing.assert_allclose(again.q[-1], arm.READY_Q)


def _held_on_the_way(goals):
    """A predictive motion towards (2, 5), then the person's arm across its path: the planner holds.
    Returns the manager, the predictive trajectory, the hold and the time of the hold."""
    m, s = make_manager(goals)
    (pred,) = trajectories(m.on_heatmap(heatmap(1.0, (2, 5), 0.6)))
    t_check = pred.times[0] + 0.3 * (pred.times[-1] - pred.times[0])
    x, y = s.grid.cell_center(2, 5)
    m.on_keypoints(reaching_person(palm=(x, y, 0.12), elbow=(x + 0.25, y, 0.15), t=t_check))
    (hold,) = trajectories(m.tick(t_check))
    return m, pred, hold, t_check


def test_the_planners_own_hold_is_not_mistaken_for_an_unexpected_stop(goals):
    m, pred, hold, t_check = _held_on_the_way(goals)
    assert hold.kind == "stop"
    q_hold = hold.q[0]
    m.on_robot_state(RobotState(t=t_check + 0.2, q=q_hold, dq=np.zeros(7), stopped_reason=f"stop trajectory {hold.id}"))
    assert all("reconcile" not in o.status.note for o in m.tick(t_check + 0.2))
    assert m.active is not None and "reconciled" not in m.counters


def test_after_a_hold_the_motion_resumes_from_where_the_arm_came_to_rest(goals):
    m, pred, hold, t_check = _held_on_the_way(goals)
    # the executor decelerates to rest, a little beyond the pose the hold names
    _, v = sample(pred, hold.times[0])
    q_rest = hold.q[0] + 0.1 * v / np.abs(v).max()
    m.on_robot_state(RobotState(t=t_check + 0.3, q=q_rest, dq=np.zeros(7), stopped_reason=f"stop trajectory {hold.id}"))
    m.on_keypoints(reaching_person(t=t_check + 0.3))  # the hand leaves
    later = []
    for k in range(1, 10):
        later += trajectories(m.tick(t_check + 0.3 + 0.1 * k))
        if later:
            break
    assert later and later[0].kind == "predictive"
    np.testing.assert_allclose(later[0].q[0], q_rest)
    np.testing.assert_allclose(later[0].q[-1], pred.q[-1])


def test_a_sim_reset_mid_action_drops_all_action_state_and_the_next_plan_starts_at_ready(goals):
    m, s = make_manager(goals)
    (pred,) = trajectories(m.on_heatmap(heatmap(1.0, (0, 9), 0.7)))
    (defi,) = trajectories(m.on_detection(detection(s, 1.4, (0, 8))))
    t = defi.times[0] + 0.5
    m.on_robot_state(on_plan(defi, t))
    (out,) = m.on_trial_event(TrialEvent(t=t, event="sim_reset", source="robot_sim", data={"seed": 0}))
    assert out.status.action == "idle" and "dropped" in out.status.note
    assert m.active is None and m.object_pos is None and m.handled_pos is None and m.busy is None
    assert m.tick(t + 0.5) == []  # nothing pending: no definitive, no return to the bin
    m.on_robot_state(on_plan(defi, t))  # a state measured before the reset, delivered late: ignored
    assert m.robot is None
    m.on_robot_state(RobotState(t=t + 0.01, q=arm.READY_Q, dq=np.zeros(7)))
    # the last placement's confident heatmaps are fine now (a fresh start), from the ready pose
    (new,) = trajectories(m.on_heatmap(heatmap(t + 0.6, (0, 8), 0.7)))
    assert new.kind == "predictive" and new.stage == "traversal"
    np.testing.assert_allclose(new.q[0], arm.READY_Q)
    executor.validate(new, t + 0.6, arm.READY_Q)
    # a cube detected after the reset gets the definitive action
    (defi2,) = trajectories(m.on_detection(detection(s, t + 1.0, (4, 1))))
    assert defi2.kind == "definitive" and defi2.goal_cell == [4, 1]


def test_a_plan_in_flight_when_the_sim_resets_is_discarded(goals):
    from services.planner.motion import InProcessOmpl, MotionPlanner
    from services.planner.manager import ActionManager
    from shared.runtime.config import Settings

    settings = Settings(planner={"ompl_process": False})
    reset = TrialEvent(t=1.05, event="sim_reset", source="robot_sim")
    calls, sent = [], []

    def clock():  # the reset arrives while the planner plans (the clock is read around planning)
        calls.append(1)
        if m.busy is not None and not sent:
            sent.append(reset)
            m.on_trial_event(reset)
        return float(len(calls))

    m = ActionManager(settings, MotionPlanner(settings.planner, InProcessOmpl()), goals, clock=clock)
    m.on_robot_state(RobotState(t=0.0, q=arm.READY_Q, dq=np.zeros(7)))
    assert m.on_heatmap(heatmap(1.0, (2, 3), 0.7)) == []
    assert m.active is None and m.busy is None and m.counters["superseded"] == 1


def test_a_stop_by_request_halts_the_planner_until_the_robot_is_cleared(goals):
    m, s, q_stop, t = stopped_mid_definitive(goals, "trial aborted")
    (out,) = m.tick(t)
    assert out.trajectory is None and out.status.note.startswith("halted") and m.active is None
    sent = []
    for k in range(1, 20):  # an aborted trial: the arm must stay where it stopped
        tk = t + 0.1 * k
        m.on_robot_state(RobotState(t=tk, q=q_stop, dq=np.zeros(7), stopped_reason="trial aborted"))
        sent += trajectories(m.on_heatmap(heatmap(tk, (0, 9), 0.9)))
        sent += trajectories(m.on_detection(detection(s, tk, (1, 1))))
        sent += trajectories(m.tick(tk))
    assert sent == [] and m.counters["halts"] == 1
    # the simulator was reset (its state no longer carries the stop): a fresh start from the measured state
    m.on_robot_state(RobotState(t=t + 2.1, q=arm.READY_Q, dq=np.zeros(7)))
    (pred,) = trajectories(m.on_heatmap(heatmap(t + 2.2, (0, 9), 0.9)))
    np.testing.assert_allclose(pred.q[0], arm.READY_Q)


def test_a_cube_taken_away_before_its_replanned_definitive_action_starts_cancels_it(goals):
    m, s = make_manager(goals)
    (defi,) = trajectories(m.on_detection(detection(s, 1.0, (2, 6))))
    m.on_trial_event(rejected(1.05, defi))  # dropped: the definitive action waits to be planned again
    m.on_detection(ObjectDetection(t=1.06, detected=False, event="cleared", pos=np.zeros(3)))
    for k in range(1, 10):  # the person took the cube back: nothing is left to pick
        assert trajectories(m.tick(1.06 + 0.05 * k)) == []
    assert m.active is None and m.object_pos is None
    (again,) = trajectories(m.on_detection(detection(s, 2.0, (1, 3))))  # a new cube is picked as usual
    assert again.kind == "definitive" and again.goal_cell == [1, 3]


def test_after_a_sim_reset_perceptions_last_updates_of_the_old_cube_do_not_start_a_pick(goals):
    # perception does not know of the reset: its debounce reports the cube the reset took away for a
    # few more frames (``update`` events measured after the reset) before it clears the track
    m, s = make_manager(goals, mode="reactive")
    assert trajectories(m.on_detection(detection(s, 1.0, (4, 6)))) != []  # the cube of a placement
    m.on_trial_event(TrialEvent(t=2.0, event="sim_reset", source="robot_sim", data={"seed": 0}))
    m.on_robot_state(RobotState(t=2.01, q=arm.READY_Q, dq=np.zeros(7)))
    for k in range(5):
        assert trajectories(m.on_detection(detection(s, 2.02 + 0.034 * k, (4, 6), event="update"))) == []
    assert m.active is None and m.object_pos is None and m.counters["stale_detections"] == 5
    # a cube whose track begins after the reset is picked, its updates too
    (defi,) = trajectories(m.on_detection(detection(s, 3.0, (2, 2))))
    assert defi.kind == "definitive" and defi.goal_cell == [2, 2]


def test_a_planner_started_mid_track_takes_the_cube_from_its_updates(goals):
    # no reset since the planner started: an update of a track it never saw begin is a cube to pick
    m, s = make_manager(goals, mode="reactive")
    (defi,) = trajectories(m.on_detection(detection(s, 1.0, (2, 2), event="update")))
    assert defi.kind == "definitive" and defi.goal_cell == [2, 2]
