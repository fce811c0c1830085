"""Every message that travels on the bus, with encode/decode and validation.

A message is a msgpack map holding ``v`` (its schema version), ``t`` (simulation time, seconds, of the
input it answers) and its fields; NumPy arrays travel as the codec's array extension (shared/codec.py).
Decoding is defensive: bytes that do not parse, a wrong ``v``, a missing field, a wrong type or shape,
a non-finite number or an out-of-range value raise `SchemaError` (a subclass of `CodecError`).
Arrays may also arrive as plain msgpack lists from other tools; they are converted and checked.

docs/messages.md describes every schema for users of other tools and languages.
"""
from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, TypeVar

import numpy as np

from shared.codec import CodecError, packb, unpackb

M = TypeVar("M", bound="Message")


class SchemaError(CodecError):
    """A payload that decodes but is not a valid message of the expected schema."""


def array(dtype: str, shape: tuple[int | str | None, ...], finite: bool = True) -> Any:
    """A NumPy array field. Shape entries: an int (fixed), None (any) or a name shared by fields."""
    return field(metadata={"dtype": np.dtype(dtype), "shape": shape, "finite": finite})


def _check_finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise SchemaError(f"{name} is not finite: {value!r}")


@dataclass(kw_only=True)
class Message:
    """Base of every message: ``t`` plus the subclass's fields."""

    VERSION: ClassVar[int] = 1
    t: float

    # ---- encoding -------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"v": self.VERSION}
        for f in dataclasses.fields(self):
            out[f.name] = getattr(self, f.name)
        return out

    def encode(self) -> bytes:
        self.validate()
        return packb(self.to_dict())

    @classmethod
    def decode(cls: type[M], data: bytes | bytearray | memoryview) -> M:
        obj = unpackb(data)
        return cls.from_dict(obj)

    @classmethod
    def from_dict(cls: type[M], obj: Any) -> M:
        if not isinstance(obj, dict):
            raise SchemaError(f"{cls.__name__}: payload is a {type(obj).__name__}, not a map")
        if obj.get("v") != cls.VERSION:
            raise SchemaError(f"{cls.__name__}: version {obj.get('v')!r}, expected {cls.VERSION}")
        kwargs = {}
        for f in dataclasses.fields(cls):
            if f.name in obj:
                kwargs[f.name] = obj[f.name]
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise SchemaError(f"{cls.__name__}: missing field {f.name!r}")
        msg = cls(**kwargs)
        msg.validate()
        return msg

    # ---- validation -----------------------------------------------------------------------
    def validate(self) -> None:
        """Check types, shapes, finiteness, then the subclass's own rules (`check`)."""
        hints = _hints(type(self))
        dims: dict[str, int] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if "dtype" in f.metadata:
                value = _coerce_array(type(self).__name__, f, value, dims)
                object.__setattr__(self, f.name, value)
            else:
                value = _coerce_scalar(f"{type(self).__name__}.{f.name}", hints[f.name], value)
                object.__setattr__(self, f.name, value)
        if self.t < 0:
            raise SchemaError(f"{type(self).__name__}.t is negative: {self.t}")
        self.check()

    def check(self) -> None:
        """Subclass hook for range and consistency rules."""


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def _coerce_array(owner: str, f: dataclasses.Field, value: Any, dims: dict[str, int]) -> np.ndarray:
    name = f"{owner}.{f.name}"
    dtype: np.dtype = f.metadata["dtype"]
    try:
        arr = np.asarray(value)
    except Exception as exc:
        raise SchemaError(f"{name}: not an array ({exc})") from exc
    if arr.dtype != dtype:
        if arr.dtype.kind not in "biuf" or (dtype.kind == "b" and arr.dtype.kind != "b"):
            raise SchemaError(f"{name}: dtype {arr.dtype} cannot become {dtype}")
        arr = arr.astype(dtype)
    shape = f.metadata["shape"]
    if arr.ndim != len(shape):
        raise SchemaError(f"{name}: shape {arr.shape}, expected {len(shape)} dimensions")
    for size, want in zip(arr.shape, shape):
        if isinstance(want, int) and size != want:
            raise SchemaError(f"{name}: shape {arr.shape}, expected {shape}")
        if isinstance(want, str):
            if dims.setdefault(want, size) != size:
                raise SchemaError(f"{name}: dimension {want}={size} disagrees with {dims[want]}")
    if f.metadata["finite"] and arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise SchemaError(f"{name}: contains non-finite values")
    return arr


