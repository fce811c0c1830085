"""The simulated participant: a kinematic upper body whose pose is a pure function of sim time.

A participant is a seed plus a `PersonStyle` (person_style.py: body sizes, handedness, rest style,
reach profile, gaze habits); `Person.plan` draws a placement (placement.py) and `Person.pose(t)`
evaluates it; with no plan, or between placements, the hand rests in its style's pose with drift and
fidgets (rest.py). The motion model (sources: README.md, "The simulated person"):

- reach: minimum-jerk, x(tau) = x0 + (xf - x0)(10 tau^3 - 15 tau^4 + 6 tau^5) (Flash & Hogan 1985),
  with a vertical lift arc and a lateral deviation of drawn size; time is warped, for the "minjerk"
  profile tau -> tau + a tau (1 - tau) with a = ``approach_skew`` (the speed peaks a little before
  mid-reach, the final approach is slower, Jeannerod 1984), for "skewed" tau -> 1 - (1 - tau)^k
  with k = ``skew_power`` (peak at ~30-40 % of the reach); a hand rising from below the table
  (lap) lifts first and a withdrawal down to it drops last; the segments of a placement (a change
  of target, a hesitation's two halves, the withdrawal) are superposed on the rest palm;
- the gaze jumps between the plan's fixations; the head turns with it but only partially
  (``head_yaw_gain`` of the horizontal gaze angle, 0.3-0.9: low gains move mostly the eyes; a
  small part of the downward angle, Kim, Reed & Martin 2010); it moves with a minimum-jerk profile
  over 0.25-0.4 s starting at the fixation, plus a small slow jitter;
- the cube stays hidden under the hand until release;
- the torso leans (from its baseline ``lean_deg``) just enough for the arm (``upper_arm`` +
  ``forearm``) to reach the palm; the elbow comes from two-link inverse kinematics with the elbow
  pointing down and out.

Handedness: a left-hander is the mirror image of a right-hander about their sagittal plane; the
active arm is the placing arm, the other rests on the table (``sign`` = +1 right, -1 left).
Frames: world = robot base frame; the person sits at +x facing -x, so their right is world +y.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from shared.workcell import markers
from shared.runtime.config import GridConfig
from shared.contract.messages import HumanSkeleton
from shared.workcell.geometry import yaw_pitch_quat

from services.robot_sim.person_model import CUBE_IN_HAND
from services.robot_sim.person_style import PersonStyle
from services.robot_sim.placement import Fixation, PlacementPlan, draw_plan
from services.robot_sim.profiles import min_jerk
from services.robot_sim.rest import REST_PALM_BEYOND_GRID, RestMotion, rest_palm
from services.robot_sim.world import Layout

FORWARD = np.array([-1.0, 0.0, 0.0])
UP = np.array([0.0, 0.0, 1.0])
RIGHT = np.array([0.0, 1.0, 0.0])  # the person's right (they face -x)
REACH_FRACTION = 0.96  # the torso leans so the palm is never farther than this share of the arm
__all__ = ["Person", "PersonPose", "PersonStyle", "PlacementPlan", "REST_PALM_BEYOND_GRID"]


@dataclass
class PersonPose:
    palm: np.ndarray
    elbow: np.ndarray
    shoulder: np.ndarray
    head_pos: np.ndarray
    head_quat: np.ndarray  # w x y z, +x = head normal
    hip: np.ndarray
    spine_dir: np.ndarray
    hand_yaw: float
    holding: bool
    rest_shoulder: np.ndarray
    rest_elbow: np.ndarray
    rest_palm: np.ndarray
    gaze_point: np.ndarray
    phase: str  # "rest" | "reach" | "place" | "withdraw"

    def skeleton(self, t: float, side: str, placement_id: int | None = None) -> HumanSkeleton:
        """The `sim/human/skeleton` message of this pose at sim time t."""
        return HumanSkeleton(t=t, palm=self.palm, elbow=self.elbow, shoulder=self.shoulder, head_pos=self.head_pos,
                             head_quat=self.head_quat, holding=bool(self.holding), side=side,
                             placement_id=placement_id)


class Person:
    """One participant in one seat; `plan` a placement, then read `pose(t)`."""

    def __init__(self, grid: GridConfig, layout: Layout, participant_seed: int = 0,
                 style: PersonStyle | None = None) -> None:
        self.grid = grid
        self.layout = layout
        self.participant_seed = participant_seed
        self.style = style or PersonStyle.draw(participant_seed)
        s = self.style
        self.sign = 1.0 if s.side == "right" else -1.0
        self.reach = REACH_FRACTION * (s.upper_arm + s.forearm)
        self.hip = np.array([layout.seat_x + s.seat_dx, grid.y_center + s.seat_dy,
                             layout.table_z - s.hip_below_table])
        self.palm_z_place = layout.table_z + markers.CUBE_SIZE / 2 + 0.0005 - CUBE_IN_HAND[2]
        self.rest_palm = rest_palm(s, grid, layout, self.hip, self.palm_z_place, self.sign)
        self.rest_motion = RestMotion(s, participant_seed, self.sign, self.rest_palm, layout.table_z)
        # the other hand lies on the table, beyond the grid like the placing hand at rest
        far_edge = grid.x0 + grid.n * grid.cell
        self.idle_palm = np.array([max(self.hip[0] - 0.17, far_edge + REST_PALM_BEYOND_GRID),
                                   self.hip[1] - self.sign * (s.shoulder_half_width - 0.02), self.palm_z_place])
        self.rest_gaze = np.array([self.hip[0] - 0.45, self.hip[1], layout.table_z])
        self.plan_: PlacementPlan | None = None
        self._noise_phase = np.random.default_rng([participant_seed, 7]).uniform(0, 2 * np.pi, 4)

    # ---- planning ---------------------------------------------------------------------------
    def cell_point(self, cell: tuple[int, int]) -> np.ndarray:
        x, y = self.grid.cell_center(*cell)
        return np.array([x, y, self.layout.table_z])

    def plan(self, cell: tuple[int, int], t_now: float, placement_seed: int = 0,
             force: dict[str, Any] | None = None) -> PlacementPlan:
        """Draw one placement into ``cell`` starting at sim time ``t_now`` (see `placement.draw_plan`)."""
        plan = draw_plan(self, cell, t_now, placement_seed, force)
        self.plan_ = plan
        self._head_keys = self._head_schedule(plan)
        return plan

    def clear(self) -> None:
        self.plan_ = None

    # ---- head -------------------------------------------------------------------------------
    def _head_angles_for(self, point: np.ndarray, head_pos: np.ndarray) -> tuple[float, float]:
        """Head yaw (world) and pitch (down +) that partially follow the gaze to ``point``."""
        s = self.style
        d = np.asarray(point) - head_pos
        gaze_yaw = math.atan2(d[1], d[0])
        rel = (gaze_yaw - math.pi + math.pi) % (2 * math.pi) - math.pi  # relative to facing -x
        gaze_pitch = math.atan2(-d[2], math.hypot(d[0], d[1]))
        return (math.pi + s.head_yaw_gain * rel,
                math.radians(s.head_pitch_bias_deg) + s.head_pitch_gain * gaze_pitch)

    def _head_schedule(self, plan: PlacementPlan | None) -> list[tuple[float, np.ndarray, np.ndarray]]:
        """(t_k, start angles, goal angles) of each head movement, computed from a nominal head position."""
        head_nominal = self.hip + (self.style.spine + self.style.neck) * UP
        fixes = plan.fixations if plan else [Fixation(0.0, tuple(self.rest_gaze), "rest")]
        if plan:
            fixes = fixes + [Fixation(plan.t_release + 0.2, tuple(self.rest_gaze), "rest")]
        keys: list[tuple[float, np.ndarray, np.ndarray]] = []
        cur = np.array(self._head_angles_for(self.rest_gaze, head_nominal))
        for f in fixes:
            goal = np.array(self._head_angles_for(np.array(f.point), head_nominal))
            if keys:
                cur = self._head_eval(keys, f.t)
            keys.append((f.t, cur.copy(), goal))
        return keys

    def _head_eval(self, keys, t: float) -> np.ndarray:
        k = None
        for i, (tk, _, _) in enumerate(keys):
            if tk <= t:
                k = i
        if k is None:
            return keys[0][1].copy()
        tk, a, b = keys[k]
        return a + (b - a) * min_jerk((t - tk) / self.style.head_move_s)

    def head_angles(self, t: float) -> np.ndarray:
        if self.plan_ is None:
            if not hasattr(self, "_rest_keys"):
                self._rest_keys = self._head_schedule(None)
            base = self._rest_keys[0][1]
        else:
            base = self._head_eval(self._head_keys, t)
        amp = math.radians(self.style.head_noise_deg)
        ph = self._noise_phase
        jitter = amp * np.array([0.6 * math.sin(2.1 * t + ph[0]) + 0.4 * math.sin(3.7 * t + ph[1]),
                                 0.6 * math.sin(1.7 * t + ph[2]) + 0.4 * math.sin(2.9 * t + ph[3])])
        return base + jitter

    def gaze_point(self, t: float) -> np.ndarray:
        if self.plan_ is None:
            return self.rest_gaze.copy()
        point = self.rest_gaze
        for f in self.plan_.fixations:
            if f.t <= t:
                point = np.array(f.point)
        if t >= self.plan_.t_release + 0.2:
            point = self.rest_gaze
        return np.array(point, dtype=float)

    # ---- hand -------------------------------------------------------------------------------
    def palm_at(self, t: float) -> np.ndarray:
        """Palm position at ``t``: the rest palm plus superposed reach segments, lift arc and rest motion."""
        plan = self.plan_
        p = self.rest_palm + self.rest_motion.offset(t, plan)
        if plan is None:
            return p
        st = self.style
        lift = 0.0
        for (tb, dur, disp) in plan.segments:
            tau = (t - tb) / dur
            if tau <= 0:
                continue
            if tau < 1.0 and tb < plan.t_release:  # reaches (not the withdrawal) end slowly
                tau = warp(st, tau)
            s = float(min_jerk(tau))
            # rising from below the table (lap) lifts first; going down to it drops last
            s_z = s if abs(disp[2]) < 0.03 else float(min_jerk(tau / 0.6 if disp[2] > 0 else (tau - 0.4) / 0.6))
            p = p + s * disp + (s_z - s) * np.array([0.0, 0.0, disp[2]])
            if tau < 1.0:
                horiz = math.hypot(disp[0], disp[1])
                # capped so the sideways speeds never make a second speed peak on short reaches
                lift += min(st.arc, 0.15 * horiz) * math.sin(math.pi * s)
                # lateral deviation (only on the first reach segment), mirrored for a left-hander
                if tb == plan.segments[0][0] and horiz > 1e-6:
                    lat = np.array([-disp[1], disp[0], 0.0]) / horiz
                    dev = float(np.clip(plan.path_dev, -0.1 * horiz, 0.1 * horiz))
                    p = p + self.sign * dev * math.sin(math.pi * s) * lat
        p[2] += lift
        return p

    def phase(self, t: float) -> str:
        plan = self.plan_
        if plan is None or t < plan.t_start or t >= plan.t_done:
            return "rest"
        if t < plan.t_arrive:
            return "reach"
        if t < plan.t_release:
            return "place"
        return "withdraw"

    def holding(self, t: float) -> bool:
        plan = self.plan_
        return plan is not None and t < plan.t_release

    # ---- the body ---------------------------------------------------------------------------
    def _shoulders(self, palm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(active shoulder, other shoulder, spine unit vector): lean just enough to reach ``palm``."""
        d = palm[:2] - self.hip[:2]
        n = np.linalg.norm(d)
        dirn = np.array([d[0] / n, d[1] / n, 0.0]) if n > 1e-6 else FORWARD
        st = self.style
        base_lean = math.radians(st.lean_deg)
        spine_len, half = st.spine, st.shoulder_half_width

        def shoulder(lean):
            spine = math.cos(lean) * UP + math.sin(lean) * dirn
            centre = self.hip + spine_len * spine
            return centre + self.sign * half * RIGHT, centre - self.sign * half * RIGHT, spine

        s_act, s_oth, spine = shoulder(base_lean)
        if np.linalg.norm(palm - s_act) > self.reach:
            # closed form: |P - spine u(lean)| = reach with u = cos(lean) up + sin(lean) dirn and
            # P = palm - hip - lateral offset, i.e. A cos(lean) + B sin(lean) = C
            P = palm - self.hip - self.sign * half * RIGHT
            A, B = float(P[2]), float(P @ dirn)
            C = (float(P @ P) + spine_len ** 2 - self.reach ** 2) / (2 * spine_len)
            R = math.hypot(A, B)
            lean = math.atan2(B, A) - math.acos(max(-1.0, min(1.0, C / R)))
            s_act, s_oth, spine = shoulder(min(max(lean, base_lean), math.radians(70.0)))
        return s_act, s_oth, spine

    def _elbow(self, shoulder: np.ndarray, palm: np.ndarray, sign: float) -> np.ndarray:
        upper, fore = self.style.upper_arm, self.style.forearm
        v = palm - shoulder
        d = float(np.linalg.norm(v))
        d = min(max(d, 1e-6), upper + fore - 1e-4)
        u = v / max(np.linalg.norm(v), 1e-9)
        cos_a = (upper ** 2 + d ** 2 - fore ** 2) / (2 * upper * d)
        a = math.acos(max(-1.0, min(1.0, cos_a)))
        pole = np.array([0.0, 0.6 * sign, -1.0])  # elbow down and out
        w = pole - np.dot(pole, u) * u
        w /= max(np.linalg.norm(w), 1e-9)
        return shoulder + upper * (math.cos(a) * u + math.sin(a) * w)

    def pose(self, t: float) -> PersonPose:
        palm = self.palm_at(t)
        s_act, s_oth, spine = self._shoulders(palm)
        elbow = self._elbow(s_act, palm, self.sign)
        rest_elbow = self._elbow(s_oth, self.idle_palm, -self.sign)
        head_pos = self.hip + self.style.spine * spine + self.style.neck * UP
        yaw, pitch = self.head_angles(t)
        fore = palm - elbow
        hand_yaw = math.atan2(fore[1], fore[0])
        return PersonPose(
            palm=palm, elbow=elbow, shoulder=s_act, head_pos=head_pos,
            head_quat=yaw_pitch_quat(float(yaw), float(pitch)), hip=self.hip.copy(), spine_dir=spine,
            hand_yaw=hand_yaw, holding=self.holding(t), rest_shoulder=s_oth, rest_elbow=rest_elbow,
            rest_palm=self.idle_palm.copy(), gaze_point=self.gaze_point(t), phase=self.phase(t))

    def poses(self, t0: float, t1: float, hz: float = 30.0) -> list[tuple[float, PersonPose]]:
        """(t, pose) at ``hz`` from ``t0`` to ``t1`` (a placement's frames, e.g. for training data)."""
        n = int(math.floor((t1 - t0) * hz + 1e-9)) + 1
        return [(t0 + k / hz, self.pose(t0 + k / hz)) for k in range(n)]

    def cube_pose_in_hand(self, t: float) -> tuple[np.ndarray, float]:
        """Centre and yaw of the held cube (it keeps its put-down yaw while carried)."""
        palm = self.palm_at(t)
        yaw = self.plan_.cube_yaw if self.plan_ else 0.0
        return palm + CUBE_IN_HAND, yaw



def warp(style: PersonStyle, tau: float) -> float:
    """The reach profile's time warp of tau in [0, 1) (see the module docstring)."""
    if style.profile == "skewed":
        return 1.0 - (1.0 - tau) ** style.skew_power
    a = style.approach_skew
    return tau + a * tau * (1.0 - tau)
