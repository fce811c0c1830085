"""The planner's model of the person: the latest measured keypoints, from perception, nothing else.

Perception reports each measurement as `HumanKeypoints` (a keypoint not measured is invalid). A
keypoint missing from a measurement keeps its last valid value for ``hold_s`` (a dropout or a brief
occlusion does not make the arm vanish from the planner's world); older than that it is unknown,
and the collision shapes that need it are left out (collision.py). Holding it forever would keep a
withdrawn arm in the way; inventing one where it was never seen would block the cell the robot
must reach.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from shared.contract.messages import HumanKeypoints

#: the keypoints the person's collision shapes are built from
BODY_POINTS = ("palm", "elbow", "shoulder", "head_pos")


def points_of(msg: HumanKeypoints) -> dict[str, np.ndarray]:
    """The body keypoints one measurement holds (those it measured)."""
    return {name: np.array(p, dtype=float) for name in BODY_POINTS if (p := msg.point(name)) is not None}


@dataclass
class PersonModel:
    """Per keypoint, its last valid measurement and the time it describes."""

    hold_s: float = 0.5
    points: dict[str, tuple[float, np.ndarray]] = field(default_factory=dict)
    latest_t: float = -np.inf

    def update(self, msg: HumanKeypoints) -> None:
        if msg.t < self.latest_t - self.hold_s:
            self.points.clear()  # time went back: a new run, the old person means nothing
        elif msg.t < self.latest_t:
            return  # late (out of order): the newer measurement stands
        self.latest_t = msg.t
        self.points.update({name: (msg.t, p) for name, p in points_of(msg).items()})

    def at(self, t: float) -> dict[str, np.ndarray]:
        """The keypoints known at sim time t: each measured within ``hold_s`` of t."""
        return {name: p for name, (tk, p) in self.points.items() if abs(t - tk) <= self.hold_s}

    def clear(self) -> None:
        self.points.clear()
        self.latest_t = -np.inf
