"""Per-placement metrics follow the paper's definitions; the summary compares modes with paired tests."""
import math

import pytest

from services.control.metrics import (BREAKDOWN, PlacementLog, last_predictive_goal, placement_metrics, summarize,
                                     timeout_reason)
from shared.runtime.config import GridConfig

GRID = GridConfig()


def log_with(**kw) -> PlacementLog:
    log = PlacementLog(slot=(2, 3))
    for k, v in kw.items():
        setattr(log, k, v)
    return log


def test_times_are_measured_from_the_human_start_and_the_release():
    log = log_with(t0=10.0, t_release=11.2, t_detect=11.4, t_left_ready=10.6, t_grasp=13.0, t_returned=15.0)
    m = placement_metrics(log, GRID)
    assert m["response_time"] == pytest.approx(0.6)
    assert m["start_to_grab"] == pytest.approx(3.0)
    assert m["idle_time"] == pytest.approx(1.8)


def test_missing_events_leave_their_metrics_empty_rather_than_invented():
    m = placement_metrics(log_with(t0=1.0), GRID)
    assert m["response_time"] is None and m["start_to_grab"] is None and m["idle_time"] is None
    assert m.get("pred_err_cells") is None


def test_prediction_error_uses_the_last_predictive_goal_before_the_definitive_action():
    x, y = GRID.cell_center(2, 3)
    log = log_with(t0=0.0, true_pos=(x + 0.01, y - 0.02, 0.0127), t_definitive=2.0,
                   predictive_goals=[(0.5, (0, 0)), (1.0, (3, 5)), (2.5, (4, 9))])
    assert last_predictive_goal(log) == (3, 5)
    m = placement_metrics(log, GRID)
    assert (m["pred_dx_cells"], m["pred_dy_cells"]) == (1.0, 2.0)
    assert m["pred_err_cells"] == pytest.approx(math.sqrt(5))
    cx, cy = GRID.cell_center(3, 5)
    assert m["pred_err_m"] == pytest.approx(math.hypot(cx - (x + 0.01), cy - (y - 0.02)))
    assert (m["true_i"], m["true_j"]) == (2, 3)


def test_a_reactive_placement_has_no_prediction_error():
    m = placement_metrics(log_with(t0=0.0, true_pos=(0.6, 0.0, 0.0)), GRID)
    assert m.get("pred_err_cells") is None and m.get("predicted_i") is None


def _row(mode, idx, slot, response, grab, idle):
    return {"mode": mode, "idx": idx, "slot_i": slot[0], "slot_j": slot[1], "status": "done",
            "participant_seed": 1, "response_time": response, "start_to_grab": grab, "idle_time": idle}


def test_the_summary_reports_means_improvements_and_paired_tests():
    slots = [(0, 0), (1, 1), (2, 2), (3, 3), (4, 4), (0, 5)]
    rows = []
    for k, s in enumerate(slots):
        rows.append(_row("reactive", k, s, 1.5 + 0.1 * k, 5.0 + 0.2 * k, 3.0 + 0.1 * k))
        rows.append(_row("preemptive", k, s, 0.5 + 0.05 * k, 4.0 + 0.1 * k, 2.0 + 0.05 * k))
    out = summarize(rows)
    assert out["by_mode"]["reactive"]["placements"] == 6
    rea = out["by_mode"]["reactive"]["start_to_grab"]["mean"]
    pre = out["by_mode"]["preemptive"]["start_to_grab"]["mean"]
    assert out["improvement_percent"]["start_to_grab"] == pytest.approx(100 * (rea - pre) / rea)
    paired = out["paired"]["response_time"]["overall"]
    assert paired["n_pairs"] == 6 and paired["t_test_p"] < 0.01 and paired["wilcoxon_p"] < 0.05
    assert set(out["paired"]["idle_time"]["per_slot"]) == {f"{i},{j}" for i, j in slots}


def test_failed_placements_do_not_enter_the_summary():
    rows = [_row("reactive", 0, (0, 0), 1.0, 2.0, 1.0), {**_row("reactive", 1, (0, 1), 9.0, 9.0, 9.0), "status": "failed"}]
    assert summarize(rows)["by_mode"]["reactive"]["response_time"]["mean"] == 1.0


