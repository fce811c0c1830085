"""The case study at scale (studies/study): its design, its determinism, the CLI, the local and Ray engines.

A tiny study (2 participants x 2 trials x 2 slots: 8 placements) runs for real: MuJoCo, the four
cores on the lockstep harness, the shipped intent checkpoint, spawned worker processes, SQLite. The
CLI's run (2 workers) is the reference the other engines and worker counts must reproduce placement
by placement.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from services.control.app import create_app
from services.control.store import Store
from services.control.trials import TrialRunner
from services.planner.collision import World
from services.planner.stomp import quintic_seed
from shared.runtime.config import Settings
from studies.study.analysis import analyse
from studies.study.config import TRAINING_SEEDS, StudyConfig, plan
from studies.study.report import FIGURES
from studies.study.runner import run_study
from studies.study.trial import ForkedOmpl, _goal_cache
from tools.cli import main as handover

TINY = {"participants": 2, "trials": 2, "slots": 2}


def test_the_default_plan_is_the_papers_design_on_held_out_people():
    config = StudyConfig()
    jobs = plan(config)
    assert (config.participants, config.trials, config.slots, config.placements) == (15, 6, 11, 990)
    assert len(jobs) == 90
    assert len({job.slots for job in jobs}) == 1 and len(jobs[0].slots) == 11  # the same slots for everyone
    for p in range(15):
        modes = [job.mode for job in jobs if job.participant == p]
        first = "preemptive" if p % 2 == 0 else "reactive"  # counterbalanced start
        assert modes == [first, *{"preemptive": ["reactive"], "reactive": ["preemptive"]}[first]] * 3
    seeds = {job.participant_seed for job in jobs}
    assert len(seeds) == 15 and not any(TRAINING_SEEDS[0] <= s <= TRAINING_SEEDS[1] for s in seeds)
    assert len({job.seed for job in jobs}) == 90  # every trial its own reset, placement and noise seeds
    assert plan(config) == jobs and plan(StudyConfig(seed=1)) != jobs  # seeded


@pytest.mark.parametrize("options, message", [
    ({"trials": 3}, "trials must be even"),
    ({"participant_seed_base": 3_500_000}, "overlap the intent training people"),
    ({"participant_seed_base": 3_100_000 - 150, "participants": 1}, "could overlap the intent training people"),
    ({"gamma": float("nan")}, "finite"),
    ({"participants": 10_000}, "less than or equal to 200"),
    ({"planner": "rrt"}, "stomp"),
    ({"sparticipants": 2}, "Extra inputs are not permitted"),
])
def test_bad_study_options_are_refused_with_a_reason(options, message):
    with pytest.raises(ValidationError, match=message):
        StudyConfig(**options)


def test_every_intent_session_set_draws_its_people_from_the_seeds_a_study_refuses():
    from studies.intent.sessions import SETS

    for name, spec in SETS.items():
        if name == "tiny":  # the commands' smoke-test set: no shipped model is trained on it
            continue
        first, last = spec.seed * 100_000, spec.seed * 100_000 + spec.participants - 1
        assert TRAINING_SEEDS[0] <= first and last <= TRAINING_SEEDS[1], name


def test_the_schema_refuses_exactly_the_participant_seed_bases_the_validator_refuses():
    """The HTTP API's schema (POST /studies) says which bases are refused, so a schema-valid study is accepted."""
    refused = StudyConfig.model_json_schema()["properties"]["participant_seed_base"]["not"]
    lo, hi = refused["minimum"], refused["maximum"]
    assert lo <= TRAINING_SEEDS[0] - 199 and hi >= TRAINING_SEEDS[1]  # 200 participants from lo-1 miss them
    for base in (lo, hi, (lo + hi) // 2):
        with pytest.raises(ValidationError):
            StudyConfig(participant_seed_base=base, participants=1)
    for base in (lo - 1, hi + 1):
        StudyConfig(participant_seed_base=base, participants=200)


def test_the_forked_ompl_fallback_finds_the_same_path_on_every_call():
    settings = Settings()
    goals = _goal_cache(settings.model_dump_json(include={"grid", "planner"}))
    wall = np.array([[x, 0.0, z] for x in np.arange(0.50, 1.1, 0.08) for z in np.arange(0.0, 0.45, 0.08)])
    world = World().with_obstacles(spheres=wall, sphere_r=np.full(len(wall), 0.06))
    q0, qg = goals.goal("traverse", (3, 1)), goals.goal("traverse", (3, 8))
    assert not world.path_valid(quintic_seed(q0, qg, 32, 1.0))  # a real search, not a straight line
    ompl = ForkedOmpl(seed=0)
    first, second = ompl.solve(world, q0, qg, 5.0), ompl.solve(world, q0, qg, 5.0)
    assert first.path is not None and len(first.path) > 2
    np.testing.assert_array_equal(first.path, second.path)


def test_pairs_and_gains_follow_the_design():
    def row(p, trial, mode, idx, response, grab, err=None):
        return {"participant": p, "trial": trial, "mode": mode, "idx": idx, "slot_i": 1, "slot_j": idx,
                "status": "done", "response_time": response, "start_to_grab": grab, "pred_err_cells": err,
                "pred_dx_cells": err, "pred_dy_cells": 0.0 if err is not None else None,
                "pred_err_m": None if err is None else 0.08 * err, "min_distance_m": 0.3}
    rows = []
    for p in range(6):
        rows += [row(p, 0, "reactive", 0, 2.0 + 0.1 * p, 4.0 + 0.1 * p),
                 row(p, 1, "preemptive", 0, 0.8 + 0.1 * p, 3.2 + 0.1 * p, err=float(p % 2))]
    a = analyse(rows)
    rt, sg = a["overall"]["response_time"], a["overall"]["start_to_grab"]
    assert rt["n_pairs"] == 6 and rt["gain_s"] == pytest.approx(1.2) and sg["gain_s"] == pytest.approx(0.8)
    assert rt["gain_share"] == pytest.approx(1.2 / 2.25) and a["utilisation"] == pytest.approx(0.8 / 1.2)
    assert rt["wilcoxon_p"] == pytest.approx(0.03125)  # six pairs, all one way: 2 / 2**6
    assert a["prediction_error"]["pred_err_cells"]["mean"] == pytest.approx(0.5)
    # goals: response gain 53 % >= 50 %, start-to-grab gain 19 % < 30 %, utilisation 67 % < 90 %, error 0.5 <= 1
    assert [g["met"] for g in a["goals"]] == [True, False, False, True]


@pytest.fixture(scope="module")
def cli_study(tmp_path_factory):
    """The tiny study through `handover study`, 2 workers: its folder, store and JSON."""
    out = tmp_path_factory.mktemp("study")
    db = out / "handover.db"
    rc = handover(["study", *[f"--{k}={v}" for k, v in TINY.items()], "--workers=2", f"--out={out}",
                   f"--db={db}", "--no-progress"])
    return out, db, rc, json.loads((out / "study.json").read_text())


def test_a_tiny_study_through_the_cli_stores_every_placement_and_writes_the_report(cli_study):
    out, db, rc, data = cli_study
    assert rc == 0
    rows = data["placements"]
    assert len(rows) == 8 and all(r["status"] == "done" for r in rows), [r["reason"] for r in rows]
    for r in rows:
        assert 0 < r["response_time"] < r["start_to_grab"] and r["min_distance_m"] > 0
        assert (r["true_i"], r["true_j"]) == (r["slot_i"], r["slot_j"])
    assert {r["mode"] for r in rows if r["participant"] == 0 and r["trial"] == 0} == {"preemptive"}
    assert {r["mode"] for r in rows if r["participant"] == 1 and r["trial"] == 0} == {"reactive"}
    for name in FIGURES:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (out / "report.md").read_text()
    assert "| response-time gain (paired mean) |" in report and "fig5_times.png" in report
    # the control service's store: the study and its trials, seen through the HTTP API
    store = Store(db)
    try:
        settings = Settings(control={"db": str(db)})
        client = TestClient(create_app(settings, store, TrialRunner(None, store, settings.grid), lambda: {}))
        trials = client.get("/trials").json()
        assert len(trials) == 4 and all(t["status"] == "done" and t["placements_done"] == 2 for t in trials)
        metrics = client.get("/metrics").json()["by_mode"]
        assert metrics["preemptive"]["placements"] == metrics["reactive"]["placements"] == 4
        study = client.get(f"/studies/{data['run']['study_id']}").json()
        assert study["status"] == "done" and study["placements_done"] == 8 and study["trials_done"] == 4
        assert study["summary"]["analysis"]["placements"]["pairs"] == 4
    finally:
        store.close()


def test_results_per_placement_do_not_depend_on_the_number_of_workers(cli_study, tmp_path):
    _, _, _, reference = cli_study
    summary = run_study(StudyConfig(**TINY), tmp_path, workers=1, progress=False)
    rows = json.loads((tmp_path / "study.json").read_text())["placements"]
    assert summary["run"]["workers"] == 1
    assert rows == reference["placements"]


def test_the_ray_engine_on_a_local_instance_gives_the_local_results_and_shuts_down(cli_study, tmp_path):
    ray = pytest.importorskip("ray")
    _, _, _, reference = cli_study
    run_study(StudyConfig(**TINY), tmp_path, engine="ray", workers=2, progress=False)
    assert not ray.is_initialized()
    assert json.loads((tmp_path / "study.json").read_text())["placements"] == reference["placements"]


def test_an_ablation_runs_one_study_per_variant_and_tabulates_them(tmp_path):
    db = tmp_path / "handover.db"
    rc = handover(["study", "--ablation=planner", "--participants=1", "--trials=2", "--slots=1", "--workers=2",
                   f"--out={tmp_path}", f"--db={db}", "--no-progress"])
    rows = json.loads((tmp_path / "ablation.json").read_text())["rows"]
    assert rc == 0 and [r["variant"] for r in rows] == ["stomp", "stomp-only", "ompl-only"]
    assert all(r["placements"] == 2 and r["failed"] == 0 for r in rows)
    table = (tmp_path / "ablation.md").read_text()
    assert all(f"| {v} |" in table for v in ("stomp", "stomp-only", "ompl-only"))
    store = Store(db)
    try:
        assert [s["config"]["planner"] for s in store.studies()] == ["stomp", "stomp-only", "ompl-only"]
    finally:
        store.close()


def test_the_stages_option_switches_the_planners_blending_and_is_an_ablation():
    from studies.study.ablation import variants
    from studies.study.config import settings_overrides

    assert settings_overrides(StudyConfig(stages="blended"))["planner"]["blend_stages"] is True
    assert settings_overrides(StudyConfig(stages="sequential"))["planner"]["blend_stages"] is False
    # not given: the settings' own choice stands (e.g. --set planner.blend_stages=true)
    assert settings_overrides(StudyConfig(), {"planner": {"blend_stages": True}})["planner"]["blend_stages"] is True
    assert {k: v.stages for k, v in variants("stages", StudyConfig()).items()} == \
        {"sequential": "sequential", "blended": "blended"}


def test_the_trigger_option_switches_the_planners_rule_turns_on_intents_posterior_and_is_an_ablation():
    from studies.study.ablation import variants
    from studies.study.config import settings_overrides

    posterior = Settings(**settings_overrides(StudyConfig(trigger="posterior")))
    assert posterior.planner.trigger == "posterior" and posterior.intent.posterior is True
    paper = Settings(**settings_overrides(StudyConfig(trigger="paper")))
    assert paper.planner.trigger == "paper" and paper.intent.posterior is False
    assert Settings(**settings_overrides(StudyConfig())).planner.trigger == "paper"  # the default
    assert {k: v.trigger for k, v in variants("trigger", StudyConfig()).items()} == \
        {"paper": "paper", "posterior": "posterior"}


def test_a_single_cue_study_runs_the_shipped_model_trained_on_that_cue_alone():
    from services.intent.checkpoint import Checkpoint
    from studies.intent.train import feature_columns
    from studies.study.config import settings_overrides

    for cue in ("gesture", "gaze"):
        path = settings_overrides(StudyConfig(features=cue))["intent"]["checkpoint"]
        ckpt = Checkpoint.load(path)
        assert ckpt.train["features"] == cue and ckpt.shape == (5, 10)
        assert list(ckpt.normalizer.columns) == list(feature_columns(cue))
    assert "checkpoint" not in settings_overrides(StudyConfig()).get("intent", {})
    # the ablation's both-cue row is the same recipe on the same core sessions as the single-cue models
    core = Checkpoint.load(settings_overrides(StudyConfig(features="core"))["intent"]["checkpoint"])
    assert core.train["features"] == "all" and core.dataset["train"] == ckpt.dataset["train"] == "train"


def test_a_single_cue_study_runs_every_trial_on_that_model(tmp_path):
    from services.intent.checkpoint import cue_checkpoint
    from studies.study.runner import sha256

    summary = run_study(StudyConfig(participants=1, trials=2, slots=1, features="gesture"), tmp_path, workers=1,
                        progress=False)
    assert summary["run"]["checkpoint_sha256"] == sha256(cue_checkpoint("gesture", 5, 10))
    assert summary["analysis"]["placements"]["done"] == 2 and not summary["run"]["trials_failed"]


def test_a_single_cue_study_on_a_grid_with_no_such_model_is_refused_with_the_reason(tmp_path, capsys):
    from studies.study.runner import preflight

    with pytest.raises(ValueError, match="no shipped gaze-only intent checkpoint for a 4x4 grid"):
        preflight(StudyConfig(features="gaze", grid=(4, 4)))
    with pytest.raises(ValueError, match="no shipped core-trained intent checkpoint for a 4x4 grid"):
        preflight(StudyConfig(features="core", grid=(4, 4)))
    assert handover(["study", "--features=gesture", "--grid=4x4", f"--out={tmp_path}", "--no-progress"]) == 2
    assert "gesture-only" in capsys.readouterr().err


def test_a_stopped_study_is_marked_aborted_and_leaves_no_worker_behind(tmp_path):
    import multiprocessing
    import threading

    from studies.study.runner import StudyStopped

    stop = threading.Event()
    store = Store(tmp_path / "handover.db")
    try:
        with pytest.raises(StudyStopped, match="after 1 of 8 trials"):
            run_study(StudyConfig(participants=2, trials=4, slots=1), tmp_path, store=store, workers=2,
                      progress=False, stop=stop, on_trial=lambda res: stop.set())
        (study,) = store.studies()
        assert study["status"] == "aborted" and study["trials_done"] == 1
    finally:
        store.close()
    assert multiprocessing.active_children() == []


def _children(pid: int) -> list[int]:
    """The live processes whose parent is ``pid`` (from /proc)."""
    import os

    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                out.append(int(entry))
    return out


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie waiting for its reaper does not)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_a_killed_study_leaves_no_trial_worker_behind(tmp_path, sig):
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    study = subprocess.Popen([sys.executable, "-m", "studies.study", "--participants=1", "--trials=2", "--slots=4",
                              "--workers=2", f"--out={tmp_path}", f"--db={tmp_path / 'h.db'}", "--no-progress"],
                             cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while len(workers := _children(study.pid)) < 2:  # the trial workers (and the resource tracker)
            assert study.poll() is None and time.monotonic() < deadline, "the study started no workers"
            time.sleep(0.1)
        time.sleep(2.0)  # into the trials
        study.send_signal(getattr(signal, sig))
        study.wait(timeout=10)
        deadline = time.monotonic() + 5.0
        while (left := [p for p in workers if _alive(p)]) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not left, f"trial workers {left} outlived the study killed with {sig}"
    finally:
        if study.poll() is None:
            study.kill()
            study.wait()
