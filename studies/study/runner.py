"""Run a whole study: plan its trials, run them on an engine, store them, write the JSON file and the report.

    summary = run_study(StudyConfig(participants=2, trials=2, slots=2), out_dir, store=Store(db))

1. The intent checkpoint is resolved once (``intent.checkpoint`` or the shipped one for the grid) and,
   unless given explicitly, copied into ``out_dir`` so that every trial uses the same model even when
   the shipped file is replaced while the study runs; each trial checks its sha256.
2. `plan` lists the trials; `run_jobs` runs them (local processes or Ray) and yields each as it ends.
3. Each finished trial goes whole into the store (``add_finished_trial``, linked to the study), so GET
   /trials, GET /metrics and GET /studies/{id} see the study grow; a tqdm bar counts placements.
4. ``out_dir/study.json``: the options, the run, every placement's metrics (study order) and the
   analysis; ``out_dir/report.md`` and the figures (report.py).
"""
from __future__ import annotations

import hashlib
import json
import shutil
import threading
import time
from collections.abc import Callable
from contextlib import closing
from pathlib import Path
from typing import Any

from tqdm import tqdm

from services.control.store import Store
from shared.runtime.config import Settings
from studies.study.analysis import analyse
from studies.study.config import StudyConfig, plan, settings_overrides
from studies.study.engines import default_workers, run_jobs
from studies.study.report import write_report
from studies.study.trial import INTENT_CHARGE_S, PERCEPTION_CHARGE_S


class StudyStopped(Exception):
    pass


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def preflight(config: StudyConfig, base_settings: dict[str, Any] | None = None) -> None:
    """Raise ValueError (with the reason) when the study cannot run: settings that do not validate, or
    no intent checkpoint for its grid (or one trained on other cells)."""
    from pydantic import ValidationError

    from services.intent.predictor import IntentPredictor

    try:
        settings = Settings(**settings_overrides(config, base_settings))
        IntentPredictor(settings)
    except (ValidationError, FileNotFoundError) as exc:
        raise ValueError(str(exc)) from exc


def snapshot_checkpoint(base: dict[str, Any], out_dir: Path) -> tuple[dict[str, Any], Path, str]:
    """``base`` with ``intent.checkpoint`` pointing at the model every trial will use (a copy in
    ``out_dir`` of the shipped one, or the one given), that path and its sha256."""
    from services.intent.checkpoint import find_checkpoint

    settings = Settings(**base)
    given = settings.intent.checkpoint
    path = find_checkpoint(given, settings.grid.n, settings.grid.m)
    if given is None:
        out_dir.mkdir(parents=True, exist_ok=True)
        copy = out_dir / "intent-checkpoint.pt"
        shutil.copyfile(path, copy)
        path = copy
    base = {**base, "intent": {**base.get("intent", {}), "checkpoint": str(Path(path).resolve())}}
    return base, Path(path), sha256(path)


def placement_rows(result: dict[str, Any]) -> list[dict[str, Any]]:
    """One flat row per placement of a trial result (the study's JSON file and analysis read these)."""
    job = result["job"]
    return [{"participant": job.participant, "participant_seed": job.participant_seed, "trial": job.trial,
             "study_trial": job.study_trial, "mode": job.mode, "trial_seed": job.seed, "idx": p["idx"],
             "slot_i": p["slot"][0], "slot_j": p["slot"][1], "status": p["status"], "reason": p["reason"],
             **p["metrics"]} for p in result["placements"]]


def rewrite_report(out_dir: Path | str) -> Path:
    """Analyse ``out_dir/study.json`` again and rewrite its report (after a change of the analysis)."""
    out_dir = Path(out_dir)
    data = json.loads((out_dir / "study.json").read_text())
    analysis = analyse(data["placements"], data["run"].get("safety", {}).get("static_m"))
    report = write_report(data["placements"], analysis, data["config"], out_dir, data["run"])
    data["analysis"] = analysis
    (out_dir / "study.json").write_text(json.dumps(data, indent=1))
    return report


