"""What a study is: `StudyConfig` (validated options, the paper's defaults) and its plan of trial jobs.

The defaults follow the paper's case study: 15 participants, 6 trials each alternating the two
modes (participant 0 starts preemptive, participant 1 reactive, and so on: counterbalanced), the
same 11 random slots, in the same order, for everyone. Participants are held out from the intent
model's training: participant k has seed ``participant_seed_base + k`` (default 9_000_000), and the
intent training sets draw their people from seeds 3_100_000 to 5_299_999, a range a study refuses.

`plan(config)` lists one `TrialJob` per trial; a trial's seed (its reset, placements and sensing
noise) is drawn from ``(seed, participant, trial)`` alone, so no job depends on another's outcome
or on which process runs it. The options that change a run map to settings (`settings_overrides`):
grid, perception mode, ``gamma`` and ``stages`` (planner), ``h`` and ``eps`` (intent's weighted history), ``safety``,
``v_h``, ``v_h_mode`` and ``v_h_floor`` (robot_sim's speed and separation monitoring, docs/safety.md), and ``features`` (a shipped
intent model that sees one cue only, for the paper's gesture/gaze ablation).
"""
from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from services.control.trials import random_slots
from shared.runtime.config import Settings
from studies.study.trial import PLANNERS, TrialJob

MAX_SEED = 2**32 - 1
#: participant seeds the intent training sets use (studies/intent/sessions.py); a study stays out of them
TRAINING_SEEDS = (3_100_000, 5_299_999)
MAX_PARTICIPANTS = 200
#: participant seed bases a study refuses: with up to MAX_PARTICIPANTS people from the base, one of
#: them could be a training person (a fixed range, so that the OpenAPI schema can say it exactly)
REFUSED_SEED_BASES = (TRAINING_SEEDS[0] - MAX_PARTICIPANTS + 1, TRAINING_SEEDS[1])
MODES = ("preemptive", "reactive")
GridSide = Annotated[int, Field(ge=2, le=40)]  # cells per side of a study's grid
STAGES = ("sequential", "blended")


class StudyConfig(BaseModel):
    """The options of one study (unknown keys are refused; every number is finite and bounded)."""

    model_config = ConfigDict(extra="forbid")

    participants: int = Field(15, ge=1, le=MAX_PARTICIPANTS, description="held-out simulated participants")
    trials: int = Field(6, ge=2, le=40, json_schema_extra={"multipleOf": 2},
                        description="trials per participant, alternating the modes (even)")
    slots: int = Field(11, ge=1, le=60, description="random slots per trial, the same for everyone")
    grid: tuple[GridSide, GridSide] | None = Field(None, description="n x m grid (default: the settings'; intent "
                                                                     "needs a checkpoint of that shape)")
    perception: Literal["truth", "camera"] = Field(
        "truth", description="truth: the skeleton through perception's sensing model, cubes from the object "
                             "truth; camera: keypoints and cubes from rendered RGB-D frames (slow)")
    gamma: float | None = Field(None, ge=0, le=1, allow_inf_nan=False, description="planner.gamma (p_hat limit)")
    h: int | None = Field(None, ge=1, le=100, description="intent.history: maps in the weighted prediction")
    eps: float | None = Field(None, ge=0, lt=1, allow_inf_nan=False, description="intent.decay per older map")
    features: Literal["all", "core", "gesture", "gaze"] = Field(
        "all", description="the cues intent sees: all (the settings' checkpoint); core (both cues, the shipped "
                           "model trained on the core population, as the single-cue ones are); or the shipped "
                           "gesture-only or gaze-only model")
    planner: Literal[PLANNERS] = Field("stomp", description="stomp (OMPL fallback), stomp-only, ompl-only")
    stages: Literal[STAGES] | None = Field(
        None, description="the definitive action's motions: sequential (the paper's, each to rest) or blended "
                          "(planner.blend_stages: through the stage goals without stopping)")
    trigger: Literal["paper", "posterior"] | None = Field(
        None, description="planner.trigger: the paper's p_hat > gamma, or with the per-cell posterior's "
                          "probability of the cell within tolerance (intent.posterior on)")
    safety: Literal["off", "ssm"] = Field("off", description="robot_sim's speed and separation monitoring "
                                          "(sim.safety.mode): off records only, ssm slows and stops the arm")
    v_h: float | None = Field(None, ge=0, le=3, allow_inf_nan=False,
                              description="sim.safety.v_h: the person's speed towards the robot in S_p, m/s")
    v_h_mode: Literal["constant", "monitored"] | None = Field(
        None, description="sim.safety.v_h_mode: constant v_h, or the person's monitored speed towards the arm")
    v_h_floor: float | None = Field(None, ge=0, le=3, allow_inf_nan=False,
                                    description="sim.safety.v_h_floor: monitored, the least speed towards the arm, m/s")
    seed: int = Field(0, ge=0, le=MAX_SEED, description="seed of the slots and of every trial")
    participant_seed_base: int = Field(
        9_000_000, ge=0, le=MAX_SEED - MAX_PARTICIPANTS,
        json_schema_extra={"not": {"minimum": REFUSED_SEED_BASES[0], "maximum": REFUSED_SEED_BASES[1]}},
        description=f"participant k is population seed base + k; not within {REFUSED_SEED_BASES[0]}.."
                    f"{REFUSED_SEED_BASES[1]} (its people could be the intent model's training people)")

    @model_validator(mode="after")
    def _check(self) -> "StudyConfig":
        if self.trials % 2:
            raise ValueError(f"trials must be even (pairs of one preemptive and one reactive), not {self.trials}")
        lo, hi = REFUSED_SEED_BASES
        if lo <= self.participant_seed_base <= hi:
            raise ValueError(f"participant_seed_base {self.participant_seed_base} lies within {lo}..{hi}: its "
                             f"people (up to {MAX_PARTICIPANTS}) could overlap the intent training people "
                             f"{TRAINING_SEEDS[0]}..{TRAINING_SEEDS[1]}; choose another participant_seed_base")
        return self

    @property
    def placements(self) -> int:
        return self.participants * self.trials * self.slots


