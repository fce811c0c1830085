"""Sequencing the rest of an action on each tick (the caller holds the lock).

Once the definitive trajectory has run, the return action (to the bin, gripper opens, back to
ready), or, when the pick ended without the cube in the gripper (a missed grasp), the pick again
(gripper reopened first, at most ``pick_retries`` times); a definitive action or return left
pending (blocked first stage, dropped trajectory) is decided again; stages blocked by the person (goal in collision) are retried; the rest of the
running motion is checked against the person's latest keypoints (person.py) and replanned around the person when they
moved into it (a ``stop`` trajectory holds the arm where it is when no way around exists; the
action resumes from there); a predictive motion nothing came of returns to ready (not while the
person's hand is down on its cell, up to ``predictive_hold_s``). Each of these
happens at most every ``retry_s`` of sim time, except that a definitive action waiting (at or on
its way to the hover) for the hand to clear its next goal checks that goal on every tick. While a
safety layer acts (ssm.py), the final approach also waits for the layer's separation at its goals,
and a predictive goal the person came within that separation of is moved to one that keeps it.
"""
from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from services.planner.actions import Action, Decision, Output, Stage
from services.planner.algorithms import HOVER, Definitive, Predictive, within_tolerance
from services.planner.collision import VALID_CLEARANCE, World, densify, human_obstacles
from services.planner.commit import MIN_DWELL_S, Committer
from services.planner.kinematics import GoalCache, solve_ik
from shared.workcell.geometry import top_down_rotation
from services.planner.motion import sample
from services.planner.state import PolicyState
from services.planner.config import PlannerConfig
from shared.workcell import arm

log = logging.getLogger("handover.planner.sequencing")


#: stages a definitive action only approaches its cube by: a blocked stage after them may cut them short
APPROACH = (HOVER, "traversal")
#: a perceived palm this low over the table (m, its centre) is down on a cell: putting a cube there
HAND_DOWN_M = 0.12


def ready_stage() -> Stage:
    return Stage("ready", arm.READY_Q, 1.0)


