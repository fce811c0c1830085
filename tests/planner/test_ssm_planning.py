"""The planner plans with robot_sim's speed and separation monitoring in mind (services/planner/ssm.py,
docs/safety.md): while the layer acts (the robot state carries S_p at rest and its resume margin),
the arm waits where the layer lets it move - outside S_p at rest + the resume margin of the hand as
perception reports it - and takes the final approach only once its goals are outside S_p at rest of
the hand (the layer would not stop the arm there)."""
from __future__ import annotations

import numpy as np

from services.planner.algorithms import joint_time
from services.planner.collision import skeleton
from services.planner.person import points_of
from services.planner.ssm import VIEW_CLEARANCE_M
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


CELLS = [(0, 2), (1, 7), (2, 5), (3, 1), (4, 4), (4, 8)]


def way_left(m, q, cell) -> float:
    return joint_time(m.commit.limits.velocity, q, m.goals.goal("pregrasp", cell))


def test_with_ssm_the_predictive_goal_keeps_the_cameras_view_of_its_cell_and_the_least_way_to_the_pregrasp(goals):
    """Of the poses that keep the separation, the predictive goal is the one with the least way left to
    the pre-grasp that leaves the cell in the overhead camera's view (the cube must still be seen):
    never a longer way than the nearest shift of the traversal pose that keeps the view, shorter for
    some cells; and the nearest shift alone (the rule before) would have put the arm on the camera's
    ray to the cube for some cells."""
    shorter = hidden_before = 0
    for cell in CELLS:
        m, s = make_manager(goals)
        m.on_robot_state(robot_at_ready(0.9, ssm=True))
        kp = hand_at(s, cell, 0.9)
        m.on_keypoints(kp)
        (pred,) = trajectories(m.on_heatmap(heatmap(1.0, cell, 0.6)))
        goal = pred.q[-1]
        x, y = s.grid.cell_center(*cell)
        at = m.guard.hand_point(x, y)
        assert separation(kp, goal) >= REST_M + RESUME_M
        assert m.guard.view_gap(goal[None], at)[0] >= VIEW_CLEARANCE_M
        traversal, world = goals.goal("traverse", cell), m.commit.world(1.0)
        nearest = m.guard.hover(traversal, 1.0, at, world, view=at)
        assert way_left(m, goal, cell) <= way_left(m, nearest, cell) + 1e-9
        shorter += way_left(m, goal, cell) < way_left(m, nearest, cell) - 0.02
        hidden_before += m.guard.view_gap(m.guard.hover(traversal, 1.0, at, world)[None], at)[0] < 0.0
    assert shorter >= 1 and hidden_before >= 2


def test_with_ssm_the_definitive_hover_is_the_one_with_the_least_way_to_the_pregrasp(goals):
    """While the hand still covers the cube the definitive action waits where the layer lets it move
    (outside S_p at rest + the resume margin of the hand) and, of those poses, where the way there and
    on to the pre-grasp is least: never more than the nearest shift of the best free wait (the rule
    before), less for some (rising over the cube turns the shoulder less than backing off)."""
    shorter = 0
    for cell in CELLS:
        m, s = make_manager(goals)
        m.on_robot_state(robot_at_ready(1.2, ssm=True))
        kp = hand_at(s, cell, 1.2)
        m.on_keypoints(kp)
        (hover,) = trajectories(m.on_detection(detection(s, 1.25, cell)))
        assert hover.stage == "hover" and separation(kp, hover.q[-1]) >= REST_M + RESUME_M
        pos = np.asarray(detection(s, 1.25, cell).pos)
        qh, qp = m.definitive._goals_at(list(cell), pos)[:2]
        nearest = m.guard.hover(qh, 1.25, m.guard.hand_point(pos[0], pos[1]), m.commit.world(1.25))
        assert separation(kp, nearest) >= REST_M + RESUME_M
        cost = m.definitive._way_cost(arm.READY_Q, qp)
        assert cost(hover.q[-1]) <= cost(nearest) + 1e-6
        shorter += cost(hover.q[-1]) < cost(nearest) - 0.02
    assert shorter >= 1
