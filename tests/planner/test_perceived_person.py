"""The planner's person is what perception measured, and its re-arming follows intent's episodes.

- Obstacles come from `perception/human/keypoints`: a keypoint perception did not measure keeps its
  last measurement for ``planner.keypoint_hold_s`` (a dropout does not clear the way); after that
  the shapes needing it are gone (a withdrawn arm does not block the robot forever).
- After a handled cube, a confident heatmap re-arms Algorithm 1 only when it is of a new episode
  (`Heatmap.episode`, intent's own count of the activity episodes it observed; the handled episode
  is the latest heatmap's at the definitive decision); without episodes, only p_hat <= gamma re-arms.
"""
from __future__ import annotations

import numpy as np

from services.planner.collision import human_obstacles
from services.planner.person import PersonModel
from shared.contract.messages import RobotState
from shared.workcell import arm
from tests.planner.conftest import reaching_person
from tests.planner.test_policy import detection, heatmap, make_manager, trajectories


def test_a_keypoint_not_measured_keeps_its_last_measurement_for_the_hold_time_then_is_unknown():
    person = PersonModel(hold_s=0.5)
    person.update(reaching_person(t=1.0))
    person.update(reaching_person(palm=(0.6, 0.0, 0.1), t=1.2, missing=("elbow",)))
    known = person.at(1.2)
    np.testing.assert_allclose(known["palm"], [0.6, 0.0, 0.1])  # the newest measurement
    np.testing.assert_allclose(known["elbow"], [0.90, -0.12, 0.15])  # held from t = 1.0
    assert "elbow" not in person.at(1.6) and "palm" in person.at(1.6)  # 0.6 s old: unknown
    assert person.at(2.0) == {}


def test_late_keypoints_are_ignored_and_time_going_back_forgets_the_person():
    person = PersonModel(hold_s=0.5)
    person.update(reaching_person(palm=(0.6, 0.0, 0.1), t=2.0))
    person.update(reaching_person(t=1.9))  # delivered out of order
    np.testing.assert_allclose(person.at(2.0)["palm"], [0.6, 0.0, 0.1])
    person.update(reaching_person(t=0.1, missing=("palm",)))  # a new run from t = 0
    assert "palm" not in person.at(0.1) and "elbow" in person.at(0.1)


def test_the_obstacles_are_the_shapes_whose_keypoints_are_known():
    full = human_obstacles({"palm": np.array([0.7, 0, 0.1]), "elbow": np.array([0.9, 0, 0.15]),
                            "shoulder": np.array([1.1, 0, 0.4]), "head_pos": np.array([1.15, 0, 0.55])}, 0.03)
    assert len(full[0]) == 3 and len(full[2]) == 1  # upper arm, forearm, hand; head
    caps, cap_r, spheres, sphere_r = human_obstacles({"palm": np.array([0.7, 0, 0.1])}, 0.03)
    assert len(caps) == 0 and len(spheres) == 1  # a palm without its elbow: a sphere around the whole hand
    assert sphere_r[0] >= 0.06 + 0.08 + 0.03
    assert all(len(a) == 0 for a in human_obstacles({}, 0.03))


def test_a_dropped_hand_keypoint_still_blocks_the_grasp_within_the_hold_time(goals):
    m, s = make_manager(goals)
    x, y = s.grid.cell_center(2, 4)
    m.on_keypoints(reaching_person(palm=(x + 0.03, y, 0.06), elbow=(x + 0.28, y - 0.05, 0.15), t=0.9))
    m.on_keypoints(reaching_person(t=1.0, missing=("palm", "elbow")))  # the hand drops out of view
    outs = m.on_detection(detection(s, 1.0, (2, 4)))
    assert "blocked" in outs[0].status.note  # the hand measured 0.1 s ago is still on the cube
    later = []
    for k in range(1, 20):  # nothing new measured of the hand: after the hold time it is no obstacle
        later += trajectories(m.tick(1.0 + 0.05 * k))
        if later:
            break
    assert later and later[-1].stage.endswith("grasp+close+lift") and later[-1].times[0] > 0.9 + 0.5


def _handled(m, s, cell, t, episode):
    """Heatmaps of ``episode`` about ``cell``, then its cube picked and the arm back at ready; the time."""
    for k in range(3):
        m.on_heatmap(heatmap(t + 0.05 * k, cell, 0.9, episode=episode))
    (defi,) = trajectories(m.on_detection(detection(s, t + 0.2, cell)))
    m.on_robot_state(RobotState(t=defi.times[-1], q=defi.q[-1], dq=np.zeros(7), gripper=0.0, holding=True))
    (ret,) = trajectories(m.tick(defi.times[-1] + 0.01))
    m.on_robot_state(RobotState(t=ret.times[-1], q=arm.READY_Q, dq=np.zeros(7), gripper=1.0, holding=False))
    assert m.tick(ret.times[-1] + 0.01)[0].status.note == "at ready"
    return ret.times[-1] + 0.1


def test_after_a_handled_cube_only_a_heatmap_of_a_new_episode_triggers_again(goals):
    m, s = make_manager(goals)
    t = _handled(m, s, (2, 4), 1.0, episode=3)
    assert trajectories(m.on_heatmap(heatmap(t, (3, 6), 0.95, episode=3))) == []  # the handled episode
    (pred,) = trajectories(m.on_heatmap(heatmap(t + 0.05, (3, 6), 0.95, episode=4)))  # the next one
    assert pred.kind == "predictive" and pred.goal_cell == [3, 6]


def test_without_episodes_a_handled_cube_re_arms_only_once_p_hat_falls_to_gamma(goals):
    m, s = make_manager(goals)
    t = _handled(m, s, (2, 4), 1.0, episode=None)
    assert trajectories(m.on_heatmap(heatmap(t, (3, 6), 0.95))) == []
    assert trajectories(m.on_heatmap(heatmap(t + 0.05, (3, 6), 0.1))) == []  # re-arms
    (pred,) = trajectories(m.on_heatmap(heatmap(t + 0.1, (3, 6), 0.95)))
    assert pred.goal_cell == [3, 6]


def test_the_handled_episode_is_the_latest_heatmaps_also_in_reactive_mode(goals):
    m, s = make_manager(goals, mode="reactive")
    m.on_heatmap(heatmap(0.5, (2, 4), 0.9, episode=6))
    m.on_detection(detection(s, 1.0, (2, 4)))
    assert m.state.handled_episode == 6
