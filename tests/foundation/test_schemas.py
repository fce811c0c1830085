"""Every message round-trips through encode/decode; wrong versions and invalid content are errors."""
import typing

import msgpack
import msgspec
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra import numpy as hnp

from shared.contract import messages as msgs
from shared.contract.codec import CodecError, packb
from shared.contract.messages import ALL_MESSAGES, SchemaError
from shared.contract.schema import Message, array_spec

finite = st.floats(-1e6, 1e6, allow_nan=False)
unit = st.floats(0.0, 1.0)
small_text = st.text(max_size=12)
json_like = st.dictionaries(st.text(max_size=6), st.one_of(st.integers(-9, 9), small_text, st.booleans()), max_size=3)

#: fields whose valid values are constrained beyond their type
SPECIAL = {
    "gripper": unit, "p_hat": unit, "p_within": st.one_of(st.none(), unit),
    "cell": st.lists(st.integers(0, 4), min_size=2, max_size=2),
    "goal_cell": st.one_of(st.none(), st.lists(st.integers(0, 4), min_size=2, max_size=2)),
    "t": st.floats(0.0, 1e6), "wall": st.floats(0.0, 2e9),
}


def _scalar(hint):
    if typing.get_origin(hint) is typing.Annotated:  # a constrained type: its constraints are in SPECIAL
        hint = typing.get_args(hint)[0]
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        return st.sampled_from(typing.get_args(hint))
    if origin in (typing.Union, __import__("types").UnionType):
        return st.one_of(*[st.none() if a is type(None) else _scalar(a) for a in typing.get_args(hint)])
    if hint is float:
        return finite
    if hint is int:
        return st.integers(-2**40, 2**40)
    if hint is bool:
        return st.booleans()
    if hint is str:
        return small_text
    if origin is dict and typing.get_args(hint):  # a typed map: its own keys and values
        key, val = typing.get_args(hint)
        return st.dictionaries(_scalar(key), _scalar(val), max_size=3)
    if hint is dict or origin is dict:
        return json_like
    if origin is list:
        (item,) = typing.get_args(hint)
        return st.lists(_scalar(item), max_size=4)
    raise AssertionError(f"no strategy for {hint}")


@st.composite
def messages(draw, cls):
    dims = {name: draw(st.integers(1, 4)) for name in ("T", "N", "K", "H", "W", "n", "m")}
    dims["n"], dims["m"] = max(dims["n"], 5), max(dims["m"], 5)
    kwargs = {}
    for f in msgspec.structs.fields(cls):
        spec = array_spec(f.type)
        if spec:
            shape = tuple(dims[s] if isinstance(s, str) else draw(st.integers(0, 4)) if s is None else s
                          for s in spec.shape)
            dtype = spec.dtype
            if dtype.kind == "f":
                elements = st.floats(0, 1, width=dtype.itemsize * 8) if f.name in ("p", "p_bar", "gripper") \
                    else st.floats(-1e3, 1e3, width=dtype.itemsize * 8)
            else:
                elements = None
            kwargs[f.name] = draw(hnp.arrays(dtype, shape, elements=elements))
        else:
            kwargs[f.name] = draw(SPECIAL.get(f.name, _scalar(f.type)))
    if cls is msgs.HumanSkeleton:
        q = draw(hnp.arrays(np.float64, 4, elements=st.floats(0.1, 1.0)))
        kwargs["head_quat"] = q / np.linalg.norm(q)
    if cls is msgs.Trajectory:
        steps = draw(hnp.arrays(np.float64, dims["T"], elements=st.floats(0.001, 1.0)))
        kwargs["times"] = np.cumsum(steps)
        # optional: a velocity per waypoint or none; the stage bounds (one more than stages) or none
        kwargs["dq"] = kwargs["dq"][:0] if draw(st.booleans()) else \
            draw(hnp.arrays(np.float64, (dims["T"], 7), elements=st.floats(-1e3, 1e3)))
        n_bounds = len(kwargs["stage"].split("+")) + 1
        kwargs["stage_times"] = np.zeros(0) if draw(st.booleans()) else np.sort(
            draw(hnp.arrays(np.float64, n_bounds, elements=st.floats(0, 1e3))))
    if cls is msgs.ObjectTruth:
        n = dims["N"]
        kwargs.update(ids=[str(i) for i in range(n)], held_by_human=[False] * n, held_by_robot=[False] * n)
    if cls is msgs.Features:
        kwargs["valid"] = kwargs["valid"] & np.isfinite(kwargs["f"])
    if cls is msgs.HumanKeypoints:
        n = draw(hnp.arrays(np.float64, 3, elements=st.floats(0.1, 1.0)))
        kwargs["head_normal"] = n / np.linalg.norm(n)
    return cls(**kwargs)


