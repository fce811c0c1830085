"""Writes docs/messages.md from shared/contract/messages.py, so the user-facing schema reference never drifts.

    python -m tools.docs          # rewrite docs/messages.md
    python -m tools.docs --check  # exit 1 when docs/messages.md is out of date (a test runs it)

The key table (`STREAMS`) says which key carries which message, who writes it and who reads it.
"""
from __future__ import annotations

import sys
import types
import typing
from pathlib import Path

import msgspec

from shared.contract import messages
from shared.contract.codec import NDARRAY_EXT
from shared.contract.schema import array_spec

DOC = Path(__file__).resolve().parents[1] / "docs" / "messages.md"

#: (key under handover/<workcell>/, message, writer, readers, kind)
STREAMS: list[tuple[str, type[messages.Message], str, str, str]] = [
    ("sim/clock", messages.Clock, "robot_sim", "any", "stream"),
    ("sim/robot/state", messages.RobotState, "robot_sim", "planner, control", "stream, >= 100 Hz"),
    ("sim/human/skeleton", messages.HumanSkeleton, "robot_sim (or any tool)", "perception, planner", "stream, 30 Hz"),
    ("sim/camera/<name>", messages.CameraFrame, "robot_sim (`base`, `overhead`)", "perception", "stream"),
    ("sim/objects", messages.ObjectTruth, "robot_sim", "control (metrics only)", "stream"),
    ("trial/events", messages.TrialEvent, "robot_sim", "control, planner", "events"),
    ("perception/features", messages.Features, "perception", "intent", "stream, input rate"),
    ("perception/object", messages.ObjectDetection, "perception", "planner, control", "events"),
    ("intent/heatmap", messages.Heatmap, "intent", "planner, control", "stream, one per feature frame"),
    ("planner/trajectory", messages.Trajectory, "planner", "robot_sim", "commands"),
    ("planner/status", messages.PlannerStatus, "planner", "control", "events"),
    ("health/<service>", messages.Heartbeat, "every service", "control, `handover status`", "stream, 2 Hz"),
    ("alive/<service>", None, "every service", "control, `handover status`", "liveliness token"),
    ("<prefix>/cmd/status", messages.StatusRequest, "every service (queryable)", "any", "request -> Reply"),
    ("sim/cmd/reset", messages.ResetRequest, "robot_sim (queryable)", "control", "request -> Reply"),
    ("sim/cmd/placement", messages.PlacementRequest, "robot_sim (queryable)", "control", "request -> Reply"),
    ("sim/cmd/state", messages.StatusRequest, "robot_sim (queryable)", "control", "request -> Reply"),
    ("sim/cmd/stop", messages.StopRequest, "robot_sim (queryable)", "control", "request -> Reply"),
    ("planner/cmd/mode", messages.ModeRequest, "planner (queryable)", "control", "request -> Reply"),
]


def _constrained(name: str, meta: msgspec.Meta) -> str:
    """``float >= 0``, ``float in [0, 1]``, ``array of 2 int``; bounds that only exclude inf and NaN are left out."""
    lo = next((b for b in (meta.ge, meta.gt) if b is not None and b != -sys.float_info.max), None)
    hi = next((b for b in (meta.le, meta.lt) if b is not None and b != sys.float_info.max), None)
    if meta.min_length is not None and meta.min_length == meta.max_length:
        name = name.replace("array of ", f"array of {meta.min_length} ", 1)
    if lo is not None and hi is not None:
        return f"{name} in [{lo:g}, {hi:g}]"
    if lo is not None or hi is not None:
        return f"{name} {'>=' if lo is not None else '<='} {lo if lo is not None else hi:g}"
    return name


