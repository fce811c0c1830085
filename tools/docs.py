"""Writes docs/messages.md from shared/contract/messages.py, so the user-facing schema reference never drifts.

    python -m tools.docs          # rewrite docs/messages.md
    python -m tools.docs --check  # exit 1 when docs/messages.md is out of date (a test runs it)

The key table (`STREAMS`) says which key carries which message, who writes it and who reads it.
"""
from __future__ import annotations

import dataclasses
import sys
import typing
from pathlib import Path

from shared.contract import messages
from shared.contract.codec import NDARRAY_EXT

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


def _type_name(hint: typing.Any) -> str:
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        return " \\| ".join(f'"{a}"' for a in typing.get_args(hint))
    if origin in (typing.Union, __import__("types").UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(hint))
    if hint is type(None):
        return "nil"
    if origin is list:
        return f"array of {_type_name(typing.get_args(hint)[0])}"
    names = {float: "float", int: "int", bool: "bool", str: "string", dict: "map"}
    return names.get(hint, getattr(hint, "__name__", str(hint)))


def _default(f: dataclasses.Field) -> str:
    if f.default is not dataclasses.MISSING:
        return "`nil`" if f.default is None else f"`{f.default!r}`"
    if f.default_factory is not dataclasses.MISSING:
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
        hints = typing.get_type_hints(cls)
        doc = " ".join(line.strip() for line in (cls.__doc__ or "").strip().splitlines() if line.strip())
        out += [f"### {cls.__name__}", "", f"Version {cls.VERSION}. {doc}", "",
                "| field | type | default |", "|---|---|---|"]
        out.append("| `v` | int | " + f"`{cls.VERSION}` |")
        for f in dataclasses.fields(cls):
            if "dtype" in f.metadata:
                shape = ", ".join(str(s) for s in f.metadata["shape"])
                typ = f"array `{f.metadata['dtype'].str}` [{shape}]"
                if not f.metadata["finite"]:
                    typ += " (may hold NaN)"
            else:
                typ = _type_name(hints[f.name])
            out.append(f"| `{f.name}` | {typ} | {_default(f) if f.name != 't' else 'required'} |")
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
