"""The preemptive policy (the paper's Algorithms 1 and 2) and the reactive baseline, without Zenoh.

`ActionManager` is the one action manager both algorithms share. Its step functions take messages
and return `Output`s (a trajectory to publish, the status explaining it, and the sim time at which
the output may take effect); an injectable wall clock measures planning time so lockstep studies
can charge it to sim time (``planner.latency_charge``).

- `on_heatmap` is Algorithm 1 (predictive node): when p_hat > gamma and no object is known, move
  to the traversal pose above argmax(p_bar); a running predictive goal is replaced only if the new
  cell is outside the tolerance (``tol_x_cells`` x ``tol_y_cells``).
- `on_detection` is Algorithm 2 (definitive node): the object is known -> definitive action
  (traversal to the true cell, pre-grasp, grasp, gripper closes, lift). If the running predictive
  goal is within tolerance it is finished and the definitive motion continues from its end (the
  published trajectory is the remainder of the running one followed by the new stages, so nothing
  stops or jumps); otherwise it is preempted from the state the arm will have ``start_latency_s``
  after the detection, with that velocity.
- `tick` sequences the rest: once the definitive trajectory has run, the return action (to the
  bin, gripper opens, back to ready); stages blocked by the person (goal in collision) are retried
  every ``retry_s``; every ``retry_s`` the rest of the running motion is checked against the latest
  skeleton and replanned around the person when they moved into it (a ``stop`` trajectory holds
  the arm where it is when no way around exists; the action resumes from there).

No stop-and-go storms - the hysteresis, all on sim time:
1. the paper's tolerance: a new predictive cell within tol of the running goal changes nothing;
2. persistence: a different cell must be the argmax (with p_hat > gamma) in ``persist``
   consecutive heatmaps before it may preempt;
3. dwell: at least ``dwell_s`` between two predictive trajectories;
4. re-arming: after an object is handled, predictive actions wait until p_hat falls to gamma or
   below (or a heatmap of a new placement_id arrives), so the last reach cannot send the arm back;
5. abandoning: a predictive action that arrived, with no object found and no heatmap above gamma
   for ``predictive_abandon_s``, returns to ready (a false alarm does not leave the arm hovering).
Definitive actions bypass 2 and 3: the detected position is the truth.

Following the simulator (`_reconcile`, on every step): the running trajectory is only trusted while
the robot state says the simulator executes it - its ``trajectory_id`` (after ``reconcile_grace_s``
from the trajectory's start or delivery), its measured q within ``reconcile_deviation`` of the
planned q(t), no stop. Otherwise, and when robot_sim reports a ``trajectory_rejected`` for the
active id (`on_trial_event`), the action is dropped and what is left to do is planned again from
the measured state (q, dq): a predictive goal on the next heatmap, the definitive action or the
return on the next tick. A ``sim_reset`` event drops all action state (a fresh start from ready).
A stop requested by someone else (an abort) halts the planner until the robot state is clear again.

Reactive mode ignores heatmaps and plans the same motions (same speed limits) once the object is
detected. `PolicyThreads` runs the two algorithms as two threads around one manager for the
service: planning happens outside the manager's lock and a result is committed only if no newer
decision superseded it meanwhile.
"""
from __future__ import annotations

import itertools
import logging
from collections import deque
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from services.planner.collision import VALID_CLEARANCE, World, densify, human_obstacles
from services.planner.kinematics import GoalCache, build_goal_cache, solve_ik, top_down_rotation
from services.planner.motion import InProcessOmpl, MotionPlanner, build_world, sample
from shared.workcell import arm
from shared.runtime.config import Settings
from shared.contract.messages import (HumanSkeleton, Heatmap, ModeRequest, ObjectDetection, PlannerStatus, RobotState,
                            Trajectory, TrialEvent)

log = logging.getLogger("handover.planner.policy")

MOVING_SPEED = 0.05  # rad/s: a measured joint speed below this is noise at rest (planned from rest)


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
    ignore_target: bool = False  # the target cube is not an obstacle (grasp, lift)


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


@dataclass
class _Decision:
    kind: str
    goal_cell: list[int] | None
    stages: list[Stage]
    t_in: float
    p_hat: float | None
    prefix: tuple | None  # (times, q, gripper, stages, ends) kept from the running trajectory
    gen: int
    note: str = ""
    safety: bool = False  # a replan because the person moved into the path: hold if it fails