def _type_name(hint: typing.Any) -> str:
    """A field's type (as msgspec.structs.fields gives it) in the words of docs/messages.md."""
    origin = typing.get_origin(hint)
    if origin is typing.Annotated:
        spec = array_spec(hint)
        if spec is not None:
            typ = f"array `{spec.dtype.str}` [{', '.join(str(s) for s in spec.shape)}]"
            return typ if spec.finite else typ + " (may hold NaN)"
        base, *metas = typing.get_args(hint)
        name = _type_name(base)
        for meta in metas:
            name = _constrained(name, meta)
        return name
    if origin is typing.Literal:
        return " \\| ".join(f'"{a}"' for a in typing.get_args(hint))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(hint))
    if hint is type(None):
        return "nil"
    if origin is list:
        return f"array of {_type_name(typing.get_args(hint)[0])}"
    names = {float: "float", int: "int", bool: "bool", str: "string", dict: "map"}
    return names.get(hint, getattr(hint, "__name__", str(hint)))


def _default(f: msgspec.structs.FieldInfo) -> str:
    if f.default is not msgspec.NODEFAULT:
        return "`nil`" if f.default is None else f"`{f.default!r}`"
    if f.default_factory is not msgspec.NODEFAULT:
        return f"`{f.default_factory()!r}`"
    return "required"


def render() -> str:
    out = [
        "# Messages and keys",
        "",
        "Generated from `shared/contract/messages.py` by `python -m tools.docs`; do not edit by hand.",
        "",
        "Every key lives under `handover/<workcell>/` (default workcell `wc0`). Every payload is a msgpack",
        "map with `v` (schema version) and `t` (simulation time in seconds of the input it answers).",
        "",
        "## Reading a topic from another tool or language",
        "",
        "1. Subscribe to the key with any Zenoh client (e.g. `zenoh --connect tcp/127.0.0.1:7447 --cfg",
        "   scouting/multicast/enabled:false subscribe -k 'handover/wc0/**' --decoder base64`).",
        "2. Decode the payload with any msgpack library (maps with string keys).",
        f"3. NumPy arrays are msgpack extension type **{NDARRAY_EXT}** whose data is itself a msgpack array",
        "   `[descr, shape, raw]`: `descr` is the NumPy dtype string (`\"<f8\"` little-endian float64,",
        "   `\"<f4\"` float32, `\"|u1\"` uint8, `\"|b1\"` bool; a list for structured dtypes), `shape` a list",
        "   of ints, `raw` the bytes in C (row-major) order. In Python without this project:",
        "",
        "```python",
        "import msgpack, numpy as np",
        "def ext_hook(code, data):",
        "    descr, shape, raw = msgpack.unpackb(data)",
        "    return np.frombuffer(raw, dtype=descr).reshape(shape)",
        "msg = msgpack.unpackb(payload, ext_hook=ext_hook)",
        "```",
        "",
        "Publishing works the same way: a tool may send arrays as this extension or as plain msgpack",
        "lists; receivers convert and validate them. A message that fails validation (wrong `v`, missing",
        "field, wrong shape, non-finite number, out of range) is dropped and counted by the receiver.",
        "",
        "## Keys",
        "",
        "| key (under `handover/<workcell>/`) | message | written by | read by | kind |",
        "|---|---|---|---|---|",
    ]
    for key, msg, writer, readers, kind in STREAMS:
        name = f"[{msg.__name__}](#{msg.__name__.lower()})" if msg else "-"
        out.append(f"| `{key}` | {name} | {writer} | {readers} | {kind} |")
    out += ["", "Requests are Zenoh queries whose payload is the request message; the queryable answers",
            "with one [Reply](#reply).", "", "## Schemas", ""]
    for cls in messages.ALL_MESSAGES:
        doc = " ".join(line.strip() for line in (cls.__doc__ or "").strip().splitlines() if line.strip())
        out += [f"### {cls.__name__}", "", f"Version {cls.VERSION}. {doc}", "",
                "| field | type | default |", "|---|---|---|"]
        out.append("| `v` | int | " + f"`{cls.VERSION}` |")
        for f in msgspec.structs.fields(cls):
            out.append(f"| `{f.name}` | {_type_name(f.type)} | {_default(f)} |")
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    text = render()
    if "--check" in argv:
        if not DOC.exists() or DOC.read_text() != text:
            print(f"{DOC} is out of date: run python -m tools.docs")
            return 1
        return 0
    DOC.parent.mkdir(exist_ok=True)
    DOC.write_text(text)
    print(f"wrote {DOC}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
