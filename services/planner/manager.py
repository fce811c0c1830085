"""`ActionManager`: the preemptive policy (the paper's Algorithms 1 and 2) and the reactive baseline,
without Zenoh - the one action manager both algorithms share.

Its step functions take messages and return `Output`s (a trajectory to publish, the status
explaining it, and the sim time at which the output may take effect); an injectable wall clock
measures planning time - the decision (its goal and waiting-pose searches) and the motion planning -
so lockstep studies can charge it to sim time (``planner.latency_charge``).
Each step follows the simulator first (reconcile.py), then decides under the lock - `on_heatmap`
Algorithm 1, `on_detection` Algorithm 2 (algorithms.py), `tick` the rest of the sequence
(sequencing.py) - and plans the decision outside it (commit.py). Reactive mode ignores heatmaps and
plans the same motions (same speed limits) once the object is detected. The service runs it on two
threads (runtime.py).
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import numpy as np

from services.planner.actions import Action, Output
from services.planner.algorithms import Definitive, Predictive
from services.planner.commit import Committer
from services.planner.kinematics import GoalCache, build_goal_cache
from services.planner.motion import InProcessOmpl, MotionPlanner
from services.planner.person import PersonModel
from services.planner.reconcile import Reconciler
from services.planner.sequencing import Sequencer, ready_stage
from services.planner.ssm import SeparationGuard
from shared.workcell.overhead import overhead_camera_pos
from services.planner.state import PolicyState
from shared.contract.messages import Heatmap, HumanKeypoints, ObjectDetection, RobotState, TrialEvent
from shared.runtime.config import Settings

log = logging.getLogger("handover.planner.manager")

#: sim seconds a detection may be older than the newest robot state before it counts as one that
#: waited (a frozen or starved planner catching up): it is then planned from the newest measured time,
#: not from its own, which has passed (a plan from then would end before now and be rejected)
STALE_INPUT_S = 0.5


class ActionManager:
    """The shared action manager; thread-safe. All times are sim times except the injected clock."""

    #: the trial events `on_trial_event` acts on
    EVENTS = Reconciler.EVENTS

    def __init__(self, settings: Settings, motion: MotionPlanner | None = None, goals: GoalCache | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.settings = settings
        self.cfg = settings.planner
        self.grid = settings.grid
        # default: OMPL in this process (lockstep studies); the service passes the worker process
        self.motion = motion or MotionPlanner(self.cfg, InProcessOmpl(self.cfg.seed))
        self.goals = goals or build_goal_cache(self.grid, self.cfg.traverse_height, self.cfg.pregrasp_clearance,
                                               traverse_offset=(self.cfg.traverse_offset_near, self.cfg.traverse_offset_far))
        self.clock = clock
        self.lock = threading.RLock()
        self.state = PolicyState(mode=self.cfg.mode, person=PersonModel(self.cfg.keypoint_hold_s))
        self.reconciler = Reconciler(self.state, self.cfg)
        if self.cfg.trigger == "posterior" and not settings.intent.posterior:
            log.warning("planner.trigger is posterior but intent.posterior is off: heatmaps carry no "
                        "posterior, so no predictive action will run")
        self.guard = SeparationGuard(self.state, self.grid.table_z, self.goals.yaw, overhead_camera_pos(self.grid))
        self.commit = Committer(self.state, settings, self.motion, clock, self.lock, self.guard)
        self.predictive = Predictive(self.state, self.cfg, self.goals, self.commit)
        self.definitive = Definitive(self.state, self.cfg, self.grid, self.goals, self.commit)
        self.sequencer = Sequencer(self.state, self.cfg, self.goals, self.commit, self.predictive, self.definitive)

    # ---- a read-only view of the state -------------------------------------------------------
    @property
    def mode(self) -> str:
        return self.state.mode

    @property
    def robot(self) -> RobotState | None:
        return self.state.robot

    @property
    def active(self) -> Action | None:
        return self.state.active

    @property
    def busy(self) -> str | None:
        return self.state.busy

    @property
    def object_pos(self) -> np.ndarray | None:
        return self.state.object_pos

    @property
    def handled_pos(self) -> np.ndarray | None:
        return self.state.handled_pos

    @property
    def halted(self) -> bool:
        return self.state.halted

    @property
    def counters(self) -> dict[str, int]:
        return self.state.counters

    def count(self, name: str) -> None:
        self.state.count(name)

    # ---- inputs ------------------------------------------------------------------------------
    def on_robot_state(self, msg: RobotState) -> None:
        with self.lock:
            self.reconciler.on_robot_state(msg)

    def on_keypoints(self, msg: HumanKeypoints) -> None:
        """The person as perception measured them (person.py): their arm and head are obstacles."""
        with self.lock:
            self.state.person.update(msg)

    def on_trial_event(self, ev: TrialEvent) -> list[Output]:
        """The simulator's events the planner acts on: ``trajectory_rejected`` (one of ours: drop that
        action and plan it again from the measured state), ``sim_reset`` (drop all action state) and
        ``grasp``."""
        with self.lock:
            return self.reconciler.on_trial_event(ev)

    def set_mode(self, mode: str, t: float) -> list[Output]:
        """Switch preemptive/reactive; a predictive action left running goes back to ready."""
        with self.lock:
            s = self.state
            s.mode = mode
            if mode != "reactive" or s.active is None or s.active.kind != "predictive":
                return [Output(s.status(t, s.current_kind(), note=f"mode {mode}"), available_t=t)]
            d = self.commit.decide("return", None, [ready_stage()], t, None, "mode switch")
        return self.commit.execute(d)

    # ---- the steps -----------------------------------------------------------------------------
    def on_heatmap(self, msg: Heatmap) -> list[Output]:
        """Algorithm 1 (preemptive mode only)."""
        with self.lock:
            if msg.p.shape != (self.grid.n, self.grid.m):
                self.state.count("heatmap_wrong_shape")
                return []
            self.state.latest_episode = msg.episode  # in either mode: a definitive action records it
            if self.state.mode != "preemptive":
                return []
            wall0 = self.clock()
            pre = self.reconciler.step(msg.t)
            d = self.predictive.on_heatmap(msg)
            if d is None:
                return pre
            d.decided_wall_s = self.clock() - wall0
        return pre + self.commit.execute(d)

    def on_detection(self, msg: ObjectDetection) -> list[Output]:
        """Algorithm 2."""
        with self.lock:
            wall0 = self.clock()
            pre = self.reconciler.step(msg.t)
            if not self.definitive.new_object(msg):
                return pre
            d = self.definitive.decision(self.state.robot.t if self._waited(msg.t) else msg.t)
            d.decided_wall_s = self.clock() - wall0
        return pre + self.commit.execute(d)

    def _waited(self, t: float) -> bool:
        """Whether a detection stamped ``t`` waited (see `STALE_INPUT_S`); counted as ``stale_inputs``."""
        r = self.state.robot
        if r is not None and r.t - t > STALE_INPUT_S:
            self.state.count("stale_inputs")
            return True
        return False

    def replan(self, reason: str) -> list[Output]:
        """Drop the running action (and any being planned) and plan what is left of it again from the
        measured state (the service, after it was frozen: reconcile.py `Reconciler.drop`)."""
        with self.lock:
            s = self.state
            if s.active is None and s.busy is None:
                return []
            return self.reconciler.drop(s.robot.t if s.robot is not None else 0.0, reason)

    def tick(self, t: float) -> list[Output]:
        """Advance the action sequence at sim time t (return after pick, retries of blocked stages)."""
        with self.lock:
            wall0 = self.clock()
            outs = self.reconciler.step(t)
            d = self.sequencer.next(t, outs)
            if d is None:
                return outs
            d.decided_wall_s = self.clock() - wall0
        return outs + self.commit.execute(d)

    def keepalive(self, t: float) -> list[Output]:
        """The current status while an action runs (it also feeds the simulator's watchdog)."""
        with self.lock:
            act = self.state.active
            if act is None or t > self.state.active_end():
                return []
            return [Output(self.state.status(t, act.kind, act.goal_cell, None, act.trajectory.id, act.planner,
                                             "running"), available_t=t)]

    def snapshot(self) -> dict:
        with self.lock:
            act = self.state.active
            return {"mode": self.state.mode, "action": None if act is None else act.kind,
                    "halted": self.state.halted, "goal_cell": None if act is None else act.goal_cell,
                    "policy_counters": dict(self.state.counters)}
