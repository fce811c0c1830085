"""Every message that travels on the bus: its fields, their types and ranges, and its own rules.

A message is a msgpack map holding ``v`` (its schema version), ``t`` (simulation time, seconds, of the
input it answers) and its fields; NumPy arrays travel as the codec's array extension (shared/contract/codec.py).
The engine (shared/contract/schema.py) validates on decode and on encode: bytes that do not parse, a
wrong ``v``, a missing field, a wrong type or shape, a non-finite number or an out-of-range value raise
`SchemaError` (a subclass of `CodecError`). Arrays may also arrive as plain msgpack lists from other
tools; they are converted and checked.

docs/messages.md describes every schema for users of other tools and languages.
"""
from typing import Literal

import msgspec
import numpy as np

# Message and SchemaError are imported from here by the services too
from shared.contract.schema import Cell, Finite, Message, SchemaError, Unit, all_finite, array


# =============================================================================================
# robot_sim
# =============================================================================================
class Clock(Message):
    """``sim/clock``: the simulation clock, published by robot_sim."""

    mode: Literal["realtime", "lockstep"] = "realtime"
    rate: Finite = 1.0


class RobotState(Message):
    """``robot/state``: the arm's own joint state at >= 100 Hz, as any robot driver (simulated or real)
    measures it."""

    q: array("<f8", (7,))
    dq: array("<f8", (7,))
    gripper: Unit = 1.0  # opening, 1 = open, 0 = closed
    holding: bool = False  # a cube is secured in the gripper
    trajectory_id: str | None = None  # the trajectory being executed, None when at rest
    at_ready: bool = True
    stopped_reason: str | None = None  # set when the watchdog or a stop request halted the arm
    #: the running trajectory's own clock (on its time axis); behind ``t`` while a safety layer or a
    #: speed override slows the arm (robot_sim's SSM); None when at rest
    trajectory_time: float | None = None
    #: a safety layer's speed and separation monitoring while it acts (robot_sim's SSM,
    #: docs/safety.md; None without one): the rate its trajectory clock runs at (1 full speed, 0 a
    #: protective stop), S_p at rest (the separation from the person's tracked skeleton below which it
    #: stops the arm; None before it saw a person) and how far beyond S_p at rest a stop ends
    safety_rate: float | None = None  # in [0, 1]
    safety_rest_m: float | None = None
    safety_resume_m: float | None = None


class HumanSkeleton(Message):
    """``sim/human/skeleton``: the person's upper body (truth) at 30 Hz, world frame, metres."""

    palm: array("<f8", (3,))
    elbow: array("<f8", (3,))
    shoulder: array("<f8", (3,))
    head_pos: array("<f8", (3,))
    head_quat: array("<f8", (4,))  # w x y z; the head frame's +x axis is the head normal
    holding: bool = True
    side: Literal["right", "left"] = "right"
    placement_id: int | None = None

    def check(self) -> None:
        norm2 = self.head_quat.dot(self.head_quat)
        if not 0.81 < norm2 < 1.21:  # 0.9 < norm < 1.1
            raise SchemaError(f"HumanSkeleton.head_quat is not a unit quaternion (norm {norm2 ** 0.5:.3f})")


class CameraFrame(Message):
    """``sim/camera/<name>``: one RGB-D frame with intrinsics and pose (OpenCV convention).

    ``rgb`` uint8[H, W, 3]; ``depth`` float32[H, W] planar depth in metres (0 = no return);
    ``K`` the 3x3 intrinsics; ``world_from_camera`` the 4x4 pose of the OpenCV camera frame
    (+z forward, +y down) in the world frame.
    """

    name: str = ""
    rgb: array("|u1", ("H", "W", 3))
    depth: array("<f4", ("H", "W"), finite=False)
    K: array("<f8", (3, 3))
    world_from_camera: array("<f8", (4, 4))
    frame: int = 0


class ObjectTruth(Message):
    """``sim/objects``: true cube poses, for metrics only (the planner never reads it)."""

    ids: list[str] = []
    pos: array("<f8", ("N", 3))
    held_by_human: list[bool] = []
    held_by_robot: list[bool] = []

    def check(self) -> None:
        n = self.pos.shape[0]
        if not len(self.ids) == len(self.held_by_human) == len(self.held_by_robot) == n:
            raise SchemaError("ObjectTruth: ids, pos and held flags must have one entry per object")


