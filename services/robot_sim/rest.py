"""Where a participant's placing hand rests, and how it moves there: rest styles, drift and fidgets.

Rest styles (``PersonStyle.rest``), all mirrored for a left-hander (``sign``):

- "table": on the table close to the body, fingers well beyond the grid's far edge;
- "hover": held ``rest_height`` (5-15 cm) above that spot, drifting slowly;
- "hover_grid": hovering ``rest_height`` above the near rows of the grid itself, drifting slowly;
- "grid": laid on the table over the grid's near rows, ``grid_inset`` inside its edge (still, but for fidgets);
- "lap": on the thigh, below the table top, just in front of the table edge;
- "holding": near the chest as if holding the next cube, drifting slowly.

Fidgets are small adjustments of the resting hand that are not placements: a shift (sideways or
towards the body, never over the grid, 0.4-1.2 s out, a hold, and back), a lift and put-back, or a
scratch (towards the other arm with a small rub). They come as a Poisson process of
``fidget_rate`` per minute, drawn per 8 s block from the participant seed, so the hand's offset is a
pure function of time; each moves the palm at most ``fidget_amp``. Drift is a sum of slow sines of
amplitude ``drift`` (at most ``drift`` per axis). During a placement both are off: a fidget must end
0.3 s before the reach starts (the plan waits for one under way) and may start 0.3 s after the
hand is back; the drift fades out between the request and the reach and back in over 1 s after it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from services.robot_sim.profiles import min_jerk

if TYPE_CHECKING:
    from .placement import PlacementPlan

BLOCK_S = 8.0
FIDGET_GAP_S = 0.3  # no fidget this close to a placement's reach or its end
REST_PALM_BEYOND_GRID = 0.19  # m: the resting palm's least distance beyond the grid's far edge
HOVER_GRID_INSET = 0.13  # m: a hover_grid palm's distance inside the grid's far edge
DRIFTING = ("hover", "hover_grid", "holding")  # the unsupported hands
ON_GRID = ("hover_grid", "grid")  # the hands over the grid: their fidgets shift sideways only
DRIFT_FADE_S = 1.0


@dataclass(frozen=True)
class Fidget:
    t: float
    kind: str  # "shift" | "lift" | "scratch"
    move_s: float  # out (and back) duration
    hold_s: float
    vec: np.ndarray  # the largest displacement (|vec| <= fidget_amp)

    @property
    def t_end(self) -> float:
        return self.t + (2 * self.move_s + self.hold_s if self.kind != "lift" else self.move_s)

    def offset(self, t: float) -> np.ndarray:
        tau = t - self.t
        if tau <= 0 or t >= self.t_end:
            return np.zeros(3)
        if self.kind == "lift":
            return self.vec * 0.5 * (1.0 - math.cos(2 * math.pi * tau / self.move_s))
        s = float(min_jerk(tau / self.move_s)) - float(min_jerk((tau - self.move_s - self.hold_s) / self.move_s))
        off = s * self.vec
        if self.kind == "scratch":  # a small rub across the scratch direction while there
            rub = 0.01 * math.sin(2 * math.pi * 3.0 * tau) * s
            off = off * (1.0 - 0.01 / max(float(np.linalg.norm(self.vec)), 0.01)) + rub * np.array([1.0, 0.0, 0.0])
        return off


def rest_palm(style, grid, layout, hip: np.ndarray, palm_z_place: float, sign: float) -> np.ndarray:
    """The rest style's palm position (reaches start and withdrawals end here)."""
    far_edge = grid.x0 + grid.n * grid.cell
    table_edge = layout.table_x[1]
    beyond = far_edge + REST_PALM_BEYOND_GRID
    lateral = hip[1] + sign * (style.shoulder_half_width - 0.02)
    on_table = palm_z_place + 0.01
    if style.rest == "table":
        # close to the body, its fingers well beyond the far edge: nearer, the robot's gripper could
        # not reach the far row's cells with its safety margin around the hand
        return np.array([max(hip[0] - 0.13, beyond), lateral, on_table])
    if style.rest == "hover":
        return np.array([max(hip[0] - 0.13, beyond), lateral, on_table + style.rest_height])
    if style.rest == "hover_grid":
        return np.array([far_edge - HOVER_GRID_INSET, hip[1] + sign * 0.5 * style.shoulder_half_width,
                         on_table + style.rest_height])
    if style.rest == "grid":  # on the table top, over the cells nearest the person
        return np.array([far_edge - style.grid_inset, hip[1] + sign * 0.5 * style.shoulder_half_width, on_table])
    if style.rest == "lap":  # on the thigh, in front of the table edge so the reach rises clear of it
        return np.array([max(hip[0] - 0.12, table_edge + 0.04), hip[1] + sign * 0.8 * style.shoulder_half_width,
                         hip[2] + 0.09])
    if style.rest == "holding":  # in front of the chest, a little to the placing side
        return np.array([max(hip[0] - 0.18, beyond), hip[1] + sign * 0.35 * style.shoulder_half_width,
                         max(hip[2] + 0.55 * style.spine, on_table + 0.08)])
    raise ValueError(f"unknown rest style {style.rest!r}")


