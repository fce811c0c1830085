"""Typed configuration shared by every service.

One `Settings` object holds the workcell name, the placement grid, the Zenoh endpoints, the stream
rates and one section per service. Values come, lowest priority first, from:

1. the defaults below,
2. a TOML config file (``--config FILE`` or ``HANDOVER_CONFIG=FILE``),
3. environment variables ``HANDOVER_<SECTION>__<FIELD>`` (e.g. ``HANDOVER_GRID__N=10``,
   ``HANDOVER_WORKCELL=wc1``; lists and objects as JSON),
4. command-line overrides ``--set section.field=value`` (value parsed as JSON when it parses,
   else taken as a string).

Services call `load_settings(argv)`; tests build `Settings(...)` directly.
"""
from __future__ import annotations

import argparse
import json
import os
from contextvars import ContextVar
from pathlib import Path
from typing import Any, Literal, Sequence

from pydantic import BaseModel, Field, field_validator
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict, TomlConfigSettingsSource


#: the config file named by --config for the settings being built (never written to os.environ)
_CONFIG_FILE: ContextVar[str | None] = ContextVar("handover_config_file", default=None)


class GridConfig(BaseModel):
    """The n x m placement grid on the table, in the world (= robot base) frame."""

    n: int = Field(5, ge=1, le=100, description="cells along x (away from the robot)")
    m: int = Field(10, ge=1, le=200, description="cells along y")
    cell: float = Field(0.08, gt=0.0, le=0.5, description="cell edge length, metres")
    x0: float = Field(0.45, description="x of the grid's near edge (robot side), metres")
    y_center: float = Field(0.0, description="y of the grid's centre line, metres")
    table_z: float = Field(0.0, description="height of the table top in the world frame, metres")

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n, self.m)

    def cell_center(self, i: int, j: int) -> tuple[float, float]:
        """World (x, y) of the centre of cell (i, j)."""
        x = self.x0 + (i + 0.5) * self.cell
        y = self.y_center - 0.5 * self.m * self.cell + (j + 0.5) * self.cell
        return (x, y)

    def cell_of(self, x: float, y: float) -> tuple[int, int] | None:
        """The cell containing world point (x, y), or None when it is off the grid."""
        i = int((x - self.x0) // self.cell)
        j = int((y - (self.y_center - 0.5 * self.m * self.cell)) // self.cell)
        if 0 <= i < self.n and 0 <= j < self.m:
            return (i, j)
        return None

    def contains(self, i: int, j: int) -> bool:
        return 0 <= i < self.n and 0 <= j < self.m


class ZenohConfig(BaseModel):
    """How a service joins the Zenoh network.

    - ``client`` (default): connect to the router(s) in ``connect`` (default: ``router``).
    - ``peer``: listen on ``listen`` and connect to ``connect``; scouting stays off.
    - ``file``: a full Zenoh JSON5 config file (multi-host deployments), used as is.
    Multicast scouting is always disabled unless a config file enables it.
    """

    mode: Literal["client", "peer"] = "client"
    router: str = "tcp/127.0.0.1:7447"
    connect: list[str] | None = None
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    file: Path | None = None
    shared_memory: bool = True

    @property
    def connect_endpoints(self) -> list[str]:
        return list(self.connect) if self.connect is not None else [self.router]


class RatesConfig(BaseModel):
    robot_state_hz: float = Field(100.0, gt=0)
    skeleton_hz: float = Field(30.0, gt=0)
    camera_hz: float = Field(30.0, gt=0)
    heartbeat_s: float = Field(0.5, gt=0)
    heartbeat_timeout_s: float = Field(2.0, gt=0)


class SimConfig(BaseModel):
    mode: Literal["realtime", "lockstep"] = "realtime"
    rate: float = Field(1.0, gt=0, le=100, description="sim seconds per wall second in realtime mode")
    timestep: float = Field(0.002, gt=0, le=0.01)
    cameras: bool = True
    camera_width: int = Field(320, ge=16, le=1920)
    camera_height: int = Field(240, ge=16, le=1080)
    watchdog_s: float = Field(1.0, gt=0, description="decelerate when no planner message (trajectory, status, "
                              "heartbeat) arrives for this long (sim s) mid-motion")


class SensingConfig(BaseModel):
    """Truth-mode sensing model: what a depth camera + pose estimator does to the true skeleton."""

    seed: int = 0
    keypoint_noise_m: float = Field(0.02, ge=0, description="std per axis of keypoint position noise")
    noise_corr_s: float = Field(0.1, ge=0, description="AR(1) time constant of the noise; 0 = white")
    head_noise_deg: float = Field(3.0, ge=0, description="std per axis of head orientation noise")
    dropout_prob: float = Field(0.03, ge=0, le=1, description="per keypoint per frame: keypoint missing")
    frame_drop_prob: float = Field(0.02, ge=0, le=1, description="per frame: the whole frame is lost")
    swap_prob: float = Field(0.01, ge=0, le=1, description="per frame: palm and elbow swapped")
    latency_s: float = Field(0.033, ge=0, le=1.0, description="age of the measurement when it is output")


class DetectionConfig(BaseModel):
    """Overhead-camera cube detection (services/perception/detection.py)."""

    source: Literal["camera", "truth"] = Field("camera", description="truth: from sim/objects (no rendering)")
    camera: str = "overhead"
    debounce_frames: int = Field(5, ge=1, description="consecutive resting frames before `detected`")
    clear_frames: int = Field(5, ge=1, description="consecutive empty-spot frames before `cleared`")
    stable_tol_m: float = Field(0.004, gt=0, description="max drift of a resting cube between frames")
    height_tol_m: float = Field(0.004, gt=0, description="tolerance on the cube top's height")
    area_min_frac: float = Field(0.6, gt=0, le=1, description="min visible fraction of the top face")
    hand_clear_m: float = Field(0.03, ge=0, description="no foreign object within this xy radius of the cube")
    hand_clear_height_m: float = Field(0.12, ge=0, description="foreign objects above this are ignored")
    hand_veto_s: float = Field(1.0, gt=0, description="a cube still for this long is resting, hand or not")
    hue_tol_deg: float = Field(40.0, gt=0, le=180, description="max hue distance to CUBE_RGBA's (light shifts it)")
    sat_range: tuple[int, int] = Field((30, 210), description="HSV saturation (0-255) of cube pixels")
    min_value: int = Field(60, ge=0, le=255, description="min HSV value (brightness) of cube pixels")


class CameraKeypointConfig(BaseModel):
    """Camera-mode keypoint detection from the robot-base RGB-D frames."""

    camera: str = "base"
    color_tol: int = Field(60, ge=1, le=255, description="max per-channel distance to a marker colour")
    min_visible_frac: float = Field(0.35, gt=0, le=1, description="min visible fraction of a marker disc")
    max_fit_rms_m: float = Field(0.002, gt=0, description="max RMS residual of a marker's sphere fit")
    max_depth_m: float = Field(4.0, gt=0)
    head_no_roll_fallback: bool = Field(True, description="nose + one cheek: head pose without roll")


class PerceptionConfig(BaseModel):
    source: Literal["truth", "camera"] = "truth"
    gaze_tilt_deg: float = Field(30.0, ge=0, le=89)
    vel_window_s: float = Field(0.2, gt=0, description="window of the velocity line fit")
    vel_min_samples: int = Field(3, ge=2, description="valid samples in the window for a velocity")
    psi_min_incidence_deg: float = Field(1.0, ge=0, lt=90, description="min gaze angle below the table plane")
    psi_max_range_m: float = Field(5.0, gt=0, description="gaze hits farther than this are invalid")
    sensing: SensingConfig = Field(default_factory=SensingConfig)
    keypoints: CameraKeypointConfig = Field(default_factory=CameraKeypointConfig)
    detection: DetectionConfig = Field(default_factory=DetectionConfig)


class IntentConfig(BaseModel):
    checkpoint: Path | None = None
    history: int = Field(10, ge=1, description="h: number of maps in the weighted prediction")
    decay: float = Field(0.1, ge=0, lt=1, description="eps: weight decay per older map")
    gap_reset_s: float = Field(0.5, gt=0, description="reset the hidden state after a gap in features")
    rest_window_s: float = Field(1.0, gt=0, description="reset while the palm has rested this long ...")
    rest_radius_m: float = Field(0.10, gt=0, description="... within this distance of its mean position")


class PlannerConfig(BaseModel):
    mode: Literal["preemptive", "reactive"] = "preemptive"
    gamma: float = Field(0.3, ge=0, le=1, description="execution limit on p_hat for predictive actions")
    tol_x_cells: int = Field(1, ge=0)
    tol_y_cells: int = Field(2, ge=0)
    # motions (services/planner/README.md)
    traverse_height: float = Field(0.20, gt=0.05, le=0.6, description="TCP height above the table for traversals")
    # the traversal pose stops short of its cell, towards the robot, so that neither the gripper nor
    # the arm hides the cell from the overhead camera (x offset at the grid's near and far edge)
    traverse_offset_near: float = Field(-0.10, ge=-0.4, le=0.4, description="traversal x offset at the near edge, m")
    traverse_offset_far: float = Field(-0.20, ge=-0.4, le=0.4, description="traversal x offset at the far edge, m")
    pregrasp_clearance: float = Field(0.05, gt=0, le=0.3, description="TCP height above the cube top at pre-grasp")
    bin_pos: list[float] = Field(default_factory=lambda: [0.10, -0.60, 0.25],
                                 description="world TCP position where the cube is dropped into the bin")
    velocity_scale: float = Field(1.0, gt=0, le=1, description="fraction of the arm's joint velocity limits (both modes)")
    grasp_close_s: float = Field(0.4, gt=0, description="dwell at the grasp pose while the gripper closes")
    drop_s: float = Field(0.3, gt=0, description="dwell over the bin while the gripper opens")
    start_latency_s: float = Field(0.10, ge=0, description="a new trajectory starts this long after its input's t")
    latency_charge: Literal["fixed", "wall"] = Field(
        "fixed", description="lockstep: charge start_latency_s, or the measured planning wall time if longer")
    # preemption hysteresis
    dwell_s: float = Field(0.3, ge=0, description="min sim time between two predictive trajectories")
    persist: int = Field(2, ge=1, description="heatmaps in a row a new predictive cell must win")
    retry_s: float = Field(0.1, gt=0, description="retry a blocked motion after this much sim time")
    predictive_abandon_s: float = Field(2.0, gt=0, description="back to ready after a prediction nothing came of")
    status_period_s: float = Field(0.2, gt=0, description="service: re-publish the status this often (wall) while moving")
    # reconciling with the measured state (services/planner/README.md)
    reconcile_grace_s: float = Field(
        0.3, gt=0, description="sim time after its start within which the sim must report our trajectory as running")
    reconcile_deviation: float = Field(
        0.45, gt=0, lt=0.5, description="rad: measured q this far from the planned q(t) means the sim is not on our plan")
    # collision model
    human_margin: float = Field(0.03, ge=0, description="safety margin around the person's arm and head, m")
    table_margin: float = Field(0.01, ge=0)
    cube_margin: float = Field(0.01, ge=0)
    # STOMP and the OMPL fallback
    stomp_waypoints: int = Field(32, ge=8, le=256)
    stomp_rollouts: int = Field(10, ge=2)
    stomp_iterations: int = Field(60, ge=1)
    stomp_budget_s: float = Field(0.25, gt=0, description="wall-time budget of one STOMP solve")
    ompl_time_s: float = Field(1.0, gt=0)
    ompl_resolution: float = Field(0.005, gt=0, le=0.05, description="validity check resolution, fraction of extent")
    ompl_process: bool = Field(True, description="run OMPL in a spawn worker process (it holds the GIL)")
    seed: int = 0


class ControlConfig(BaseModel):
    host: str = "127.0.0.1"
    port: int = Field(8080, ge=1, le=65535)
    db: Path = Path("var/handover.db")
    api_token: str | None = None


class Settings(BaseSettings):
    """Every setting of the system; see the module docstring for how to override them."""

    model_config = SettingsConfigDict(env_prefix="HANDOVER_", env_nested_delimiter="__", extra="forbid")

    workcell: str = Field("wc0", pattern=r"^[A-Za-z0-9_-]+$")
    grid: GridConfig = Field(default_factory=GridConfig)
    zenoh: ZenohConfig = Field(default_factory=ZenohConfig)
    rates: RatesConfig = Field(default_factory=RatesConfig)
    sim: SimConfig = Field(default_factory=SimConfig)
    perception: PerceptionConfig = Field(default_factory=PerceptionConfig)
    intent: IntentConfig = Field(default_factory=IntentConfig)
    planner: PlannerConfig = Field(default_factory=PlannerConfig)
    control: ControlConfig = Field(default_factory=ControlConfig)
    run_dir: Path = Field(Path("var"), description="logs, sockets and pid files of the supervised stack")
    log_level: str = "INFO"

    @field_validator("log_level")
    @classmethod
    def _upper(cls, v: str) -> str:
        return v.upper()

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        sources: list[PydanticBaseSettingsSource] = [init_settings, env_settings]
        path = _CONFIG_FILE.get() or os.environ.get("HANDOVER_CONFIG")
        if path:
            sources.append(TomlConfigSettingsSource(settings_cls, toml_file=path))
        return tuple(sources)


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def overrides_to_dict(pairs: Sequence[str]) -> dict[str, Any]:
    """Turn ``["grid.n=10", "workcell=wc1"]`` into a nested dict."""
    out: dict[str, Any] = {}
    for pair in pairs:
        if "=" not in pair:
            raise ValueError(f"override {pair!r} is not of the form section.field=value")
        dotted, raw = pair.split("=", 1)
        node = out
        parts = dotted.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = _parse_value(raw)
    return out


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, help="TOML config file (also HANDOVER_CONFIG)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override one setting, e.g. --set grid.n=10 (repeatable)")


def settings_from_args(args: argparse.Namespace) -> Settings:
    token = _CONFIG_FILE.set(str(args.config) if getattr(args, "config", None) else None)
    try:
        return _deep_settings(overrides_to_dict(getattr(args, "overrides", [])))
    finally:
        _CONFIG_FILE.reset(token)


def _deep_settings(overrides: dict[str, Any]) -> Settings:
    """Settings where command-line overrides win over env and file, merged field by field."""
    base = Settings()
    if not overrides:
        return base
    merged = _merge(base.model_dump(), overrides)
    return Settings.model_validate(merged)


def _merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def load_settings(argv: Sequence[str] | None = None, description: str = "") -> Settings:
    """Parse ``--config`` and ``--set`` from argv (default: sys.argv) and return the settings."""
    parser = argparse.ArgumentParser(description=description)
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    return settings_from_args(args)