TrialEventName = Literal[
    "placement_start", "human_start", "release", "detected", "left_ready", "grasp", "returned_ready",
    "placement_done", "trial_start", "trial_done", "trial_failed", "robot_stopped", "trajectory_rejected",
    "sim_reset",
]


class TrialEvent(Message):
    """``trial/events``: one event of a placement (t0 = human_start, release, grasp, ...)."""

    event: TrialEventName
    placement_id: int | None = None
    source: str = ""
    data: dict = {}


# =============================================================================================
# perception
# =============================================================================================
#: the keypoints of `HumanKeypoints`, in the order of its ``valid`` mask
KEYPOINT_NAMES = ("palm", "elbow", "shoulder", "head_pos", "head_normal")


class HumanKeypoints(Message):
    """``perception/human/keypoints``: one measurement of the person, as perception reports it.

    World frame, metres. ``t`` is the sim time the measurement describes (in truth mode the sensing
    model's latency older than the input that produced it). ``valid`` says, in the order palm, elbow,
    shoulder, head_pos, head_normal (`KEYPOINT_NAMES`), whether each keypoint was measured; a keypoint not measured (occluded, dropped) is NaN with
    ``valid[k] = False``, never guessed. ``head_normal`` is a unit vector (the head frame's +x axis).
    The measurement only: no simulator truth (which side, whether the person holds a cube, which
    placement).
    """

    palm: array("<f8", (3,), finite=False)
    elbow: array("<f8", (3,), finite=False)
    shoulder: array("<f8", (3,), finite=False)
    head_pos: array("<f8", (3,), finite=False)
    head_normal: array("<f8", (3,), finite=False)
    valid: array("|b1", (5,))
    frame: int = 0

    def check(self) -> None:
        for name, ok in zip(KEYPOINT_NAMES, self.valid):
            if ok and not all_finite(getattr(self, name)):
                raise SchemaError(f"HumanKeypoints.{name} is marked valid but is not finite")
        if self.valid[4] and not 0.9 < float(np.linalg.norm(self.head_normal)) < 1.1:
            raise SchemaError("HumanKeypoints.head_normal is not a unit vector")

    def point(self, name: str) -> np.ndarray | None:
        """The keypoint ``name`` (one of `KEYPOINT_NAMES`), or None when it was not measured."""
        return getattr(self, name) if self.valid[KEYPOINT_NAMES.index(name)] else None


class Features(Message):
    """``perception/features``: the paper's feature vector for one frame (services/perception/README.md)."""

    f: array("<f4", ("K",), finite=False)
    valid: array("|b1", ("K",))
    layout: int = 1
    frame: int = 0

    def check(self) -> None:
        if not all_finite(self.f) and not all_finite(self.f[self.valid]):
            raise SchemaError("Features: an entry marked valid is not finite")


class ObjectDetection(Message):
    """``perception/object``: a cube resting on the table (``detected``) or gone (``cleared``)."""

    detected: bool = False
    event: Literal["detected", "cleared", "update"] = "update"
    pos: array("<f8", (3,))
    cell: Cell | None = None

    def check(self) -> None:
        if self.detected and self.cell is None:
            raise SchemaError("ObjectDetection: a detection needs its cell")


# =============================================================================================
# intent
# =============================================================================================
class Heatmap(Message):
    """``intent/heatmap``: raw map ``p``, weighted map ``p_bar``, ``p_hat`` = max(p_bar), argmax cell."""

    p: array("<f4", ("n", "m"))
    p_bar: array("<f4", ("n", "m"))
    p_hat: Unit = 0.0
    cell: Cell = msgspec.field(default_factory=lambda: [0, 0])
    #: intent's own count of the activity episodes it has observed (each of its resets begins one;
    #: None: a source that does not count them); the planner's re-arming after a handled cube keys on it
    #: (services/planner/algorithms.py)
    episode: int | None = None
    #: the per-cell posterior behind p_bar (services/intent/posterior.py): its mass within the planner's
    #: tolerance of ``cell``, the probability that ``cell`` is within tolerance of the true one
    #: (``intent.posterior``; None: not computed); the planner's posterior trigger reads it
    p_within: Unit | None = None

    def check(self) -> None:
        n, m = self.p.shape
        if self.cell[0] >= n or self.cell[1] >= m:
            raise SchemaError(f"Heatmap.cell {self.cell} is outside the {n}x{m} map")
        if (self.p < 0).any() or (self.p > 1).any():
            raise SchemaError("Heatmap.p has values outside [0, 1]")


