"""People from a second, independently written generator, for evaluation only (never for training).

The project's own population (services/robot_sim/person.py, person_style.py) is what intent is
trained on; its held-out families (docs/intent-evaluation.md) vary that generator's own parameters.
This module is a different person model written from other assumptions, so that the intent
pipeline can be tried on people whose reaches, rests and gaze it has never seen the like of:

- body: seat 1.05-1.25 m from the robot, +-0.15 m sideways; shoulder 0.15-0.42 m above the table;
  upper arm 0.25-0.36 m, forearm to palm 0.28-0.42 m; the elbow by two-link IK with a per-person
  swivel; left- or right-handed (60 % right);
- rest, one style per person: the palm on the table near the body, at the chin, hovering over the
  table edge, arms crossed, **laid on the grid's far row**, low in the lap; a slow drift (0.5-3 cm)
  and fidgets (4-10 cm excursions of 0.4-1 s every 3-8 s) that are not placements;
- reach: a quadratic Bezier path (lifted 4-20 cm, bowed +-6 cm sideways) timed by a Beta-CDF speed
  profile (either skew), 0.7-1.6 s; a dwell of 0.25-0.6 s at the target (release halfway through),
  then back to rest;
- head and gaze, one mode per person: turning towards the target from 0.4 s before to 0.25 s after
  the hand sets off, only part of the way (30-100 %); fixed on the robot throughout; a glance at the
  robot first; and at rest, every 2-5 s, a look at a random point of the table.

Every skeleton goes through the project's own perception (truth mode: its sensing model and noise)
and a fresh `IntentPredictor` (the service's core), frame by frame. `python -m studies.intent.foreign
[--sessions N] [--json PATH]` prints false triggers at rest by rest style, and the reach figures
(error at release, within tolerance at 75 % of the reach, the first trigger) by gaze mode.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.special import betainc

from services.intent.checkpoint import CORE_CHECKPOINT
from shared.contract.messages import HumanSkeleton
from shared.runtime.config import Settings, add_config_arguments, settings_from_args

HZ = 30.0
REST_STYLES = ("table_near", "chin", "hover_edge", "crossed", "on_grid", "lap_low")
GAZE_MODES = ("turn", "fixed_robot", "glance")
ROBOT_POINT = np.array([0.0, 0.0, 0.4])
TOLERANCE = (1, 2)  # cells, as the planner's (|di| <= 1, |dj| <= 2)


@dataclass
class Reach:
    cell: tuple[int, int]
    target: np.ndarray  # the palm at the placement
    t0: float  # the hand sets off
    duration: float
    a: float  # Beta-CDF speed profile
    b: float
    lift: float
    bow: float
    dwell: float
    back: float
    gaze_lead: float
    gaze_share: float

    @property
    def t_arrive(self) -> float:
        return self.t0 + self.duration

    @property
    def t_release(self) -> float:
        return self.t_arrive + 0.5 * self.dwell

    @property
    def t_done(self) -> float:
        return self.t_arrive + self.dwell + self.back


@dataclass
class ForeignPerson:
    """One person of this generator: body, rest style and gaze mode drawn from ``seed``."""

    seed: int
    settings: Settings
    rest_style: str | None = None
    gaze_mode: str | None = None
    rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        r = self.rng = np.random.default_rng(self.seed)
        self.side = "right" if r.random() < 0.6 else "left"
        self.sign = 1.0 if self.side == "right" else -1.0
        torso = np.array([r.uniform(1.05, 1.25), r.uniform(-0.15, 0.15), 0.0])
        self.shoulder_z = r.uniform(0.15, 0.42)
        self.torso = torso
        self.shoulder = torso + np.array([r.uniform(-0.04, 0.04), self.sign * r.uniform(0.16, 0.22), self.shoulder_z])
        self.head = torso + np.array([r.uniform(-0.06, 0.02), r.uniform(-0.03, 0.03),
                                      self.shoulder_z + r.uniform(0.17, 0.27)])
        self.upper, self.fore = r.uniform(0.25, 0.36), r.uniform(0.28, 0.42)
        self.swivel = r.uniform(0.3, 1.2)
        self.rest_style = self.rest_style or REST_STYLES[int(r.integers(len(REST_STYLES)))]
        self.gaze_mode = self.gaze_mode or GAZE_MODES[int(r.integers(len(GAZE_MODES)))]
        self.rest_palm = self._rest_palm()
        self.rest_look = ROBOT_POINT.copy() if r.random() < 0.5 else np.array([0.75, 0.0, 0.0])
        self.drift_amp = r.uniform(0.005, 0.03)
        self.drift_freq = r.uniform(0.1, 0.5, 3)
        self.drift_phase = r.uniform(0, 2 * np.pi, 3)

    def _rest_palm(self) -> np.ndarray:
        r, s, sh, z = self.rng, self.sign, self.shoulder, self.settings.grid.table_z
        return {
            "table_near": lambda: np.array([r.uniform(0.92, 1.02), sh[1] + s * r.uniform(-0.15, 0.05), z + 0.03]),
            "chin": lambda: self.head + np.array([-0.09, -s * 0.02, -0.10]),
            "hover_edge": lambda: np.array([r.uniform(0.88, 0.98), sh[1] - s * r.uniform(0.0, 0.15), z + r.uniform(0.06, 0.16)]),
            "crossed": lambda: self.torso + np.array([-0.12, -s * r.uniform(0.0, 0.12), self.shoulder_z - 0.12]),
            "on_grid": lambda: np.array([r.uniform(0.80, 0.86), sh[1] - s * r.uniform(0.05, 0.25), z + 0.03]),
            "lap_low": lambda: self.torso + np.array([-0.02, s * 0.05, -0.12]),
        }[self.rest_style]()

    def elbow(self, palm: np.ndarray) -> np.ndarray:
        d = palm - self.shoulder
        n = float(np.linalg.norm(d))
        u = d / max(n, 1e-9)
        n = min(n, self.upper + self.fore - 1e-3)
        a = math.acos(float(np.clip((self.upper ** 2 + n ** 2 - self.fore ** 2) / (2 * self.upper * n), -1, 1)))
        hint = np.array([0.0, self.sign * math.sin(self.swivel), -math.cos(self.swivel)])
        w = hint - hint.dot(u) * u
        w /= max(float(np.linalg.norm(w)), 1e-9)
        return self.shoulder + self.upper * (math.cos(a) * u + math.sin(a) * w)

    def drift(self, t: float) -> np.ndarray:
        return self.drift_amp * np.sin(self.drift_freq * t + self.drift_phase) * np.array([1.0, 1.0, 0.5])


def look_quat(head: np.ndarray, point: np.ndarray) -> np.ndarray:
    """w x y z of the head frame whose +x (the head normal, as the contract has it) points at ``point``."""
    d = (point - head) / np.linalg.norm(point - head)
    return Rotation.from_euler("ZY", [math.atan2(d[1], d[0]), -math.asin(float(np.clip(d[2], -1, 1)))]).as_quat(
        scalar_first=True)


def plan_session(p: ForeignPerson, placements: int = 6, first_rest_s: float = 20.0) -> tuple[list[Reach], list, list]:
    """The reaches (each after a rest of 3-7 s), fidgets and glances of one session."""
    r, g = p.rng, p.settings.grid
    reaches, t = [], first_rest_s
    for _ in range(placements):
        cell = (int(r.integers(g.n)), int(r.integers(g.m)))
        x, y = g.cell_center(*cell)
        target = np.array([x + r.uniform(-0.015, 0.015), y + r.uniform(-0.015, 0.015), g.table_z + 0.045])
        reach = Reach(cell, target, t, r.uniform(0.7, 1.6), r.uniform(1.4, 3.5), r.uniform(1.4, 3.5),
                      r.uniform(0.04, 0.2), r.uniform(-0.06, 0.06), r.uniform(0.25, 0.6), r.uniform(0.6, 1.1),
                      r.uniform(-0.4, 0.25), r.uniform(0.3, 1.0))
        reaches.append(reach)
        t = reach.t_done + r.uniform(3.0, 7.0)
    fidgets, tt = [], 2.0
    while tt < t:
        tt += r.uniform(3.0, 8.0)
        if not any(e.t0 - 1.5 < tt < e.t_done + 0.5 for e in reaches):
            fidgets.append((tt, r.uniform(0.4, 1.0), r.normal(0, 1, 3) * np.array([0.06, 0.06, 0.04])))
    glances, tt = [], 1.0
    while tt < t:
        tt += r.uniform(2.0, 5.0)
        glances.append((tt, r.uniform(0.3, 0.9), np.array([r.uniform(0.45, 0.85), r.uniform(-0.4, 0.4), g.table_z])))
    return reaches, fidgets, glances


def _palm_in_reach(p: ForeignPerson, e: Reach, t: float) -> np.ndarray:
    start = p.rest_palm + p.drift(e.t0)
    if t < e.t_arrive:
        s = float(betainc(e.a, e.b, (t - e.t0) / e.duration))
        via = 0.5 * (start + e.target) + np.array([0.0, e.bow, e.lift])
        return (1 - s) ** 2 * start + 2 * (1 - s) * s * via + s ** 2 * e.target
    if t < e.t_arrive + e.dwell:
        return e.target.copy()
    tau = (t - e.t_arrive - e.dwell) / e.back
    s = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
    return (1 - s) * e.target + s * (p.rest_palm + p.drift(t)) + np.array([0.0, 0.0, 0.08 * math.sin(math.pi * tau)])


def _look_in_reach(p: ForeignPerson, e: Reach, t: float, rest_look: np.ndarray) -> np.ndarray:
    if t >= e.t_release + 0.3:
        return rest_look
    t_look = e.t0 + e.gaze_lead
    if p.gaze_mode == "turn" and t >= t_look:
        w = min(1.0, (t - t_look) / 0.25) * e.gaze_share
        return (1 - w) * rest_look + w * e.target
    if p.gaze_mode == "glance":
        if t_look - 0.4 <= t < t_look:
            return ROBOT_POINT
        if t >= t_look:
            return e.target
    return rest_look


def skeletons(p: ForeignPerson, reaches: list[Reach], fidgets: list, glances: list) -> list[HumanSkeleton]:
    """The session at 30 Hz (``placement_id`` None: nothing downstream may know where one begins)."""
    end = reaches[-1].t_done + 3.0
    out = []
    for k in range(int(end * HZ)):
        t = k / HZ
        palm, look, holding = p.rest_palm + p.drift(t), p.rest_look, False
        for f0, fd, disp in fidgets:
            if f0 <= t < f0 + fd:
                palm = palm + disp * math.sin(math.pi * (t - f0) / fd)
        for g0, gd, point in glances:
            if g0 <= t < g0 + gd:
                look = point
        for e in reaches:
            holding |= e.t0 - 1.0 <= t < e.t_release
            if e.t0 <= t < e.t_done:
                palm, look = _palm_in_reach(p, e, t), _look_in_reach(p, e, t, look)
        if p.gaze_mode == "fixed_robot":
            look = ROBOT_POINT
        out.append(HumanSkeleton(t=t, palm=palm, elbow=p.elbow(palm), shoulder=p.shoulder.copy(),
                                 head_pos=p.head.copy(), head_quat=look_quat(p.head, look), holding=holding,
                                 side=p.side, placement_id=None))
    return out


def run_session(seed: int, settings: Settings, placements: int = 6, first_rest_s: float = 20.0,
                **person: Any) -> dict[str, Any]:
    """One session through perception and a fresh predictor: its rest and reach figures."""
    from services.intent.predictor import IntentPredictor
    from services.perception.pipeline import PerceptionCore

    p = ForeignPerson(seed, settings, **person)
    reaches, fidgets, glances = plan_session(p, placements, first_rest_s)
    perception = PerceptionCore(settings)
    perception.reset(seed=seed)
    predictor = IntentPredictor(settings)
    gamma = settings.planner.gamma
    t, cells, p_hat = [], [], []
    for sk in skeletons(p, reaches, fidgets, glances):
        features = perception.on_skeleton(sk)
        if features is None:
            continue
        hm = predictor.step(features)
        t.append(hm.t)
        cells.append(hm.cell)
        p_hat.append(hm.p_hat)
    t, cells, p_hat = np.array(t), np.array(cells), np.array(p_hat)
    busy = np.zeros(len(t), bool)  # from the hand picking up (1 s before it sets off) until 0.5 s after
    for e in reaches:
        busy |= (t >= e.t0 - 1.0) & (t < e.t_done + 0.5)
    rest = ~busy
    rows = []
    for e in reaches:
        def cell_at(when: float) -> np.ndarray:
            return cells[min(int(np.searchsorted(t, when)), len(t) - 1)]

        def within(c) -> bool:
            return abs(int(c[0]) - e.cell[0]) <= TOLERANCE[0] and abs(int(c[1]) - e.cell[1]) <= TOLERANCE[1]

        fired = np.nonzero((t >= e.t0 - 1.0) & (t <= e.t_release) & (p_hat > gamma))[0]
        first = int(fired[0]) if len(fired) else None
        at_release = cell_at(e.t_release)
        rows.append({"error_at_release": math.hypot(at_release[0] - e.cell[0], at_release[1] - e.cell[1]),
                     "within_at_75": within(cell_at(e.t0 + 0.75 * e.duration)),
                     "first_trigger": None if first is None else float((t[first] - e.t0) / e.duration),
                     "trigger_within": None if first is None else within(cells[first])})
    return {"seed": seed, "side": p.side, "rest_style": p.rest_style, "gaze_mode": p.gaze_mode,
            "rest_frames": int(rest.sum()), "rest_fired": int((p_hat[rest] > gamma).sum()),
            "rest_max_p_hat": float(p_hat[rest].max()), "reaches": rows}


def summary(sessions: list[dict[str, Any]]) -> dict[str, Any]:
    by_rest: dict[str, dict[str, int]] = defaultdict(lambda: {"sessions": 0, "frames": 0, "fired": 0, "with_trigger": 0})
    for s in sessions:
        b = by_rest[s["rest_style"]]
        b["sessions"] += 1
        b["frames"] += s["rest_frames"]
        b["fired"] += s["rest_fired"]
        b["with_trigger"] += int(s["rest_fired"] > 0)

    def reach_figures(rows: list[dict[str, Any]]) -> dict[str, Any]:
        firsts = [r["first_trigger"] for r in rows if r["first_trigger"] is not None]
        right = [r["trigger_within"] for r in rows if r["trigger_within"] is not None]
        return {"reaches": len(rows), "error_at_release": float(np.mean([r["error_at_release"] for r in rows])),
                "within_at_75": float(np.mean([r["within_at_75"] for r in rows])),
                "first_trigger_median": float(np.median(firsts)) if firsts else None,
                "triggers_within": float(np.mean(right)) if right else None,
                "never": sum(r["first_trigger"] is None for r in rows)}

    by_gaze, by_rest_style = defaultdict(list), defaultdict(list)
    for s in sessions:
        by_gaze[s["gaze_mode"]] += s["reaches"]
        by_rest_style[s["rest_style"]] += s["reaches"]
    return {"rest": dict(by_rest), "reach": {g: reach_figures(rows) for g, rows in sorted(by_gaze.items())},
            "reach_by_rest": {g: reach_figures(rows) for g, rows in sorted(by_rest_style.items())},
            "all": reach_figures([r for s in sessions for r in s["reaches"]])}


def _table_lines(summ: dict[str, Any]) -> tuple[list[str], list[str], list[str]]:
    rest = ["| rest style | sessions | rest frames | above gamma | sessions with one |", "|---|---:|---:|---:|---:|"]
    for style, b in sorted(summ["rest"].items()):
        rest.append(f"| {style} | {b['sessions']} | {b['frames']} | {b['fired']} ({100 * b['fired'] / max(b['frames'], 1):.1f} %)"
                    f" | {b['with_trigger']} |")

    def reach_table(by: str, rows: dict[str, dict[str, Any]]) -> list[str]:
        lines = [f"| {by} | reaches | error at release (cells) | within tol. at 75 % | first trigger (median fraction "
                 "of the reach) | triggers within tol. | never triggered |", "|---|---:|---:|---:|---:|---:|---:|"]
        for name, r in [*rows.items(), ("all", summ["all"])]:
            first = "-" if r["first_trigger_median"] is None else f"{r['first_trigger_median']:.2f}"
            right = "-" if r["triggers_within"] is None else f"{100 * r['triggers_within']:.0f} %"
            lines.append(f"| {name} | {r['reaches']} | {r['error_at_release']:.2f} | {100 * r['within_at_75']:.0f} % "
                         f"| {first} | {right} | {r['never']} |")
        return lines

    return rest, reach_table("gaze", summ["reach"]), reach_table("rest style", summ.get("reach_by_rest", {}))


def write_doc(path: Path, runs: dict[str, dict[str, Any]], sessions: int, seed: int, gamma: float) -> None:
    """The markdown report of the runs (label -> summary), one pair of tables per run."""
    head = __doc__.split("\n\n")[1:3]
    lines = ["# Intent on people of an independently written generator", "",
             f"Written by `python -m studies.intent.foreign --doc {path}` ({sessions} sessions from seed {seed}, "
             f"gamma {gamma}); do not edit by hand.", "", *head, "",
             "A rest frame is one outside every placement (from 1 s before the hand sets off until 0.5 s after it is "
             "back); the first trigger is the first frame from 1 s before the hand sets off to the release with "
             "p_hat > gamma, as a fraction of the reach (negative: before the hand moved).", "",
             "The models: the shipped `checkpoints/default.pt` is trained on the project's whole population, "
             "`checkpoints/core_5x10.pt` (the held-out report's) on its core part only; same recipe "
             "(services/intent/README.md). The project's population has had a palm laid on the grid's near rows "
             "(rest style `grid`) since these people showed that way of resting (2026-12-15): the shipped model "
             "has seen the like of the `on_grid` people's rests, not of their reaches, bodies or gaze.", ""]
    for label, summ in runs.items():
        rest, reach, reach_by_rest = _table_lines(summ)
        lines += [f"## {label}", "", *rest, "", *reach, "", *reach_by_rest, ""]
    path.write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0, help="first person's seed")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--doc", type=Path, default=None,
                    help="run with and without the rest gate and write the markdown report here")
    add_config_arguments(ap)  # e.g. --set intent.rest_gate=false
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    settings = settings_from_args(args)
    # the shipped model (or the one given: --set intent.checkpoint=...) with and without the rest gate, and
    # the core-trained one of the held-out report
    model = "the shipped model" if settings.intent.checkpoint is None else f"the model `{settings.intent.checkpoint}`"
    variants = {f"{model}, with the rest gate (intent.rest_gate, the default)": {"rest_gate": True},
                f"{model}, without the rest gate": {"rest_gate": False},
                "the core-trained model of the held-out report (checkpoints/core_5x10.pt), with the rest gate":
                    {"rest_gate": True, "checkpoint": CORE_CHECKPOINT}} if args.doc else {"": {}}
    runs, everything = {}, {}
    for label, update in variants.items():
        s = settings.model_copy(update={"intent": settings.intent.model_copy(update=update)})
        sessions = []
        for seed in range(args.seed, args.seed + args.sessions):
            sessions.append(run_session(seed, s))
            print(f"session {seed}: {sessions[-1]['rest_style']}, {sessions[-1]['gaze_mode']}", file=sys.stderr, flush=True)
        runs[label], everything[label] = summary(sessions), sessions
        rest, reach, reach_by_rest = _table_lines(runs[label])
        print("\n".join([f"\n{label}" if label else "", *rest, "", *reach, "", *reach_by_rest]))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({label: {"sessions": everything[label], "summary": runs[label]}
                                         for label in runs}, indent=1))
    if args.doc:
        write_doc(args.doc, runs, args.sessions, args.seed, settings.planner.gamma)
        print(f"wrote {args.doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