class ActionManager:
    """The shared action manager; thread-safe. All times are sim times except the injected clock."""

    #: the trial events `on_trial_event` acts on
    EVENTS = ("trajectory_rejected", "sim_reset", "grasp")

    def __init__(self, settings: Settings, motion: MotionPlanner | None = None, goals: GoalCache | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.settings = settings
        self.cfg = settings.planner
        self.grid = settings.grid
        self.mode = self.cfg.mode
        # default: OMPL in this process (lockstep studies); the service passes the worker process
        self.motion = motion or MotionPlanner(self.cfg, InProcessOmpl(self.cfg.seed))
        self.goals = goals or build_goal_cache(self.grid, self.cfg.traverse_height, self.cfg.pregrasp_clearance,
                                               traverse_offset=(self.cfg.traverse_offset_near, self.cfg.traverse_offset_far))
        self.clock = clock
        self.lock = threading.RLock()
        self.robot: RobotState | None = None
        self.skeleton: HumanSkeleton | None = None
        self.active: Action | None = None
        self.object_pos: np.ndarray | None = None  # the cube being handled, or seen on the table
        self.object_cell: list[int] | None = None
        self.handled_pos: np.ndarray | None = None
        self.handled_placement: int | None = None
        self.armed = True
        self.busy: str | None = None  # the kind of the decision being planned now
        self.gen = 0
        self._ids = itertools.count(1)
        self._candidate: tuple[list[int] | None, int] = (None, 0)
        self._last_predictive_t = -np.inf
        self._last_confident_t = -np.inf
        self._retry_t = -np.inf
        self._bin_q: np.ndarray | None = None
        self._pending_goal: list[int] | None = None
        self._definitive_pending = False
        self._return_pending = False  # a return whose trajectory was dropped (rejected, not executed)
        self._sent: deque[str] = deque(maxlen=64)  # our recent trajectory ids (to recognise our rejections)
        self._reset_t = -np.inf  # sim time of the last simulator reset; older robot states are stale
        self._last_grasp_t = -np.inf  # sim time the arm last secured a cube (RobotState.holding rose)
        self._dropped_t = -np.inf  # sim time an action was last dropped (not executed by the simulator)
        self.halted = False  # the robot reports a stop by request (an abort): no motion until it clears
        self.counters: dict[str, int] = {}

    # ---- inputs that only update state ------------------------------------------------------
    def on_robot_state(self, msg: RobotState) -> None:
        with self.lock:
            if msg.t <= self._reset_t:
                self._count("stale_robot_states")  # measured before the last reset
                return
            if msg.holding and (self.robot is None or not self.robot.holding):
                self._last_grasp_t = max(self._last_grasp_t, msg.t)
            self.robot = msg

    def on_trial_event(self, ev: TrialEvent) -> list[Output]:
        """The simulator's events the planner acts on: ``trajectory_rejected`` (one of ours: drop that
        action and plan it again from the measured state) and ``sim_reset`` (drop all action state)."""
        with self.lock:
            if ev.event == "sim_reset":
                self._count("sim_resets")
                self._reset_t = ev.t
                if self.robot is not None and self.robot.t <= ev.t:
                    self.robot = None  # until the first state after the reset: READY_Q, at rest
                had = self.active is not None or self.busy is not None or self.object_pos is not None
                self._forget_all()
                return [Output(self._status(ev.t, "idle", note="sim reset: action state dropped"
                                            if had else "sim reset"), available_t=ev.t)]
            if ev.event == "grasp":
                self._last_grasp_t = max(self._last_grasp_t, ev.t)
                return []
            if ev.event != "trajectory_rejected":
                return []
            tid = (ev.data or {}).get("id")
            if tid not in self._sent:
                return []  # not ours
            self._count("rejected")
            reason = (ev.data or {}).get("reason", "")
            if self.active is None or self.active.trajectory.id != tid:
                return []  # an older one; the trajectory id check catches what it left behind
            return self._drop(ev.t, f"{tid} rejected: {reason}")

    def _forget_all(self) -> None:
        """A fresh start: no action, no pending goal, no known object, nothing to return to the bin."""
        self.gen += 1  # whatever is being planned now was planned for the old world
        self.busy = None
        self.active = None
        self._pending_goal = None
        self._definitive_pending = False
        self._return_pending = False
        self.object_pos = self.object_cell = None
        self.handled_pos = self.handled_placement = None
        self.armed = True
        self._candidate = (None, 0)
        self._last_predictive_t = -np.inf
        self._last_confident_t = -np.inf
        self._retry_t = -np.inf
        self._last_grasp_t = -np.inf
        self._dropped_t = -np.inf

    # ---- reconciling with the measured state ------------------------------------------------
    def _divergence(self) -> str | None:
        """Why the simulator is not executing the active trajectory (None while it is).

        Checked on the newest robot state once it is measured after the action's ``since``: after
        ``reconcile_grace_s`` the robot reports another trajectory id while ours should run, or the
        watchdog stopped it; or its measured q is more than ``reconcile_deviation`` from our planned
        q(t) (also after the end: a reset arm is no longer where we left it). A stop requested by
        someone else is not a divergence but a halt (`_reconcile`)."""
        act, r = self.active, self.robot
        if act is None or r is None or r.t < act.since:
            return None
        tr = act.trajectory
        settled = r.t >= act.since + self.cfg.reconcile_grace_s
        if settled and r.stopped_reason is not None and not self._own_stop(r.stopped_reason):
            return f"robot stopped: {r.stopped_reason}"
        if tr.kind == "stop":  # the executor decelerates to rest wherever it reaches: no path to compare
            return None
        if settled and r.t < act.end_t - 1e-6 and r.trajectory_id != tr.id:
            return f"the robot runs {r.trajectory_id} instead of {tr.id}"
        q_plan, _ = sample(tr.times, tr.q, r.t)
        dev = float(np.max(np.abs(np.asarray(r.q, float) - q_plan)))
        if dev > self.cfg.reconcile_deviation:
            return f"measured q is {dev:.3f} rad from {tr.id}"
        return None

    def _own_stop(self, reason: str) -> bool:
        """robot_sim's executor names a ``kind="stop"`` trajectory it executes "stop trajectory <id>"."""
        return reason.startswith("stop trajectory ") and reason[len("stop trajectory "):] in self._sent

    def _stopped_by_request(self) -> str | None:
        """The reason of a stop the robot reports that neither we nor the watchdog caused (an abort)."""
        reason = self.robot.stopped_reason if self.robot is not None else None
        if reason is None or reason.startswith("watchdog") or self._own_stop(reason):
            return None
        return reason

    def _reconcile(self, t: float) -> list[Output]:
        """Follow the measured state: halt while the robot is stopped by request, drop an action the
        simulator does not execute."""
        stop = self._stopped_by_request()
        if stop is not None:
            if self.halted:
                return []
            self._count("halts")
            self._forget_all()
            self.halted = True
            log.warning("the robot was stopped (%s): no motion until it is cleared (sim reset)", stop)
            return [Output(self._status(t, "idle", note=f"halted: robot stopped ({stop}); no motion until "
                                                        f"it is cleared"), available_t=t)]
        self.halted = False
        reason = self._divergence()
        return [] if reason is None else self._drop(t, reason)

    def _drop(self, t: float, reason: str) -> list[Output]:
        """The simulator does not execute the active action: forget it (and whatever is being planned
        from it) and plan what is still to do from the measured state - a predictive goal on the next
        heatmap, the definitive action or the return on the next tick."""
        act = self.active
        kinds = {self.busy, act.kind if act is not None else None}
        self._count("reconciled")
        self.gen += 1  # an in-flight plan started from the dropped action's state
        self.busy = None
        self.active = None
        self._pending_goal = None
        self._candidate = (None, 0)
        self._dropped_t = t
        holding = self.robot is not None and self.robot.holding
        if "return" in kinds or ("definitive" in kinds and holding):
            self._return_pending, self._definitive_pending = True, False
        elif "definitive" in kinds:
            self._definitive_pending = True
        log.warning("dropping %s: %s; planning from the measured state", "the action" if act is None
                    else act.trajectory.id, reason)
        return [Output(self._status(t, "idle", note=f"reconcile: {reason}; replanning from the measured state"),
                       available_t=t)]

    def on_skeleton(self, msg: HumanSkeleton) -> None:
        with self.lock:
            self.skeleton = msg

    def set_mode(self, mode: str, t: float) -> list[Output]:
        """Switch preemptive/reactive; a predictive action left running goes back to ready."""
        with self.lock:
            self.mode = mode
            if mode == "reactive" and self.active is not None and self.active.kind == "predictive":
                d = self._decide("return", None, [Stage("ready", arm.READY_Q, 1.0)], t, None, "mode switch")
            else:
                return [Output(self._status(t, "idle" if self.active is None else self.active.kind,
                                            note=f"mode {mode}"), available_t=t)]
        return self._execute(d)

    # ---- Algorithm 1: the predictive node ---------------------------------------------------
    def on_heatmap(self, msg: Heatmap) -> list[Output]:
        with self.lock:
            if self.mode != "preemptive":
                return []
            if msg.p.shape != (self.grid.n, self.grid.m):
                self._count("heatmap_wrong_shape")
                return []
            pre = self._reconcile(msg.t)
            if msg.p_hat > self.cfg.gamma:
                self._last_confident_t = msg.t
            d = self._predictive_decision(msg)
            if d is None:
                return pre
        return pre + self._execute(d)

    def _predictive_decision(self, msg: Heatmap) -> _Decision | None:
        """Algorithm 1's decision for one heatmap (None: nothing to do); the caller holds the lock."""
        if self.halted:
            return None
        if not self.armed:
            if msg.p_hat <= self.cfg.gamma or (msg.placement_id is not None
                                               and msg.placement_id != self.handled_placement):
                self.armed = True
            else:
                return None
        # never while an object is handled: holding it, on the way to the bin or back to ready
        if self.object_pos is not None or self.busy in ("definitive", "return") or self._definitive_pending \
                or self._return_pending or (self.robot is not None and self.robot.holding):
            return None
        if self.active is not None and self.active.kind != "predictive":
            return None
        if msg.p_hat <= self.cfg.gamma:
            self._candidate = (None, 0)
            return None
        if msg.t - self._dropped_t < self.cfg.retry_s:
            return None  # bounds the rate of replans when the simulator keeps refusing them
        cell = [int(msg.cell[0]), int(msg.cell[1])]
        running = self.active.goal_cell if self.active is not None else None
        if self.busy == "predictive" and self._pending_goal is not None:
            running = self._pending_goal
        if running is not None and self._within_tolerance(running, cell):
            self._candidate = (None, 0)
            return None
        # hysteresis: persistence and dwell (module docstring)
        same = self._candidate[0] == cell
        self._candidate = (cell, self._candidate[1] + 1 if same else 1)
        if running is not None and (self._candidate[1] < self.cfg.persist
                                    or msg.t - self._last_predictive_t < self.cfg.dwell_s):
            return None
        if not self.goals.ok["traverse"][cell[0], cell[1]]:
            self._count("unreachable_cell")
            return None
        stages = [Stage("traversal", self.goals.goal("traverse", cell), 1.0)]
        d = self._decide("predictive", cell, stages, msg.t, msg.p_hat,
                         "preempt predictive" if running is not None else "predictive")
        self._last_predictive_t = msg.t
        return d

    # ---- Algorithm 2: the definitive node ---------------------------------------------------
    def on_detection(self, msg: ObjectDetection) -> list[Output]:
        with self.lock:
            pre = self._reconcile(msg.t)
            if not msg.detected:
                if self.active is None or self.active.kind == "predictive":
                    self.object_pos = None
                self.handled_pos = None
                return pre
            pos = np.asarray(msg.pos, float)
            if self.object_pos is not None or self.halted:
                return pre  # this object is already being handled, or the robot was stopped
            if msg.t <= max(self._last_grasp_t, self._reset_t):
                self._count("stale_detections")  # seen before the last grasp (or reset): not a new cube
                return pre
            if self.handled_pos is not None and msg.event != "detected" \
                    and np.linalg.norm(pos[:2] - self.handled_pos[:2]) < 0.03:
                return pre  # the cube we already took (a stale update)
            cell = list(msg.cell) if msg.cell is not None else None
            if cell is None or not self.grid.contains(*cell):
                self._count("detection_off_grid")
                return pre
            self.object_pos, self.object_cell = pos, cell
            self.armed = False
            self.handled_placement = self.skeleton.placement_id if self.skeleton is not None else None
            self._definitive_pending = True
            d = self._definitive_decision(msg.t)
        return pre + self._execute(d)

    def _definitive_decision(self, t: float) -> _Decision:
        pos, cell = self.object_pos, self.object_cell
        qt, qp, qg = self._goals_at(cell, pos)
        pick = [Stage("pregrasp", qp, 1.0), Stage("grasp", qg, 1.0, ignore_target=True),
                Stage("close", qg, 0.0, dwell_s=self.cfg.grasp_close_s, ignore_target=True),
                Stage("lift", qt, 0.0, ignore_target=True)]
        act = self.active
        if act is not None and act.kind == "predictive" and act.goal_cell is not None \
                and self._within_tolerance(act.goal_cell, cell) \
                and not act.remaining and act.trajectory.kind != "stop":  # it really goes there
            # finish the running predictive motion and continue from its end
            prefix = self._prefix(t + self.cfg.start_latency_s)
            d = self._decide("definitive", cell, pick, t, None, "continue from predictive", prefix)
        else:
            note = "preempt predictive" if act is not None and act.kind == "predictive" else "definitive"
            d = self._decide("definitive", cell, [Stage("traversal", qt, 1.0)] + pick, t, None, note)
        return d

    # ---- sequencing ----------------------------------------------------------------------------
    def tick(self, t: float) -> list[Output]:
        """Advance the action sequence at sim time t (return after pick, retries of blocked stages)."""
        with self.lock:
            outs = self._reconcile(t)
            d = self._sequence(t, outs)
            if d is None:
                return outs
        return outs + self._execute(d)

    def _sequence(self, t: float, outs: list[Output]) -> _Decision | None:
        """The next decision of the running sequence at sim time t, if one falls due (lock held);
        a status that needs no planning is appended to ``outs``."""
        if self.busy is not None or self.halted:
            return None
        act = self.active
        retry = t - self._retry_t >= self.cfg.retry_s
        if self._definitive_pending and (act is None or act.kind == "predictive"):
            if not retry:
                return None
            self._retry_t = t
            d = self._definitive_decision(t)  # its first stage was blocked (or it was dropped): again
        elif self._return_pending and act is None:
            if not retry:
                return None
            self._retry_t = t
            d = self._return_decision(t)  # its trajectory was dropped: again, from the measured state
        elif act is None:
            return None
        elif act.remaining:
            if not retry:
                return None
            self._retry_t = t
            # after a hold the executor decelerated to rest wherever that took the arm: start from there
            prefix = None if act.trajectory.kind == "stop" else self._prefix(t + self.cfg.start_latency_s)
            d = self._decide(act.kind, act.goal_cell, act.remaining, t, None, "retry blocked stage", prefix)
        elif t < act.end_t:
            # the person may have moved into the rest of the running motion: replan around them
            if not retry or act.trajectory.kind == "stop" or self.skeleton is None:
                return None
            self._retry_t = t
            t_from = t + self.cfg.start_latency_s
            if not self._person_blocks(act, t_from):
                return None
            self._count("person_in_path")
            unfinished = [st for st, e in zip(act.stages, act.ends) if e > t_from] + act.remaining
            d = self._decide(act.kind, act.goal_cell, unfinished, t, None, "replan: person in the path")
            d.safety = True
        elif act.kind == "definitive":
            if not retry:
                return None
            self._retry_t = t
            d = self._return_decision(t)
        elif act.kind == "predictive":
            # a prediction nothing came of (no object, the heatmap lost confidence): back to ready,
            # where the robot waits for the next placement, instead of hovering forever
            quiet = t - max(self._last_confident_t, act.end_t)
            if quiet < self.cfg.predictive_abandon_s or self.object_pos is not None or not retry:
                return None
            self._retry_t = t
            self._count("predictions_abandoned")
            d = self._return_decision(t)
        elif act.kind == "return":
            self.active = None
            self.handled_pos, self.object_pos = self.object_pos, None
            outs.append(Output(self._status(t, "idle", note="at ready"), available_t=t))
            return None
        else:
            return None
        return d

    def _return_decision(self, t: float) -> _Decision:
        """To the bin (when the cube is in the gripper), drop it, back to ready."""
        holding = self.robot.holding if self.robot is not None else True
        stages = [Stage("ready", arm.READY_Q, 1.0)]
        if holding:
            stages = [Stage("bin", self._bin_goal(), 0.0), Stage("drop", self._bin_goal(), 1.0,
                                                                  dwell_s=self.cfg.drop_s)] + stages
        return self._decide("return", None, stages, t, None, "return" if holding else "return (not holding)")

    # ---- decisions and planning -----------------------------------------------------------------
    def _decide(self, kind, goal_cell, stages, t_in, p_hat, note, prefix=None) -> _Decision:
        self.gen += 1
        self.busy = kind
        self._pending_goal = goal_cell if kind == "predictive" else None
        return _Decision(kind, goal_cell, list(stages), t_in, p_hat, prefix, self.gen, note)

    def _execute(self, d: _Decision) -> list[Output]:
        """Plan a decision (callers hold no lock: the other thread keeps deciding meanwhile) and
        commit it only if no newer decision superseded it."""
        try:
            return self._plan_and_commit(d)
        except Exception:
            with self.lock:
                if d.gen == self.gen:  # never leave the manager busy forever
                    self.busy = None
                    self._pending_goal = None
                    self._retry_t = d.t_in
                self._count("planning_errors")
            log.exception("planning %s failed", d.kind)
            return [Output(self._status(d.t_in, d.kind, d.goal_cell, d.p_hat, note="planning error"),
                           available_t=d.t_in)]

    def _plan_and_commit(self, d: _Decision) -> list[Output]:
        with self.lock:
            t_start = d.t_in + self.cfg.start_latency_s
            if d.prefix is not None:
                times0, q0s, g0 = d.prefix[:3]
                q_start, v_start = q0s[-1], np.zeros(7)
                t_start = float(times0[-1])
            else:
                q_start, v_start = self._state_at(t_start)
                g0 = None
            world_full = build_world(self.cfg, self.grid.table_z, self.skeleton,
                                     None if self.object_pos is None else self.object_pos[None])
            # grasp, close and lift: the target is in the gripper and the gripper body reaches within
            # a few mm of the table (the fingers straddle the cube), so no table margin there
            world_free = build_world(self.cfg, self.grid.table_z, self.skeleton, None)
            world_free.table_margin = -VALID_CLEARANCE  # contact-free, without the usual 5 mm
        wall0 = self.clock()
        seg_t, seg_q, seg_g, planned, planners, blocked_note = [], [], [], 0, set(), ""
        q, v, gripper = q_start, v_start, (float(g0[-1]) if g0 is not None else self._gripper_now(t_start))
        for stage in d.stages:
            if stage.dwell_s > 0:
                k = 5
                seg_t.append(np.linspace(0.0, stage.dwell_s, k))
                seg_q.append(np.repeat(q[None], k, axis=0))
                seg_g.append(np.linspace(gripper, stage.gripper, k))
                gripper = stage.gripper
                planned += 1
                continue
            world = world_free if stage.ignore_target else world_full
            m = self.motion.plan(world, q, stage.goal, v)
            if not m.collision_free:
                blocked_note = f"{stage.name}: {m.note}"
                break
            planners.add(m.planner)
            seg_t.append(m.times)
            seg_q.append(m.path)
            seg_g.append(np.full(len(m.path), gripper))
            gripper = stage.gripper
            seg_g[-1][-1] = gripper
            q, v = m.path[-1], np.zeros(7)
            planned += 1
        wall = self.clock() - wall0
        with self.lock:
            if d.gen != self.gen:
                self._count("superseded")
                return []  # a newer decision was taken while this one planned
            self.busy = None
            self._pending_goal = None
            charge = max(self.cfg.start_latency_s, wall) if self.cfg.latency_charge == "wall" \
                else self.cfg.start_latency_s
            available = d.t_in + charge
            # the simulator cannot run it before its start, before it is delivered, nor before now
            since = max(t_start, available, self.robot.t if self.robot is not None else -np.inf)
            planner = "+".join(sorted(planners))
            if planned == 0 and d.safety:
                # the person is in the way and no way around exists now: hold, retry from there
                self._count("holds")
                g = self._gripper_now(t_start)
                traj = Trajectory(t=d.t_in, id=f"stop-{next(self._ids)}", kind="stop", goal_cell=d.goal_cell,
                                  times=np.array([t_start, t_start + 0.5]), q=np.stack([q_start, q_start]),
                                  gripper=np.array([g, g]), stage="hold")
                self.active = Action(d.kind, d.goal_cell, traj, d.stages, "", [], [], since)
                self._sent.append(traj.id)
                self._retry_t = d.t_in
                return [Output(self._status(d.t_in, d.kind, d.goal_cell, None, traj.id, "",
                                            f"hold: person in the path; {blocked_note}"), traj, available, wall)]
            if planned == 0:
                self._count("blocked")
                if d.prefix is not None and self.active is not None:
                    # the running motion goes on as it is; it becomes this action's first part
                    act = self.active
                    self.active = Action(d.kind, d.goal_cell, act.trajectory, d.stages, act.planner,
                                         act.stages, act.ends, act.since)
                    if d.kind == "definitive":
                        self._definitive_pending = False
                    if d.kind == "return":
                        self._return_pending = False
                if d.kind == "predictive":
                    return [Output(self._status(d.t_in, "idle" if self.active is None else self.active.kind,
                                                d.goal_cell, d.p_hat, note=f"blocked {blocked_note}"),
                                   available_t=available, planning_wall_s=wall)]
                # the arm keeps doing what it did; tick retries the action every retry_s
                self._retry_t = d.t_in
                return [Output(self._status(d.t_in, d.kind, d.goal_cell, d.p_hat, note=f"blocked {blocked_note}"),
                               available_t=available, planning_wall_s=wall)]
            times, qs, gs = self._concat(t_start, seg_t, seg_q, seg_g, d.prefix)
            stages = (list(d.prefix[3]) if d.prefix is not None else []) + d.stages[:planned]
            ends = (list(d.prefix[4]) if d.prefix is not None else []) + list(t_start + np.cumsum([st[-1] for st in seg_t]))
            if self.cfg.latency_charge == "wall" and wall > self.cfg.start_latency_s and d.prefix is None \
                    and (self.active is None or self.active.end_t <= t_start) and not np.any(v_start):
                shift = wall - self.cfg.start_latency_s  # at rest: start when the plan exists
                times, ends = times + shift, [e + shift for e in ends]
                since += shift
            traj = Trajectory(t=d.t_in, id=f"{d.kind}-{next(self._ids)}", kind=d.kind, goal_cell=d.goal_cell,
                              times=times, q=qs, gripper=gs, stage=self._stage_name(d, planned))
            self.active = Action(d.kind, d.goal_cell, traj, d.stages[planned:], planner, stages, ends, since)
            self._sent.append(traj.id)
            if d.kind == "definitive":
                self._definitive_pending = False
            if d.kind == "return":
                self._return_pending = False
            if d.kind == "predictive":
                self._candidate = (None, 0)
            self._count(f"sent_{d.kind}")
            note = d.note + (f"; blocked {blocked_note}" if blocked_note else "")
            status = self._status(d.t_in, d.kind, d.goal_cell, d.p_hat, traj.id, planner, note)
            return [Output(status, traj, available, wall)]

    @staticmethod
    def _stage_name(d: _Decision, planned: int) -> str:
        return "+".join(s.name for s in d.stages[:planned]) or "hold"

    @staticmethod
    def _concat(t_start, seg_t, seg_q, seg_g, prefix):
        times, qs, gs = [], [], []
        t = t_start
        if prefix is not None:
            times.append(prefix[0]), qs.append(prefix[1]), gs.append(prefix[2])
        for k, (st, sq, sg) in enumerate(zip(seg_t, seg_q, seg_g)):
            skip = 1 if (times or k > 0) else 0  # the first waypoint repeats the previous end
            times.append(t + st[skip:]), qs.append(sq[skip:]), gs.append(sg[skip:])
            t = t + st[-1]
        return np.concatenate(times), np.concatenate(qs), np.concatenate(gs)

    def _prefix(self, t_from: float):
        """The running trajectory from t_from to its end (its state at t_from first)."""
        act = self.active
        if act is None:
            q, _ = self._state_at(t_from)
            return np.array([t_from]), q[None], np.array([self._gripper_now(t_from)]), [], []
        tr = act.trajectory
        kept = [(s, e) for s, e in zip(act.stages, act.ends) if e > t_from]
        stages, ends = [s for s, _ in kept], [e for _, e in kept]
        if t_from >= tr.times[-1]:
            return np.array([t_from]), tr.q[-1:].copy(), tr.gripper[-1:].copy(), stages, ends
        q, _ = sample(tr.times, tr.q, t_from)
        keep = tr.times > t_from
        g = self._gripper_now(t_from)
        return (np.concatenate([[t_from], tr.times[keep]]), np.concatenate([q[None], tr.q[keep]]),
                np.concatenate([[g], tr.gripper[keep]]), stages, ends)

    def _state_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Where the arm will be at sim time t: on the running trajectory (which `_reconcile` checks
        the simulator executes), else from the measured state (q, dq)."""
        act = self.active
        if act is not None:
            tr = act.trajectory
            q, v = sample(tr.times, tr.q, t)
            r = self.robot
            if r is None or r.stopped_reason is None:
                return q, v
        r = self.robot
        if r is None:
            return arm.READY_Q.copy(), np.zeros(7)
        q, dq = np.asarray(r.q, float).copy(), np.asarray(r.dq, float)
        if np.abs(dq).max() < MOVING_SPEED:
            return q, np.zeros(7)
        # moving (e.g. still on a trajectory the simulator kept after rejecting ours): extrapolate
        v = np.clip(dq, -self.cfg.velocity_scale * arm.MAX_VELOCITY, self.cfg.velocity_scale * arm.MAX_VELOCITY)
        q = np.clip(q + v * float(np.clip(t - r.t, 0.0, 0.2)), arm.LOWER, arm.UPPER)
        return q, v

    def _gripper_now(self, t: float) -> float:
        """The commanded opening at sim time t (a waypoint's command applies from its time on)."""
        if self.active is not None:
            tr = self.active.trajectory
            k = max(0, int(np.searchsorted(tr.times, t, side="right")) - 1)
            return float(tr.gripper[k])
        return float(self.robot.gripper) if self.robot is not None else 1.0

    def _person_blocks(self, act: Action, t_from: float) -> bool:
        """Whether the rest of the running trajectory comes closer to the person (latest skeleton)
        than half the safety margin. A path that starts closer already may not get closer still, so
        a person who reached towards the robot does not cause a replanning storm."""
        tr = act.trajectory
        keep = tr.times > t_from
        if not keep.any():
            return False
        q0, _ = sample(tr.times, tr.q, t_from)
        path = np.concatenate([q0[None], tr.q[keep]])
        world = World(table_z=-1e3).with_obstacles(
            *human_obstacles(self.skeleton, 0.5 * self.cfg.human_margin))
        c = world.clearance(densify(path, 0.02))
        return bool(c.min() < min(0.0, c[0] - VALID_CLEARANCE))

    def _goals_at(self, cell, pos) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Traversal, pre-grasp and grasp joint goals at the detected cube, seeded from the cell's cache."""
        names = ("traverse", "pregrasp", "grasp")
        seeds = np.stack([self.goals.goal(n, cell) for n in names])
        targets = np.stack([self.goals.tcp_target(n, float(pos[0]), float(pos[1])) for n in names])
        q, e = solve_ik(targets, top_down_rotation(self.goals.yaw), seeds, nominal=seeds, iters=20)
        return tuple(np.where((e < 1e-3)[:, None], q, seeds))

    def _bin_goal(self) -> np.ndarray:
        if self._bin_q is None:
            x, y, z = self.cfg.bin_pos
            q, e = solve_ik(np.array([[x, y, z]]), top_down_rotation(self.goals.yaw), arm.READY_Q[None],
                            nominal=arm.READY_Q[None])
            if e[0] > 1e-3:
                log.warning("bin position %s is not reachable top-down (error %.3f)", self.cfg.bin_pos, e[0])
            self._bin_q = q[0]
        return self._bin_q

    def _within_tolerance(self, a, b) -> bool:
        return abs(a[0] - b[0]) <= self.cfg.tol_x_cells and abs(a[1] - b[1]) <= self.cfg.tol_y_cells

    def _status(self, t, action, goal_cell=None, p_hat=None, trajectory_id=None, planner="", note="") -> PlannerStatus:
        return PlannerStatus(t=t, mode=self.mode, action=action, goal_cell=goal_cell, p_hat=p_hat,
                             trajectory_id=trajectory_id, planner=planner, note=note)

    def _count(self, name: str) -> None:
        self.counters[name] = self.counters.get(name, 0) + 1

    def keepalive(self, t: float) -> list[Output]:
        """The current status while an action runs (it also feeds the simulator's watchdog)."""
        with self.lock:
            act = self.active
            if act is None or t > act.end_t:
                return []
            return [Output(self._status(t, act.kind, act.goal_cell, None, act.trajectory.id, act.planner, "running"),
                           available_t=t)]

    def snapshot(self) -> dict:
        with self.lock:
            return {"mode": self.mode, "action": None if self.active is None else self.active.kind,
                    "halted": self.halted,
                    "goal_cell": None if self.active is None else self.active.goal_cell,
                    "policy_counters": dict(self.counters)}


class PolicyThreads:
    """Algorithms 1 and 2 as two threads around one `ActionManager` (the service's runtime).

    The heatmap thread handles only the newest heatmap (older ones are counted as skipped); the
    detection thread handles detections in order and ticks the sequencing every ``tick_s`` of wall
    time with the newest robot state's sim time; while an action runs it re-publishes the status
    every ``planner.status_period_s`` (wall), which also keeps the simulator's watchdog fed.
    """

    def __init__(self, manager: ActionManager, publish: Callable[[Output], None], tick_s: float = 0.02) -> None:
        self.manager = manager
        self.status_period_s = manager.cfg.status_period_s
        self._last_status = -np.inf
        self.publish = publish
        self.tick_s = tick_s
        self._heatmap: Heatmap | None = None
        self._heatmap_cv = threading.Condition()
        self._detections: queue.Queue[ObjectDetection | ModeRequest | TrialEvent] = queue.Queue(maxsize=100)
        self._stop = threading.Event()
        self.skipped_heatmaps = 0
        self._threads = [threading.Thread(target=self._predictive_loop, name="planner-predictive", daemon=True),
                         threading.Thread(target=self._definitive_loop, name="planner-definitive", daemon=True)]

    def start(self) -> None:
        for th in self._threads:
            th.start()

    def stop(self) -> None:
        self._stop.set()
        with self._heatmap_cv:
            self._heatmap_cv.notify_all()
        for th in self._threads:
            th.join(timeout=5.0)

    def put_heatmap(self, msg: Heatmap) -> None:
        with self._heatmap_cv:
            if self._heatmap is not None:
                self.skipped_heatmaps += 1
            self._heatmap = msg
            self._heatmap_cv.notify()

    def put_mode(self, msg: ModeRequest) -> None:
        """A mode switch, applied in order with the detections on the definitive thread."""
        self._detections.put(msg)

    def put_event(self, msg: TrialEvent) -> None:
        """A trial event the manager acts on (`ActionManager.EVENTS`), in order with the detections."""
        if msg.event in ActionManager.EVENTS:
            try:
                self._detections.put(msg, timeout=1.0)  # not to be lost: a reset must reach the manager
            except queue.Full:
                self.manager._count("events_dropped")

    def put_detection(self, msg: ObjectDetection) -> None:
        try:
            self._detections.put_nowait(msg)
        except queue.Full:
            self.manager._count("detections_dropped")

    def _emit(self, outs: list[Output]) -> None:
        for out in outs:
            try:
                self.publish(out)
            except Exception:
                log.exception("publishing a planner output failed")

    def _predictive_loop(self) -> None:
        while not self._stop.is_set():
            with self._heatmap_cv:
                while self._heatmap is None and not self._stop.is_set():
                    self._heatmap_cv.wait(0.5)
                msg, self._heatmap = self._heatmap, None
            if msg is None:
                continue
            try:
                self._emit(self.manager.on_heatmap(msg))
            except Exception:
                log.exception("predictive step failed")

    def _definitive_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._detections.get(timeout=self.tick_s)
            except queue.Empty:
                msg = None
            try:
                if isinstance(msg, ModeRequest):
                    self._emit(self.manager.set_mode(msg.mode, msg.t))
                elif isinstance(msg, TrialEvent):
                    self._emit(self.manager.on_trial_event(msg))
                elif msg is not None:
                    self._emit(self.manager.on_detection(msg))
                robot = self.manager.robot
                if robot is not None:
                    outs = self.manager.tick(robot.t)
                    if not outs and time.monotonic() - self._last_status >= self.status_period_s:
                        outs = self.manager.keepalive(robot.t)
                    if outs:
                        self._last_status = time.monotonic()
                    self._emit(outs)
            except Exception:
                log.exception("definitive step failed")