# =============================================================================================
# planner
# =============================================================================================
class Trajectory(Message):
    """``planner/trajectory``: a time-stamped joint trajectory for the arm.

    ``times`` are sim times (absolute, strictly increasing); ``q`` joint positions per waypoint;
    ``gripper`` the commanded opening per waypoint (1 open, 0 closed); ``dq`` the joint velocities
    per waypoint (none: derived from the waypoints, shared/workcell/trajectory.py says how);
    ``stage_times`` the sim times bounding the stages ``stage`` names: the first one's start, then
    each one's end (none: not told; waypoints before the first time belong to an earlier motion).
    """

    id: str
    kind: Literal["predictive", "definitive", "return", "stop"]
    goal_cell: Cell | None = None
    times: array("<f8", ("T",))
    q: array("<f8", ("T", 7))
    gripper: array("<f8", ("T",))
    stage: str = ""  # traversal, pregrasp, grasp, lift, return, drop
    dq: array("<f8", (None, 7)) = msgspec.field(default_factory=lambda: np.zeros((0, 7)))
    stage_times: array("<f8", (None,)) = msgspec.field(default_factory=lambda: np.zeros(0))

    def check(self) -> None:
        if len(self.times) < 1:
            raise SchemaError("Trajectory: needs at least one waypoint")
        if len(self.times) > 1 and not np.all(np.diff(self.times) > 0):
            raise SchemaError("Trajectory.times must be strictly increasing")
        if (self.gripper < 0).any() or (self.gripper > 1).any():
            raise SchemaError("Trajectory.gripper must be within [0, 1]")
        if len(self.dq) not in (0, len(self.times)):
            raise SchemaError("Trajectory.dq: one velocity per waypoint, or none")
        if len(self.stage_times) and (len(self.stage_times) != len(self.stage.split("+")) + 1
                                      or np.any(np.diff(self.stage_times) < 0)):
            raise SchemaError("Trajectory.stage_times: the first stage's start and each stage's end, in order")


class PlannerStatus(Message):
    """``planner/status``: what the planner decided and why, stamped with the causing input's t."""

    mode: Literal["preemptive", "reactive"]
    action: Literal["idle", "predictive", "definitive", "return"] = "idle"
    goal_cell: Cell | None = None
    p_hat: Finite | None = None
    trajectory_id: str | None = None
    planner: str = ""  # the motion planners used, "+"-joined: "stomp", "ompl", "line" (a straight TCP line); "" none
    note: str = ""


# =============================================================================================
# health and requests
# =============================================================================================
class Heartbeat(Message):
    """``health/<service>``: the application heartbeat, with the service's counters."""

    service: str
    seq: int
    wall: Finite
    counters: dict[str, int] = {}  # flat: health values are untrusted data shown by control and the CLI
    placeholder: bool = False


class Reply(Message):
    """The reply to every request: ``ok`` with ``data``, or an ``error`` message."""

    ok: bool
    error: str = ""
    data: dict = {}


class StatusRequest(Message):
    """``<service>/cmd/status``: ask a service for its status (counters, state)."""


class ResetRequest(Message):
    """``sim/cmd/reset``: put the arm at ready, clear the table, the person at rest."""

    seed: int = 0
    rate: Finite | None = None  # realtime pacing factor from now on (sim s per wall s); None keeps it
    participant_seed: int = 0  # the participant who sits down for the trial
    style: dict = {}  # overrides of their drawn style


class PlacementRequest(Message):
    """``sim/cmd/placement``: the simulated person places a cube in ``cell``."""

    cell: Cell
    participant_seed: int = 0
    style: dict = {}  # overrides of the drawn participant style
    seed: int = 0
    placement_id: int | None = None


class ModeRequest(Message):
    """``planner/cmd/mode``: switch the planner between preemptive and reactive."""

    mode: Literal["preemptive", "reactive"]


class StopRequest(Message):
    """``sim/cmd/stop``: decelerate the arm to rest now."""

    reason: str = "requested"


ALL_MESSAGES: tuple[type[Message], ...] = (
    Clock, RobotState, HumanSkeleton, CameraFrame, ObjectTruth, TrialEvent, HumanKeypoints, Features,
    ObjectDetection, Heatmap, Trajectory, PlannerStatus, Heartbeat, Reply, StatusRequest, ResetRequest,
    PlacementRequest, ModeRequest, StopRequest,
)
