"""The preemptive policy on scripted heatmap and detection sequences, and the reactive baseline."""
from __future__ import annotations

import time

import numpy as np
import pytest

from services.planner.grasp import grasp_gripper
from services.planner.kinematics import tcp_pose
from services.planner.motion import InProcessOmpl, MotionPlanner, sample
from services.planner.manager import ActionManager
from services.planner.runtime import PolicyThreads
from services.robot_sim import executor
from shared.workcell import arm
from shared.runtime.config import Settings
from shared.contract.messages import Heatmap, ObjectDetection, RobotState
from services.planner.person import points_of
from tests.planner.conftest import reaching_person


def heatmap(t, cell, p_hat, shape=(5, 10), episode=None):
    p = np.zeros(shape, np.float32)
    p[tuple(cell)] = p_hat
    return Heatmap(t=t, p=p, p_bar=p, p_hat=p_hat, cell=list(cell), episode=episode)


def detection(settings, t, cell, event="detected"):
    x, y = settings.grid.cell_center(*cell)
    return ObjectDetection(t=t, detected=True, event=event, pos=np.array([x + 0.01, y - 0.01, 0.0127]),
                           cell=list(cell))


def make_manager(goals, mode="preemptive", **planner):
    settings = Settings(planner={"mode": mode, "ompl_process": False, **planner})
    m = ActionManager(settings, MotionPlanner(settings.planner, InProcessOmpl()), goals)
    m.on_robot_state(RobotState(t=0.0, q=arm.READY_Q, dq=np.zeros(7), holding=False))
    return m, settings


def trajectories(outs):
    return [o.trajectory for o in outs if o.trajectory is not None]


def test_predictive_then_definitive_preempts_a_goal_outside_tolerance(goals):
    m, s = make_manager(goals)
    (pred,) = trajectories(m.on_heatmap(heatmap(1.0, (2, 3), 0.6)))
    assert pred.kind == "predictive" and pred.goal_cell == [2, 3] and pred.stage == "traversal"
    assert pred.times[0] == pytest.approx(1.0 + s.planner.start_latency_s)
    np.testing.assert_allclose(pred.q[-1], goals.goal("traverse", (2, 3)))
    outs = m.on_detection(detection(s, 1.3, (2, 8)))  # 5 y-cells away: outside tolerance
    (defi,) = trajectories(outs)
    assert defi.kind == "definitive" and defi.goal_cell == [2, 8]
    assert defi.stage == "pregrasp+grasp+close+lift"  # no hand over the cube: no hover to wait at
    assert outs[0].status.note == "preempt predictive"
    # it starts where the running predictive motion is at the start time
    q_then, _ = sample(pred, defi.times[0])
    np.testing.assert_allclose(defi.q[0], q_then, atol=1e-12)
    # and it grasps the detected cube: the TCP at the cube's position
    _, p = tcp_pose(defi.q)
    grasp = np.argmin(p[:, 2])
    np.testing.assert_allclose(p[grasp], [s.grid.cell_center(2, 8)[0] + 0.01, s.grid.cell_center(2, 8)[1] - 0.01,
                                          0.0127], atol=1e-3)
    assert defi.gripper[0] == 1.0 and defi.gripper[-1] == 0.0


def test_definitive_finishes_a_predictive_goal_within_tolerance_and_continues_from_it(goals):
    m, s = make_manager(goals)
    (pred,) = trajectories(m.on_heatmap(heatmap(1.0, (2, 3), 0.6)))
    outs = m.on_detection(detection(s, 1.3, (3, 5)))  # 1 x-cell, 2 y-cells: within tolerance
    (defi,) = trajectories(outs)
    assert outs[0].status.note == "continue from predictive"
    assert "traversal" not in defi.stage
    # the running predictive motion is kept unchanged up to its end, then the pick follows
    t0 = defi.times[0]
    keep = pred.times > t0
    n = keep.sum()
    np.testing.assert_allclose(defi.times[1:n + 1], pred.times[keep])
    np.testing.assert_allclose(defi.q[1:n + 1], pred.q[keep])
    assert defi.times[-1] > pred.times[-1]


