"""The one registry of the system: which services exist and which keys they read and write.

Everything else is derived from the two tables here:

- `Keys` (shared/contract/keys.py) builds every key of a workcell from `STREAMS`;
- `python -m tools.docs` writes the key table of docs/messages.md, the key table of each
  services/<name>/README.md and deploy/supervisord.conf from them (a test checks they are current);
- the stack (tools/stack.py), the health monitor and the trial runner read `SERVICES`.

A new topic is one `Stream` entry; a new service is one `ServiceSpec` entry (plus its folder).
Key templates are relative to ``handover/<workcell>/``; ``{name}`` chunks are parameters
(``{service}`` takes a service name; the status command's ``{prefix}`` is that service's own prefix).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from shared.contract import messages as m


@dataclass(frozen=True)
class ServiceSpec:
    """One program of the stack."""

    name: str  # program name, liveliness token and heartbeat name
    prefix: str  # first chunk of the keys it owns (its commands live under <prefix>/cmd/)
    command: str  # what supervisord runs, after the interpreter
    priority: int  # supervisord start order (lower first)
    critical: bool  # losing it fails a running trial
    about: str
    settings: tuple[str, str] | None = None  # (section, "module:Model") of its own settings


SERVICES: tuple[ServiceSpec, ...] = (
    ServiceSpec("router", "router", "-m tools.cli router", 10, False,
                "a loopback Zenoh router in a Python process"),
    ServiceSpec("robot_sim", "sim", "-m services.robot_sim", 20, True,
                "MuJoCo workcell: arm, person, cubes, cameras",
                ("sim", "services.robot_sim.config:SimConfig")),
    ServiceSpec("perception", "perception", "-m services.perception", 30, True,
                "features and object detections",
                ("perception", "services.perception.config:PerceptionConfig")),
    ServiceSpec("intent", "intent", "-m services.intent", 30, True, "placement heatmaps",
                ("intent", "services.intent.config:IntentConfig")),
    ServiceSpec("planner", "planner", "-m services.planner", 30, True, "predictive and definitive actions",
                ("planner", "services.planner.config:PlannerConfig")),
    ServiceSpec("control", "control", "-m services.control", 40, False, "HTTP API, trials, metrics",
                ("control", "services.control.config:ControlConfig")),
)

SERVICE_NAMES: tuple[str, ...] = tuple(s.name for s in SERVICES if s.name != "router")
CRITICAL_SERVICES: tuple[str, ...] = tuple(s.name for s in SERVICES if s.critical)


def prefix_of(service_name: str) -> str:
    """The key prefix of a service's own keys; a service outside the registry (a test's, another
    tool's) uses its name."""
    for spec in SERVICES:
        if spec.name == service_name:
            return spec.prefix
    return service_name


@dataclass(frozen=True)
class Stream:
    """One key (or family of keys) and who speaks on it.

    ``kind``: "stream" (state at a rate), "events", "commands" (published to one consumer),
    "request" (a queryable answering with `Reply`) or "liveliness" (a token, no payload).
    ``readers`` maps each reader to what it uses the key for (the service READMEs show it).
    """

    name: str  # the `Keys` attribute
    key: str
    message: type | None
    writer: str
    kind: str
    rate: str = ""
    writes: str = ""  # what the writer says about it
    readers: dict[str, str] = field(default_factory=dict)

    @property
    def params(self) -> tuple[str, ...]:
        return tuple(c[1:-1] for c in self.key.split("/") if c.startswith("{"))


