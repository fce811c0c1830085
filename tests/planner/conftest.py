"""Scenes shared by the planner tests: the goal cache and a person reaching into the workspace."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.planner.kinematics import build_goal_cache
from shared.runtime.config import GridConfig
from shared.contract.messages import KEYPOINT_NAMES, HumanKeypoints, HumanSkeleton


def keypoints_of(sk: HumanSkeleton, missing: tuple[str, ...] = ()) -> HumanKeypoints:
    """The keypoints perception would report of a skeleton measured exactly, ``missing`` not measured."""
    normal = Rotation.from_quat(sk.head_quat, scalar_first=True).as_matrix()[:, 0]
    values = {"palm": sk.palm, "elbow": sk.elbow, "shoulder": sk.shoulder, "head_pos": sk.head_pos,
              "head_normal": normal}
    valid = np.array([n not in missing for n in KEYPOINT_NAMES])
    return HumanKeypoints(t=sk.t, valid=valid, **{n: np.full(3, np.nan) if n in missing else np.asarray(v, float)
                                                  for n, v in values.items()})


def reaching_person(palm=(0.70, -0.05, 0.12), elbow=(0.90, -0.12, 0.15), shoulder=(1.10, -0.20, 0.38),
                    t: float = 0.0, missing: tuple[str, ...] = ()) -> HumanKeypoints:
    """A seated person across the table, right forearm low over the far half of the grid, as measured."""
    return keypoints_of(HumanSkeleton(t=t, palm=np.array(palm, float), elbow=np.array(elbow, float),
                                      shoulder=np.array(shoulder, float), head_pos=np.array([1.15, 0.0, 0.55]),
                                      head_quat=np.array([0.0, 0.0, 0.0, 1.0])), missing)


@pytest.fixture(scope="session")
def goals():
    return build_goal_cache(GridConfig(), 0.20, 0.05)
