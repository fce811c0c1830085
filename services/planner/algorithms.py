"""The paper's two algorithms as decisions over the shared state (the caller holds the lock).

- `Predictive` is Algorithm 1 (predictive node): when p_hat > gamma and no object is known, move
  to the traversal pose above argmax(p_bar); a running predictive goal is replaced only if the new
  cell is outside the tolerance (``tol_x_cells`` x ``tol_y_cells``).
- `Definitive` is Algorithm 2 (definitive node): the object is known -> definitive action
  (traversal to the true cell, pre-grasp, grasp, gripper closes, lift). If the running predictive
  goal is within tolerance it is finished and the definitive motion continues from its end (the
  published trajectory is the remainder of the running one followed by the new stages, so nothing
  stops or jumps); otherwise it is preempted from the state the arm will have ``start_latency_s``
  after the detection, with that velocity.

No stop-and-go storms - the hysteresis, all on sim time:
1. the paper's tolerance: a new predictive cell within tol of the running goal changes nothing;
2. persistence: a different cell must be the argmax (with p_hat > gamma) in ``persist``
   consecutive heatmaps before it may preempt;
3. dwell: at least ``dwell_s`` between two predictive trajectories;
4. re-arming: after an object is handled, predictive actions wait until p_hat falls to gamma or
   below, or a heatmap of a new episode arrives (`Heatmap.episode`: intent's own count of the
   activity episodes it observed; the handled episode is the latest heatmap's at the definitive
   decision; while intent gives none, only p_hat re-arms), so the last reach cannot send the arm back;
5. abandoning (sequencing.py): a predictive action that arrived, with no object found and no
   heatmap above gamma for ``predictive_abandon_s``, returns to ready.
Definitive actions bypass 2 and 3: the detected position is the truth.
"""
from __future__ import annotations

import numpy as np

from services.planner.actions import Decision, Stage
from services.planner.commit import Committer
from services.planner.grasp import grasp_gripper
from services.planner.kinematics import GoalCache, solve_ik, tcp_pose
from shared.workcell.geometry import top_down_rotation
from services.planner.state import PolicyState
from shared.contract.messages import Heatmap, ObjectDetection
from shared.runtime.config import GridConfig
from services.planner.config import PlannerConfig


#: the definitive action's waiting pose above the cube while the hand still covers it
HOVER = "hover"
#: lower hovers tried between the pre-grasp and the traversal height
HOVER_LEVELS = 3
#: waiting poses on the straight TCP line from where the arm is to the pre-grasp, as shares of the
#: way: the person's hand withdraws away from the robot, so these are often free while the hand
#: still covers the cube and the hovers above it are not
APPROACH_SHARES = (0.25, 0.5, 0.75)
#: ranking the waiting poses: the time left from one to the pre-grasp counts this much beside the detour
WAIT_REST_WEIGHT = 0.25
#: while a safety layer acts, a definitive action's waiting pose may rise this many `ssm.HOVER_STEP_M`
#: above the waits (0.32 m): over the cube the hand's separation grows fastest upwards
SSM_HOVER_UP_STEPS = 8