def settings_overrides(config: StudyConfig, base: dict[str, Any] | None = None) -> dict[str, Any]:
    """The settings (as ``Settings(**...)`` keywords) a study's trials run under: ``base`` (e.g. the
    service's), no realtime pacing, cameras only in camera mode, in-process OMPL, and the options."""
    out: dict[str, Any] = {k: dict(v) if isinstance(v, dict) else v for k, v in (base or {}).items()}

    def section(name: str) -> dict[str, Any]:
        return out.setdefault(name, {})

    camera = config.perception == "camera"
    section("sim")["cameras"] = camera
    perception = section("perception")
    perception["source"] = config.perception
    perception["detection"] = {**perception.get("detection", {}), "source": config.perception}
    section("planner")["ompl_process"] = False
    if config.gamma is not None:
        section("planner")["gamma"] = config.gamma
    if config.stages is not None:
        section("planner")["blend_stages"] = config.stages == "blended"
    if config.trigger is not None:
        section("planner")["trigger"] = config.trigger
        section("intent")["posterior"] = config.trigger == "posterior" or section("intent").get("posterior", False)
    if config.h is not None:
        section("intent")["history"] = config.h
    if config.eps is not None:
        section("intent")["decay"] = config.eps
    if config.grid is not None:
        section("grid").update(n=config.grid[0], m=config.grid[1])
    safety = section("sim")["safety"] = dict(section("sim").get("safety", {}))
    safety["mode"] = config.safety
    if config.v_h is not None:
        safety["v_h"] = config.v_h
    if config.v_h_mode is not None:
        safety["v_h_mode"] = config.v_h_mode
    if config.v_h_floor is not None:
        safety["v_h_floor"] = config.v_h_floor
    if config.features != "all":
        from services.intent.checkpoint import core_checkpoint, cue_checkpoint

        grid = Settings(**out).grid
        path = core_checkpoint(grid.n, grid.m) if config.features == "core" else \
            cue_checkpoint(config.features, grid.n, grid.m)
        section("intent")["checkpoint"] = str(path)
    return out


def trial_seed(seed: int, participant: int, trial: int) -> int:
    """A 32-bit seed for one trial, independent of every other trial's."""
    return int(np.random.SeedSequence([seed, participant, trial]).generate_state(1)[0])


def plan(config: StudyConfig, base: dict[str, Any] | None = None) -> list[TrialJob]:
    """The study's trials, participant-major; Settings are validated here, once, not in the workers."""
    overrides = settings_overrides(config, base)
    settings = Settings(**overrides)
    slots = tuple(tuple(s) for s in random_slots(settings.grid, config.slots, config.seed))
    jobs = []
    for p in range(config.participants):
        for k in range(config.trials):
            jobs.append(TrialJob(
                study_trial=len(jobs), participant=p, participant_seed=config.participant_seed_base + p, trial=k,
                mode=MODES[(p + k) % 2], slots=slots, seed=trial_seed(config.seed, p, k), settings=overrides,
                planner=config.planner))
    return jobs