def _equal(a, b):
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    return a == b


def _plain_ext_hook(code, data):  # docs/messages.md: what a tool without this project writes
    descr, shape, raw = msgpack.unpackb(data)
    return np.frombuffer(raw, dtype=descr).reshape(shape)


def _documented_bytes(msg) -> bytes:
    """The message as docs/messages.md lays it out, packed by plain msgpack (the wire format)."""
    def value(v):
        if isinstance(v, np.ndarray):
            return msgpack.ExtType(1, msgpack.packb([v.dtype.str, list(v.shape), v.tobytes()]))
        return v

    return msgpack.packb({k: value(v) for k, v in msg.to_dict().items()})


@pytest.mark.parametrize("cls", ALL_MESSAGES, ids=lambda c: c.__name__)
def test_every_schema_round_trips_and_plain_msgpack_reads_it(cls):
    @settings(max_examples=40, deadline=None)
    @given(messages(cls))
    def check(msg):
        payload = msg.encode()
        assert payload == _documented_bytes(msg)  # the wire format, byte for byte
        out = cls.decode(payload)
        plain = msgpack.unpackb(payload, ext_hook=_plain_ext_hook)
        assert plain["v"] == cls.VERSION
        for f in msgspec.structs.fields(cls):
            assert _equal(getattr(out, f.name), getattr(msg, f.name)), f.name
            assert _equal(np.asarray(plain[f.name]) if isinstance(getattr(msg, f.name), np.ndarray) else plain[f.name],
                          getattr(msg, f.name)), f.name

    check()


def _skeleton(**over):
    base = dict(t=1.0, palm=np.zeros(3), elbow=np.zeros(3), shoulder=np.zeros(3), head_pos=np.zeros(3),
                head_quat=np.array([1.0, 0, 0, 0]))
    base.update(over)
    return msgs.HumanSkeleton(**base)


def test_a_wrong_version_is_an_error():
    d = _skeleton().to_dict()
    d["v"] = 99
    with pytest.raises(SchemaError, match="version"):
        msgs.HumanSkeleton.decode(packb(d))


@pytest.mark.parametrize("change, match", [
    ({"palm": np.array([0.0, np.nan, 0.0])}, "non-finite"),
    ({"palm": np.zeros(4)}, "shape"),
    ({"head_quat": np.array([2.0, 0, 0, 0])}, "unit quaternion"),
    ({"side": "middle"}, "not one of"),
    ({"t": -1.0}, "negative"),
    ({"t": float("inf")}, "not finite"),
    ({"holding": "yes"}, "bool"),
])
def test_invalid_content_is_an_error(change, match):
    d = _skeleton().to_dict()
    d.update(change)
    with pytest.raises(SchemaError, match=match):
        msgs.HumanSkeleton.decode(packb(d))


_STATE = dict(t=0.0, q=np.zeros(7), dq=np.zeros(7))
_HEATMAP = dict(t=0.0, p=np.zeros((5, 10), np.float32), p_bar=np.zeros((5, 10), np.float32))


@pytest.mark.parametrize("cls, base, change, match", [
    (msgs.HumanSkeleton, None, {"t": float("nan")}, "not finite"),
    (msgs.HumanSkeleton, None, {"placement_id": 1.5}, "expected `int"),
    (msgs.HumanSkeleton, None, {"palm": "abc"}, r"expected `ext \| array`|dtype <U3 cannot become"),
    (msgs.HumanSkeleton, None, {"palm": [[0.0], [1.0, 2.0]]}, "not an array"),
    (msgs.HumanSkeleton, None, {"head_quat": np.array([1.0, np.inf, 0, 0])}, "non-finite"),
    (msgs.RobotState, _STATE, {"gripper": 1.5}, "<= 1"),
    (msgs.RobotState, _STATE, {"q": np.zeros((7, 1))}, "dimensions"),
    (msgs.RobotState, _STATE, {"trajectory_id": 3}, "expected `str"),
    (msgs.Clock, {"t": 0.0}, {"rate": float("inf")}, "not finite"),
    (msgs.Clock, {"t": 0.0}, {"mode": "fast"}, "not one of"),
    (msgs.Heatmap, _HEATMAP, {"p_hat": -0.1}, "negative"),
    (msgs.Heatmap, _HEATMAP, {"p_within": 1.5}, "<= 1"),
    (msgs.Heatmap, _HEATMAP, {"cell": [-1, 0]}, r"cell\[0\] is negative"),
    (msgs.Heatmap, _HEATMAP, {"cell": [1, 2, 3]}, "length"),
    (msgs.Heatmap, _HEATMAP, {"p": np.full((5, 10), 2.0, np.float32)}, "outside"),
    (msgs.Features, {"t": 0.0, "f": np.array([np.nan], np.float32), "valid": np.array([True])}, {}, "not finite"),
    (msgs.Heartbeat, {"t": 0.0, "service": "s", "seq": 1, "wall": 0.0}, {"seq": True}, "expected `int"),
])
def test_out_of_range_values_and_wrong_types_fail_on_decode_and_on_encode(cls, base, change, match):
    base = _skeleton().to_dict() if base is None else {"v": cls.VERSION, **base}
    with pytest.raises(SchemaError, match=match):
        cls.decode(packb({**base, **change}))
    base.pop("v")
    with pytest.raises(SchemaError, match=match):
        cls(**{**base, **change}).encode()


