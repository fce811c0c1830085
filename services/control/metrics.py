"""The paper's metrics, exactly as docs/metrics.md (and docs/contract.md) define them, all in sim time.

Per placement, from what one placement's log recorded:
- response time = first instant the robot leaves its ready pose (``left_ready``) - t0 (``human_start``)
- start-to-grab time = instant the gripper has the object secured (``grasp``) - t0
- idle time = grasp - release
- prediction error of the last predictive goal before the first definitive action: |dx| and |dy| in
  cells (predicted cell minus the true object's cell), their euclidean norm in cells, and the
  euclidean distance in metres from the predicted cell's centre to the true object position (x, y)
- min human-robot distance during the placement (reported by the simulator; ``None`` when unknown)
- the release -> grasp breakdown (`BREAKDOWN`, `breakdown`): where the idle time goes, from the
  planner's definitive trajectories (their start and ``stage_times``); its rows add up to the idle time
- safety (docs/safety.md): the outcome in HandoverSim's terms (`OUTCOMES`: success, contact with the
  person, object dropped, timeout; ``failed`` for any other end) and robot_sim's safety record
  (`SAFETY_FIELDS`: min separation true and perceived, time below S_p, in protective stop, slowed,
  peak robot speed near the person)

Across placements (`summarize`): per mode, mean and median of each time; the improvement of
preemptive over reactive in percent of the reactive mean; and paired tests (Wilcoxon signed-rank
and paired t-test, scipy) over placements matched by participant and slot index (the k-th preemptive
with the k-th reactive of each), overall and per slot.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from statistics import mean, median
from typing import Any

from scipy import stats

from shared.runtime.config import GridConfig

TIMES = ("response_time", "start_to_grab", "idle_time")


@dataclass
class PlacementLog:
    """What the orchestrator records while one placement runs (sim times)."""

    slot: tuple[int, int]
    t0: float | None = None
    t_release: float | None = None
    t_detect: float | None = None
    t_left_ready: float | None = None
    t_grasp: float | None = None
    t_returned: float | None = None
    predictive_goals: list[tuple[float, tuple[int, int]]] = field(default_factory=list)
    t_definitive: float | None = None
    true_pos: tuple[float, float, float] | None = None
    min_distance_m: float | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    # ---- the release -> grasp breakdown: the definitive trajectories (input t, start, stages, stage times)
    definitive_trajectories: list[tuple[float, float, tuple[str, ...], tuple[float, ...]]] = field(default_factory=list)
    # ---- safety (docs/safety.md): robot_sim's latest safety record, what ended the placement
    safety: dict[str, Any] = field(default_factory=dict)
    person_contact: bool = False
    object_dropped: bool = False
    planner_note: str = ""  # the planner's latest status, for a placement that never ends

    def record(self, name: str, t: float, source: str = "", data: dict | None = None) -> None:
        self.events.append({"t": t, "name": name, "source": source, "data": data or {}})

    def first(self, attr: str, t: float) -> None:
        """Set a time attribute once: the first occurrence counts."""
        if getattr(self, attr) is None:
            setattr(self, attr, t)


def timeout_reason(log: PlacementLog, idx: int, timeout_s: float) -> str:
    """Why placement ``idx`` failed when it ran out of time, saying how far it got (the last events
    and the planner's latest status), so that a rare hang can be told apart from a log alone."""
    last = ", ".join(f"{e['name']} {e['t']:.2f}" for e in log.events[-4:]) or "none"
    return (f"placement {idx} did not finish within {timeout_s} s of sim time (last events: {last}; "
            f"planner: {log.planner_note or 'no status'})")


def last_predictive_goal(log: PlacementLog) -> tuple[int, int] | None:
    """The goal of the last predictive action issued before the first definitive action."""
    cutoff = log.t_definitive if log.t_definitive is not None else math.inf
    before = [cell for t, cell in log.predictive_goals if t <= cutoff]
    return before[-1] if before else None


def _diff(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else a - b


def placement_metrics(log: PlacementLog, grid: GridConfig) -> dict[str, Any]:
    out: dict[str, Any] = {
        "t0": log.t0, "t_release": log.t_release, "t_detect": log.t_detect, "t_left_ready": log.t_left_ready,
        "t_grasp": log.t_grasp, "t_returned": log.t_returned,
        "response_time": _diff(log.t_left_ready, log.t0),
        "start_to_grab": _diff(log.t_grasp, log.t0),
        "idle_time": _diff(log.t_grasp, log.t_release),
        "min_distance_m": log.min_distance_m,
    }
    out.update(breakdown(log))
    out.update(safety_metrics(log))
    true_cell = None
    if log.true_pos is not None:
        out["true_x"], out["true_y"] = log.true_pos[0], log.true_pos[1]
        true_cell = grid.cell_of(log.true_pos[0], log.true_pos[1])
        if true_cell is not None:
            out["true_i"], out["true_j"] = true_cell
    goal = last_predictive_goal(log)
    if goal is not None:
        out["predicted_i"], out["predicted_j"] = goal
        if true_cell is not None:
            dx, dy = abs(goal[0] - true_cell[0]), abs(goal[1] - true_cell[1])
            out.update(pred_dx_cells=float(dx), pred_dy_cells=float(dy), pred_err_cells=math.hypot(dx, dy))
        if log.true_pos is not None:
            cx, cy = grid.cell_center(*goal)
            out["pred_err_m"] = math.hypot(cx - log.true_pos[0], cy - log.true_pos[1])
    return out


# ---- the release -> grasp breakdown -----------------------------------------------------------------
#: its rows, in order (each a duration, s): release -> detection -> the hand has cleared the cube
#: (the input time of the first definitive trajectory with the pre-grasp: the planner found the
#: pre-grasp pose free of the person then; until then it retried every ``retry_s``) -> the pre-grasp
#: stage starts (planning latency, and the approach still to run before it) -> pre-grasp -> descend
#: (grasp stage) -> closing until the cube is secured
BREAKDOWN = ("bd_detect_s", "bd_hand_s", "bd_approach_s", "bd_pregrasp_s", "bd_descend_s", "bd_close_s")
BREAKDOWN_LABELS = {
    "bd_detect_s": "release -> detection", "bd_hand_s": "waiting for the hand to clear the cube",
    "bd_approach_s": "start latency and approach until the pre-grasp stage",
    "bd_pregrasp_s": "pre-grasp stage", "bd_descend_s": "descend (grasp stage)",
    "bd_close_s": "closing until the cube is secured",
}


def breakdown(log: PlacementLog) -> dict[str, float]:
    """The `BREAKDOWN` rows of a placement (empty when it lacks a release, detection, grasp or a
    definitive trajectory with the pre-grasp). Each boundary is kept between the one before and the
    grasp, so the rows are >= 0 and add up to the idle time."""
    trajs = [tr for tr in log.definitive_trajectories if log.t_grasp is None or tr[1] <= log.t_grasp]
    timed = [tr for tr in trajs if len(tr[3]) == len(tr[2]) + 1]
    with_pregrasp = [tr for tr in timed if "pregrasp" in tr[2]]
    if log.t_release is None or log.t_detect is None or log.t_grasp is None or not with_pregrasp:
        return {}
    last = with_pregrasp[-1]
    k = last[2].index("pregrasp")
    # the descent ends where the last trajectory with it planned it: it may have been planned again
    # after the pre-grasp (a replan around the person, a grasp stage that waited), or not planned at all
    with_grasp = [tr for tr in timed if "grasp" in tr[2] and tr[0] >= last[0]]
    grasp_end = dict(zip(with_grasp[-1][2], with_grasp[-1][3][1:]))["grasp"] if with_grasp else log.t_grasp
    bounds = [log.t_release, log.t_detect, with_pregrasp[0][0], last[3][k], last[3][k + 1], grasp_end, log.t_grasp]
    for i in range(1, len(bounds)):
        bounds[i] = min(max(bounds[i], bounds[i - 1]), log.t_grasp)
    return {name: bounds[i + 1] - bounds[i] for i, name in enumerate(BREAKDOWN)}


# ---- safety -----------------------------------------------------------------------------------------
OUTCOMES = ("success", "contact", "dropped", "timeout", "failed")
#: robot_sim's safety record (services/robot_sim/safety.py SafetyRecord), one column each
SAFETY_FIELDS = ("min_sep_truth_m", "min_sep_moving_truth_m", "min_sep_perceived_m", "time_below_sp_s", "time_stopped_s", "time_slowed_s",
                 "peak_speed_near_mps", "person_contacts", "self_collisions")
#: a placement that ended on one of these events (not a timeout) failed
_FAULTS = ("self_collision", "service_lost")


def outcome(log: PlacementLog) -> str:
    """The placement's outcome: contact with the person, object dropped, success (grasped and back at
    ready), failed (a fault: self-collision, a lost service, a stop that was not planned) or timeout."""
    if log.person_contact:
        return "contact"
    if log.object_dropped:
        return "dropped"
    if log.t_grasp is not None and log.t_returned is not None:
        return "success"
    for e in log.events:
        if e["name"] in _FAULTS or (e["name"] == "robot_stopped" and (e["data"] or {}).get("cause") != "hold"):
            return "failed"
    return "timeout"


def safety_metrics(log: PlacementLog) -> dict[str, Any]:
    return {"outcome": outcome(log), **{k: log.safety.get(k) for k in SAFETY_FIELDS}}


def _stats(values: list[float]) -> dict[str, Any]:
    return {"n": len(values), "mean": mean(values) if values else None,
            "median": median(values) if values else None}


def _paired(a: list[float], b: list[float]) -> dict[str, Any]:
    """Paired tests of reactive (a) against preemptive (b)."""
    out: dict[str, Any] = {"n_pairs": len(a), "mean_difference": mean(x - y for x, y in zip(a, b)) if a else None,
                           "wilcoxon_p": None, "t_test_p": None}
    if len(a) >= 2 and any(x != y for x, y in zip(a, b)):
        out["t_test_p"] = float(stats.ttest_rel(a, b).pvalue)
        out["wilcoxon_p"] = float(stats.wilcoxon(a, b).pvalue)
    return out


def summarize(placements: list[dict[str, Any]]) -> dict[str, Any]:
    """Metrics by mode over completed placements (rows of the store's placements with a ``mode``)."""
    done = [p for p in placements if p.get("status") == "done"]
    by_mode: dict[str, Any] = {}
    for mode in ("preemptive", "reactive"):
        rows = [p for p in done if p["mode"] == mode]
        entry = {"placements": len(rows)}
        for key in (*TIMES, *BREAKDOWN, "pred_dx_cells", "pred_dy_cells", "pred_err_cells", "pred_err_m", "min_distance_m"):
            entry[key] = _stats([p[key] for p in rows if p.get(key) is not None])
        for key in SAFETY_FIELDS:
            values = [p[key] for p in rows if p.get(key) is not None]
            entry[key] = {**_stats(values), "min": min(values) if values else None,
                          "max": max(values) if values else None}
        entry["outcomes"] = {o: sum(p.get("outcome") == o for p in placements if p.get("mode") == mode)
                             for o in OUTCOMES}
        by_mode[mode] = entry
    improvements = {}
    for key in TIMES:
        pre, rea = by_mode["preemptive"][key]["mean"], by_mode["reactive"][key]["mean"]
        improvements[key] = None if pre is None or not rea else 100.0 * (rea - pre) / rea
    return {"by_mode": by_mode, "improvement_percent": improvements, "paired": _paired_tests(done)}


def _paired_tests(done: list[dict[str, Any]]) -> dict[str, Any]:
    """Pair a reactive and a preemptive placement with the same participant, slot index and slot: the
    k-th preemptive one (in the order given) with the k-th reactive one, so that a participant's
    repeated trials (a study's 3 + 3) make 3 pairs, each placement in one pair only."""
    def key(p: dict[str, Any]) -> tuple:
        return (p.get("participant_seed"), p["idx"], p["slot_i"], p["slot_j"])

    reactive: dict[tuple, list[dict[str, Any]]] = {}
    preemptive: dict[tuple, list[dict[str, Any]]] = {}
    for p in done:
        if p["mode"] in ("reactive", "preemptive"):
            (reactive if p["mode"] == "reactive" else preemptive).setdefault(key(p), []).append(p)
    pairs = [pair for k, pre in preemptive.items() for pair in zip(reactive.get(k, []), pre)]
    out: dict[str, Any] = {}
    for metric in TIMES:
        usable = [(r[metric], q[metric]) for r, q in pairs if r[metric] is not None and q[metric] is not None]
        overall = _paired([r for r, _ in usable], [q for _, q in usable])
        per_slot = {}
        for slot in sorted({(r["slot_i"], r["slot_j"]) for r, _ in pairs}):
            sel = [(r[metric], q[metric]) for r, q in pairs
                   if (r["slot_i"], r["slot_j"]) == slot and r[metric] is not None and q[metric] is not None]
            per_slot[f"{slot[0]},{slot[1]}"] = _paired([r for r, _ in sel], [q for _, q in sel])
        out[metric] = {"overall": overall, "per_slot": per_slot}
    return out
