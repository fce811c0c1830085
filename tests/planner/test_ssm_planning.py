"""The planner plans with robot_sim's speed and separation monitoring in mind (services/planner/ssm.py,
docs/safety.md): while the layer acts (the robot state carries S_p at rest and its resume margin),
the arm waits where the layer lets it move - outside S_p at rest + the resume margin of the hand as
perception reports it - and takes the final approach only once its goals are outside S_p at rest of
the hand (the layer would not stop the arm there)."""
from __future__ import annotations

import numpy as np

from services.planner.collision import skeleton
from services.planner.person import points_of
from shared.contract.messages import RobotState
from shared.workcell import arm
from tests.planner.conftest import reaching_person
from tests.planner.test_policy import detection, heatmap, make_manager, trajectories

REST_M, RESUME_M = 0.21, 0.05  # S_p at rest of a person measured at rest, the layer's resume margin
CELL = (2, 5)


def robot_at_ready(t: float, ssm: bool) -> RobotState:
    extra = {"safety_rate": 1.0, "safety_rest_m": REST_M, "safety_resume_m": RESUME_M} if ssm else {}
    return RobotState(t=t, q=arm.READY_Q, dq=np.zeros(7), holding=False, **extra)


def hand_at(settings, cell, t: float, back: float = 0.0):
    """A person whose palm rests just above the cube top at ``cell`` (putting a cube down there), or
    ``back`` m further towards their seat."""
    x, y = settings.grid.cell_center(*cell)
    palm = np.array([x + back, y, settings.grid.table_z + 0.055])
    return reaching_person(palm=palm, elbow=palm + [0.22, -0.06, 0.05], shoulder=palm + [0.4, -0.15, 0.3], t=t)


def separation(kp, q) -> float:
    return float(skeleton(points_of(kp)).clearance(np.asarray(q)))


def test_with_ssm_the_predictive_goal_waits_outside_s_p_at_rest_and_the_resume_margin_of_the_hand(goals):
    m, s = make_manager(goals)
    m.on_robot_state(robot_at_ready(0.9, ssm=True))
    kp = hand_at(s, CELL, 0.9)
    m.on_keypoints(kp)
    traversal = goals.goal("traverse", CELL)
    assert separation(kp, traversal) < REST_M + RESUME_M  # the usual goal: the layer would stop the arm there
    (pred,) = trajectories(m.on_heatmap(heatmap(1.0, CELL, 0.6)))
    assert pred.kind == "predictive" and pred.goal_cell == list(CELL)
    assert separation(kp, pred.q[-1]) >= REST_M + RESUME_M
    # the same scene without a safety layer acting: the paper's traversal pose, as before
    m2, _ = make_manager(goals)
    m2.on_robot_state(robot_at_ready(0.9, ssm=False))
    m2.on_keypoints(kp)
    (plain,) = trajectories(m2.on_heatmap(heatmap(1.0, CELL, 0.6)))
    np.testing.assert_allclose(plain.q[-1], traversal)


def test_with_ssm_the_definitive_action_hovers_clear_of_the_hand_and_approaches_once_it_withdraws(goals):
    m, s = make_manager(goals)
    m.on_robot_state(robot_at_ready(1.2, ssm=True))
    kp = hand_at(s, CELL, 1.2)
    m.on_keypoints(kp)
    (hover,) = trajectories(m.on_detection(detection(s, 1.25, CELL)))
    assert hover.stage == "hover"  # no final approach while the hand is there
    assert separation(kp, hover.q[-1]) >= REST_M + RESUME_M
    # the hand stays: nothing more is sent
    t, outs = 1.3, []
    while t < 1.8:
        m.on_keypoints(hand_at(s, CELL, t))
        outs += m.tick(t)
        t += 0.01
    assert trajectories(outs) == []
    # the hand withdraws beyond the margin of the pre-grasp and grasp poses: the approach starts at once
    away = hand_at(s, CELL, t, back=0.5)
    m.on_keypoints(away)
    (approach,) = trajectories(m.tick(t))
    assert approach.stage == "pregrasp+grasp+close+lift"
    assert approach.times[0] <= t + s.planner.start_latency_s + 1e-9


def test_a_motion_planned_while_the_layer_stops_the_arm_starts_where_the_stopped_arm_is(goals):
    """The layer holds the arm (rate 0) 0.3 s into a predictive motion; a new motion decided now
    starts 0.1 s later (the planner's latency): from where the arm stands, not from where the
    schedule would have taken it in those 0.1 s."""
    from services.planner.motion import sample

    m, s = make_manager(goals)
    m.on_robot_state(robot_at_ready(0.9, ssm=True))
    (pred,) = trajectories(m.on_heatmap(heatmap(1.0, CELL, 0.6)))
    t_clock = pred.times[0] + 0.3
    q_held, _ = sample(pred, t_clock)
    now = t_clock + 0.2  # the arm stopped for 0.2 s already: 0.2 s behind its schedule
    m.on_robot_state(RobotState(t=now, q=q_held, dq=np.zeros(7), holding=False, at_ready=False,
                                trajectory_id=pred.id, trajectory_time=t_clock, safety_rate=0.0,
                                safety_rest_m=REST_M, safety_resume_m=RESUME_M))
    start = now + s.planner.start_latency_s
    q, _ = m.commit.state_at(start)
    np.testing.assert_allclose(q, q_held, atol=1e-9)
    # at full rate the clock runs on: then the schedule's state 0.1 s on
    m.on_robot_state(RobotState(t=now, q=q_held, dq=np.zeros(7), holding=False, at_ready=False,
                                trajectory_id=pred.id, trajectory_time=t_clock, safety_rate=1.0,
                                safety_rest_m=REST_M, safety_resume_m=RESUME_M))
    q_on, _ = sample(pred, t_clock + s.planner.start_latency_s)
    np.testing.assert_allclose(m.commit.state_at(start)[0], q_on, atol=1e-9)