class RestMotion:
    """The resting hand's offset from its rest palm: drift plus fidgets, a pure function of time."""

    def __init__(self, style, participant_seed: int, sign: float, base: np.ndarray, table_z: float) -> None:
        self.style, self.seed, self.sign = style, participant_seed, sign
        self.base = base
        rng = np.random.default_rng([participant_seed, 0xD21F])
        self._drift_w = rng.uniform(0.15, 0.45, 3) * 2 * math.pi  # rad/s: periods of 2-7 s
        self._drift_ph = rng.uniform(0, 2 * math.pi, 3)
        self._drift_amp = style.drift if style.rest in DRIFTING else 0.0
        # a lap hand's lift stays below the table top
        self._lift_cap = (table_z - 0.01 - self._drift_amp - base[2]) if style.rest == "lap" else style.fidget_amp
        self._blocks: dict[int, list[Fidget]] = {}

    def drift(self, t: float) -> np.ndarray:
        d = self._drift_amp * np.sin(self._drift_w * t + self._drift_ph)
        d[1] *= self.sign
        return d

    def block(self, b: int) -> list[Fidget]:
        """The fidgets starting in [b BLOCK_S, (b + 1) BLOCK_S); each also ends inside it."""
        if b not in self._blocks:
            self._blocks[b] = self._draw_block(b) if b >= 0 else []
        return self._blocks[b]

    def _draw_block(self, b: int) -> list[Fidget]:
        s = self.style
        rng = np.random.default_rng([self.seed, b, 0xF1D6])
        n = int(rng.poisson(s.fidget_rate * BLOCK_S / 60.0))
        starts = np.sort(rng.uniform(0.0, BLOCK_S, n)) + b * BLOCK_S
        out: list[Fidget] = []
        for t in starts:
            kind = ("shift", "lift", "scratch")[int(np.searchsorted([0.5, 0.8], rng.uniform()))]
            move = float(rng.uniform(0.4, 1.2))
            hold = float(rng.uniform(0.3, 1.5))
            size = float(rng.uniform(min(0.02, s.fidget_amp), s.fidget_amp))
            if kind == "lift":
                if self._lift_cap < 0.005:
                    kind = "shift"
                else:
                    vec = np.array([0.0, 0.0, min(size, self._lift_cap)])
            if kind == "shift":  # sideways or towards the body (+x), never out over the grid
                a = float(rng.uniform(-0.5 * math.pi, 0.5 * math.pi))
                vec = size * np.array([abs(math.sin(a)) if self.style.rest not in ON_GRID else 0.0, math.cos(a), 0.0])
                vec[1] *= self.sign * (1 if rng.uniform() < 0.5 else -1)
                vec = vec / max(float(np.linalg.norm(vec)), 1e-9) * size
            elif kind == "scratch":  # towards the other arm
                vec = size * np.array([0.3, -0.95 * self.sign, 0.0]) / math.hypot(0.3, 0.95)
            f = Fidget(float(t), kind, move, hold, vec)
            f = Fidget(min(f.t, (b + 1) * BLOCK_S - (f.t_end - f.t)), kind, move, hold, vec)  # ends in its block
            if out and f.t < out[-1].t_end:
                continue  # fidgets never overlap, not even across blocks
            out.append(f)
        return out

    def fidgets_near(self, t: float) -> list[Fidget]:
        b = int(math.floor(t / BLOCK_S))
        return self.block(b)

    def busy_until(self, t: float) -> float:
        """The end of the fidget under way at ``t`` (``t`` if none): a reach waits for it."""
        for f in self.fidgets_near(t):
            if f.t <= t < f.t_end:
                return f.t_end
        return t

    def offset(self, t: float, plan: PlacementPlan | None) -> np.ndarray:
        """Drift plus the fidget under way at ``t``, both silent around ``plan``'s motion."""
        g = 1.0
        fid = np.zeros(3)
        for f in self.fidgets_near(t):
            if plan is None or f.t_end <= plan.t_start - FIDGET_GAP_S or f.t >= plan.t_done + FIDGET_GAP_S:
                fid = fid + f.offset(t)
        if plan is not None:
            if plan.t_request <= t < plan.t_start:
                g = 1.0 - float(min_jerk((t - plan.t_request) / max(plan.t_start - plan.t_request, 1e-6)))
            elif plan.t_start <= t < plan.t_done + DRIFT_FADE_S:
                g = float(min_jerk((t - plan.t_done) / DRIFT_FADE_S))
        return fid + (g * self.drift(t) if self._drift_amp else 0.0)