def _coerce_scalar(name: str, hint: Any, value: Any) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce_scalar(name, arg, value)
            except SchemaError as exc:
                errors.append(str(exc))
        raise SchemaError("; ".join(errors))
    if origin is Literal:
        if value not in typing.get_args(hint):
            raise SchemaError(f"{name}: {value!r} is not one of {typing.get_args(hint)}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise SchemaError(f"{name}: expected a number, got {type(value).__name__}")
        value = float(value)
        _check_finite(name, value)
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise SchemaError(f"{name}: expected an integer, got {type(value).__name__}")
        return int(value)
    if hint is bool:
        if not isinstance(value, (bool, np.bool_)):
            raise SchemaError(f"{name}: expected a bool, got {type(value).__name__}")
        return bool(value)
    if hint is str:
        if not isinstance(value, str):
            raise SchemaError(f"{name}: expected a string, got {type(value).__name__}")
        return value
    if origin is list or hint is list:
        if isinstance(value, tuple):
            value = list(value)
        if not isinstance(value, list):
            raise SchemaError(f"{name}: expected a list, got {type(value).__name__}")
        (item,) = typing.get_args(hint) or (Any,)
        return [_coerce_scalar(f"{name}[{k}]", item, v) for k, v in enumerate(value)]
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise SchemaError(f"{name}: expected a map, got {type(value).__name__}")
        return value
    if hint is Any:
        return value
    raise TypeError(f"{name}: unsupported annotation {hint!r}")


def check_cell(name: str, cell: list[int] | None) -> None:
    if cell is None:
        return
    if len(cell) != 2 or min(cell) < 0:
        raise SchemaError(f"{name}: a cell is [i, j] with i, j >= 0, got {cell!r}")


def check_unit_range(name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise SchemaError(f"{name}: {value} is outside [0, 1]")


# =============================================================================================
# robot_sim
# =============================================================================================
@dataclass(kw_only=True)
class Clock(Message):
    """``sim/clock``: the simulation clock, published by robot_sim."""

    mode: Literal["realtime", "lockstep"] = "realtime"
    rate: float = 1.0


@dataclass(kw_only=True)
class RobotState(Message):
    """``sim/robot/state``: measured arm state at >= 100 Hz."""

    q: np.ndarray = array("<f8", (7,))
    dq: np.ndarray = array("<f8", (7,))
    gripper: float = 1.0  # opening, 1 = open, 0 = closed
    holding: bool = False  # a cube is secured in the gripper
    trajectory_id: str | None = None  # the trajectory being executed, None when at rest
    at_ready: bool = True
    stopped_reason: str | None = None  # set when the watchdog or a stop request halted the arm

    def check(self) -> None:
        check_unit_range("RobotState.gripper", self.gripper)


@dataclass(kw_only=True)
class HumanSkeleton(Message):
    """``sim/human/skeleton``: the person's upper body (truth) at 30 Hz, world frame, metres."""

    palm: np.ndarray = array("<f8", (3,))
    elbow: np.ndarray = array("<f8", (3,))
    shoulder: np.ndarray = array("<f8", (3,))
    head_pos: np.ndarray = array("<f8", (3,))
    head_quat: np.ndarray = array("<f8", (4,))  # w x y z; the head frame's +x axis is the head normal
    holding: bool = True
    side: Literal["right", "left"] = "right"
    placement_id: int | None = None

    def check(self) -> None:
        norm = float(np.linalg.norm(self.head_quat))
        if not 0.9 < norm < 1.1:
            raise SchemaError(f"HumanSkeleton.head_quat is not a unit quaternion (norm {norm:.3f})")


@dataclass(kw_only=True)
class CameraFrame(Message):
    """``sim/camera/<name>``: one RGB-D frame with intrinsics and pose (OpenCV convention).

    ``rgb`` uint8[H, W, 3]; ``depth`` float32[H, W] planar depth in metres (0 = no return);
    ``K`` the 3x3 intrinsics; ``world_from_camera`` the 4x4 pose of the OpenCV camera frame
    (+z forward, +y down) in the world frame.
    """

    name: str = ""
    rgb: np.ndarray = array("|u1", ("H", "W", 3))
    depth: np.ndarray = array("<f4", ("H", "W"), finite=False)
    K: np.ndarray = array("<f8", (3, 3))
    world_from_camera: np.ndarray = array("<f8", (4, 4))
    frame: int = 0


@dataclass(kw_only=True)
class ObjectTruth(Message):
    """``sim/objects``: true cube poses, for metrics only (the planner never reads it)."""

    ids: list[str] = field(default_factory=list)
    pos: np.ndarray = array("<f8", ("N", 3))
    held_by_human: list[bool] = field(default_factory=list)
    held_by_robot: list[bool] = field(default_factory=list)

    def check(self) -> None:
        n = self.pos.shape[0]
        if not len(self.ids) == len(self.held_by_human) == len(self.held_by_robot) == n:
            raise SchemaError("ObjectTruth: ids, pos and held flags must have one entry per object")


TrialEventName = Literal[
    "placement_start", "human_start", "release", "detected", "left_ready", "grasp", "returned_ready",
    "placement_done", "trial_start", "trial_done", "trial_failed", "robot_stopped",
]


@dataclass(kw_only=True)
class TrialEvent(Message):
    """``trial/events``: one event of a placement (t0 = human_start, release, grasp, ...)."""

    event: TrialEventName
    placement_id: int | None = None
    source: str = ""
    data: dict = field(default_factory=dict)


# =============================================================================================
# perception
# =============================================================================================
@dataclass(kw_only=True)
class Features(Message):
    """``perception/features``: the paper's feature vector for one frame (docs/perception.md)."""

    f: np.ndarray = array("<f4", ("K",), finite=False)
    valid: np.ndarray = array("|b1", ("K",))
    layout: int = 1
    placement_id: int | None = None
    frame: int = 0

    def check(self) -> None:
        bad = self.valid & ~np.isfinite(self.f)
        if bad.any():
            raise SchemaError("Features: an entry marked valid is not finite")


@dataclass(kw_only=True)
class ObjectDetection(Message):
    """``perception/object``: a cube resting on the table (``detected``) or gone (``cleared``)."""

    detected: bool = False
    event: Literal["detected", "cleared", "update"] = "update"
    pos: np.ndarray = array("<f8", (3,))
    cell: list[int] | None = None

    def check(self) -> None:
        check_cell("ObjectDetection.cell", self.cell)
        if self.detected and self.cell is None:
            raise SchemaError("ObjectDetection: a detection needs its cell")


# =============================================================================================
# intent
# =============================================================================================
@dataclass(kw_only=True)
class Heatmap(Message):
    """``intent/heatmap``: raw map ``p``, weighted map ``p_bar``, ``p_hat`` = max(p_bar), argmax cell."""

    p: np.ndarray = array("<f4", ("n", "m"))
    p_bar: np.ndarray = array("<f4", ("n", "m"))
    p_hat: float = 0.0
    cell: list[int] = field(default_factory=lambda: [0, 0])
    placement_id: int | None = None

    def check(self) -> None:
        check_unit_range("Heatmap.p_hat", self.p_hat)
        check_cell("Heatmap.cell", self.cell)
        n, m = self.p.shape
        if self.cell[0] >= n or self.cell[1] >= m:
            raise SchemaError(f"Heatmap.cell {self.cell} is outside the {n}x{m} map")
        if (self.p < 0).any() or (self.p > 1).any():
            raise SchemaError("Heatmap.p has values outside [0, 1]")


# =============================================================================================
# planner
# =============================================================================================
@dataclass(kw_only=True)
class Trajectory(Message):
    """``planner/trajectory``: a time-stamped joint trajectory for the arm.

    ``times`` are sim times (absolute, strictly increasing); ``q`` joint positions per waypoint;
    ``gripper`` the commanded opening per waypoint (1 open, 0 closed).
    """

    id: str
    kind: Literal["predictive", "definitive", "return", "stop"]
    goal_cell: list[int] | None = None
    times: np.ndarray = array("<f8", ("T",))
    q: np.ndarray = array("<f8", ("T", 7))
    gripper: np.ndarray = array("<f8", ("T",))
    stage: str = ""  # traversal, pregrasp, grasp, lift, return, drop

    def check(self) -> None:
        check_cell("Trajectory.goal_cell", self.goal_cell)
        if len(self.times) < 1:
            raise SchemaError("Trajectory: needs at least one waypoint")
        if len(self.times) > 1 and not np.all(np.diff(self.times) > 0):
            raise SchemaError("Trajectory.times must be strictly increasing")
        if (self.gripper < 0).any() or (self.gripper > 1).any():
            raise SchemaError("Trajectory.gripper must be within [0, 1]")


@dataclass(kw_only=True)
class PlannerStatus(Message):
    """``planner/status``: what the planner decided and why, stamped with the causing input's t."""

    mode: Literal["preemptive", "reactive"]
    action: Literal["idle", "predictive", "definitive", "return"] = "idle"
    goal_cell: list[int] | None = None
    p_hat: float | None = None
    trajectory_id: str | None = None
    planner: str = ""  # "stomp" | "ompl" | ""
    note: str = ""

    def check(self) -> None:
        check_cell("PlannerStatus.goal_cell", self.goal_cell)


# =============================================================================================
# health and requests
# =============================================================================================
@dataclass(kw_only=True)
class Heartbeat(Message):
    """``health/<service>``: the application heartbeat, with the service's counters."""

    service: str
    seq: int
    wall: float
    counters: dict = field(default_factory=dict)
    placeholder: bool = False


@dataclass(kw_only=True)
class Reply(Message):
    """The reply to every request: ``ok`` with ``data``, or an ``error`` message."""

    ok: bool
    error: str = ""
    data: dict = field(default_factory=dict)


@dataclass(kw_only=True)
class StatusRequest(Message):
    """``<service>/cmd/status``: ask a service for its status (counters, state)."""


@dataclass(kw_only=True)
class ResetRequest(Message):
    """``sim/cmd/reset``: put the arm at ready, clear the table, the person at rest."""

    seed: int = 0


@dataclass(kw_only=True)
class PlacementRequest(Message):
    """``sim/cmd/placement``: the simulated person places a cube in ``cell``."""

    cell: list[int]
    participant_seed: int = 0
    style: dict = field(default_factory=dict)  # overrides of the drawn participant style
    seed: int = 0
    placement_id: int | None = None

    def check(self) -> None:
        check_cell("PlacementRequest.cell", self.cell)


@dataclass(kw_only=True)
class ModeRequest(Message):
    """``planner/cmd/mode``: switch the planner between preemptive and reactive."""

    mode: Literal["preemptive", "reactive"]


@dataclass(kw_only=True)
class StopRequest(Message):
    """``sim/cmd/stop``: decelerate the arm to rest now."""

    reason: str = "requested"


ALL_MESSAGES: tuple[type[Message], ...] = (
    Clock, RobotState, HumanSkeleton, CameraFrame, ObjectTruth, TrialEvent, Features, ObjectDetection,
    Heatmap, Trajectory, PlannerStatus, Heartbeat, Reply, StatusRequest, ResetRequest, PlacementRequest,
    ModeRequest, StopRequest,
)