class Sequencer:
    def __init__(self, state: PolicyState, cfg: PlannerConfig, goals: GoalCache, commit: Committer,
                 predictive: Predictive, definitive: Definitive) -> None:
        self.s, self.cfg, self.goals, self.commit = state, cfg, goals, commit
        self.predictive, self.definitive = predictive, definitive
        self._bin_q: np.ndarray | None = None

    def next(self, t: float, outs: list[Output]) -> Decision | None:
        """The next decision of the running sequence at sim time t, if one falls due; a status that
        needs no planning is appended to ``outs``."""
        s = self.s
        if s.busy is not None or s.halted:
            return None
        act = s.active
        if act is not None and not act.remaining and t >= s.active_end() and act.kind == "return":
            s.active = None
            s.handled_pos, s.object_pos = s.object_pos, None
            outs.append(s.idle(t, "at ready"))
            return None
        if self._waiting_for_the_hand(act, t):
            # the definitive action waits (at or on its way to the hover) for the person to clear its
            # next goal: that goal is checked on every tick (one pose: cheap), and once it is free the
            # rest starts from where the arm will be (its velocity, as any preemption), not after the
            # detour through the hover
            rest = act.remaining
            if rest[0].name == HOVER and len(rest) > 1 and self._free(rest[1:], t):
                rest = rest[1:]  # the pre-grasp is free already: no need to wait at the hover
            elif not self._free(rest, t):
                return None
            s.retry_t = t
            return self.commit.decide(act.kind, act.goal_cell, rest, t, None, "retry blocked stage")
        if t - s.retry_t < self.cfg.retry_s:
            return None
        if s.definitive_pending and (act is None or act.kind == "predictive"):
            s.retry_t = t
            return self.definitive.decision(t)  # its first stage was blocked (or it was dropped): again
        if act is None:
            if not s.return_pending:
                return None
            s.retry_t = t
            return self.return_decision(t)  # its trajectory was dropped: again, from the measured state
        if act.remaining:
            s.retry_t = t
            if act.trajectory.kind == "stop":
                # after a hold the executor decelerated to rest wherever that took the arm: start from there
                return self.commit.decide(act.kind, act.goal_cell, act.remaining, t, None, "retry blocked stage")
            t_from = t + self.cfg.start_latency_s
            unfinished = [st for st, e in zip(act.stages, act.ends) if e > t_from]
            if self.cfg.blend_stages and t < act.end_t and not any(st.dwell_s > 0 for st in unfinished):
                # blended: once the blocked stage is free, the running stage and the rest become one
                # motion from where the arm will be (no stop at the end of the running stage)
                if not self.commit.goal_free(act.remaining[0], t):
                    return None
                # the running stage keeps its path (its rest, from where the arm will be)
                tr = act.trajectory
                q_from, _ = sample(tr, t_from)
                end = act.ends[act.stages.index(unfinished[0])]
                keep = (tr.times > t_from) & (tr.times <= end + 1e-9)
                running = replace(unfinished[0], path=np.concatenate([q_from[None], tr.q[keep]]),
                                  path_times=np.concatenate([[0.0], tr.times[keep] - t_from]))
                return self.commit.decide(act.kind, act.goal_cell, [running, *unfinished[1:], *act.remaining], t,
                                          None, "retry blocked stage (blended)")
            prefix = self.commit.prefix(t_from)
            return self.commit.decide(act.kind, act.goal_cell, act.remaining, t, None, "retry blocked stage", prefix)
        if act.kind == "predictive" and (goal := self._rehover(act, t)) is not None:
            # the person came within the safety layer's separation of the predictive goal: wait elsewhere
            s.retry_t = t
            s.count("ssm_rehover")
            return self.commit.decide("predictive", act.goal_cell, [Stage("traversal", goal, 1.0)], t, None,
                                      "ssm: the person near the predictive goal")
        if t < s.active_end():  # the robot may run late (robot_sim's safety layer): its end, not the plan's
            return self._around_person(act, t)
        if act.kind == "definitive":
            s.retry_t = t
            if s.robot is not None and not s.robot.holding and s.object_pos is not None \
                    and s.pick_tries < self.cfg.pick_retries:
                return self._pick_again(t)
            return self.return_decision(t)
        if act.kind == "predictive":
            # a prediction nothing came of (no object, the heatmap lost confidence): back to ready,
            # where the robot waits for the next placement, instead of hovering forever; but not while
            # the hand is down on the predicted cell, the cube not yet let go (a still hand is quiet in
            # intent, whose rest gate withholds p_hat)
            wait = self.cfg.predictive_hold_s if self._hand_down_at(act.goal_cell, t) else self.cfg.predictive_abandon_s
            if t - max(s.last_confident_t, s.active_end()) < wait or s.object_pos is not None:
                return None
            s.retry_t = t
            s.count("predictions_abandoned")
            return self.return_decision(t)
        return None

    def _free(self, stages: list[Stage], t: float) -> bool:
        """Whether the first stage's goal is free and every later one that keeps clear (the rest of the
        final approach) has the safety layer's separation (ssm.py)."""
        return self.commit.goal_free(stages[0], t) \
            and all(self.commit.guard.clear(st.goal, t, resume=False) for st in stages[1:] if st.keep_clear)

    def _hand_down_at(self, cell, t: float) -> bool:
        """Whether the perceived palm is low over the table within tolerance of ``cell``."""
        palm = self.s.person.at(t).get("palm")
        if palm is None or cell is None or palm[2] > self.goals.grid.table_z + HAND_DOWN_M:
            return False
        at = self.goals.grid.cell_of(float(palm[0]), float(palm[1]))
        return at is not None and within_tolerance(self.cfg, cell, at)

    def _rehover(self, act: Action, t: float) -> np.ndarray | None:
        """While a safety layer acts and the person came within its separation (S_p at rest + the
        resume margin) of the predictive goal: a new goal that keeps it (ssm.py), if there is another."""
        if act.trajectory.kind == "stop" or act.remaining or self.commit.guard.clear(act.trajectory.q[-1], t):
            return None
        goal = self.predictive.goal(act.goal_cell, t)
        return goal if np.abs(goal - act.trajectory.q[-1]).max() > 1e-3 else None

    def _waiting_for_the_hand(self, act: Action | None, t: float) -> bool:
        """Whether a definitive action has a blocked stage and runs nothing but its approach
        (the hover, a predictive traversal it continued) from when a new motion would start."""
        if act is None or act.kind != "definitive" or not act.remaining or act.trajectory.kind == "stop":
            return False
        t_from = t + self.cfg.start_latency_s
        return all(st.name in APPROACH for st, e in zip(act.stages, act.ends) if e > t_from)

    def _around_person(self, act: Action, t: float) -> Decision | None:
        """A replan of the unfinished stages when the person moved into the rest of the running motion."""
        person = self.s.person.at(t)
        if act.trajectory.kind == "stop" or not person:
            return None
        self.s.retry_t = t
        t_from = t + self.cfg.start_latency_s
        if not self._person_blocks(act, t_from, person):
            return None
        self.s.count("person_in_path")
        unfinished = [st for st, e in zip(act.stages, act.ends) if e > t_from] + act.remaining
        d = self.commit.decide(act.kind, act.goal_cell, unfinished, t, None, "replan: person in the path")
        d.safety = True
        return d

    def _pick_again(self, t: float) -> Decision:
        """The pick of the object being handled once more, from where the arm is, the gripper
        reopened to its pre-shape first (opening during the descent, the fingers could land on the cube)."""
        s = self.s
        s.pick_tries += 1
        s.count("pick_retries")
        log.warning("the pick ended without the cube (try %d of %d): picking again", s.pick_tries, self.cfg.pick_retries)
        d = self.definitive.decision(t)
        opening = self.definitive.gripper.approach
        q, _ = self.commit.state_at(t + self.cfg.start_latency_s)
        way = abs(opening - self.commit.gripper_now(t)) * arm.GRIPPER_MAX_OPENING
        d.stages.insert(0, Stage("reopen", q, opening, dwell_s=max(way / arm.GRIPPER_SPEED, MIN_DWELL_S)))
        d.note = "pick again: the last one ended without the cube"
        return d

    def return_decision(self, t: float) -> Decision:
        """To the bin (when the cube is in the gripper), drop it, back to ready."""
        holding = self.s.robot.holding if self.s.robot is not None else True
        stages = [ready_stage()]
        if holding:
            stages = [Stage("bin", self._bin_goal(), 0.0), Stage("drop", self._bin_goal(), 1.0,
                                                                  dwell_s=self.cfg.drop_s)] + stages
        return self.commit.decide("return", None, stages, t, None, "return" if holding else "return (not holding)")

    def _person_blocks(self, act: Action, t_from: float, person: dict[str, np.ndarray]) -> bool:
        """Whether the rest of the running trajectory comes closer to the person (known keypoints)
        than half the safety margin. A path that starts closer already may not get closer still, so
        a person who reached towards the robot does not cause a replanning storm."""
        tr = act.trajectory
        keep = tr.times > t_from
        if not keep.any():
            return False
        q0, _ = sample(tr, t_from)
        path = np.concatenate([q0[None], tr.q[keep]])
        world = World(table_z=-1e3).with_obstacles(*human_obstacles(person, 0.5 * self.cfg.human_margin))
        c = world.clearance(densify(path, 0.02))
        return bool(c.min() < min(0.0, c[0] - VALID_CLEARANCE))

    def _bin_goal(self) -> np.ndarray:
        if self._bin_q is None:
            x, y, z = self.cfg.bin_pos
            q, e = solve_ik(np.array([[x, y, z]]), top_down_rotation(self.goals.yaw), arm.READY_Q[None],
                            nominal=arm.READY_Q[None])
            if e[0] > 1e-3:
                log.warning("bin position %s is not reachable top-down (error %.3f)", self.cfg.bin_pos, e[0])
            self._bin_q = q[0]
        return self._bin_q
