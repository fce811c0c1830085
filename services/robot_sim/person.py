"""The simulated participant: a kinematic upper body that places a cube on a table cell.

A participant is a seed plus a `PersonStyle` drawn from documented distributions (`PersonStyle.draw`);
each placement is drawn from the style and a placement seed (`Person.plan`), so the same
(participant seed, placement seed, cell, start time) always gives the same motion. Everything is a
pure function of sim time: `Person.pose(t)`.

The motion model, grounded in the facts of DESIGN.md:

- reach: minimum-jerk in the horizontal plane, x(tau) = x0 + (xf - x0)(10 tau^3 - 15 tau^4 + 6 tau^5)
  (Flash & Hogan 1985), with a vertical lift arc of drawn height; reach durations 0.8-1.5 s; time is
  warped, tau -> tau + a tau (1 - tau) with a = ``approach_skew``, so the speed peaks a little before
  mid-reach and the final approach is slower (Jeannerod 1984);
- change of target (a fraction of placements): the reach starts towards a decoy cell and a second
  minimum-jerk displacement towards the true cell is superposed mid-reach (Flash & Henis 1991);
- hesitation (a fraction of placements): the reach stops at a via point, pauses, then goes on;
- gaze leads the hand: the fixation on the target starts ``lead`` seconds before the hand arrives
  (Land, Mennie & Rusted 1999: ~0.56 s), lead ~ N(0.6, 0.15) clipped to [0.3, 1.0] s; in a fraction
  of placements a brief distractor fixation on another cell comes first;
- the head turns with the gaze but only partially: ~69 % of the horizontal gaze angle and a small
  part of the downward angle (Kim, Reed & Martin 2010); it moves with a minimum-jerk profile over
  0.25-0.4 s starting at the fixation, plus a small slow jitter;
- the cube stays hidden under the hand until release; it is put down inside the cell with a small
  scatter, released after a short dwell, and the hand withdraws to rest;
- the torso leans towards the hand just enough for the arm (0.30 m + 0.33 m) to reach it; the elbow
  comes from two-link inverse kinematics with the elbow pointing down and out.

Frames: world = robot base frame; the person sits at +x facing -x, so their right is world +y.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np

from shared.workcell import markers
from shared.runtime.config import GridConfig
from shared.contract.messages import HumanSkeleton

from .person_model import CUBE_IN_HAND, FOREARM, UPPER_ARM
from .world import Layout

FORWARD = np.array([-1.0, 0.0, 0.0])
UP = np.array([0.0, 0.0, 1.0])
RIGHT = np.array([0.0, 1.0, 0.0])  # the person's right (they face -x)
HIP_BELOW_TABLE = 0.20
REST_PALM_BEYOND_GRID = 0.19  # m: the resting palm's least distance beyond the grid's far edge
SPINE = 0.50  # hip to the shoulder line
NECK = 0.24  # shoulder line to the head centre
SHOULDER_HALF_WIDTH = 0.18
REACH = 0.96 * (UPPER_ARM + FOREARM)  # the torso leans so the palm is never farther than this


def min_jerk(tau: np.ndarray | float) -> np.ndarray | float:
    tau = np.clip(tau, 0.0, 1.0)
    return tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)


def min_jerk_vel(tau: np.ndarray | float) -> np.ndarray | float:
    """d/dtau of `min_jerk` (multiply by 1/T for a time derivative)."""
    tau = np.clip(tau, 0.0, 1.0)
    return 30 * tau ** 2 * (1 - tau) ** 2


@dataclass(frozen=True)
class PersonStyle:
    """One participant's style. `draw` documents each distribution."""

    side: str = "right"  # P(right) = 0.9 (about 10 % of adults are left-handed)
    reach_s: float = 1.1  # N(1.1, 0.15) clipped [0.8, 1.5] s: table placements take 0.8-1.5 s
    reach_sd: float = 0.06  # placement-to-placement variation of reach_s (similar speed across trials)
    arc: float = 0.08  # lift of the hand above the straight line, U(0.04, 0.12) m
    lead: float = 0.6  # gaze lead, N(0.6, 0.15) clipped [0.3, 1.0] s (Land et al. 1999)
    lead_sd: float = 0.05  # placement-to-placement variation of the lead (re-clipped to [0.3, 1.0])
    head_yaw_gain: float = 0.69  # N(0.69, 0.06) clipped [0.5, 0.85] (Kim et al. 2010)
    head_pitch_gain: float = 0.25  # N(0.25, 0.08) clipped [0.05, 0.45]: the head follows little downward
    head_pitch_bias_deg: float = 8.0  # U(0, 15): resting downward tilt of the head
    head_move_s: float = 0.32  # U(0.25, 0.40) s: head movement duration
    head_noise_deg: float = 1.5  # U(0.5, 3) deg: slow head jitter amplitude
    seat_dx: float = 0.0  # N(0, 0.03) m: seat offset along x (away from the table is +)
    seat_dy: float = 0.0  # N(0, 0.06) m: seat offset along y
    scatter: float = 0.012  # U(0.005, 0.02) m: sd of the put-down point around the cell centre
    path_noise: float = 0.015  # U(0.005, 0.03) m: sd of the lateral via-point deviation of a reach
    dwell_s: float = 0.25  # U(0.15, 0.35) s: hand rests on the cube before letting go
    withdraw_s: float = 0.9  # N(0.9, 0.1) clipped [0.6, 1.3] s
    p_hesitate: float = 0.12  # U(0.05, 0.20): fraction of placements with a mid-reach pause
    p_change: float = 0.10  # U(0.05, 0.15): fraction of placements with a change of target
    p_distract: float = 0.20  # U(0.10, 0.30): fraction with a distractor fixation before the target
    approach_skew: float = 0.2  # U(0.1, 0.3): time warp that lengthens the final approach (Jeannerod 1984)

    @classmethod
    def draw(cls, seed: int) -> "PersonStyle":
        rng = np.random.default_rng([seed, 0x5E1F])
        u = rng.uniform
        return cls(
            side="right" if u() < 0.9 else "left",
            reach_s=float(np.clip(rng.normal(1.1, 0.15), 0.8, 1.5)),
            arc=float(u(0.04, 0.12)),
            lead=float(np.clip(rng.normal(0.6, 0.15), 0.3, 1.0)),
            head_yaw_gain=float(np.clip(rng.normal(0.69, 0.06), 0.5, 0.85)),
            head_pitch_gain=float(np.clip(rng.normal(0.25, 0.08), 0.05, 0.45)),
            head_pitch_bias_deg=float(u(0.0, 15.0)),
            head_move_s=float(u(0.25, 0.40)),
            head_noise_deg=float(u(0.5, 3.0)),
            seat_dx=float(rng.normal(0.0, 0.03)),
            seat_dy=float(rng.normal(0.0, 0.06)),
            scatter=float(u(0.005, 0.02)),
            path_noise=float(u(0.005, 0.03)),
            dwell_s=float(u(0.15, 0.35)),
            withdraw_s=float(np.clip(rng.normal(0.9, 0.1), 0.6, 1.3)),
            p_hesitate=float(u(0.05, 0.20)),
            p_change=float(u(0.05, 0.15)),
            p_distract=float(u(0.10, 0.30)),
            approach_skew=float(u(0.1, 0.3)),
        )

    def with_overrides(self, overrides: dict[str, Any]) -> "PersonStyle":
        """A copy with some fields replaced; unknown names or wrong types raise ValueError."""
        names = {f.name: f for f in fields(self)}
        clean: dict[str, Any] = {}
        for k, v in overrides.items():
            if k not in names:
                raise ValueError(f"unknown style field {k!r}")
            if k == "side":
                if v not in ("right", "left"):
                    raise ValueError("style.side must be 'right' or 'left'")
                clean[k] = v
            else:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ValueError(f"style.{k} must be a finite number")
                clean[k] = float(v)
                if k.startswith("p_") and not 0.0 <= v <= 1.0:
                    raise ValueError(f"style.{k} is a probability")
                if k in ("reach_s", "withdraw_s", "lead", "head_move_s") and v <= 0:
                    raise ValueError(f"style.{k} must be positive")
        return replace(self, **clean)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Fixation:
    t: float  # when the gaze lands on ``point``
    point: tuple[float, float, float]
    kind: str  # "rest" | "distractor" | "decoy" | "target"