def joint_time(velocity: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """The time from a to b of the joint that takes longest at ``velocity`` (rad/s): how waiting poses
    are ranked."""
    return float(np.max(np.abs(np.asarray(b) - a) / velocity))


def within_tolerance(cfg: PlannerConfig, a, b) -> bool:
    return abs(a[0] - b[0]) <= cfg.tol_x_cells and abs(a[1] - b[1]) <= cfg.tol_y_cells


class Predictive:
    """Algorithm 1: a heatmap -> maybe a predictive decision."""

    def __init__(self, state: PolicyState, cfg: PlannerConfig, goals: GoalCache, commit: Committer) -> None:
        self.s, self.cfg, self.goals, self.commit = state, cfg, goals, commit

    def confident(self, msg: Heatmap) -> bool:
        """Whether a heatmap may move the arm: p_hat > gamma (the paper's rule), and with the posterior
        trigger its posterior's mass within tolerance of the cell at least ``posterior_target`` (a map
        without it is not: intent.posterior is off)."""
        if msg.p_hat <= self.cfg.gamma:
            return False
        if self.cfg.trigger == "paper":
            return True
        if msg.p_within is None:
            self.s.count("heatmap_without_posterior")
            return False
        return msg.p_within >= self.cfg.posterior_target

    def on_heatmap(self, msg: Heatmap) -> Decision | None:
        s, cfg = self.s, self.cfg
        confident = self.confident(msg)
        if confident:
            s.last_confident_t = msg.t
        if s.halted:
            return None
        if not s.armed:
            if msg.p_hat <= cfg.gamma or (msg.episode is not None and msg.episode != s.handled_episode):
                s.armed = True
            else:
                return None
        # never while an object is handled: holding it, on the way to the bin or back to ready
        if s.object_pos is not None or s.busy in ("definitive", "return") or s.definitive_pending \
                or s.return_pending or (s.robot is not None and s.robot.holding):
            return None
        if s.active is not None and s.active.kind != "predictive":
            return None
        if not confident:
            s.candidate = (None, 0)
            return None
        if msg.t - s.dropped_t < cfg.retry_s:
            return None  # bounds the rate of replans when the simulator keeps refusing them
        cell = [int(msg.cell[0]), int(msg.cell[1])]
        running = s.active.goal_cell if s.active is not None else None
        if s.busy == "predictive" and s.pending_goal is not None:
            running = s.pending_goal
        if running is not None and within_tolerance(cfg, running, cell):
            s.candidate = (None, 0)
            return None
        # hysteresis: persistence and dwell (module docstring)
        same = s.candidate[0] == cell
        s.candidate = (cell, s.candidate[1] + 1 if same else 1)
        if running is not None and (s.candidate[1] < cfg.persist or msg.t - s.last_predictive_t < cfg.dwell_s):
            return None
        if not self.goals.ok["traverse"][cell[0], cell[1]]:
            s.count("unreachable_cell")
            return None
        stages = [Stage("traversal", self.goal(cell, msg.t), 1.0)]
        d = self.commit.decide("predictive", cell, stages, msg.t, msg.p_hat,
                               "preempt predictive" if running is not None else "predictive")
        s.last_predictive_t = msg.t
        return d

    def goal(self, cell, t: float) -> np.ndarray:
        """The traversal pose of ``cell``; while a safety layer acts, a pose that keeps its separation
        from the person and from their hand put down at the cell (ssm.py)."""
        q = self.goals.goal("traverse", cell)
        x, y = self.goals.grid.cell_center(*cell)
        guard = self.commit.guard
        qp, vel = self.goals.goal("pregrasp", cell), self.commit.limits.velocity
        at = guard.hand_point(x, y)
        # of the poses that keep the separation and the overhead camera's view of the cell, the one
        # with the least way left to the pre-grasp once the cube is seen
        hover = guard.hover(q, t, at, self.commit.world(t), cost=lambda w: joint_time(vel, w, qp), view=at)
        return q if hover is None else hover


class Definitive:
    """Algorithm 2: a detection of a new cube -> the definitive decision."""

    def __init__(self, state: PolicyState, cfg: PlannerConfig, grid: GridConfig, goals: GoalCache,
                 commit: Committer) -> None:
        self.s, self.cfg, self.grid, self.goals, self.commit = state, cfg, grid, goals, commit
        self.gripper = grasp_gripper(cfg)

    def new_object(self, msg: ObjectDetection) -> bool:
        """Whether the detection is a new cube to pick (then it is the object being handled)."""
        s = self.s
        if not msg.detected:
            if s.active is None or s.active.kind == "predictive":
                # gone before its definitive action runs: nothing is left to pick, nor to plan again
                s.object_pos, s.definitive_pending = None, False
            s.handled_pos = None
            return False
        pos = np.asarray(msg.pos, float)
        if msg.event == "detected":
            s.detected_t = max(s.detected_t, msg.t)
        if s.object_pos is not None or s.halted:
            return False  # this object is already being handled, or the robot was stopped
        if msg.t <= max(s.last_grasp_t, s.reset_t) or (msg.event != "detected" and s.detected_t < s.reset_t):
            # seen before the last grasp (or reset), or an update of a track perception began before
            # the reset (its debounce still reports the cube the reset took away): not a new cube
            s.count("stale_detections")
            return False
        if s.handled_pos is not None and msg.event != "detected" \
                and np.linalg.norm(pos[:2] - s.handled_pos[:2]) < 0.03:
            return False  # the cube we already took (a stale update)
        cell = list(msg.cell) if msg.cell is not None else None
        if cell is None or not self.grid.contains(*cell):
            s.count("detection_off_grid")
            return False
        s.object_pos, s.object_cell = pos, cell
        s.pick_tries = 0
        s.armed = False
        s.handled_episode = s.latest_episode
        s.definitive_pending = True
        return True

    def decision(self, t: float) -> Decision:
        """The definitive action for the object being handled, decided at sim time t."""
        pos, cell = self.s.object_pos, self.s.object_cell
        qh, qp, qg, lower = self._goals_at(cell, pos)
        # hover: a waiting pose while the hand still covers the cube (above it, or on the way to the
        # pre-grasp: the traversal's offset kept the cell in the overhead camera's view until the
        # detection; now it only lengthens the way), so the arm approaches as the hand withdraws.
        # Once the pre-grasp pose is free the hover is only a detour: then (now, or when sequencing
        # finds it free) the pre-grasp motion starts from where the arm is
        # pre-shaped as it reaches the pre-grasp pose (grasp.py); the final approach keeps clear: it
        # starts only once the safety layer (if one acts) would let the arm move at its goals (ssm.py)
        g = self.gripper
        pregrasp = Stage("pregrasp", qp, g.approach, keep_clear=True)
        grasp = Stage("grasp", qg, g.approach, ignore_target=True, keep_clear=True, line="only")
        pick = [pregrasp, grasp,
                Stage("close", qg, g.closed, dwell_s=g.close_s, lead_s=g.lead_s, ignore_target=True),
                Stage("lift", qh, 0.0, ignore_target=True, line="preferred")]
        act = self.s.active
        # finish a running predictive motion that goes there, and continue from its end
        continuing = act is not None and act.kind == "predictive" and act.goal_cell is not None \
            and within_tolerance(self.cfg, act.goal_cell, cell) \
            and not act.remaining and act.trajectory.kind != "stop"  # it really goes there
        if not self.commit.goal_free(pregrasp, t) or not self.commit.guard.clear(qg, t, resume=False):
            # the best waiting pose the hand leaves free now: on the way to the pre-grasp, as near it as
            # the hand allows (`_by_way`), so the arm approaches as the hand withdraws
            q_from = act.trajectory.q[-1] if continuing else self.commit.state_at(t + self.cfg.start_latency_s)[0]
            waits = [qh, *lower, *self._approach(q_from, qp)]
            free = [q for q in self._by_way(waits, q_from, qp) if self.commit.goal_free(Stage(HOVER, q, 1.0), t)]
            q_hover = free[0] if free else qh
            # while a safety layer acts: where it lets the arm move at full rate once the hand withdraws,
            # the least way to the pre-grasp of those (up from the waits is allowed: the cube is seen)
            guard = self.commit.guard
            safe = guard.hover(waits, t, guard.hand_point(float(pos[0]), float(pos[1])),
                               self.commit.world(t), cost=self._way_cost(q_from, qp), up_steps=SSM_HOVER_UP_STEPS)
            pick.insert(0, Stage(HOVER, q_hover if safe is None else safe, 1.0))
        if continuing:
            prefix = self.commit.prefix(t + self.cfg.start_latency_s)
            return self.commit.decide("definitive", cell, pick, t, None, "continue from predictive", prefix)
        note = "preempt predictive" if act is not None and act.kind == "predictive" else "definitive"
        return self.commit.decide("definitive", cell, pick, t, None, note)

    def _goals_at(self, cell, pos) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Hover, pre-grasp and grasp joint goals at the detected cube, seeded from the cell's cache,
        and the lower hovers (`HOVER_LEVELS`, lowest first) between the pre-grasp and the hover."""
        names = ("traverse", "pregrasp", "grasp")
        seeds = np.stack([self.goals.goal(n, cell) for n in names])
        targets = np.stack([self.goals.tcp_target(n, float(pos[0]), float(pos[1])) for n in names])
        targets[0, :2] = pos[:2]  # above the cube itself: no traversal offset
        share = np.linspace(0.0, 1.0, HOVER_LEVELS + 2)[1:-1]  # of the way from the pre-grasp up to the hover
        seeds = np.concatenate([seeds, seeds[1] + share[:, None] * (seeds[0] - seeds[1])])
        targets = np.concatenate([targets, targets[1] + share[:, None] * (targets[0] - targets[1])])
        q, e = solve_ik(targets, top_down_rotation(self.goals.yaw), seeds, nominal=seeds, iters=20)
        q = np.where((e < 1e-3)[:, None], q, seeds)
        return q[0], q[1], q[2], q[3:][e[3:] < 1e-3]

    def _approach(self, q_from: np.ndarray, qp: np.ndarray) -> list[np.ndarray]:
        """Top-down poses on the straight TCP line from ``q_from``'s position to the pre-grasp's
        (`APPROACH_SHARES` of the way), IK seeded along the joint-space line between them."""
        if not APPROACH_SHARES:  # none configured (the test compares the waits without them)
            return []
        p0, pg = tcp_pose(q_from)[1], tcp_pose(qp)[1]
        share = np.asarray(APPROACH_SHARES, float)[:, None]
        seeds = q_from + share * (qp - q_from)
        q, e = solve_ik(p0 + share * (pg - p0), top_down_rotation(self.goals.yaw), seeds, nominal=seeds, iters=20)
        return list(q[e < 1e-3])

    def _by_way(self, waits: list[np.ndarray], q_from: np.ndarray, qp: np.ndarray) -> list[np.ndarray]:
        """The waiting poses best first: the least detour from ``q_from`` to the pre-grasp ``qp``
        through them, then the nearest the pre-grasp (each in time at the preset's speed, of the
        joint that takes longest: the arm keeps moving towards the pre-grasp until the hand clears
        it, and what is left then is the shortest)."""
        key = [*map(self._way_cost(q_from, qp), waits)]
        return [waits[k] for k in np.argsort(key, kind="stable")]

    def _way_cost(self, q_from: np.ndarray, qp: np.ndarray):
        """`_by_way`'s key: a waiting pose -> the time from ``q_from`` through it, the rest weighted."""
        vel = self.commit.limits.velocity
        return lambda w: joint_time(vel, q_from, w) + (1.0 + WAIT_REST_WEIGHT) * joint_time(vel, w, qp)