def test_a_payload_without_its_version_is_an_error():
    d = _skeleton().to_dict()
    del d["v"]
    with pytest.raises(SchemaError, match="version None"):
        msgs.HumanSkeleton.decode(packb(d))


def test_a_new_schema_version_is_declared_on_the_class():
    class Ping(Message, version=2):
        n: int = 0

    assert Ping.VERSION == 2 and msgpack.unpackb(Ping(t=0.0, n=3).encode())["v"] == 2
    assert Ping.decode(Ping(t=0.0, n=3).encode()).n == 3
    with pytest.raises(SchemaError, match="version 1, expected 2"):
        Ping.decode(packb({"v": 1, "t": 0.0, "n": 3}))


def test_from_dict_validates_and_numpy_scalars_encode_as_plain_numbers():
    msg = msgs.RobotState.from_dict({"v": 1, "t": np.float32(1.5), "q": [0] * 7, "dq": np.zeros(7),
                                     "gripper": np.float64(0.5), "holding": np.bool_(True)})
    assert msg.q.dtype == np.float64 and msg.gripper == 0.5 and msg.holding is True
    with pytest.raises(SchemaError, match="gripper"):
        msgs.RobotState.from_dict({**msg.to_dict(), "gripper": 2.0})


def test_a_missing_field_is_an_error():
    d = _skeleton().to_dict()
    del d["palm"]
    with pytest.raises(SchemaError, match="missing field"):
        msgs.HumanSkeleton.decode(packb(d))


def test_a_non_map_payload_is_an_error():
    with pytest.raises(SchemaError):
        msgs.Heatmap.decode(packb([1, 2, 3]))


def test_trajectory_shapes_must_agree_and_times_increase():
    ok = dict(t=0.0, id="a", kind="predictive", times=np.array([0.0, 0.1]), q=np.zeros((2, 7)), gripper=np.ones(2))
    msgs.Trajectory(**ok).encode()
    with pytest.raises(SchemaError, match="disagrees"):
        msgs.Trajectory(**{**ok, "q": np.zeros((3, 7))}).encode()
    with pytest.raises(SchemaError, match="increasing"):
        msgs.Trajectory(**{**ok, "times": np.array([0.1, 0.1])}).encode()


def test_heatmap_cell_must_lie_on_the_map():
    with pytest.raises(SchemaError, match="outside"):
        msgs.Heatmap(t=0.0, p=np.zeros((5, 10)), p_bar=np.zeros((5, 10)), p_hat=0.0, cell=[5, 0]).encode()


def test_another_tool_can_publish_a_skeleton_with_plain_lists():
    raw = msgpack.packb({"v": 1, "t": 0.5, "palm": [0.1, 0.2, 0.3], "elbow": [0, 0, 0], "shoulder": [0, 0, 0],
                         "head_pos": [0, 0, 1], "head_quat": [1, 0, 0, 0], "holding": True, "side": "left"})
    msg = msgs.HumanSkeleton.decode(raw)
    assert msg.palm.dtype == np.float64 and msg.side == "left"


def test_the_user_facing_schema_reference_is_up_to_date():
    from tools.docs import main

    assert main(["--check"]) == 0, "run: python -m tools.docs"


def test_a_heartbeat_with_nested_counters_is_refused_not_a_recursion():
    nested: dict = {"n": 1}
    for _ in range(1020):
        nested = {"n": nested}
    payload = msgpack.packb({"v": 1, "t": 0.0, "service": "planner", "seq": 1, "wall": 1.0, "counters": nested})
    with pytest.raises(CodecError, match="deeper"):  # bounded before msgspec recurses
        msgs.Heartbeat.decode(payload)
    ok = msgs.Heartbeat.decode(msgpack.packb({"v": 1, "t": 0.0, "service": "planner", "seq": 1, "wall": 1.0,
                                              "counters": {"received": 3, "dropped": 0}}))
    assert ok.counters == {"received": 3, "dropped": 0}
