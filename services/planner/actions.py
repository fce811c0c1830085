"""The action manager's value types: what it returns (`Output`), what an action is made of (`Stage`),
an action the simulator executes (`Action`) and one being planned (`Decision`)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np

from shared.contract.messages import PlannerStatus, Trajectory


@dataclass
class Output:
    status: PlannerStatus
    trajectory: Trajectory | None = None
    available_t: float = 0.0  # sim time from which the output takes effect (lockstep charge)
    planning_wall_s: float = 0.0


@dataclass
class Stage:
    """One piece of an action: a motion to ``goal`` or a dwell while the gripper changes."""

    name: str
    goal: np.ndarray
    gripper: float  # opening at the end of the stage
    dwell_s: float = 0.0  # > 0: hold the pose this long (gripper ramps)
    lead_s: float = 0.0  # of a dwell: its gripper command starts this long before the motion before it ends
    ignore_target: bool = False  # the target cube is not an obstacle (grasp, lift)
    keep_clear: bool = False  # its goal must keep the safety layer's separation before it starts (ssm.py)
    # the TCP on a straight line (`MotionPlanner.plan_line`): "only" (the descent between the cube's
    # sides: blocked, and retried, while the line is not free), "preferred" (the lift: else planned)
    line: Literal["", "only", "preferred"] = ""
    path: np.ndarray | None = None  # the joint path already planned to ``goal`` (kept, not planned again)
    path_times: np.ndarray | None = None  # its times from its start, as it runs now


@dataclass
class Action:
    kind: str  # predictive | definitive | return
    goal_cell: list[int] | None
    trajectory: Trajectory
    remaining: list[Stage] = field(default_factory=list)  # stages still to plan (blocked ones)
    planner: str = ""
    stages: list[Stage] = field(default_factory=list)  # the stages in the trajectory, in order
    ends: list[float] = field(default_factory=list)  # their absolute end times
    since: float = -np.inf  # sim time from which the simulator can be executing it (start, sent)

    @property
    def end_t(self) -> float:
        return float(self.trajectory.times[-1])


class Prefix(NamedTuple):
    """The part of the running trajectory a new one keeps (from a time on), and its stages."""

    times: np.ndarray
    q: np.ndarray
    gripper: np.ndarray
    stages: list[Stage]
    ends: list[float]
    dq: np.ndarray  # velocities per waypoint (the running trajectory's curve, shared/workcell/trajectory.py)


@dataclass
class Decision:
    """An action decided on and being planned; committed only while ``gen`` is the newest."""

    kind: str
    goal_cell: list[int] | None
    stages: list[Stage]
    t_in: float
    p_hat: float | None
    prefix: Prefix | None  # kept from the running trajectory; the new stages continue from its end
    gen: int
    note: str = ""
    safety: bool = False  # a replan because the person moved into the path: hold if it fails
    decided_wall_s: float = 0.0  # wall time spent deciding it (goal and waiting-pose searches), before planning