@dataclass
class PlacementPlan:
    """Everything drawn for one placement (sim times are absolute)."""

    cell: tuple[int, int]
    t_request: float
    t_start: float  # t0: the hand starts moving
    t_arrive: float  # the cube touches the table
    t_release: float
    t_done: float  # the hand is back at rest
    lead: float  # drawn gaze lead: the target fixation starts at t_arrive - lead
    target: np.ndarray  # palm position at put-down
    cube_pos: np.ndarray  # where the cube is put down (centre)
    cube_yaw: float
    hesitation: tuple[float, float] | None = None  # (start, duration) of the pause
    decoy_cell: tuple[int, int] | None = None
    t_switch: float | None = None
    fixations: list[Fixation] = field(default_factory=list)
    # reach segments: list of (t_begin, duration, displacement xyz) superposed on the rest point
    segments: list[tuple[float, float, np.ndarray]] = field(default_factory=list)
    path_dev: float = 0.0  # lateral deviation (m) of the first reach segment at mid-reach

    def summary(self) -> dict[str, Any]:
        return {
            "cell": list(self.cell), "t_start": self.t_start, "t_arrive": self.t_arrive,
            "t_release": self.t_release, "t_done": self.t_done, "lead": self.lead,
            "cube_pos": [float(v) for v in self.cube_pos], "hesitation": self.hesitation is not None,
            "decoy_cell": list(self.decoy_cell) if self.decoy_cell else None,
            "t_target_fixation": next((f.t for f in self.fixations if f.kind == "target"), None),
        }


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


