"""The trial runner against the in-process workcell: a short trial in lockstep, its metrics in SQLite.

All four cores run in this process on the lockstep harness (studies/workcell.py): the simulator
without cameras, truth-mode perception reading the object truth, the shipped intent model and the
preemptive planner. Sim time runs at up to 5 x the wall clock. Whether the planner moves on a
prediction before the detection depends on the sensing noise (the runner's wall-clock polling
decides when each placement starts, so the noise differs from run to run): not asserted here
(tests/planner/test_end_to_end.py checks the planner with oracles).
"""
import pytest

from services.control.store import Store
from services.control.trials import TrialRunner, TrialSpec
from shared.runtime.config import Settings
from studies.workcell import InProcessWorkcell


def test_a_short_preemptive_trial_in_process_stores_each_placements_metrics(tmp_path):
    settings = Settings(sim={"cameras": False}, perception={"detection": {"source": "truth"}},
                        planner={"ompl_process": False})
    store = Store(tmp_path / "handover.db")
    spec = TrialSpec(mode="preemptive", slots=[(4, 6), (3, 8)], participant_seed=1, seed=0, sim_rate=5.0)
    trial_id = store.create_trial(spec.mode, spec.to_dict())
    with InProcessWorkcell(settings) as workcell:
        runner = TrialRunner(workcell, store, settings.grid)
        workcell.feed = runner.feed
        assert runner.run(trial_id, spec) == "done", store.trial(trial_id)["reason"]
    store.close()
    trial = Store(tmp_path / "handover.db").trial(trial_id)  # what the file kept
    assert trial["status"] == "done" and trial["reason"] is None
    placements = trial["placements"]
    assert [(p["idx"], p["slot_i"], p["slot_j"], p["status"]) for p in placements] == \
        [(0, 4, 6, "done"), (1, 3, 8, "done")]
    for p in placements:
        # a grasp happened, after the release, and the arm came back
        assert p["t0"] < p["t_release"] < p["t_detect"] < p["t_grasp"] < p["t_returned"], p
        assert p["response_time"] == pytest.approx(p["t_left_ready"] - p["t0"]) and p["response_time"] > 0
        assert p["start_to_grab"] == pytest.approx(p["t_grasp"] - p["t0"]) and p["start_to_grab"] > p["response_time"]
        assert p["idle_time"] == pytest.approx(p["t_grasp"] - p["t_release"])
        assert (p["true_i"], p["true_j"]) == (p["slot_i"], p["slot_j"])
        assert p["min_distance_m"] > 0  # never touched the person
        names = [e["name"] for e in trial["events"] if e["placement_idx"] == p["idx"]]
        # the simulator's events and the planner's statuses both reached the runner, in order
        assert names.index("human_start") < names.index("release") < names.index("definitive") \
            < names.index("grasp") < names.index("returned_ready"), names


class RecordingWorkcell(InProcessWorkcell):
    """The in-process workcell, keeping each safety record it hands the runner."""

    def __init__(self, settings):
        super().__init__(settings)
        self.records = []

    def safety_record(self):
        record = super().safety_record()
        self.records.append(record)
        return record


def test_a_placement_that_times_out_stores_the_simulators_whole_safety_record(tmp_path):
    """Under SSM the arm cannot pick a cube next to this participant's resting hand ([4, 6]; docs/safety.md's
    limits): the placement times out. Its stored safety record is the one the runner asked the simulator
    for at the timeout, not the one the last trial event carried (the person's placement_done, often
    before the arm's approach)."""
    settings = Settings(sim={"cameras": False, "safety": {"mode": "ssm", "v_h_mode": "monitored", "v_h_floor": 0.6}},
                        perception={"detection": {"source": "truth"}}, planner={"ompl_process": False})
    store = Store(tmp_path / "handover.db")
    spec = TrialSpec(mode="reactive", slots=[(4, 6)], participant_seed=9_000_001, seed=0, sim_rate=10.0)
    trial_id = store.create_trial(spec.mode, spec.to_dict())
    with RecordingWorkcell(settings) as workcell:
        runner = TrialRunner(workcell, store, settings.grid, placement_timeout_s=12.0)
        workcell.feed = runner.feed
        assert runner.run(trial_id, spec) == "failed"
    trial = store.trial(trial_id)
    store.close()
    assert "did not finish within 12.0 s" in trial["reason"], trial["reason"]
    (placement,) = trial["placements"]
    assert placement["outcome"] == "timeout"
    (record,) = workcell.records
    for field in ("min_sep_truth_m", "min_sep_perceived_m", "time_below_sp_s", "time_slowed_s", "time_stopped_s"):
        assert placement[field] == pytest.approx(record[field]), field
    carried = [e["data"]["safety"] for e in trial["events"]
               if e["placement_idx"] == 0 and isinstance((e.get("data") or {}).get("safety"), dict)][-1]
    # it holds what the events carried and whatever came after (in most runs the arm's approach to its
    # hover, slowed by the layer, after the person's placement_done: tests cannot make that certain, the
    # runner's wall-clock polling decides when the placement starts)
    for f in ("time_below_sp_s", "time_slowed_s", "time_stopped_s"):
        assert record[f] >= carried[f] - 1e-9, f
    for f in ("min_sep_truth_m", "min_sep_perceived_m", "min_sep_moving_truth_m"):
        assert record[f] <= carried[f] + 1e-9, f
