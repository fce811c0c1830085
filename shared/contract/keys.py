"""The Zenoh key space: every key of one workcell, built from the registry (shared/contract/registry.py).

All keys live under ``handover/<workcell>/``. Each `Stream` of the registry becomes an attribute of
`Keys` with the stream's name: a property when its key has no parameter (``keys.heatmap``), a method
taking the parameters in order when it has (``keys.camera("base")``, ``keys.heartbeat("planner")``).
No other module spells a key literally.
"""
from __future__ import annotations

from dataclasses import dataclass

from shared.contract.registry import STREAMS, Stream, prefix_of

ROOT = "handover"


def _check_chunk(chunk: str) -> str:
    if not chunk or chunk.startswith("@") or any(c in chunk for c in "*$?#/"):
        raise ValueError(f"invalid key chunk {chunk!r}")
    return chunk


@dataclass(frozen=True)
class Keys:
    """Every key of one workcell; the per-stream attributes are added from the registry below."""

    workcell: str = "wc0"

    def __post_init__(self) -> None:
        _check_chunk(self.workcell)

    def key(self, stream_name: str, *args: str) -> str:
        """The key of ``stream_name`` with its parameters filled in, in order."""
        return self._build(_STREAMS[stream_name], args)

    def pattern(self, stream_name: str) -> str:
        """A key expression matching every key of ``stream_name`` (its parameters as ``*``)."""
        s = _STREAMS[stream_name]
        chunks = ["*" if c.startswith("{") else c for c in s.key.split("/")]
        return "/".join((ROOT, self.workcell, *chunks))

    def stream_of(self, key: str) -> Stream | None:
        """The registry stream a key of this workcell belongs to (a parameter may be ``*``), or None."""
        head = f"{ROOT}/{self.workcell}/"
        if not key.startswith(head):
            return None
        chunks = key[len(head):].split("/")
        fits = [s for s in STREAMS if len(s.key.split("/")) == len(chunks) and all(
            t.startswith("{") or t == c for t, c in zip(s.key.split("/"), chunks))]
        return min(fits, key=lambda s: len(s.params), default=None)  # the most specific template

    def _build(self, s: Stream, args: tuple[str, ...]) -> str:
        if len(args) != len(s.params):
            raise TypeError(f"key {s.name!r} takes {len(s.params)} parameter(s) {s.params}, got {len(args)}")
        values = dict(zip(s.params, args))
        if "prefix" in values:  # under the service's own prefix; a service outside the registry uses its name
            values["prefix"] = prefix_of(values["prefix"])
        chunks = [values[c[1:-1]] if c.startswith("{") else c for c in s.key.split("/")]
        return "/".join((ROOT, self.workcell, *(_check_chunk(c) for c in chunks)))

    @property
    def all(self) -> str:
        return f"{ROOT}/{self.workcell}/**"

    @property
    def alive_all(self) -> str:
        return self.pattern("alive")

    @property
    def heartbeat_all(self) -> str:
        return self.pattern("heartbeat")


_STREAMS: dict[str, Stream] = {s.name: s for s in STREAMS}


def _accessor(s: Stream):
    if not s.params:
        def get(self: Keys) -> str:
            return self._build(s, ())
        get.__doc__ = f"``{s.key}``: {s.writes}"
        return property(get)

    def build(self: Keys, *args: str) -> str:
        return self._build(s, args)
    build.__name__ = s.name
    build.__doc__ = f"``{s.key}``: {s.writes}"
    return build


for _s in STREAMS:
    if hasattr(Keys, _s.name):
        raise RuntimeError(f"stream name {_s.name!r} clashes with a Keys attribute")
    setattr(Keys, _s.name, _accessor(_s))
