"""Scenes shared by the planner tests: the goal cache and a person reaching into the workspace."""
from __future__ import annotations

import numpy as np
import pytest

from services.planner.kinematics import build_goal_cache
from shared.runtime.config import GridConfig
from shared.contract.messages import HumanSkeleton


def reaching_person(palm=(0.70, -0.05, 0.12), elbow=(0.90, -0.12, 0.15), shoulder=(1.10, -0.20, 0.38),
                    t: float = 0.0) -> HumanSkeleton:
    """A seated person across the table, right forearm low over the far half of the grid."""
    return HumanSkeleton(t=t, palm=np.array(palm, float), elbow=np.array(elbow, float),
                         shoulder=np.array(shoulder, float), head_pos=np.array([1.15, 0.0, 0.55]),
                         head_quat=np.array([0.0, 0.0, 0.0, 1.0]))


@pytest.fixture(scope="session")
def goals():
    return build_goal_cache(GridConfig(), 0.20, 0.05)
