"""The codec round-trips any NumPy array exactly and turns malformed bytes into one typed error."""
import msgpack
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra import numpy as hnp

from shared.contract.codec import NDARRAY_EXT, CodecError, packb, unpackb

dtypes = st.one_of(hnp.boolean_dtypes(), hnp.integer_dtypes(endianness="="), hnp.unsigned_integer_dtypes(endianness="="),
                   hnp.floating_dtypes(endianness="="), hnp.complex_number_dtypes(endianness="="),
                   hnp.integer_dtypes(endianness=">"), hnp.floating_dtypes(endianness=">"),
                   hnp.datetime64_dtypes(), hnp.byte_string_dtypes(), hnp.unicode_string_dtypes())


@settings(max_examples=300, deadline=None)
@given(hnp.arrays(dtype=dtypes, shape=hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=5)))
def test_any_array_round_trips_bit_exactly(arr):
    out = unpackb(packb({"a": arr}))["a"]
    assert out.dtype == arr.dtype
    assert out.shape == arr.shape
    assert out.tobytes() == arr.tobytes()


@settings(max_examples=50, deadline=None)
@given(hnp.arrays(dtype=np.float64, shape=(6, 4)))
def test_non_contiguous_views_round_trip(arr):
    view = arr[::2, ::-1]
    np.testing.assert_array_equal(unpackb(packb(view)), view)


def test_structured_arrays_round_trip():
    arr = np.zeros(3, dtype=[("id", "<i4"), ("pos", "<f8", (3,))])
    arr["pos"] = np.arange(9).reshape(3, 3)
    out = unpackb(packb(arr))
    assert out.dtype == arr.dtype and out.tobytes() == arr.tobytes()


def test_arrays_decode_with_plain_msgpack_as_documented():
    arr = np.arange(6, dtype="<f4").reshape(2, 3)
    ext = msgpack.unpackb(packb({"a": arr}))["a"]
    assert ext.code == NDARRAY_EXT
    descr, shape, raw = msgpack.unpackb(ext.data)
    assert descr == "<f4" and shape == [2, 3]
    np.testing.assert_array_equal(np.frombuffer(raw, dtype=descr).reshape(shape), arr)


@pytest.mark.parametrize("arr", [
    np.arange(6, dtype="<f4").reshape(2, 3), np.arange(70_000, dtype="<f8"), np.ones(5000, dtype=bool),
    np.arange(3000, dtype=">i4"), np.arange(4000, dtype="<f8").reshape(80, 50)[::2, ::3], np.zeros((), dtype="<u2"),
    np.arange(2000).astype("M8[s]"), np.ones(700, dtype="<c16"),
], ids=lambda a: f"{a.dtype.str}{list(a.shape)}")
def test_the_wire_bytes_are_the_documented_layout_and_arrays_come_back_writable(arr):
    documented = msgpack.packb({"a": msgpack.ExtType(NDARRAY_EXT, msgpack.packb([arr.dtype.str, list(arr.shape),
                                                                                 arr.tobytes()]))})
    assert packb({"a": arr}) == documented
    out = unpackb(documented)["a"]
    assert out.flags.writeable and out.dtype == arr.dtype and out.tobytes() == arr.tobytes()


@pytest.mark.parametrize("data", [
    b"", b"\xc1", b"\x92\x01", b"\xd9\x05ab",  # never-used byte, truncated array, truncated string
    msgpack.packb(msgpack.ExtType(7, b"x")),  # unknown extension
    msgpack.packb(msgpack.ExtType(NDARRAY_EXT, b"\x00\x01")),  # garbage extension body
    msgpack.packb(msgpack.ExtType(NDARRAY_EXT, msgpack.packb(["<f8", [4], b"\x00" * 7]))),  # short buffer
    msgpack.packb(msgpack.ExtType(NDARRAY_EXT, msgpack.packb(["not-a-dtype", [1], b"\x00"]))),
])
def test_malformed_bytes_raise_codec_error(data):
    with pytest.raises(CodecError):
        unpackb(data)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=64))
def test_random_bytes_never_raise_anything_but_codec_error(data):
    try:
        unpackb(data)
    except CodecError:
        pass


def test_object_arrays_are_refused():
    with pytest.raises(CodecError):
        packb(np.array([object()], dtype=object))
