"""Trajectory execution: validation with reasons, continuous preemption, watchdog and stop."""
from __future__ import annotations

import numpy as np
import pytest

from services.robot_sim.executor import Executor, TrajectoryRejected, joint_move, validate
from shared.workcell import arm
from shared.contract.messages import Trajectory
from shared.workcell.trajectory import JointCurve

from .conftest import run_alive

TARGET_A = arm.READY_Q + np.array([0.5, 0.3, -0.2, -0.3, 0.4, 0.3, 0.6])
TARGET_B = arm.READY_Q + np.array([-0.4, 0.2, 0.3, -0.1, -0.3, 0.4, -0.5])


def test_over_limit_position_is_rejected_with_the_joint_named():
    q = np.tile(arm.READY_Q, (5, 1))
    q[3, 4] = arm.UPPER[4] + 0.1
    traj = Trajectory(t=0.0, id="bad", kind="predictive", times=np.linspace(0.1, 1.0, 5), q=q,
                      gripper=np.ones(5))
    with pytest.raises(TrajectoryRejected, match="right_j4 position .* beyond its limit"):
        validate(traj, 0.0, arm.READY_Q)


def test_over_limit_speed_is_rejected_with_the_joint_named():
    traj = joint_move(arm.READY_Q, TARGET_A, 0.0, speed=0.5)
    traj.times = traj.times[0] + (traj.times - traj.times[0]) * 0.3  # 3.3x faster
    with pytest.raises(TrajectoryRejected, match="speed .* exceeds its limit"):
        validate(traj, 0.0, arm.READY_Q)


def test_trajectory_ending_in_the_past_or_far_from_the_arm_is_rejected():
    traj = joint_move(arm.READY_Q, TARGET_A, 0.0)
    with pytest.raises(TrajectoryRejected, match="before now"):
        validate(traj, traj.times[-1] + 1.0, arm.READY_Q)
    far = joint_move(TARGET_A, TARGET_B, 0.0)
    with pytest.raises(TrajectoryRejected, match="from the current state"):
        validate(far, 0.0, arm.READY_Q)


def test_rejected_trajectory_never_runs_and_the_running_one_continues(sim):
    good = joint_move(arm.READY_Q, TARGET_A, sim.t + 0.05, speed=0.5, traj_id="good")
    sim.submit_trajectory(good)
    run_alive(sim, sim.t + 0.5)
    bad = joint_move(sim.robot_state().q, TARGET_B, sim.t, speed=0.5, traj_id="bad")
    bad.q[-1, 0] = arm.UPPER[0] + 1.0
    with pytest.raises(TrajectoryRejected):
        sim.submit_trajectory(bad)
    outs = run_alive(sim, good.times[-1] + 1.0)
    events = [e for o in outs for e in o.events]
    assert sim.executor.trajectory_id == "good"
    np.testing.assert_allclose(sim.robot_state().q, TARGET_A, atol=2e-3)
    assert "bad" in sim.executor.last_rejection
    assert sim.counters["trajectories_rejected"] == 1
    assert not any(e.event == "trajectory_rejected" and e.data["id"] != "bad" for e in events)


def _reference_profile(ex: Executor, t0: float, t1: float, dt: float = 0.002):
    ts = np.arange(t0, t1, dt)
    qs, vs = zip(*(ex.reference(t) for t in ts))
    return ts, np.array(qs), np.array(vs)


def test_preempting_a_moving_trajectory_keeps_reference_position_and_velocity_continuous():
    ex = Executor(arm.READY_Q)
    ex.submit(joint_move(arm.READY_Q, TARGET_A, 0.0, speed=0.6, traj_id="a"), 0.0)
    t_pre = 0.6
    v_before = ex.reference(t_pre)[1]
    assert np.abs(v_before).max() > 0.3, "the first trajectory is moving fast at preemption"
    ex.submit(joint_move(TARGET_A, TARGET_B, t_pre + 0.1, speed=0.6, traj_id="b"), t_pre)
    ts, qs, vs = _reference_profile(ex, t_pre - 0.2, t_pre + 0.5)
    k = int(np.argmin(np.abs(ts - t_pre)))
    # across the switch the reference moves no more than its speed allows in one step
    dq = np.abs(np.diff(qs, axis=0))
    assert dq.max() <= arm.MAX_VELOCITY.max() * 0.002 * 1.1
    np.testing.assert_allclose(vs[k], v_before, atol=1e-6)
    acc = np.abs(np.diff(vs, axis=0)) / 0.002
    assert acc.max() < 40.0, f"velocity jumps: max accel {acc.max():.1f} rad/s^2"
    assert np.all(np.abs(vs) <= arm.MAX_VELOCITY * 1.05)


def test_a_trajectory_that_continues_the_running_motion_takes_over_without_a_detour():
    """What a planner sends when it preempts: the state at the switch, then waypoints that carry on
    (here: the rest of the running move). The reference must stay on them, not wander off in a long
    velocity blend."""
    ex = Executor(arm.READY_Q)
    first = joint_move(arm.READY_Q, TARGET_A, 0.0, speed=0.6, traj_id="a")
    ex.submit(first, 0.0)
    t_pre = 0.5 * first.times[-1]
    q_pre, v_pre = ex.reference(t_pre)
    assert np.abs(v_pre).max() > 0.3
    keep = first.times > t_pre
    times = np.concatenate([[t_pre], first.times[keep]])
    q = np.concatenate([q_pre[None], first.q[keep]])
    ex.submit(Trajectory(t=t_pre, id="b", kind="definitive", times=times, q=q, gripper=np.ones(len(times))), t_pre)
    ts, qs, _ = _reference_profile(ex, t_pre, times[-1])
    detour = np.abs(qs - JointCurve(times, q).eval_many(ts)[0]).max()
    assert detour < 0.01, f"the reference strays {detour:.3f} rad from the continuing trajectory"