def run_study(config: StudyConfig, out_dir: Path | str, *, store: Store | None = None, study_id: int | None = None,
              engine: str = "local", workers: int | None = None, address: str | None = None,
              base_settings: dict[str, Any] | None = None, progress: bool = True,
              on_trial: Callable[[dict[str, Any]], None] | None = None,
              stop: threading.Event | None = None) -> dict[str, Any]:
    """Run the study; returns its summary (the analysis plus the run's facts). With ``store``, the
    study and each trial are written there (``study_id``: a study row created beforehand). Setting
    ``stop`` ends it early (`StudyStopped`; the study is marked ``aborted``)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    workers = workers or default_workers()
    if store is not None and study_id is None:
        study_id = store.create_study(config.model_dump(mode="json"), config.participants * config.trials,
                                      config.placements, str(out_dir))
    t0 = time.perf_counter()
    try:
        preflight(config, base_settings)
        # the settings with the study's options first: a single-cue study resolves its own model
        base, checkpoint, digest = snapshot_checkpoint(settings_overrides(config, base_settings), out_dir)
        jobs = plan(config, base)
        jobs = [job.with_checkpoint(digest) for job in jobs]
        if store is not None:
            store.set_study_status(study_id, "running")
        results: list[dict[str, Any]] = []
        bar = tqdm(total=config.placements, unit="placement", disable=not progress, desc="study", smoothing=0.1)
        with bar, closing(run_jobs(jobs, engine, workers, address, stop)) as finished:
            for res in finished:
                results.append(res)
                bar.update(len(res["job"].slots))
                failed = sum(r["status"] != "done" for r in results)
                if failed:
                    bar.set_postfix(failed_trials=failed)
                if store is not None:
                    job = res["job"]
                    spec = {"study": study_id, "participant": job.participant, "participant_seed": job.participant_seed,
                            "trial": job.trial, "slots": [list(s) for s in job.slots], "seed": job.seed,
                            "planner": job.planner, "style": job.style, "runner": "lockstep"}
                    store.add_finished_trial(job.mode, spec, res["status"], res["reason"], res["placements"], study_id)
                if on_trial is not None:
                    on_trial(res)
        if stop is not None and stop.is_set():
            raise StudyStopped(f"the study was stopped after {len(results)} of {len(jobs)} trials")
        wall = time.perf_counter() - t0
        results.sort(key=lambda r: r["job"].study_trial)
        rows = [row for r in results for row in placement_rows(r)]
        settings = Settings(**jobs[0].settings)
        from services.planner.grasp import grasp_gripper
        from services.robot_sim.safety import SpeedSeparationMonitor

        monitor = SpeedSeparationMonitor(settings.sim.safety, settings.perception.sensing.keypoint_noise_m)
        analysis = analyse(rows, monitor.static_m)
        meta = {"engine": engine, "workers": workers, "address": address, "wall_s": wall, "study_id": study_id,
                "checkpoint": str(checkpoint), "checkpoint_sha256": digest,
                "intent_charge_s": INTENT_CHARGE_S, "perception_charge_s": PERCEPTION_CHARGE_S,
                "planner_charge_s": settings.planner.start_latency_s,
                "motion_preset": settings.motion.preset,
                "trigger": {"rule": settings.planner.trigger, "gamma": settings.planner.gamma,
                            "posterior_target": settings.planner.posterior_target},
                "stages": "blended" if settings.planner.blend_stages else "sequential",
                "grasp_close_s": grasp_gripper(settings.planner).close_s,
                "close_lead_s": grasp_gripper(settings.planner).lead_s,
                "gripper_preshape": settings.planner.gripper_preshape,
                "placements_per_s": len(rows) / wall if wall > 0 else None,
                "safety": {"mode": settings.sim.safety.mode, "v_h": settings.sim.safety.v_h,
                           "v_h_mode": settings.sim.safety.v_h_mode,
                           "static_m": monitor.static_m, "z_d_m": monitor.z_d_m},
                "trials_failed": [{"study_trial": r["job"].study_trial, "reason": r["reason"]}
                                  for r in results if r["status"] != "done"]}
        config_json = config.model_dump(mode="json")
        report = write_report(rows, analysis, config_json, out_dir, meta)
        summary = {"config": config_json, "run": meta, "analysis": analysis, "report": str(report)}
        (out_dir / "study.json").write_text(json.dumps({**summary, "placements": rows}, indent=1))
        if store is not None:
            store.set_study_status(study_id, "done", summary=summary)
        return summary
    except StudyStopped as exc:
        if store is not None:
            store.set_study_status(study_id, "aborted", str(exc))
        raise
    except BaseException as exc:
        if store is not None:
            store.set_study_status(study_id, "failed", f"{type(exc).__name__}: {exc}")
        raise