def test_reactive_mode_makes_no_motion_before_the_detection(goals):
    m, s = make_manager(goals, mode="reactive")
    outs = []
    for k in range(60):
        outs += m.on_heatmap(heatmap(0.5 + k / 30, (2, 3), 0.95))
        outs += m.tick(0.5 + k / 30)
    assert trajectories(outs) == []
    (defi,) = trajectories(m.on_detection(detection(s, 2.6, (2, 3))))
    assert defi.kind == "definitive" and defi.stage.startswith("pregrasp")
    np.testing.assert_allclose(defi.q[0], arm.READY_Q)


def test_same_motions_and_speed_limits_in_both_modes(goals):
    traj = {}
    for mode in ("preemptive", "reactive"):
        m, s = make_manager(goals, mode=mode)
        (traj[mode],) = trajectories(m.on_detection(detection(s, 1.0, (1, 6))))
    np.testing.assert_allclose(traj["preemptive"].q, traj["reactive"].q)
    np.testing.assert_allclose(traj["preemptive"].times, traj["reactive"].times)


def test_once_the_hand_is_gone_the_pregrasp_starts_from_the_arm_on_its_way_to_the_hover(goals):
    m, s = make_manager(goals, mode="reactive")
    x, y = s.grid.cell_center(2, 4)
    m.on_keypoints(reaching_person(palm=(x + 0.03, y, 0.06), elbow=(x + 0.28, y - 0.05, 0.15), t=1.0))
    (hover,) = trajectories(m.on_detection(detection(s, 1.0, (2, 4))))
    assert hover.stage == "hover"  # the pre-grasp pose is under the hand: the arm waits above the cube
    # as low as the hand allows, clear of the person's hand with the margin
    assert tcp_pose(hover.q[-1])[1][2] < s.grid.table_z + s.planner.traverse_height - 0.01
    assert m.commit.goal_free(m.state.active.stages[-1], 1.0)
    t = 1.3
    m.on_keypoints(reaching_person(palm=(x + 0.35, y, 0.25), elbow=(x + 0.5, y - 0.05, 0.2), t=t))  # withdrawn
    (defi,) = trajectories(m.tick(t))
    assert defi.stage == "pregrasp+grasp+close+lift"
    t0 = defi.times[0]
    assert t0 == pytest.approx(t + s.planner.start_latency_s) and t0 < hover.times[-1]  # not after the hover
    q_then, v_then = sample(hover, t0)
    assert np.abs(v_then).max() > 0.1  # the arm is still moving towards the hover
    np.testing.assert_allclose(defi.q[0], q_then, atol=1e-12)
    np.testing.assert_allclose(defi.dq[0], v_then, atol=1e-9)  # continuous velocity
    executor.validate(defi, t0, q_then)  # and within the preset's speed and acceleration throughout


def test_while_the_hand_covers_the_cube_the_arm_waits_on_its_way_to_the_pregrasp_and_gets_there_sooner(monkeypatch):
    """Right after the release the hand lies on the cube and the forearm rises over it, so every
    hover above the cube is blocked: the arm approaches on the straight line from its traversal pose
    (short of the cell, for the overhead camera) to the pre-grasp instead, to a pose clear of the
    hand, and once the hand is gone it reaches the pre-grasp sooner than from where it waited before."""
    from services.planner import algorithms
    from services.planner.kinematics import build_goal_cache
    from shared.runtime.config import GridConfig

    goals = build_goal_cache(GridConfig(), 0.20, 0.05, traverse_offset=(-0.10, -0.20))
    cell = (2, 4)

    def run(shares):
        monkeypatch.setattr(algorithms, "APPROACH_SHARES", shares)
        m, s = make_manager(goals)
        x, y = s.grid.cell_center(*cell)
        (pred,) = trajectories(m.on_heatmap(heatmap(0.5, cell, 0.6)))
        m.on_keypoints(reaching_person(palm=(x, y, 0.05), elbow=(x + 0.2, y, 0.3), t=1.5))
        hover = trajectories(m.on_detection(detection(s, 1.5, cell)))
        t = 1.65
        m.on_keypoints(reaching_person(palm=(x + 0.35, y, 0.25), elbow=(x + 0.5, y - 0.05, 0.2), t=t))  # withdrawn
        (defi,) = trajectories(m.tick(t))
        assert defi.stage == "pregrasp+grasp+close+lift"
        return s, pred, hover, float(defi.stage_times[1])

    s, pred, (on_the_way,), sooner = run(algorithms.APPROACH_SHARES)
    assert on_the_way.stage == "hover"
    _, _, none, later = run(())
    assert none == []  # the hovers above the cube alone: every one under the forearm, the arm stays put
    start, wait, pregrasp = (tcp_pose(q)[1] for q in (pred.q[-1], on_the_way.q[-1], goals.goal("pregrasp", cell)))
    assert start[0] + 0.02 < wait[0] < pregrasp[0] - 0.02  # between the traversal pose and the cube
    assert pregrasp[2] < wait[2] < s.grid.table_z + s.planner.traverse_height - 0.01
    assert sooner < later - 0.03


