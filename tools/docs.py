"""Writes docs/messages.md from shared/contract/messages.py and the registry, so the user-facing schema
reference never drifts; also the files tools/keytables.py derives from the registry (the services'
README key tables, deploy/supervisord.conf).

    python -m tools.docs          # rewrite every generated file that is out of date
    python -m tools.docs --check  # exit 1 when one is out of date (a test runs it)

The key table comes from shared/contract/registry.py: which key carries which message, who writes
it and who reads it.
"""
from __future__ import annotations

import dataclasses
import sys
import typing
from pathlib import Path

from shared.contract import messages
from shared.contract.codec import NDARRAY_EXT
from tools.keytables import generated_files, messages_key_table

DOC = Path(__file__).resolve().parents[1] / "docs" / "messages.md"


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
        *messages_key_table(),
    ]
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
    files = {DOC: render(), **generated_files()}
    if "--check" in argv:
        stale = [path for path, text in files.items() if not path.exists() or path.read_text() != text]
        for path in stale:
            print(f"{path} is out of date: run python -m tools.docs")
        return 1 if stale else 0
    for path, text in files.items():
        if not path.exists() or path.read_text() != text:
            path.write_text(text)
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
