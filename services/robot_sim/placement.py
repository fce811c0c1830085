"""What one placement is: `PlacementPlan`, drawn from the participant's style and a placement seed.

`draw_plan` draws everything of one placement up front, so the same (participant seed, placement
seed, cell, start time) always gives the same motion; person.py then evaluates it at any sim time.
What is drawn:

- timing: a start delay (longer while a fidget of the resting hand is under way: it ends 0.3 s
  before the reach), the reach duration around the style's, clipped to [0.6, 2.0] s, the gaze
  lead around the style's (Land, Mennie & Rusted 1999: ~0.56 s), clipped to [0.1, 1.0] s;
- irregularities, at most one per placement besides a distractor: a change of target (the reach
  starts towards a decoy cell and a second minimum-jerk displacement towards the true cell is
  superposed mid-reach, Flash & Henis 1991), or a hesitation (the reach stops at a via point,
  pauses, then goes on); a brief distractor fixation on another cell may come first;
- gaze fixations: rest, distractor, a glance at the robot or away (aside, or at the other hand),
  decoy, then the target, ``lead`` seconds before the hand arrives; glances come before the target
  fixation, during the reach when the lead is short;
- the put-down point inside the cell (a small scatter), the cube's yaw, the path's lateral deviation;
  the release comes after the style's dwell, then the hand withdraws to rest.

A left-hander's placement into the mirrored cell draws the same numbers as a right-hander's (the
random stream is seeded with the cell as seen from the placing side), so the two are mirror images.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from shared.workcell import markers
from shared.runtime.config import GridConfig

from services.robot_sim.person_model import CUBE_IN_HAND

if TYPE_CHECKING:
    from .person import Person


@dataclass(frozen=True)
class Fixation:
    t: float  # when the gaze lands on ``point``
    point: tuple[float, float, float]
    kind: str  # "rest" | "distractor" | "robot" | "away" | "decoy" | "target"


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


def check_cell(grid: GridConfig, cell: tuple[int, int]) -> None:
    """ValueError when ``cell`` is off the grid."""
    if not grid.contains(*cell):
        raise ValueError(f"cell {list(cell)} is outside the {grid.n}x{grid.m} grid")


def draw_plan(person: Person, cell: tuple[int, int], t_now: float, placement_seed: int = 0,
              force: dict[str, Any] | None = None) -> PlacementPlan:
    """Draw one placement of ``person`` into ``cell`` starting at sim time ``t_now``.

    Reads the person's style, seeds, grid and seat (rest palm, rest gaze). ``force`` may fix the
    random choices for tests: ``hesitate`` / ``change`` / ``distract`` / ``glance_robot`` /
    ``glance_away`` (bools), ``decoy_cell``.
    """
    grid = person.grid
    check_cell(grid, cell)
    force = force or {}
    s = person.style
    sign = person.sign

    def mirrored(c):  # a cell as seen from the placing side (the identity for a right-hander)
        return (int(c[0]), int(c[1]) if sign > 0 else grid.m - 1 - int(c[1]))

    own = mirrored(cell)
    rng = np.random.default_rng([person.participant_seed, placement_seed, own[0], own[1], 0xCE11])
    reach_s = float(np.clip(rng.normal(s.reach_s, s.reach_sd), 0.6, 2.0))
    lead = float(np.clip(rng.normal(s.lead, s.lead_sd), 0.1, 1.0))
    margin = 0.5 * grid.cell - 0.5 * markers.CUBE_SIZE * math.sqrt(2) - 0.003
    off = np.clip(rng.normal(0.0, s.scatter, 2), -margin, margin) * np.array([1.0, sign])
    cube_yaw = sign * float(np.clip(rng.normal(0.0, math.radians(8.0)), -0.35, 0.35))
    hesitate = bool(force.get("hesitate", rng.uniform() < s.p_hesitate))
    change = bool(force.get("change", rng.uniform() < s.p_change))
    distract = bool(force.get("distract", rng.uniform() < s.p_distract))
    glance_rng = np.random.default_rng([person.participant_seed, placement_seed, own[0], own[1], 0x61A7])
    glance_robot = bool(force.get("glance_robot", glance_rng.uniform() < s.p_glance_robot))
    glance_away = bool(force.get("glance_away", glance_rng.uniform() < s.p_glance_away))
    if change and hesitate:  # one irregularity per placement; a forced one wins
        if "hesitate" in force and "change" not in force:
            change = False
        else:
            hesitate = False
    start_delay = float(rng.uniform(0.2, 0.5))
    start_delay = max(start_delay, person.rest_motion.busy_until(t_now) + 0.3 - t_now)
    centre = person.cell_point(cell)
    cube_pos = centre + np.array([off[0], off[1], markers.CUBE_SIZE / 2 + 0.0005])
    target = cube_pos - CUBE_IN_HAND
    p0 = person.rest_palm
    t0 = t_now + start_delay
    segments: list[tuple[float, float, np.ndarray]] = []
    hes = None
    decoy_cell = None
    t_switch = None
    fix: list[Fixation] = []
    if change:
        decoy_cell = force.get("decoy_cell") or mirrored(_decoy(grid, own, rng))
        decoy = person.cell_point(decoy_cell) + (target - centre)
        t_switch_rel = float(rng.uniform(0.35, 0.55)) * reach_s
        second = float(rng.uniform(0.6, 0.8)) * reach_s
        segments.append((t0, reach_s, decoy - p0))
        segments.append((t0 + t_switch_rel, second, target - decoy))
        t_arrive = max(t0 + reach_s, t0 + t_switch_rel + second)
        t_switch = t0 + t_switch_rel
    elif hesitate:
        f = float(rng.uniform(0.4, 0.6))
        via = p0 + f * (target - p0)
        via[2] = max(via[2], p0[2], target[2]) + s.arc * 0.8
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
    fix.append(Fixation(t_now, tuple(person.rest_gaze), "rest"))
    if distract:
        other = mirrored(_decoy(grid, own, rng))
        t_d = max(t_now + 0.02, t_fix - float(rng.uniform(0.25, 0.45)))
        if t_d < t_fix - 0.1:
            fix.append(Fixation(t_d, tuple(person.cell_point(other)), "distractor"))
    for kind, on in (("robot", glance_robot), ("away", glance_away)):
        if not on:
            continue
        t_g = max(t_now + 0.02, min(t_fix, t0 + 0.5 * (t_arrive - t0)) - float(glance_rng.uniform(0.3, 0.6)))
        if t_g < t_fix - 0.2 and all(abs(f.t - t_g) > 0.2 for f in fix):
            fix.append(Fixation(t_g, _glance_point(person, kind, glance_rng), kind))
            fix.sort(key=lambda f: f.t)
    if change:
        t_decoy = max(t_now + 0.02, min(t0 + reach_s - lead, t_switch - 0.15))
        fix = [f for f in fix if f.t < t_decoy]
        fix.append(Fixation(t_decoy, tuple(person.cell_point(decoy_cell)), "decoy"))
        t_fix = max(t_decoy + 0.1, t_switch - 0.1)
        lead = t_arrive - t_fix
    fix = [f for f in fix if f.t < t_fix]
    fix.append(Fixation(t_fix, tuple(centre), "target"))
    t_release = t_arrive + s.dwell_s
    withdraw_s = s.withdraw_s
    segments.append((t_release, withdraw_s, p0 - target))
    return PlacementPlan(
        cell=(int(cell[0]), int(cell[1])), t_request=t_now, t_start=t0, t_arrive=t_arrive,
        t_release=t_release, t_done=t_release + withdraw_s, lead=lead, target=target,
        cube_pos=cube_pos, cube_yaw=cube_yaw, hesitation=hes, decoy_cell=decoy_cell,
        t_switch=t_switch, fixations=fix, segments=segments,
        path_dev=float(rng.normal(0.0, s.path_noise)))  # people do not move on rulers


def _glance_point(person: Person, kind: str, rng: np.random.Generator) -> tuple[float, float, float]:
    """Where a glance goes: the robot (around the world origin, 0.3-0.5 m up), or away."""
    if kind == "robot":
        return (float(rng.uniform(-0.05, 0.15)), person.sign * float(rng.uniform(-0.15, 0.15)),
                person.layout.table_z + float(rng.uniform(0.3, 0.5)))
    if rng.uniform() < 0.5:  # at their own other hand
        return tuple(float(v) for v in person.idle_palm)
    side = person.sign * (1.0 if rng.uniform() < 0.5 else -1.0)  # aside, beyond the table's side
    return (person.hip[0] - float(rng.uniform(0.2, 0.5)), person.hip[1] + side * float(rng.uniform(0.7, 1.0)),
            person.layout.table_z + float(rng.uniform(0.0, 0.4)))


def _decoy(grid: GridConfig, cell: tuple[int, int], rng: np.random.Generator) -> tuple[int, int]:
    for _ in range(50):
        i = int(rng.integers(0, grid.n))
        j = int(rng.integers(0, grid.m))
        if abs(i - cell[0]) + abs(j - cell[1]) >= 2:
            return (i, j)
    return ((cell[0] + 1) % grid.n, (cell[1] + 2) % grid.m)