STREAMS: tuple[Stream, ...] = (
    # ---- robot_sim ----
    Stream("clock", "sim/clock", m.Clock, "robot_sim", "stream", "robot-state rate", "sim time and pacing",
           {"any": "the simulation clock"}),
    Stream("robot_state", "robot/state", m.RobotState, "robot_sim", "stream", "`rates.robot_state_hz` (100)",
           "the arm's own joint state (what any robot driver, simulated or real, publishes)", {
               "planner": "where the arm is; whether the simulator executes our trajectory "
                          "(`trajectory_id`, `q`, `stopped_reason`); `holding`",
               "control": "sim time, ready pose; the live view's arm"}),
    Stream("skeleton", "sim/human/skeleton", m.HumanSkeleton, "robot_sim", "stream", "`rates.skeleton_hz` (30)",
           "the person's true upper body (any tool may publish it instead)", {
               "perception": "truth mode (`perception.source = \"truth\"`): degraded by the sensing model"}),
    Stream("camera", "sim/camera/{name}", m.CameraFrame, "robot_sim", "stream",
           "`rates.camera_hz` (30) when `sim.cameras`", "RGB-D frames of `base` and `overhead`", {
               "perception": "camera mode keypoints (`sim/camera/base`); cube detection "
                             "(`sim/camera/overhead`, `perception.detection.source = \"camera\"`)"}),
    Stream("objects", "sim/objects", m.ObjectTruth, "robot_sim", "stream", "skeleton rate",
           "true cube poses (metrics only)", {
               "perception": "only with `perception.detection.source = \"truth\"` (runs without rendering)",
               "control": "the true object position (metrics only)"}),
    Stream("trial_events", "trial/events", m.TrialEvent, "robot_sim", "events", "on event",
           "placement events (t0 = human_start, release, grasp, ...)", {
               "planner": "`trajectory_rejected` (of our ids), `sim_reset`, `grasp`; the rest is ignored",
               "control": "t0, release, left_ready, grasp, returned_ready, robot_stopped"}),
    # ---- perception ----
    Stream("keypoints", "perception/human/keypoints", m.HumanKeypoints, "perception", "stream", "input rate",
           "one per measurement that is not lost (truth mode: after the sensing model, with its noise and "
           "latency; camera mode: the markers found), stamped with the time it describes; the same "
           "measurement as the features", {
               "planner": "the person's arm and head as obstacles (a keypoint not measured: its last "
                          "measurement for `planner.keypoint_hold_s`)",
               "control": "the live view (/live): the person from above",
               "robot_sim": "the safety layer's person (speed and separation monitoring, docs/safety.md)"}),
    Stream("features", "perception/features", m.Features, "perception", "stream", "input rate",
           "one per input frame that is not lost, stamped with the input's `t`",
           {"intent": "every frame"}),
    Stream("object_detection", "perception/object", m.ObjectDetection, "perception", "events",
           "one per overhead frame", "the cube on the table: detected, cleared or an update", {
               "planner": "Algorithm 2 (definitive); in order",
               "control": "t_detect"}),
    # ---- intent ----
    Stream("heatmap", "intent/heatmap", m.Heatmap, "intent", "stream", "one per feature frame",
           "one per usable feature frame, stamped with that frame's `t`", {
               "planner": "Algorithm 1 (predictive); only the newest is handled, older ones are counted "
                          "as skipped",
               "control": "the live view (/live): p_bar and the predicted cell"}),
    # ---- planner ----
    Stream("trajectory", "planner/trajectory", m.Trajectory, "planner", "commands", "per decision",
           "stamped with the causing input's `t`", {"robot_sim": "executed (or rejected with an event)",
                                                   "control": "definitive ones: the release -> grasp breakdown"}),
    Stream("planner_status", "planner/status", m.PlannerStatus, "planner", "events", "per decision",
           "action, goal cell, p_hat, trajectory id, planner (`stomp`/`ompl`), note", {
               "robot_sim": "any planner message feeds the watchdog",
               "control": "predictive goals, first definitive action"}),
    # ---- every service ----
    Stream("heartbeat", "health/{service}", m.Heartbeat, "every service", "stream", "`rates.heartbeat_s` (2 Hz)",
           "the application heartbeat with the counters", {
               "robot_sim": "`health/planner` feeds the watchdog; `health/control`: a trial's supervisor "
                            "frozen stops the arm",
               "control": "`/health`; a lost service fails the running trial",
               "cli": "`handover status`"}),
    Stream("alive", "alive/{service}", None, "every service", "liveliness", "",
           "liveliness token: gone within ms when the process dies", {
               "robot_sim": "`alive/control`: a trial's supervisor gone stops the arm",
               "control": "`/health`; a lost critical service fails the running trial",
               "cli": "`handover status`, `handover up`"}),
    Stream("status", "{prefix}/cmd/status", m.StatusRequest, "every service", "request", "",
           "counters and state", {"any": "`handover status`"}),
    # ---- commands ----
    Stream("sim_reset", "sim/cmd/reset", m.ResetRequest, "robot_sim", "request", "",
           "arm at ready, table cleared, the participant sits down; `rate` (if set) becomes the realtime "
           "pacing factor; the clock keeps running", {"control": "trial start"}),
    Stream("sim_placement", "sim/cmd/placement", m.PlacementRequest, "robot_sim", "request", "",
           "the simulated person places a cube; the reply holds the plan summary", {"control": "each placement"}),
    Stream("sim_state", "sim/cmd/state", m.StatusRequest, "robot_sim", "request", "",
           "the simulator's state", {"control": "a timed-out placement's safety record", "any": "tools and benchmarks"}),
    Stream("sim_stop", "sim/cmd/stop", m.StopRequest, "robot_sim", "request", "",
           "decelerate the arm to rest now", {"control": "abort, a lost service"}),
    Stream("planner_mode", "planner/cmd/mode", m.ModeRequest, "planner", "request", "",
           "preemptive or reactive; the reply holds the mode", {"control": "each trial"}),
    # ---- tools ----
    Stream("bench", "bench/{name}", None, "benchmarks", "stream", "", "benchmark traffic (bench/bus.py)", {}),
)


def stream(name: str) -> Stream:
    for s in STREAMS:
        if s.name == name:
            return s
    raise KeyError(f"no stream {name!r} in the registry")


def reads(service_name: str) -> list[Stream]:
    """The streams a service reads (its subscriptions and the queryables it asks)."""
    return [s for s in STREAMS if service_name in s.readers]


def writes(service_name: str) -> list[Stream]:
    """The streams a service writes (its publishers and queryables), every-service ones included."""
    return [s for s in STREAMS if s.writer in (service_name, "every service")]
