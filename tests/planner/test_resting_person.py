"""A person resting after a placement never blocks the robot from grasping the cube they put down.

The planner keeps a safety margin around the person's arm and hand (planner.human_margin), and the
simulated person's resting hand lies just beyond the grid's far edge. If the hand rested nearer, the
grasp of some far-row cells would be "in collision" for as long as the person rests - for ever in the
simulator, where the person rests until the next placement.
"""
import pytest

from services.planner.collision import VALID_CLEARANCE
from services.planner.kinematics import build_goal_cache
from services.planner.motion import build_world
from services.planner.person import PersonModel
from services.robot_sim.person import Person
from services.robot_sim.world import layout_for
from shared.runtime.config import Settings
from tests.planner.conftest import keypoints_of


@pytest.mark.parametrize("participants", [range(0, 100), range(100, 200)], ids=["0-99", "100-199"])
def test_every_cell_can_be_grasped_beside_any_resting_participant(participants):
    settings = Settings()
    grid = settings.grid
    goals = build_goal_cache(grid, settings.planner.traverse_height, settings.planner.pregrasp_clearance)
    blocked = []
    for seed in participants:
        person = Person(grid, layout_for(settings), participant_seed=seed)
        pose = person.pose(0.0)
        assert person.phase(0.0) == "rest"
        measured = PersonModel()
        measured.update(keypoints_of(pose.skeleton(0.0, person.style.side)))  # every keypoint measured exactly
        # as the planner builds it for the grasp stages: the person, the table, no cube
        world = build_world(settings.planner, grid.table_z, measured.at(0.0), None)
        world.table_margin = -VALID_CLEARANCE
        blocked += [(seed, (i, j), name) for i in range(grid.n) for j in range(grid.m)
                    for name in ("pregrasp", "grasp") if not world.is_valid(goals.goal(name, (i, j)))]
    assert blocked == []