def test_preempting_keeps_position_and_velocity_continuous(goals):
    m, s = make_manager(goals, dwell_s=0.2, persist=2)
    (first,) = trajectories(m.on_heatmap(heatmap(1.0, (0, 0), 0.6)))
    assert trajectories(m.on_heatmap(heatmap(1.3, (4, 9), 0.6))) == []  # not yet persistent
    (second,) = trajectories(m.on_heatmap(heatmap(1.33, (4, 9), 0.6)))
    t_switch = second.times[0]
    q_old, v_old = sample(first, t_switch)
    assert np.abs(v_old).max() > 0.1  # really mid-motion
    np.testing.assert_allclose(second.q[0], q_old, atol=1e-12)
    v_new = (second.q[1] - second.q[0]) / (second.times[1] - second.times[0])
    np.testing.assert_allclose(v_new, v_old, atol=0.1 * np.abs(v_old).max())


def test_a_flickering_heatmap_causes_no_stop_and_go_storm(goals):
    m, s = make_manager(goals)
    sent = []
    for k in range(90):  # 3 s at 30 Hz, argmax jumping between opposite corners every frame
        cell = (0, 0) if k % 2 == 0 else (4, 9)
        sent += trajectories(m.on_heatmap(heatmap(1.0 + k / 30, cell, 0.7)))
    assert len(sent) == 1  # the first guess; a cell that never persists never preempts
    sent = []
    for k in range(90):  # the guess moves steadily one cell every 0.1 s: dwell bounds the replans
        cell = (2, min(9, k // 3))
        sent += trajectories(m.on_heatmap(heatmap(4.0 + k / 30, cell, 0.7)))
    assert 1 <= len(sent) <= 3.0 / s.planner.dwell_s + 1


def test_p_hat_at_or_below_gamma_moves_nothing(goals):
    m, s = make_manager(goals, gamma=0.5)
    outs = []
    for k in range(30):
        outs += m.on_heatmap(heatmap(1.0 + k / 30, (2, 2), 0.5))
    assert trajectories(outs) == []


def test_after_the_grasp_the_arm_drops_the_cube_in_the_bin_and_returns_to_ready(goals):
    m, s = make_manager(goals)
    (defi,) = trajectories(m.on_detection(detection(s, 1.0, (2, 4))))
    m.on_robot_state(RobotState(t=defi.times[-1], q=defi.q[-1], dq=np.zeros(7), gripper=0.0, holding=True))
    assert m.tick(defi.times[-1] - 0.05) == []
    (ret,) = trajectories(m.tick(defi.times[-1] + 0.01))
    assert ret.kind == "return" and ret.stage == "bin+drop+ready"
    _, p = tcp_pose(ret.q)
    drop = np.argmax(np.diff(ret.gripper) > 0)
    np.testing.assert_allclose(p[drop], s.planner.bin_pos, atol=1e-3)
    assert ret.gripper[0] == 0.0 and ret.gripper[-1] == 1.0
    np.testing.assert_allclose(ret.q[-1], arm.READY_Q)
    (idle,) = m.tick(ret.times[-1] + 0.01)
    assert idle.status.action == "idle" and m.active is None
    # the cube it took does not trigger again, and the last reach cannot pull the arm out
    assert m.on_detection(detection(s, ret.times[-1] + 0.1, (2, 4), event="update")) == []
    assert m.on_heatmap(heatmap(ret.times[-1] + 0.2, (2, 4), 0.9)) == []


def test_a_pick_that_ended_without_the_cube_is_planned_again_then_given_up(goals):
    """A missed grasp (the gripper closed on nothing): the arm reopens to the pre-shape and picks the
    same cube again, ``pick_retries`` times, then returns to ready without it."""
    m, s = make_manager(goals, pick_retries=2)
    (defi,) = trajectories(m.on_detection(detection(s, 1.0, (2, 4))))
    picks = [defi]
    for _ in range(2):
        end = picks[-1]
        m.on_robot_state(RobotState(t=end.times[-1], q=end.q[-1], dq=np.zeros(7), gripper=0.0, holding=False))
        outs = m.tick(end.times[-1] + 0.01)
        (again,) = trajectories(outs)
        assert again.kind == "definitive" and again.stage == "reopen+pregrasp+grasp+close+lift"
        assert outs[-1].status.note.startswith("pick again")
        np.testing.assert_allclose(again.q[0], end.q[-1], atol=1e-9)  # from where the arm is
        g = grasp_gripper(s.planner)
        reopened = again.stage_times[1]
        assert again.gripper[again.times <= reopened + 1e-9][-1] == pytest.approx(g.approach), \
            "open to the pre-shape before the arm moves"
        _, p = tcp_pose(again.q)
        assert np.min(p[:, 2]) == pytest.approx(detection(s, 0, (2, 4)).pos[2], abs=1e-3)  # down to the same cube
        picks.append(again)
    end = picks[-1]
    m.on_robot_state(RobotState(t=end.times[-1], q=end.q[-1], dq=np.zeros(7), gripper=0.0, holding=False))
    (ret,) = trajectories(m.tick(end.times[-1] + 0.01))
    assert ret.kind == "return" and ret.stage == "ready"  # given up: not holding, no bin
    assert m.counters["pick_retries"] == 2


def test_the_grasp_waits_while_the_persons_hand_is_on_the_cube(goals):
    m, s = make_manager(goals)
    x, y = s.grid.cell_center(2, 4)
    m.on_keypoints(reaching_person(palm=(x + 0.03, y, 0.06), elbow=(x + 0.28, y - 0.05, 0.15), t=1.0))
    outs = m.on_detection(detection(s, 1.0, (2, 4)))
    assert trajectories(outs) == [] or "pregrasp" not in trajectories(outs)[0].stage
    assert "blocked" in outs[0].status.note
    m.on_keypoints(reaching_person(palm=(x + 0.35, y, 0.25), elbow=(x + 0.5, y - 0.05, 0.2), t=1.02))  # withdrawn
    later = []
    for k in range(1, 20):
        later += trajectories(m.tick(1.0 + 0.05 * k))
        if later:
            break
    assert later and later[-1].kind == "definitive" and later[-1].stage.endswith("grasp+close+lift")


def test_every_output_is_stamped_with_its_inputs_time(goals):
    m, s = make_manager(goals)
    for o in m.on_heatmap(heatmap(1.234, (1, 1), 0.8)):
        assert o.status.t == 1.234 and o.trajectory.t == 1.234 and o.status.p_hat == pytest.approx(0.8)
    for o in m.on_detection(detection(s, 2.5, (1, 1))):
        assert o.status.t == 2.5 and o.trajectory.t == 2.5


def test_trajectories_pass_the_simulators_executor_checks(goals):
    m, s = make_manager(goals)
    (pred,) = trajectories(m.on_heatmap(heatmap(1.0, (0, 9), 0.6)))
    executor.validate(pred, 1.0, arm.READY_Q)
    (defi,) = trajectories(m.on_detection(detection(s, 1.4, (4, 0))))
    q_ref, _ = sample(pred, 1.4)
    executor.validate(defi, 1.4, q_ref)


def test_the_two_policy_threads_share_one_manager(goals):
    m, s = make_manager(goals)
    got = []
    threads = PolicyThreads(m, got.append, tick_s=0.01)
    threads.start()
    try:
        threads.put_heatmap(heatmap(1.0, (2, 3), 0.6))
        deadline = time.monotonic() + 10
        while not any(o.trajectory is not None for o in got) and time.monotonic() < deadline:
            time.sleep(0.01)
        threads.put_detection(detection(s, 1.2, (2, 8)))
        while not any(o.trajectory is not None and o.trajectory.kind == "definitive" for o in got) \
                and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        threads.stop()
    kinds = [o.trajectory.kind for o in got if o.trajectory is not None]
    assert kinds[:2] == ["predictive", "definitive"]


def _person_on_path(traj, t, measured_t):
    """A hand and forearm right under the TCP path of ``traj`` at time t (palm 6 cm below the TCP),
    measured at ``measured_t``."""
    q, _ = sample(traj, t)
    _, p = tcp_pose(q)
    palm = p + np.array([0.0, 0.0, -0.06])
    return reaching_person(palm=tuple(palm), elbow=tuple(palm + [0.25, 0.0, 0.02]),
                           shoulder=tuple(palm + [0.45, -0.1, 0.25]), t=measured_t)


def test_a_person_moving_into_the_running_motion_gets_a_replan_around_them(goals):
    m, s = make_manager(goals)
    (pred,) = trajectories(m.on_heatmap(heatmap(1.0, (4, 9), 0.6)))
    t_check = pred.times[0] + 0.2 * (pred.times[-1] - pred.times[0])
    sk = _person_on_path(pred, pred.times[0] + 0.5 * (pred.times[-1] - pred.times[0]), t_check)
    m.on_keypoints(sk)
    outs = m.tick(t_check)
    (new,) = trajectories(outs)
    assert "person in the path" in outs[0].status.note
    from services.planner.collision import World, human_obstacles
    world = World(table_z=0.0).with_obstacles(*human_obstacles(points_of(sk), 0.5 * s.planner.human_margin))
    keep = pred.times > new.times[0]
    assert not world.path_valid(pred.q[keep], min_clearance=0.0)  # the old motion would have hit them
    assert new.kind == "predictive" and world.path_valid(new.q, min_clearance=0.0)
    np.testing.assert_allclose(new.q[-1], pred.q[-1])
    q_then, v_then = sample(pred, new.times[0])
    np.testing.assert_allclose(new.q[0], q_then)  # from where the arm is, at its speed
    # the person staying put does not cause another replan
    assert trajectories(m.tick(t_check + 0.15)) == []


def test_the_arm_holds_when_the_person_blocks_the_goal_and_resumes_when_they_leave(goals):
    m, s = make_manager(goals)
    (pred,) = trajectories(m.on_heatmap(heatmap(1.0, (2, 5), 0.6)))
    t_check = pred.times[0] + 0.3 * (pred.times[-1] - pred.times[0])
    x, y = s.grid.cell_center(2, 5)
    m.on_keypoints(reaching_person(palm=(x, y, 0.12), elbow=(x + 0.25, y, 0.15), t=t_check))  # under the goal
    outs = m.tick(t_check)
    (hold,) = trajectories(outs)
    assert hold.kind == "stop" and hold.stage == "hold"
    q_then, _ = sample(pred, hold.times[0])
    np.testing.assert_allclose(hold.q[0], q_then)
    m.on_keypoints(reaching_person(t=t_check + 0.05))  # the hand leaves
    later = []
    for k in range(1, 10):
        later += trajectories(m.tick(t_check + 0.1 * k))
        if later:
            break
    assert later and later[0].kind == "predictive"
    np.testing.assert_allclose(later[0].q[-1], pred.q[-1])


def test_lockstep_charges_the_measured_planning_time_when_asked(goals):
    """The measured time is the decision's (its goal search) and the motion planning's together."""
    settings = Settings(planner={"ompl_process": False, "latency_charge": "wall", "start_latency_s": 0.1})
    # the injected clock: deciding "took" 0.05 s (10.0 -> 10.05), planning 0.30 s (10.1 -> 10.4)
    wall = iter([10.0, 10.05, 10.1, 10.4])
    m = ActionManager(settings, MotionPlanner(settings.planner, InProcessOmpl()), goals, clock=lambda: next(wall))
    m.on_robot_state(RobotState(t=0.0, q=arm.READY_Q, dq=np.zeros(7)))
    (out,) = m.on_heatmap(heatmap(2.0, (1, 1), 0.7))
    assert out.planning_wall_s == pytest.approx(0.35)
    assert out.available_t == pytest.approx(2.35)
    assert out.trajectory.times[0] == pytest.approx(2.35)  # at rest: starts once the plan exists


def test_bad_inputs_are_ignored_and_counted(goals):
    m, s = make_manager(goals)
    assert m.on_heatmap(heatmap(1.0, (1, 1), 0.9, shape=(4, 4))) == []
    assert m.counters["heatmap_wrong_shape"] == 1
    off = ObjectDetection(t=1.0, detected=True, event="detected", pos=np.array([2.0, 2.0, 0.0127]), cell=[7, 12])
    assert m.on_detection(off) == []
    assert m.counters["detection_off_grid"] == 1


def test_the_policy_works_on_a_10_by_20_grid():
    from services.planner.kinematics import build_goal_cache

    settings = Settings(grid={"n": 10, "m": 20, "cell": 0.04}, planner={"ompl_process": False})
    m = ActionManager(settings, MotionPlanner(settings.planner, InProcessOmpl()),
                      build_goal_cache(settings.grid, 0.2, 0.05))
    (pred,) = trajectories(m.on_heatmap(heatmap(1.0, (7, 15), 0.6, shape=(10, 20))))
    _, p = tcp_pose(pred.q[-1])
    np.testing.assert_allclose(p[:2], settings.grid.cell_center(7, 15), atol=1e-4)
    (defi,) = trajectories(m.on_detection(detection(settings, 1.5, (8, 16))))
    assert defi.kind == "definitive" and defi.stage.startswith("pregrasp")
    assert defi.stage_times[0] > defi.times[0]  # within tolerance: the predictive motion is continued first


def _pick_and_return(m, s, cell, t):
    """Run one scripted pick of the cube detected in ``cell`` at t to its end; returns (definitive,
    return, the grasp time)."""
    (defi,) = trajectories(m.on_detection(detection(s, t, cell)))
    t_grasp = defi.times[-1]
    m.on_robot_state(RobotState(t=t_grasp, q=defi.q[-1], dq=np.zeros(7), gripper=0.0, holding=True,
                                trajectory_id=None))
    (ret,) = trajectories(m.tick(t_grasp + 0.01))
    return defi, ret, t_grasp


def test_confident_heatmaps_start_no_predictive_action_while_the_cube_is_handled(goals):
    m, s = make_manager(goals)
    m.on_keypoints(reaching_person(palm=(1.0, -0.2, 0.3), elbow=(1.1, -0.25, 0.3), shoulder=(1.2, -0.3, 0.45), t=1.0))
    (defi,) = trajectories(m.on_detection(detection(s, 1.0, (2, 4))))
    stale = []  # the intent service's stale hidden state: confident, of a new episode (re-arms), anywhere
    for k in range(10):
        t = 1.0 + 0.1 * k
        stale += trajectories(m.on_heatmap(heatmap(t, (2, 4) if k % 2 else (4, 9), 0.95, episode=7)))
    assert stale == []  # picking
    t_grasp = defi.times[-1]
    m.on_robot_state(RobotState(t=t_grasp, q=defi.q[-1], dq=np.zeros(7), gripper=0.0, holding=True))
    for k in range(5):
        stale += trajectories(m.on_heatmap(heatmap(t_grasp + 0.002 * k, (2, 4), 0.0 if k == 0 else 0.95)))
    assert stale == []  # holding the cube (the low one re-armed), the return not yet started
    (ret,) = trajectories(m.tick(t_grasp + 0.01))
    assert ret.kind == "return"
    for t in np.arange(ret.times[0], ret.times[-1] - 0.05, 0.2):
        stale += trajectories(m.on_heatmap(heatmap(t, (2, 4), 0.95, episode=8)))
        stale += trajectories(m.tick(t))
    assert [tr.kind for tr in stale if tr.kind == "predictive"] == []  # on the way to the bin and to ready
    m.on_robot_state(RobotState(t=ret.times[-1], q=arm.READY_Q, dq=np.zeros(7), gripper=1.0, holding=False))
    (idle,) = m.tick(ret.times[-1] + 0.01)
    assert idle.status.note == "at ready"
    # back at ready with the cube gone: a predictive action to the cell it just emptied is fine
    (pred,) = trajectories(m.on_heatmap(heatmap(ret.times[-1] + 0.1, (2, 4), 0.95, episode=9)))
    assert pred.kind == "predictive" and pred.goal_cell == [2, 4]


def test_a_definitive_action_only_targets_a_cube_detected_after_the_last_grasp(goals):
    m, s = make_manager(goals)
    defi, ret, t_grasp = _pick_and_return(m, s, (2, 4), 1.0)
    m.on_robot_state(RobotState(t=ret.times[-1], q=arm.READY_Q, dq=np.zeros(7), holding=False))
    assert m.tick(ret.times[-1] + 0.01)[0].status.note == "at ready"
    # a detection stamped before the grasp, delivered late (another cube's position): not a new cube
    assert trajectories(m.on_detection(detection(s, t_grasp - 0.3, (3, 7)))) == []
    assert m.counters["stale_detections"] == 1 and m.object_pos is None
    # the cube it took, seen again: nothing either
    assert m.on_detection(detection(s, ret.times[-1] + 0.2, (2, 4), event="update")) == []
    # a cube detected after the grasp is picked up
    (new,) = trajectories(m.on_detection(detection(s, ret.times[-1] + 0.5, (3, 7))))
    assert new.kind == "definitive" and new.goal_cell == [3, 7]


def test_the_simulators_grasp_event_also_marks_the_last_grasp(goals):
    from shared.contract.messages import TrialEvent

    m, s = make_manager(goals)
    m.on_trial_event(TrialEvent(t=5.0, event="grasp", source="robot_sim"))
    assert trajectories(m.on_detection(detection(s, 4.9, (1, 1)))) == []
    (defi,) = trajectories(m.on_detection(detection(s, 5.1, (1, 1))))
    assert defi.goal_cell == [1, 1]


def test_a_prediction_nothing_came_of_returns_the_arm_to_ready(goals):
    m, s = make_manager(goals)
    (pred,) = trajectories(m.on_heatmap(heatmap(1.0, (2, 3), 0.6)))
    end = pred.times[-1]
    m.on_robot_state(RobotState(t=end + 0.05, q=pred.q[-1], dq=np.zeros(7), holding=False, at_ready=False))
    # confident heatmaps keep it hovering, whatever the wait
    for k in range(40):
        assert trajectories(m.on_heatmap(heatmap(end + 0.1 * k, (2, 3), 0.6)) + m.tick(end + 0.1 * k)) == []
    quiet_from = end + 4.0
    m.on_heatmap(heatmap(quiet_from, (2, 3), 0.1))
    assert trajectories(m.tick(quiet_from + s.planner.predictive_abandon_s - 0.5)) == []
    (ret,) = trajectories(m.tick(quiet_from + s.planner.predictive_abandon_s + 0.05))
    assert ret.kind == "return" and ret.stage == "ready"
    np.testing.assert_allclose(ret.q[0], pred.q[-1], atol=1e-9)
    np.testing.assert_allclose(ret.q[-1], arm.READY_Q)


def test_a_prediction_waits_while_the_hand_is_down_on_its_cell_holding_the_cube(goals):
    """The person holds the cube on the predicted cell for 5 s before letting go: intent's rest gate
    keeps the still hand's heatmaps quiet, but the arm keeps waiting there; once the hand is away from
    the cell the prediction is abandoned as usual."""
    m, s = make_manager(goals)
    (pred,) = trajectories(m.on_heatmap(heatmap(1.0, (2, 3), 0.6)))
    end = pred.times[-1]
    m.on_robot_state(RobotState(t=end + 0.05, q=pred.q[-1], dq=np.zeros(7), holding=False, at_ready=False))
    x, y = s.grid.cell_center(2, 3)
    palm = (x + 0.01, y, s.grid.table_z + 0.06)
    quiet_from = end + 0.1
    for k in range(51):  # 5 s of a still hand on the cell, every heatmap below gamma
        t = quiet_from + 0.1 * k
        m.on_keypoints(reaching_person(palm=palm, elbow=(x + 0.22, y - 0.05, 0.12), t=t))
        m.on_heatmap(heatmap(t, (2, 3), 0.0))
        assert trajectories(m.tick(t)) == [], t
    assert "predictions_abandoned" not in m.counters
    # the hand withdraws, off the grid: abandoned predictive_abandon_s after the last confident map
    t = quiet_from + 5.2
    m.on_keypoints(reaching_person(palm=(1.0, 0.1, 0.15), elbow=(1.1, 0.0, 0.2), t=t))
    (ret,) = trajectories(m.tick(t))
    assert ret.kind == "return" and m.counters["predictions_abandoned"] == 1


def test_a_preemption_the_planned_path_cannot_brake_along_takes_ruckigs_way_from_the_arms_velocity(goals):
    """Definitive (2, 9) detected while the predictive motion to (4, 9) runs near full speed: toppra
    finds no timing from that velocity along STOMP's path (the action would wait for a retry), so the
    first motion is ruckig's from the arm's state to the same goal, checked collision-free."""
    from services.robot_sim.executor import validate

    m, s = make_manager(goals)
    (pred,) = trajectories(m.on_heatmap(heatmap(1.0, (4, 9), 0.6)))
    t = pred.times[0] + 0.6 * (pred.times[-1] - pred.times[0])
    (defi,) = trajectories(m.on_detection(detection(s, t, (2, 9))))
    assert m.counters.get("timing_takeover") == 1 and "timing_blocked" not in m.counters
    q_then, v_then = sample(pred, defi.times[0])
    assert np.abs(v_then).max() > 1.0, "taken over while moving fast"
    np.testing.assert_allclose(defi.q[0], q_then, atol=1e-9)
    np.testing.assert_allclose(defi.dq[0], v_then, atol=1e-9)  # continuous velocity at the switch
    validate(defi, float(defi.times[0]), q_then)  # within the preset, as robot_sim checks it
    assert defi.stage.startswith("pregrasp")


def test_with_the_posterior_trigger_a_confident_map_moves_the_arm_only_when_its_posterior_is_sure_of_the_cell(goals):
    """planner.trigger = posterior: p_hat > gamma is not enough; the posterior's mass within tolerance
    of the cell (Heatmap.p_within) must reach posterior_target. A map without it (intent.posterior
    off) never moves the arm, and is counted. The paper's rule moves on p_hat alone."""
    def hm(t, p_within):
        msg = heatmap(t, (2, 4), 0.6)
        msg.p_within = p_within
        return msg

    m, _ = make_manager(goals, trigger="posterior", posterior_target=0.9)
    assert trajectories(m.on_heatmap(hm(1.0, 0.7))) == []  # p_hat 0.6 > gamma, but only 70 % sure
    assert trajectories(m.on_heatmap(hm(1.1, None))) == []
    assert m.counters.get("heatmap_without_posterior") == 1
    (pred,) = trajectories(m.on_heatmap(hm(1.2, 0.93)))
    assert pred.kind == "predictive" and pred.goal_cell == [2, 4]
    paper, _ = make_manager(goals)
    (pred,) = trajectories(paper.on_heatmap(hm(1.0, 0.7)))
    assert pred.kind == "predictive"