def _yaw_pitch_quat(yaw: float, pitch: float) -> np.ndarray:
    """Quaternion of Rz(yaw) Ry(pitch): +x maps to (cos p cos y, cos p sin y, -sin p)."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    return np.array([cy * cp, -sy * sp, cy * sp, sy * cp])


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
        self.hip = np.array([layout.seat_x + s.seat_dx, grid.y_center + s.seat_dy,
                             layout.table_z - HIP_BELOW_TABLE])
        self.palm_z_place = layout.table_z + markers.CUBE_SIZE / 2 + 0.0005 - CUBE_IN_HAND[2]
        # the placing hand rests close to the body, its fingers (which point towards the grid) well
        # beyond the far edge: nearer, the robot's gripper could not reach the far row's cells with
        # its safety margin around the hand (a person sitting close tucks the hand in further)
        far_edge = grid.x0 + grid.n * grid.cell
        self.rest_palm = np.array([max(self.hip[0] - 0.13, far_edge + REST_PALM_BEYOND_GRID),
                                   self.hip[1] + self.sign * 0.16, self.palm_z_place + 0.01])
        self.idle_palm = np.array([self.hip[0] - 0.17, self.hip[1] - self.sign * 0.16, self.palm_z_place])
        self.rest_gaze = np.array([self.hip[0] - 0.45, self.hip[1], layout.table_z])
        self.plan_: PlacementPlan | None = None
        self._noise_phase = np.random.default_rng([participant_seed, 7]).uniform(0, 2 * np.pi, 4)

    # ---- planning ---------------------------------------------------------------------------
    def cell_point(self, cell: tuple[int, int]) -> np.ndarray:
        x, y = self.grid.cell_center(*cell)
        return np.array([x, y, self.layout.table_z])

    def plan(self, cell: tuple[int, int], t_now: float, placement_seed: int = 0,
             force: dict[str, Any] | None = None) -> PlacementPlan:
        """Draw one placement into ``cell`` starting at sim time ``t_now``.

        ``force`` may fix the random choices for tests: ``hesitate`` / ``change`` / ``distract``
        (bools), ``decoy_cell``.
        """
        if not self.grid.contains(*cell):
            raise ValueError(f"cell {list(cell)} is outside the {self.grid.n}x{self.grid.m} grid")
        force = force or {}
        s = self.style
        rng = np.random.default_rng([self.participant_seed, placement_seed, cell[0], cell[1], 0xCE11])
        reach_s = float(np.clip(rng.normal(s.reach_s, s.reach_sd), 0.8, 1.5))
        lead = float(np.clip(rng.normal(s.lead, s.lead_sd), 0.3, 1.0))
        margin = 0.5 * self.grid.cell - 0.5 * markers.CUBE_SIZE * math.sqrt(2) - 0.003
        off = np.clip(rng.normal(0.0, s.scatter, 2), -margin, margin)
        cube_yaw = float(np.clip(rng.normal(0.0, math.radians(8.0)), -0.35, 0.35))
        hesitate = bool(force.get("hesitate", rng.uniform() < s.p_hesitate))
        change = bool(force.get("change", rng.uniform() < s.p_change))
        distract = bool(force.get("distract", rng.uniform() < s.p_distract))
        if change and hesitate:  # one irregularity per placement; a forced one wins
            if "hesitate" in force and "change" not in force:
                change = False
            else:
                hesitate = False
        start_delay = float(rng.uniform(0.2, 0.5))
        centre = self.cell_point(cell)
        cube_pos = centre + np.array([off[0], off[1], markers.CUBE_SIZE / 2 + 0.0005])
        target = cube_pos - CUBE_IN_HAND
        p0 = self.rest_palm
        t0 = t_now + start_delay
        segments: list[tuple[float, float, np.ndarray]] = []
        hes = None
        decoy_cell = None
        t_switch = None
        fix: list[Fixation] = []
        if change:
            decoy_cell = force.get("decoy_cell") or self._decoy(cell, rng)
            decoy = self.cell_point(decoy_cell) + (target - centre)
            t_switch_rel = float(rng.uniform(0.35, 0.55)) * reach_s
            second = float(rng.uniform(0.6, 0.8)) * reach_s
            segments.append((t0, reach_s, decoy - p0))
            segments.append((t0 + t_switch_rel, second, target - decoy))
            t_arrive = max(t0 + reach_s, t0 + t_switch_rel + second)
            t_switch = t0 + t_switch_rel
        elif hesitate:
            f = float(rng.uniform(0.4, 0.6))
            via = p0 + f * (target - p0)
            via[2] = max(via[2], p0[2]) + s.arc * 0.8
            d1 = reach_s * float(rng.uniform(0.5, 0.6))
            pause = float(rng.uniform(0.2, 0.5))
            d2 = reach_s * float(rng.uniform(0.55, 0.7))
            segments.append((t0, d1, via - p0))
            segments.append((t0 + d1 + pause, d2, target - via))
            hes = (t0 + d1, pause)
            t_arrive = t0 + d1 + pause + d2
        else:
            segments.append((t0, reach_s, target - p0))
            t_arrive = t0 + reach_s
        # gaze: the target fixation starts `lead` before arrival; it may not precede the request
        t_fix = t_arrive - lead
        if t_fix < t_now + 0.05:  # a long lead: start the whole placement later
            shift = t_now + 0.05 - t_fix
            t0 += shift
            t_arrive += shift
            t_fix += shift
            segments = [(a + shift, d, v) for a, d, v in segments]
            if hes:
                hes = (hes[0] + shift, hes[1])
            if t_switch is not None:
                t_switch += shift
        fix.append(Fixation(t_now, tuple(self.rest_gaze), "rest"))
        if distract:
            other = self._decoy(cell, rng)
            t_d = max(t_now + 0.02, t_fix - float(rng.uniform(0.25, 0.45)))
            if t_d < t_fix - 0.1:
                fix.append(Fixation(t_d, tuple(self.cell_point(other)), "distractor"))
        if change:
            t_decoy = max(t_now + 0.02, min(t0 + reach_s - lead, t_switch - 0.15))
            fix = [f for f in fix if f.t < t_decoy]
            fix.append(Fixation(t_decoy, tuple(self.cell_point(decoy_cell)), "decoy"))
            t_fix = max(t_decoy + 0.1, t_switch - 0.1)
            lead = t_arrive - t_fix
        fix = [f for f in fix if f.t < t_fix]
        fix.append(Fixation(t_fix, tuple(centre), "target"))
        t_release = t_arrive + s.dwell_s
        withdraw_s = s.withdraw_s
        segments.append((t_release, withdraw_s, p0 - target))
        plan = PlacementPlan(
            cell=(int(cell[0]), int(cell[1])), t_request=t_now, t_start=t0, t_arrive=t_arrive,
            t_release=t_release, t_done=t_release + withdraw_s, lead=lead, target=target,
            cube_pos=cube_pos, cube_yaw=cube_yaw, hesitation=hes, decoy_cell=decoy_cell,
            t_switch=t_switch, fixations=fix, segments=segments,
            path_dev=float(rng.normal(0.0, s.path_noise)))  # people do not move on rulers
        self.plan_ = plan
        self._head_keys = self._head_schedule(plan)
        return plan

    def _decoy(self, cell: tuple[int, int], rng: np.random.Generator) -> tuple[int, int]:
        for _ in range(50):
            i = int(rng.integers(0, self.grid.n))
            j = int(rng.integers(0, self.grid.m))
            if abs(i - cell[0]) + abs(j - cell[1]) >= 2:
                return (i, j)
        return ((cell[0] + 1) % self.grid.n, (cell[1] + 2) % self.grid.m)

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
        head_nominal = self.hip + SPINE * UP + NECK * UP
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
        """Palm position at ``t``: superposed minimum-jerk segments plus the lift arc."""
        plan = self.plan_
        if plan is None:
            return self.rest_palm.copy()
        p = self.rest_palm.copy()
        lift = 0.0
        withdraw_start = plan.t_release
        for (tb, dur, disp) in plan.segments:
            tau = (t - tb) / dur
            if tau <= 0:
                continue
            if tau < 1.0 and tb < withdraw_start:  # reaches (not the withdrawal) end slowly
                a = self.style.approach_skew
                tau = tau + a * tau * (1.0 - tau)
            s = float(min_jerk(tau))
            p = p + s * disp
            if tau < 1.0:
                horiz = math.hypot(disp[0], disp[1])
                # capped so the sideways speeds never make a second speed peak on short reaches
                lift += min(self.style.arc, 0.15 * horiz) * math.sin(math.pi * s)
                # lateral deviation (only on the first reach segment)
                if tb == plan.segments[0][0] and horiz > 1e-6:
                    lat = np.array([-disp[1], disp[0], 0.0]) / horiz
                    dev = float(np.clip(plan.path_dev, -0.1 * horiz, 0.1 * horiz))
                    p = p + dev * math.sin(math.pi * s) * lat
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
        base_lean = math.radians(8.0)

        def shoulder(lean):
            spine = math.cos(lean) * UP + math.sin(lean) * dirn
            centre = self.hip + SPINE * spine
            return centre + self.sign * SHOULDER_HALF_WIDTH * RIGHT, centre - self.sign * SHOULDER_HALF_WIDTH * RIGHT, spine

        s_act, s_oth, spine = shoulder(base_lean)
        if np.linalg.norm(palm - s_act) > REACH:
            # closed form: |P - SPINE u(lean)| = REACH with u = cos(lean) up + sin(lean) dirn and
            # P = palm - hip - lateral offset, i.e. A cos(lean) + B sin(lean) = C
            P = palm - self.hip - self.sign * SHOULDER_HALF_WIDTH * RIGHT
            A, B = float(P[2]), float(P @ dirn)
            C = (float(P @ P) + SPINE ** 2 - REACH ** 2) / (2 * SPINE)
            R = math.hypot(A, B)
            lean = math.atan2(B, A) - math.acos(max(-1.0, min(1.0, C / R)))
            s_act, s_oth, spine = shoulder(min(max(lean, base_lean), math.radians(70.0)))
        return s_act, s_oth, spine

    def _elbow(self, shoulder: np.ndarray, palm: np.ndarray, sign: float) -> np.ndarray:
        v = palm - shoulder
        d = float(np.linalg.norm(v))
        d = min(max(d, 1e-6), UPPER_ARM + FOREARM - 1e-4)
        u = v / max(np.linalg.norm(v), 1e-9)
        cos_a = (UPPER_ARM ** 2 + d ** 2 - FOREARM ** 2) / (2 * UPPER_ARM * d)
        a = math.acos(max(-1.0, min(1.0, cos_a)))
        pole = np.array([0.0, 0.6 * sign, -1.0])  # elbow down and out
        w = pole - np.dot(pole, u) * u
        w /= max(np.linalg.norm(w), 1e-9)
        return shoulder + UPPER_ARM * (math.cos(a) * u + math.sin(a) * w)

    def pose(self, t: float) -> PersonPose:
        palm = self.palm_at(t)
        s_act, s_oth, spine = self._shoulders(palm)
        elbow = self._elbow(s_act, palm, self.sign)
        rest_elbow = self._elbow(s_oth, self.idle_palm, -self.sign)
        head_pos = self.hip + SPINE * spine + NECK * UP
        yaw, pitch = self.head_angles(t)
        fore = palm - elbow
        hand_yaw = math.atan2(fore[1], fore[0])
        return PersonPose(
            palm=palm, elbow=elbow, shoulder=s_act, head_pos=head_pos,
            head_quat=_yaw_pitch_quat(float(yaw), float(pitch)), hip=self.hip.copy(), spine_dir=spine,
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


def head_normal(quat: np.ndarray) -> np.ndarray:
    """The head frame's +x axis in the world frame."""
    w, x, y, z = quat
    return np.array([1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w)])