def test_repeated_trials_of_one_participant_pair_in_order_each_placement_once():
    """A study's participant: three reactive and three preemptive trials of the same slot make three
    pairs (the k-th of each mode), not three preemptive placements against the last reactive one."""
    from services.control.metrics import summarize

    def row(mode, trial, response):
        return {"mode": mode, "status": "done", "participant_seed": 9, "idx": 0, "slot_i": 1, "slot_j": 2,
                "trial_id": trial, "response_time": response, "start_to_grab": response + 2.0, "idle_time": 1.0}
    rows = [row("reactive", 1, 2.0), row("preemptive", 2, 1.0), row("reactive", 3, 2.5),
            row("preemptive", 4, 1.1), row("reactive", 5, 3.0), row("preemptive", 6, 1.2)]
    paired = summarize(rows)["paired"]["response_time"]["overall"]
    assert paired["n_pairs"] == 3
    assert paired["mean_difference"] == pytest.approx(((2.0 - 1.0) + (2.5 - 1.1) + (3.0 - 1.2)) / 3)


# ---- the release -> grasp breakdown -------------------------------------------------------------
def test_the_breakdown_splits_the_idle_time_where_it_is_spent():
    # release 11.0, detected 11.15; the pre-grasp is blocked by the hand until 11.6 (a traversal-only
    # trajectory first), then a trajectory continuing it with the pre-grasp, grasp, close, lift
    log = log_with(t0=10.0, t_release=11.0, t_detect=11.15, t_grasp=13.0)
    log.definitive_trajectories = [
        (11.15, 11.25, ("traversal",), (11.25, 11.9)),
        (11.6, 11.7, ("pregrasp", "grasp", "close", "lift"), (11.9, 12.3, 12.55, 12.95, 13.4)),
    ]
    m = placement_metrics(log, GRID)
    assert m["bd_detect_s"] == pytest.approx(0.15)
    assert m["bd_hand_s"] == pytest.approx(0.45)
    assert m["bd_approach_s"] == pytest.approx(0.3)  # latency and the rest of the traversal
    assert m["bd_pregrasp_s"] == pytest.approx(0.4)
    assert m["bd_descend_s"] == pytest.approx(0.25)
    assert m["bd_close_s"] == pytest.approx(0.45)
    assert sum(m[k] for k in BREAKDOWN) == pytest.approx(m["idle_time"])


def test_a_descent_planned_again_after_the_pregrasp_ends_where_the_new_plan_ends_it():
    # the pre-grasp runs to 12.3; the rest is planned again at 12.35 (a replan around the person):
    # the descent ends at 12.75 as that plan has it, not at 12.55 as the first one had it
    log = log_with(t0=10.0, t_release=11.0, t_detect=11.15, t_grasp=13.0)
    log.definitive_trajectories = [
        (11.6, 11.7, ("pregrasp", "grasp", "close", "lift"), (11.9, 12.3, 12.55, 12.75, 13.2)),
        (12.35, 12.45, ("grasp", "close", "lift"), (12.45, 12.75, 12.95, 13.4)),
    ]
    m = placement_metrics(log, GRID)
    assert m["bd_pregrasp_s"] == pytest.approx(0.4)
    assert m["bd_descend_s"] == pytest.approx(0.45)
    assert m["bd_close_s"] == pytest.approx(0.25)
    # a pre-grasp planned alone (its descent waited for the hand), the descent a trajectory of its own
    log.definitive_trajectories = [
        (11.6, 11.7, ("pregrasp",), (11.9, 12.3)),
        (12.4, 12.5, ("grasp", "close", "lift"), (12.5, 12.75, 12.95, 13.4)),
    ]
    m = placement_metrics(log, GRID)
    assert (m["bd_pregrasp_s"], m["bd_descend_s"], m["bd_close_s"]) == pytest.approx((0.4, 0.45, 0.25))
    assert sum(m[k] for k in BREAKDOWN) == pytest.approx(m["idle_time"])


def test_no_breakdown_is_invented_without_a_pregrasp_trajectory():
    log = log_with(t0=10.0, t_release=11.0, t_detect=11.15, t_grasp=13.0)
    log.definitive_trajectories = [(11.15, 11.25, ("traversal",), (11.25, 11.9))]
    m = placement_metrics(log, GRID)
    assert not any(k in m for k in BREAKDOWN)


def test_a_timed_out_placement_says_how_far_it_got():
    log = PlacementLog(slot=(1, 2))
    assert "last events: none; planner: no status" in timeout_reason(log, 0, 60.0)
    for i, name in enumerate(("human_start", "left_ready", "release", "detected", "definitive")):
        log.record(name, float(i))
    log.planner_note = "definitive [1, 2] waiting for the hand"
    reason = timeout_reason(log, 3, 60.0)
    assert reason.startswith("placement 3 did not finish within 60.0 s of sim time")
    assert "left_ready 1.00, release 2.00, detected 3.00, definitive 4.00" in reason  # the last four
    assert "human_start" not in reason and "waiting for the hand" in reason
