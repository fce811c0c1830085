"""The action manager's state, one record shared by its parts (reconcile, algorithms, sequencing, commit).

One record because the parts hand work to each other through it: a drop (reconcile) leaves a
definitive action or a return pending for sequencing, a commit clears it, a reset forgets it all.
The manager's lock guards it; every method here expects the caller to hold that lock.
"""
from __future__ import annotations

import itertools
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from services.planner.actions import Action, Output
from services.planner.person import PersonModel
from shared.contract.messages import PlannerStatus, RobotState


@dataclass
class PolicyState:
    mode: str
    # the latest inputs
    robot: RobotState | None = None
    person: PersonModel = field(default_factory=PersonModel)  # perception's keypoints, held briefly
    latest_episode: int | None = None  # of the latest heatmap (intent's count of activity episodes)
    # the running action and the decision being planned
    active: Action | None = None
    busy: str | None = None  # the kind of the decision being planned now
    gen: int = 0  # bumped by every decision and drop: a plan of an older generation is not committed
    pending_goal: list[int] | None = None  # the cell of the predictive decision being planned
    # the cube
    object_pos: np.ndarray | None = None  # the cube being handled, or seen on the table
    object_cell: list[int] | None = None
    handled_pos: np.ndarray | None = None
    handled_episode: int | None = None  # the episode whose cube was handled (algorithms.py)
    # Algorithm 1's hysteresis (algorithms.py)
    armed: bool = True
    candidate: tuple[list[int] | None, int] = (None, 0)
    last_predictive_t: float = -np.inf
    last_confident_t: float = -np.inf
    # sequencing
    retry_t: float = -np.inf
    definitive_pending: bool = False
    return_pending: bool = False  # a return whose trajectory was dropped (rejected, not executed)
    pick_tries: int = 0  # picks of the object being handled that ended without it (sequencing.py)
    # following the simulator (reconcile.py)
    sent: deque[str] = field(default_factory=lambda: deque(maxlen=64))  # our recent ids (our rejections)
    reset_t: float = -np.inf  # sim time of the last simulator reset; older robot states are stale
    last_grasp_t: float = -np.inf  # sim time the arm last secured a cube (RobotState.holding rose)
    detected_t: float = -np.inf  # sim time of perception's latest ``detected`` event (a track's start)
    dropped_t: float = -np.inf  # sim time an action was last dropped (not executed by the simulator)
    halted: bool = False  # the robot reports a stop by request (an abort): no motion until it clears
    counters: dict[str, int] = field(default_factory=dict)
    ids: itertools.count = field(default_factory=lambda: itertools.count(1))

    def count(self, name: str) -> None:
        self.counters[name] = self.counters.get(name, 0) + 1

    def active_end(self) -> float:
        """When the active action's trajectory will end: its planned end, plus the robot's `lag`."""
        return self.active.end_t + self.lag() if self.active is not None else -np.inf

    def lag(self, t: float | None = None) -> float:
        """How far the robot runs behind our active trajectory's schedule (robot_sim's safety layer
        slows its trajectory clock; `RobotState.trajectory_time`), s; 0 when it is on time. At a sim
        time ``t`` after the last robot state, the clock is taken to run on at the rate it last ran
        (`RobotState.safety_rate`): a motion planned to start from where the arm will be then starts
        where the slowed (or stopped) arm is, not where the schedule would have it."""
        act, r = self.active, self.robot
        if act is None or r is None or r.trajectory_time is None or r.trajectory_id != act.trajectory.id:
            return 0.0
        lag = max(0.0, r.t - r.trajectory_time)
        if t is not None and r.safety_rate is not None and t > r.t:
            lag += (1.0 - min(max(r.safety_rate, 0.0), 1.0)) * (t - r.t)
        return lag

    def new_id(self, kind: str) -> str:
        return f"{kind}-{next(self.ids)}"

    def status(self, t, action, goal_cell=None, p_hat=None, trajectory_id=None, planner="", note="") -> PlannerStatus:
        return PlannerStatus(t=t, mode=self.mode, action=action, goal_cell=goal_cell, p_hat=p_hat,
                             trajectory_id=trajectory_id, planner=planner, note=note)

    def idle(self, t: float, note: str) -> Output:
        """An idle status that takes effect at once."""
        return Output(self.status(t, "idle", note=note), available_t=t)

    def current_kind(self) -> str:
        return "idle" if self.active is None else self.active.kind

    def settle(self, kind: str) -> None:
        """A trajectory of this kind was committed: it is no longer pending."""
        if kind == "definitive":
            self.definitive_pending = False
        if kind == "return":
            self.return_pending = False

    def forget_all(self) -> None:
        """A fresh start: no action, no pending goal, no known object, nothing to return to the bin."""
        self.gen += 1  # whatever is being planned now was planned for the old world
        self.busy = None
        self.active = None
        self.pending_goal = None
        self.definitive_pending = False
        self.return_pending = False
        self.pick_tries = 0
        self.object_pos = self.object_cell = None
        self.handled_pos = self.handled_episode = None
        self.armed = True
        self.candidate = (None, 0)
        self.last_predictive_t = -np.inf
        self.last_confident_t = -np.inf
        self.retry_t = -np.inf
        self.last_grasp_t = -np.inf
        self.dropped_t = -np.inf