def test_preempting_in_physics_keeps_measured_joint_motion_continuous(sim):
    a = joint_move(arm.READY_Q, TARGET_A, sim.t + 0.02, speed=0.6, traj_id="a")
    sim.submit_trajectory(a)
    states = [s for o in run_alive(sim, sim.t + 0.6, chunk=0.01) for s in o.robot_states]
    q_now = sim.robot_state().q
    sim.submit_trajectory(joint_move(TARGET_A, TARGET_B, sim.t + 0.1, speed=0.6, traj_id="b"))
    states += [s for o in run_alive(sim, sim.t + 2.5, chunk=0.01) for s in o.robot_states]
    q = np.array([s.q for s in states])
    dq = np.array([s.dq for s in states])
    assert np.abs(np.diff(q, axis=0)).max() < arm.MAX_VELOCITY.max() * 0.011
    acc = np.abs(np.diff(dq, axis=0)) / 0.01
    assert acc.max() < 40.0, f"measured velocity jumps (max accel {acc.max():.1f} rad/s^2)"
    assert np.linalg.norm(q_now - TARGET_A) > 0.2, "preempted mid-motion"
    np.testing.assert_allclose(sim.robot_state().q, TARGET_B, atol=3e-3)


def test_watchdog_decelerates_the_arm_to_rest_when_the_planner_goes_silent(sim):
    traj = joint_move(arm.READY_Q, TARGET_A, sim.t, speed=0.2, traj_id="long")
    assert traj.times[-1] - traj.times[0] > 2.0
    sim.submit_trajectory(traj)
    sim.planner_alive()
    outs = [sim.step(0.01) for _ in range(int((sim.settings.sim.watchdog_s + 1.5) / 0.01))]  # silent planner
    events = [e for o in outs for e in o.events]
    stops = [e for e in events if e.event == "robot_stopped"]
    assert len(stops) == 1 and "watchdog" in stops[0].data["reason"] and stops[0].data["cause"] == "watchdog"
    assert stops[0].t == pytest.approx(sim.settings.sim.watchdog_s, abs=0.02)
    state = sim.robot_state()
    assert np.abs(state.dq).max() < 0.01, "at rest"
    assert "watchdog" in state.stopped_reason
    assert np.linalg.norm(state.q - TARGET_A) > 0.1, "stopped short of the goal"
    dqs = np.array([s.dq for o in outs for s in o.robot_states])
    assert np.abs(np.diff(dqs, axis=0)).max() / 0.01 < 40.0, "decelerated, not slammed"


def test_stop_request_decelerates_and_a_new_trajectory_resumes(sim):
    sim.submit_trajectory(joint_move(arm.READY_Q, TARGET_A, sim.t, speed=0.5))
    run_alive(sim, 0.5)
    sim.stop("operator")
    run_alive(sim, 1.5)
    state = sim.robot_state()
    assert state.stopped_reason == "operator" and np.abs(state.dq).max() < 0.01
    sim.submit_trajectory(joint_move(state.q, arm.READY_Q, sim.t, speed=0.5, kind="return"))
    outs = run_alive(sim, sim.t + 4.0)
    assert sim.robot_state().stopped_reason is None
    assert "returned_ready" in [e.event for o in outs for e in o.events]


def test_lockstep_runs_are_deterministic_given_the_same_inputs():
    from services.robot_sim.sim import Simulator
    from shared.runtime.config import Settings

    runs = []
    for _ in range(2):
        sim = Simulator(Settings(), cameras=False)
        plan = sim.start_placement((3, 2), participant_seed=8, seed=4)
        sim.step(0.3)
        sim.submit_trajectory(joint_move(sim.robot_state().q, TARGET_A, sim.t, speed=0.5))
        outs = run_alive(sim, plan.t_done)
        runs.append(([(e.t, e.event) for o in outs for e in o.events],
                     np.array([s.q for o in outs for s in o.robot_states]),
                     np.array([s.palm for o in outs for s in o.skeletons])))
        sim.close()
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    np.testing.assert_array_equal(runs[0][2], runs[1][2])


def test_a_planned_hold_is_reported_as_a_hold_not_a_fault(sim):
    traj = joint_move(arm.READY_Q, TARGET_A, sim.t, speed=0.2, traj_id="long")
    sim.submit_trajectory(traj)
    sim.planner_alive()
    sim.step(0.3)
    hold = Trajectory(t=sim.t, id="hold-1", kind="stop", times=np.array([sim.t]), q=sim.robot_state().q[None],
                      gripper=np.ones(1))
    sim.submit_trajectory(hold)
    events = [e for _ in range(50) for e in sim.step(0.01).events]
    stops = [e for e in events if e.event == "robot_stopped"]
    assert len(stops) == 1 and stops[0].data["cause"] == "hold"
