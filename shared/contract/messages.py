"""Every message that travels on the bus, with encode/decode and validation.

A message is a msgpack map holding ``v`` (its schema version), ``t`` (simulation time, seconds, of the
input it answers) and its fields; NumPy arrays travel as the codec's array extension (shared/contract/codec.py).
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

from shared.contract.codec import CodecError, packb, unpackb

M = TypeVar("M", bound="Message")


class SchemaError(CodecError):
    """A payload that decodes but is not a valid message of the expected schema."""


def array(dtype: str, shape: tuple[int | str | None, ...], finite: bool = True) -> Any:
    """A NumPy array field. Shape entries: an int (fixed), None (any) or a name shared by fields."""
    return field(metadata={"dtype": np.dtype(dtype), "shape": shape, "finite": finite})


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
        for name, required in _field_names(cls):
            if name in obj:
                kwargs[name] = obj[name]
            elif required:
                raise SchemaError(f"{cls.__name__}: missing field {name!r}")
        msg = cls(**kwargs)
        msg.validate()
        return msg

    # ---- validation -----------------------------------------------------------------------
    def validate(self) -> None:
        """Check types, shapes, finiteness, then the subclass's own rules (`check`)."""
        dims: dict[str, int] = {}
        for name, coerce_array, coerce in _plan(type(self)):
            value = getattr(self, name)
            object.__setattr__(self, name, coerce_array(value, dims) if coerce_array else coerce(value))
        if self.t < 0:
            raise SchemaError(f"{type(self).__name__}.t is negative: {self.t}")
        self.check()

    def check(self) -> None:
        """Subclass hook for range and consistency rules."""


_PLANS: dict[type, list[tuple[str, Any, Any]]] = {}
_NAMES: dict[type, list[tuple[str, bool]]] = {}


def _field_names(cls: type) -> list[tuple[str, bool]]:
    """Per class, once: (field name, required)."""
    names = _NAMES.get(cls)
    if names is None:
        names = [(f.name, f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
                 for f in dataclasses.fields(cls)]
        _NAMES[cls] = names
    return names


def _plan(cls: type) -> list[tuple[str, Any, Any]]:
    """Per class, once: (field name, array coercer or None, scalar coercer or None)."""
    plan = _PLANS.get(cls)
    if plan is None:
        hints = typing.get_type_hints(cls)
        plan = []
        for f in dataclasses.fields(cls):
            if "dtype" in f.metadata:
                plan.append((f.name, _array_coercer(f"{cls.__name__}.{f.name}", f.metadata), None))
            else:
                plan.append((f.name, None, _scalar_coercer(f"{cls.__name__}.{f.name}", hints[f.name])))
        _PLANS[cls] = plan
    return plan


def _array_coercer(name: str, meta: Any) -> Any:
    dtype: np.dtype = meta["dtype"]
    shape = meta["shape"]
    check_finite = meta["finite"] and dtype.kind == "f"

    def coerce(value: Any, dims: dict[str, int]) -> np.ndarray:
        if type(value) is not np.ndarray:
            try:
                value = np.asarray(value)
            except Exception as exc:
                raise SchemaError(f"{name}: not an array ({exc})") from exc
        if value.dtype is not dtype and value.dtype != dtype:
            if value.dtype.kind not in "biuf" or (dtype.kind == "b" and value.dtype.kind != "b"):
                raise SchemaError(f"{name}: dtype {value.dtype} cannot become {dtype}")
            value = value.astype(dtype)
        if value.ndim != len(shape):
            raise SchemaError(f"{name}: shape {value.shape}, expected {len(shape)} dimensions")
        for size, want in zip(value.shape, shape):
            if want.__class__ is int and size != want:
                raise SchemaError(f"{name}: shape {value.shape}, expected {shape}")
            if want.__class__ is str and dims.setdefault(want, size) != size:
                raise SchemaError(f"{name}: dimension {want}={size} disagrees with {dims[want]}")
        if check_finite and not all_finite(value):
            raise SchemaError(f"{name}: contains non-finite values")
        return value

    return coerce


def all_finite(a: np.ndarray) -> bool:
    """``np.isfinite(a).all()`` for a float array, cheaper on the common path: a finite sum proves
    every entry finite (inf and nan propagate through a sum), so only a non-finite sum (a bad entry,
    or float64 values so large that their sum overflows) needs the entry-by-entry look."""
    return math.isfinite(a.sum(dtype=np.float64)) or bool(np.isfinite(a).all())


def _scalar_coercer(name: str, hint: Any) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        optional = len(args) < len(typing.get_args(hint))
        options = [_scalar_coercer(name, a) for a in args]

        def union(value: Any) -> Any:
            if value is None and optional:
                return None
            errors = []
            for option in options:
                try:
                    return option(value)
                except SchemaError as exc:
                    errors.append(str(exc))
            raise SchemaError("; ".join(errors) or f"{name}: must be None")

        return union
    if origin is Literal:
        choices = typing.get_args(hint)

        def literal(value: Any) -> Any:
            if value not in choices:
                raise SchemaError(f"{name}: {value!r} is not one of {choices}")
            return value

        return literal
    if hint is float:
        def number(value: Any) -> float:
            if value.__class__ is not float:
                if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                    raise SchemaError(f"{name}: expected a number, got {type(value).__name__}")
                value = float(value)
            if not math.isfinite(value):
                raise SchemaError(f"{name} is not finite: {value!r}")
            return value

        return number
    if hint is int:
        def integer(value: Any) -> int:
            if value.__class__ is not int:
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                    raise SchemaError(f"{name}: expected an integer, got {type(value).__name__}")
                value = int(value)
            return value

        return integer
    if hint is bool:
        def boolean(value: Any) -> bool:
            if not isinstance(value, (bool, np.bool_)):
                raise SchemaError(f"{name}: expected a bool, got {type(value).__name__}")
            return bool(value)

        return boolean
    if hint is str:
        def string(value: Any) -> str:
            if not isinstance(value, str):
                raise SchemaError(f"{name}: expected a string, got {type(value).__name__}")
            return value

        return string
    if origin is list or hint is list:
        (item_hint,) = typing.get_args(hint) or (Any,)
        item = _scalar_coercer(f"{name}[]", item_hint)

        def listing(value: Any) -> list:
            if isinstance(value, tuple):
                value = list(value)
            if not isinstance(value, list):
                raise SchemaError(f"{name}: expected a list, got {type(value).__name__}")
            return [item(v) for v in value]

        return listing
    if origin is dict or hint is dict:
        def mapping(value: Any) -> dict:
            if not isinstance(value, dict):
                raise SchemaError(f"{name}: expected a map, got {type(value).__name__}")
            return value

        return mapping
    if hint is Any:
        return lambda value: value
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
    "placement_done", "trial_start", "trial_done", "trial_failed", "robot_stopped", "trajectory_rejected",
    "sim_reset",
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
    """``perception/features``: the paper's feature vector for one frame (services/perception/README.md)."""

    f: np.ndarray = array("<f4", ("K",), finite=False)
    valid: np.ndarray = array("|b1", ("K",))
    layout: int = 1
    placement_id: int | None = None
    frame: int = 0

    def check(self) -> None:
        if not all_finite(self.f[self.valid]):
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
    rate: float | None = None  # realtime pacing factor from now on (sim s per wall s); None keeps it
    participant_seed: int = 0  # the participant who sits down for the trial
    style: dict = field(default_factory=dict)  # overrides of their drawn style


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
