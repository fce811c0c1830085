"""Plan-and-commit: turn a `Decision` into a trajectory and make it the active action.

A decision is planned outside the manager's lock (the other thread keeps deciding meanwhile) and
committed only if no newer decision or drop superseded it (its ``gen`` is still the newest). A new
trajectory starts ``start_latency_s`` after its input, from where the arm will be then: on the
running trajectory (position and velocity, so a preemption is C1), at the end of a kept prefix, or
from the measured state. Each planned path is timed within the speed preset (timing.py), from the
velocity it starts at. What it commits:
- every stage planned: the trajectory (after the prefix, if any);
- a stage blocked (goal in collision, no path): the stages before it, the rest stays
  ``remaining`` for sequencing to retry; none planned: the running motion goes on, or, for a
  safety replan (person in the path), a ``kind="stop"`` hold where the arm will be.
"""
from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from services.planner.actions import Action, Decision, Output, Prefix, Stage
from services.planner.collision import VALID_CLEARANCE
from services.planner.motion import Motion, MotionPlanner, build_world, sample
from services.planner.ssm import SeparationGuard
from services.planner.state import PolicyState
from services.planner.timing import Timing
from shared.contract.messages import Trajectory
from shared.runtime.config import Settings
from shared.workcell import arm
from shared.workcell.arm import Limits
from shared.workcell.trajectory import JointCurve

log = logging.getLogger("handover.planner.commit")

MOVING_SPEED = 0.05  # rad/s: a measured joint speed below this is noise at rest (planned from rest)
DWELL_WAYPOINTS = 5
MIN_DWELL_S = 0.02  # s: a dwell whose command went out early (`Stage.lead_s`) still settles this long


@dataclass
class _Planned:
    """What the stages of a decision came to (times relative to the start)."""

    seg_t: list[np.ndarray] = field(default_factory=list)
    seg_q: list[np.ndarray] = field(default_factory=list)
    seg_g: list[np.ndarray] = field(default_factory=list)
    seg_dq: list[np.ndarray] = field(default_factory=list)
    planners: set[str] = field(default_factory=set)
    blocked_note: str = ""

    @property
    def count(self) -> int:
        return len(self.seg_t)


class Committer:
    """Decides (reserves a generation), plans and commits; knows where the arm is and will be."""

    def __init__(self, state: PolicyState, settings: Settings, motion: MotionPlanner,
                 clock: Callable[[], float], lock: threading.RLock, guard: SeparationGuard) -> None:
        self.s = state
        self.guard = guard
        self.cfg = settings.planner
        self.table_z = settings.grid.table_z
        self.motion = motion
        self.clock = clock
        self.lock = lock
        self.limits = planning_limits(settings)
        self.timing = Timing(self.limits)

    def decide(self, kind, goal_cell, stages, t_in, p_hat, note, prefix: Prefix | None = None) -> Decision:
        """A new decision (lock held): it supersedes any being planned."""
        s = self.s
        s.gen += 1
        s.busy = kind
        s.pending_goal = goal_cell if kind == "predictive" else None
        return Decision(kind, goal_cell, list(stages), t_in, p_hat, prefix, s.gen, note)

    def execute(self, d: Decision) -> list[Output]:
        """Plan a decision and commit it (the caller holds no lock)."""
        try:
            return self._plan_and_commit(d)
        except Exception:
            with self.lock:
                if d.gen == self.s.gen:  # never leave the manager busy forever
                    self.s.busy = None
                    self.s.pending_goal = None
                    self.s.retry_t = d.t_in
                self.s.count("planning_errors")
            log.exception("planning %s failed", d.kind)
            return [Output(self.s.status(d.t_in, d.kind, d.goal_cell, d.p_hat, note="planning error"),
                           available_t=d.t_in)]

    def _plan_and_commit(self, d: Decision) -> list[Output]:
        with self.lock:
            if d.prefix is not None:
                t_start = float(d.prefix.times[-1])
                q_start, v_start = d.prefix.q[-1], d.prefix.dq[-1]
                gripper = float(d.prefix.gripper[-1])
            else:
                t_start = d.t_in + self.cfg.start_latency_s
                q_start, v_start = self.state_at(t_start)
                gripper = self.gripper_now(t_start)
            world_full, world_free = self._worlds(d.t_in)
            clear = self.guard.check(d.t_in, resume=False)
        wall0 = self.clock()
        plan = self._plan(d.stages, q_start, v_start, gripper, world_full, world_free, d.safety, clear)
        wall = self.clock() - wall0 + d.decided_wall_s
        with self.lock:
            return self._commit(d, plan, t_start, q_start, v_start, wall)

    def _plan(self, stages: list[Stage], q, v, gripper: float, world_full, world_free,
              from_rest_ok: bool = False, clear=None) -> _Planned:
        """Plan the stages one after the other until one is blocked; each motion is timed on its own
        (from rest to rest after the first), or with ``blend_stages`` consecutive motions as one.
        ``clear``: the safety layer's separation check (ssm.py) for the stages that keep clear."""
        plan = _Planned()
        chain: list[tuple] = []  # planned paths not timed yet: (path, nominal, gripper from, to, world)
        for stage in stages:
            if stage.keep_clear and clear is not None and not clear(stage.goal):
                plan.blocked_note = f"{stage.name}: the person within the safety layer's S_p at rest"
                break
            if stage.dwell_s > 0:
                v = self._time(plan, chain, v, from_rest_ok)
                if v is None:
                    break
                dwell = stage.dwell_s
                if stage.lead_s > 0 and plan.count:
                    dwell = max(MIN_DWELL_S, dwell - self._lead(plan, stage))
                    gripper = float(plan.seg_g[-1][-1])
                plan.seg_t.append(np.linspace(0.0, dwell, DWELL_WAYPOINTS))
                plan.seg_q.append(np.repeat(q[None], DWELL_WAYPOINTS, axis=0))
                plan.seg_g.append(np.linspace(gripper, stage.gripper, DWELL_WAYPOINTS))
                plan.seg_dq.append(np.zeros((DWELL_WAYPOINTS, 7)))
                gripper = stage.gripper
                continue
            world = None  # where a motion from the arm's velocity may take another way (`_time`): not kept, not a line
            if stage.path is not None:  # the rest of a motion already planned (and checked) from here
                m = Motion(stage.path, stage.path_times, True, "kept", 0.0)
            else:
                world = world_free if stage.ignore_target else world_full
                if not chain and not plan.count and not world.is_valid(q):
                    world = world_free  # stopped at the target (a grasp cut short): leave it as from a grasp
                v_in = None if chain else v
                m = self.motion.plan_line(world, q, stage.goal, v_in, fallback=stage.line == "preferred") \
                    if stage.line else self.motion.plan(world, q, stage.goal, v_in)
            if not m.collision_free:
                plan.blocked_note = f"{stage.name}: {m.note}"
                break
            if m.planner != "kept":
                plan.planners.add(m.planner)
            chain.append((m.path, m.duration, gripper, stage.gripper, None if stage.line else world))
            gripper = stage.gripper
            q = m.path[-1]
            if not self.cfg.blend_stages:
                v = self._time(plan, chain, v, from_rest_ok)
                if v is None:
                    break
        if chain and self._time(plan, chain, v, from_rest_ok) is None:
            pass  # its stages are left out: blocked
        return plan

    @staticmethod
    def _lead(plan: _Planned, stage: Stage) -> float:
        """Send the dwell's gripper command ``stage.lead_s`` before the motion planned last ends
        (from its first waypoint that late; grasp.py): how long before its end that is."""
        times, g = plan.seg_t[-1], plan.seg_g[-1]
        k = int(np.searchsorted(times, times[-1] - stage.lead_s - 1e-9))
        g[k:] = stage.gripper
        return float(times[-1] - times[k])

    def _time(self, plan: _Planned, chain: list, v, from_rest_ok: bool = False) -> np.ndarray | None:
        """Time the planned paths in ``chain`` (one motion, or a blended chain) from velocity v into
        ``plan``; empties the chain; returns the velocity after it (rest), or None when it cannot
        start from the arm's velocity: then its stages count as blocked (the running motion goes on
        and the action is retried; a motion timed from rest while the arm moves would leave the
        executor a blend it can only fit slowly, off the plan), unless ``from_rest_ok`` (a replan
        around the person: better off the plan than on the person). Before that, a first motion may
        take ruckig's way from the arm's velocity to its goal instead (`Timing.takeover`: where toppra
        cannot brake along the planned path in time) when that way is collision-free."""
        if not chain:
            return v
        timed = self.timing.parameterise_chain([c[0] for c in chain], v) if len(chain) > 1 else None
        if timed is None or timed[0].fallback:
            if timed is not None:
                self.s.count("blend_unblended")  # not from the arm's velocity as one chain: one by one
            # a kept path's "nominal" is its own times (as it runs now: feasible from this velocity)
            timed = [self.timing.parameterise(path, v if k == 0 else None,
                                              *((None, nominal) if isinstance(nominal, np.ndarray) else (nominal,)))
                     for k, (path, nominal, *_) in enumerate(chain)]
        path, world = chain[0][0], chain[0][4]
        if timed[0].fallback and world is not None and v is not None and np.any(v):
            tk = self.timing.takeover(path[0], v, path[-1])
            if tk is not None and world.path_valid(tk.q, self.motion.stomp_cfg.check_resolution):
                self.s.count("timing_takeover")
                timed[0] = tk
        if timed[0].fallback and from_rest_ok:
            self.s.count("timing_from_rest")
        elif timed[0].fallback:
            self.s.count("timing_blocked")
            plan.blocked_note = "timing: no parameterisation from the arm's velocity"
            chain.clear()
            return None
        for tm, (_, _, g_from, g_to, _) in zip(timed, chain):
            plan.seg_t.append(tm.times)
            plan.seg_q.append(tm.q)
            plan.seg_dq.append(tm.dq)
            g = np.full(len(tm.q), g_from)
            g[-1] = g_to
            plan.seg_g.append(g)
        chain.clear()
        return np.zeros(7)

    def _commit(self, d: Decision, plan: _Planned, t_start: float, q_start, v_start, wall: float) -> list[Output]:
        s, cfg = self.s, self.cfg
        if d.gen != s.gen:
            s.count("superseded")
            return []  # a newer decision was taken while this one planned
        s.busy = None
        s.pending_goal = None
        charge = max(cfg.start_latency_s, wall) if cfg.latency_charge == "wall" else cfg.start_latency_s
        available = d.t_in + charge
        # the simulator cannot run it before its start, before it is delivered, nor before now
        since = max(t_start, available, s.robot.t if s.robot is not None else -np.inf)
        if plan.count == 0 and d.safety:
            # the person is in the way and no way around exists now: hold, retry from there
            s.count("holds")
            g = self.gripper_now(t_start)
            traj = Trajectory(t=d.t_in, id=s.new_id("stop"), kind="stop", goal_cell=d.goal_cell,
                              times=np.array([t_start, t_start + 0.5]), q=np.stack([q_start, q_start]),
                              gripper=np.array([g, g]), stage="hold", dq=np.zeros((2, 7)))
            s.active = Action(d.kind, d.goal_cell, traj, d.stages, "", [], [], since)
            s.sent.append(traj.id)
            s.retry_t = d.t_in
            return [Output(s.status(d.t_in, d.kind, d.goal_cell, None, traj.id, "",
                                    f"hold: person in the path; {plan.blocked_note}"), traj, available, wall)]
        if plan.count == 0:
            s.count("blocked")
            if d.prefix is not None and s.active is not None:
                # the running motion goes on as it is; it becomes this action's first part
                act = s.active
                s.active = Action(d.kind, d.goal_cell, act.trajectory, d.stages, act.planner,
                                  act.stages, act.ends, act.since)
                s.settle(d.kind)
            if d.kind == "predictive":
                action = s.current_kind()
            else:
                action = d.kind
                s.retry_t = d.t_in  # the arm keeps doing what it did; tick retries every retry_s
            return [Output(s.status(d.t_in, action, d.goal_cell, d.p_hat, note=f"blocked {plan.blocked_note}"),
                           available_t=available, planning_wall_s=wall)]
        times, qs, gs, dqs = self._concat(t_start, plan, d.prefix)
        planned = d.stages[:plan.count]
        stages = (list(d.prefix.stages) if d.prefix is not None else []) + planned
        ends = (list(d.prefix.ends) if d.prefix is not None else []) \
            + list(t_start + np.cumsum([st[-1] for st in plan.seg_t]))
        named_start = t_start  # where the planned stages begin (after the kept prefix)
        if cfg.latency_charge == "wall" and wall > cfg.start_latency_s and d.prefix is None \
                and (s.active is None or s.active.end_t <= t_start) and not np.any(v_start):
            shift = wall - cfg.start_latency_s  # at rest: start when the plan exists
            times, ends = times + shift, [e + shift for e in ends]
            since += shift
            named_start += shift
        traj = Trajectory(t=d.t_in, id=s.new_id(d.kind), kind=d.kind, goal_cell=d.goal_cell,
                          times=times, q=qs, gripper=gs, stage="+".join(st.name for st in planned), dq=dqs,
                          stage_times=np.array([named_start, *ends[-len(planned):]]))
        planner = "+".join(sorted(plan.planners))
        s.active = Action(d.kind, d.goal_cell, traj, d.stages[plan.count:], planner, stages, ends, since)
        s.sent.append(traj.id)
        s.settle(d.kind)
        if d.kind == "predictive":
            s.candidate = (None, 0)
        s.count(f"sent_{d.kind}")
        note = d.note + (f"; blocked {plan.blocked_note}" if plan.blocked_note else "")
        return [Output(s.status(d.t_in, d.kind, d.goal_cell, d.p_hat, traj.id, planner, note), traj, available, wall)]

    @staticmethod
    def _concat(t_start: float, plan: _Planned, prefix: Prefix | None):
        times, qs, gs, dqs = [], [], [], []
        t = t_start
        if prefix is not None:
            times.append(prefix.times), qs.append(prefix.q), gs.append(prefix.gripper), dqs.append(prefix.dq)
        for k, (st, sq, sg, sv) in enumerate(zip(plan.seg_t, plan.seg_q, plan.seg_g, plan.seg_dq)):
            skip = 1 if (times or k > 0) else 0  # the first waypoint repeats the previous end
            times.append(t + st[skip:]), qs.append(sq[skip:]), gs.append(sg[skip:]), dqs.append(sv[skip:])
            t = t + st[-1]
        return np.concatenate(times), np.concatenate(qs), np.concatenate(gs), np.concatenate(dqs)

    def world(self, t: float, ignore_target: bool = False):
        """The collision world at sim time t (lock held): with the cube, or without it (grasp, close
        and lift: the target is in the gripper and the gripper body reaches within a few mm of the
        table as the fingers straddle the cube, so no table margin there either)."""
        person = self.s.person.at(t)
        if not ignore_target:
            cubes = None if self.s.object_pos is None else self.s.object_pos[None]
            return build_world(self.cfg, self.table_z, person, cubes)
        world = build_world(self.cfg, self.table_z, person, None)
        world.table_margin = -VALID_CLEARANCE  # contact-free, without the usual 5 mm
        return world

    def _worlds(self, t: float):
        """Both collision worlds at sim time t (lock held): with the cube, and without it."""
        return self.world(t, False), self.world(t, True)

    def goal_free(self, stage: Stage, t: float) -> bool:
        """Whether ``stage``'s goal is clear as the planner would check it now (lock held): a cheap
        test before a replan (only the world that stage is checked in is built); a stage that keeps
        clear also needs the safety layer's separation there (ssm.py)."""
        return self.world(t, stage.ignore_target).is_valid(stage.goal) \
            and (not stage.keep_clear or self.guard.clear(stage.goal, t, resume=False))

    # ---- where the arm is and will be (lock held) ------------------------------------------------
    def prefix(self, t_from: float) -> Prefix:
        """The running trajectory from t_from to its end (its state at t_from first)."""
        act = self.s.active
        if act is None:
            q, v = self.state_at(t_from)
            return Prefix(np.array([t_from]), q[None], np.array([self.gripper_now(t_from)]), [], [], v[None])
        tr = act.trajectory
        lag = self.s.lag(t_from)  # the robot reaches what is left of its trajectory this much later
        kept = [(st, e + lag) for st, e in zip(act.stages, act.ends) if e + lag > t_from]
        stages, ends = [st for st, _ in kept], [e for _, e in kept]
        if t_from - lag >= tr.times[-1]:
            return Prefix(np.array([t_from]), tr.q[-1:].copy(), tr.gripper[-1:].copy(), stages, ends,
                          np.zeros((1, 7)))
        # the kept waypoints with their velocities: the same cubic pieces as the running curve
        curve = JointCurve.of(tr)
        q, v = curve.eval(t_from - lag)
        keep = tr.times > t_from - lag
        g = self.gripper_now(t_from - lag)
        return Prefix(np.concatenate([[t_from], tr.times[keep] + lag]), np.concatenate([q[None], tr.q[keep]]),
                      np.concatenate([[g], tr.gripper[keep]]), stages, ends,
                      np.concatenate([v[None], curve.v[keep]]))

    def state_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Where the arm will be at sim time t: on the running trajectory (which reconcile checks the
        simulator executes), else from the measured state (q, dq)."""
        act, r = self.s.active, self.s.robot
        if act is not None:
            tr = act.trajectory
            q, v = sample(tr, t - self.s.lag(t))
            if r is None or r.stopped_reason is None:
                return q, v
        if r is None:
            return arm.READY_Q.copy(), np.zeros(7)
        q, dq = np.asarray(r.q, float).copy(), np.asarray(r.dq, float)
        if np.abs(dq).max() < MOVING_SPEED:
            return q, np.zeros(7)
        # moving (e.g. still on a trajectory the simulator kept after rejecting ours): extrapolate
        v = np.clip(dq, -self.limits.velocity, self.limits.velocity)
        q = np.clip(q + v * float(np.clip(t - r.t, 0.0, 0.2)), arm.LOWER, arm.UPPER)
        return q, v

    def gripper_now(self, t: float) -> float:
        """The commanded opening at sim time t (a waypoint's command applies from its time on)."""
        if self.s.active is not None:
            tr = self.s.active.trajectory
            k = max(0, int(np.searchsorted(tr.times, t, side="right")) - 1)
            return float(tr.gripper[k])
        return float(self.s.robot.gripper) if self.s.robot is not None else 1.0


def planning_limits(settings: Settings) -> Limits:
    """The limits the planner plans within, both modes: the speed preset (``motion.preset``) with its
    velocities times ``planner.velocity_scale``."""
    lim = arm.preset(settings.motion.preset)
    return Limits(lim.name, lim.velocity * settings.planner.velocity_scale, lim.acceleration)
